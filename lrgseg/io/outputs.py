"""One check of every file a command will write, run before any input is read.

``segment``, ``convert``, ``evaluate`` and ``bench`` all go through :func:`check_outputs`, so that the
rules are the same everywhere: an output is never one of the run's inputs (not even with
``--force``), no two outputs share a path, an existing output (a dangling link too) needs
``--force``, its folder must exist and be writable, and its name must fit the file system.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

from lrgseg.errors import OutputError
from lrgseg.io.atomic import check_name_length


def _key(path: Path) -> tuple:
    """What identifies a file: its device and inode when it exists, else its resolved path."""
    try:
        st = os.stat(path)
        return ("inode", st.st_dev, st.st_ino)
    except OSError:
        return ("path", str(Path(os.path.abspath(path)).resolve()))


def check_outputs(
    inputs: Sequence[Path], outputs: Sequence[Path], *, force: bool, new_folder: Path | None = None
) -> None:
    """Refuse (``OutputError``) any output that would overwrite an input, another output or (without
    ``force``) an existing file, or that cannot be written at all.

    ``new_folder`` is a folder the command will create for its outputs once they pass: its parent must
    exist and be writable instead.
    """
    sources = {_key(Path(src)): Path(src) for src in inputs}
    seen: dict[tuple, Path] = {}
    existing: list[tuple[Path, str]] = []  # told together: a rerun into the same folder names every one
    for dst in map(Path, outputs):
        folder = new_folder.parent if new_folder is not None and dst.parent == new_folder else dst.parent
        check_name_length(dst, folder)
        key = _key(dst)
        if key in sources:
            raise OutputError(f"{dst}: is an input of this run ({sources[key]}); lrgseg never overwrites its input")
        if key in seen:
            raise OutputError(
                f"{dst}: two outputs of this run would both be written there "
                "(inputs of the same name, or one report path given twice)"
            )
        seen[key] = dst
        if dst.is_dir():
            raise OutputError(f"{dst}: is a folder")
        if os.path.lexists(dst) and not force:
            existing.append((dst, "a link to a missing file" if not dst.exists() else "already exists"))
            continue
        if not folder.is_dir():
            raise OutputError(f"{dst}: output folder {folder} does not exist")
        if not os.access(folder, os.W_OK):
            raise OutputError(f"{dst}: output folder {folder} is not writable")
    if existing:
        (dst, what), more = existing[0], [str(path) for path, _ in existing[1:]]
        also = f", and {len(more)} more: {', '.join(more[:5])}{', ...' if len(more) > 5 else ''}" if more else ""
        raise OutputError(f"{dst}: {what}{also} (use --force to replace {'them' if more else 'it'})")


@contextlib.contextmanager
def new_folders(*folders: Path | None) -> Iterator[None]:
    """Make the output folders the output check planned (None and existing ones left as they are) for
    the run inside the ``with``: all or none (one :class:`OutputError` line where the system refuses
    one, a read-only or virtual file system), and where the run fails, the ones it left empty go
    again: a run that wrote nothing leaves nothing."""
    made: list[Path] = []
    try:
        for folder in (Path(f) for f in folders if f is not None):
            if folder.is_dir():
                continue
            try:
                folder.mkdir()
            except OSError as exc:
                raise OutputError(f"{folder}: cannot make the output folder ({exc.strerror})") from None
            made.append(folder)
        yield
    except BaseException:
        for path in reversed(made):
            with contextlib.suppress(OSError):  # only an empty folder can go
                path.rmdir()
        raise
