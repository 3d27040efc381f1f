"""Per-object samples: what the network sees of one object (the official MonoDiff9D/DPDN recipe).

From a frame's colour image, a depth map (metres), an object's mask and its 2D box:

1. the square crop window around the box (:func:`square_crop_window`, the NOCS methods'
   ``get_bbox``: side rounded up to a multiple of 40 px, at most 440 px, shifted into the image);
2. the object's pixels inside that window with valid depth (``mask & depth > 0``);
3. ``num_points`` of them drawn at random (with replacement when there are at most that many),
   back-projected with the frame's intrinsics: (N, 3) metres, camera frame;
4. the RGB crop of the window with everything off those pixels set to black, resized to
   ``crop_size`` (bilinear, half-pixel centres, no antialiasing: OpenCV's ``INTER_LINEAR``), then
   ImageNet-normalised (:func:`normalize_rgb`);
5. for training, the labels ``R, t, s`` with ``s = scale * extents`` (metric size) and the rotation
   of bottles, bowls and cans canonicalised about y (:func:`canonicalize_y_rotation`).

Randomness comes only from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from monodiff9d.data.categories import canonicalized_about_y
from monodiff9d.data.frames import GroundTruth
from monodiff9d.geometry.camera import Intrinsics, backproject_pixels

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


@dataclass(frozen=True)
class SampleConfig:
    """How a per-object sample is cut out.

    Attributes:
        crop_size: side of the RGB crop fed to the network, pixels (192 in the paper).
        num_points: points per object (1024).
        min_points: fewest valid depth pixels an object needs to be used at test time (the
            official test code keeps objects with more than 16).
        crop_step: the crop side is rounded up to a multiple of this (40, ``get_bbox``).
        crop_max: largest crop side before the image size caps it (440, ``get_bbox``).
        mask_rgb: black out the crop's pixels off the object (as MonoDiff9D does; DPDN does not).
    """

    crop_size: int = 192
    num_points: int = 1024
    min_points: int = 17
    crop_step: int = 40
    crop_max: int = 440
    mask_rgb: bool = True

    def __post_init__(self) -> None:
        for name in ("crop_size", "num_points", "min_points", "crop_step", "crop_max"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"SampleConfig.{name}: expected a positive integer, got {v!r}")


class UnusableObject(ValueError):
    """An object has too few valid depth pixels under its mask inside its crop window."""


@dataclass(frozen=True, eq=False)
class ObjectCrop:
    """The geometric part of a sample, before colour augmentation and normalisation.

    Attributes:
        rgb: (S, S, 3) uint8 masked RGB crop.
        points: (N, 3) float32 metres, camera frame.
        pixels: (N, 2) int64 ``(row, col)`` full-image pixel of each point.
        window: ``(rmin, rmax, cmin, cmax)``, the square crop window (exclusive ends).
        num_valid: object pixels with valid depth in the window (before resampling to N).
    """

    rgb: np.ndarray
    points: np.ndarray
    pixels: np.ndarray
    window: tuple[int, int, int, int]
    num_valid: int


@dataclass(frozen=True, eq=False)
class ObjectSample:
    """One network input (and, for training, its labels); see :class:`monodiff9d.data.batch.ObjectBatch`.

    Attributes:
        rgb: (3, S, S) float32, ImageNet-normalised masked crop.
        points: (N, 3) float32 metres, camera frame.
        category: NOCS class id 1..6.
        rotation: (3, 3) float32 object-to-camera (canonicalised about y for bottle/bowl/can), or None.
        translation: (3,) float32 metres, camera frame, or None.
        size: (3,) float32 metric box extents, metres, or None.
        handle_visible: mug handle visible (True for the other classes and at test time).
        frame_key: the source frame's key.
        index: the object's index in the frame's ground truth (training) or detections (test).
        score: detection score (1.0 for ground truth).
        window: the crop window ``(rmin, rmax, cmin, cmax)``.
        pixels: (N, 2) int64 ``(row, col)`` of each point in the full image.
    """

    rgb: np.ndarray
    points: np.ndarray
    category: int
    rotation: np.ndarray | None = None
    translation: np.ndarray | None = None
    size: np.ndarray | None = None
    handle_visible: bool = True
    frame_key: str = ""
    index: int = -1
    score: float = 1.0
    window: tuple[int, int, int, int] = (0, 0, 0, 0)
    pixels: np.ndarray | None = None


def square_crop_window(
    box: tuple[int, int, int, int] | np.ndarray,
    image_hw: tuple[int, int],
    step: int = 40,
    max_size: int = 440,
) -> tuple[int, int, int, int]:
    """The NOCS methods' square crop window around a ``(y1, x1, y2, x2)`` box (``get_bbox``).

    The side is ``(max(h, w) // step + 1) * step`` capped at ``min(max_size, H, W)``, centred on the
    box centre (integer division, as the original) and shifted to lie inside the image.

    Returns:
        ``(rmin, rmax, cmin, cmax)`` with exclusive ends.
    """
    y1, x1, y2, x2 = (int(v) for v in box)
    H, W = int(image_hw[0]), int(image_hw[1])
    size = (max(y2 - y1, x2 - x1) // step + 1) * step
    size = min(size, max_size, H, W)
    cy, cx = (y1 + y2) // 2, (x1 + x2) // 2
    rmin, cmin = cy - size // 2, cx - size // 2
    rmax, cmax = rmin + size, cmin + size
    # Shift (never shrink) into the image, the original's order: top/left first, then bottom/right.
    if rmin < 0:
        rmax, rmin = rmax - rmin, 0
    if cmin < 0:
        cmax, cmin = cmax - cmin, 0
    if rmax > H:
        rmin, rmax = rmin - (rmax - H), H
    if cmax > W:
        cmin, cmax = cmin - (cmax - W), W
    return rmin, rmax, cmin, cmax


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """``(y1, x1, y2, x2)`` of a bool mask, exclusive ends; (0, 0, 0, 0) for an empty mask."""
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return (0, 0, 0, 0)
    return int(ys.min()), int(xs.min()), int(ys.max()) + 1, int(xs.max()) + 1


def _linear_taps(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # Half-pixel centres; sources left of the first pixel clamp to it (OpenCV / torch semantics).
    src = np.maximum((np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5, 0.0)
    i0 = np.minimum(np.floor(src).astype(np.int64), n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    return i0, i1, (src - i0).astype(np.float32)


def resize_bilinear(image: np.ndarray, size: int) -> np.ndarray:
    """(h, w, C) uint8 -> (size, size, C) uint8, bilinear with half-pixel centres and no
    antialiasing: what OpenCV's ``INTER_LINEAR`` computes, to its fixed-point rounding.

    Written in numpy on purpose: torch's CPU kernel rounds differently with the thread count
    (a DataLoader worker runs one thread), and a sample must not depend on where it was built.
    """
    h, w = image.shape[:2]
    r0, r1, wr = _linear_taps(h, size)
    c0, c1, wc = _linear_taps(w, size)
    img = image.astype(np.float32)
    rows = img[r0] * (1.0 - wr)[:, None, None] + img[r1] * wr[:, None, None]
    out = rows[:, c0] * (1.0 - wc)[None, :, None] + rows[:, c1] * wc[None, :, None]
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def normalize_rgb(rgb: np.ndarray) -> np.ndarray:
    """(S, S, 3) uint8 RGB -> (3, S, S) float32 ImageNet-normalised (torchvision ToTensor + Normalize)."""
    x = rgb.astype(np.float32) * np.float32(1.0 / 255.0)
    x = (x - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def denormalize_rgb(x: np.ndarray) -> np.ndarray:
    """Inverse of :func:`normalize_rgb`: (3, S, S) float -> (S, S, 3) uint8 (for figures and checks)."""
    y = np.asarray(x, dtype=np.float32).transpose(1, 2, 0) * IMAGENET_STD + IMAGENET_MEAN
    return np.clip(np.round(y * 255.0), 0, 255).astype(np.uint8)


def crop_object(
    rgb: np.ndarray,
    depth: np.ndarray,
    mask: np.ndarray,
    box: tuple[int, int, int, int],
    intrinsics: Intrinsics,
    rng: np.random.Generator,
    config: SampleConfig = SampleConfig(),
    min_points: int = 1,
) -> ObjectCrop:
    """Cut one object out of a frame (steps 1-4 of the module docstring, before normalisation).

    Args:
        rgb: (H, W, 3) uint8 RGB.
        depth: (H, W) metres, 0 / non-finite = missing.
        mask: (H, W) bool, the object.
        box: ``(y1, x1, y2, x2)`` exclusive ends (label bbox, Mask R-CNN roi, segmenter box).
        intrinsics: the frame's camera (its size must match the image).
        rng: draws the points.
        min_points: raise :class:`UnusableObject` below this many valid pixels.
    Raises:
        ValueError: mismatched shapes; :class:`UnusableObject`: too few valid pixels.
    """
    H, W = rgb.shape[:2]
    if depth.shape != (H, W) or mask.shape != (H, W):
        raise ValueError(f"crop_object: image {W}x{H}, depth {depth.shape[::-1]}, mask {mask.shape[::-1]} differ")
    if intrinsics.width != W or intrinsics.height != H:
        raise ValueError(
            f"crop_object: image is {W}x{H} but the intrinsics are for {intrinsics.width}x{intrinsics.height}"
        )
    rmin, rmax, cmin, cmax = square_crop_window(box, (H, W), config.crop_step, config.crop_max)
    d = depth[rmin:rmax, cmin:cmax]
    valid = mask[rmin:rmax, cmin:cmax] & (d > 0) & np.isfinite(d)
    rows, cols = np.nonzero(valid)  # row-major, the official ``flatten().nonzero()`` order
    n = int(rows.size)
    if n < max(1, min_points):
        raise UnusableObject(f"{n} valid depth pixels under the mask in window {(rmin, rmax, cmin, cmax)}")
    N = config.num_points
    idx = rng.choice(n, N, replace=n <= N)
    r, c = rows[idx], cols[idx]
    points = backproject_pixels(r + rmin, c + cmin, d[r, c], intrinsics).astype(np.float32)
    crop = rgb[rmin:rmax, cmin:cmax]
    if config.mask_rgb:
        crop = crop * valid[..., None].astype(np.uint8)
    crop = resize_bilinear(crop, config.crop_size)
    pixels = np.stack([r + rmin, c + cmin], axis=-1).astype(np.int64)
    return ObjectCrop(crop, points, pixels, (rmin, rmax, cmin, cmax), n)


def canonicalize_y_rotation(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The official canonical label of a y-symmetric object: ``R @ S`` with ``S`` a rotation
    about the object y axis chosen from ``R`` alone.

    With ``a = R00 + R22`` and ``b = R02 - R20``, ``S = [[a, 0, -b], [0, 1, 0], [b, 0, a]] / hypot(a, b)``.
    ``R @ S`` maximises ``(R S)00 + (R S)22`` over all y-rotations ``S``, so every label of the
    symmetry orbit ``{R Ry(phi)}`` maps to the same matrix: the label becomes unique, while the y
    axis (``R[:, 1]``), the centre and the size, hence the object's symmetric box, are unchanged.
    The maximum is not unique (``a = b = 0``) exactly when the object y axis points along the
    camera's -y (an upright object seen by a level camera); ``R`` is then kept as it is.

    Returns:
        ``(R @ S, S)``, float64.
    """
    R = np.asarray(R, dtype=np.float64)
    a, b = R[0, 0] + R[2, 2], R[0, 2] - R[2, 0]
    r = float(np.hypot(a, b))
    if r < 1e-12:
        return R.copy(), np.eye(3)
    a, b = a / r, b / r
    S = np.array([[a, 0.0, -b], [0.0, 1.0, 0.0], [b, 0.0, a]])
    return R @ S, S


def object_labels(
    gt: GroundTruth, k: int, canonicalize: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """The training labels of object ``k``: ``(R (3, 3), t (3,), size (3,), handle_visible)``,
    float64, with the rotation canonicalised about y for bottle, bowl and can (``canonicalize``)."""
    R = gt.rotations[k].astype(np.float64)
    if canonicalize and canonicalized_about_y(int(gt.class_ids[k])):
        R, _ = canonicalize_y_rotation(R)
    return R, gt.translations[k].astype(np.float64), gt.sizes[k].astype(np.float64), bool(gt.handle_visible[k])
