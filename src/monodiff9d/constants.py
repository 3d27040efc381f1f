"""Plain-Python constants that both the library and the command line's argument parsers need.

Importing this module imports nothing but :mod:`typing`, so ``monodiff9d --help`` can show the
choices without loading numpy or torch. Each constant is defined here only; the modules that use it
(:mod:`monodiff9d.geometry.boxes`, :mod:`monodiff9d.geometry.camera`, :mod:`monodiff9d.data.frames`)
import it from here and keep exporting it under the same name.
"""

from __future__ import annotations

from typing import Literal, get_args

#: The three 3D-IoU variants of the NOCS protocol (see :mod:`monodiff9d.geometry.boxes`).
IoUVariant = Literal["legacy", "aabb", "obb"]
IOU_VARIANTS: tuple[str, ...] = get_args(IoUVariant)

#: Environment variable naming the default dataset root.
DATA_ENV = "MONODIFF9D_DATA"

#: The two NOCS datasets' cameras (Wang et al., CVPR 2019) as (fx, fy, cx, cy, width, height);
#: :mod:`monodiff9d.geometry.camera` builds ``CAMERA25`` and ``REAL275`` from them.
CAMERA25_INTRINSICS: tuple[float, float, float, float, int, int] = (577.5, 577.5, 319.5, 239.5, 640, 480)
REAL275_INTRINSICS: tuple[float, float, float, float, int, int] = (591.0125, 590.16775, 322.525, 244.11084, 640, 480)
