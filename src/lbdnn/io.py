"""Atomic file writes: a temp file in the same folder, fsync, then rename.

A reader never sees a partial file: either the old content or the new one.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


def _atomic(path, write, mode: str):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)   # mkstemp makes 0600; results are ordinary files
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path, text: str) -> None:
    _atomic(path, lambda fh: fh.write(text), "w")


def atomic_write_bytes(path, data: bytes) -> None:
    _atomic(path, lambda fh: fh.write(data), "wb")


def atomic_write_json(path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default, allow_nan=False) + "\n")


def atomic_save_npz(path, arrays: dict) -> None:
    _atomic(path, lambda fh: np.savez_compressed(fh, **arrays), "wb")


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def save_figure(fig, out, stem: str, formats=("png", "pdf"), dpi: int = 150) -> list[Path]:
    """Write ``fig`` as ``out/stem.<fmt>`` for each format, atomically; returns the paths (the figure stays open)."""
    import io as _io

    paths = []
    for ext in formats:
        buf = _io.BytesIO()
        fig.savefig(buf, format=ext, dpi=dpi)
        p = Path(out) / f"{stem}.{ext}"
        atomic_write_bytes(p, buf.getvalue())
        paths.append(p)
    return paths
