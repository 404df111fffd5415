"""Files taskmon writes for learned models: a marked JSON config and marked safetensors.

Detectors and action predictors save the same way: ``<name>.json`` with a
``format`` marker and version, and ``tensors.safetensors`` whose metadata
carries the same marker. Loading refuses any file without the marker, so a
models folder can never execute or trust something taskmon did not write
(and nothing is ever pickled).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from taskmon.atomic import write_bytes, write_text
from taskmon.errors import ModelFileError

TENSOR_FILE = "tensors.safetensors"


class LearnedState:
    """The persistence hooks shared by detectors and action predictors.

    Learned arrays go through :meth:`state_tensors` (saved as safetensors),
    small JSON-able state through :meth:`extra_state`; never pickle.
    """

    def state_tensors(self) -> dict[str, np.ndarray]:
        """Learned arrays to save (numpy arrays or torch tensors)."""
        return {}

    def load_state_tensors(self, tensors: Mapping[str, np.ndarray]) -> None:
        """Restore learned arrays saved by :meth:`state_tensors`."""

    def extra_state(self) -> dict[str, Any]:
        """Small JSON-able learned state."""
        return {}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`extra_state` returned."""


def as_numpy(value: Any) -> np.ndarray:
    """A torch tensor or array-like as a contiguous numpy array."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.ascontiguousarray(np.asarray(value))


def json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot store {type(value).__name__} in a model's JSON config")


def write_marked(folder: str | Path, config_file: str, fmt: str, meta: Mapping[str, Any],
                 tensors: Mapping[str, Any]) -> Path:
    """Write ``folder/config_file`` (meta plus the format marker) and the marked tensors.

    Each file is written atomically (:mod:`taskmon.atomic`), the tensors
    first: an interrupted save leaves the old model or a complete new one
    at each path, never a truncated file.
    """
    from safetensors.numpy import save

    out = Path(folder)
    arrays = {k: as_numpy(v) for k, v in tensors.items()}
    text = json.dumps({**meta, "format": fmt}, indent=1, default=json_default)  # fails before anything is written
    # Serialised in memory and written by taskmon.atomic: safetensors' own writer reports a full disk
    # as a SafetensorError, not an OSError.
    data = save(arrays, metadata={"format": fmt, "type": str(meta.get("type", ""))})
    write_bytes(out / TENSOR_FILE, data)
    write_text(out / config_file, text)
    return out


def read_marked_json(path: Path, fmt: str, version: int, what: str) -> dict[str, Any]:
    """Read a config written by :func:`write_marked`; ``what`` names the kind of model in errors."""
    if not path.exists():
        raise ModelFileError(f"{path}: no saved {what} here (missing {path.name})")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise ModelFileError(f"{path}: not a taskmon {what} file (refusing to load foreign files)")
    if meta.get("format_version") != version or "type" not in meta:
        raise ModelFileError(f"{path}: unsupported {what} file version {meta.get('format_version')!r}")
    return meta


def read_marked_tensors(folder: Path, fmt: str) -> dict[str, np.ndarray]:
    """Read tensors written by :func:`write_marked`; refuse foreign, corrupt or truncated files and NaN / Inf values."""
    from safetensors import safe_open

    path = folder / TENSOR_FILE
    if not path.exists():
        raise ModelFileError(f"{path}: missing tensor file")
    try:
        with safe_open(str(path), framework="numpy") as f:
            if (f.metadata() or {}).get("format") != fmt:
                raise ModelFileError(f"{path}: not written by taskmon (refusing to load foreign tensors)")
            tensors = {key: f.get_tensor(key) for key in f.keys()}
    except ModelFileError:
        raise
    except Exception as exc:  # the Rust parser raises SafetensorError, numpy ValueError / TypeError on bad dtypes
        raise ModelFileError(f"{path}: corrupt or truncated safetensors file ({exc})") from None
    for key, value in tensors.items():
        if value.dtype.kind in "fc":
            bad = np.argwhere(~np.isfinite(value))
            if len(bad):
                at = tuple(int(v) for v in bad[0])
                raise ModelFileError(f"{path}: tensor {key!r} holds NaN or infinite values (first at index {at}); "
                                     f"refit the model")
    return tensors


def check_type_and_version(meta: Mapping[str, Any], path: Path, name: str, version: str, what: str) -> None:
    """The saved model must be of this class's type and version."""
    if meta["type"] != name:
        raise ModelFileError(f"{path}: holds a {meta['type']!r} {what}, not {name!r}")
    if str(meta.get("version")) != str(version):
        raise ModelFileError(f"{path}: written by {name} version {meta.get('version')}, this is version "
                             f"{version}; refit the {what}")
