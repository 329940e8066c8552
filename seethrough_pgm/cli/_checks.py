"""Argument checkers the commands share: each returns the value or raises a one-line CLIError.

They run before any model is loaded, so bad input costs nothing: numbers (finite, in range),
intrinsics files, camera files, images (header only), and output paths (writable before
the work that fills them).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np

from seethrough_pgm import images
from seethrough_pgm.cli import CLIError
from seethrough_pgm.world.schema import SchemaError, load_camera

__all__ = [
    "MAX_HEIGHT_M",
    "MAX_ITERATIONS",
    "MAX_KFILE_BYTES",
    "camera_file",
    "check_image",
    "finite",
    "int_in",
    "intrinsics_file",
    "out_file",
    "out_folder",
    "read_image",
]

#: Largest eye height accepted (metres): the system is for indoor photos.
MAX_HEIGHT_M = 50.0
#: Most selection rounds ``--iterations`` accepts (the paper uses 3).
MAX_ITERATIONS = 100
#: Largest intrinsics text file read (a 3x3 matrix is a few hundred bytes).
MAX_KFILE_BYTES = 64 * 1024


def finite(value, flag: str, lo: float | None = None, hi: float | None = None, *,
           lo_open: bool = False, hi_open: bool = False) -> float:
    """``value`` as a finite float within [lo, hi] (open ends where asked), else a CLIError."""
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise CLIError(f"{flag} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise CLIError(f"{flag} must be a finite number, got {value!r}")
    lo_bad = lo is not None and (v <= lo if lo_open else v < lo)
    hi_bad = hi is not None and (v >= hi if hi_open else v > hi)
    if lo_bad or hi_bad:
        left = "-inf" if lo is None else f"{lo:g}"
        right = "inf" if hi is None else f"{hi:g}"
        rng = f"{'(' if lo_open or lo is None else '['}{left}, {right}{')' if hi_open or hi is None else ']'}"
        raise CLIError(f"{flag} must lie in {rng}, got {value!r}")
    return v


def int_in(value, flag: str, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int within [lo, hi], else a CLIError."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise CLIError(f"{flag} must be an integer, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise CLIError(f"{flag} must lie in [{'-inf' if lo is None else lo}, "
                       f"{'inf' if hi is None else hi}], got {value}")
    return value


def intrinsics_file(path: str, flag: str):
    """The 3x3 intrinsics matrix of a text file (``cam_K.txt``), checked usable.

    Refused: unreadable or binary files, other shapes, non-finite entries, focal lengths
    that are not positive, a last row other than ``0 0 1``, and singular matrices.
    """
    p = Path(path)
    if not p.is_file():
        raise CLIError(f"{flag}: no such file {path!r}")
    if p.stat().st_size > MAX_KFILE_BYTES:
        raise CLIError(f"{flag}: {path!r} is {p.stat().st_size} bytes; a 3x3 matrix file is far "
                       f"smaller (at most {MAX_KFILE_BYTES})")
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise CLIError(f"{flag}: {path!r} is not a text file (expected 3 rows of 3 numbers)") from None
    except OSError as exc:
        raise CLIError(f"{flag}: cannot read {path!r} ({exc.strerror or exc})") from None
    rows = [r.replace(",", " ").split() for r in text.splitlines()]
    rows = [r for r in rows if r and not r[0].startswith("#")]
    try:
        K = np.array([[float(v) for v in r] for r in rows], dtype=float)
    except (ValueError, OverflowError):
        raise CLIError(f"{flag}: {path!r} is not a numeric 3x3 matrix") from None
    if K.shape != (3, 3):
        shape = K.shape if K.ndim == 2 else f"rows of {sorted({len(r) for r in rows})} numbers"
        raise CLIError(f"{flag}: {path!r} must hold a 3x3 matrix, got {len(rows)} rows ({shape})")
    if not np.all(np.isfinite(K)):
        raise CLIError(f"{flag}: {path!r} has non-finite entries: {K.tolist()}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CLIError(f"{flag}: {path!r} has focal lengths fx={K[0, 0]:g}, fy={K[1, 1]:g}; "
                       "both must be > 0")
    if K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise CLIError(f"{flag}: {path!r} must have last row 0 0 1, got {K[2].tolist()}")
    if K[1, 0] != 0:
        raise CLIError(f"{flag}: {path!r} must be upper triangular (K[1,0] = 0), got {K[1, 0]:g}")
    cond = np.linalg.cond(K)
    if not cond < 1e12:
        raise CLIError(f"{flag}: {path!r} is numerically singular (condition number {cond:.3g})")
    return K


def camera_file(path: str, flag: str):
    """The :class:`~seethrough_pgm.camera.Camera` of a camera (or annotation) JSON file."""
    try:
        return load_camera(path)
    except SchemaError as exc:
        raise CLIError(f"{flag}: {exc}") from None


def check_image(path, flag: str = "IMAGE", colour: bool = True) -> tuple[int, int]:
    """``(width, height)`` of an image file from its header, checked against the caps."""
    try:
        return images.image_size(path, colour=colour)
    except images.ImageError as exc:
        raise CLIError(f"{flag}: {exc}") from None


def read_image(path, flag: str = "IMAGE", max_side: int | None = None, colour: bool = True):
    """``(rgb uint8 array, original (W, H))`` of an image file; see :func:`seethrough_pgm.images.read_image`."""
    try:
        return images.read_image(path, max_side=max_side, colour=colour)
    except images.ImageError as exc:
        raise CLIError(f"{flag}: {exc}") from None


def _writable_dir(d: Path, flag: str, shown: str) -> None:
    """A probe file in ``d`` (root bypasses permission bits, so os.access would not tell)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".seethrough-probe-", dir=d)
    except OSError as exc:
        raise CLIError(f"{flag}: cannot write into {str(d)!r} for {shown!r} "
                       f"({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(name)


def _nearest_existing(p: Path, flag: str, shown: str) -> Path:
    """The nearest existing ancestor of ``p``; a CLIError where it is not a folder."""
    q = p
    while not q.exists():
        if q.parent == q:
            break
        q = q.parent
    if not q.is_dir():
        raise CLIError(f"{flag}: {str(q)!r} is a file, so {shown!r} cannot be created under it")
    return q


def out_folder(path: str, flag: str = "--out") -> Path:
    """An output folder that exists and is writable, or can be created (nothing is created)."""
    if not str(path).strip():  # an unset shell variable, most likely
        raise CLIError(f"{flag}: empty path")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise CLIError(f"{flag}: {path!r} exists and is not a folder")
    _writable_dir(_nearest_existing(p, flag, path), flag, path)
    return p


def out_file(path: str, flag: str, suffixes: tuple[str, ...] | None = None) -> Path:
    """An output file path whose folder is (or can be made) writable; ``suffixes`` if given."""
    if not str(path).strip():
        raise CLIError(f"{flag}: empty path")
    p = Path(path)
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise CLIError(f"{flag}: {path!r} has extension {p.suffix or '(none)'!r}; "
                       f"expected one of {', '.join(suffixes)}")
    if p.is_dir():
        raise CLIError(f"{flag}: {path!r} is a folder; expected a file name")
    if p.name in ("", ".", ".."):
        raise CLIError(f"{flag}: {path!r} is not a file name")
    if p.exists() and not os.access(p, os.W_OK):
        raise CLIError(f"{flag}: {path!r} exists and is read-only")
    _writable_dir(_nearest_existing(p.parent, flag, path), flag, path)
    return p


#: Largest learning rate a training command accepts.
MAX_LR = 10.0


def training_args(args) -> None:
    """The flags every training command shares: ``--minutes``, ``--batch-size``, ``--lr``,
    ``--seed``, ``--out`` (a ``.pt``; its ``.json`` goes beside it), ``--checkpoint`` and
    ``--cache``."""
    if args.minutes is not None:
        finite(args.minutes, "--minutes", 0, lo_open=True)
    int_in(args.batch_size, "--batch-size", 1)
    finite(args.lr, "--lr", 0, MAX_LR, lo_open=True)
    int_in(args.seed, "--seed", 0, 2**63 - 1)
    out_file(args.out, "--out", (".pt",))
    if args.checkpoint:
        out_file(args.checkpoint, "--checkpoint")
    if args.cache:
        out_folder(args.cache, "--cache")
