"""Frames of every dataset behind one interface, their ground truth, and the dataset root.

A :class:`FrameRef` is a cheap, picklable handle on one image (paths and camera, nothing loaded);
the readers of :mod:`monodiff9d.data.nocs` (CAMERA25, REAL275, the synthetic scenes) and
:mod:`monodiff9d.data.wild6d` build them. The sample pipeline reads through its methods only, so a
new layout needs a new :class:`FrameRef` subclass and nothing else.

The dataset root is passed explicitly or taken from the ``MONODIFF9D_DATA`` environment variable
(:func:`resolve_root`); no path is ever built into the code.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monodiff9d.constants import DATA_ENV
from monodiff9d.geometry.camera import Intrinsics
from monodiff9d.geometry.transforms import compose_srt

BACKGROUND_ID = 255  # background value of the NOCS instance masks


def resolve_root(root: str | os.PathLike[str] | None = None) -> Path:
    """The dataset root: ``root`` if given, else ``$MONODIFF9D_DATA``.

    Raises:
        ValueError: neither is set.
        NotADirectoryError: the folder does not exist.
    """
    if root is None or str(root) == "":
        env = os.environ.get(DATA_ENV, "")
        if not env:
            raise ValueError(f"no dataset root given: pass one or set the {DATA_ENV} environment variable")
        root = env
    path = Path(root).expanduser()
    if not path.is_dir():
        raise NotADirectoryError(f"{path}: dataset root is not a folder")
    return path


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """The labelled objects of one frame (``K`` objects), in the processed ``_label.pkl`` terms.

    Attributes:
        class_ids: (K,) int64, NOCS class ids 1..6.
        instance_ids: (K,) int64, each object's value in the frame's instance mask.
        bboxes: (K, 4) int64 ``(y1, x1, y2, x2)`` pixels, exclusive ends (the mask's bounding box).
        model_names: (K,) model names (keys of the ``obj_models`` pickles); '' where unknown.
        scales: (K,) float64, metric box diagonal (metres) = NOCS scale.
        extents: (K, 3) float64, NOCS-normalised box extents (unit diagonal).
        rotations: (K, 3, 3) float64, object-to-camera rotations, as labelled (not canonicalised).
        translations: (K, 3) float64, object centres, metres, camera frame.
        handle_visible: (K,) bool, mug handle visible (True for every other class).
        source: the file the labels came from, for error messages.
    """

    class_ids: np.ndarray
    instance_ids: np.ndarray
    bboxes: np.ndarray
    model_names: tuple[str, ...]
    scales: np.ndarray
    extents: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    handle_visible: np.ndarray
    source: str = ""

    def __len__(self) -> int:
        return int(self.class_ids.shape[0])

    @property
    def sizes(self) -> np.ndarray:
        """(K, 3) metric box extents, metres (= scale * extents), the network's size label."""
        return self.scales[:, None] * self.extents

    @property
    def poses(self) -> np.ndarray:
        """(K, 4, 4) sRT matrices ``[[scale * R, t], [0, 0, 0, 1]]`` (the NOCS ``gt_RTs``)."""
        return compose_srt(self.rotations, self.translations, self.scales)


def validate_ground_truth(
    *,
    class_ids: object,
    instance_ids: object,
    bboxes: object,
    model_names: object,
    scales: object,
    extents: object,
    rotations: object,
    translations: object,
    handle_visible: object,
    source: str,
) -> GroundTruth:
    """Convert and check label arrays; every error names ``source`` and the offending field.

    Raises:
        ValueError: inconsistent lengths, wrong shapes, class ids outside 1..6, non-finite values,
            non-positive scales, or rotations that are not rotations (|det - 1| > 1e-2).
    """

    def arr(name: str, value: object, dtype: type, shape: tuple[int, ...]) -> np.ndarray:
        try:
            a = np.asarray(value, dtype=dtype)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: {name}: not numeric ({e})") from None
        if a.size == 0:
            a = a.reshape(0, *shape)
        if a.shape[1:] != shape:
            raise ValueError(f"{source}: {name}: expected shape (K, {', '.join(map(str, shape))}), got {a.shape}")
        return a

    cls = arr("class_ids", class_ids, np.int64, ())
    K = cls.shape[0]
    out = {
        "instance_ids": arr("instance_ids", instance_ids, np.int64, ()),
        "bboxes": arr("bboxes", bboxes, np.int64, (4,)),
        "scales": arr("scales", scales, np.float64, ()),
        "extents": arr("size", extents, np.float64, (3,)),
        "rotations": arr("rotations", rotations, np.float64, (3, 3)),
        "translations": arr("translations", translations, np.float64, (3,)),
        "handle_visible": arr("handle_visibility", handle_visible, np.int64, ()).astype(bool),
    }
    names = tuple(str(n) for n in model_names) if model_names is not None else ("",) * K
    for k, v in {**out, "model_list": names}.items():
        if len(v) != K:
            raise ValueError(f"{source}: {k}: {len(v)} entries for {K} class_ids")
    if K and (cls.min() < 1 or cls.max() > 6):
        raise ValueError(f"{source}: class_ids: expected values in 1..6, got {sorted(set(cls.tolist()))}")
    for k in ("scales", "extents", "rotations", "translations"):
        if not np.all(np.isfinite(out[k])):
            raise ValueError(f"{source}: {k}: non-finite values")
    if K and np.any(out["scales"] <= 0):
        raise ValueError(f"{source}: scales: expected positive metric box diagonals, got {out['scales'].tolist()}")
    if K:
        det = np.linalg.det(out["rotations"])
        if np.any(np.abs(det - 1.0) > 1e-2):
            raise ValueError(f"{source}: rotations: not rotation matrices (determinants {np.round(det, 4).tolist()})")
    return GroundTruth(class_ids=cls, model_names=names, source=source, **out)


class FrameRef(ABC):
    """Handle on one image of a dataset. Subclasses are frozen dataclasses (picklable, cheap).

    Attributes every subclass has: ``key`` (unique name, e.g. ``'Real/test/scene_4/0004'``),
    ``dataset`` (``'CAMERA'``, ``'Real'``, ``'synthetic'`` or ``'Wild6D'``) and ``split``.
    """

    key: str
    dataset: str
    split: str

    @property
    @abstractmethod
    def color_path(self) -> Path:
        """The colour image."""

    @property
    @abstractmethod
    def stem(self) -> Path:
        """The prefix of per-image side files: ``<stem>_<suffix>`` (e.g. ``_dinov2_depth.npy``)."""

    def side_file(self, suffix: str) -> Path:
        """``<stem>_<suffix>``: where per-image files written next to the image live."""
        return self.stem.with_name(f"{self.stem.name}_{suffix}")

    @abstractmethod
    def read_color(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""

    @abstractmethod
    def read_sensor_depth(self) -> np.ndarray:
        """(H, W) float32 metres, 0 = missing."""

    def read_clean_depth(self) -> np.ndarray:
        """(H, W) float32 metres, 0 = missing: the exact depth where the dataset has one apart from the sensor's
        (the synthetic generator's ``_depth_clean.png``), else :meth:`read_sensor_depth`. Depth targets (the depth
        network's training and scoring) read this; anything that stands in for a sensor reads the sensor depth."""
        return self.read_sensor_depth()

    @abstractmethod
    def read_intrinsics(self) -> Intrinsics:
        """The camera of this image."""

    @abstractmethod
    def read_ground_truth(self, model_extents: Mapping[str, np.ndarray] | None = None) -> GroundTruth | None:
        """The labelled objects, or None where the dataset has no labels for the frame.

        ``model_extents`` (model name -> normalised extents) completes labels that carry no sizes.
        """

    @abstractmethod
    def read_instance_map(self) -> np.ndarray:
        """(H, W) uint8 instance ids matching ``GroundTruth.instance_ids``; 255 = background."""

    @abstractmethod
    def files(self) -> dict[str, Path]:
        """The files the frame needs (role -> path), for checks and error reports."""
