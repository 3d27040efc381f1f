"""Image, depth and text codecs of the NOCS / Wild6D layouts (colour, depth, instance masks, NOCS maps, meta
files, depth arrays) and a deterministic PNG encoder. Every reader names the file and what it expected when the file
is missing or unreadable. Atomic writes and safe loads are in :mod:`monodiff9d.io`.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np


def encode_png(arr: np.ndarray, compress_level: int = 6) -> bytes:
    """PNG bytes of an (H, W) uint8/uint16 or (H, W, 3) uint8 array, deterministically (fixed compression,
    no metadata: equal arrays give equal bytes)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(arr)).save(buf, format="PNG", compress_level=compress_level, optimize=False)
    return buf.getvalue()


# --------------------------------------------------------------------------------------------------
# Image, depth and text codecs of the NOCS / Wild6D layouts.
#
# Everything is read with Pillow, which returns colour in file (RGB) order. The NOCS research code
# reads with OpenCV (BGR) and flips to RGB with ``[:, :, ::-1]``, so the arrays are the same; where
# that code picks a channel by its OpenCV index (``cv2.imread(mask)[:, :, 2]``) the docstrings say
# which RGB channel that is. No OpenCV dependency is needed.
# --------------------------------------------------------------------------------------------------

# CAMERA25's 3-channel depth encoding marks "no depth" with this value (the SPD/DPDN ``load_depth``).
CAMERA_ENCODED_NO_DEPTH = 32001


def _open_image(path: str | os.PathLike[str], expected: str) -> Any:
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected {expected})")
    try:
        im = Image.open(path)
        im.load()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise ValueError(f"{path}: not a readable image (expected {expected}; {type(e).__name__}: {e})") from e
    return im


def read_color(path: str | os.PathLike[str]) -> np.ndarray:
    """An 8-bit colour image as ``(H, W, 3) uint8`` in RGB order (alpha dropped, grey replicated).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a readable image, or not 8-bit (e.g. a 16-bit depth PNG passed by mistake).
    """
    expected = "an 8-bit RGB colour image"
    im = _open_image(path, expected)
    if im.mode not in ("RGB", "RGBA", "L", "P", "LA", "CMYK", "YCbCr"):
        raise ValueError(f"{path}: image mode {im.mode!r} is not {expected}")
    if im.mode != "RGB":
        im = im.convert("RGB")
    return np.asarray(im, dtype=np.uint8)


def read_depth(path: str | os.PathLike[str], units_per_metre: float = 1000.0) -> np.ndarray:
    """A depth PNG as ``(H, W) float32`` metres, 0 where there is no depth.

    Accepts 16-bit grey (REAL275, CAMERA ``_composed.png``, Wild6D ``-depth.png``, the synthetic
    scenes; millimetres by default) and CAMERA25's 3-channel encoding ``G * 256 + R`` with
    32001 meaning "no depth" (OpenCV's channels 1 and 2, as SPD's ``load_depth`` decodes it).

    Raises:
        FileNotFoundError: no such file.
        ValueError: unreadable, or an 8-bit grey image (no depth encoding fits it).
    """
    im = _open_image(path, "a 16-bit depth PNG (millimetres)")
    if im.mode in ("I;16", "I;16B", "I;16L", "I;16N"):
        # Unsigned 16-bit: nothing to sanitise; divide straight into float32 metres.
        return np.asarray(im).astype(np.float32) * np.float32(1.0 / units_per_metre)
    if im.mode == "I":
        raw = np.asarray(im).astype(np.float32)
    elif im.mode in ("RGB", "RGBA"):
        a = np.asarray(im.convert("RGB")).astype(np.int32)
        enc = a[..., 1] * 256 + a[..., 0]
        enc[enc == CAMERA_ENCODED_NO_DEPTH] = 0
        raw = enc.astype(np.float32)
    else:
        raise ValueError(
            f"{path}: image mode {im.mode!r} is not a depth encoding (expected 16-bit grey millimetres or "
            "CAMERA25's 3-channel encoding)"
        )
    raw[~np.isfinite(raw) | (raw < 0)] = 0.0
    return raw / np.float32(units_per_metre)


def read_mask(path: str | os.PathLike[str]) -> np.ndarray:
    """An instance-id mask PNG as ``(H, W) uint8`` (NOCS: ids 1..254, 255 = background).

    A grey PNG is returned as is; a colour one gives its red channel, the channel the NOCS code
    reads as ``cv2.imread(path)[:, :, 2]`` (OpenCV's BGR index 2).
    """
    im = _open_image(path, "an 8-bit instance mask PNG")
    if im.mode == "L":
        return np.asarray(im, dtype=np.uint8)
    if im.mode in ("RGB", "RGBA", "P", "LA"):
        return np.ascontiguousarray(np.asarray(im.convert("RGB"), dtype=np.uint8)[..., 0])
    if im.mode == "1":
        return np.asarray(im.convert("L"), dtype=np.uint8)
    raise ValueError(f"{path}: image mode {im.mode!r} is not an 8-bit instance mask")


def read_coord(path: str | os.PathLike[str]) -> np.ndarray:
    """A NOCS coordinate-map PNG as ``(H, W, 3) float32`` NOCS points in [-0.5, 0.5].

    File channels (R, G, B) = (x + 0.5, y + 0.5, 0.5 - z) * 255, the NOCS convention (its readers
    flip z after ``cv2.imread(...)[:, :, (2, 1, 0)] / 255``). Pixels off objects are meaningless.
    """
    im = _open_image(path, "an 8-bit RGB NOCS coordinate map")
    if im.mode not in ("RGB", "RGBA"):
        raise ValueError(f"{path}: image mode {im.mode!r} is not an RGB NOCS coordinate map")
    c = np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0
    c[..., 2] = 1.0 - c[..., 2]
    return c - 0.5


def read_meta(path: str | os.PathLike[str]) -> list[tuple[int, int, str]]:
    """A ``_meta.txt`` as ``(instance_id, class_id, model)`` per line.

    REAL275 lines are ``instance_id class_id model_name``; CAMERA25 lines are
    ``instance_id class_id synset model_id`` and give ``model = "synset/model_id"``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected a NOCS _meta.txt)")
    out = []
    for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (3, 4):
            raise ValueError(f"{path}:{n}: expected 'instance_id class_id model' (3 or 4 fields), got {line!r}")
        try:
            iid, cid = int(parts[0]), int(parts[1])
        except ValueError:
            raise ValueError(f"{path}:{n}: instance and class ids must be integers, got {line!r}") from None
        out.append((iid, cid, "/".join(parts[2:])))
    return out


def read_depth_array(path: str | os.PathLike[str], shape: tuple[int, int] | None = None) -> np.ndarray:
    """A precomputed depth map (``.npy``, metres) as ``(H, W) float32``; non-finite values become 0.

    The official pipeline saves the depth head's raw output, shape ``(1, 1, H, W)``; leading
    singleton axes are squeezed. ``shape``, if given, is the image's ``(H, W)`` and must match.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a numeric ``.npy`` (pickled objects are refused) or the wrong shape.
    """
    path = Path(path)
    expected = "a monocular depth map .npy, (H, W) or (1, 1, H, W) metres"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected {expected})")
    try:
        a = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise ValueError(f"{path}: not a readable .npy ({type(e).__name__}: {e}; expected {expected})") from e
    if not isinstance(a, np.ndarray) or not np.issubdtype(a.dtype, np.number):
        raise ValueError(f"{path}: expected {expected}, got a {getattr(a, 'dtype', type(a))} array")
    while a.ndim > 2 and a.shape[0] == 1:
        a = a[0]
    if a.ndim != 2:
        raise ValueError(f"{path}: expected {expected}, got shape {a.shape}")
    if shape is not None and tuple(a.shape) != tuple(shape):
        raise ValueError(f"{path}: depth map is {a.shape[1]}x{a.shape[0]} but the image is {shape[1]}x{shape[0]}")
    a = a.astype(np.float32)
    a[~np.isfinite(a) | (a < 0)] = 0.0
    return a
