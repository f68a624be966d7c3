"""The ``lrgseg`` command line: ``info``, ``convert``, ``segment`` (and the subcommands registered below).

Exit status: 0 success, 2 bad usage or bad input (one line ``lrgseg: error: ...`` on stderr, no
traceback), 1 anything else (one line and a hint to rerun with ``--debug`` or ``LRGSEG_DEBUG=1``).
Every option is checked before any file is read, so a typo never costs a long run.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console

from lrgseg import __version__
from lrgseg import io as lio
from lrgseg.errors import InputError, LrgsegError, OutputError

try:  # typer >= 0.22 vendors click; older versions use the click package
    from typer._click import exceptions as click_exceptions
except ImportError:  # pragma: no cover - depends on the installed typer
    from click import exceptions as click_exceptions

app = typer.Typer(
    name="lrgseg",
    help="Class-agnostic instance segmentation of point clouds by learned region growing (LRGNet).",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
    context_settings={"help_option_names": ["-h", "--help"]},
)
stderr = Console(stderr=True, highlight=False, soft_wrap=True, markup=False)
_DEBUG = {"on": False}

F = TypeVar("F", bound=Callable[..., Any])


def _debug() -> bool:
    return _DEBUG["on"] or os.environ.get("LRGSEG_DEBUG", "") not in ("", "0")


def error_line(message: str) -> None:
    """Print ``lrgseg: error: <message>`` as one plain line on stderr."""
    print(f"lrgseg: error: {' '.join(str(message).split())}", file=sys.stderr, flush=True)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"lrgseg: warning: {' '.join(str(message).split())}", file=sys.stderr, flush=True)


def guarded(command: F) -> F:
    """Decorate a command so ``LrgsegError`` exits 2 and anything unexpected exits 1, each with one line.

    Warnings are shown as ``lrgseg: warning: ...`` lines. Use it under ``@app.command()`` for every
    subcommand: ``@app.command()`` / ``@guarded`` / ``def evaluate(...)``.
    """

    @functools.wraps(command)
    def run(*args: Any, **kwargs: Any) -> Any:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            warnings.showwarning = _show_warning
            try:
                return command(*args, **kwargs)
            except (typer.Exit, typer.Abort, click_exceptions.ClickException):
                raise
            except LrgsegError as exc:
                error_line(str(exc))
                raise typer.Exit(2) from None
            except KeyboardInterrupt:
                error_line("interrupted")
                raise typer.Exit(130) from None
            except Exception as exc:
                if _debug():
                    raise
                error_line(f"unexpected {type(exc).__name__}: {exc} "
                           "(rerun with 'lrgseg --debug ...' or LRGSEG_DEBUG=1 for the traceback)")
                raise typer.Exit(1) from None

    return run  # type: ignore[return-value]


def for_each(paths: Sequence[Path], work: Callable[[int, Path], None]) -> None:
    """Run ``work`` on every path; a bad file prints its line and the rest go on; exit 2 if any failed."""
    failed = 0
    for k, path in enumerate(paths):
        try:
            work(k, path)
        except LrgsegError as exc:
            error_line(str(exc))
            failed += 1
    if failed:
        raise typer.Exit(2)


def _version(value: bool) -> None:
    if value:
        print(f"lrgseg {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show the full traceback of unexpected errors.")] = False,
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    _DEBUG["on"] = debug
    if not _debug():  # laspy logs read errors itself; the one-line error we print says it all
        logging.getLogger("laspy").addHandler(logging.NullHandler())
        logging.getLogger("laspy").propagate = False


# --- shared options and checks ------------------------------------------------------------------

ColumnsOption = Annotated[str | None, typer.Option(
    "--columns", help="Column names of .npy/.txt tables: letters x y z r g b i and _ (kept as is), e.g. xyzrgb, "
                      "or comma-separated names.")]
QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars or messages (errors still shown).")]
MinPointsOption = Annotated[int | None, typer.Option(
    "--min-points", min=0, help="Segments of at most this many voxel points are merged into their neighbours "
                                "(default: the network's own, 10 for default and 40 for rgbd; 0 keeps every segment).")]
JoinMinPointsOption = Annotated[int | None, typer.Option(
    "--join-min-points", min=0, help="After growing, join touching segments of at least this many voxel points "
                                     "that the network would grow into each other (default: the network's own, "
                                     "0 (never) for default and 2000 for rgbd).")]


def _check_inputs(paths: Sequence[Path]) -> None:
    for path in paths:
        lio.format_of(path)
        if not path.exists():
            raise InputError(f"{path}: no such file")
        if path.is_dir():
            raise InputError(f"{path}: is a folder, not a point file")


def _same_file(a: Path, b: Path) -> bool:
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def _check_output(src: Path, dst: Path, force: bool) -> None:
    lio.format_of(dst)
    if _same_file(src, dst):
        raise OutputError(f"{dst}: is the input file; lrgseg never overwrites its input")
    if dst.is_dir():
        raise OutputError(f"{dst}: is a folder")
    if dst.exists() and not force:
        raise OutputError(f"{dst}: already exists (use --force to replace it)")
    if not dst.parent.is_dir():
        raise OutputError(f"{dst}: output folder {dst.parent} does not exist")
    if not os.access(dst.parent, os.W_OK):
        raise OutputError(f"{dst}: output folder {dst.parent} is not writable")


def default_output(src: Path) -> Path:
    """``NAME.lrgseg.EXT`` beside the input (``.copc`` dropped: the output is plain LAZ)."""
    stem = src.stem[:-5] if src.stem.lower().endswith(".copc") else src.stem
    return src.with_name(f"{stem}.lrgseg{src.suffix}")


def plan_outputs(inputs: Sequence[Path], output: Path | None) -> tuple[list[Path], Path | None]:
    """Where each input's labelled file goes, and the output folder when ``-o`` names one."""
    if output is None:
        return [default_output(src) for src in inputs], None
    # a folder: an existing one, several inputs, or a new name without extension (`-o results/`)
    as_dir = output.is_dir() or len(inputs) > 1 or (not output.exists() and not output.suffix)
    if not as_dir:
        return [output], None
    if output.exists() and not output.is_dir():
        raise OutputError(f"{output}: -o must be a folder when several inputs are given")
    outs = [output / src.name for src in inputs]
    seen: dict[Path, Path] = {}
    for src, dst in zip(inputs, outs):
        if dst in seen:
            raise OutputError(f"{seen[dst]} and {src} would both be written to {dst}")
        seen[dst] = src
    return outs, output


# --- info -----------------------------------------------------------------------------------------

def _human_info(info: dict) -> str:
    lines = [f"{info['path']}: {info['format'].upper()}, {info['points']:,} points"]
    las = info.get("las")
    if las:
        lines[0] += (f", LAS {las['version']} point format {las['point_format']}"
                     f"{' COPC' if las['copc'] else ''}{' (compressed)' if las['compressed'] else ''}")
    ply = info.get("ply")
    if ply:
        lines[0] += f", {ply['encoding']}"
    if info["bounds"]:
        lo, hi = info["bounds"]["min"], info["bounds"]["max"]
        lines.append("  bounds     " + "  ".join(f"{a} {lo[k]:.10g} .. {hi[k]:.10g}" for k, a in enumerate("xyz")))
    if info["non_finite_points"]:
        lines.append(f"  non-finite {info['non_finite_points']:,} points with NaN/Inf coordinates")
    lines.append(f"  crs        {info['crs'] or '(none)'}")
    lines.append(f"  colour     {'yes' if info['color'] else 'no'}    intensity {'yes' if info['intensity'] else 'no'}")
    lines.append("  fields     " + ", ".join(f"{name} {dtype}" for name, dtype in info["fields"].items()))
    if las:
        lines.append(f"  scales     {las['scales']}  offsets {las['offsets']}")
        lines.append(f"  vlrs       {', '.join(las['vlrs']) or '(none)'}")
        if las["evlrs"]:
            lines.append(f"  evlrs      {', '.join(las['evlrs'])}")
    return "\n".join(lines)


@app.command()
@guarded
def info(
    files: Annotated[list[Path], typer.Argument(help="Point files (.ply .las .laz .npy .npz .txt .xyz .pts).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON list, one object per file.")] = False,
    columns: ColumnsOption = None,
) -> None:
    """Show points, fields and their types, bounds, CRS, colour and intensity of each file."""
    if columns is not None:
        lio.parse_columns(columns)
    results: list[dict] = []

    def one(_: int, path: Path) -> None:
        described = lio.describe(lio.read(path, columns=columns))
        if as_json:
            results.append(described)
        else:
            print(_human_info(described), flush=True)

    try:
        for_each(files, one)
    finally:
        if as_json:
            print(json.dumps(results, indent=2))


# --- convert --------------------------------------------------------------------------------------

@app.command()
@guarded
def convert(
    src: Annotated[Path, typer.Argument(help="Input point file.")],
    dst: Annotated[Path, typer.Argument(help="Output file; its extension picks the format.")],
    force: Annotated[bool, typer.Option("--force", "-f", help="Replace DST if it exists.")] = False,
    columns: ColumnsOption = None,
    quiet: QuietOption = False,
) -> None:
    """Convert between formats, keeping every field (same format: an exact copy, re-encoded)."""
    if columns is not None:
        lio.parse_columns(columns)
    _check_inputs([src])
    _check_output(src, dst, force)
    start = time.perf_counter()
    cloud = lio.read(src, columns=columns)
    lio.write(cloud, dst)
    if not quiet:
        stderr.print(f"lrgseg: {src} -> {dst}: {len(cloud):,} points, {time.perf_counter() - start:.2f} s")


# --- segment --------------------------------------------------------------------------------------

class Search(str, Enum):
    greedy = "greedy"
    restart_np = "restart-np"
    restart_ml = "restart-ml"
    beam_np = "beam-np"
    beam_ml = "beam-ml"


class Device(str, Enum):
    auto = "auto"
    cpu = "cpu"
    cuda = "cuda"


MODEL_HELP = "Network: a bundled one, 'default' or 'rgbd' (RGB-D camera scans), or a .pt from lrgseg train."


def _known_methods() -> tuple[str, ...]:
    try:
        from lrgseg.baselines import METHODS
    except ImportError:
        METHODS = ()
    return ("lrgnet", *METHODS)


def _check_length(option: str, value: float | None) -> None:
    """Refuse a length option (file units) that is given but not a positive finite number."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise LrgsegError(f"{option} {value}: must be a positive number of metres (file units)")


def _check_segment_options(voxel_size: float | None, field: str, columns: str | None, model: Path | None,
                           device: Device, seed: int, method: str) -> None:
    known = _known_methods()
    if method not in known:
        raise LrgsegError(f"--method {method!r}: unknown; choose from {', '.join(known)}")
    _check_length("--voxel-size", voxel_size)
    if seed < 0:
        raise LrgsegError(f"--seed {seed}: must be >= 0")
    lio.check_field_name(field)
    if columns is not None:
        lio.parse_columns(columns)
    from lrgseg.api import BUNDLED_MODELS

    if model is not None and str(model) not in BUNDLED_MODELS and not model.is_file():
        raise InputError(f"--model {model}: no such file")
    if device is Device.cuda:
        import torch

        if not torch.cuda.is_available():
            raise LrgsegError("--device cuda: no CUDA device is available here (use --device auto or cpu)")


@app.command()
@guarded
def segment(
    inputs: Annotated[list[Path], typer.Argument(
        help="Point files to segment (processed in one run, model loaded once).")],
    output: Annotated[Path | None, typer.Option(
        "--output", "-o",
        help="Output file (one input) or folder (outputs keep the input names). Default: NAME.lrgseg.EXT beside "
             "each input.")] = None,
    voxel_size: Annotated[float | None, typer.Option(
        "--voxel-size", help="Voxel size in file units (default: chosen from the cloud).")] = None,
    search: Annotated[Search, typer.Option("--search", help="Region search strategy.")] = Search.greedy,
    device: Annotated[Device, typer.Option("--device", help="Where the network runs.")] = Device.auto,
    seed: Annotated[int, typer.Option(
        "--seed", help="Random seed (same input, seed and device give the same labels).")] = 0,
    model: Annotated[Path | None, typer.Option(
        "--model", help=MODEL_HELP)] = None,
    method: Annotated[str, typer.Option(
        "--method", help="Segmentation method (lrgnet, or a classical baseline).")] = "lrgnet",
    field: Annotated[str, typer.Option(
        "--field", help="Name of the label field (e.g. ClusterID for PDAL).")] = "instance",
    force: Annotated[bool, typer.Option(
        "--force", "-f", help="Replace existing outputs, and replace an input field named like --field.")] = False,
    tile_size: Annotated[float | None, typer.Option(
        "--tile-size", help="Segment in square XY tiles of this edge (file units, e.g. 50 for outdoor LiDAR at "
                            "0.3 m voxels) so that memory stays bounded on huge clouds; instances crossing tile "
                            "borders are stitched. Default (or 0): the whole cloud at once.")] = None,
    tile_buffer: Annotated[float | None, typer.Option(
        "--tile-buffer", help="Overlap around each tile (file units, below half the tile; default 10 % of "
                              "--tile-size); make it larger than the objects to be kept whole.")] = None,
    min_points: MinPointsOption = None,
    join_min_points: JoinMinPointsOption = None,
    quiet: QuietOption = False,
    columns: ColumnsOption = None,
) -> None:
    """Label every point with an instance id (int32, -1 = none) and write a copy of each input with that field.

    Every input field is kept bit for bit. Inputs are never overwritten; existing outputs, and inputs that
    already have the label field, are refused without --force. A bad input prints one line and the others
    still run. Exit status: 0 done, 2 bad usage or input, 1 unexpected error.
    """
    _check_segment_options(voxel_size, field, columns, model, device, seed, method)
    from lrgseg.tiling import SUGGEST_TILING_POINTS, check_tiling

    tiling = check_tiling(tile_size, tile_buffer, names=("--tile-size", "--tile-buffer"))
    tile_options = {"tile_size": tiling[0], "tile_buffer": tiling[1]} if tiling else {}
    _check_inputs(inputs)
    outputs, folder = plan_outputs(inputs, output)
    if folder is not None and not folder.exists():  # a new -o folder: check what can be checked, then create it
        if not folder.parent.is_dir():
            raise OutputError(f"{folder}: its parent folder {folder.parent} does not exist")
        for dst in outputs:
            lio.format_of(dst)
        folder.mkdir()
    for src, dst in zip(inputs, outputs):
        _check_output(src, dst, force)

    from lrgseg import api

    def one(k: int, src: Path) -> None:
        dst = outputs[k]
        start = time.perf_counter()
        cloud = lio.read(src, columns=columns)
        lio.check_label_field(cloud, field, replace_field=force)
        if not quiet:
            stderr.print(f"lrgseg: [{k + 1}/{len(inputs)}] {src}: {len(cloud):,} points")
            if not tiling and len(cloud) > SUGGEST_TILING_POINTS:
                stderr.print("lrgseg: hint: for clouds this large, --tile-size (e.g. 50 m) bounds the memory")
        labels = api.segment(cloud, voxel_size=voxel_size, search=search.value, device=device.value, seed=seed,
                             model=model, method=method, progress=not quiet, min_points=min_points,
                             join_min_points=join_min_points, **tile_options)
        lio.write(cloud, dst, labels=labels, field=field, replace_field=force)
        if not quiet:
            count = len(set(labels[labels >= 0].tolist())) if len(labels) else 0
            stderr.print(f"lrgseg: [{k + 1}/{len(inputs)}] {dst}: {count} instances, "
                         f"{int((labels < 0).sum()):,} unlabelled points, {time.perf_counter() - start:.1f} s")

    for_each(inputs, one)


# --- other subcommands register below ---
# Add a subcommand with `@app.command()` then `@guarded` on a function; raise LrgsegError (or InputError /
# OutputError) for the user's mistakes and use `for_each` for several files.


def _check_report_outputs(*paths: Path | None) -> None:
    for path in paths:
        if path is not None and not path.parent.is_dir():
            raise OutputError(f"{path}: output folder {path.parent} does not exist")
        if path is not None and path.is_dir():
            raise OutputError(f"{path}: is a folder")


def _write_reports(rows: list, json_out: Path | None, csv_out: Path | None) -> None:
    from lrgseg.metrics import write_csv, write_json

    if json_out is not None:
        write_json(rows, json_out)
    if csv_out is not None:
        write_csv(rows, csv_out)


@app.command()
@guarded
def evaluate(
    gt_or_file: Annotated[Path, typer.Argument(
        help="A labelled file holding both fields, a ground-truth file, or a folder of them.")],
    pred: Annotated[Path | None, typer.Argument(
        help="Predictions: a file with the same points in the same order, or a folder whose files match the "
             "ground truth by name (NAME.EXT or segment's NAME.lrgseg.EXT).")] = None,
    gt_field: Annotated[str, typer.Option("--gt-field", help="Ground-truth instance field (-1 = ignored).")] = "instance",
    pred_field: Annotated[str, typer.Option("--pred-field",
                                            help="Predicted instance field (-1 = no instance).")] = "instance",
    voxel_size: Annotated[float | None, typer.Option(
        "--voxel-size", help="Voxel size of the protocol's one-point-per-voxel scores (default: the one segment "
                             "picks for the cloud).")] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write the rows (per scan, mean) as JSON.")] = None,
    csv_out: Annotated[Path | None, typer.Option("--csv", help="Also write the rows as CSV.")] = None,
    preview: Annotated[Path | None, typer.Option(
        "--preview", help="PNG of the prediction beside the ground truth; a folder (NAME.png each) for several "
                          "scans.")] = None,
) -> None:
    """Score instance labels against ground truth with the paper's protocol.

    NMI (geometric), AMI (max), ARI, PRC, RCL and mIoU (greedy IoU > 0.5 matching, ground truth by
    descending size) and class-agnostic AP/AP50/AP25, on one point per voxel and (all_*) on every point;
    the mean row weights every scan equally.
    """
    from lrgseg import metrics as ev

    _check_length("--voxel-size", voxel_size)
    if pred is None and gt_field == pred_field:
        raise LrgsegError(f"ground truth and prediction would both be field {gt_field!r}: give PRED, or name the "
                          "fields with --gt-field / --pred-field")
    _check_report_outputs(json_out, csv_out)
    pairs = ev.pair_files(gt_or_file, pred)
    previews = None
    if preview is not None:  # NAME.png for one scan, else a folder (created if new)
        if len(pairs) == 1 and preview.suffix.lower() == ".png":
            _check_report_outputs(preview)
            previews = [preview]
        else:
            if not preview.is_dir():
                if preview.exists() or preview.suffix or not preview.parent.is_dir():
                    raise OutputError(f"{preview}: --preview must be a .png file for one scan or a folder")
                preview.mkdir()
            previews = [preview / f"{ev.scan_name(g)}.png" for g, _ in pairs]
    rows = ev.evaluate_files(pairs, gt_field=gt_field, pred_field=pred_field, voxel_size=voxel_size,
                             previews=previews)
    ev.print_table(ev.table(rows, f"{len(pairs)} scan(s): {gt_field} vs {pred_field}"))
    _write_reports(rows, json_out, csv_out)


@app.command()
@guarded
def bench(
    inputs: Annotated[list[Path], typer.Argument(help="Labelled scans: files and/or folders.")],
    methods: Annotated[str, typer.Option(
        "--methods", help="Comma-separated: lrgnet and/or baselines (normal, curvature, color, smoothness, "
                          "dbscan, fpfh, feature).")] = "lrgnet,smoothness",
    search: Annotated[str, typer.Option(
        "--search", help="Comma-separated search strategies for lrgnet (greedy, restart-np, restart-ml, beam-np, "
                         "beam-ml).")] = "greedy",
    gt_field: Annotated[str, typer.Option("--gt-field", help="Ground-truth instance field.")] = "instance",
    voxel_size: Annotated[float | None, typer.Option(
        "--voxel-size", help="Voxel size (default: chosen per cloud, as segment does).")] = None,
    score_voxel_size: Annotated[float | None, typer.Option(
        "--score-voxel-size", help="Score on one point per voxel of this size, e.g. a dataset's protocol "
                                   "voxel (default: --voxel-size).")] = None,
    device: Annotated[Device, typer.Option("--device", help="Where the network runs.")] = Device.auto,
    seed: Annotated[int, typer.Option("--seed", help="Random seed of the stochastic searches.")] = 0,
    model: Annotated[Path | None, typer.Option(
        "--model", help=MODEL_HELP)] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write every row (per scan, per method) "
                                                                 "as JSON.")] = None,
    csv_out: Annotated[Path | None, typer.Option("--csv", help="Also write every row as CSV.")] = None,
    min_points: MinPointsOption = None,
    join_min_points: JoinMinPointsOption = None,
    quiet: QuietOption = False,
) -> None:
    """Run several methods on the same labelled scans and print one table: every score, seconds per scan
    and peak memory (each method in its own worker process)."""
    from lrgseg.benchmark import benchmark, print_table

    names = [m.strip() for m in methods.split(",") if m.strip()]
    searches = [s.strip() for s in search.split(",") if s.strip()]
    known = _known_methods()
    for name in names:
        if name not in known:
            raise LrgsegError(f"--methods: unknown method {name!r}; choose from {', '.join(known)}")
    for strategy in searches:
        if strategy not in {s.value for s in Search}:
            raise LrgsegError(f"--search: unknown strategy {strategy!r}; choose from "
                              f"{', '.join(s.value for s in Search)}")
    if not names or not searches:
        raise LrgsegError("give at least one method and one search strategy")
    _check_segment_options(voxel_size, "instance", None, model, device, seed, names[0])
    _check_length("--score-voxel-size", score_voxel_size)
    _check_report_outputs(json_out, csv_out)
    log = None if quiet else (lambda line: stderr.print(f"lrgseg: {line}"))
    rows = benchmark(inputs, names, voxel_size, gt_field=gt_field, searches=searches, device=device.value,
                     seed=seed, model=model, min_points=min_points, join_min_points=join_min_points,
                     score_voxel_size=score_voxel_size, log=log)
    print_table(rows, f"{len({r['scan'] for r in rows if r['scan'] != 'mean'})} scan(s), {gt_field}")
    _write_reports(rows, json_out, csv_out)


@app.command()
@guarded
def train(
    sources: list[str] = typer.Argument(None, help="Labelled scans: files, folders, globs, dataset roots or "
                                        "synth:KIND:FIRST-LAST; each may end in @VOXEL (metres)."),
    config: Path | None = typer.Option(None, "--config", help="JSON config (see lrgseg.train.TrainConfig); "
                                          "command-line options override it."),
    out: Path | None = typer.Option(None, "--out", help="Run folder (config, log, checkpoints)."),
    validation: list[str] | None = typer.Option(None, "--val", help="Validation sources (repeatable)."),
    epochs: int | None = typer.Option(None, min=1),
    batch_size: int | None = typer.Option(None, "--batch", min=1),
    learning_rate: float | None = typer.Option(None, "--lr"),
    anneal_epochs: int | None = typer.Option(None, min=0, help="Lower --lr to 0 along a half cosine over the "
                                             "last N epochs."),
    device: str | None = typer.Option(None, help="auto | cpu | cuda"),
    voxel_size: float | None = typer.Option(None, help="Voxel size for sources without @VOXEL."),
    field: str | None = typer.Option(None, help="Instance field of the labelled scans."),
    workers: int | None = typer.Option(None, min=1, help="Processes for the simulation."),
    resume: bool = typer.Option(False, help="Continue the run in --out from its last epoch."),
    init: str | None = typer.Option(None, "--init", help="Fine-tune this network ('default', 'rgbd' or a .pt) "
                                    "instead of starting from random weights."),
) -> None:
    """Train the network on labelled scans (region-growing simulation, then fitting)."""
    from lrgseg.train import TrainConfig
    from lrgseg.train import train as run_training

    base = TrainConfig.load(config).__dict__ if config else {"sources": []}
    overrides = {"sources": sources or None, "out": str(out) if out else None, "validation": validation or None,
                 "epochs": epochs, "batch_size": batch_size, "learning_rate": learning_rate,
                 "anneal_epochs": anneal_epochs, "device": device, "voxel_size": voxel_size, "field": field,
                 "workers": workers, "init": init}
    base.update({k: v for k, v in overrides.items() if v is not None})
    if not base.get("sources"):
        raise LrgsegError("no training sources: give SOURCES or --config")
    cfg = TrainConfig(**base)
    path = run_training(cfg, resume=resume, log=lambda line: print(line, file=sys.stderr, flush=True))
    print(path)


@app.command()
@guarded
def synth(
    kind: str = typer.Argument(..., help="tabletop | clutter | room | outdoor"),
    out_dir: Path = typer.Argument(..., help="Folder for the scenes."),
    seeds: str = typer.Option("0", help="Seed or range FIRST-LAST."),
    fmt: str = typer.Option("ply", "--format", help="ply | las | laz | npz | txt"),
    force: bool = typer.Option(False, help="Replace existing files."),
) -> None:
    """Write labelled synthetic scenes (fields instance and semantic) from the project's generator."""
    from lrgseg.synth import SCENE_KINDS, generate_scene, seed_range

    if kind not in SCENE_KINDS:
        raise LrgsegError(f"unknown scene kind {kind!r}; choose from {', '.join(SCENE_KINDS)}")
    try:
        span = seed_range(seeds)
    except ValueError:
        raise LrgsegError(f"--seeds {seeds!r}: expected N or FIRST-LAST") from None
    out_dir.mkdir(parents=True, exist_ok=True)
    for s in span:
        target = out_dir / f"{kind}_{s:04d}.{fmt}"
        if target.exists() and not force:
            raise OutputError(f"{target}: exists (use --force to replace it)")
        lio.write(generate_scene(kind, s), target)
        print(target)


@app.command("bench-features")
@guarded
def bench_features(
    points: int = typer.Option(1_000_000, min=1000, help="Points to featurize."),
) -> None:
    """Time lrgseg's features beside Open3D's normal estimation on the same points."""
    from lrgseg.scaling import bench_features as run
    from lrgseg.scaling import machine

    r = run(points)
    print(f"machine: {machine()}")
    print(f"{r['points']:,} points -> {r['voxels']:,} voxels of 5 cm")
    print(f"  lrgseg prepare_scan (thinning, 27-voxel PCA normals, adjacency, features): {r['lrgseg_prepare_s']:.2f} s")
    print(f"  lrgseg knn_normals k=30 on all points:                                  {r['lrgseg_knn30_s']:.2f} s")
    print(f"  Open3D estimate_normals KNN(30) on all points:                           {r['open3d_knn30_s']:.2f} s")


@app.command("bench-scaling")
@guarded
def bench_scaling(
    tiles: str = typer.Option("1,10,100", help="Comma-separated tile counts (one tile ~ 10k voxel points)."),
    model: Path | None = typer.Option(None, help="Network weights (.pt); default: bundled."),
    search: str = typer.Option("greedy", help="Search strategy."),
    device: str = typer.Option("cpu", help="cpu | cuda"),
    voxel_size: float = typer.Option(0.13, help="Voxel size of the tiled synthetic room."),
) -> None:
    """Segment tiled synthetic rooms of growing size; print steps per region, seconds and peak memory."""
    from lrgseg.scaling import bench_scaling as run
    from lrgseg.scaling import machine

    try:
        counts = [int(t) for t in tiles.split(",")]
    except ValueError:
        raise LrgsegError(f"--tiles {tiles!r}: expected comma-separated integers") from None
    print(f"machine: {machine()}; search {search}; device {device}")
    print(f"{'tiles':>6} {'points':>11} {'voxel pts':>10} {'regions':>8} {'steps/reg':>9} {'prepare s':>9} "
          f"{'grow s':>8} {'us/pt':>7} {'peak MB':>8}")
    for r in run(counts, model=str(model) if model else None, search=search, device=device, voxel=voxel_size):
        print(f"{r['tiles']:>6} {r['points']:>11,} {r['voxel_points']:>10,} {r['regions']:>8} "
              f"{r['steps_per_region']:>9.1f} {r['prepare_s']:>9.2f} {r['grow_s']:>8.2f} {r['us_per_point']:>7.0f} "
              f"{r['peak_mb']:>8.0f}", flush=True)


def main(argv: Sequence[str] | None = None) -> None:
    """Console-script entry point: run the app and turn usage errors into one ``lrgseg: error:`` line."""
    try:
        code = app(args=list(argv) if argv is not None else None, prog_name="lrgseg", standalone_mode=False)
    except click_exceptions.NoArgsIsHelpError as exc:
        print(exc.ctx.get_help() if exc.ctx else str(exc))
        code = 2
    except click_exceptions.UsageError as exc:
        command = exc.ctx.command_path if exc.ctx else "lrgseg"
        error_line(f"{exc.format_message().replace('Value error, ', '')} (see '{command} --help')")
        code = 2
    except click_exceptions.ClickException as exc:
        error_line(exc.format_message())
        code = exc.exit_code
    except typer.Abort:
        error_line("aborted")
        code = 130
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
