"""``lrgseg segment``: label every point of each input with an instance id and write a copy with that field."""

from __future__ import annotations

import logging
import os
import signal
import time
import warnings
from collections import deque
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import active_children, get_context
from pathlib import Path
from typing import Annotated

import typer

from lrgseg import io as lio
from lrgseg.cli.common import (
    ColumnsOption,
    QuietOption,
    Terminated,
    app,
    check_inputs,
    check_point_outputs,
    error_line,
    expand_folders,
    flag_message,
    for_each,
    guarded,
    plain_stem,
    plan_outputs,
    plan_previews,
    stderr,
    stop_on_signals,
    warning_line,
    with_segment_options,
)
from lrgseg.errors import LrgsegError
from lrgseg.io.outputs import check_outputs, new_folders
from lrgseg.pipeline import GROUND_LOG, VOXEL_LOG, Segmenter, SegmentOptions
from lrgseg.provenance import record, sidecar_for
from lrgseg.scale import tiled as scale
from lrgseg.scale.binning import finite_bounds


@app.command()
@guarded
@with_segment_options()
def segment(
    inputs: Annotated[
        list[Path],
        typer.Argument(
            help="Point files and/or folders of them to segment (in one run; those that fit in memory side by side)."
        ),
    ],
    output: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            help="Output file (one input) or folder (outputs keep the input names). Default: NAME.lrgseg.EXT beside "
            "each input.",
        ),
    ] = None,
    field: Annotated[
        str, typer.Option("--field", help="Name of the label field (e.g. ClusterID for PDAL).")
    ] = "instance",
    force: Annotated[
        bool,
        typer.Option("--force", "-f", help="Replace existing outputs, and replace an input field named like --field."),
    ] = False,
    preview: Annotated[
        Path | None,
        typer.Option(
            "--preview",
            help="Also draw each result (top and oblique view, axes in file units, a scale bar): a "
            ".png file for one input, a folder (NAME.png each) for several.",
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            min=1,
            help="Processes segmenting files or tiles at once (default: every core).",
        ),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            help="Run the tiles as Dask tasks: 'local' (a LocalCluster of --workers processes) or a "
            "scheduler address, e.g. tcp://HOST:8786 (the folder of the output must be on storage "
            "every worker can read).",
        ),
    ] = None,
    catalog: Annotated[
        bool,
        typer.Option(
            "--catalog",
            help="Treat the LAS/LAZ inputs as adjacent tiles of one merge: buffers reach into "
            "neighbouring files and instance ids are unique across all of them.",
        ),
    ] = False,
    quiet: QuietOption = False,
    columns: ColumnsOption = None,
    *,
    options: SegmentOptions,
) -> None:
    """Label every point with an instance id (int32, -1 = none) and write a copy of each input with that field.

    Withheld points and noise (classes 7, 18) take no part and are labelled -1 (see --ignore-classes).
    The output records how it was made (version, network, search, seed, voxel size; see lrgseg info).
    Every input field is kept bit for bit. Inputs are never overwritten; existing outputs, and inputs that
    already have the label field, are refused without --force. A missing input or an existing output
    stops the run before any file is read; an input that proves bad prints one line and the others
    still run. Files that fit in memory run side by side on every core, each with the labels it gets
    alone; files too big for one pass are tiled (LAS/LAZ streamed in chunks) without --tile-size.
    Exit status: 0 done, 2 bad usage or input, 1 unexpected error.
    """
    lio.check_field_name(field)
    if scheduler is not None and scheduler != "local" and "://" not in scheduler:
        raise LrgsegError(f"--scheduler {scheduler!r}: use 'local' or a Dask scheduler address like tcp://HOST:8786")
    if catalog and any(lio.format_of(src) != "las" for src in inputs):
        raise LrgsegError("--catalog takes LAS/LAZ files only")
    workers = workers or scale.default_workers()
    auto = options.tile_size != 0
    if columns is not None:
        lio.parse_columns(columns)
    inputs = expand_folders(inputs)
    check_inputs(inputs)
    outputs, folder = plan_outputs(inputs, output)
    new_folder = folder if folder is not None and not folder.exists() else None
    # the provenance sidecars are outputs too: one check for both (existing ones all named at once)
    sidecars = [s for s in map(sidecar_for, outputs) if s is not None]
    check_point_outputs(inputs, outputs, force, new_folder, also=sidecars)
    previews, preview_folder = plan_previews(preview, [plain_stem(dst) for dst in outputs])
    if previews is not None:
        check_outputs(inputs, previews, force=force, new_folder=preview_folder)
    segmenter = Segmenter(options)

    def job(k: int) -> _File:
        preview_k = None if previews is None else previews[k]
        return _File(k, len(inputs), inputs[k], outputs[k], preview_k, field, force, columns, quiet)

    def streamed(indices: list[int], tiles: Segmenter, headers: list) -> None:
        start = time.perf_counter()
        unit = lio.las.linear_unit(headers[0])
        if not quiet:
            points = sum(int(h.point_count) for h in headers)
            stderr.print(
                f"lrgseg: {', '.join(str(inputs[k]) for k in indices)}: {points:,} points in tiles of "
                f"{_tiles(tiles.options, unit)}, {workers} worker(s)"
                f"{f', Dask {scheduler}' if scheduler else ''}"
            )
        with _RunReport(unit, None if quiet else stderr.print) as chosen:
            summary = scale.segment_las(
                [inputs[k] for k in indices],
                [outputs[k] for k in indices],
                headers,
                tiles,
                field=field,
                workers=workers,
                scheduler=scheduler,
                progress=not quiet,
                provenance=lambda voxel: record(
                    tiles.options, voxel_size=voxel, unit=unit, field=field, ground=chosen.ground
                ),
                replace=force,
            )
        for k, (count, unlabelled) in zip(indices, summary):
            if not quiet:
                stderr.print(_done_line(job(k), count, unlabelled, start))

    def announce(picked: Segmenter) -> Segmenter:
        if picked.profile is not None and not quiet:
            stderr.print(f"lrgseg: model auto: {picked.profile.reason}")
        return picked

    def one(k: int, src: Path) -> None:
        if lio.format_of(src) == "las" and previews is None:  # streamed when tiled: the header says how big
            header = scale.las_headers([src], field, force)[0]
            tiles = scale.choose_tiling(
                segmenter.picked(scale.header_profile([header])),
                int(header.point_count),
                header.mins,
                header.maxs,
                workers,
                auto=auto,
                tiled=scheduler is not None,
            )
            if tiles.options.tiled:
                return streamed([k], announce(tiles), [header])
        _segment_file(job(k), segmenter, stderr.print, workers=workers, scheduler=scheduler, auto=auto)

    with new_folders(new_folder, preview_folder):
        if catalog:
            headers = scale.las_headers(inputs, field, force)
            lo, hi = scale.header_extent(headers)
            picked = announce(segmenter.picked(scale.header_profile(headers)))
            tiles = scale.choose_tiling(
                picked, sum(int(h.point_count) for h in headers), lo, hi, workers, auto=auto, tiled=True
            )
            streamed(list(range(len(inputs))), tiles, headers)
            return

        side_by_side = workers > 1 and len(inputs) > 1 and scheduler is None and not options.tiled
        beside = _small_files(inputs, workers) if side_by_side else []
        if len(beside) < 2:
            beside = []
        failed = bool(beside) and _segment_beside(segmenter, [job(k) for k in beside], workers)
        rest = [k for k in range(len(inputs)) if k not in set(beside)]
        for_each([inputs[k] for k in rest], lambda i, src: one(rest[i], src), failed=failed)


@dataclass(frozen=True)
class _File:
    """One input, its output and how to write it: what a helper process needs to segment it."""

    k: int
    total: int
    src: Path
    dst: Path
    preview: Path | None
    field: str
    force: bool
    columns: str | None
    quiet: bool


def _segment_file(
    job: _File,
    segmenter: Segmenter,
    say: Callable[[str], object],
    *,
    workers: int = 1,
    scheduler: str | None = None,
    auto: bool = True,
    progress: bool = True,
) -> None:
    """Read, segment (tiled where the cloud is too big for one pass) and write one input, telling
    ``say`` what it does."""
    start = time.perf_counter()
    cloud = lio.read(job.src, columns=job.columns)
    lio.check_writable(cloud, job.dst, job.field, replace_field=job.force)
    unit = lio.linear_unit(cloud)
    picked = segmenter.for_cloud(cloud)
    tiles = scale.choose_tiling(
        picked, len(cloud), *finite_bounds(cloud.xyz), workers, auto=auto, tiled=scheduler is not None
    )
    if not job.quiet:
        how = (f", tiles of {_tiles(tiles.options, unit)}, {workers} worker(s)") if tiles.options.tiled else ""
        say(f"lrgseg: [{job.k + 1}/{job.total}] {job.src}: {len(cloud):,} point{'s' * (len(cloud) != 1)}{how}")
        if picked.profile is not None:
            say(f"lrgseg: model auto: {picked.profile.reason}")
    with _RunReport(unit, None if job.quiet else say) as chosen:
        run = {"workers": workers, "scheduler": scheduler, "scratch": job.dst.parent} if tiles.options.tiled else {}
        labels = tiles.segment(cloud, progress=progress and not job.quiet, **run)
    made = record(tiles.options, voxel_size=chosen.voxel_size, unit=unit, field=job.field, ground=chosen.ground)
    written = {"field": job.field, "replace_field": job.force, "replace": job.force, "provenance": made}
    lio.write(cloud, job.dst, labels=labels, **written)
    if job.preview is not None:
        from lrgseg.evaluation.preview import render_preview

        try:
            render_preview(cloud.xyz, labels, job.preview, title=job.dst.name, unit=unit, replace=job.force)
        except BaseException:  # a file is done with both of its outputs or with neither
            for made in (job.dst, sidecar_for(job.dst)):
                if made is not None:
                    made.unlink(missing_ok=True)
            raise
    if not job.quiet:
        say(_done_line(job, int(labels.max(initial=-1)) + 1, int((labels < 0).sum()), start))


def _done_line(job: _File, count: int, unlabelled: int, start: float) -> str:
    return (
        f"lrgseg: [{job.k + 1}/{job.total}] {job.dst}: {count:,} instance{'s' * (count != 1)}, "
        f"{unlabelled:,} unlabelled point{'s' * (unlabelled != 1)}, {time.perf_counter() - start:.1f} s"
    )


#: the fewest bytes a point takes in a file of each format (LAS/LAZ headers count their points)
MIN_BYTES_PER_POINT = {"ply": 12, "npy": 12, "npz": 2, "txt": 6}


def _small_files(inputs: list[Path], workers: int) -> list[int]:
    """The inputs that ``workers`` processes can segment in one pass each at the same time within
    the memory budget (LAS/LAZ by the point count of their header, others by their size on disk)."""
    small = []
    for k, src in enumerate(inputs):
        fmt = lio.format_of(src)
        try:
            if fmt == "las":
                points = int(lio.las_header(src)[0].point_count)
            else:
                points = src.stat().st_size // MIN_BYTES_PER_POINT[fmt]
        except (LrgsegError, OSError):
            continue  # segmented on its own, where its error is told
        if scale.fits_beside(points, workers):
            small.append(k)
    return small


def _segment_beside(segmenter: Segmenter, jobs: list[_File], workers: int) -> bool:
    """Segment ``jobs`` in this process and in ``workers - 1`` helper processes at once (files are
    independent: each gets the labels it gets alone), printing each file's lines when it is done;
    True if any failed. A signal or an unexpected error stops the helpers, and their unfinished
    outputs are removed as this process's are."""
    queue = deque(jobs)
    failed = False
    with ProcessPoolExecutor(workers - 1, mp_context=get_context("spawn"), initializer=_helper_started) as pool:
        pending: set = set()

        def top_up() -> None:  # two queued per helper, so that none waits for this process's file
            while queue and len(pending) < 2 * (workers - 1):
                # helpers take from the end of the batch, this process from the start
                pending.add(pool.submit(_in_helper, queue.pop(), segmenter.options))

        def show(done) -> None:
            nonlocal failed
            for future in done:
                pending.discard(future)
                failed |= _tell(future.result())

        try:
            top_up()
            while queue:
                failed |= _tell(_in_helper(queue.popleft(), segmenter=segmenter))
                show([f for f in pending if f.done()])
                top_up()
            while pending:
                show(wait(pending, return_when=FIRST_COMPLETED)[0])
        except BaseException:
            for helper in active_children():
                helper.terminate()
            for future in pending:  # files the helpers finished are complete: their lines still count
                if future.done() and not future.cancelled() and future.exception() is None:
                    _tell(future.result())
            raise
    return failed


def _helper_started() -> None:
    """A helper leaves Ctrl-C to the batch's process, which stops it with SIGTERM; idle, it just
    ends, busy, it unwinds its file first (removing the unfinished output) and ends quietly."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop_on_signals(_helper_stop)


_BUSY = {"on": False}


def _helper_stop(signum: int, _frame) -> None:
    if not _BUSY["on"]:
        os._exit(128 + signum)
    raise Terminated(signum)


def _in_helper(job: _File, options: SegmentOptions | None = None, *, segmenter: Segmenter | None = None) -> list:
    """:func:`_segment_file` with its lines, warnings and error kept as ("say" | "warning" | "error",
    text) records to print where the batch is reported (in a helper: ``options``; here: ``segmenter``)."""
    told: list[tuple[str, str]] = []
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        warnings.showwarning = lambda message, *_, **__: told.append(("warning", str(message)))
        _BUSY["on"] = segmenter is None
        try:
            _segment_file(job, segmenter or Segmenter(options), lambda line: told.append(("say", line)), progress=False)
        except LrgsegError as exc:
            told.append(("error", flag_message(exc)))
        except Terminated as exc:  # a helper stopped by the batch: its outputs are unwound, nothing to tell
            if segmenter is not None:
                raise
            os._exit(128 + exc.signum)
        finally:
            _BUSY["on"] = False
    return told


def _tell(told: list) -> bool:
    """Print what :func:`_in_helper` kept; True if the file failed."""
    for kind, text in told:
        if kind == "say":
            stderr.print(text)
        else:
            (error_line if kind == "error" else warning_line)(text)
    return any(kind == "error" for kind, _ in told)


def _tiles(options: SegmentOptions, unit: str | None) -> str:
    """``1200 ft (buffer 240 ft)``, ``30 (buffer 6; file units)``: the tiling in the file's unit."""
    from lrgseg.units import length

    if unit is None:
        return f"{options.tile_size:g} (buffer {options.tile_buffer:g}; file units)"
    return f"{length(options.tile_size, unit)} (buffer {length(options.tile_buffer, unit)})"


class _RunReport(logging.Handler):
    """Catches the voxel size the segmentation resolves (:data:`lrgseg.pipeline.VOXEL_LOG`) and how
    the ground became one instance (:data:`lrgseg.pipeline.GROUND_LOG`), and tells ``say`` (None:
    nobody) in the file's unit as soon as they are known."""

    def __init__(self, unit: str | None, say: Callable[[str], object] | None) -> None:
        super().__init__(logging.INFO)
        self.unit, self.say, self.voxel_size, self.ground = unit, say, None, None

    def emit(self, record: logging.LogRecord) -> None:
        from lrgseg.units import length

        if record.name == GROUND_LOG.name:
            self.ground = record.kind
            if self.say is not None:
                grows = "--no-ground-instance grows it"
                self.say(f"lrgseg: ground: {record.points:,} points {record.how}, one instance ({grows})")
            return
        self.voxel_size = getattr(record, "voxel_size", None)
        if self.say is not None and self.voxel_size is not None:
            how = getattr(record, "how", "as given")
            unit = f" ({self.unit})" if self.unit and self.unit not in ("metre", "foot") else ""
            self.say(f"lrgseg: voxel size {length(self.voxel_size, self.unit)}{unit}, {how}")

    def __enter__(self) -> _RunReport:
        for log in (VOXEL_LOG, GROUND_LOG):
            log.addHandler(self)
            log.setLevel(logging.INFO)
        return self

    def __exit__(self, *_: object) -> None:
        for log in (VOXEL_LOG, GROUND_LOG):
            log.removeHandler(self)
