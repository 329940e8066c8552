"""Atomic file output: a reader sees the old file or the whole new one, never a torn one.

Every file a command writes goes through these helpers: the bytes go to a temporary file in
the destination's folder (same file system, so :func:`os.replace` is atomic), are flushed and
fsynced, then renamed over the destination. The new file gets the mode a plain
``open(path, "w")`` would give it (``0o666`` less the umask), or the replaced file's mode where
``path`` exists, never :func:`tempfile.mkstemp`'s private ``0o600``.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["atomic_path", "write_bytes", "write_json", "write_text"]


def _umask() -> int:
    """The process's umask, read without changing it where the system tells (Linux
    ``/proc/self/status``); else by ``os.umask`` set-and-restore."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _mode_for(path: Path) -> int:
    """The permission bits the file at ``path`` should get: the existing file's, else those
    of a new file made by ``open(path, "w")``."""
    try:
        st = os.stat(path)
    except OSError:
        st = None
    if st is not None and stat.S_ISREG(st.st_mode):
        return stat.S_IMODE(st.st_mode)
    return 0o666 & ~_umask()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """A temporary path beside ``path``; renamed onto it when the block ends without error.

    Use it for writers that want a file name (``PIL.Image.save``, ``np.savez``,
    ``torch.save``, matplotlib). The temporary keeps ``path``'s suffix (or ``suffix``) so
    writers that pick the format from the extension still work. On error it is removed and
    ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sfx = path.suffix if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", suffix=sfx, dir=path.parent)
    os.close(fd)
    tmp_p = Path(tmp)
    try:
        yield tmp_p
        os.chmod(tmp_p, _mode_for(path))  # after the writer, which may have replaced the file
        with open(tmp_p, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_p, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_p.unlink()
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 1, **kw) -> Path:
    """``json.dump`` to ``path`` atomically (non-finite floats refused: ``allow_nan=False``
    unless given)."""
    kw.setdefault("allow_nan", False)
    return write_text(path, json.dumps(obj, indent=indent, **kw) + "\n")
