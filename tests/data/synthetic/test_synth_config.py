"""SynthConfig's type checks (monodiff9d.config_check): the field is named with what was expected."""

from __future__ import annotations

import pytest

from monodiff9d.data.synthetic import SynthConfig
from monodiff9d.data.synthetic.config import DEFAULT_SCALE_RANGES
from monodiff9d.geometry.camera import Intrinsics


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"scenes": 2.5}, "scenes: expected an integer, got 2.5"),
        ({"scenes": "x"}, "scenes: expected an integer, got 'x'"),
        ({"scenes": True}, "scenes: expected an integer, got True"),
        ({"frames_per_scene": 1.0}, "frames_per_scene: expected an integer, got 1.0"),
        ({"seed": "x"}, "seed: expected an integer, got 'x'"),
        ({"seed": None}, "seed: expected an integer, got None"),
        ({"split": 1}, "split: expected a string, got 1"),
        ({"objects": (3, 1)}, r"objects: expected \(min, max\) with 1 <= min <= max <= 254, got \(3, 1\)"),
        ({"objects": (3,)}, r"objects: expected a \(min, max\) tuple of 2 integers, got \[3\]"),
        ({"objects": (1, 2.5)}, r"objects: expected a \(min, max\) tuple of 2 integers"),
        ({"objects": 3}, r"objects: expected a \(min, max\) tuple of 2 integers, got 3"),
        ({"camera_distance_m": (0.5, "1")}, r"camera_distance_m: expected a \(min, max\) tuple of 2 numbers"),
        ({"lying_probability": "0.2"}, "lying_probability: expected a number, got '0.2'"),
        ({"lying_probability": float("nan")}, "lying_probability: expected a number, got nan"),
        ({"model_points": 10.0}, "model_points: expected an integer, got 10.0"),
        ({"png_compress_level": None}, "png_compress_level: expected an integer, got None"),
        ({"handle_min_pixels": -1}, "handle_min_pixels: expected a non-negative integer"),
        ({"intrinsics": (577.5, 577.5, 319.5, 239.5, 640, 480)}, "intrinsics: expected a monodiff9d.geometry.camera"),
        ({"scale_ranges": [("bottle", (0.1, 0.2))]}, "scale_ranges: expected a mapping"),
        ({"scale_ranges": {**DEFAULT_SCALE_RANGES, "mug": "ab"}}, "scale_ranges: expected a mapping .*'mug'"),
        ({"scale_ranges": {**DEFAULT_SCALE_RANGES, "mug": (0.1, None)}}, r"scale_ranges\['mug'\]: expected"),
        (
            {"scale_ranges": {**DEFAULT_SCALE_RANGES, "mugs": (0.1, 0.2)}},
            r"scale_ranges: unknown categories \['mugs'\]",
        ),
    ],
)
def test_bad_types_name_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SynthConfig(**kwargs)


def test_a_camera_of_a_fractional_size_cannot_be_made():
    """The camera validator refuses it before SynthConfig sees it (was: ``intrinsics.width`` refused here)."""
    with pytest.raises(ValueError, match=r"Intrinsics: image width must be an integer number of pixels, got 80\.5"):
        Intrinsics(100, 100, 40, 30, 80.5, 60)


def test_lists_become_tuples_and_the_defaults_pass():
    cfg = SynthConfig(
        objects=[2, 4], camera_distance_m=[0.5, 1], scale_ranges={**DEFAULT_SCALE_RANGES, "mug": [0.1, 0.2]}
    )
    assert cfg.objects == (2, 4) and cfg.camera_distance_m == (0.5, 1) and cfg.scale_ranges["mug"] == (0.1, 0.2)
    assert SynthConfig(lying_probability=1, seed=0).lying_probability == 1  # an int is a number
    assert SynthConfig().to_dict()["objects"] == [1, 6]
