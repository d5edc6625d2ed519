"""Reading input files and writing outputs without surprises.

Inputs: :func:`read_text` / :func:`read_bytes` refuse what is not a regular file (a directory,
a pipe, a device such as ``/dev/zero`` behind a symlink), files larger than a bound (an endless
or absurd file must not hang a command) and text that is not UTF-8, each with a
:class:`~nmbc.errors.NmbcError` naming the file; an ``OSError`` (permission denied, ...) becomes
one too.

Outputs: :func:`write_text` / :func:`write_bytes` write to a new temporary file in the target's
folder (``O_EXCL | O_NOFOLLOW``: never through a symlink planted there) and rename it over the
target. A symlink at the target's name is replaced, never followed, so an output cannot overwrite
the file a planted link points to; a reader never sees a half-written file. :func:`check_output_dir`
and :func:`check_output_file` check an output path before a command does its work.
"""

from __future__ import annotations

import contextlib
import os
import stat
from os import PathLike
from pathlib import Path

from nmbc.errors import ConfigError, DataError, NmbcError

__all__ = [
    "MAX_INPUT_BYTES",
    "check_output_dir",
    "check_output_file",
    "read_bytes",
    "read_text",
    "write_bytes",
    "write_text",
]

#: Largest input file read whole (bytes). The largest files nmbc reads are tables of raw EMG
#: (2 kHz × 16 channels × 1 h as text is about 2 GB) and recordings; 4 GiB is far above what
#: fits a trial and far below "endless".
MAX_INPUT_BYTES = 4 * 1024**3


def _error(kind: type[NmbcError], message: str, path: Path) -> NmbcError:
    if kind is DataError:
        return DataError(message, path)
    return kind(f"{path}: {message}")


def _os_message(exc: OSError) -> str:
    if isinstance(exc, PermissionError):
        return "permission denied"
    if isinstance(exc, IsADirectoryError):
        return "is a directory, expected a file"
    if isinstance(exc, NotADirectoryError):
        return "a part of the path is not a folder"
    return exc.strerror or type(exc).__name__


def read_bytes(
    path: str | PathLike[str],
    *,
    what: str = "file",
    error: type[NmbcError] = DataError,
    max_bytes: int = MAX_INPUT_BYTES,
) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``.

    Parameters
    ----------
    path
        The file (a symlink is followed; what it points to must be a regular file).
    what
        What the file is, for messages ("safety file", "subject file").
    error
        The exception class to raise (``DataError`` for data, ``ConfigError`` for settings).
    max_bytes
        Refuse larger files (and stop reading a file that grows past this).

    Raises
    ------
    NmbcError
        Of class ``error``, naming the file: not found, not a regular file, too large,
        unreadable.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise _error(error, f"{what} not found", p) from None
    except OSError as exc:
        raise _error(error, f"cannot read the {what}: {_os_message(exc)}", p) from None
    if stat.S_ISDIR(st.st_mode):
        raise _error(error, f"is a directory, expected a {what}", p)
    if not stat.S_ISREG(st.st_mode):
        raise _error(error, f"is not a regular file (a pipe or device?), expected a {what}", p)
    if st.st_size > max_bytes:
        raise _error(
            error, f"{what} is {st.st_size} bytes, more than the {max_bytes} nmbc reads", p
        )
    try:
        with p.open("rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise _error(error, f"cannot read the {what}: {_os_message(exc)}", p) from None
    if len(data) > max_bytes:  # it grew while being read
        raise _error(error, f"{what} is longer than the {max_bytes} bytes nmbc reads", p)
    return data


def read_text(
    path: str | PathLike[str],
    *,
    what: str = "file",
    error: type[NmbcError] = DataError,
    max_bytes: int = MAX_INPUT_BYTES,
    encoding: str = "utf-8",
) -> str:
    """The text of a regular UTF-8 file (see :func:`read_bytes`).

    Raises
    ------
    NmbcError
        As :func:`read_bytes`, and for bytes that are not valid UTF-8 (with their offset).
    """
    data = read_bytes(path, what=what, error=error, max_bytes=max_bytes)
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        raise _error(
            error,
            f"not a UTF-8 text file (byte {exc.start}: {exc.reason}); save it as UTF-8",
            Path(path),
        ) from None


def check_output_dir(path: str | PathLike[str], what: str = "output folder") -> Path:
    """Make sure ``path`` can be an output folder (exists as one, or can be created).

    Raises
    ------
    ConfigError
        If it is a file (or a link to one), or a parent is not a folder or not writable.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{p}: the {what} is a file, not a folder")
    parent = p
    while not parent.exists():
        if parent.is_symlink():  # a dangling symlink: creating the folder would follow it
            raise ConfigError(f"{p}: the {what} is a symbolic link to nothing ({parent})")
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(f"{p}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{p}: cannot write the {what} ({parent}: permission denied)")
    return p


def check_output_file(path: str | PathLike[str], what: str = "output file") -> Path:
    """Make sure ``path`` can be written as a file (see :func:`write_bytes`).

    Raises
    ------
    ConfigError
        If it is a folder, its folder cannot be made or written.
    """
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{p}: the {what} is a folder, not a file")
    check_output_dir(p.parent if str(p.parent) else Path("."), f"folder of the {what}")
    return p


def write_bytes(path: str | PathLike[str], data: bytes, *, mode: int = 0o644) -> Path:
    """Write ``data`` to ``path`` atomically, never through a symlink (module docstring).

    The folder is created if needed. Returns the path.
    """
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    for attempt in range(100):
        tmp = folder / f".{p.name}.{os.getpid()}.{attempt}.tmp"
        try:
            fd = os.open(tmp, flags, mode)
        except FileExistsError:
            continue
        break
    else:  # pragma: no cover - a hundred stale temporary files
        raise ConfigError(f"{p}: cannot create a temporary file in {folder}")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return p


def write_text(path: str | PathLike[str], text: str, *, mode: int = 0o644) -> Path:
    """:func:`write_bytes` of UTF-8 text."""
    return write_bytes(path, text.encode("utf-8"), mode=mode)
