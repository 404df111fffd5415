"""The feature cache on disk: shared features (flow, body, registration) computed once, kept between runs.

A :class:`~taskmon.features.store.FeatureStore` with a :class:`DiskCache`
writes every trial's complete feature values to disk and serves them to any
later pass over the same trial content, in this run or another, by any
detector. One entry per (trial, feature):

- the key is a digest of the **trial's content** (every file of its folder:
  :func:`trial_digest`), the **feature's configuration** and its **code
  version** (the feature's ``version``, the taskmon version and a digest of
  the source file that defines the feature class), so editing a feature's
  code, changing its settings or re-recording a trial never serves an old
  value;
- an entry is written atomically (:mod:`taskmon.atomic`) with a checksum; an
  entry that fails to read (truncated, corrupt, an older format) is deleted
  and computed again, never trusted;
- the cache is bounded (``max_mb``, default ``TASKMON_CACHE_MAX_MB`` or
  10240); past it the least recently used entries go first (a read touches
  an entry);
- its location: the ``--cache-dir`` flag, else ``TASKMON_CACHE_DIR``, else
  the user's cache folder (``$XDG_CACHE_HOME/taskmon`` or
  ``~/.cache/taskmon``). Several processes may share one folder (workers of
  a batch, nodes of a cluster on shared storage): entries are written under
  a temporary name and renamed into place.

``taskmon cache info`` and ``taskmon cache clear`` show and empty it.
"""

from __future__ import annotations

import hashlib
import inspect
import os
import pickle
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taskmon.atomic import write_bytes
from taskmon.errors import TaskmonError
from taskmon.version import __version__

#: Environment variable naming the cache folder.
CACHE_DIR_ENV = "TASKMON_CACHE_DIR"
#: Environment variable bounding the cache's size in MB.
CACHE_MAX_MB_ENV = "TASKMON_CACHE_MAX_MB"
DEFAULT_MAX_MB = 10240.0

_MAGIC = b"TASKMON-FEATURE-CACHE-1\n"
_SUFFIX = ".entry"
_DIGEST = 32


def default_cache_dir() -> Path:
    """``TASKMON_CACHE_DIR``, else ``$XDG_CACHE_HOME/taskmon``, else ``~/.cache/taskmon``."""
    named = os.environ.get(CACHE_DIR_ENV)
    if named:
        return Path(named).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "taskmon"


def default_max_mb() -> float:
    text = os.environ.get(CACHE_MAX_MB_ENV)
    if not text:
        return DEFAULT_MAX_MB
    try:
        value = float(text)
    except ValueError:
        raise TaskmonError(f"{CACHE_MAX_MB_ENV}={text!r}: expected a size in MB (a number)") from None
    if value < 0:
        raise TaskmonError(f"{CACHE_MAX_MB_ENV}={text!r}: expected a size in MB >= 0")
    return value


_FILE_DIGESTS: dict[tuple[str, int, int], bytes] = {}


def _file_digest(path: Path) -> bytes:
    stat = path.stat()
    key = (str(path), stat.st_size, stat.st_mtime_ns)
    found = _FILE_DIGESTS.get(key)
    if found is None:
        h = hashlib.blake2b(digest_size=16)
        with path.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        found = _FILE_DIGESTS[key] = h.digest()
    return found


def trial_digest(folder: str | Path) -> str | None:
    """A digest of every file of a trial folder (names and contents); None when it is not a folder.

    Digests of files are remembered per (path, size, modification time), so
    the passes of one run read each file once.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return None
    h = hashlib.blake2b(digest_size=16)
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        if any(part.startswith(".taskmon-") for part in path.relative_to(folder).parts):
            continue  # a lock or a temporary file of a writer, not content
        h.update(str(path.relative_to(folder)).encode())
        h.update(_file_digest(path))
    return h.hexdigest()


_CODE_VERSIONS: dict[type, str] = {}


def code_version(cls: type) -> str:
    """The code version of a feature class: its ``version``, taskmon's, and a digest of its source file."""
    found = _CODE_VERSIONS.get(cls)
    if found is None:
        h = hashlib.blake2b(digest_size=8)
        try:
            source = inspect.getsourcefile(cls)
            if source:
                h.update(Path(source).read_bytes())
        except (OSError, TypeError):
            h.update(f"{cls.__module__}.{cls.__qualname__}".encode())
        found = _CODE_VERSIONS[cls] = f"{getattr(cls, 'version', '1')}|{__version__}|{h.hexdigest()}"
    return found


@dataclass
class CacheInfo:
    """What ``taskmon cache info`` prints."""

    location: Path
    entries: int
    bytes: int
    max_bytes: int


class DiskCache:
    """Feature values on disk by key, bounded in size (least recently used out), corrupt entries recomputed."""

    def __init__(self, root: str | Path | None = None, max_mb: float | None = None) -> None:
        self.root = Path(root).expanduser() if root is not None else default_cache_dir()
        self.max_bytes = int((default_max_mb() if max_mb is None else max_mb) * 1024 * 1024)
        self.folder = self.root / "features"
        self.hits = 0
        self.misses = 0
        self.corrupt = 0  # entries that failed to read and were deleted
        self.written = 0
        self._used: int | None = None  # bytes on disk, scanned on first need

    def _path(self, key: str) -> Path:
        name = hashlib.blake2b(key.encode(), digest_size=20).hexdigest()
        return self.folder / name[:2] / f"{name}{_SUFFIX}"

    def get(self, key: str) -> Any | None:
        """The value stored under ``key``, or None (absent, or unreadable: then the entry is deleted)."""
        path = self._path(key)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            self.misses += 1
            return None
        except OSError:
            self.misses += 1
            return None
        value = self._decode(data)
        if value is None:
            self.corrupt += 1
            self.misses += 1
            with _quiet():
                path.unlink()
            if self._used is not None:
                self._used = max(0, self._used - len(data))
            return None
        with _quiet():
            os.utime(path)  # least recently *used*: a read counts
        self.hits += 1
        return value[0]

    def has(self, key: str) -> bool:
        """An entry is stored under ``key`` (not read: it may still fail to read and be computed again)."""
        return self._path(key).is_file()

    @staticmethod
    def _decode(data: bytes) -> tuple[Any] | None:
        head = len(_MAGIC) + _DIGEST
        if len(data) < head or not data.startswith(_MAGIC):
            return None
        payload = data[head:]
        if hashlib.blake2b(payload, digest_size=_DIGEST).digest() != data[len(_MAGIC):head]:
            return None
        try:
            return (pickle.loads(payload),)
        except Exception:  # noqa: BLE001 - whatever fails to unpickle is recomputed, never trusted
            return None

    def put(self, key: str, value: Any) -> bool:
        """Store ``value`` under ``key`` (atomically); evicts the least recently used entries past the bound."""
        if self.max_bytes <= 0:
            return False
        payload = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        data = _MAGIC + hashlib.blake2b(payload, digest_size=_DIGEST).digest() + payload
        if len(data) > self.max_bytes:
            return False
        path = self._path(key)
        try:
            old = path.stat().st_size
        except OSError:
            old = 0
        try:
            write_bytes(path, data)
        except TaskmonError:
            return False  # a full or read-only disk: the cache is an optimisation, the run goes on
        self.written += 1
        used = self._scan() if self._used is None else self._used
        self._used = used - old + len(data)
        if self._used > self.max_bytes:
            self.evict(self.max_bytes, keep=path)
        return True

    def _entries(self) -> Iterator[os.DirEntry]:
        if not self.folder.is_dir():
            return
        for sub in os.scandir(self.folder):
            if sub.is_dir():
                for entry in os.scandir(sub.path):
                    if entry.name.endswith(_SUFFIX) and entry.is_file():
                        yield entry

    def _scan(self) -> int:
        total = 0
        for entry in self._entries():
            with _quiet():
                total += entry.stat().st_size
        return total

    def evict(self, bound: int, keep: Path | None = None) -> int:
        """Delete the least recently used entries until the cache holds at most ``bound`` bytes; how many."""
        found = []
        for entry in self._entries():
            with _quiet():
                stat = entry.stat()
                found.append((stat.st_mtime_ns, entry.path, stat.st_size))
        found.sort()
        used = sum(size for _, _, size in found)
        removed = 0
        for _, path, size in found:
            if used <= bound:
                break
            if keep is not None and Path(path) == keep:
                continue
            with _quiet():
                os.unlink(path)
                removed += 1
            used -= size
        self._used = used
        return removed

    def info(self) -> CacheInfo:
        entries = list(self._entries())
        size = 0
        for entry in entries:
            with _quiet():
                size += entry.stat().st_size
        return CacheInfo(self.root, len(entries), size, self.max_bytes)

    def clear(self) -> int:
        """Delete every entry; how many."""
        return self.evict(-1)


class _quiet:
    """Ignore an OSError (another process removed the entry first)."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind: type | None, exc: BaseException | None, tb: Any) -> bool:
        return kind is not None and issubclass(kind, OSError)


def open_cache(location: str | Path | bool | None = None, max_mb: float | None = None) -> DiskCache | None:
    """The disk cache a run uses: ``False`` none, ``None`` / ``True`` the default location, else that folder."""
    if location is False:
        return None
    if location is None or location is True:
        return DiskCache(None, max_mb)
    return DiskCache(location, max_mb)
