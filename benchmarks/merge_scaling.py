"""How `lrgseg segment` scales on real airborne LiDAR merges: time, points/s, peak memory, instances.

Builds merges of about the requested sizes from copies of a real LAS/LAZ sample laid side by side
(default: laspy's autzen_trim.laz, 110,000 points, from ../shared/data) and runs the command line
on each with default flags, once per method, in one run so that the figures compare.  Peak memory
is the largest sum of resident memory over the command's whole process tree (its tile workers
included), sampled every 0.1 s from /proc (Linux); CPU seconds are the whole tree's (user + system),
which on a machine shared with other work say more than the wall time.

    python benchmarks/merge_scaling.py --points 1e6,1e7 --methods lrgnet,smoothness --work /tmp/merges
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import laspy
import numpy as np

from lrgseg.scale.merge import tile_copies

SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "data" / "las" / "autzen_trim.laz"


def _tree_rss(root: int) -> int:
    """Resident bytes of ``root`` and all its descendants."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        pid = int(entry)
        children.setdefault(int(fields[1]), []).append(pid)
        rss[pid] = int(fields[21]) * os.sysconf("SC_PAGE_SIZE")
    total, stack = 0, [root]
    while stack:
        pid = stack.pop()
        total += rss.get(pid, 0)
        stack.extend(children.get(pid, []))
    return total


def run_measured(command: list[str]) -> tuple[float, float, int, int]:
    """(wall seconds, CPU seconds of the whole tree, peak tree RSS bytes, exit status) of ``command``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.Popen(command)
    peak = 0
    while proc.poll() is None:
        peak = max(peak, _tree_rss(proc.pid))
        time.sleep(0.1)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)  # workers are waited for by their parent
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return wall, cpu, peak, proc.returncode


def instances(path: Path) -> int:
    """Distinct instance ids in a labelled LAS/LAZ file, read in chunks."""
    seen: set[int] = set()
    with laspy.open(path) as reader:
        for points in reader.chunk_iterator(1 << 20):
            seen.update(np.unique(np.asarray(points["instance"])).tolist())
    seen.discard(-1)
    return len(seen)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", default="1e6,1e7", help="Comma-separated merge sizes (rounded to copies).")
    parser.add_argument("--methods", default="lrgnet,smoothness")
    parser.add_argument("--sample", type=Path, default=SAMPLE)
    parser.add_argument("--work", type=Path, required=True, help="Folder for the merges and outputs.")
    parser.add_argument("--extra", default="", help="Extra lrgseg segment options, e.g. '--workers 1'.")
    args = parser.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    per_copy = laspy.open(args.sample).header.point_count
    cores = len(os.sched_getaffinity(0))
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")), "?")
    memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2**30
    print(f"machine: {cpu}, {cores} cores, {memory:.0f} GiB; load average at start {os.getloadavg()}")
    print(
        f"{'points':>12} {'method':>11} {'wall s':>8} {'CPU s':>8} {'points/s':>10} {'peak MiB':>9} "
        f"{'instances':>9} {'load':>5}"
    )
    for target in (float(p) for p in args.points.split(",")):
        side = max(1, round(math.sqrt(target / per_copy)))
        nx, ny = side, max(1, round(target / per_copy / side))
        merge = args.work / f"merge_{nx}x{ny}.laz"
        if not merge.exists():
            tile_copies(args.sample, merge, nx, ny)
        points = per_copy * nx * ny
        for method in args.methods.split(","):
            out = args.work / f"merge_{nx}x{ny}.{method}.laz"
            command = [
                str(Path(sys.executable).parent / "lrgseg"),
                "segment",
                str(merge),
                "-o",
                str(out),
                "--method",
                method,
                "-f",
                "-q",
                *args.extra.split(),
            ]
            wall, cpu, peak, code = run_measured(command)
            if code:
                print(f"{points:>12,} {method:>11} failed with exit status {code}", flush=True)
                continue
            print(
                f"{points:>12,} {method:>11} {wall:>8.1f} {cpu:>8.1f} {points / wall:>10,.0f} "
                f"{peak / 2**20:>9,.0f} {instances(out):>9,} {os.getloadavg()[0]:>5.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
