#!/usr/bin/env bash
# The CUDA path end to end: segment on the GPU and the CPU and compare the labels, the five search
# strategies on the GPU, and a short training run on the GPU, with timings.  Needs a CUDA build of
# PyTorch in the active environment (pip install torch==2.13.0 --index-url .../cu12x); CI does not run it.
# Usage: scripts/gpu_check.sh [WORKDIR]     (exit 2 when no CUDA device is visible to PyTorch)
set -euo pipefail
cd "$(dirname "$0")/.."
work="${1:-$(mktemp -d)}"
mkdir -p "$work"
python - <<'EOF' || { echo "gpu_check: no CUDA device visible to PyTorch" >&2; exit 2; }
import torch, sys
sys.exit(0 if torch.cuda.is_available() else 1)
EOF
python -c "import torch; print('device:', torch.cuda.get_device_name(0), '| torch', torch.__version__)"

lrgseg synth room "$work/room" --seeds 100-103 >/dev/null
lrgseg synth tabletop "$work/tabletop" --seeds 100-101 >/dev/null

echo "== segment: CUDA against CPU (same labels up to ties at p = 0.5), batch CLI time per scan"
python - "$work" <<'EOF'
import sys, time
from pathlib import Path
import numpy as np
import lrgseg
from lrgseg.io import read
from lrgseg.evaluation.scores import scores

work = Path(sys.argv[1])
for kind, voxel, model in (("room", 0.1, None), ("tabletop", 0.005, "rgbd")):
    files = sorted((work / kind).glob("*.ply"))
    clouds = [read(f) for f in files]
    for device in ("cuda", "cpu"):  # the first call of each loads the network; not timed
        lrgseg.segment(clouds[0], voxel_size=voxel, device=device, model=model)
    for cloud, f in zip(clouds, files):
        row = {}
        for device in ("cuda", "cpu"):
            t = time.perf_counter()
            row[device] = lrgseg.segment(cloud, voxel_size=voxel, device=device, model=model)
            row[device + "_s"] = time.perf_counter() - t
        same = float(np.mean(row["cuda"] == row["cpu"]))
        ari = scores(row["cpu"], row["cuda"])["ari"]
        print(f"{f.name}: cuda {row['cuda_s']:.2f} s, cpu {row['cpu_s']:.2f} s, "
              f"equal labels {same:.4f}, ARI(cpu, cuda) {ari:.4f}")
        if ari < 0.99:
            sys.exit(f"gpu_check: CUDA labels differ from the CPU's on {f.name} (ARI {ari:.4f})")
EOF

echo "== the five strategies on CUDA (held-out rooms, 10 cm)"
lrgseg bench "$work/room" --methods lrgnet,smoothness --search greedy,restart-np,restart-ml,beam-np,beam-ml \
    --voxel-size 0.1 --device cuda --quiet

echo "== a short training run on CUDA"
t0=$(date +%s.%N)
lrgseg train synth:tabletop:0-3@0.005 --val synth:tabletop:200-200@0.005 --epochs 1 --device cuda \
    --out "$work/train" --workers 2
python -c "import sys; print(f'training: {float(sys.argv[2]) - float(sys.argv[1]):.1f} s')" "$t0" "$(date +%s.%N)"
ls "$work/train"
echo "gpu_check: done"
