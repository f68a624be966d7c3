"""Side-by-side benchmark: every method (and search strategy) on the same labelled scans, one table.

Each method runs in a fresh worker process (``spawn``), for two reasons: peak memory can then be
read from the operating system (``resource.getrusage(...).ru_maxrss`` of that process; Python's
``tracemalloc`` sees neither numpy's nor torch's native allocations, and psutil is not a
dependency), and one method's caches or allocator high-water mark cannot inflate the next one's.
Reported per method:

* ``seconds``: mean wall time of ``segment`` per scan (voxel thinning, features, growing, fill-in;
  reading the file and scoring excluded; for ``lrgnet`` the network is loaded before timing);
* ``peak_mib``: the worker's peak resident memory; ``extra_mib``: the part above the worker's
  footprint after imports (and model loading), i.e. what segmenting (and reading) the largest scan
  added.

Scores are :func:`lrgseg.metrics.evaluate_scan` per scan, averaged with every scan weighted
equally.  The voxel size is the given one or, per scan, the one ``segment`` would pick, and it is
passed explicitly so that growing and scoring use the same voxels, unless ``score_voxel_size`` fixes
the scoring voxels on their own: a dataset's protocol scores on its own voxels (mOSD: 5 mm) whatever
voxel size the segmenter grows on.
"""

from __future__ import annotations

import multiprocessing
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from .errors import InputError
from .metrics import METRICS, cloud_files, evaluate_scan, mean_row

#: Methods that take a search strategy; the others run once.
SEARCHED = ("lrgnet",)
#: Columns of the printed table after the method name.
COLUMNS = (*METRICS, *(f"all_{m}" for m in METRICS), "seconds", "peak_mib")


def maxrss_mib() -> float:
    """Peak resident memory of this process in MiB."""
    import resource

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 2**10  # bytes on macOS, KiB on Linux


def _segment_files(
    files: Sequence[Path],
    voxel_sizes: Sequence[float],
    method: str,
    search: str,
    options: dict,
    segment: Callable | None,
) -> dict:
    """Worker: segment every file with one method; labels, seconds per scan and memory."""
    from . import io

    if segment is None:
        from . import api

        segment = api.segment
        if method in SEARCHED:
            api.load_model(options.get("model"), options.get("device", "auto"))
    base = maxrss_mib()
    labels, seconds = [], []
    for path, size in zip(files, voxel_sizes):
        cloud = io.read(path)
        start = time.perf_counter()
        out = segment(cloud, voxel_size=size, method=method, search=search, **options)
        seconds.append(time.perf_counter() - start)
        labels.append(np.asarray(out, dtype=np.int32))
    return {"labels": labels, "seconds": seconds, "base_mib": base, "peak_mib": maxrss_mib()}


def _runs(methods: Sequence[str], searches: Sequence[str]) -> list[tuple[str, str, str]]:
    """(row name, method, search) for every method, one per search strategy where it applies."""
    runs = []
    for method in methods:
        if method in SEARCHED:
            runs += [(f"{method}/{s}", method, s) for s in searches]
        else:
            runs.append((method, method, searches[0] if searches else "greedy"))
    return runs


def _files(paths: str | Path | Sequence[str | Path]) -> list[Path]:
    items = [paths] if isinstance(paths, (str, Path)) else list(paths)
    files: list[Path] = []
    for item in map(Path, items):
        if not item.exists():
            raise InputError(f"{item}: no such file or folder")
        files += cloud_files(item) if item.is_dir() else [item]
    if not files:
        raise InputError("no scans to benchmark")
    return files


def benchmark(
    paths: str | Path | Sequence[str | Path],
    methods: Sequence[str],
    voxel_size: float | None = None,
    *,
    gt_field: str = "instance",
    searches: Sequence[str] = ("greedy",),
    device: str = "auto",
    seed: int = 0,
    model: str | Path | None = None,
    min_points: int | None = None,
    join_min_points: int | None = None,
    score_voxel_size: float | None = None,
    segment: Callable | None = None,
    isolate: bool = True,
    log: Callable[[str], None] | None = None,
) -> list[dict[str, object]]:
    """Run every method on every scan and score it against ``gt_field``.

    ``paths``: files and/or folders of labelled scans.  ``methods``: ``lrgnet`` (run once per entry
    of ``searches``) and baseline names (:data:`lrgseg.baselines.METHODS`).  ``segment`` replaces
    :func:`lrgseg.api.segment` (same signature; it must be a module-level function so that the
    worker process can import it).  ``isolate=False`` runs in this process (no memory figures).
    ``score_voxel_size``: score on one point per voxel of this size (default: the growing voxel).

    Returns flat rows: one per (method, scan) with ``method``, ``model`` (the network's name or path
    for ``lrgnet``, else None), ``scan``, the voxel sizes, the scores and ``seconds``,
    then one ``scan="mean"`` row per method that adds ``peak_mib`` and ``extra_mib``.
    """
    from . import io
    from .features import suggest_voxel_size

    files = _files(paths)
    truths, sizes = [], []
    for path in files:
        cloud = io.read(path)
        if gt_field not in cloud.fields:
            raise InputError(f"{path}: no field {gt_field!r} (fields: {', '.join(cloud.fields)})")
        xyz = cloud.local_xyz()
        sizes.append(voxel_size if voxel_size is not None else suggest_voxel_size(xyz[cloud.finite_mask()]))
        truths.append((xyz, np.asarray(cloud.fields[gt_field])))
    options = {"device": device, "seed": seed, "model": model, "min_points": min_points,
               "join_min_points": join_min_points}
    if segment is not None:
        options = {}  # a custom segmenter gets only the documented core arguments
    rows: list[dict[str, object]] = []
    for name, method, search in _runs(methods, searches):
        if log:
            log(f"{name}: {len(files)} scans")
        if isolate:
            with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
                result = pool.submit(_segment_files, files, sizes, method, search, options, segment).result()
        else:
            result = _segment_files(files, sizes, method, search, options, segment)
            result["peak_mib"] = result["base_mib"] = float("nan")
        network = ("default" if model is None else str(model)) if method in SEARCHED and segment is None else None
        scan_rows = []
        for path, (xyz, gt), size, labels, seconds in zip(
            files, truths, sizes, result["labels"], result["seconds"]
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
    from . import metrics

    metrics.print_table(metrics.table(summary_rows(rows), title, label="method", columns=COLUMNS), console)


__all__ = ["COLUMNS", "SEARCHED", "benchmark", "print_table", "summary_rows"]
