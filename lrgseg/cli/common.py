"""What every ``lrgseg`` subcommand shares: the app, the error contract, shared options and output checks.

Exit status: 0 success, 2 bad usage or bad input (one line ``lrgseg: error: ...`` on stderr, no
traceback), 1 anything else (one line and a hint to rerun with ``--debug`` or ``LRGSEG_DEBUG=1``).
Every option is checked before any file is read, so a typo never costs a long run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import inspect
import logging
import os
import re
import signal
import sys
import typing
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console

from lrgseg import __version__
from lrgseg import io as lio
from lrgseg.errors import InputError, LrgsegError, OutputError
from lrgseg.io.atomic import check_name_length, discard_pending
from lrgseg.io.outputs import check_outputs
from lrgseg.pipeline import OPTION_NAMES, SegmentOptions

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


def warning_line(message: str) -> None:
    """Print ``lrgseg: warning: <message>`` as one plain line on stderr."""
    print(f"lrgseg: warning: {' '.join(str(message).split())}", file=sys.stderr, flush=True)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    warning_line(message)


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
            except BrokenPipeError:
                raise typer.Exit(_closed_stdout()) from None
            except LrgsegError as exc:
                error_line(flag_message(exc))
                raise typer.Exit(2) from None
            except KeyboardInterrupt as exc:
                discard_pending()
                signum = getattr(exc, "signum", signal.SIGINT)
                error_line("interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}")
                raise typer.Exit(128 + signum) from None
            except Exception as exc:
                if _debug():
                    raise
                error_line(
                    f"unexpected {type(exc).__name__}: {exc} "
                    "(rerun with 'lrgseg --debug ...' or LRGSEG_DEBUG=1 for the traceback)"
                )
                raise typer.Exit(1) from None

    return run  # type: ignore[return-value]


def _closed_stdout() -> int:
    """The reader of our stdout went away (``| head``): end quietly with the shell's status for SIGPIPE."""
    with contextlib.suppress(OSError, ValueError, AttributeError):  # no "Exception ignored" when Python flushes
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 128 + getattr(signal, "SIGPIPE", 13)


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised like SIGINT's KeyboardInterrupt so that every cleanup runs the same way."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _terminate(signum: int, _frame) -> None:
    raise Terminated(signum)


#: settings whose flag is not their name with dashes (train's --lr and --batch)
SHORT_FLAGS = {"learning_rate": "--lr", "batch_size": "--batch"}


def flag_message(exc: LrgsegError) -> str:
    """The library's message in command-line words: a leading parameter name becomes its flag
    (``voxel_size -1`` -> ``--voxel-size -1``)."""
    message = str(exc)
    if exc.param and message.startswith(exc.param):
        flag = SHORT_FLAGS.get(exc.param, "--" + exc.param.replace("_", "-"))
        message = flag + message[len(exc.param) :]
    for name in OPTION_NAMES:  # identifiers with an underscore cannot be ordinary words
        if "_" in name:
            message = re.sub(rf"(?<![-\w]){name}\b", "--" + name.replace("_", "-"), message)
    return message


def for_each(paths: Sequence[Path], work: Callable[[int, Path], None], *, failed: bool = False) -> None:
    """Run ``work`` on every path; a bad file prints its line and the rest go on; exit 2 if any
    failed (or ``failed``: a file of the same run that was done elsewhere)."""
    for k, path in enumerate(paths):
        try:
            work(k, path)
        except LrgsegError as exc:
            error_line(flag_message(exc))
            failed = True
    if failed:
        raise typer.Exit(2)


def _version(value: bool) -> None:
    if value:
        print(f"lrgseg {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show the full traceback of unexpected errors.")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    _DEBUG["on"] = debug
    if not _debug():  # laspy logs read errors itself; the one-line error we print says it all
        logging.getLogger("laspy").addHandler(logging.NullHandler())
        logging.getLogger("laspy").propagate = False


# --- shared options and checks ------------------------------------------------------------------

ColumnsOption = Annotated[
    str | None,
    typer.Option(
        "--columns",
        help="Column names of .npy/.txt tables: letters x y z r g b i and _ (kept as is), e.g. xyzrgb, "
        "or comma-separated names.",
    ),
]
QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars or messages (errors still shown).")]


def with_segment_options(*, skip: tuple[str, ...] = ()) -> Callable[[F], F]:
    """Give a command one flag per :class:`~lrgseg.pipeline.SegmentOptions` field (``--voxel-size``,
    ``--min-points``, ...; the help is the field's own) and call it with ``options=SegmentOptions(...)``.

    So a new segmentation setting is one new field: every command that segments gets its flag, and
    the values are checked once, by ``SegmentOptions``, before any file is read.  ``skip`` leaves out
    fields a command takes its own way (``bench`` takes comma lists of methods and strategies).
    """
    hints = typing.get_type_hints(SegmentOptions)

    def decorate(command: F) -> F:
        signature = inspect.signature(command, eval_str=True)  # the command module's names, resolved
        own = [p for p in signature.parameters.values() if p.name != "options"]
        flags = [
            inspect.Parameter(
                f.name,
                inspect.Parameter.KEYWORD_ONLY,
                default=f.default,
                annotation=Annotated[
                    hints[f.name], typer.Option(_flag(f.name, hints[f.name]), help=f.metadata.get("help", ""))
                ],
            )
            for f in dataclasses.fields(SegmentOptions)
            if f.name not in skip
        ]

        @functools.wraps(command)
        def run(*args: Any, **kwargs: Any) -> Any:
            values = {name: kwargs.pop(name) for name in OPTION_NAMES if name in kwargs and name not in skip}
            return command(*args, options=SegmentOptions.from_mapping(values), **kwargs)

        run.__signature__ = signature.replace(parameters=own + flags)  # type: ignore[attr-defined]
        run.__annotations__ = {p.name: p.annotation for p in own + flags}
        return run  # type: ignore[return-value]

    return decorate


def _flag(name: str, hint: object) -> str:
    """``--merge-planes/--no-merge-planes`` for a setting that is on, off or automatic (None), else ``--name``."""
    flag = "--" + name.replace("_", "-")
    return f"{flag}/--no-{flag[2:]}" if hint == (bool | None) else flag


def expand_folders(paths: Sequence[Path]) -> list[Path]:
    """``paths`` with each folder replaced by its point files (sorted), leaving out the labelled copies
    an earlier ``segment`` wrote beside them (``NAME.lrgseg.EXT``), so that a rerun reads the scans only."""
    out: list[Path] = []
    for path in paths:
        if path.is_dir():
            files = [f for f in lio.point_files(path) if not f.stem.endswith(LABELLED)]
            if not files:
                raise InputError(f"{path}: only labelled copies ({LABELLED}), no scans to segment")
            out += files
        else:
            out.append(path)
    return out


def check_inputs(paths: Sequence[Path]) -> None:
    for path in paths:
        lio.format_of(path)
        lio.check_input_file(path)


def check_point_outputs(
    inputs: Sequence[Path],
    outputs: Sequence[Path],
    force: bool,
    new_folder: Path | None = None,
    *,
    also: Sequence[Path] = (),
) -> None:
    """The shared output check (:func:`lrgseg.io.outputs.check_outputs`) for point files, formats
    included, and for the files ``also`` written beside them (provenance sidecars)."""
    for dst in outputs:
        lio.format_of(dst)
    check_outputs(inputs, [*outputs, *also], force=force, new_folder=new_folder)


def plain_stem(src: Path) -> str:
    """The name without its extension, and without ``.copc`` (the output is plain LAZ, not COPC)."""
    return src.stem[:-5] if src.stem.lower().endswith(".copc") else src.stem


#: what segment adds to an input's name for the labelled copy it writes beside it
LABELLED = ".lrgseg"


def default_output(src: Path) -> Path:
    """``NAME.lrgseg.EXT`` beside the input (``.copc`` dropped: the output is plain LAZ)."""
    return src.with_name(f"{plain_stem(src)}{LABELLED}{src.suffix}")


def plan_outputs(inputs: Sequence[Path], output: Path | None) -> tuple[list[Path], Path | None]:
    """Where each input's labelled file goes, and the output folder when ``-o`` names one."""
    if output is None:
        return [default_output(src) for src in inputs], None
    check_name_length(output, output.parent)
    # a folder: an existing one, several inputs, or a new name without extension (`-o results/`)
    as_dir = output.is_dir() or len(inputs) > 1 or (not output.exists() and not output.suffix)
    if not as_dir:
        return [output], None
    if output.exists() and not output.is_dir():
        raise OutputError(f"{output}: -o must be a folder when several inputs are given")
    if not output.exists() and output.suffix.lower() in lio.SUPPORTED_EXTENSIONS:  # a point file's name
        raise OutputError(f"{output}: names a point file, but several inputs need a folder (or create it first)")
    return [output / f"{plain_stem(src)}{src.suffix}" for src in inputs], output


ForceReportsOption = Annotated[bool, typer.Option("--force", "-f", help="Replace existing report files.")]


def plan_previews(preview: Path | None, names: Sequence[str]) -> tuple[list[Path] | None, Path | None]:
    """Where each scan's ``--preview`` goes: ``preview`` itself (a .png) for one scan, else
    ``preview/NAME.png``; and the folder the command must create for them (None if it exists)."""
    if preview is None:
        return None, None
    if len(names) == 1 and preview.suffix.lower() == ".png":
        return [preview], None
    new_folder = None
    if not preview.is_dir():
        if os.path.lexists(preview) or preview.suffix:
            raise OutputError(f"{preview}: --preview must be a .png file for one scan or a folder")
        new_folder = preview
    return [preview / f"{name}.png" for name in names], new_folder


def write_reports(rows: list, json_out: Path | None, csv_out: Path | None, force: bool) -> None:
    from lrgseg.evaluation.report import write_csv, write_json

    if json_out is not None:
        write_json(rows, json_out, replace=force)
    if csv_out is not None:
        write_csv(rows, csv_out, replace=force)


def main(argv: Sequence[str] | None = None) -> None:
    """Console-script entry point: run the app and turn usage errors into one ``lrgseg: error:`` line.

    SIGTERM and SIGHUP stop the run the way Ctrl-C does (exit 143, 129; 130 for SIGINT), removing the
    half-written output; a closed stdout (``lrgseg info ... | head``) ends the run quietly (exit 141).
    """
    previous = stop_on_signals()
    try:
        code = _run(argv)
    except KeyboardInterrupt as exc:  # a signal outside a command (while parsing the arguments)
        discard_pending()
        code = 128 + getattr(exc, "signum", signal.SIGINT)
    except BrokenPipeError:
        code = _closed_stdout()
    finally:
        for name, handler in previous.items():
            signal.signal(getattr(signal, name), handler)
    sys.exit(code if isinstance(code, int) else 0)


def stop_on_signals(handler: Callable[[int, Any], None] | None = None) -> dict:
    """Make SIGTERM and SIGHUP raise :class:`Terminated` (or call ``handler``), so that they stop the
    run the way Ctrl-C does; returns the handlers they had."""
    previous = {}
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            previous[name] = signal.signal(getattr(signal, name), handler or _terminate)
    return previous


def _run(argv: Sequence[str] | None) -> int | None:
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
    except typer.Abort as exc:  # click's word for a signal that arrived outside a command
        discard_pending()
        error_line("aborted")
        code = 128 + getattr(exc.__cause__, "signum", signal.SIGINT)
    return code
