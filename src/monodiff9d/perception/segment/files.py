"""Masks a user provides next to each image: backend ``mask-files``.

Two layouts, beside the image whose stem is ``<frame>`` (a dataset frame's ``FrameRef.stem``, e.g.
``Real/test/scene_1/0000``; for a bare image path, its name without the extension and a trailing ``_color``,
so ``photo.jpg`` -> ``photo``, ``0000_color.png`` -> ``0000``):

* **instance map**: ``<frame>_instances.png``, one 8-bit grey (or palette) PNG, each object's pixels holding
  its instance id 1..254; 0 and 255 are background (NOCS writes 255). An RGB file gives its red channel, as
  the NOCS readers take it.
* **per-object masks**: ``<frame>_mask_<k>.png``, k = 0, 1, ... (any whole numbers), one binary PNG per object
  (pixels > 0 are the object's; 0/1 and 0/255 both work).

and in both, the categories ``<frame>_categories.json`` (or, where there is no JSON, ``<frame>_categories.txt``):

* JSON: ``{"<id or k>": entry}``, entry = a NOCS category name (``"mug"``), its id (``6``), or
  ``{"category": ..., "score": 0.93}``; for per-object masks a list (index = k) works too. An entry
  ``null``, ``0``, ``"background"`` or ``"ignore"`` drops that instance.
* text: one ``<id or k> <category name or id>`` line per instance; further fields on a line are ignored and so
  are blank lines and ``#`` comments, so a NOCS ``_meta.txt`` (``<instance id> <class id> <model>``) reads as is
  (``instances="mask.png", categories="meta.txt"`` reads a NOCS frame's own labelled masks).

Every instance in the PNGs needs a category entry and every entry its pixels: missing files, a mask of another
size than the image, an unknown category and an empty mask are errors naming the file. Detections come in
instance-id (or k) order, score 1.0 unless the JSON gives one, box = the mask's extent.

:func:`write_mask_files` writes either layout from :class:`~monodiff9d.perception.Instance` lists (e.g. a
segmenter's output), so masks computed once can be read back by this backend.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from monodiff9d.data.categories import category
from monodiff9d.data.codecs import open_image
from monodiff9d.data.frames import FrameRef
from monodiff9d.data.samples import mask_box
from monodiff9d.data.sources import Detection
from monodiff9d.perception.base import Instance

__all__ = ["BACKGROUND_IDS", "MaskFiles", "image_stem", "read_instance_map", "write_mask_files"]

Layout = Literal["auto", "instance-map", "per-object"]
BACKGROUND_IDS = (0, 255)
_IGNORE = (None, 0, "0", "background", "bg", "ignore")


def image_stem(image_path: str | os.PathLike[str]) -> Path:
    """The side-file stem of a bare image: its path without the extension and a trailing ``_color``."""
    p = Path(image_path)
    name = p.stem
    if name.endswith("_color") and len(name) > len("_color"):
        name = name[: -len("_color")]
    return p.with_name(name)


def _side(stem: Path, suffix: str) -> Path:
    return stem.with_name(f"{stem.name}_{suffix}")


def _open_png(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such mask file")
    # open_image: the pixel limit of every image read (a mask PNG can be a decompression bomb too)
    return open_image(path, "a mask PNG")


def _image_size(path: Path) -> tuple[int, int]:
    """(H, W) of an image from its header."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such image")
    with open_image(path, "the image the masks belong to", load=False) as im:
        return im.height, im.width


def _read_instance_png(path: Path) -> np.ndarray:
    im = _open_png(path)
    if im.mode in ("L", "P"):  # grey ids, or palette indices
        return np.asarray(im, dtype=np.uint8)
    if im.mode == "1":
        return np.asarray(im.convert("L"), dtype=np.uint8)
    if im.mode in ("RGB", "RGBA", "LA"):
        return np.ascontiguousarray(np.asarray(im.convert("RGB"), dtype=np.uint8)[..., 0])
    raise ValueError(f"{path}: image mode {im.mode!r} is not an 8-bit instance-id PNG (grey or palette)")


def _read_binary_png(path: Path) -> np.ndarray:
    im = _open_png(path)
    if im.mode == "1":
        return np.asarray(im, dtype=bool)
    if im.mode in ("L", "P", "I", "I;16", "I;16B", "I;16L", "F"):
        return np.asarray(im) > 0
    if im.mode in ("RGB", "RGBA", "LA"):
        return np.asarray(im.convert("RGB")).max(axis=2) > 0
    raise ValueError(f"{path}: image mode {im.mode!r} is not a binary mask PNG")


def _category_id(value: Any, where: str) -> int | None:
    """NOCS id of a category entry, None for an ignored one."""
    if isinstance(value, str):
        value = value.strip()
        if value.lower() in _IGNORE:
            return None
        if value.isdigit():
            value = int(value)
    if value is None or (isinstance(value, int) and not isinstance(value, bool) and value == 0):
        return None
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise ValueError(f"{where}: expected a category name or id, got {value!r}")
    try:
        return category(value).id
    except KeyError:
        raise ValueError(
            f"{where}: unknown category {value!r}; expected one of bottle, bowl, camera, can, laptop, mug or 1..6 "
            "(0, null or 'background' to ignore the instance)"
        ) from None


def _key(k: Any, where: str) -> int:
    try:
        key = int(str(k).strip())
    except ValueError:
        raise ValueError(f"{where}: expected a whole-number instance id or object index, got {k!r}") from None
    if key < 0:
        raise ValueError(f"{where}: expected a non-negative instance id or object index, got {k!r}")
    return key


def read_categories(path: str | os.PathLike[str], allow_list: bool = True) -> dict[int, tuple[int | None, float]]:
    """A categories file (``.json`` or text, see the module doc): id or k -> (NOCS id or None (ignored), score)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such categories file")
    text = path.read_text(encoding="utf-8", errors="replace")
    out: dict[int, tuple[int | None, float]] = {}
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
        if isinstance(data, list) and allow_list:
            items: list[tuple[Any, Any]] = list(enumerate(data))
        elif isinstance(data, Mapping):
            items = list(data.items())
        else:
            expected = "an object {id: category}" + (" or a list (index = k)" if allow_list else "")
            raise ValueError(f"{path}: expected {expected}, got {type(data).__name__}")
        for k, entry in items:
            where = f"{path}: entry {k!r}"
            key = _key(k, where)
            score = 1.0
            if isinstance(entry, Mapping):
                if "category" not in entry:
                    raise ValueError(f"{where}: expected a 'category' field, got {sorted(entry)}")
                score = entry.get("score", 1.0)
                if isinstance(score, bool) or not isinstance(score, int | float) or not np.isfinite(score):
                    raise ValueError(f"{where}: score: expected a finite number, got {score!r}")
                entry = entry["category"]
            out[key] = (_category_id(entry, where), float(score))
        return out
    for n, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        fields = line.split()
        where = f"{path}:{n}"
        if len(fields) < 2:
            raise ValueError(f"{where}: expected '<id> <category>', got {line!r}")
        key = _key(fields[0], where)
        if key in out:
            raise ValueError(f"{where}: id {key} is listed twice")
        out[key] = (_category_id(fields[1], where), 1.0)
    return out


def read_instance_map(
    path: str | os.PathLike[str], categories: str | os.PathLike[str], shape: tuple[int, int] | None = None
) -> list[tuple[int, float, np.ndarray]]:
    """(NOCS id, score, (H, W) bool mask) of each instance of an instance-id PNG (0 and 255: background) whose ids
    ``categories`` (JSON or TXT, see :func:`read_categories`) maps to categories, in id order; files of any name.

    Raises:
        ValueError: an id in the map without a category, a listed id without pixels, a background id listed,
            or a map whose size is not ``shape`` (H, W).
    """
    path, cat_path = Path(path), Path(categories)
    imap = _read_instance_png(path)
    if shape is not None:
        MaskFiles._check_shape(imap.shape, (int(shape[0]), int(shape[1])), path)
    cats = read_categories(cat_path, allow_list=False)
    present = [int(i) for i in np.unique(imap) if int(i) not in BACKGROUND_IDS]
    unlisted = [i for i in present if i not in cats]
    if unlisted:
        raise ValueError(f"{path}: instance ids {unlisted} have no category in {cat_path}")
    out = []
    for i in sorted(cats):
        cid, score = cats[i]
        if cid is None:
            continue
        if i in BACKGROUND_IDS:
            raise ValueError(f"{cat_path}: id {i} is the background value of the instance map {path.name}")
        mask = imap == i
        if not mask.any():
            raise ValueError(f"{path}: instance id {i} (listed in {cat_path.name}) has no pixels (empty mask)")
        out.append((cid, score, mask))
    return out


class MaskFiles:
    """User-provided masks next to each image, as a :class:`~monodiff9d.data.sources.MaskSource`.

    Args:
        layout: ``"instance-map"``, ``"per-object"`` or ``"auto"``: whichever of the two files exists (an
            error when both do).
        min_score: detections scored below it are dropped (scores come from the JSON categories; else 1.0).
        instances: the instance map's suffix after ``<frame>_`` (default ``instances.png``).
        objects: the per-object masks' suffix, with ``{k}`` for the object index (default ``mask_{k}.png``).
        categories: the categories file's suffix; None: ``categories.json``, else ``categories.txt``.

    ``source(ref, rgb)`` reads a dataset frame's masks; :meth:`read` those of a bare image path.
    """

    name = "mask-files"

    def __init__(
        self,
        layout: Layout = "auto",
        min_score: float = 0.0,
        instances: str = "instances.png",
        objects: str = "mask_{k}.png",
        categories: str | None = None,
    ) -> None:
        if layout not in ("auto", "instance-map", "per-object"):
            raise ValueError(f"layout: expected 'auto', 'instance-map' or 'per-object', got {layout!r}")
        if objects.count("{k}") != 1:
            raise ValueError(
                f"objects: expected a file-name suffix with one '{{k}}', e.g. 'mask_{{k}}.png', got {objects!r}"
            )
        for what, s in (("instances", instances), ("objects", objects), ("categories", categories or "x")):
            if not s or "/" in s or "\\" in s:
                raise ValueError(f"{what}: expected a file-name suffix (no folders), got {s!r}")
        self.layout = layout
        self.min_score = float(min_score)
        self.instances = instances.removeprefix("_")
        self.objects = objects.removeprefix("_")
        self.categories = None if categories is None else categories.removeprefix("_")
        before, after = self.objects.split("{k}")
        self._object_re = re.compile(re.escape(before) + r"(\d+)" + re.escape(after) + r"\Z")

    # -- files ---------------------------------------------------------------------------------------

    def categories_path(self, stem: Path) -> Path:
        if self.categories is not None:
            return _side(stem, self.categories)
        js, txt = _side(stem, "categories.json"), _side(stem, "categories.txt")
        if not js.is_file() and txt.is_file():
            return txt
        return js

    def object_files(self, stem: Path) -> dict[int, Path]:
        """k -> ``<frame>_mask_<k>.png`` found beside the image."""
        prefix = f"{stem.name}_"
        out = {}
        folder = stem.parent
        if folder.is_dir():
            for p in folder.iterdir():
                if p.name.startswith(prefix) and (m := self._object_re.match(p.name[len(prefix) :])):
                    k = int(m.group(1))
                    if k in out:
                        raise ValueError(f"{p}: object index {k} has two files ({out[k].name}, {p.name})")
                    out[k] = p
        return dict(sorted(out.items()))

    def resolve_layout(self, stem: Path) -> Literal["instance-map", "per-object"]:
        if self.layout != "auto":
            return self.layout
        imap = _side(stem, self.instances)
        has_map, has_objects = imap.is_file(), bool(self.object_files(stem))
        if has_map and has_objects:
            raise ValueError(
                f"{stem}: both an instance map ({imap.name}) and per-object masks "
                f"({stem.name}_{self.objects.format(k='<k>')}) are there; choose with layout="
            )
        if has_map:
            return "instance-map"
        if has_objects:
            return "per-object"
        raise FileNotFoundError(
            f"{stem}: no masks: expected {imap} (instance ids) or {stem.name}_{self.objects.format(k='<k>')} files "
            "(one per object) beside the image"
        )

    # -- reading -------------------------------------------------------------------------------------

    def read_stem(self, stem: str | os.PathLike[str], shape: tuple[int, int]) -> list[tuple[int, float, np.ndarray]]:
        """(NOCS id, score, (H, W) bool mask) of each instance of the frame ``stem``, in id (or k) order."""
        stem = Path(stem)
        shape = (int(shape[0]), int(shape[1]))
        layout = self.resolve_layout(stem)
        cat_path = self.categories_path(stem)
        if layout == "instance-map":
            return read_instance_map(_side(stem, self.instances), cat_path, shape)
        out = []
        files = self.object_files(stem)
        cats = read_categories(cat_path, allow_list=True)
        unlisted = [p.name for k, p in files.items() if k not in cats]
        if unlisted:
            raise ValueError(f"{cat_path}: no category for the masks {unlisted}")
        for k in sorted(cats):
            cid, score = cats[k]
            if cid is None:
                continue
            if k not in files:
                raise FileNotFoundError(
                    f"{_side(stem, self.objects.format(k=k))}: no such mask file (object {k} is listed in {cat_path})"
                )
            mask = _read_binary_png(files[k])
            self._check_shape(mask.shape, shape, files[k])
            if not mask.any():
                raise ValueError(f"{files[k]}: the mask is empty (no pixel > 0)")
            out.append((cid, score, mask))
        return out

    @staticmethod
    def _check_shape(mask_shape: tuple[int, ...], shape: tuple[int, int], path: Path) -> None:
        if tuple(mask_shape[:2]) != shape:
            raise ValueError(
                f"{path}: the mask is {mask_shape[1]}x{mask_shape[0]} but the image is {shape[1]}x{shape[0]}"
            )

    def __call__(self, ref: FrameRef, rgb: np.ndarray) -> list[Detection]:
        return [
            Detection(cid, score, mask_box(mask), mask)
            for cid, score, mask in self.read_stem(ref.stem, rgb.shape[:2])
            if score >= self.min_score
        ]

    def read(self, image: str | os.PathLike[str], shape: tuple[int, int] | None = None) -> list[Instance]:
        """The instances of a bare image path (its masks beside it, see the module doc); ``shape`` (H, W)
        defaults to the image's own size (read from its header)."""
        if shape is None:
            shape = _image_size(Path(image))
        return [
            Instance(cid, score, mask)
            for cid, score, mask in self.read_stem(image_stem(image), shape)
            if score >= self.min_score
        ]


def write_mask_files(
    stem: str | os.PathLike[str],
    instances: Sequence[Instance],
    layout: Literal["instance-map", "per-object"] = "instance-map",
) -> list[Path]:
    """Write ``instances`` beside the frame ``stem`` in ``layout`` with a ``<frame>_categories.json`` that
    keeps their scores; returns the files written. In an instance map a pixel claimed twice goes to the
    first instance (so the best, in a segmenter's order); an instance left with no pixel is not written;
    ids are 1, 2, ... (position + 1), at most 254 instances. Per-object masks are ``mask_<k>.png``, k = position."""
    from PIL import Image

    stem = Path(stem)
    if layout not in ("instance-map", "per-object"):
        raise ValueError(f"layout: expected 'instance-map' or 'per-object', got {layout!r}")
    shapes = {tuple(i.mask.shape) for i in instances}
    if len(shapes) > 1:
        raise ValueError(f"write_mask_files: the masks differ in size {sorted(shapes)}")
    files = []
    cats: dict[str, Any] = {}
    if layout == "instance-map":
        if len(instances) > 254:
            raise ValueError(f"write_mask_files: an 8-bit instance map holds 254 instances, got {len(instances)}")
        if not instances:
            raise ValueError("write_mask_files: no instances (an instance map needs the image size)")
        imap = np.full(next(iter(shapes)), 255, np.uint8)
        for j, inst in enumerate(instances, start=1):
            own = inst.mask & (imap == 255)
            if own.any():  # an instance hidden by better ones is left out (its mask would read back empty)
                imap[own] = j
                cats[str(j)] = {"category": category(inst.category).name, "score": inst.score}
        path = _side(stem, "instances.png")
        Image.fromarray(imap).save(path)
        files.append(path)
    else:
        for k, inst in enumerate(instances):
            if not inst.mask.any():
                continue
            path = _side(stem, f"mask_{k}.png")
            Image.fromarray(inst.mask.astype(np.uint8) * 255).save(path)
            files.append(path)
            cats[str(k)] = {"category": category(inst.category).name, "score": inst.score}
    path = _side(stem, "categories.json")
    path.write_text(json.dumps(cats, indent=1) + "\n", encoding="utf-8")
    files.append(path)
    return files
