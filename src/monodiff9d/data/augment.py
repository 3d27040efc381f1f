"""Training augmentations of the official recipe, each switchable and seeded, in two modes.

The recipe (MonoDiff9D's ``TrainingDataset`` with IST-Net's ``data_augment``):

* colour jitter of the uint8 crop: brightness, contrast, saturation 0.2, hue 0.05, in a random
  order (torchvision ``ColorJitter(0.2, 0.2, 0.2, 0.05)``);
* point jitter: ``clip(0.001 * N(0, 1), -0.005, 0.005)`` metres per coordinate;
* box-size scaling, probability 0.3: factors U(0.8, 1.2) per object axis (x and z share their
  mean for y-symmetric bottles, bowls and cans), applied to the points in the object frame about
  the centre and to the size label;
* rotation/translation, probability 0.3: ``Rm = Rz(c) Ry(b) Rx(a)`` with a, b, c ~ U(-15°, 15°)
  and ``dt ~ U(-5 cm, 5 cm)^3``.

Not in the recipe, off by default: *ground truth with mask noise* (:func:`noisy_mask`), the instance mask
given a segmenter's error modes before the crop and the point sampling (see :class:`AugmentConfig`).

The image crop is never warped, in either mode. The modes differ in how the rigid perturbation
and the symmetric canonicalisation meet:

``official``
    Exactly the published code: points jittered first, the label canonicalised about y, then
    ``p' = Rm (p + dt)``, ``t' = Rm (t + dt)``, ``R' = Rm R``: a rotation about the *camera
    centre*. Points and labels stay consistent with each other, but the object moves across the
    image by up to ``|t| sin 15°`` (tens of centimetres at REAL275 distances) while the crop shows
    it where it was, and ``R'`` is no longer the canonical member of its symmetry orbit, so the
    label of a bottle/bowl/can is no longer unique.

``consistent``
    The labels and the points move together and the label stays canonical: the perturbation is a
    rigid motion about the *object centre* (``p' = Rm (p - t) + t + dt``, ``t' = t + dt``,
    ``R' = Rm R``), the canonicalisation is applied after it, and the point jitter comes last (so
    its size is the configured one). The object stays where the crop shows it (up to ``dt``), but
    the image is not asked to agree with the perturbed orientation: only labels and points are
    guaranteed consistent.

In both modes the object-frame coordinates of every point change exactly by the box scaling ``e``
and the canonical y-rotation ``S``: ``R'^T (p' - t') = S^T diag(e) R^T (p - t)`` (before the point
jitter), so points inside the label box stay inside the (scaled) label box.

All randomness comes from the per-sample :class:`AugmentStreams`; every augmentation draws its
parameters from its own stream whether or not it fires, so switching one off changes no other.

The mask noise acts on the full-image instance mask before :func:`~monodiff9d.data.samples.crop_object`,
so the crop window (from the noisy mask's box), the masked RGB crop and the back-projected points all
see it, while the labels (pose, size) stay the ground truth's. It is the same in both modes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from dataclasses import fields as dataclasses_fields

import numpy as np
from scipy import ndimage

from monodiff9d.data.categories import canonicalized_about_y
from monodiff9d.data.samples import canonicalize_y_rotation

AUGMENT_MODES: tuple[str, ...] = ("official", "consistent")


@dataclass(frozen=True)
class AugmentConfig:
    """Which augmentations run and with what parameters (defaults: the official recipe).

    Attributes:
        mode: 'official' or 'consistent' (see the module docstring).
        color_jitter: jitter the crop's colours with ``brightness``, ``contrast``, ``saturation``
            (factors U(1 - v, 1 + v)) and ``hue`` (shift U(-v, v), in turns).
        point_jitter: add ``clip(point_jitter_std * N(0, 1), +-point_jitter_clip)`` metres.
        box_scale: with probability ``box_scale_p`` scale the object by U(``box_scale_range``) per axis.
        rigid: with probability ``rigid_p`` rotate by up to ``rigid_max_angle_deg`` about each axis
            and shift by up to ``rigid_max_shift`` metres per axis.
        mask_noise: *ground truth with mask noise* (off by default; :func:`noisy_mask`): with probability
            ``mask_noise_p`` the object's instance mask gets a segmenter's error modes before the crop and
            the point sampling. Lengths are fractions of the object's size ``a = sqrt(mask area)``, pixels.
            In this order, each from its own child stream:

            * boundary: the mask's signed distance shifted by ``a * (o + mask_jitter * n(x))``, ``o ~
              U(mask_offset_range)`` (negative erodes, positive dilates) and ``n`` a unit-variance
              low-frequency noise field (white noise Gaussian-filtered with sigma ``a * mask_jitter_scale``),
              so the contour moves by a smooth, spatially varying amount;
            * thin parts (probability ``mask_thin_p``): parts of the ground-truth mask thinner than
              ``2 r``, ``r ~ a * U(mask_thin_radius)``, dropped (a morphological opening; a mug's handle, a
              laptop's lid edge);
            * holes (``mask_hole_p``): a fraction ``U(mask_hole_fraction)`` of the mask dropped in blobs of
              size ``a * mask_hole_scale`` (a smooth noise field thresholded at its quantile; blobs at the
              boundary are bites);
            * bleeding (``mask_bleed_p``): the mask grown by ``a * U(mask_bleed_range)`` into the pixels
              around it, whatever they show (background, other instances), within an angular sector of
              ``U(mask_bleed_angle_deg)`` degrees about the mask's centroid, aimed at the nearest other
              instance when one lies within twice that distance (random otherwise).

            The crop window follows the noisy mask's box. A draw whose mask keeps an IoU with the ground
            truth below ``mask_min_iou`` (a segmenter's mask that poor would not be matched to the object) is
            replaced by the ground-truth mask, as is one with fewer than ``SampleConfig.min_points`` valid
            depth pixels (see :class:`~monodiff9d.data.loaders.TrainingDataset`).

            The defaults are calibrated against the NOCS Mask R-CNN masks of the REAL275 frame
            ``Real/test/scene_4/0004`` (``benchmarks/mask_noise.py``; 6 of its 7 objects matched, the
            laptop missed): per object IoU 0.82-0.93 (mean 0.864), mean boundary distance 1.0-2.2 px
            (0.020-0.047 a), boundary F-score at 2 px 0.55-0.95, over-segmentation 0-3 % and
            under-segmentation 5-18 % of the object's area (the errors are a thin band at the boundary,
            at most 4-6 px from it; IoU quantiles 10/50/90 % 0.82/0.855/0.92). On that frame's 7
            ground-truth masks (200 draws each) the default noise gives IoU quantiles 0.76/0.855/0.92 (min
            0.63) and, per object, median boundary distances 0.031-0.038 a, over-segmentation 0.2-1.8 % and
            under-segmentation 11-15 %: the bulk (boundary offset and jitter) resembles the real masks. The
            Mask R-CNN shows no thin-part, hole or bleeding error on that frame, so their probabilities and
            sizes are not calibrated by it: they are a tail (about one draw in three has one) of the kind the
            release synthetic segmenter shows on the same frame (2 of 7 matched, at 0.89 and 0.82, its laptop
            mask 9 % over; a can at 0.42, unmatched). One frame and six objects are thin evidence: redo the
            comparison on more REAL275 test frames when they are at hand.
    """

    mode: str = "official"
    color_jitter: bool = True
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.05
    point_jitter: bool = True
    point_jitter_std: float = 0.001
    point_jitter_clip: float = 0.005
    box_scale: bool = True
    box_scale_p: float = 0.3
    box_scale_range: tuple[float, float] = (0.8, 1.2)
    rigid: bool = True
    rigid_p: float = 0.3
    rigid_max_angle_deg: float = 15.0
    rigid_max_shift: float = 0.05
    mask_noise: bool = False
    mask_noise_p: float = 1.0
    mask_offset_range: tuple[float, float] = (-0.055, 0.0)
    mask_jitter: float = 0.03
    mask_jitter_scale: float = 0.2
    mask_thin_p: float = 0.15
    mask_thin_radius: tuple[float, float] = (0.03, 0.08)
    mask_hole_p: float = 0.1
    mask_hole_fraction: tuple[float, float] = (0.02, 0.1)
    mask_hole_scale: float = 0.08
    mask_bleed_p: float = 0.15
    mask_bleed_range: tuple[float, float] = (0.05, 0.15)
    mask_bleed_angle_deg: tuple[float, float] = (30.0, 120.0)
    mask_min_iou: float = 0.5

    def __post_init__(self) -> None:
        if self.mode not in AUGMENT_MODES:
            raise ValueError(f"AugmentConfig.mode: expected one of {AUGMENT_MODES}, got {self.mode!r}")
        for name in (
            "brightness",
            "contrast",
            "saturation",
            "point_jitter_std",
            "point_jitter_clip",
            "rigid_max_angle_deg",
            "rigid_max_shift",
        ):
            if not getattr(self, name) >= 0:
                raise ValueError(f"AugmentConfig.{name}: expected a non-negative value, got {getattr(self, name)}")
        if not 0 <= self.hue <= 0.5:
            raise ValueError(f"AugmentConfig.hue: expected a value in [0, 0.5], got {self.hue}")
        for name in ("box_scale_p", "rigid_p"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"AugmentConfig.{name}: expected a probability in [0, 1], got {getattr(self, name)}")
        lo, hi = self.box_scale_range
        if not 0 < lo <= hi:
            raise ValueError(f"AugmentConfig.box_scale_range: expected 0 < min <= max, got {self.box_scale_range}")
        self._check_mask_noise()

    def _check_mask_noise(self) -> None:
        for name in ("mask_noise_p", "mask_thin_p", "mask_hole_p", "mask_bleed_p"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"AugmentConfig.{name}: expected a probability in [0, 1], got {getattr(self, name)}")
        for name in ("mask_jitter",):
            if not getattr(self, name) >= 0:
                raise ValueError(f"AugmentConfig.{name}: expected a non-negative value, got {getattr(self, name)}")
        for name in ("mask_jitter_scale", "mask_hole_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"AugmentConfig.{name}: expected a positive value, got {getattr(self, name)}")
        bounds = {
            "mask_offset_range": (-1.0, 1.0),
            "mask_thin_radius": (0.0, 1.0),
            "mask_hole_fraction": (0.0, 1.0),
            "mask_bleed_range": (0.0, 1.0),
            "mask_bleed_angle_deg": (0.0, 360.0),
        }
        for name, (low, high) in bounds.items():
            value = getattr(self, name)
            if not (len(value) == 2 and low <= value[0] <= value[1] <= high):
                raise ValueError(f"AugmentConfig.{name}: expected {low} <= min <= max <= {high}, got {value}")
        if not 0 <= self.mask_min_iou < 1:
            raise ValueError(f"AugmentConfig.mask_min_iou: expected a value in [0, 1), got {self.mask_min_iou}")

    @classmethod
    def disabled(cls, mode: str = "official") -> AugmentConfig:
        """No augmentation at all (the labels are still canonicalised)."""
        return cls(mode=mode, color_jitter=False, point_jitter=False, box_scale=False, rigid=False)


#: The fields of :class:`AugmentConfig` that configure the mask noise (what ``data.train_masks_options`` may set).
MASK_NOISE_FIELDS: tuple[str, ...] = tuple(
    f.name for f in dataclasses_fields(AugmentConfig) if f.name.startswith("mask_") and f.name != "mask_noise"
)


@dataclass
class AugmentStreams:
    """The independent random streams of one sample's augmentations.

    ``mask`` is the seed sequence's fifth child: the first four (and so every other augmentation's draws)
    are what they were before it existed.
    """

    color: np.random.Generator
    jitter: np.random.Generator
    box: np.random.Generator
    rigid: np.random.Generator
    mask: np.random.Generator | None = None

    @classmethod
    def from_seed(cls, seed: np.random.SeedSequence) -> AugmentStreams:
        return cls(*(np.random.default_rng(s) for s in seed.spawn(5)))


@dataclass(frozen=True, eq=False)
class PoseAugmentation:
    """What the geometric augmentations did to one sample.

    Attributes:
        box_scale: (3,) factors applied along the object axes (ones when not applied).
        rotation: (3, 3) ``Rm`` (identity when not applied).
        shift: (3,) ``dt`` metres (zeros when not applied).
        pivot: 'camera' (official) or 'object' (consistent).
        canonicalization: (3, 3) y-rotation ``S`` the label was right-multiplied by (identity if none).
    """

    box_scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    shift: np.ndarray = field(default_factory=lambda: np.zeros(3))
    pivot: str = "camera"
    canonicalization: np.ndarray = field(default_factory=lambda: np.eye(3))


def _gray(img: np.ndarray) -> np.ndarray:
    """ITU-R 601 luma of (..., 3) float RGB (torchvision's ``rgb_to_grayscale`` weights)."""
    return img[..., 0] * 0.2989 + img[..., 1] * 0.587 + img[..., 2] * 0.114


def _blend(img: np.ndarray, other: np.ndarray | float, ratio: float) -> np.ndarray:
    return np.clip(ratio * img + (1.0 - ratio) * other, 0.0, 255.0)


def _shift_hue(rgb: np.ndarray, shift: float) -> np.ndarray:
    """Rotate the HSV hue of (..., 3) RGB in [0, 1] by ``shift`` turns (saturation, value kept)."""
    # Elementwise over the channels (numpy reductions over a length-3 last axis are slow).
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    v = np.maximum(np.maximum(r, g), b)
    delta = v - np.minimum(np.minimum(r, g), b)
    s = delta / np.where(v > 0, v, 1.0)
    d = np.where(delta > 0, delta, 1.0)
    h = np.where(v == r, (g - b) / d, np.where(v == g, 2.0 + (b - r) / d, 4.0 + (r - g) / d))
    h = h * (1.0 / 6.0) + shift
    h -= np.floor(h)  # mod 1
    # The closed form of HSV -> RGB: channel n (R 5, G 3, B 1) is v - v s clip(min(k, 4 - k), 0, 1)
    # with k = (n + 6 h) mod 6.
    vs = v * s
    out = np.empty_like(rgb)
    for c, n in enumerate((5.0, 3.0, 1.0)):
        k = n + 6.0 * h
        k = np.where(k >= 6.0, k - 6.0, k)
        out[..., c] = v - vs * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return out


def color_jitter(rgb: np.ndarray, rng: np.random.Generator, config: AugmentConfig = AugmentConfig()) -> np.ndarray:
    """Jitter an (S, S, 3) uint8 RGB crop: torchvision ``ColorJitter`` semantics (factors, random
    order, the tensor kernels' formulas), seeded by ``rng``.

    Written in numpy on purpose: torch's multi-threaded reductions (the contrast mean) round
    differently with the thread count, and a DataLoader worker runs one thread while the main
    process runs several; a sample must not depend on where it was built.
    """
    order = rng.permutation(4)
    b = rng.uniform(max(0.0, 1 - config.brightness), 1 + config.brightness)
    c = rng.uniform(max(0.0, 1 - config.contrast), 1 + config.contrast)
    s = rng.uniform(max(0.0, 1 - config.saturation), 1 + config.saturation)
    h = rng.uniform(-config.hue, config.hue)
    img = rgb.astype(np.float32)
    for i in order:
        # Each step ends on uint8 values, as each torchvision step returns a uint8 image.
        if i == 0 and config.brightness > 0:
            img = np.trunc(_blend(img, 0.0, b))
        elif i == 1 and config.contrast > 0:
            img = np.trunc(_blend(img, float(np.floor(_gray(img)).mean()), c))
        elif i == 2 and config.saturation > 0:
            img = np.trunc(_blend(img, np.floor(_gray(img))[..., None], s))
        elif i == 3 and config.hue > 0:
            img = np.trunc(_shift_hue(img * (1.0 / 255.0), h) * (256.0 - 1e-3))
    return img.astype(np.uint8)


def jitter_points(points: np.ndarray, rng: np.random.Generator, std: float = 0.001, clip: float = 0.005) -> np.ndarray:
    """``points + clip(std * N(0, 1), -clip, clip)`` per coordinate, metres."""
    noise = np.clip(std * rng.standard_normal(points.shape), -clip, clip)
    return (points + noise).astype(points.dtype)


def euler_rotation(ax: float, ay: float, az: float) -> np.ndarray:
    """``Rz(az) Ry(ay) Rx(ax)`` for angles in degrees (the official ``get_rotation``)."""
    x, y, z = (math.radians(v) for v in (ax, ay, az))
    Rx = np.array([[1, 0, 0], [0, math.cos(x), -math.sin(x)], [0, math.sin(x), math.cos(x)]])
    Ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    Rz = np.array([[math.cos(z), -math.sin(z), 0], [math.sin(z), math.cos(z), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def augment_pose(
    points: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    size: np.ndarray,
    class_id: int,
    streams: AugmentStreams,
    config: AugmentConfig = AugmentConfig(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, PoseAugmentation]:
    """Box scaling and rigid perturbation of one object, with the mode's canonicalisation.

    Args:
        points: (N, 3) metres, camera frame.
        R: (3, 3) label rotation as labelled (not canonicalised: this function canonicalises
            bottle/bowl/can at the mode's point, before the motion in 'official', after it in
            'consistent').
        t: (3,) metres; size: (3,) metric extents.
        class_id: NOCS class id (decides the symmetric handling).
    Returns:
        ``(points, R, t, size, record)`` float64 (points keep their dtype).
    """
    pts = points.astype(np.float64)
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64)
    size = np.asarray(size, np.float64)
    symmetric = canonicalized_about_y(class_id)
    S_total = np.eye(3)
    if config.mode == "official" and symmetric:
        R, S_total = canonicalize_y_rotation(R)

    # Box scaling; parameters always drawn so the stream does not depend on the outcome.
    fire_box = streams.box.random() < config.box_scale_p
    lo, hi = config.box_scale_range
    e = streams.box.uniform(lo, hi, 3)
    if symmetric:  # a solid of revolution must stay one: x and z share their mean factor
        e[0] = e[2] = 0.5 * (e[0] + e[2])
    if not (config.box_scale and fire_box):
        e = np.ones(3)
    else:
        pts = ((pts - t) @ R) * e @ R.T + t
        size = size * e

    fire_rigid = streams.rigid.random() < config.rigid_p
    a = config.rigid_max_angle_deg
    Rm = euler_rotation(*streams.rigid.uniform(-a, a, 3))
    dt = streams.rigid.uniform(-config.rigid_max_shift, config.rigid_max_shift, 3)
    if not (config.rigid and fire_rigid):
        Rm, dt = np.eye(3), np.zeros(3)
    elif config.mode == "official":
        pts = (pts + dt) @ Rm.T
        t = Rm @ (t + dt)
        R = Rm @ R
    else:
        pts = (pts - t) @ Rm.T + t + dt
        t = t + dt
        R = Rm @ R

    if config.mode == "consistent" and symmetric:
        R, S_total = canonicalize_y_rotation(R)
    pivot = "camera" if config.mode == "official" else "object"
    record = PoseAugmentation(e, Rm, dt, pivot, S_total)
    return pts.astype(points.dtype), R, t, size, record


def augment_training_sample(
    rgb: np.ndarray,
    points: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    size: np.ndarray,
    class_id: int,
    streams: AugmentStreams,
    config: AugmentConfig = AugmentConfig(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, PoseAugmentation]:
    """All augmentations of one training sample, in the mode's order.

    Args:
        rgb: (S, S, 3) uint8 masked crop; points: (N, 3) metres; R, t, size: the labels as
            labelled (uncanonicalised).
    Returns:
        ``(rgb, points, R, t, size, record)`` with the rotation canonicalised for bottle/bowl/can.
    """
    if config.color_jitter:
        rgb = color_jitter(rgb, streams.color, config)
    jitter = config.point_jitter
    if jitter and config.mode == "official":  # the published code jitters right after sampling
        points = jitter_points(points, streams.jitter, config.point_jitter_std, config.point_jitter_clip)
    points, R, t, size, record = augment_pose(points, R, t, size, class_id, streams, config)
    if jitter and config.mode == "consistent":
        points = jitter_points(points, streams.jitter, config.point_jitter_std, config.point_jitter_clip)
    return rgb, points, R, t, size, record


# ----------------------------------------------------------------------------------------------
# Ground truth with mask noise.
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MaskNoise:
    """What :func:`noisy_mask` made of one object's mask.

    Attributes:
        mask: (H, W) bool, the mask to crop with (the ground truth's when nothing was applied).
        box: ``(y1, x1, y2, x2)`` of ``mask`` (exclusive ends).
        applied: the noisy mask is used (False: the noise did not fire, or the draw fell back).
        operations: what was done, in order (``'boundary'``, ``'thin'``, ``'holes'``, ``'bleed'``), or the
            reason of a fall-back (``'fallback: ...'``).
        iou: the noisy mask's IoU with the ground truth (1.0 when not applied).
    """

    mask: np.ndarray
    box: tuple[int, int, int, int]
    applied: bool = False
    operations: tuple[str, ...] = ()
    iou: float = 1.0


def _edt(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance of every True pixel to the nearest False one (0 on False pixels)."""
    if mask.all():  # no False pixel to measure from: as far as the array allows
        return np.full(mask.shape, float(sum(mask.shape)))
    return ndimage.distance_transform_edt(mask)


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    """Unit-variance low-frequency noise: white noise Gaussian-filtered with ``sigma`` pixels.

    Made on a grid ``step ~ sigma / 3`` times coarser and interpolated (bilinear): the same field, to the
    interpolation, at a fraction of a full-resolution filter's cost.
    """
    sigma = max(float(sigma), 0.5)
    step = max(1, int(sigma / 3))
    coarse = (-(-shape[0] // step) + 1, -(-shape[1] // step) + 1)
    f = ndimage.gaussian_filter(rng.standard_normal(coarse), sigma / step, mode="reflect")
    if step > 1:
        f = ndimage.zoom(f, step, order=1, grid_mode=False)
    f = f[: shape[0], : shape[1]]
    sd = float(f.std())
    return f / sd if sd > 0 else f


def _box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """:func:`~monodiff9d.data.samples.mask_box` by row and column reductions (no index arrays)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return (0, 0, 0, 0)
    return int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int(np.count_nonzero(a | b))
    return int(np.count_nonzero(a & b)) / union if union else 0.0


def noisy_mask(
    mask: np.ndarray,
    rng: np.random.Generator,
    config: AugmentConfig = AugmentConfig(mask_noise=True),
    others: np.ndarray | None = None,
) -> MaskNoise:
    """One object's instance mask with a segmenter's error modes (:class:`AugmentConfig`'s ``mask_*`` fields).

    Args:
        mask: (H, W) bool, the ground-truth instance mask (full image).
        rng: the sample's mask stream (:attr:`AugmentStreams.mask`); each operation draws its parameters from its
            own child stream whether or not it fires, so switching one off changes no other.
        config: the parameters (``mask_noise`` itself is not consulted: callers decide whether to call).
        others: (H, W) bool, the pixels of the frame's other instances (bleeding aims at the nearest); None: none.
    Returns:
        A :class:`MaskNoise`; the ground-truth mask and its box when the noise does not fire, and also, as a
        fall-back, when the noisy mask is empty or its IoU with the ground truth is below ``mask_min_iou``.
    """
    mask = np.asarray(mask, dtype=bool)
    fire = rng.random() < config.mask_noise_p
    edge_rng, thin_rng, hole_rng, bleed_rng = rng.spawn(4)
    offset = edge_rng.uniform(*config.mask_offset_range)
    fire_thin = thin_rng.random() < config.mask_thin_p
    thin_r = thin_rng.uniform(*config.mask_thin_radius)
    fire_hole = hole_rng.random() < config.mask_hole_p
    hole_f = hole_rng.uniform(*config.mask_hole_fraction)
    fire_bleed = bleed_rng.random() < config.mask_bleed_p
    bleed_d = bleed_rng.uniform(*config.mask_bleed_range)
    bleed_w = math.radians(bleed_rng.uniform(*config.mask_bleed_angle_deg))
    bleed_dir = bleed_rng.uniform(-math.pi, math.pi)

    area = int(np.count_nonzero(mask))
    if not fire or area == 0:
        return MaskNoise(mask, _box(mask))
    a = math.sqrt(area)
    # Work in a window around the object that holds every pixel the noise can reach (whatever fires, so that the
    # noise fields, drawn over the window, do not depend on which operations are on).
    reach = max(abs(config.mask_offset_range[0]), abs(config.mask_offset_range[1])) + 4.0 * config.mask_jitter
    reach += 2.0 * config.mask_bleed_range[1]
    pad = math.ceil(a * reach) + 2
    y1, x1, y2, x2 = _box(mask)
    H, W = mask.shape
    win = (slice(max(0, y1 - pad), min(H, y2 + pad)), slice(max(0, x1 - pad), min(W, x2 + pad)))
    m0 = mask[win]
    inside = _edt(m0)
    ops = ["boundary"]

    # Boundary: the signed distance (> 0 inside, the contour at 0) shifted by a smooth offset field.
    sdf = np.where(m0, inside - 0.5, 0.5 - _edt(~m0))
    shift = offset
    if config.mask_jitter > 0:
        shift = offset + config.mask_jitter * _smooth_noise(edge_rng, m0.shape, config.mask_jitter_scale * a)
    m = sdf + a * shift > 0
    if fire_thin:  # opening of the ground truth by a disc of radius r, through two distance transforms
        r = thin_r * a
        core = inside > r
        m &= (_edt(~core) <= r) if core.any() else np.zeros_like(m)
        ops.append("thin")
    if fire_hole and m.any():
        f = _smooth_noise(hole_rng, m.shape, config.mask_hole_scale * a)
        m &= ~(f > np.quantile(f[m], 1.0 - hole_f))
        ops.append("holes")
    if fire_bleed and m.any():
        d = bleed_d * a
        dist = _edt(~m)
        rows, cols = np.indices(m.shape)
        cy, cx = rows[m].mean(), cols[m].mean()
        if others is not None:
            near = others[win] & ~m & (dist <= 2.0 * d)
            if near.any():
                j = int(np.argmin(np.where(near, dist, np.inf)))
                bleed_dir = math.atan2(j // m.shape[1] - cy, j % m.shape[1] - cx)
        angle = np.angle(np.exp(1j * (np.arctan2(rows - cy, cols - cx) - bleed_dir)))
        m |= ~m & (dist <= d) & (np.abs(angle) <= 0.5 * bleed_w)
        ops.append("bleed")

    iou = _iou(m, m0)
    if not m.any() or iou < config.mask_min_iou:
        why = "empty" if not m.any() else f"IoU {iou:.2f} < mask_min_iou {config.mask_min_iou}"
        return MaskNoise(mask, (y1, x1, y2, x2), False, (f"fallback: {why}",), 1.0)
    out = np.zeros_like(mask)
    out[win] = m
    by1, bx1, by2, bx2 = _box(m)
    box = (by1 + win[0].start, bx1 + win[1].start, by2 + win[0].start, bx2 + win[1].start)
    return MaskNoise(out, box, True, tuple(ops), iou)


def mask_error_stats(pred: np.ndarray, gt: np.ndarray, tolerance: float = 2.0) -> dict[str, float]:
    """How a predicted mask differs from the ground truth's (both (H, W) bool).

    Returns:
        ``iou``; ``boundary_f``: the F-score of the boundary pixels (``m & ~erosion(m)``) matched within
        ``tolerance`` pixels of the other mask's boundary; ``boundary_distance``: the symmetric mean distance
        between the two boundaries, pixels; ``over`` / ``under``: predicted pixels off the ground truth / ground-truth
        pixels missed, as fractions of the ground truth's area; ``size``: ``sqrt`` of the ground truth's area.
    """
    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    area = int(np.count_nonzero(gt))
    stats = {"iou": _iou(pred, gt), "size": math.sqrt(area)}
    bp, bg = pred & ~ndimage.binary_erosion(pred), gt & ~ndimage.binary_erosion(gt)
    if bp.any() and bg.any():
        d_pg = ndimage.distance_transform_edt(~bg)[bp]
        d_gp = ndimage.distance_transform_edt(~bp)[bg]
        precision, recall = float((d_pg <= tolerance).mean()), float((d_gp <= tolerance).mean())
        f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
        stats.update(boundary_f=f, boundary_distance=0.5 * float(d_pg.mean() + d_gp.mean()))
    else:
        stats.update(boundary_f=0.0, boundary_distance=float("inf"))
    stats["over"] = int(np.count_nonzero(pred & ~gt)) / max(area, 1)
    stats["under"] = int(np.count_nonzero(gt & ~pred)) / max(area, 1)
    return stats
