"""The generator's parameters (a frozen dataclass, validated on construction: every field's type
against its annotation with :func:`monodiff9d.config_check.check_types`, then the ranges)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from monodiff9d.config_check import check_types, show
from monodiff9d.geometry.camera import CAMERA25, Intrinsics

SPLITS: tuple[str, ...] = ("train", "val")
GENERATOR_VERSION = "1.0.0"

# Metric box diagonals (metres) drawn per category; about the REAL275/CAMERA25 ranges.
DEFAULT_SCALE_RANGES: dict[str, tuple[float, float]] = {
    "bottle": (0.15, 0.32),
    "bowl": (0.14, 0.28),
    "camera": (0.14, 0.28),
    "can": (0.12, 0.24),
    "laptop": (0.38, 0.6),
    "mug": (0.12, 0.2),
}


# What a field should be, where the checker's own words ("a list of 2 numbers") fit a config file, not Python.
_EXPECTED = {
    "intrinsics": "a monodiff9d.geometry.camera.Intrinsics",
    "objects": "a (min, max) tuple of 2 integers",
    "camera_distance_m": "a (min, max) tuple of 2 numbers",
    "camera_elevation_deg": "a (min, max) tuple of 2 numbers",
    "scale_ranges": "a mapping of category name -> (min, max) tuple of 2 numbers",
}


def _pair(name: str, v: tuple[float, float], lo: float, hi: float) -> None:
    if len(v) != 2 or not (lo <= v[0] <= v[1] <= hi):
        raise ValueError(f"{name}: expected (min, max) with {lo} <= min <= max <= {hi}, got {v}")


@dataclass(frozen=True)
class SynthConfig:
    """Everything that determines the generated data (with the seed and the scene index).

    Attributes:
        split: 'train' or 'val' (part of every random stream, so the splits differ for one seed).
        seed: the root seed of every random stream (see :mod:`monodiff9d.data.synthetic.generate`).
        scenes: number of scene folders.
        frames_per_scene: camera views (and lightings) of each scene's table arrangement.
        intrinsics: the camera, CAMERA25 by default.
        objects: (min, max) objects per scene.
        camera_distance_m: (min, max) distance from the camera to its look-at point, metres.
        camera_elevation_deg: (min, max) elevation of the camera above the table plane, degrees.
        lying_probability: chance that a bottle or a can lies on its side.
        scale_ranges: per category (min, max) metric box diagonal, metres.
        model_points: points sampled per model for ``obj_models/camera_<split>.pkl``.
        handle_min_pixels: visible handle pixels for a mug's ``handle_visibility`` to be 1.
        png_compress_level: zlib level of the PNGs (fixed so the files are byte-identical).
    """

    split: str = "train"
    seed: int = 0
    scenes: int = 10
    frames_per_scene: int = 10
    intrinsics: Intrinsics = CAMERA25
    objects: tuple[int, int] = (1, 6)
    camera_distance_m: tuple[float, float] = (0.4, 1.5)
    camera_elevation_deg: tuple[float, float] = (20.0, 75.0)
    lying_probability: float = 0.2
    scale_ranges: dict[str, tuple[float, float]] = field(default_factory=lambda: dict(DEFAULT_SCALE_RANGES))
    model_points: int = 1024
    handle_min_pixels: int = 10
    png_compress_level: int = 3

    def __post_init__(self) -> None:
        # Lists (as dataset.json writes them) become tuples; every field is then checked against its annotation.
        for name in ("objects", "camera_distance_m", "camera_elevation_deg"):
            if isinstance(getattr(self, name), list):
                object.__setattr__(self, name, tuple(getattr(self, name)))
        if isinstance(self.scale_ranges, dict) and any(isinstance(v, list) for v in self.scale_ranges.values()):
            ranges = {k: tuple(v) if isinstance(v, list) else v for k, v in self.scale_ranges.items()}
            object.__setattr__(self, "scale_ranges", ranges)
        check_types(self, "", _EXPECTED)
        check_types(self.intrinsics, "intrinsics.")
        for k, v in self.scale_ranges.items():  # the checker looks at a mapping, not at its items
            if not (isinstance(k, str) and isinstance(v, tuple) and len(v) == 2):
                raise ValueError(f"scale_ranges: expected {_EXPECTED['scale_ranges']}, got {k!r}: {show(v)}")
            if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
                raise ValueError(f"scale_ranges[{k!r}]: expected a (min, max) tuple of 2 numbers, got {show(v)}")
        if self.split not in SPLITS:
            raise ValueError(f"split: expected one of {SPLITS}, got {self.split!r}")
        if self.seed < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {self.seed!r}")
        if not 1 <= self.scenes <= 99999:
            raise ValueError(f"scenes: expected an integer in 1..99999, got {self.scenes!r}")
        if not 1 <= self.frames_per_scene <= 9999:
            raise ValueError(f"frames_per_scene: expected an integer in 1..9999, got {self.frames_per_scene!r}")
        lo, hi = self.objects
        if not (1 <= lo <= hi <= 254):
            raise ValueError(f"objects: expected (min, max) with 1 <= min <= max <= 254, got {self.objects}")
        _pair("camera_distance_m", self.camera_distance_m, 0.1, 10.0)
        _pair("camera_elevation_deg", self.camera_elevation_deg, 5.0, 90.0)
        if not 0.0 <= self.lying_probability <= 1.0:
            raise ValueError(f"lying_probability: expected a value in [0, 1], got {self.lying_probability}")
        missing = set(DEFAULT_SCALE_RANGES) - set(self.scale_ranges)
        if missing:
            raise ValueError(f"scale_ranges: missing categories {sorted(missing)}")
        unknown = set(self.scale_ranges) - set(DEFAULT_SCALE_RANGES)
        if unknown:
            raise ValueError(
                f"scale_ranges: unknown categories {sorted(unknown)} (expected {sorted(DEFAULT_SCALE_RANGES)})"
            )
        for k, v in self.scale_ranges.items():
            _pair(f"scale_ranges[{k!r}]", v, 0.01, 5.0)
        if self.handle_min_pixels < 0:
            raise ValueError(f"handle_min_pixels: expected a non-negative integer, got {self.handle_min_pixels}")
        if self.model_points < 1:
            raise ValueError(f"model_points: expected a positive integer, got {self.model_points}")
        if not 0 <= self.png_compress_level <= 9:
            raise ValueError(f"png_compress_level: expected 0..9, got {self.png_compress_level}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready parameters (the intrinsics as a dict, tuples as lists)."""
        d = dataclasses.asdict(self)
        d["scale_ranges"] = {k: list(v) for k, v in sorted(self.scale_ranges.items())}
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    def content_params(self) -> dict[str, Any]:
        """The parameters that change a scene's content (all but ``scenes``: adding scenes keeps the rest)."""
        d = self.to_dict()
        d.pop("scenes")
        return d
