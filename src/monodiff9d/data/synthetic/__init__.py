"""Procedural CAMERA25-like scenes written in the NOCS on-disk formats (``monodiff9d synth``).

Everything is deterministic for a seed: see :mod:`monodiff9d.data.synthetic.generate` for the
random streams and the output layout, :mod:`~monodiff9d.data.synthetic.writer` for the encodings.
"""

from monodiff9d.data.synthetic.config import GENERATOR_VERSION, IDEAL_SENSOR, SPLITS, TEXTURE_KINDS, SynthConfig
from monodiff9d.data.synthetic.generate import Interrupted, Summary, existing_scenes, generate, generate_scene
from monodiff9d.data.synthetic.meshes import CATEGORY_NAMES, ObjectModel, make_object
from monodiff9d.data.synthetic.writer import coord_png_to_nocs, verify_frame

__all__ = [
    "CATEGORY_NAMES",
    "GENERATOR_VERSION",
    "IDEAL_SENSOR",
    "SPLITS",
    "TEXTURE_KINDS",
    "Interrupted",
    "ObjectModel",
    "Summary",
    "SynthConfig",
    "coord_png_to_nocs",
    "existing_scenes",
    "generate",
    "generate_scene",
    "make_object",
    "verify_frame",
]
