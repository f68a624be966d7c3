"""Labels of the same scans from two versions of lrgseg, to show that a speed change is exact.

Run ``labels`` once with each version's interpreter (this script imports whichever ``lrgseg`` that
interpreter has; run it from outside a checkout so that the current directory does not decide), then
``compare``::

    /path/to/old/.venv/bin/python benchmarks/exactness.py labels OLD_DIR --mosd M --rooms R --outdoor O
    /path/to/new/.venv/bin/python benchmarks/exactness.py labels NEW_DIR --mosd M --rooms R --outdoor O
    python benchmarks/exactness.py compare OLD_DIR NEW_DIR

The scans: every third mOSD test scan (5 mm, the ``rgbd`` and ``default`` networks), every file of the
room folder at 0.1 m (``default`` and ``auto``) and of the outdoor folder at 0.3 m (``default``), each
segmented as ``lrgseg segment`` does.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def cases(
    mosd: Path | None, rooms: Path | None, outdoor: Path | None, step: int
) -> list[tuple[str, Path, str | None, float]]:
    """(name, file, model, voxel size) of every scan to segment."""
    out = []
    if mosd is not None:
        scans = sorted(mosd.glob("test*.ply"), key=lambda p: int(p.stem[4:]))[::step]
        for model in ("rgbd", "default"):
            out += [(f"mosd-{model}-{p.stem}", p, model, 0.005) for p in scans]
    for folder, voxel, models in ((rooms, 0.1, ("default", "auto")), (outdoor, 0.3, ("default",))):
        if folder is not None:
            out += [(f"{p.stem}-{m}", p, m, voxel) for m in models for p in sorted(folder.glob("*.ply"))]
    return out


def write_labels(out: Path, todo: list[tuple[str, Path, str | None, float]]) -> None:
    """Segment every case; labels in ``out/NAME.npy``, process CPU seconds per case in ``out/times.json``."""
    import lrgseg
    from lrgseg.io import read

    out.mkdir(parents=True, exist_ok=True)
    times = {}
    segmenters = {}
    for name, path, model, voxel in todo:
        key = (model, voxel)
        if key not in segmenters:
            segmenters[key] = lrgseg.Segmenter(model=model, voxel_size=voxel, device="cpu")
        cloud = read(path)
        segmenters[key].for_cloud(cloud).network  # noqa: B018 - load outside the timing (once per process)
        t = time.process_time()
        labels = segmenters[key].segment(cloud)
        times[name] = time.process_time() - t
        np.save(out / f"{name}.npy", labels)
        print(f"{name}: {len(np.unique(labels))} labels, {times[name]:.2f} s CPU", flush=True)
    (out / "times.json").write_text(json.dumps({"lrgseg": lrgseg.__file__, "cpu_s": times}, indent=1))


def compare(old: Path, new: Path) -> int:
    """Print label agreement per scan; the number of scans whose labels are not identical."""
    from lrgseg.evaluation.scores import contingency, info_scores

    t_old = json.loads((old / "times.json").read_text())["cpu_s"]
    t_new = json.loads((new / "times.json").read_text())["cpu_s"]
    differ = 0
    print(f"{'scan':<28} {'points':>8} {'same':>8} {'ARI':>7} {'old s':>7} {'new s':>7}")
    for name in t_old:
        a, b = np.load(old / f"{name}.npy"), np.load(new / f"{name}.npy")
        same = float(np.mean(a == b))
        ari = 1.0 if same == 1.0 else info_scores(contingency(a, b))["ari"]
        differ += same < 1.0
        print(f"{name:<28} {len(a):>8} {same:>8.5f} {ari:>7.4f} {t_old[name]:>7.2f} {t_new[name]:>7.2f}")
    print(
        f"{differ} of {len(t_old)} scans not identical; CPU s total old {sum(t_old.values()):.1f}, "
        f"new {sum(t_new[n] for n in t_old):.1f}"
    )
    return differ


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    lab = sub.add_parser("labels", help="segment every case with the lrgseg this interpreter imports")
    lab.add_argument("out", type=Path)
    lab.add_argument("--mosd", type=Path, help="the mOSD test folder (test0.ply ...)")
    lab.add_argument("--every", type=int, default=3, help="every n-th mOSD scan")
    lab.add_argument("--rooms", type=Path, help="a folder of room .ply files (0.1 m)")
    lab.add_argument("--outdoor", type=Path, help="a folder of outdoor .ply files (0.3 m)")
    cmp = sub.add_parser("compare", help="label agreement of two label folders")
    cmp.add_argument("old", type=Path)
    cmp.add_argument("new", type=Path)
    args = parser.parse_args()
    if args.command == "labels":
        write_labels(args.out, cases(args.mosd, args.rooms, args.outdoor, args.every))
    else:
        compare(args.old, args.new)


if __name__ == "__main__":
    main()
