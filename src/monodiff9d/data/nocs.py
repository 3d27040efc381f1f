"""Readers of the NOCS layout: CAMERA25 (train/val), REAL275 (train/test) and the synthetic scenes.

Layout under a dataset root (as the SPD / DPDN / IST-Net / MonoDiff9D READMEs set it up)::

    CAMERA/<split>/<scene>/<frame>_color.png|_depth.png|_mask.png|_coord.png|_meta.txt|_label.pkl
                                             (``camera/`` and ``real/``, as DPDN names them, work too)
    CAMERA/<split>_list.txt                  '<split>/<scene>/<frame>' per line
    camera_full_depths/<split>/<scene>/<frame>_composed.png   CAMERA depth with the background
    Real/<split>/<scene>/<frame>_*            the same files, REAL275
    Real/<split>_list.txt
    obj_models/{camera_train,camera_val,real_train,real_test}.pkl   model name -> (1024, 3) points
    mrcnn_results/{val,real_test}/results_<split>_<scene>_<frame>.pkl     NOCS Mask R-CNN detections
    segmentation_results/<name>/results_<split>_<scene>_<frame>.pkl      DPDN-style detections
    gts/{val,real_test}/results_<split>_<scene>_<frame>.pkl               NOCS ground-truth results
    <image stem>_dinov2_depth.npy, _dinov2_large_depth.npy               monocular depth (metres)

The synthetic generator (:mod:`monodiff9d.data.synthetic`) writes the CAMERA part of this layout
plus ``dataset.json`` (which records its base camera) at the root, and per frame ``<frame>_files.json``
(its record: the frame's own camera under ``"intrinsics"``, which :meth:`NocsFrameRef.read_intrinsics`
uses) and, when its depth has sensor effects, ``<frame>_depth_clean.png`` (the exact depth, which
:meth:`NocsFrameRef.read_clean_depth` reads; ``_depth.png`` is then the sensor-like depth).

Processed labels (``_label.pkl``) come in two flavours: the SPD test labels carry ``size``
(normalised extents), ``poses`` and ``handle_visibility``; the DPDN train labels carry ``sizes``;
SPD's train labels carry neither, and the extents then come from the model points
(``2 * max |p|`` per axis, as SPD computes them) via ``model_extents``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from monodiff9d.data.categories import DATASET_INTRINSICS
from monodiff9d.data.codecs import read_color, read_depth, read_mask
from monodiff9d.data.frames import FrameRef, GroundTruth, resolve_root, validate_ground_truth
from monodiff9d.geometry.camera import Intrinsics
from monodiff9d.io import load_pickle, read_json

# (dataset folder, split) pairs of the NOCS data; the synthetic scenes use CAMERA/{train,val}.
NOCS_SPLITS: tuple[tuple[str, str], ...] = (("CAMERA", "train"), ("CAMERA", "val"), ("Real", "train"), ("Real", "test"))
# Model-points pickle of each split, relative to the root.
MODEL_FILES: Mapping[tuple[str, str], str] = {
    ("CAMERA", "train"): "obj_models/camera_train.pkl",
    ("CAMERA", "val"): "obj_models/camera_val.pkl",
    ("Real", "train"): "obj_models/real_train.pkl",
    ("Real", "test"): "obj_models/real_test.pkl",
}
# Sub-folder of mrcnn_results/ and gts/ per split, as SPD names them.
RESULTS_SUBDIRS: Mapping[tuple[str, str], str] = {
    ("CAMERA", "val"): "val",
    ("CAMERA", "train"): "train",
    ("Real", "test"): "real_test",
    ("Real", "train"): "real_train",
}


#: The synthetic generator's per-frame record, ``<frame>_files.json`` (:mod:`monodiff9d.data.synthetic.writer`).
FRAME_RECORD_SUFFIX = "files.json"
#: The synthetic generator's exact depth beside a sensor-like ``_depth.png``.
CLEAN_DEPTH_SUFFIX = "depth_clean.png"


def read_frame_camera(path: str | os.PathLike[str]) -> Intrinsics | None:
    """The camera a synthetic frame's record (``<frame>_files.json``) holds, or None for a record without one
    (generator 1.x wrote none: its frames all have the split's camera).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a frame record, or an invalid camera; naming the file.
    """
    d = read_json(path, "a synthetic frame record (<frame>_files.json)")
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a synthetic frame record (a JSON object), got {type(d).__name__}")
    intr = d.get("intrinsics")
    if intr is None:
        return None
    try:
        values = {k: intr[k] for k in ("fx", "fy", "cx", "cy", "width", "height")}
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: 'intrinsics' is not a camera ({type(e).__name__}: {e})") from None
    return Intrinsics.checked(**values, what=f"{path}: intrinsics")


def _canonical_folder(dataset: str) -> str:
    if dataset in ("CAMERA", "synthetic"):
        return "CAMERA"
    if dataset == "Real":
        return "Real"
    raise ValueError(f"dataset: expected 'CAMERA', 'Real' or 'synthetic', got {dataset!r}")


def dataset_folder(root: str | os.PathLike[str], dataset: str) -> str:
    """The folder of ``dataset`` under ``root``: ``CAMERA`` / ``Real``, or the lower-case
    ``camera`` / ``real`` of the DPDN README where only that exists."""
    folder = _canonical_folder(dataset)
    if not (Path(root) / folder).is_dir() and (Path(root) / folder.lower()).is_dir():
        return folder.lower()
    return folder


@dataclass(frozen=True)
class NocsFrameRef(FrameRef):
    """One NOCS-layout image: ``<root>/<key>_color.png`` etc., ``key = '<folder>/<split>/<scene>/<frame>'``.

    Attributes:
        intrinsics: the split's camera; with ``record_camera``, a frame whose generator record names its own
            camera has that one (:meth:`read_intrinsics`).
        record_camera: read the frame's camera from its record where it has one (off when the caller gave the
            camera: :func:`nocs_frames`' ``intrinsics``).
        camera_per_frame: the split's frames have cameras of their own (a synthetic split made with focal-length or
            principal-point jitter, per its ``dataset.json``), so a frame without one in its record is an error,
            not the split's camera.
    """

    root: Path
    key: str
    dataset: str
    split: str
    intrinsics: Intrinsics
    camera_per_frame: bool = False
    record_camera: bool = True

    @property
    def scene(self) -> str:
        return self.key.split("/")[-2]

    @property
    def frame(self) -> str:
        return self.key.split("/")[-1]

    @property
    def stem(self) -> Path:
        return self.root / self.key

    @property
    def color_path(self) -> Path:
        return self.side_file("color.png")

    @property
    def composed_depth_path(self) -> Path:
        """CAMERA's depth with the background (``camera_full_depths``); absent for the other data."""
        return self.root / "camera_full_depths" / self.split / self.scene / f"{self.frame}_composed.png"

    @property
    def depth_path(self) -> Path:
        """The sensor depth: CAMERA's composed depth where present, else ``_depth.png``.

        CAMERA25's own ``_depth.png`` holds the rendered objects only; under an object's mask it
        equals the composed depth, so per-object samples are the same either way.
        """
        if self.dataset == "CAMERA":
            composed = self.composed_depth_path
            if composed.is_file():
                return composed
        return self.side_file("depth.png")

    def read_color(self) -> np.ndarray:
        return read_color(self.color_path)

    @property
    def clean_depth_path(self) -> Path:
        """The synthetic generator's exact depth, present when ``_depth.png`` has sensor effects."""
        return self.side_file(CLEAN_DEPTH_SUFFIX)

    @property
    def record_path(self) -> Path:
        """The synthetic generator's frame record (``<frame>_files.json``); absent for other data."""
        return self.side_file(FRAME_RECORD_SUFFIX)

    def read_sensor_depth(self) -> np.ndarray:
        """The depth a sensor gave (:attr:`depth_path`): for generated frames with sensor effects, the noisy one."""
        return read_depth(self.depth_path)

    def read_clean_depth(self) -> np.ndarray:
        """The exact depth: ``_depth_clean.png`` where the generator wrote one, else the sensor depth."""
        clean = self.clean_depth_path
        return read_depth(clean) if clean.is_file() else self.read_sensor_depth()

    def read_intrinsics(self) -> Intrinsics:
        """The frame's camera: the one its generator record holds (frames of a synthetic split may each have their
        own), else the split's :attr:`intrinsics` (always that one without :attr:`record_camera`).

        Raises:
            FileNotFoundError: ``camera_per_frame`` and the frame has no record.
            ValueError: the record is not readable, or ``camera_per_frame`` and it holds no camera.
        """
        if not self.record_camera:
            return self.intrinsics
        rec = self.record_path
        if rec.is_file():
            cam = read_frame_camera(rec)
            if cam is not None:
                return cam
            if self.camera_per_frame:
                raise ValueError(
                    f"{rec}: no 'intrinsics' recorded, but the frames of this split have their own cameras"
                )
        elif self.camera_per_frame:
            raise FileNotFoundError(
                f"{rec}: no such file; the frames of this split have their own cameras, recorded there "
                "(rerun monodiff9d synth on the folder to rewrite it)"
            )
        return self.intrinsics

    def read_instance_map(self) -> np.ndarray:
        return read_mask(self.side_file("mask.png"))

    def read_ground_truth(self, model_extents: Mapping[str, np.ndarray] | None = None) -> GroundTruth:
        return read_label(self.side_file("label.pkl"), model_extents)

    def files(self) -> dict[str, Path]:
        return {
            "color": self.color_path,
            "depth": self.depth_path,
            "mask": self.side_file("mask.png"),
            "label": self.side_file("label.pkl"),
        }


def read_label(path: str | os.PathLike[str], model_extents: Mapping[str, np.ndarray] | None = None) -> GroundTruth:
    """A processed ``_label.pkl`` (SPD/DPDN layout) as :class:`GroundTruth`.

    Args:
        path: the pickle.
        model_extents: model name -> (3,) normalised extents, used when the label has neither
            ``size`` nor ``sizes`` (SPD's train labels); see :func:`model_extents`.
    Raises:
        FileNotFoundError, UnsafePickleError, ValueError: missing, unsafe or corrupt file, missing
            keys or inconsistent arrays; the message names the file and the key.
    """
    path = Path(path)
    d = load_pickle(path)
    src = str(path)
    if not isinstance(d, Mapping):
        raise ValueError(f"{src}: expected a dict of labels (SPD/DPDN _label.pkl), got {type(d).__name__}")
    missing = [k for k in ("class_ids", "instance_ids", "bboxes", "scales", "rotations", "translations") if k not in d]
    if missing:
        raise ValueError(f"{src}: missing label keys {missing} (expected an SPD/DPDN _label.pkl)")
    models = d.get("model_list")
    K = len(d["class_ids"])
    if "size" in d:
        extents = d["size"]
    elif "sizes" in d:
        extents = d["sizes"]
    elif model_extents is not None and models is not None:
        try:
            ext = [np.asarray(model_extents[str(m)], np.float64) for m in models]
            extents = np.stack(ext) if K else np.zeros((0, 3))
        except KeyError as e:
            raise ValueError(f"{src}: model {e.args[0]!r} of model_list is not in the model points given") from None
    else:
        raise ValueError(
            f"{src}: the label has no 'size' or 'sizes' key; pass the split's model extents "
            "(model_extents(read_model_points(...))) to compute them"
        )
    return validate_ground_truth(
        class_ids=d["class_ids"],
        instance_ids=d["instance_ids"],
        bboxes=d["bboxes"],
        model_names=models,
        scales=d["scales"],
        extents=extents,
        rotations=d["rotations"],
        translations=d["translations"],
        handle_visible=d.get("handle_visibility", np.ones(K, np.int64)),
        source=src,
    )


def read_model_points(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """An ``obj_models/*.pkl``: model name -> (P, 3) float64 NOCS points (canonical frame, unit box diagonal).

    Raises:
        FileNotFoundError, UnsafePickleError, ValueError: naming the file (and the model).
    """
    path = Path(path)
    d = load_pickle(path)
    if not isinstance(d, Mapping):
        raise ValueError(f"{path}: expected a dict model name -> (P, 3) points, got {type(d).__name__}")
    out = {}
    for name, pts in d.items():
        a = np.asarray(pts, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0 or not np.all(np.isfinite(a)):
            raise ValueError(f"{path}: model {name!r}: expected finite (P, 3) points, got shape {a.shape}")
        out[str(name)] = a
    return out


def model_extents(models: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Normalised box extents of each model: ``2 * max |p|`` per axis (SPD's ``model_sizes``)."""
    return {k: 2.0 * np.abs(v).max(axis=0) for k, v in models.items()}


def split_model_extents(
    root: str | os.PathLike[str] | NocsRoot | None, dataset: str, split: str, *, missing_ok: bool = False
) -> dict[str, np.ndarray] | None:
    """Model extents of a split from its ``obj_models`` pickle (for labels without sizes); ``root`` as in
    :func:`nocs_frames`.

    ``missing_ok``: return None when the split has no model-points file (defined or on disk), for
    callers whose labels may carry their own sizes.
    """
    folder = "CAMERA" if dataset == "synthetic" else dataset
    rel = MODEL_FILES.get((folder, split))
    if rel is None:
        if missing_ok:
            return None
        raise ValueError(f"no model-points file is defined for {dataset}/{split}")
    path = NocsRoot.resolve(root).path / rel
    if missing_ok and not path.is_file():
        return None
    return model_extents(read_model_points(path))


def list_path(root: Path, dataset: str, split: str) -> Path:
    """``<root>/<CAMERA|Real>/<split>_list.txt``."""
    return Path(root) / dataset_folder(root, dataset) / f"{split}_list.txt"


def read_split_list(path: str | os.PathLike[str]) -> list[str]:
    """A split list: one ``'<split>/<scene>/<frame>'`` per line (blank lines ignored).

    Raises:
        FileNotFoundError: no such file.
        ValueError: a line is not three '/'-separated parts.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected a split list of '<split>/<scene>/<frame>' lines)")
    names = []
    for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        if len(line.split("/")) != 3:
            raise ValueError(f"{path}:{n}: expected '<split>/<scene>/<frame>', got {line!r}")
        names.append(line)
    return names


def discover_frames(root: Path, dataset: str, split: str) -> list[str]:
    """Frame names ``'<split>/<scene>/<frame>'`` found by their ``*_color.png`` files (for roots
    without split lists), sorted."""
    base = Path(root) / dataset_folder(root, dataset) / split
    if not base.is_dir():
        return []
    return sorted(f"{split}/{p.parent.name}/{p.name[: -len('_color.png')]}" for p in base.glob("*/*_color.png"))


def synthetic_intrinsics(root: Path, split: str) -> Intrinsics:
    """The camera the generator recorded for ``split`` in ``<root>/dataset.json`` (CAMERA25 if absent)."""
    path = Path(root) / "dataset.json"
    if not path.is_file():
        return DATASET_INTRINSICS["synthetic"]
    meta = read_json(path, "the synthetic generator's dataset.json")
    try:
        intr = meta["splits"][split]["params"]["intrinsics"]
        values = {k: intr[k] for k in ("fx", "fy", "cx", "cy", "width", "height")}
        return Intrinsics.checked(**values, what=f"{path}: splits.{split}.params.intrinsics")
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: no intrinsics recorded for split {split!r} ({type(e).__name__}: {e})") from None


def synthetic_cameras_vary(root: Path, split: str) -> bool:
    """Whether the frames of the synthetic ``split`` have cameras of their own (``dataset.json`` records focal-length
    or principal-point jitter); False without a ``dataset.json`` or such parameters (generator 1.x)."""
    path = Path(root) / "dataset.json"
    if not path.is_file():
        return False
    meta = read_json(path, "the synthetic generator's dataset.json")
    try:
        params = meta["splits"][split]["params"]
    except (KeyError, TypeError):
        return False
    if not isinstance(params, dict):
        return False
    # the rule of SynthConfig.camera_varies, on the recorded values
    return (
        params.get("focal_scale", [1.0, 1.0]) != [1.0, 1.0]
        or params.get("focal_aspect", 0) != 0
        or params.get("principal_point_jitter", 0) != 0
    )


def _synthetic_splits(root: Path) -> set[str]:
    """The splits a synthetic root's ``dataset.json`` names (none when it is absent or unreadable)."""
    path = root / "dataset.json"
    if not path.is_file():
        return set()
    try:
        meta = read_json(path, "the synthetic generator's dataset.json")
        return set(meta.get("splits", {})) if isinstance(meta, dict) else set()
    except ValueError:
        return set()


@dataclass(frozen=True)
class NocsRoot:
    """A NOCS-layout dataset root, resolved once (:func:`~monodiff9d.data.frames.resolve_root`): its splits and
    their frames. Hand it down instead of the root so that one call resolves the root (the ``$MONODIFF9D_DATA``
    default, ``~``, the folder check) once.

    Attributes:
        path: the root folder (it exists).
    """

    path: Path

    @classmethod
    def resolve(cls, root: str | os.PathLike[str] | NocsRoot | None) -> NocsRoot:
        """``root`` itself when it is a :class:`NocsRoot`, else its resolved folder (None: ``$MONODIFF9D_DATA``).

        Raises:
            ValueError: no root given and the environment variable is not set.
            NotADirectoryError: the folder does not exist.
        """
        return root if isinstance(root, NocsRoot) else cls(resolve_root(root))

    def folder(self, dataset: str) -> str:
        """The folder of ``dataset`` under the root (:func:`dataset_folder`)."""
        return dataset_folder(self.path, dataset)

    def splits(self) -> list[tuple[str, str]]:
        """The ``(dataset, split)`` pairs present (a split list or ``*_color.png`` frames), in :data:`NOCS_SPLITS`
        order; the CAMERA splits of a synthetic root (``dataset.json`` names them) are given as ``synthetic``."""
        synthetic = _synthetic_splits(self.path)
        out = []
        for folder, split in NOCS_SPLITS:
            if list_path(self.path, folder, split).is_file() or discover_frames(self.path, folder, split):
                out.append(("synthetic" if folder == "CAMERA" and split in synthetic else folder, split))
        return out

    def frames(
        self,
        dataset: str,
        split: str,
        *,
        list_file: str | os.PathLike[str] | None = None,
        discover: bool = False,
        intrinsics: Intrinsics | None = None,
    ) -> list[NocsFrameRef]:
        """The frames of a split, in list order; the arguments and errors are :func:`nocs_frames`'."""
        root = self.path
        folder = self.folder(dataset)
        given = intrinsics is not None
        if intrinsics is None:
            intrinsics = synthetic_intrinsics(root, split) if dataset == "synthetic" else DATASET_INTRINSICS[dataset]
        per_frame = not given and dataset == "synthetic" and synthetic_cameras_vary(root, split)
        path = Path(list_file) if list_file is not None else list_path(root, dataset, split)
        if path.is_file() or not discover:
            names = read_split_list(path)
        else:
            names = discover_frames(root, dataset, split)
            if not names:
                raise FileNotFoundError(
                    f"{path}: no split list, and no {folder}/{split}/*/*_color.png frames under {root}"
                )
        return [
            NocsFrameRef(root, f"{folder}/{n}", dataset, split, intrinsics, per_frame, record_camera=not given)
            for n in names
        ]


def nocs_frames(
    root: str | os.PathLike[str] | NocsRoot | None,
    dataset: str,
    split: str,
    *,
    list_file: str | os.PathLike[str] | None = None,
    discover: bool = False,
    intrinsics: Intrinsics | None = None,
) -> list[NocsFrameRef]:
    """The frames of a NOCS-layout split, in list order.

    Args:
        root: dataset root (None: ``$MONODIFF9D_DATA``), or a :class:`NocsRoot` (not resolved again).
        dataset: 'CAMERA', 'Real' or 'synthetic' (the generator's scenes, CAMERA folder layout).
        split: 'train', 'val' or 'test'.
        list_file: the split list (default ``<root>/<CAMERA|Real>/<split>_list.txt``).
        discover: when the list is missing, use the ``*_color.png`` files found instead of failing.
        intrinsics: every frame's camera. Default: the dataset's preset (the synthetic scenes' ``dataset.json``),
            where a generated frame's own camera, in its record, wins (:meth:`NocsFrameRef.read_intrinsics`).
    Raises:
        FileNotFoundError: the split list is missing (and ``discover`` is off, or nothing was found).
    """
    return NocsRoot.resolve(root).frames(dataset, split, list_file=list_file, discover=discover, intrinsics=intrinsics)


# ----------------------------------------------------------------------------------------------
# Detection and ground-truth result files.
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Detections:
    """Instance detections of one image (``N`` instances).

    Attributes:
        class_ids: (N,) int64, NOCS class ids 1..6.
        scores: (N,) float64.
        boxes: (N, 4) int64 ``(y1, x1, y2, x2)``, exclusive ends (the NOCS ``rois``).
        masks: (N, H, W) bool.
        source: the file they came from.
    """

    class_ids: np.ndarray
    scores: np.ndarray
    boxes: np.ndarray
    masks: np.ndarray
    source: str = ""

    def __len__(self) -> int:
        return int(self.class_ids.shape[0])


# The keys (class ids, boxes, scores, masks) of the two detection layouts.
_MRCNN_KEYS = ("class_ids", "rois", "scores", ("masks",))
_SEGMENTATION_KEYS = ("pred_class_ids", "pred_bboxes", "pred_scores", ("pred_masks", "pred_mask"))


def _numeric(d: Mapping, key: str, src: str) -> np.ndarray:
    """``d[key]`` as a float64 array (a pickle's lists too; their size is bounded by :func:`load_pickle`)."""
    try:
        a = np.asarray(d[key])
        if a.dtype.kind not in "biuf":
            raise TypeError(f"{a.dtype} values")
        return a.astype(np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{src}: '{key}' is not numeric ({e})") from None


def _bad_row(src: str, d: Mapping, key: str, bad: np.ndarray, expected: str) -> ValueError:
    """The error naming the first row of ``d[key]`` that ``bad`` marks, shown as the file holds it."""
    i = int(np.argmax(bad.reshape(len(bad), -1).any(axis=1)))
    row = np.asarray(d[key]).reshape(bad.shape)[i]
    return ValueError(f"{src}: '{key}' row {i} holds {row.tolist()}; expected {expected}")


def _detections(d: Any, keys: tuple[str, str, str, tuple[str, ...]], src: str) -> Detections:
    """Detections of a results dict, each key checked (class ids 1..6, finite scores, whole-number boxes) with the
    file, key and row named; the masks are ``(H, W, N)``."""
    if not isinstance(d, Mapping):
        raise ValueError(f"{src}: expected a dict of detections, got {type(d).__name__}")
    k_cls, k_box, k_score, k_masks = keys
    mask_key = next((k for k in k_masks if k in d), None)
    missing = [k for k in (k_cls, k_box, k_score) if k not in d] + ([] if mask_key else [" or ".join(k_masks)])
    if missing:
        raise ValueError(f"{src}: missing keys {missing} (expected {k_cls}, {k_box}, {k_score}, {k_masks[0]})")
    cls = _numeric(d, k_cls, src).reshape(-1)
    N = cls.shape[0]
    scores = _numeric(d, k_score, src).reshape(-1)
    boxes = _numeric(d, k_box, src).reshape(-1, 4) if N else np.zeros((0, 4))
    if scores.shape[0] != N or boxes.shape[0] != N:
        raise ValueError(f"{src}: {N} class ids but {scores.shape[0]} scores and {boxes.shape[0]} boxes")
    # Checked as floats: a cast to int would truncate 1.7 to 1 and turn NaN into a huge number.
    bad = ~np.isfinite(cls) | (cls != np.round(cls)) | (cls < 1) | (cls > 6)
    if bad.any():
        raise _bad_row(src, d, k_cls, bad, "a NOCS class id 1..6 (bottle, bowl, camera, can, laptop, mug)")
    bad = ~np.isfinite(scores)
    if bad.any():
        raise _bad_row(src, d, k_score, bad, "a finite detection score")
    bad = ~np.isfinite(boxes) | (boxes != np.round(boxes))
    if bad.any():
        raise _bad_row(src, d, k_box, bad, "whole-number pixels (y1, x1, y2, x2)")
    masks = np.asarray(d[mask_key])
    if masks.ndim == 2 and N == 1:
        masks = masks[:, :, None]
    if masks.ndim != 3 or (N and masks.shape[2] != N):
        raise ValueError(f"{src}: {mask_key}: expected (H, W, {N}) masks, got shape {masks.shape}")
    return Detections(
        cls.astype(np.int64),
        scores,
        boxes.astype(np.int64),
        np.ascontiguousarray(np.moveaxis(masks.astype(bool), 2, 0)),
        src,
    )


def read_mrcnn(path: str | os.PathLike[str]) -> Detections:
    """A NOCS Mask R-CNN results pickle (``rois``, ``class_ids``, ``scores``, ``masks`` (H, W, N) bool).

    Read with :func:`~monodiff9d.io.load_pickle` (no code runs; what the pickle may expand to is bounded by its
    size, so a list of a million references to one mask is refused before any copy). Raises ``ValueError`` naming
    the file, the key and the row: a class id outside 1..6, a non-finite score, a box that is not whole pixels,
    masks that are not ``(H, W, N)``."""
    return _detections(load_pickle(path), _MRCNN_KEYS, str(path))


def read_segmentation(path: str | os.PathLike[str]) -> Detections:
    """A DPDN-style ``segmentation_results`` pickle (``pred_class_ids``, ``pred_bboxes``,
    ``pred_scores``, ``pred_masks`` or ``pred_mask`` (H, W, N))."""
    return _detections(load_pickle(path), _SEGMENTATION_KEYS, str(path))


def read_detections(path: str | os.PathLike[str]) -> Detections:
    """Either layout, told apart by its keys: a Mask R-CNN pickle (``class_ids``, :func:`read_mrcnn`) or a
    segmentation results one (``pred_class_ids``, :func:`read_segmentation`). The file is loaded once, so its
    errors (a class id outside 1..6, a refused pickle) are its own, not those of the other layout."""
    d = load_pickle(path)
    segmentation = isinstance(d, Mapping) and "pred_class_ids" in d and "class_ids" not in d
    return _detections(d, _SEGMENTATION_KEYS if segmentation else _MRCNN_KEYS, str(path))


def results_name(ref: NocsFrameRef) -> str:
    """``results_<split>_<scene>_<frame>.pkl``, the per-image name of the NOCS result files."""
    return f"results_{ref.split}_{ref.scene}_{ref.frame}.pkl"


def results_path(base: str | os.PathLike[str], ref: NocsFrameRef) -> Path:
    """The per-image result file of ``ref`` in folder ``base`` (e.g. ``<root>/mrcnn_results/real_test``)."""
    return Path(base) / results_name(ref)


def mrcnn_dir(root: Path, dataset: str, split: str) -> Path:
    """``<root>/mrcnn_results/{val,real_test}``."""
    folder = "CAMERA" if dataset == "synthetic" else dataset
    try:
        return Path(root) / "mrcnn_results" / RESULTS_SUBDIRS[(folder, split)]
    except KeyError:
        raise ValueError(f"no Mask R-CNN results folder is defined for {dataset}/{split}") from None


@dataclass(frozen=True, eq=False)
class NocsGts:
    """A NOCS ``gts/`` ground-truth results file: ``G`` objects in the evaluator's terms.

    Attributes: class_ids (G,) int64; bboxes (G, 4) int64; RTs (G, 4, 4) sRT; scales (G, 3)
    normalised extents; handle_visibility (G,) int64; image_path (as written, often
    ``data/real/test/scene_1/0000``); source.
    """

    class_ids: np.ndarray
    bboxes: np.ndarray
    RTs: np.ndarray
    scales: np.ndarray
    handle_visibility: np.ndarray
    image_path: str
    source: str = ""


def read_nocs_gts(path: str | os.PathLike[str]) -> NocsGts:
    """A ``gts/*/results_*.pkl`` (``gt_class_ids``, ``gt_bboxes``, ``gt_RTs``, ``gt_scales``,
    ``gt_handle_visibility``, ``image_path``)."""
    src = str(path)
    d = load_pickle(path)
    if not isinstance(d, Mapping):
        raise ValueError(f"{src}: expected a dict of NOCS ground truth, got {type(d).__name__}")
    keys = ("gt_class_ids", "gt_RTs", "gt_scales")
    missing = [k for k in keys if k not in d]
    if missing:
        raise ValueError(f"{src}: missing keys {missing} (expected a NOCS gts results file)")
    cls = np.asarray(d["gt_class_ids"], dtype=np.int64).reshape(-1)
    G = cls.shape[0]
    RTs = np.asarray(d["gt_RTs"], dtype=np.float64).reshape(-1, 4, 4)
    scales = np.asarray(d["gt_scales"], dtype=np.float64).reshape(-1, 3)
    hv = np.asarray(d.get("gt_handle_visibility", np.ones(G)), dtype=np.int64).reshape(-1)
    bboxes = np.asarray(d.get("gt_bboxes", np.zeros((G, 4))), dtype=np.int64).reshape(-1, 4)
    if not (RTs.shape[0] == scales.shape[0] == hv.shape[0] == bboxes.shape[0] == G):
        raise ValueError(
            f"{src}: gt arrays disagree in length ({G} class ids, {RTs.shape[0]} RTs, {scales.shape[0]} scales)"
        )
    return NocsGts(cls, bboxes, RTs, scales, hv, str(d.get("image_path", "")), src)
