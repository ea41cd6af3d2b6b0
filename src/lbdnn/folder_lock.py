"""One writer per output folder: an OS file lock on ``DIR/.lbdnn.lock`` (``fcntl.flock``).

Every command that writes results (``lbdnn run``, ``lbdnn sweep``, ``--seeds``, the ablation, the
outage study) holds the lock of its output folder for as long as it writes there.  A second process
asking for the same folder is refused with :class:`FolderBusyError`, naming the folder and the holder
(pid, host, command, start time), or waits for it with ``wait=True`` (``--wait``).  The kernel drops
the lock when its holder exits, however it exits (a kill included), so a stale lock cannot block a
later run; the lock file itself stays (deleting it would race with the next holder).

Nested use in one process (the outage study calls the sweep engine on its own folder) is allowed.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import os
import socket
import stat
import sys
from pathlib import Path

from .errors import LbdnnError
from .io import check_output_dir

LOCK_NAME = ".lbdnn.lock"

_HELD: dict[str, int] = {}   # resolved folder → nesting depth, for folders this process holds


class FolderBusyError(LbdnnError):
    """Another process is writing into the output folder."""


def _holder(path: Path) -> str:
    try:
        info = json.loads(path.read_text())
        return (f"pid {info['pid']} on {info['host']}, started {info['started']}: "
                f"{' '.join(map(str, info.get('argv', [])))}").rstrip(": ")
    except (OSError, ValueError, KeyError, TypeError):
        return "holder not yet recorded"


@contextlib.contextmanager
def locked_folder(out, wait: bool = False, field: str = "--out"):
    """Hold the write lock of folder ``out`` (made if missing) for the ``with`` block; yields its Path."""
    out = check_output_dir(out, field)
    key = str(out.resolve())
    if key in _HELD:
        _HELD[key] += 1
        try:
            yield out
        finally:
            _HELD[key] -= 1
        return
    path = out / LOCK_NAME
    from .errors import SettingsError

    try:
        # never through a link: the lock's record would overwrite whatever file it points to, outside the folder
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as exc:
        why = "it is a symbolic link (remove it)" if os.path.islink(path) else exc.strerror
        raise SettingsError(field, f"cannot create the lock file {path}: {why}") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise SettingsError(field, f"the lock file {path} is not a regular file (remove it)")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(path)
            if not wait:
                raise FolderBusyError(f"{out} is being written by another lbdnn process ({holder}); wait for it "
                                      "to finish, choose another output folder, or pass --wait") from None
            print(f"lbdnn: waiting for {out}, held by {holder}", file=sys.stderr)
            fcntl.flock(fd, fcntl.LOCK_EX)
        info = {"pid": os.getpid(), "host": socket.gethostname(), "argv": sys.argv,
                "started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        _HELD[key] = 1
        try:
            yield out
        finally:
            del _HELD[key]
    finally:
        os.close(fd)   # releases the lock
