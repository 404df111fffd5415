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
import glob
import json
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from taskmon.errors import TaskmonError

_TMP_PREFIX = ".taskmon-tmp-"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _as_if_created(fd_or_path: int | Path, folder: bool = False) -> None:
    """mkstemp / mkdtemp create private files (0600) and folders (0700); give them the usual mode instead."""
    mode = (0o777 if folder else 0o666) & ~_umask()
    if isinstance(fd_or_path, int):
        os.fchmod(fd_or_path, mode)
    else:
        os.chmod(fd_or_path, mode)


def _write_error(path: Path, exc: OSError) -> TaskmonError:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        return TaskmonError(f"{path}: cannot write, disk full or file too large ({exc.strerror}); "
                            f"nothing was written at this path")
    return TaskmonError(f"{path}: cannot write ({exc.strerror or exc})")


def _temporary_beside(path: Path) -> tuple[int, Path]:
    """An open temporary file in ``path``'s folder, with ``path``'s suffix and the umask's mode."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, suffix=path.suffix, dir=path.parent)
        _as_if_created(fd)
    except OSError as exc:
        raise _write_error(path, exc) from None
    return fd, Path(tmp)


@contextlib.contextmanager
def _renamed_into_place(tmp_path: Path, path: Path) -> Iterator[None]:
    """When the block succeeds, rename ``tmp_path`` to ``path``; on any failure remove it (one-line OSError)."""
    try:
        yield
        os.replace(tmp_path, path)
    except OSError as exc:
        tmp_path.unlink(missing_ok=True)
        raise _write_error(path, exc) from None
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success it is flushed, synced and renamed to ``path``."""
    path = Path(path)
    fd, tmp_path = _temporary_beside(path)
    with _renamed_into_place(tmp_path, path):
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": encoding})) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())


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
    fd, tmp_path = _temporary_beside(path)
    os.close(fd)
    with _renamed_into_place(tmp_path, path):
        writer(tmp_path)
    return path


def refuse_non_empty(path: str | Path, replace: bool = False) -> None:
    """Raise :class:`TaskmonError` when ``path`` is a file, or a non-empty folder and ``replace`` is not set."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise TaskmonError(f"{path}: exists and is not a folder")
    if path.is_dir() and not replace and any(path.iterdir()):
        raise TaskmonError(f"{path}: exists and is not empty; pass --force to replace it whole")


def _holds_cwd(path: Path) -> bool:
    try:
        return Path.cwd().resolve().is_relative_to(path.resolve())
    except OSError:  # the current folder is gone
        return False


@contextlib.contextmanager
def atomic_folder(path: str | Path, replace: bool = False) -> Iterator[Path]:
    """Build a folder under a temporary name beside ``path``; rename it into place when the block succeeds.

    ``replace``: an existing ``path`` is replaced whole (no stale files of
    the old one remain); otherwise an existing non-empty ``path`` is an
    error. On failure the temporary folder is removed and ``path`` is left
    as it was.
    """
    path = Path(path)
    refuse_non_empty(path, replace)
    if path.exists() and _holds_cwd(path):
        raise TaskmonError(f"{path}: is the current folder (or holds it); cannot replace it, name another folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX + path.name + "-", dir=path.parent))
        _as_if_created(tmp, folder=True)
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
    except TaskmonError as exc:  # name the final path, not the temporary one nobody will find
        shutil.rmtree(tmp, ignore_errors=True)
        if exc.args and isinstance(exc.args[0], str):
            exc.args = (exc.args[0].replace(str(tmp), str(path)),) + exc.args[1:]
        raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# -- one run at a time per output folder -------------------------------------------------------------------

LOCK_SUFFIX = ".taskmon-lock"


def lock_path(folder: str | Path) -> Path:
    """The lock file of an output folder: ``.<name>.taskmon-lock`` beside it (it survives the folder's replacement)."""
    folder = Path(folder).resolve()
    return folder.parent / f".{folder.name}{LOCK_SUFFIX}"


def _holder_text(path: Path) -> str:
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
        return (f"pid {info['pid']} on {info['host']}, running {info['command']!r} since {info['started']}")
    except (OSError, ValueError, KeyError, TypeError):
        return "another process (its lock file names no holder yet)"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by someone else
        return True
    return True


#: descriptors of the output locks this process holds: a forked worker closes its copies, so that a worker
#: outliving a killed run does not keep the run's lock (flock is dropped when every copy is closed)
_HELD_LOCKS: set[int] = set()


def _close_inherited_locks() -> None:
    for fd in list(_HELD_LOCKS):
        with contextlib.suppress(OSError):
            os.close(fd)
    _HELD_LOCKS.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_close_inherited_locks)


def _take_lock_file(path: Path, folder: Path) -> int:
    """Open lock file ``path`` of ``folder`` and hold an exclusive lock on it; raise TaskmonError naming the
    holder when it is held."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: a lock file of a live pid is held, of a dead one is stale
        fcntl = None  # type: ignore[assignment]
    while True:
        try:
            if fcntl is None:  # pragma: no cover
                if path.exists():
                    try:
                        pid = int(json.loads(path.read_text(encoding="utf-8"))["pid"])
                    except (OSError, ValueError, KeyError, TypeError):
                        pid = -1
                    if pid > 0 and _alive(pid):
                        raise TaskmonError(f"{folder}: another taskmon run writes here ({_holder_text(path)}); "
                                           f"wait for it or remove {path} if that process is gone")
                    path.unlink(missing_ok=True)
                return os.open(path, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o644)
            fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o644)
        except FileExistsError:  # pragma: no cover - another process took the stale lock first
            continue
        except OSError as exc:
            raise _write_error(path, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise TaskmonError(f"{folder}: another taskmon run writes here ({_holder_text(path)}); "
                               f"wait for it to finish") from None
        try:  # the holder before us may have removed the file between our open and our lock: lock the file there is
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Remove what killed runs left beside ``folder`` (its ``.taskmon-tmp-<name>-*`` folders); return them.

    Only safe while holding ``folder``'s :func:`output_lock`: then no live
    run is building those folders.
    """
    folder = Path(folder).resolve()
    if not folder.parent.is_dir():
        return []
    stale = [p for p in folder.parent.glob(f"{_TMP_PREFIX}{glob.escape(folder.name)}-*") if p.is_dir()]
    stale += [p for p in folder.parent.glob(f"{_TMP_PREFIX}old-{glob.escape(folder.name)}-*") if p.is_dir()]
    for p in stale:
        shutil.rmtree(p, ignore_errors=True)
    return stale


@contextlib.contextmanager
def output_lock(folder: str | Path, command: str) -> Iterator[Path]:
    """Hold the lock of output folder ``folder`` while the block writes it; yields the lock file's path.

    One taskmon run at a time writes an output folder: a second run into
    the same folder is refused at once with a :class:`TaskmonError` naming
    the holder (pid, host, command, start time), written as JSON in the
    lock file ``.<name>.taskmon-lock`` beside the folder (beside, so that
    replacing the folder whole keeps the lock). The lock is an exclusive
    ``flock`` on that file, which the kernel drops when its process dies,
    so the lock file of a killed run is stale and simply taken over, and
    the temporary folder the killed run left beside ``folder`` is removed
    (:func:`remove_stale_temporaries`). The lock file is removed when the
    block ends.

    >>> import tempfile
    >>> out = Path(tempfile.mkdtemp()) / "trials"
    >>> with output_lock(out, "taskmon simulate") as lock:
    ...     try:
    ...         with output_lock(out, "taskmon simulate"):
    ...             pass
    ...     except TaskmonError as err:
    ...         print("refused:", "another taskmon run writes here" in str(err))
    refused: True
    >>> lock.exists()
    False
    """
    path = lock_path(folder)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _write_error(path, exc) from None
    fd = _take_lock_file(path, Path(folder))
    _HELD_LOCKS.add(fd)
    try:
        remove_stale_temporaries(folder)
        holder = {"pid": os.getpid(), "host": socket.gethostname(), "command": command,
                  "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        try:
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps(holder).encode("utf-8"))
        except OSError as exc:  # a full disk or a file-size limit of 0 (ulimit -f 0): one line, not a traceback
            raise _write_error(path, exc) from None
        yield path
    finally:
        with contextlib.suppress(OSError):
            path.unlink()  # first, so that a run waiting on this file sees it is gone and takes a new one
        with contextlib.suppress(ImportError, OSError):
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_UN)  # also for forked workers that share the descriptor
        _HELD_LOCKS.discard(fd)
        os.close(fd)
