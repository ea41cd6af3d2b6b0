"""Atomic file writes: a temp file in the same folder, fsync, then rename.

A reader never sees a partial file: either the old content or the new one.  The writer replaces
only regular files: a target that exists and is anything else (a device, a FIFO, a socket, a folder)
is refused, so an output path can never turn a device node into a file.  Output paths are checked
before any work (:func:`check_output_file`, :func:`check_output_dir`); a write that fails later
(a full disk) raises :class:`OutputError` naming the file.
"""
from __future__ import annotations

import json
import os
import tempfile
import stat
from pathlib import Path

import numpy as np

from .errors import LbdnnError, SettingsError


class OutputError(LbdnnError, OSError):
    """Writing a result failed (disk full, permissions changed during the run); names the file."""


def _why(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def _existing_kind(path: Path) -> str | None:
    """``None`` when ``path`` does not exist or is a regular file (or a link to one), else what it is."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    except NotADirectoryError:
        return "under a file, not a folder"
    mode = st.st_mode
    if stat.S_ISREG(mode):
        return None
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def _check_folder(folder: Path, field: str) -> None:
    """``folder`` exists or can be made, is a folder, and accepts a new file."""
    for parent in (folder, *folder.parents):
        if parent.exists() or parent.is_symlink():
            if not parent.is_dir():
                where = "is" if parent == folder else f"is under {parent}, which is"
                raise SettingsError(field, f"{folder} {where} not a folder")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".lbdnn-write-check.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise SettingsError(field, f"cannot write in {folder}: {_why(exc)}") from None


def check_output_file(path, field: str) -> Path:
    """Check, before any work, that ``path`` can be written atomically; raise :class:`SettingsError` naming
    ``field`` if not (its folder cannot be made or written, or it exists and is not a regular file)."""
    if not str(path):                 # (Path("") is the current folder)
        raise SettingsError(field, "is empty; give a path for a regular file")
    path = Path(path)
    kind = _existing_kind(path)
    if kind is not None:
        raise SettingsError(field, f"{path} is {kind}; give a path for a regular file")
    _check_folder(path.parent, field)
    return path


def check_output_dir(path, field: str = "--out") -> Path:
    """Check, before any work, that ``path`` is (or can become) a writable folder."""
    path = Path(path)
    _check_folder(path, field)
    return path


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


def _atomic(path, write, mode: str):
    path = Path(path)
    kind = _existing_kind(path)
    if kind is not None:   # os.replace would put a file where a device, FIFO or folder was
        raise OutputError(f"cannot write {path}: it is {kind}, not a regular file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {_why(exc)}") from None
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)   # mkstemp makes 0600; results are ordinary files
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(f"cannot write {path}: {_why(exc)}") from exc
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


#: zlib level of PNG figures: 3, not PIL's 6 — the same pixels, a little faster to write (a two-link run's
#: four figure files: 3.29 → 3.17 s median thread CPU, measured), 9–15 % larger (figure 1: 763 → 833 kB)
PNG_COMPRESS_LEVEL = 3


def _pin_log_axes_titles(fig) -> list:
    """Pin the titles of axes with a logarithmic y axis where matplotlib would put them anyway (y = 1);
    returns the axes pinned (:func:`save_figure` unpins them after its saves).

    At every draw matplotlib lifts an axes' title that would touch the axes' top or its y axis's offset
    text, and to find that text it lays out the axis's ticks once more (27 % of figure 1's first save,
    measured).  A log axis's formatter writes no offset text, so for an axes whose title clears its
    top at y = 1 — measured here once: a positive pad and no descender reaching below — the answer is
    known.  Only plain axes qualify: ticks and label below, no twin, no child or located axes, automatic
    aspect, not a colour bar, no title placed by hand, none aligned with others'."""
    from matplotlib.ticker import LogFormatter

    get_renderer = getattr(fig.canvas, "get_renderer", None)
    if get_renderer is None:                     # a canvas that cannot measure here: matplotlib decides
        return []
    aligned = getattr(fig, "_align_label_groups", {}).get("title")     # (matplotlib ≥ 3.9)
    pinned, renderer = [], None
    for ax in fig.axes:
        if not (getattr(ax, "_autotitlepos", None) and ax.get_yscale() == "log"
                and isinstance(ax.yaxis.get_major_formatter(), LogFormatter)
                and ax.xaxis.get_ticks_position() == "bottom" and ax.xaxis.get_label_position() == "bottom"
                and not ax.child_axes and ax.get_axes_locator() is None and ax.get_aspect() == "auto"
                and "outline" not in ax.spines and len(ax._twinned_axes.get_siblings(ax)) == 1
                and (aligned is None or len(aligned.get_siblings(ax)) == 1)):
            continue
        titles = (ax.title, ax._left_title, ax._right_title)
        renderer = renderer or get_renderer()
        for title in titles:
            title.set_y(1.0)
        top = ax.get_window_extent(renderer).ymax
        if all(not t.get_text() or t.get_window_extent(renderer).ymin >= top for t in titles):
            ax._autotitlepos = False
            pinned.append(ax)
    return pinned


def save_figure(fig, out, stem: str, formats=("png", "pdf"), dpi: int = 150) -> list[Path]:
    """Write ``fig`` as ``out/stem.<fmt>`` for each format, atomically; returns the paths (the figure stays open)."""
    import io as _io

    pinned = _pin_log_axes_titles(fig)
    paths = []
    try:
        for ext in formats:
            buf = _io.BytesIO()
            extra = {"pil_kwargs": {"compress_level": PNG_COMPRESS_LEVEL}} if ext == "png" else {}
            fig.savefig(buf, format=ext, dpi=dpi, **extra)
            p = Path(out) / f"{stem}.{ext}"
            atomic_write_bytes(p, buf.getvalue())
            paths.append(p)
    finally:
        for ax in pinned:               # the figure stays open: a later change to it is placed as matplotlib would
            ax._autotitlepos = True
    return paths
