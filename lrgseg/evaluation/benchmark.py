"""Side-by-side benchmark: every method (and search strategy) on the same labelled scans, one table.

Each method runs in a fresh worker process (``spawn``), for two reasons: peak memory can then be
read from the operating system (``resource.getrusage(...).ru_maxrss`` of that process; Python's
``tracemalloc`` sees neither numpy's nor torch's native allocations, and psutil is not a
dependency), and one method's caches or allocator high-water mark cannot inflate the next one's.
Reported per method:

* ``seconds``: mean wall time of ``Segmenter.segment`` per scan (voxel thinning, features, growing, join, fill-in;
  reading the file and scoring excluded; for ``lrgnet`` the network is loaded before timing);
* ``peak_mib``: the worker's peak resident memory; ``extra_mib``: the part above the worker's
  footprint after imports (and model loading), i.e. what segmenting (and reading) the largest scan
  added.

Scores are :func:`lrgseg.evaluation.scores.evaluate_scan` per scan, averaged with every scan weighted
equally.  The voxel size is the given one or, per scan, the one ``segment`` would pick, and it is
passed explicitly so that growing and scoring use the same voxels, unless ``score_voxel_size`` fixes
the scoring voxels on their own: a dataset's protocol scores on its own voxels (mOSD: 5 mm) whatever
voxel size the segmenter grows on.
"""

from __future__ import annotations

import multiprocessing
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from lrgseg.errors import InputError
from lrgseg.evaluation import report
from lrgseg.evaluation.scores import METRICS, evaluate_scan, mean_row
from lrgseg.io import point_files, read
from lrgseg.pipeline import Segmenter

#: Methods that take a search strategy; the others run once.
SEARCHED = ("lrgnet",)
#: Columns of the printed table after the method name.
COLUMNS = (*METRICS, *(f"all_{m}" for m in METRICS), "seconds", "peak_mib")


def maxrss_mib() -> float:
    """Peak resident memory of this process in MiB."""
    import resource

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 2**10  # bytes on macOS, KiB on Linux


def _segment_files(files: Sequence[Path], voxel_sizes: Sequence[float], segmenter: Segmenter) -> dict:
    """Worker: segment every file with one segmenter; labels, seconds per scan and memory."""
    base = None
    labels, seconds = [], []
    for path, size in zip(files, voxel_sizes):
        cloud = read(path)
        at_size = segmenter.replace(voxel_size=size)
        at_size.for_cloud(cloud).network  # noqa: B018 - load the network (once per process) before timing
        base = maxrss_mib() if base is None else base
        start = time.perf_counter()
        out = at_size.segment(cloud)
        seconds.append(time.perf_counter() - start)
        labels.append(np.asarray(out, dtype=np.int32))
    return {"labels": labels, "seconds": seconds, "base_mib": base, "peak_mib": maxrss_mib()}


def segmenters_for(
    methods: Sequence[str], searches: Sequence[str] = ("greedy",), **options: object
) -> dict[str, Segmenter]:
    """One named segmenter per method, and per search strategy for the methods that search
    (``lrgnet/greedy``, ``lrgnet/beam-np``, ..., ``smoothness``); ``options`` are shared."""
    runs: dict[str, Segmenter] = {}
    for method in methods:
        if method in SEARCHED:
            for search in searches:
                runs[f"{method}/{search}"] = Segmenter(method=method, search=search, **options)
        else:
            runs[method] = Segmenter(method=method, **options)
    return runs


def scan_files(paths: str | Path | Sequence[str | Path]) -> list[Path]:
    """The scans named by files and/or folders (a folder's point files sorted by name)."""
    items = [paths] if isinstance(paths, (str, Path)) else list(paths)
    files: list[Path] = []
    for item in map(Path, items):
        if not item.exists():
            raise InputError(f"{item}: no such file or folder")
        files += point_files(item) if item.is_dir() else [item]
    if not files:
        raise InputError("no scans to benchmark")
    return files


def benchmark(
    paths: str | Path | Sequence[str | Path],
    segmenters: Mapping[str, Segmenter],
    *,
    gt_field: str = "instance",
    score_voxel_size: float | None = None,
    isolate: bool = True,
    log: Callable[[str], None] | None = None,
) -> list[dict[str, object]]:
    """Run every named segmenter (:func:`segmenters_for`) on every scan and score it against ``gt_field``.

    ``paths``: files and/or folders of labelled scans.  Each scan grows on the segmenter's voxel
    size or, when it has none, on the one it would pick for that scan.  ``isolate=False`` runs in
    this process (no memory figures).  ``score_voxel_size``: score on one point per voxel of this
    size (default: the growing voxel).

    Returns flat rows: one per (segmenter, scan) with ``method``, ``model`` (the network's name or
    path for ``lrgnet``, else None), ``scan``, the voxel sizes, the scores and ``seconds``, then one
    ``scan="mean"`` row per segmenter that adds ``peak_mib`` and ``extra_mib``.
    """
    files = scan_files(paths)
    clouds = [read(path) for path in files]
    truths = [cloud.require_field(gt_field) for cloud in clouds]
    points = [cloud.local_xyz() for cloud in clouds]
    rows: list[dict[str, object]] = []
    for name, segmenter in segmenters.items():
        options = segmenter.options
        sizes = [
            segmenter.for_cloud(cloud).voxel_size_for(path.name, lambda c=cloud: c.local_xyz()[c.finite_mask()])
            for path, cloud in zip(files, clouds)
        ]
        if log:
            log(f"{name}: {len(files)} scans")
        if isolate:
            with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
                result = pool.submit(_segment_files, files, sizes, segmenter).result()
        else:
            result = _segment_files(files, sizes, segmenter)
            result["peak_mib"] = result["base_mib"] = float("nan")
        network = options.model if options.method in SEARCHED else None
        scan_rows = []
        for path, xyz, gt, size, labels, seconds in zip(
            files, points, truths, sizes, result["labels"], result["seconds"]
        ):
            scored = score_voxel_size or size
            scan_rows.append(
                {
                    "method": name,
                    "model": network,
                    "scan": path.stem,
                    **evaluate_scan(xyz, gt, labels, scored),
                    "voxel_size": size,
                    "score_voxel_size": scored,
                    "seconds": seconds,
                }
            )
        summary = {
            "method": name,
            "model": network,
            **mean_row(scan_rows),
            "peak_mib": result["peak_mib"],
            "extra_mib": result["peak_mib"] - result["base_mib"],
        }
        rows += scan_rows + [summary]
    return rows


def summary_rows(rows: Sequence[dict[str, object]]) -> list[dict[str, object]]:
    """The per-method mean rows of :func:`benchmark`'s output."""
    return [r for r in rows if r.get("scan") == "mean"]


def print_table(rows: Sequence[dict[str, object]], title: str | None = None, console=None) -> None:
    """One table: a row per method with every score, seconds per scan and peak memory."""
    report.print_table(report.table(summary_rows(rows), title, label="method", columns=COLUMNS), console)


__all__ = ["COLUMNS", "SEARCHED", "benchmark", "maxrss_mib", "print_table", "segmenters_for", "summary_rows"]
