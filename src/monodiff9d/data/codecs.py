"""Image, depth and text codecs of the NOCS / Wild6D layouts (colour, depth, instance masks, NOCS maps, meta
files, depth arrays) and a deterministic PNG encoder. Every reader names the file and what it expected when the file
is missing or unreadable. Atomic writes and safe loads are in :mod:`monodiff9d.io`.

Three checks every path shares:

* :func:`open_image`: every image read (here, the mask files, the header peeks) refuses more than
  :data:`MAX_IMAGE_PIXELS` pixels, a decompression bomb, before decoding.
* :func:`read_npy`: every ``.npy`` read checks the header's shape against the file's size before allocating and
  refuses object arrays (they are pickles).
* :func:`check_depth`: every depth map (the ``.npy`` files, every estimator's output, the pipeline's ``depth=``, the
  depth PNGs) is real floating point metres, finite or 0 where unknown, and at most :data:`MAX_DEPTH_M`.
"""

from __future__ import annotations

import io
import math
import os
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np

#: The most pixels an image may have. Pillow's own default (``PIL.Image.MAX_IMAGE_PIXELS``, a quarter GiB of RGB
#: pixels), here enforced as one hard limit: Pillow only warns up to twice it, and a warning would be a second line
#: on stderr. It is far above every camera photo this task sees (REAL275, CAMERA25 and Wild6D are 640x480; a 48 MP
#: phone photo is 8000x6000), while a bigger image would cost gigabytes in the pipeline's full-resolution depth and
#: mask arrays; a header that claims more is a bomb or wants downscaling. Kept here, not in Pillow's global, so a
#: caller that changes that global does not change what monodiff9d accepts.
MAX_IMAGE_PIXELS = 89_478_485

#: The farthest depth, metres, a depth map may hold. The task's objects (bottle, bowl, camera, can, laptop, mug)
#: are seen from well under 10 m, but the background of an estimate may be far: 100 m is above the 65.535 m a 16-bit
#: millimetre PNG can hold and the 80 m cap of outdoor metric estimators (Depth Anything V2 Metric Outdoor, ZoeDepth
#: KITTI), so no sensor or estimator output is refused, while a map in millimetres (any object beyond 10 cm) or in
#: centimetres (beyond 1 m) is. Non-finite values are no depth, not too far (the rule of :func:`check_depth`).
MAX_DEPTH_M = 100.0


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


def open_image(path: str | os.PathLike[str], expected: str, load: bool = True) -> Any:
    """The Pillow image of ``path``, decoded (``load``) or only its header read (``load=False``: use it in a
    ``with`` block so the file is closed).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a readable image, or one whose header claims more than :data:`MAX_IMAGE_PIXELS` pixels
            (checked before anything is decoded); the message names the file and ``expected``.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected {expected})")

    ours = f"the {MAX_IMAGE_PIXELS} an image may have"

    def too_big(size: str, limit: str = ours) -> ValueError:
        return ValueError(
            f"{path}: {size} pixels, more than {limit} (a decompression bomb, or a photo to downscale first; "
            f"expected {expected})"
        )

    unreadable = (UnidentifiedImageError, OSError, SyntaxError, ValueError)
    try:
        with warnings.catch_warnings():
            # Pillow warns between its limit and twice it; those images are refused below anyway, so the warning
            # would only be noise (a second line on stderr). Beyond twice its limit Pillow raises. The filter is
            # process-wide state: under threads (data check's pool) a race can at worst let one warning through or
            # leave this one filter set; the limit below holds either way.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            im = Image.open(path)
    except Image.DecompressionBombError as e:  # from the header alone: nothing was decoded
        # Pillow does not hand over the image's size, only its message ("Image size (N pixels) exceeds ...").
        count = re.search(r"\((\d+) pixels\)", str(e))
        pillow = 2 * (Image.MAX_IMAGE_PIXELS or 0)  # where Pillow raises; a caller may have lowered its global
        limit = ours if pillow >= MAX_IMAGE_PIXELS else f"the {pillow} Pillow is set to allow in this process"
        raise too_big(count.group(1) if count else "too many", limit) from e
    except unreadable as e:
        raise ValueError(f"{path}: not a readable image (expected {expected}; {type(e).__name__}: {e})") from e
    if im.width * im.height > MAX_IMAGE_PIXELS:
        im.close()
        raise too_big(f"{im.width}x{im.height}")
    if load:
        try:
            im.load()
        except Image.DecompressionBombError as e:  # a frame of a multi-frame file bigger than its first
            raise too_big("a frame of too many", f"the limit ({type(e).__name__}: {e})") from e
        except unreadable as e:
            raise ValueError(f"{path}: not a readable image (expected {expected}; {type(e).__name__}: {e})") from e
    return im


# Single-channel modes that hold more than 8 bits: depth maps (or disparity), not photos.
_DEPTH_LIKE_MODES = {
    "I;16": "16-bit",
    "I;16B": "16-bit",
    "I;16L": "16-bit",
    "I;16N": "16-bit",
    "I": "32-bit integer",
    "F": "32-bit float",
}


def read_color(path: str | os.PathLike[str]) -> np.ndarray:
    """An 8-bit colour image as ``(H, W, 3) uint8`` in RGB order (alpha dropped; grey and palette images are
    converted, as a grey photo is still a photo).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a readable image, too many pixels (:func:`open_image`), or not a colour photo: a 16-bit or
            32-bit single-channel image (a depth PNG passed by mistake), a 1-bit image (a mask).
    """
    expected = "an 8-bit RGB colour photo (grey, palette and RGBA photos work too)"
    im = open_image(path, expected)
    if im.mode in _DEPTH_LIKE_MODES:
        raise ValueError(
            f"{path}: a {_DEPTH_LIKE_MODES[im.mode]} single-channel image (mode {im.mode!r}): a depth map? "
            f"expected {expected}"
        )
    if im.mode == "1":
        raise ValueError(f"{path}: a 1-bit image (mode '1'): a mask? expected {expected}")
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
        ValueError: unreadable, an 8-bit grey image (no depth encoding fits it), or depths beyond
            :data:`MAX_DEPTH_M` (another unit than ``units_per_metre``).
    """
    im = open_image(path, "a 16-bit depth PNG (millimetres)")
    if im.mode in ("I;16", "I;16B", "I;16L", "I;16N"):
        # Unsigned 16-bit: nothing to sanitise; divide straight into float32 metres (at most 65.535 m in millimetres,
        # below MAX_DEPTH_M; another unit is checked).
        d = np.asarray(im).astype(np.float32) * np.float32(1.0 / units_per_metre)
        return d if units_per_metre >= 1000.0 else check_depth(d, str(path))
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
    # The range check of every depth map: a 32-bit 'I' image or a units_per_metre too small can exceed it.
    return check_depth(raw / np.float32(units_per_metre), str(path))


def read_mask(path: str | os.PathLike[str]) -> np.ndarray:
    """An instance-id mask PNG as ``(H, W) uint8`` (NOCS: ids 1..254, 255 = background).

    A grey PNG is returned as is; a colour one gives its red channel, the channel the NOCS code
    reads as ``cv2.imread(path)[:, :, 2]`` (OpenCV's BGR index 2).
    """
    im = open_image(path, "an 8-bit instance mask PNG")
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
    im = open_image(path, "an 8-bit RGB NOCS coordinate map")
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


def read_npy_header(path: str | os.PathLike[str]) -> tuple[tuple[int, ...], np.dtype, bool, int]:
    """``(shape, dtype, fortran_order, data offset)`` of a ``.npy`` file from its header alone.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a ``.npy`` of format version 1 or 2 (the ones numpy writes for plain arrays).
    """
    path = Path(path)
    with open(path, "rb") as f:
        try:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f".npy format version {version[0]}.{version[1]} (expected 1.0 or 2.0)")
        except (ValueError, EOFError, SyntaxError, TypeError) as e:
            raise ValueError(f"{path}: not a readable .npy header ({type(e).__name__}: {e})") from e
        return tuple(int(n) for n in shape), np.dtype(dtype), bool(fortran), f.tell()


def read_npy(path: str | os.PathLike[str], expected: str = "a numeric .npy array") -> np.ndarray:
    """A ``.npy`` array, read only once its header proves the file holds it.

    The header's shape times the item size must be exactly the bytes after it: a header that claims 160 GB of a
    1 MB file is refused before anything is allocated, and so is a truncated file. Object arrays are refused (their
    data is a pickle); the reading itself never unpickles (``allow_pickle=False``).

    Raises:
        FileNotFoundError: no such file.
        ValueError: naming the file and ``expected``: not a ``.npy``, an object array, or a header whose size
            disagrees with the file's.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected {expected})")
    try:
        shape, dtype, _, offset = read_npy_header(path)
    except ValueError as e:
        raise ValueError(f"{e}; expected {expected}") from None
    if dtype.hasobject:
        raise ValueError(f"{path}: not a readable .npy (object arrays are pickles: refused; expected {expected})")
    need, have = math.prod(shape) * dtype.itemsize, path.stat().st_size - offset
    if need != have:
        raise ValueError(
            f"{path}: not a readable .npy (the header promises a {dtype} array of shape {shape}, {need} bytes, but "
            f"the file holds {have}; expected {expected})"
        )
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise ValueError(f"{path}: not a readable .npy ({type(e).__name__}: {e}; expected {expected})") from e


def check_depth(depth: Any, what: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """The one depth-map check: ``depth`` as ``(H, W) float32`` metres, 0 where there is no depth.

    Every depth map goes through it: the ``.npy`` files (:func:`read_depth_array`: ``predict --depth-file``,
    ``--depth precomputed`` and the training's ``data.depth``), the depth PNGs (:func:`read_depth`), every estimator's
    output and the pipeline's ``depth=`` (``perception.check_depth_output``), every depth source the data loaders and
    the depth evaluation read (``data.sources.frame_depth``) and ``depth precompute``'s writes.

    * a real floating-point array: integers are refused (an integer array in millimetres read as metres would put
      every object a kilometre away; the message says so when the values look like millimetres), and so are
      booleans and complex numbers (an imaginary part is never dropped);
    * leading singleton axes are squeezed (the official pipeline saves ``(1, 1, H, W)``); then ``(H, W)``, the
      image's ``shape[:2]`` when given;
    * NaN, infinite and negative values are no depth and become 0 (the rule of the sensors, whose 0 means none);
    * a finite depth beyond :data:`MAX_DEPTH_M` is refused, with a hint at the unit.

    ``what`` names the file or argument in the errors. The input is never modified.

    Raises:
        ValueError: any of the above.
    """
    try:
        d = np.asarray(depth)
    except (TypeError, ValueError) as e:
        raise ValueError(
            f"{what}: expected a depth map (a float array of metres), got {type(depth).__name__} ({e})"
        ) from None
    kind = d.dtype.kind
    if kind in "iu":
        pos = d[d > 0]
        hint = "convert it to float32 metres"
        if pos.size and np.median(pos) >= 100:
            hint = (
                f"the values (median {np.median(pos):g}, up to {pos.max()}) look like millimetres, as a 16-bit depth "
                "image holds them: save depth / 1000 as float32 metres"
            )
        raise ValueError(f"{what}: integer depth ({d.dtype}); expected a float array of metres ({hint})")
    if kind != "f":
        what_is = {"b": "a boolean array (a mask?)", "c": "complex depth"}.get(kind, f"a {d.dtype} array")
        raise ValueError(f"{what}: {what_is}; expected a real float array of metres")
    while d.ndim > 2 and d.shape[0] == 1:
        d = d[0]
    want = None if shape is None else (int(shape[0]), int(shape[1]))
    if d.ndim != 2 or (want is not None and d.shape != want):
        size = "(H, W)" if want is None else str(want)
        image = "" if want is None else f" (the image is {want[1]}x{want[0]})"
        raise ValueError(f"{what}: expected an {size} depth map in metres, got {d.dtype} shape {d.shape}{image}")
    finite = np.isfinite(d)
    far = finite & (d > MAX_DEPTH_M)  # before the cast: float64 1e300 would become inf (no depth) in float32
    if far.any():
        med = float(np.median(d[finite & (d > 0)]))
        raise ValueError(
            f"{what}: depths up to {float(d[far].max()):g} m ({int(far.sum())} pixels beyond {MAX_DEPTH_M:g} m, the "
            f"farthest a depth map may hold; median {med:g}); expected metres: millimetres (divide by 1000) or "
            "centimetres (by 100)?"
        )
    out = d.astype(np.float32)  # a copy: the caller's array is left as it was
    out[~finite | (d < 0)] = 0.0
    return out


def read_depth_array(path: str | os.PathLike[str], shape: tuple[int, int] | None = None) -> np.ndarray:
    """A precomputed depth map (``.npy``, metres) as ``(H, W) float32``, checked by :func:`check_depth`
    (non-finite and negative values become 0).

    The official pipeline saves the depth head's raw output, shape ``(1, 1, H, W)``; leading
    singleton axes are squeezed. ``shape``, if given, is the image's ``(H, W)`` and must match.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a ``.npy`` whose header matches its size (:func:`read_npy`; pickled objects are refused),
            or not a depth map (:func:`check_depth`: the dtype, the shape, the range).
    """
    raw = read_npy(path, "a monocular depth map .npy, (H, W) or (1, 1, H, W) float metres")
    return check_depth(raw, str(path), shape)
