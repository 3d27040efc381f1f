"""The NOCS category registry: ids, names, ShapeNet synsets, display colours, symmetry, and the
cameras of the datasets.

Ids follow the NOCS results files: 0 is background, 1..6 are bottle, bowl, camera, can, laptop, mug.
Symmetry is the shared table of :mod:`monodiff9d.geometry.symmetry` (``Category.symmetry``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from monodiff9d.geometry.camera import CAMERA25, REAL275, Intrinsics
from monodiff9d.geometry.symmetry import Symmetry, symmetry_of


@dataclass(frozen=True)
class Category:
    id: int
    name: str
    synset: str  # ShapeNetCore synset id used by the CAMERA dataset
    colour: tuple[int, int, int]  # RGB, for plots and overlays

    @property
    def symmetry(self) -> Symmetry:
        return symmetry_of(self.name)


CATEGORIES: tuple[Category, ...] = (
    Category(1, "bottle", "02876657", (31, 119, 180)),
    Category(2, "bowl", "02880940", (255, 127, 14)),
    Category(3, "camera", "02942699", (44, 160, 44)),
    Category(4, "can", "02946921", (214, 39, 40)),
    Category(5, "laptop", "03642806", (148, 103, 189)),
    Category(6, "mug", "03797390", (140, 86, 75)),
)

# The synset list of every NOCS evaluator: index = class id, 'BG' at 0.
SYNSET_NAMES: tuple[str, ...] = ("BG", *(c.name for c in CATEGORIES))

_BY_ID = {c.id: c for c in CATEGORIES}
_BY_NAME = {c.name: c for c in CATEGORIES}


def category(key: int | str) -> Category:
    """Look a category up by id (1..6) or name; raises ``KeyError`` naming the valid keys."""
    table = _BY_ID if isinstance(key, int) else _BY_NAME
    try:
        return table[key]  # type: ignore[index]
    except KeyError:
        raise KeyError(f"unknown category {key!r}; expected one of {sorted(table)}") from None


_BY_SYNSET = {c.synset: c for c in CATEGORIES}


def category_by_synset(synset: str) -> Category:
    """Look a category up by its ShapeNet synset id (CAMERA25's ``_meta.txt`` lines)."""
    try:
        return _BY_SYNSET[synset]
    except KeyError:
        raise KeyError(f"unknown synset {synset!r}; expected one of {sorted(_BY_SYNSET)}") from None


def canonicalized_about_y(class_id: int) -> bool:
    """Whether the rotation labels of a class are canonicalised about y: the always-symmetric
    classes (bottle, bowl, can), as the official training code does (its ``sym_ids``); a mug
    with a hidden handle keeps its label."""
    return category(int(class_id)).symmetry is Symmetry.Y_CONTINUOUS


# Cameras of the NOCS-layout datasets, by the dataset folder name. The synthetic scenes default to
# CAMERA25 but record their own camera in dataset.json; Wild6D stores one camera per sequence.
DATASET_INTRINSICS: Mapping[str, Intrinsics] = MappingProxyType(
    {"CAMERA": CAMERA25, "Real": REAL275, "synthetic": CAMERA25}
)
