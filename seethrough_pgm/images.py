"""Reading photos safely: size caps checked from the header, large photos reduced as read.

:func:`image_size` opens only the header and refuses files that are not images, are too
small, or declare more pixels than :data:`MAX_IMAGE_PIXELS` (decompression bombs). The
:func:`read_image` decoder reduces a photo whose long side exceeds ``max_side`` while
decoding (JPEG's DCT scaling through ``Image.draft``, then an antialiased resize), so a
50 Mpx photo never exists at full size in memory. The reduced image spans exactly the
original's extent, so :meth:`seethrough_pgm.world.camera.Camera.resized` maps cameras between the
two.

All failures are ``ValueError`` (:class:`ImageError`) with one line naming the file.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

__all__ = [
    "ImageError",
    "MAX_ASPECT",
    "MAX_IMAGE_PIXELS",
    "MAX_IMAGE_SIDE",
    "MIN_IMAGE_SIDE",
    "WORKING_MAX_SIDE",
    "image_size",
    "read_image",
    "working_size",
]

#: Largest photo accepted, in pixels (150 Mpx: medium-format 100 Mpx cameras fit).
MAX_IMAGE_PIXELS = 150_000_000
#: Longest side accepted, in pixels.
MAX_IMAGE_SIDE = 30_000
#: Shortest side accepted: camera estimation and the detector need some image to work on.
MIN_IMAGE_SIDE = 16
#: Longest side over shortest: a pinhole photo wider than this is degenerate (a strip).
MAX_ASPECT = 10.0
#: Photos with a longer side are reduced to it as they are read (the detector's input is
#: 160 x 120 and the camera estimate works at 800 px, so nothing is lost).
WORKING_MAX_SIDE = 1600

#: Colour modes the pipeline reads (grey and 16-bit images are refused by the detector).
COLOUR_MODES = ("RGB", "RGBA", "P", "CMYK", "YCbCr")


class ImageError(ValueError):
    """A file that cannot be used as a photo (one line, naming the file)."""


def _open(p: Path):
    """``Image.open`` with PIL's own bomb check folded into ours (it raises at 2x its cap)."""
    if p.is_dir():
        raise ImageError(f"{p}: is a folder, not an image file")
    if not p.is_file():
        raise ImageError(f"{p}: no such image (no such file)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            return Image.open(p)
    except Image.DecompressionBombError as exc:
        raise ImageError(f"{p}: refused as a decompression bomb ({exc})") from None
    except UnidentifiedImageError:
        raise ImageError(f"{p}: cannot read: not a readable image file (unrecognised format)") from None
    except Exception as exc:  # PIL's header parsers raise many types on malformed files
        raise ImageError(f"{p}: cannot read: not a readable image file ({type(exc).__name__}: {exc})") from None


def _check_size(p: Path, size: tuple[int, int]) -> tuple[int, int]:
    W, H = (int(v) for v in size)
    if min(W, H) < MIN_IMAGE_SIDE:
        raise ImageError(f"{p}: image is {W}x{H}; each side must be at least {MIN_IMAGE_SIDE} px")
    if max(W, H) > MAX_ASPECT * min(W, H):
        raise ImageError(f"{p}: image is {W}x{H}; the longer side may be at most {MAX_ASPECT:g} "
                         "times the shorter")
    if max(W, H) > MAX_IMAGE_SIDE:
        raise ImageError(f"{p}: image is {W}x{H}; the longest side may be at most "
                         f"{MAX_IMAGE_SIDE} px")
    if W * H > MAX_IMAGE_PIXELS:
        raise ImageError(f"{p}: image is {W}x{H} = {W * H / 1e6:.1f} Mpx; at most "
                         f"{MAX_IMAGE_PIXELS / 1e6:.0f} Mpx are accepted")
    return W, H


def _check_mode(p: Path, mode: str, colour: bool) -> None:
    if colour and mode not in COLOUR_MODES:
        raise ImageError(f"{p}: a {mode!r} (grey or non-colour) image; the detector needs RGB")


def image_size(path: str | Path, colour: bool = True) -> tuple[int, int]:
    """``(width, height)`` of an image file from its header alone, checked against the caps.

    ``colour=False`` accepts grey images too (camera estimation reads grey).

    Raises
    ------
    ImageError
        Not a file, not an image, a grey image where colour is needed, or a size outside
        the caps.
    """
    p = Path(path)
    im = _open(p)
    try:
        _check_mode(p, im.mode, colour)
        return _check_size(p, im.size)
    finally:
        im.close()


def working_size(size: tuple[int, int], max_side: int | None = WORKING_MAX_SIDE) -> tuple[int, int]:
    """The size an image of ``size`` is read at: unchanged up to ``max_side``, else scaled down."""
    W, H = (int(v) for v in size)
    if max_side is None or max(W, H) <= max_side:
        return W, H
    f = max(W, H) / max_side
    return max(1, round(W / f)), max(1, round(H / f))


def read_image(path: str | Path, max_side: int | None = None,
               colour: bool = True) -> tuple[np.ndarray, tuple[int, int]]:
    """Decode an image as RGB uint8, reduced so that its longer side is at most ``max_side``.

    Parameters
    ----------
    path : str or Path
    max_side : int, optional
        Longest side of the returned array (None: full size).
    colour : bool
        Refuse grey images (False: grey is converted to RGB).

    Returns
    -------
    image : uint8 array [h, w, 3]
        The (reduced) image; it covers the original's whole extent, so a camera for the
        original maps to it with ``camera.resized(w, h)``.
    size : (W, H)
        The original's size.

    Raises
    ------
    ImageError
        As :func:`image_size`, and for files that fail to decode (truncated, corrupt).
    """
    p = Path(path)
    im = _open(p)
    try:
        _check_mode(p, im.mode, colour)
        W, H = _check_size(p, im.size)
        w, h = working_size((W, H), max_side)
        try:
            box = None
            if (w, h) != (W, H):
                # JPEG decodes at 1/2, 1/4 or 1/8 directly; box is the original's extent there.
                got = im.draft("RGB", (w, h))
                box = got[1] if got is not None else None
            im.load()
            rgb = im.convert("RGB")
            if (w, h) != rgb.size or box is not None:
                rgb = rgb.resize((w, h), Image.BOX if _integer_factor(rgb.size, (w, h), box)
                                 else Image.LANCZOS, box=box)
            a = np.asarray(rgb)
        except ImageError:
            raise
        except MemoryError:
            raise ImageError(f"{p}: not enough memory to decode a {W}x{H} image") from None
        except Exception as exc:  # truncated or corrupt data: PIL raises OSError, SyntaxError, ...
            raise ImageError(f"{p}: cannot decode the image ({type(exc).__name__}: {exc})") from None
    finally:
        im.close()
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[:2] != (h, w):
        raise ImageError(f"{p}: decoded to an unexpected array of shape {a.shape}")
    return a, (W, H)


def _integer_factor(src: tuple[int, int], dst: tuple[int, int], box) -> bool:
    """Whether ``src`` reduces to ``dst`` by one integer factor (a box filter is then exact)."""
    if box is not None:
        return False
    f = src[0] / dst[0]
    return f == src[1] / dst[1] and math.isclose(f, round(f))
