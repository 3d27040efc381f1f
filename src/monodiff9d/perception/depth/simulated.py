"""``simulated-lvm``: ground-truth depth corrupted the way a monocular estimator errs. A BENCHMARK TOOL.

It is not a depth model. For the synthetic world (or any dataset with sensor depth) it stands in for the
monocular "large vision model" depth the paper feeds MonoDiff9D (DINOv2 + a DPT head), so the pipeline can
be trained, evaluated and benchmarked against depth that is wrong in the ways such depth is wrong, without
the weights. Its name (``simulated-lvm``) and its metadata (``{"simulated": True, ...}``) say so wherever
results appear.

The input is the frame's :meth:`~monodiff9d.data.frames.FrameRef.read_clean_depth`: the exact depth where the
data have one beside a sensor-like ``_depth.png`` (the synthetic generator's ``_depth_clean.png``), else the sensor
depth; an estimator errs from the truth, not from a sensor's noise and holes. "Sensor depth" below means it.

The corruption of one frame's sensor depth ``D`` (metres, 0 = no depth), in this order:

1. **Dropped thin parts** (``thin_px``): a grey-scale closing of the depth with a ``(2 thin_px + 1)``
   square replaces foreground structures thinner than the square (a mug handle, a laptop lid seen edge-on,
   object corners) by the background behind them, where that background is more than ``edge_threshold``
   (relative) farther away.
2. **Blurred depth edges** (``edge_blur_px``): near depth discontinuities (a relative jump above
   ``edge_threshold`` between neighbouring pixels) the depth is mixed with its Gaussian blur, with a
   weight falling off with the distance to the discontinuity: foreground and background smear into each
   other over a few pixels, as a DPT head's upsampled patch features make them.
3. **Low-frequency warp** (``warp_amplitude``): the depth is multiplied by ``exp(w(x, y))``, ``w`` a sum
   of ``warp_terms`` random plane cosines of 0.5-``warp_max_cycles`` cycles per image (std
   ``warp_amplitude``): the smooth, image-wide relative errors of a monocular estimate.
4. **Global scale** (``scale_sigma``): the depth is multiplied by one log-normal factor per image,
   ``exp(N(0, scale_sigma^2))``: the metric scale a monocular estimator cannot know.

Invalid sensor pixels (0 or non-finite) stay 0. Every component is off when its parameter is 0; all off,
the output is the sensor depth exactly. The random draws come from ``(seed, frame key, component)`` alone
(:func:`frame_seed`), so a frame always gets the same corruption, whatever the order, the worker or the
other components.

Calibration. The paper (Fig. 1, Sec. IV) reports a mean absolute depth error of the object points of
roughly 10-20 cm for its DINOv2 depth on REAL275. The defaults were tuned so the error of the object points
(sensor-valid pixels under the ground-truth masks) on generated synthetic scenes lies in that range.
Measured on ``monodiff9d synth --scenes 100 --frames 2 --split val --seed 7`` (200 frames, 640x480, 1-6
objects per scene, 0.4-1.5 m camera distance; 741 objects, 5.48 M object pixels), default config (seed 0)::

    mean |error|               0.146 m     median |error|            0.098 m
    90th percentile            0.345 m     mean |error| / depth      0.16
    per-object mean |error|    0.177 m     (median over objects      0.128 m)
    per-image scale (median estimate / sensor under the masks): log std 0.19

With ``seed`` 1 and 2 the mean is 0.131 and 0.130 m, the median 0.095 and 0.098 m (the per-image scale
draws dominate the spread). Alone, the global scale gives about two thirds of the error, the warp a third;
blurred edges and dropped thin parts add about 0.5 cm and 0.1 cm on these chunky synthetic objects (they
matter for the shape of the back-projected points more than for the mean).

Rerun: ``python benchmarks/depth_precompute.py --scenes 100 --frames 2 --split val --seed 7 --measure-error`` (or
:func:`monodiff9d.perception.depth.evaluate.object_depth_error` on any set of frames).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from monodiff9d.config_check import check_types
from monodiff9d.data.frames import FrameRef
from monodiff9d.geometry.camera import Intrinsics

__all__ = ["NAME", "SimulatedLVMConfig", "SimulatedLVMDepth", "corrupt_depth", "frame_seed"]

NAME = "simulated-lvm"

# Independent random streams per component: switching one off leaves the others' draws unchanged.
_THIN, _EDGE, _WARP, _SCALE = 0, 1, 2, 3


@dataclass(frozen=True)
class SimulatedLVMConfig:
    """The corruption of :mod:`~monodiff9d.perception.depth.simulated` (0 switches a component off).

    The defaults give a mean absolute error of the object points of 13-15 cm (median about 10 cm) on the
    generated synthetic scenes (module docstring), inside the 10-20 cm the paper reports for DINOv2 on REAL275.

    Attributes:
        seed: base seed; a frame's draws depend on it and on the frame key only.
        scale_sigma: std of the log of the per-image global scale factor.
        warp_amplitude: std of the log of the low-frequency multiplicative warp.
        warp_terms: number of random plane cosines in the warp.
        warp_max_cycles: highest warp frequency, cycles per image (the lowest is 0.5).
        edge_blur_px: Gaussian sigma, pixels, of the blur at depth discontinuities (also the fall-off
            of its weight with the distance to the discontinuity).
        thin_px: foreground parts narrower than ``2 * thin_px + 1`` pixels are replaced by the background.
        edge_threshold: relative depth jump between neighbouring pixels that counts as a discontinuity
            (and the relative depth gap behind a thin part for it to be dropped).
    """

    seed: int = 0
    scale_sigma: float = 0.17
    warp_amplitude: float = 0.08
    warp_terms: int = 4
    warp_max_cycles: float = 2.0
    edge_blur_px: float = 6.0
    thin_px: int = 4
    edge_threshold: float = 0.04

    def __post_init__(self) -> None:
        check_types(self, f"{NAME}: ")  # every option against its annotation, named
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise ValueError(f"{NAME}: seed: expected a non-negative integer, got {self.seed!r}")
        for f in ("scale_sigma", "warp_amplitude", "edge_blur_px", "edge_threshold"):
            v = getattr(self, f)
            if not (isinstance(v, int | float) and np.isfinite(v) and v >= 0):
                raise ValueError(f"{NAME}: {f}: expected a non-negative number, got {v!r}")
        for f in ("thin_px", "warp_terms"):
            v = getattr(self, f)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= (0 if f == "thin_px" else 1)):
                raise ValueError(f"{NAME}: {f}: expected an integer >= {0 if f == 'thin_px' else 1}, got {v!r}")
        if not (isinstance(self.warp_max_cycles, int | float) and 0.5 <= self.warp_max_cycles <= 64):
            raise ValueError(f"{NAME}: warp_max_cycles: expected a number in [0.5, 64], got {self.warp_max_cycles!r}")
        if self.edge_threshold == 0 and (self.edge_blur_px > 0 or self.thin_px > 0):
            raise ValueError(f"{NAME}: edge_threshold must be positive while edge blur or thin-part drop is on")

    @classmethod
    def off(cls, **overrides: Any) -> SimulatedLVMConfig:
        """Every component switched off (the output is the sensor depth), then ``overrides``."""
        return cls(**{"scale_sigma": 0.0, "warp_amplitude": 0.0, "edge_blur_px": 0.0, "thin_px": 0, **overrides})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def frame_seed(seed: int, key: str, component: int = 0) -> np.random.SeedSequence:
    """The seed sequence of one frame's component: from the base seed and the frame key only."""
    digest = hashlib.blake2b(key.encode("utf-8"), digest_size=16).digest()
    return np.random.SeedSequence([int(seed), int.from_bytes(digest, "little")], spawn_key=(component,))


def _fill_invalid(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Invalid pixels take the value of the nearest valid one (so filters see no zeros)."""
    if valid.all():
        return depth.astype(np.float64)
    from scipy.ndimage import distance_transform_edt

    idx = distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return depth[tuple(idx)].astype(np.float64)


def _discontinuities(d: np.ndarray, threshold: float) -> np.ndarray:
    """Pixels with a 4-neighbour whose depth differs by more than ``threshold`` (relative)."""
    log_d = np.log(d)
    limit = np.log1p(threshold)
    edges = np.zeros(d.shape, bool)
    dy = np.abs(np.diff(log_d, axis=0)) > limit
    dx = np.abs(np.diff(log_d, axis=1)) > limit
    edges[:-1] |= dy
    edges[1:] |= dy
    edges[:, :-1] |= dx
    edges[:, 1:] |= dx
    return edges


def _warp_field(shape: tuple[int, int], cfg: SimulatedLVMConfig, rng: np.random.Generator) -> np.ndarray:
    H, W = shape
    n = cfg.warp_terms
    cycles = rng.uniform(0.5, cfg.warp_max_cycles, n)
    angle = rng.uniform(0.0, 2 * np.pi, n)
    phase = rng.uniform(0.0, 2 * np.pi, n)
    amp = rng.standard_normal(n) * cfg.warp_amplitude * np.sqrt(2.0 / n)  # E[std of the sum] = amplitude
    side = float(max(H, W))
    v = (np.arange(H) + 0.5)[:, None] / side
    u = (np.arange(W) + 0.5)[None, :] / side
    field = np.zeros(shape)
    for k in range(n):
        fu, fv = cycles[k] * np.cos(angle[k]), cycles[k] * np.sin(angle[k])
        field += amp[k] * np.cos(2 * np.pi * (fu * u + fv * v) + phase[k])
    return field


def corrupt_depth(depth: np.ndarray, key: str, config: SimulatedLVMConfig | None = None) -> np.ndarray:
    """``depth`` ((H, W) metres, 0 = none) corrupted as configured, seeded by ``(config.seed, key)``.

    Returns (H, W) float32 metres; pixels without a valid input depth are 0.
    """
    cfg = config or SimulatedLVMConfig()
    d = np.asarray(depth)
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
        raise ValueError(f"{NAME}: expected an (H, W) depth map in metres, got {d.dtype} shape {d.shape}")
    valid = np.isfinite(d) & (d > 0)
    out = np.where(valid, d, 0).astype(np.float32)
    if not valid.any():
        return out
    dropped = cfg.thin_px > 0
    blurred = cfg.edge_blur_px > 0
    if dropped or blurred:
        from scipy import ndimage

        x = _fill_invalid(out, valid)
        if dropped:
            k = 2 * cfg.thin_px + 1
            closed = ndimage.grey_closing(x, size=(k, k), mode="nearest")
            x = np.where(closed > x * (1.0 + cfg.edge_threshold), closed, x)
        if blurred:
            edges = _discontinuities(x, cfg.edge_threshold)
            if edges.any():
                dist = ndimage.distance_transform_edt(~edges)
                w = np.exp(-0.5 * (dist / cfg.edge_blur_px) ** 2)
                smooth = ndimage.gaussian_filter(x, sigma=cfg.edge_blur_px, mode="nearest")
                x = w * smooth + (1.0 - w) * x
        out = np.where(valid, x, 0).astype(np.float32)
    factor = None
    if cfg.warp_amplitude > 0:
        rng = np.random.default_rng(frame_seed(cfg.seed, key, _WARP))
        factor = np.exp(_warp_field(d.shape, cfg, rng))
    if cfg.scale_sigma > 0:
        rng = np.random.default_rng(frame_seed(cfg.seed, key, _SCALE))
        s = float(np.exp(cfg.scale_sigma * rng.standard_normal()))
        factor = s if factor is None else factor * s
    if factor is not None:
        out = np.where(valid, out * factor, 0).astype(np.float32)
    return out


class SimulatedLVMDepth:
    """The ``simulated-lvm`` depth source: a frame's sensor depth through :func:`corrupt_depth`.

    A dataset-frame :class:`~monodiff9d.data.sources.DepthSource` (it reads the frame's depth file), a
    benchmark tool, not a depth model: ``metadata["simulated"]`` is True.

    Args:
        config: the corruption (default :class:`SimulatedLVMConfig`).
        **options: fields of :class:`SimulatedLVMConfig` overriding ``config``'s (``seed=3``, ``thin_px=0``).
    """

    name = NAME

    def __init__(self, config: SimulatedLVMConfig | None = None, **options: Any) -> None:
        cfg = config if config is not None else SimulatedLVMConfig()
        if not isinstance(cfg, SimulatedLVMConfig):
            raise TypeError(f"{NAME}: config: expected a SimulatedLVMConfig, got {type(cfg).__name__}")
        fields = [f.name for f in dataclasses.fields(SimulatedLVMConfig)]
        unknown = sorted(set(options) - set(fields))
        if unknown:
            known = ["config", *fields]
            raise ValueError(f"depth backend {NAME!r}: unknown options {unknown}; its options are {known}")
        self.config = dataclasses.replace(cfg, **options) if options else cfg

    @property
    def metadata(self) -> Mapping[str, Any]:
        return MappingProxyType(
            {
                "simulated": True,
                "benchmark_tool": True,
                "what": "the dataset's sensor depth corrupted like a monocular estimate (global scale, "
                "low-frequency warp, blurred edges, dropped thin parts); not a depth model",
                "input": "the exact depth where the dataset has one (synthetic _depth_clean.png), else sensor depth",
                "config": self.config.to_dict(),
            }
        )

    def __repr__(self) -> str:
        return f"SimulatedLVMDepth({self.config!r})"

    def __call__(self, ref: FrameRef, rgb: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        d = ref.read_clean_depth()
        if d.shape != rgb.shape[:2]:
            raise ValueError(
                f"{NAME} on {ref.key}: sensor depth is {d.shape[1]}x{d.shape[0]} "
                f"but the image is {rgb.shape[1]}x{rgb.shape[0]}"
            )
        return corrupt_depth(d, ref.key, self.config)
