"""Write outputs so that a crash, a signal, a full disk or a bad field never leaves a half-written file.

The data goes to a hidden temporary file in the target folder (same file system, so the final
rename is atomic), is flushed and fsynced, and only then takes the target's name. Without
``replace`` the target is taken with a hard link, which fails if a file of that name appeared
meanwhile (another run writing the same output), so the existence check cannot be raced.
Temporary files still open are listed in :data:`PENDING`, so that a signal handler that ends the
process can remove them (:func:`discard_pending`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from lrgseg.errors import OutputError

#: temporary files of writes in progress (removed by ``discard_pending`` when a signal ends the run)
PENDING: set[Path] = set()
_HELD = {getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)}
# link() is refused by file systems without hard links (FAT, some network shares): replace there instead
_NO_LINKS = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV, errno.EMLINK, errno.ENOSYS}
_SUFFIX = ".part"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def name_max(folder: Path) -> int:
    """The longest file name (bytes) the file system of ``folder`` takes."""
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        return 255


def check_name_length(path: Path, folder: Path) -> None:
    """Refuse a file name longer than the file system takes, before anything is computed for it."""
    size, limit = len(os.fsencode(path.name)), name_max(folder)
    if size > limit:
        raise OutputError(f"{path}: file name too long ({size} bytes; the file system takes at most {limit})")


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT/SIGTERM/SIGHUP for a few system calls that must not be split (create + register)."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _temp_prefix(path: Path, folder: Path) -> str:
    """``.NAME.`` so that a user sees what a leftover was; a fixed name where ``.NAME.XXXXXXXX.part`` is too long."""
    prefix = f".{path.name}."
    if len(os.fsencode(prefix)) + 8 + len(_SUFFIX) > name_max(folder):
        return ".lrgseg."
    return prefix


def _publish(tmp: Path, path: Path, replace: bool) -> None:
    if replace:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise OutputError(
            f"{path}: already exists (it appeared while lrgseg was writing; use --force to replace it)"
        ) from None
    except OSError as exc:
        if exc.errno not in _NO_LINKS:
            raise
        if os.path.lexists(path):
            raise OutputError(f"{path}: already exists (use --force to replace it)") from None
        os.replace(tmp, path)
        return
    tmp.unlink()


def _discard(tmp: Path | None) -> None:
    if tmp is not None:
        with contextlib.suppress(OSError):
            tmp.unlink()
        PENDING.discard(tmp)


def discard_pending() -> None:
    """Remove the temporary files of every write still in progress (a signal is ending the process)."""
    for tmp in list(PENDING):
        _discard(tmp)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, *, replace: bool = True) -> Iterator[BinaryIO]:
    """Yield a binary file that becomes ``path`` only if the ``with`` block finishes without error.

    ``replace=False`` refuses (``OutputError``) when ``path`` exists at the end, even if it did not at
    the start; a dangling symbolic link counts as existing.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(f"{path}: output folder {folder} does not exist")
    check_name_length(path, folder)
    tmp = None
    try:
        with _signals_held():  # a signal now would leave a file nobody knows of; after this, PENDING knows
            try:
                fd, tmp_name = tempfile.mkstemp(prefix=_temp_prefix(path, folder), suffix=_SUFFIX, dir=folder)
            except OSError as exc:
                raise OutputError(f"{path}: cannot write in {folder} ({exc.strerror or exc})") from None
            tmp = Path(tmp_name)
            PENDING.add(tmp)
        with os.fdopen(fd, "w+b") as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        # mkstemp creates 0600; give the file the permissions a plain open() would have.
        os.chmod(tmp, 0o666 & ~_umask())
        with _signals_held():
            _publish(tmp, path, replace)
            PENDING.discard(tmp)
    except OSError as exc:
        _discard(tmp)
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    except BaseException:
        _discard(tmp)
        raise
    with contextlib.suppress(OSError):
        dir_fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
