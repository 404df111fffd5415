"""Writes that never leave a truncated file at a final path.

Every file taskmon writes goes to a temporary name in the same folder and
is renamed into place (``os.replace`` is atomic on POSIX and Windows within
one file system), so an interrupted run, a killed process or a full disk
leaves either the old file or the new one, never half of one. A folder
that must appear whole (a trial, a models dir) is written under a
temporary name beside its destination and renamed into place
(:func:`atomic_folder`).

Disk-full and permission errors surface as :class:`~taskmon.errors.TaskmonError`
with one line that names the path, not an ``OSError`` traceback.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from taskmon.errors import TaskmonError

_TMP_PREFIX = ".taskmon-tmp-"


def _write_error(path: Path, exc: OSError) -> TaskmonError:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        return TaskmonError(f"{path}: cannot write, disk full or file too large ({exc.strerror}); "
                            f"nothing was written at this path")
    return TaskmonError(f"{path}: cannot write ({exc.strerror or exc})")


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success it is flushed, synced and renamed to ``path``."""
    path = Path(path)
    binary = "b" in mode
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, suffix=path.suffix, dir=path.parent)
    except OSError as exc:
        raise _write_error(path, exc) from None
    tmp_path = Path(tmp)
    try:
        with os.fdopen(fd, mode, **({} if binary else {"encoding": encoding})) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_path, path)
    except OSError as exc:
        tmp_path.unlink(missing_ok=True)
        raise _write_error(path, exc) from None
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_open(path, "w", encoding=encoding) as handle:
        handle.write(text)
    return Path(path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb", encoding=None) as handle:
        handle.write(data)
    return Path(path)


def write_with(path: str | Path, writer: Callable[[Path], Any]) -> Path:
    """Let ``writer(tmp_path)`` write a file (a library that wants a file name), then rename it to ``path``.

    The temporary name keeps the final suffix, so libraries that pick a
    format from the extension (``np.savez``, OpenCV's video writer,
    safetensors) behave as with the final name.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, suffix=path.suffix, dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise _write_error(path, exc) from None
    tmp_path = Path(tmp)
    try:
        writer(tmp_path)
        os.replace(tmp_path, path)
    except OSError as exc:
        tmp_path.unlink(missing_ok=True)
        raise _write_error(path, exc) from None
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    return path


@contextlib.contextmanager
def atomic_folder(path: str | Path, replace: bool = False) -> Iterator[Path]:
    """Build a folder under a temporary name beside ``path``; rename it into place when the block succeeds.

    ``replace``: an existing ``path`` is replaced whole (no stale files of
    the old one remain); otherwise an existing non-empty ``path`` is an
    error. On failure the temporary folder is removed and ``path`` is left
    as it was.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise TaskmonError(f"{path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not replace:
        raise TaskmonError(f"{path}: exists and is not empty; pass --force to replace it")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX + path.name + "-", dir=path.parent))
    except OSError as exc:
        raise _write_error(path, exc) from None
    try:
        yield tmp
        old = None
        if path.exists():
            old = path.with_name(f"{_TMP_PREFIX}old-{path.name}-{os.getpid()}")
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise _write_error(path, exc) from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
