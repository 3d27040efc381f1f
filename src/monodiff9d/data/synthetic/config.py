"""The generator's parameters (a frozen dataclass, validated on construction: every field's type
against its annotation with :func:`monodiff9d.config_check.check_types`, then the ranges).

The defaults make the randomised (sim-to-real) data of generator 2.x; :meth:`SynthConfig.ideal_sensor` turns the
sensor and camera effects off (exact depth and colour, the one camera) for data that only the scene varies.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from monodiff9d.config_check import check_types, show
from monodiff9d.geometry.camera import CAMERA25, Intrinsics

SPLITS: tuple[str, ...] = ("train", "val")
# 2.0.0: lights, shadows, wider materials, rooms, distractors, per-frame cameras, sensor depth and image effects.
GENERATOR_VERSION = "2.0.0"

#: The texture patterns :attr:`SynthConfig.texture_kinds` may name (see
#: :func:`~monodiff9d.data.synthetic.materials.pattern`); the first five are generator 1.x's.
TEXTURE_KINDS: tuple[str, ...] = (
    "solid",
    "noise",
    "stripes",
    "checker",
    "dots",
    "fractal",
    "gradient",
    "marble",
    "plaid",
    "camo",
    "image",
)
#: The most lights a frame can have (the shader's arrays).
MAX_LIGHTS = 4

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
    "texture_kinds": f"a list of texture kind names (of {', '.join(TEXTURE_KINDS)})",
}

# (min, max) fields of numbers and the range both values must lie in; then those of integers.
_PAIRS: dict[str, tuple[float, float]] = {
    "camera_distance_m": (0.1, 10.0),
    "camera_elevation_deg": (5.0, 90.0),
    "focal_scale": (0.5, 2.0),
    "light_elevation_deg": (5.0, 90.0),
    "light_distance_m": (0.3, 20.0),
    "light_intensity": (0.0, 4.0),
    "light_temperature_k": (1500.0, 15000.0),
    "ambient": (0.0, 1.0),
    "shadow_softness_px": (0.0, 8.0),
    "specular": (0.0, 1.0),
    "shininess": (1.0, 1000.0),
    "distractor_size_m": (0.01, 1.0),
    "image_noise": (0.0, 0.2),
    "exposure_ev": (-3.0, 3.0),
    "saturation": (0.0, 2.0),
    "blur_sigma_px": (0.0, 10.0),
    "motion_blur_px": (1.0, 40.0),
}
_INT_PAIRS: dict[str, tuple[int, int]] = {
    "objects": (1, 254),
    "lights": (1, MAX_LIGHTS),
    "distractors": (0, 30),
    "depth_hole_blobs": (0, 50),
    "jpeg_quality": (1, 100),
}
# Fields in [0, 1] (probabilities and fractions).
_UNIT = (
    "lying_probability",
    "room_probability",
    "depth_edge_holes",
    "depth_surface_holes",
    "blur_probability",
    "motion_blur_probability",
    "jpeg_probability",
)
_EXPECTED.update({name: "a (min, max) tuple of 2 numbers" for name in _PAIRS if name not in _EXPECTED})
_EXPECTED.update({name: "a (min, max) tuple of 2 integers" for name in _INT_PAIRS if name not in _EXPECTED})

#: :meth:`SynthConfig.ideal_sensor`'s values: no sensor or image effects and the one camera of ``intrinsics``
#: (read-only).
IDEAL_SENSOR: Mapping[str, Any] = MappingProxyType(
    {
        "focal_scale": (1.0, 1.0),
        "focal_aspect": 0.0,
        "principal_point_jitter": 0.0,
        "depth_noise": 0.0,
        "depth_edge_holes": 0.0,
        "depth_surface_holes": 0.0,
        "depth_hole_blobs": (0, 0),
        "image_noise": (0.0, 0.0),
        "exposure_ev": (0.0, 0.0),
        "white_balance": 0.0,
        "saturation": (1.0, 1.0),
        "blur_probability": 0.0,
        "motion_blur_probability": 0.0,
        "jpeg_probability": 0.0,
    }
)


def _pair(name: str, v: tuple[float, float], lo: float, hi: float) -> None:
    if len(v) != 2 or not (lo <= v[0] <= v[1] <= hi):
        raise ValueError(f"{name}: expected (min, max) with {lo} <= min <= max <= {hi}, got {v}")


def _in(name: str, v: float, lo: float, hi: float) -> None:
    if not lo <= v <= hi:
        raise ValueError(f"{name}: expected a value in [{lo}, {hi}], got {v}")


@dataclass(frozen=True)
class SynthConfig:
    """Everything that determines the generated data (with the seed and the scene index).

    Units: metres, degrees, pixels of the configured image, Kelvin; ranges are ``(min, max)`` drawn uniformly
    unless said otherwise. The defaults give the randomised data (generator 2.x); :meth:`ideal_sensor` turns
    every sensor, image and camera effect off.

    Scene and objects:
        split: 'train' or 'val' (part of every random stream, so the splits differ for one seed).
        seed: the root seed of every random stream (see :mod:`monodiff9d.data.synthetic.generate`).
        scenes: number of scene folders.
        frames_per_scene: camera views (and lightings) of each scene's table arrangement.
        objects: (min, max) labelled objects per scene.
        lying_probability: chance that a bottle or a can lies on its side.
        scale_ranges: per category (min, max) metric box diagonal, metres.
        model_points: points sampled per model for ``obj_models/camera_<split>.pkl``.
        handle_min_pixels: visible handle pixels for a mug's ``handle_visibility`` to be 1.
        distractors: (min, max) unlabelled clutter objects on the table per scene (boxes, cylinders, spheres,
            tori, capsules, cones, blobs: :mod:`~monodiff9d.data.synthetic.distractors`); they occlude and are in
            the depth, never in the mask (background id), the NOCS map or the labels.
        distractor_size_m: (min, max) bounding-box diagonal of a distractor, metres.
        room_probability: chance that a scene has a room (a floor below the table and walls around it, in the
            depth; walls between the camera and the table are left out of that view); otherwise, and above the
            walls, a procedural backdrop image without depth.

    Camera (per frame):
        intrinsics: the base camera (CAMERA25 by default); its image size is every frame's.
        focal_scale: (min, max) factor on the base fx (and fy) per frame.
        focal_aspect: fy / fx varies by up to this fraction (``fy = fx * (1 + u)``, ``|u| <= focal_aspect``).
        principal_point_jitter: cx, cy move by up to this fraction of the width, height.
        camera_distance_m: (min, max) distance from the camera to its look-at point, metres.
        camera_elevation_deg: (min, max) elevation of the camera above the table plane (its height is
            ``distance * sin(elevation)`` above the look-at point), degrees.
        camera_roll_deg: standard deviation of the camera's roll about its optical axis, degrees.
        Each frame's camera is in its record (``<frame>_files.json``, ``"intrinsics"``); see
        :meth:`monodiff9d.data.nocs.NocsFrameRef.read_intrinsics`.

    Lighting (per frame; point lights, Blinn-Phong):
        lights: (min, max) point lights; the first, the key light, casts the shadows, the others are fills
            (intensity times 0.25-0.75).
        light_elevation_deg, light_distance_m: (min, max) of a light's direction above the table plane, degrees,
            and its distance from the scene's centre, metres (azimuths are uniform).
        light_intensity: (min, max) key-light intensity (1 = a white surface facing it is white).
        light_temperature_k: (min, max) colour temperature of each light, Kelvin (2700 K warm, 6500 K daylight).
        ambient: (min, max) ambient intensity.
        shadows: the key light casts shadows (a shadow map from it: objects and distractors on the table, on
            the floor and on each other). Shading changes only the colour image, never the depth, mask or NOCS.
        shadow_softness_px: (min, max) radius of the shadow filter, shadow-map texels (0 = hard).
        shadow_map_px: the shadow map's side, texels.

    Materials:
        specular: (min, max) specular strength of ordinary parts, drawn per material.
        shininess: (min, max) Blinn-Phong exponent (roughness: low = rough), drawn log-uniformly.
        texture_kinds: the patterns textures are drawn from (:data:`TEXTURE_KINDS`; ``'image'`` is a
            procedural noise picture).

    Sensor depth (the ``_depth.png``; the exact depth goes to ``_depth_clean.png`` when any of these is on):
        depth_noise: ``a`` of the depth noise ``sigma = a * z**2`` (1/m; 0.0015 gives 1.5 mm at 1 m).
        depth_edge_holes: chance that a pixel at a depth edge (a jump of over 2 cm + 2 % of z to a neighbour,
            or next to a pixel without depth) has no depth.
        depth_surface_holes: chance that a pixel of a very dark (IR-absorbing) or saturated specular surface has
            no depth (in clusters).
        depth_hole_blobs: (min, max) random blobs without depth per frame.

    Colour image (per frame, in this order: exposure and white balance, defocus or motion blur, noise,
    saturation, JPEG):
        exposure_ev: (min, max) exposure change, stops.
        white_balance: each of R and B gains varies by up to this fraction (G fixed).
        blur_probability, blur_sigma_px: chance of a defocus blur and its (min, max) Gaussian sigma, pixels.
        motion_blur_probability, motion_blur_px: chance of a linear motion blur and its (min, max) length, pixels.
        image_noise: (min, max) standard deviation of the sensor noise at full signal (signal-dependent: shot
            and read noise), fraction of the range.
        saturation: (min, max) colour saturation factor.
        jpeg_probability, jpeg_quality: chance that the image went through JPEG and its (min, max) quality; the
            decoded pixels are written (``_color.png`` stays a lossless PNG of them).

    Files:
        png_compress_level: zlib level of the PNGs (fixed so the files are byte-identical).
    """

    split: str = "train"
    seed: int = 0
    scenes: int = 10
    frames_per_scene: int = 10
    intrinsics: Intrinsics = CAMERA25
    objects: tuple[int, int] = (1, 6)
    camera_distance_m: tuple[float, float] = (0.35, 1.7)
    camera_elevation_deg: tuple[float, float] = (15.0, 80.0)
    lying_probability: float = 0.2
    scale_ranges: dict[str, tuple[float, float]] = field(default_factory=lambda: dict(DEFAULT_SCALE_RANGES))
    model_points: int = 1024
    handle_min_pixels: int = 10
    png_compress_level: int = 2  # 2, not 3: a third less time on the noisy images for 2-3 % more bytes
    # camera
    focal_scale: tuple[float, float] = (0.85, 1.2)
    focal_aspect: float = 0.01
    principal_point_jitter: float = 0.03
    camera_roll_deg: float = 4.0
    # lighting
    lights: tuple[int, int] = (1, 3)
    light_elevation_deg: tuple[float, float] = (20.0, 85.0)
    light_distance_m: tuple[float, float] = (0.8, 3.0)
    light_intensity: tuple[float, float] = (0.45, 1.1)
    light_temperature_k: tuple[float, float] = (2700.0, 7500.0)
    ambient: tuple[float, float] = (0.1, 0.4)
    shadows: bool = True
    shadow_softness_px: tuple[float, float] = (0.5, 2.5)
    shadow_map_px: int = 1024
    # materials
    specular: tuple[float, float] = (0.0, 1.0)
    shininess: tuple[float, float] = (2.0, 256.0)
    texture_kinds: tuple[str, ...] = TEXTURE_KINDS
    # background and clutter
    room_probability: float = 0.7
    distractors: tuple[int, int] = (0, 4)
    distractor_size_m: tuple[float, float] = (0.04, 0.22)
    # sensor depth
    depth_noise: float = 0.0015
    depth_edge_holes: float = 0.5
    depth_surface_holes: float = 0.5
    depth_hole_blobs: tuple[int, int] = (0, 3)
    # colour image
    exposure_ev: tuple[float, float] = (-0.5, 0.5)
    white_balance: float = 0.08
    blur_probability: float = 0.25
    blur_sigma_px: tuple[float, float] = (0.4, 1.3)
    motion_blur_probability: float = 0.15
    motion_blur_px: tuple[float, float] = (2.0, 7.0)
    image_noise: tuple[float, float] = (0.0, 0.025)
    saturation: tuple[float, float] = (0.8, 1.2)
    jpeg_probability: float = 0.5
    jpeg_quality: tuple[int, int] = (40, 95)

    @classmethod
    def ideal_sensor(cls, **fields: Any) -> SynthConfig:
        """A config whose frames have exact depth and colour and the one camera ``intrinsics`` (:data:`IDEAL_SENSOR`
        over the defaults; the scene, lighting, materials, room and distractors still vary); ``fields`` override."""
        return cls(**{**IDEAL_SENSOR, **fields})

    @property
    def sensor_depth(self) -> bool:
        """Whether ``_depth.png`` differs from the exact depth (then ``_depth_clean.png`` holds that)."""
        return bool(
            self.depth_noise > 0
            or self.depth_edge_holes > 0
            or self.depth_surface_holes > 0
            or self.depth_hole_blobs[1] > 0
        )

    @property
    def camera_varies(self) -> bool:
        """Whether frames have cameras other than ``intrinsics`` (focal length or principal point jitter)."""
        return self.focal_scale != (1.0, 1.0) or self.focal_aspect > 0 or self.principal_point_jitter > 0

    def __post_init__(self) -> None:
        # Lists (as dataset.json writes them) become tuples; every field is then checked against its annotation.
        for name in (*_PAIRS, *_INT_PAIRS, "texture_kinds"):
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
        for name, (lo, hi) in _INT_PAIRS.items():
            v = getattr(self, name)
            if not (lo <= v[0] <= v[1] <= hi):
                raise ValueError(f"{name}: expected (min, max) with {lo} <= min <= max <= {hi}, got {v}")
        for name, (lo, hi) in _PAIRS.items():
            _pair(name, getattr(self, name), lo, hi)
        for name in _UNIT:
            _in(name, getattr(self, name), 0.0, 1.0)
        _in("focal_aspect", self.focal_aspect, 0.0, 0.2)
        _in("principal_point_jitter", self.principal_point_jitter, 0.0, 0.25)
        _in("camera_roll_deg", self.camera_roll_deg, 0.0, 45.0)
        _in("depth_noise", self.depth_noise, 0.0, 0.1)
        _in("white_balance", self.white_balance, 0.0, 0.5)
        if not 64 <= self.shadow_map_px <= 8192:
            raise ValueError(f"shadow_map_px: expected an integer in 64..8192, got {self.shadow_map_px}")
        unknown = [k for k in self.texture_kinds if k not in TEXTURE_KINDS]
        if not self.texture_kinds or unknown or len(set(self.texture_kinds)) != len(self.texture_kinds):
            raise ValueError(
                f"texture_kinds: expected distinct names of {', '.join(TEXTURE_KINDS)} (at least one), "
                f"got {show(self.texture_kinds)}"
            )
        # Every frame's camera must be a valid one: check the extremes of the jitter once here.
        i = self.intrinsics
        for fs in self.focal_scale:
            for a in (-self.focal_aspect, self.focal_aspect):
                for dx in (-self.principal_point_jitter, self.principal_point_jitter):
                    try:
                        Intrinsics.checked(
                            i.fx * fs,
                            i.fx * fs * (1 + a),
                            i.cx + dx * i.width,
                            i.cy + dx * i.height,
                            i.width,
                            i.height,
                            what="a jittered camera",
                        )
                    except ValueError as e:
                        raise ValueError(
                            f"focal_scale, focal_aspect, principal_point_jitter: make an invalid camera ({e})"
                        ) from None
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
