"""What is under a dataset root: frames, objects per category, missing, unreadable and inconsistent files.

:func:`check_root` inspects the NOCS splits (CAMERA train/val, Real train/test, or a synthetic
root), the model-point pickles, the detection / ground-truth result folders, the monocular depth
files and the Wild6D test set, and returns a :class:`RootReport` (``format()`` renders it; the
``monodiff9d data check`` command prints it). :func:`draw_crop_figure` renders a frame's crops for
visual checks (``docs/crop_example.png``).

What is decoded
---------------
Every inspected frame's files are read in full with the readers of :mod:`monodiff9d.data.codecs`
(Pillow ``load()``, so a truncated PNG fails; pickles through the restricted unpickler only):

* NOCS layout (CAMERA25, REAL275, synthetic): ``_color.png`` (8-bit colour), the depth
  (``_depth.png``, or CAMERA's ``camera_full_depths/.../_composed.png``: 16-bit grey millimetres or
  CAMERA25's 3-channel encoding; an 8-bit, zero-byte or unreadable file is an error naming the file
  and the expected encoding), ``_mask.png`` (8-bit ids), ``_coord.png`` (8-bit RGB, when present),
  ``_meta.txt`` (when present: ``instance_id class_id model`` lines, ids unique, classes 0..6),
  the generator's ``_depth_clean.png`` (its exact depth, when present: as the depth) and ``_files.json``
  (its record, when present: a camera of the image's size, if it names one),
  ``_label.pkl`` (keys, shapes and equal lengths, see :func:`~monodiff9d.data.nocs.read_label`),
  every monocular depth file ``<frame>_*depth.npy`` (numeric, ``(H, W)`` or ``(1, 1, H, W)``,
  finite), and, when ``mrcnn_results/<split>/`` exists, the frame's Mask R-CNN results pickle
  (keys, ``(H, W, N)`` masks, class ids 1..6).
* Wild6D: colour, depth and mask images, the sequence ``metadata`` and the frame's annotation.

Whatever a hostile file makes a reader raise is reported against that file; nothing stops the check.

Cross-file rules (NOCS frames)
------------------------------
The NOCS conventions, from the NOCS ``dataset.py`` and the SPD/DPDN ``process_data`` that wrote the
processed labels (the REAL275 frame and the synthetic scenes follow them): ``_meta.txt`` lists every
instance placed in the scene, background/distractor objects (class 0) and objects hidden in this
view included (CAMERA25's val/0000/0000_meta.txt has 15 lines for 4 objects in view, NOCS issue
#31); the mask holds the visible ones (255 = background); the label keeps the visible meta
instances of classes 1..6, minus a few (fewer than 64 depth pixels, a faulty CAMERA mug model),
with the mask's exact box. Hence:

* error (``INCONSISTENT``): an image (depth, mask, coord, monocular depth, Mask R-CNN masks) whose
  size differs from the colour image's; a label instance with no ``_meta.txt`` line (e.g. meta lists
  3 of the label's 7 instances), or whose line gives another class or model; a label instance with no
  pixel in the mask; a label box outside the image or off the instance's mask box (IoU < 0.5);
  instance ids repeated in the label or the meta;
* warning (reported, status unaffected): mask ids other than 255 with no ``_meta.txt`` line (the NOCS
  loaders skip those pixels);
* normal: meta instances absent from the mask or the label, class-0 meta lines.

Frames and orphan files
-----------------------
With a split list, the listed frames are the split; files in its scene folders that belong to no
listed frame are counted as orphans (a note: SPD's lists leave out the frames its preprocessing
rejected). Without one, every ``<frame>_*`` group holding a NOCS frame file (colour, depth, mask,
coord, meta, label) is a frame, so a frame without its ``_color.png`` is reported missing colour;
other files there are orphans.

All frames are inspected by default; ``quick=N`` (``--quick``) inspects a seeded sample of N frames
per split spread over the whole list (one random frame in each of N equal strata), ``max_frames``
(``--max-frames``) the first N.

Speed
-----
Each split's report line ``inspected in T s (R frames/s ...)`` gives the rate and, for a partial
check, how long all its frames would take. Measured with one thread, warm page cache, on a shared
2-core machine (wall time was contention-bound there, so the numbers are frames per CPU-second):
a synthetic root of 80 frames (``monodiff9d synth --out S --scenes 4 --frames 20``, 640x480, ~170 KB
colour PNGs): 33-37 frames/s; 40 copies of the REAL275 frame (650 KB colour PNGs, plus its Mask R-CNN
pickle): 24-28 frames/s. CAMERA train's 275K frames are thus about 2-3 h of one core;
``workers`` threads share that out (Pillow and numpy release the GIL while decoding; the gain was not
measurable cleanly on the shared machine). Rerun: ``monodiff9d data check S --workers 1``.
"""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from monodiff9d.data.categories import CATEGORIES, DATASET_INTRINSICS, category
from monodiff9d.data.codecs import check_depth, read_color, read_coord, read_depth, read_mask, read_meta, read_npy
from monodiff9d.data.frames import BACKGROUND_ID, FrameRef, resolve_root
from monodiff9d.data.nocs import (
    CLEAN_DEPTH_SUFFIX,
    FRAME_RECORD_SUFFIX,
    MODEL_FILES,
    NOCS_SPLITS,
    RESULTS_SUBDIRS,
    NocsFrameRef,
    dataset_folder,
    list_path,
    model_extents,
    nocs_frames,
    read_frame_camera,
    read_model_points,
    read_mrcnn,
    results_name,
    synthetic_intrinsics,
)
from monodiff9d.data.samples import ObjectSample, denormalize_rgb
from monodiff9d.data.sources import DINOV2_DEPTH, DINOV2_LARGE_DEPTH
from monodiff9d.data.wild6d import WILD6D_CATEGORIES, wild6d_frames, wild6d_test_dir
from monodiff9d.io import UnsafePickleError

MAX_EXAMPLES = 5
#: Frames ``--quick`` inspects per split, and the seed of its sample.
QUICK_FRAMES = 20
QUICK_SEED = 0
#: The files that make a ``<frame>_*`` group a NOCS frame (when frames are found without a split list).
NOCS_FRAME_SUFFIXES = frozenset({"color.png", "depth.png", "mask.png", "coord.png", "meta.txt", "label.pkl"})
#: A label box must overlap its instance's mask box at least this much (processed labels hold it exactly).
MIN_BOX_IOU = 0.5
_CATEGORY_NAMES = tuple(c.name for c in CATEGORIES)
_T = TypeVar("_T")


@dataclass
class SplitReport:
    """One split (or Wild6D category) of a root.

    Attributes:
        name: e.g. 'Real/test', 'CAMERA/train', 'Wild6D/bottle'.
        frames: frames listed (or found, when the list is missing).
        checked: frames inspected (all, a ``quick`` sample, or the first ``max_frames``).
        objects: labelled objects per category name in the inspected frames.
        missing: role ('color', 'depth', 'mask', 'label', ...) -> inspected frames missing it.
        examples: a few missing paths.
        errors: unreadable files (path: reason), at most a few listed, all counted in ``error_count``.
        mismatches: cross-file inconsistencies (sizes, ids, boxes), a few listed, all counted in
            ``mismatch_count``.
        warnings: oddities that do not fail the check, a few listed, all counted in ``warning_count``.
        orphans: files in the split's scene folders that belong to no frame of the split.
        orphan_examples: a few of them.
        side_files: monocular depth suffix -> inspected frames that have it.
        detections: Mask R-CNN results present for inspected frames (None: no such folder).
        seconds: time spent inspecting the frames.
        notes: e.g. 'no split list; frames found by their files'.
    """

    name: str
    frames: int = 0
    checked: int = 0
    objects: Counter = field(default_factory=Counter)
    missing: Counter = field(default_factory=Counter)
    examples: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    error_count: int = 0
    mismatches: list[str] = field(default_factory=list)
    mismatch_count: int = 0
    warnings: list[str] = field(default_factory=list)
    warning_count: int = 0
    orphans: int = 0
    orphan_examples: list[str] = field(default_factory=list)
    side_files: Counter = field(default_factory=Counter)
    detections: int | None = None
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.missing and self.error_count == 0 and self.mismatch_count == 0

    def _error(self, msg: str) -> None:
        self.error_count += 1
        if len(self.errors) < MAX_EXAMPLES:
            self.errors.append(msg)

    def _mismatch(self, msg: str) -> None:
        self.mismatch_count += 1
        if len(self.mismatches) < MAX_EXAMPLES:
            self.mismatches.append(msg)

    def _warning(self, msg: str) -> None:
        self.warning_count += 1
        if len(self.warnings) < MAX_EXAMPLES:
            self.warnings.append(msg)

    def _orphan(self, path: Path) -> None:
        self.orphans += 1
        if len(self.orphan_examples) < MAX_EXAMPLES:
            self.orphan_examples.append(str(path))

    def _missing(self, role: str, path: Path) -> None:
        self.missing[role] += 1
        if len(self.examples) < MAX_EXAMPLES:
            self.examples.append(str(path))

    def _speed_line(self) -> str:
        rate = self.checked / self.seconds if self.seconds > 0 else float("inf")
        line = f"  inspected in {self.seconds:.2f} s ({rate:.1f} frames/s"
        if self.checked < self.frames and np.isfinite(rate):
            line += f"; all {self.frames} frames: ~{_duration(self.frames / rate)}"
        return line + ")"


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


@dataclass
class RootReport:
    """Everything :func:`check_root` found under ``root``."""

    root: Path
    synthetic: bool = False
    splits: list[SplitReport] = field(default_factory=list)
    models: dict[str, int | str] = field(default_factory=dict)  # file -> model count, or 'missing' / error
    result_dirs: dict[str, int] = field(default_factory=dict)  # folder -> number of results_*.pkl
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        models_ok = all(isinstance(v, int) for v in self.models.values())
        return bool(self.splits) and models_ok and all(s.ok for s in self.splits)

    def format(self) -> str:
        """A plain-text report."""
        lines = [f"dataset root: {self.root}" + ("  (synthetic scenes, dataset.json)" if self.synthetic else "")]
        if not self.splits:
            lines.append("  no NOCS splits or Wild6D test lists found")
        for s in self.splits:
            head = f"{s.name}: {s.frames} frames"
            if s.checked != s.frames:
                head += f" ({s.checked} inspected)"
            lines.append(head)
            for n in s.notes:
                lines.append(f"  note: {n}")
            if s.objects:
                per = ", ".join(f"{k} {s.objects[k]}" for k in _CATEGORY_NAMES if s.objects[k])
                lines.append(f"  objects: {sum(s.objects.values())} ({per})")
            else:
                lines.append("  objects: none")
            if s.side_files:
                lines.append("  monocular depth: " + ", ".join(f"*_{k} {v}" for k, v in sorted(s.side_files.items())))
            if s.detections is not None:
                lines.append(f"  Mask R-CNN results: {s.detections}/{s.checked}")
            if s.checked:
                lines.append(s._speed_line())
            if s.orphans:
                lines.append(f"  orphan files (in no frame of the split): {s.orphans}")
                lines.extend(f"    {p}" for p in s.orphan_examples)
            if s.warning_count:
                lines.append(f"  warnings: {s.warning_count}")
                lines.extend(f"    {w}" for w in s.warnings)
            if s.missing:
                lines.append("  MISSING: " + ", ".join(f"{k} in {v} frames" for k, v in sorted(s.missing.items())))
                lines.extend(f"    {p}" for p in s.examples)
            if s.error_count:
                lines.append(f"  UNREADABLE: {s.error_count} files")
                lines.extend(f"    {e}" for e in s.errors)
            if s.mismatch_count:
                lines.append(f"  INCONSISTENT: {s.mismatch_count} problems across files")
                lines.extend(f"    {e}" for e in s.mismatches)
        if self.models:
            lines.append("model points:")
            lines.extend(f"  {k}: {v if isinstance(v, str) else f'{v} models'}" for k, v in sorted(self.models.items()))
        if self.result_dirs:
            lines.append("result folders:")
            lines.extend(f"  {k}: {v} files" for k, v in sorted(self.result_dirs.items()))
        lines.extend(f"note: {n}" for n in self.notes)
        lines.append("status: " + ("OK" if self.ok else "PROBLEMS FOUND"))
        return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# One frame: what its files hold, and whether they agree.
# ----------------------------------------------------------------------------------------------


@dataclass
class _FrameResult:
    """What inspecting one frame found (merged into its :class:`SplitReport` in frame order)."""

    missing: list[tuple[str, Path]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    mismatches: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    side_files: list[str] = field(default_factory=list)
    objects: list[str] = field(default_factory=list)
    detection: bool = False
    # (file, (H, W)) of every decoded image, the colour image first when it decoded.
    shapes: list[tuple[Path, tuple[int, int]]] = field(default_factory=list)

    def read(self, path: Path, reader: Callable[..., _T], *args: Any) -> _T | None:
        """``reader(*args)``, or None with the failure recorded against ``path``."""
        try:
            return reader(*args)
        except Exception as e:  # a hostile file may make a reader raise anything; report it, go on
            msg = str(e)
            if str(path) not in msg:
                msg = f"{path}: {type(e).__name__}: {msg}"
            self.errors.append(msg)
            return None

    def shape(self, path: Path, hw: tuple[int, ...]) -> None:
        self.shapes.append((path, (int(hw[0]), int(hw[1]))))

    def check_shapes(self) -> bool:
        """Report every image whose size differs from the first decoded one; True when all agree."""
        if not self.shapes:
            return True
        first, (H, W) = self.shapes[0]
        agree = True
        for path, (h, w) in self.shapes[1:]:
            if (h, w) != (H, W):
                self.mismatches.append(f"{path}: {w}x{h} but {first.name} is {W}x{H}")
                agree = False
        return agree

    def merge_into(self, report: SplitReport) -> None:
        for role, path in self.missing:
            report._missing(role, path)
        for e in self.errors:
            report._error(e)
        for m in self.mismatches:
            report._mismatch(m)
        for w in self.warnings:
            report._warning(w)
        report.side_files.update(self.side_files)
        report.objects.update(self.objects)
        if self.detection and report.detections is not None:
            report.detections += 1


def _depth_map(path: Path, shape: tuple[int, int] | None) -> np.ndarray:
    """A monocular depth ``.npy`` as ``(H, W)``, read and checked as every reader does (bounded, dtype, shape,
    range); non-finite values are an error here too (the readers would zero them)."""
    raw = read_npy(path, "a monocular depth map .npy, (H, W) or (1, 1, H, W) float metres")
    depth = check_depth(raw, str(path), shape)
    bad = int(raw.size - np.count_nonzero(np.isfinite(raw)))
    if bad:
        raise ValueError(f"{path}: {bad} non-finite values (expected finite depths in metres)")
    return depth


def _meta_lines(path: Path) -> dict[int, tuple[int, str]]:
    """``_meta.txt`` as instance id -> (class id, model); repeated ids and classes outside 0..6 are errors."""
    lines = read_meta(path)
    ids = [i for i, _, _ in lines]
    repeated = sorted({i for i in ids if ids.count(i) > 1})
    if repeated:
        raise ValueError(f"{path}: instance ids {repeated} appear on more than one line")
    bad = sorted({c for _, c, _ in lines if not 0 <= c <= 6})
    if bad:
        raise ValueError(f"{path}: class ids {bad} outside 0..6 (0 = background object, 1..6 the NOCS classes)")
    return {i: (c, m) for i, c, m in lines}


def _mask_box(sel: np.ndarray) -> tuple[int, int, int, int]:
    """``(y1, x1, y2, x2)`` of a non-empty bool mask, exclusive ends (as ``samples.mask_box``, without
    listing every pixel)."""
    rows, cols = np.flatnonzero(sel.any(axis=1)), np.flatnonzero(sel.any(axis=0))
    return int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1


def _box_iou(a: Sequence[int], b: Sequence[int]) -> float:
    inter = max(0, min(a[2], b[2]) - max(a[0], b[0])) * max(0, min(a[3], b[3]) - max(a[1], b[1]))
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def _cross_check_label(
    r: _FrameResult,
    gt: Any,
    label: Path,
    imap: np.ndarray | None,
    mask: Path,
    meta: dict[int, tuple[int, str]] | None,
    meta_path: Path,
) -> None:
    """The label against the mask and the meta (see the module docstring's rules)."""
    ids = [int(i) for i in gt.instance_ids]
    repeated = sorted({i for i in ids if ids.count(i) > 1})
    if repeated:
        r.mismatches.append(f"{label}: instance ids {repeated} appear more than once")
    if meta is not None:
        no_line = [i for i in ids if i not in meta]
        if no_line:
            r.mismatches.append(
                f"{label}: instances {no_line} have no line in {meta_path.name} (it lists {sorted(meta)})"
            )
        other = [
            f"{i} (label class {int(c)}, meta {meta[i][0]})"
            for i, c in zip(ids, gt.class_ids, strict=True)
            if i in meta and meta[i][0] != int(c)
        ]
        if other:
            r.mismatches.append(f"{label}: class ids disagree with {meta_path.name} for instances {', '.join(other)}")
        names = [
            f"{i} ({n!r} vs {meta[i][1]!r})"
            for i, n in zip(ids, gt.model_names, strict=True)
            if n and i in meta and n not in (meta[i][1], meta[i][1].rsplit("/", 1)[-1])
        ]
        if names:
            r.mismatches.append(f"{label}: models disagree with {meta_path.name} for instances {', '.join(names)}")
    if imap is None:
        return
    H, W = imap.shape
    counts = np.bincount(imap.ravel(), minlength=256)
    absent = [i for i in ids if not (0 <= i < 256 and counts[i])]
    if absent:
        r.mismatches.append(f"{label}: instances {absent} have no pixel in {mask.name}")
    outside, off = [], []
    for i, box in zip(ids, gt.bboxes.tolist(), strict=True):
        y1, x1, y2, x2 = box
        if not (0 <= y1 < y2 <= H and 0 <= x1 < x2 <= W):
            outside.append(f"{i} {box}")
        elif i not in absent:
            mbox = _mask_box(imap == i)
            if _box_iou(box, mbox) < MIN_BOX_IOU:
                off.append(f"{i} (label {box}, mask {list(mbox)})")
    if outside:
        where = ", ".join(outside)
        r.mismatches.append(f"{label}: boxes (y1, x1, y2, x2) outside the {W}x{H} image for instances {where}")
    if off:
        r.mismatches.append(f"{label}: boxes off the mask's for instances {', '.join(off)}")


def _inspect_nocs(
    ref: NocsFrameRef,
    read_labels: bool,
    extents: dict | None,
    det_dir: Path | None,
    suffixes: frozenset[str],
) -> _FrameResult:
    """Decode one NOCS-layout frame and cross-check its files. ``suffixes``: the ``<frame>_*``
    files of its scene folder (from the split's one listing)."""
    r = _FrameResult()
    files = ref.files()
    present = {}
    for role, path in files.items():
        present[role] = path.is_file()
        if not present[role]:
            r.missing.append((role, path))
    if present["color"]:
        rgb = r.read(files["color"], read_color, files["color"])
        if rgb is not None:
            r.shape(files["color"], rgb.shape)
    if present["depth"]:
        depth = r.read(files["depth"], read_depth, files["depth"])
        if depth is not None:
            r.shape(files["depth"], depth.shape)
    imap = None
    if present["mask"]:
        imap = r.read(files["mask"], read_mask, files["mask"])
        if imap is not None:
            r.shape(files["mask"], imap.shape)
    coord = ref.side_file("coord.png")
    if "coord.png" in suffixes or coord.is_file():
        c = r.read(coord, read_coord, coord)
        if c is not None:
            r.shape(coord, c.shape)
    clean = ref.side_file(CLEAN_DEPTH_SUFFIX)  # the generator's exact depth beside a sensor-like _depth.png
    if CLEAN_DEPTH_SUFFIX in suffixes or clean.is_file():
        d = r.read(clean, read_depth, clean)
        if d is not None:
            r.shape(clean, d.shape)
    record = ref.side_file(FRAME_RECORD_SUFFIX)  # the generator's record: the frame's own camera, if any
    if FRAME_RECORD_SUFFIX in suffixes or record.is_file():
        cam = r.read(record, read_frame_camera, record)
        if cam is not None:
            r.shape(record, (cam.height, cam.width))
    for suffix in sorted(s for s in suffixes if s.endswith("depth.npy")):
        path = ref.side_file(suffix)
        r.side_files.append(suffix)
        d = r.read(path, _depth_map, path, None)
        if d is not None:
            r.shape(path, d.shape)
    if det_dir is not None:
        path = det_dir / results_name(ref)
        if path.is_file():
            r.detection = True
            det = r.read(path, read_mrcnn, path)
            if det is not None:  # read_mrcnn refuses class ids outside 1..6 (an error naming the row)
                r.shape(path, det.masks.shape[1:])
    if not r.check_shapes():
        imap = None  # ids and boxes cannot be compared across sizes
    meta_path = ref.side_file("meta.txt")
    meta = None
    if "meta.txt" in suffixes or meta_path.is_file():
        meta = r.read(meta_path, _meta_lines, meta_path)
    if meta is not None and imap is not None:
        ids = np.flatnonzero(np.bincount(imap.ravel(), minlength=256))
        unlisted = [int(i) for i in ids if i != BACKGROUND_ID and int(i) not in meta]
        if unlisted:
            r.warnings.append(f"{files['mask']}: ids {unlisted} have no line in {meta_path.name} (loaders skip them)")
    if read_labels and present["label"]:
        gt = r.read(files["label"], ref.read_ground_truth, extents)
        if gt is not None:
            r.objects.extend(category(int(c)).name for c in gt.class_ids)
            _cross_check_label(r, gt, files["label"], imap, files["mask"], meta, meta_path)
    return r


def _inspect_frame(ref: FrameRef, read_labels: bool, extents: dict | None = None) -> _FrameResult:
    """Decode a frame of another layout (Wild6D) through its :class:`FrameRef` readers."""
    r = _FrameResult()
    files = ref.files()
    present = {role: path.is_file() for role, path in files.items()}
    r.missing.extend((role, path) for role, path in files.items() if not present[role])
    for role, reader in (("color", ref.read_color), ("depth", ref.read_sensor_depth), ("mask", ref.read_instance_map)):
        if present.get(role):
            a = r.read(files[role], reader)
            if a is not None:
                r.shape(files[role], a.shape)
    if present.get("metadata") and present.get("color"):
        r.read(files["metadata"], ref.read_intrinsics)
    for suffix in (DINOV2_DEPTH, DINOV2_LARGE_DEPTH):
        path = ref.side_file(suffix)
        if path.is_file():
            r.side_files.append(suffix)
            d = r.read(path, _depth_map, path, None)
            if d is not None:
                r.shape(path, d.shape)
    r.check_shapes()
    label_role = "label" if "label" in files else "annotation"
    if read_labels and present[label_role]:
        try:
            gt = ref.read_ground_truth(extents)
        except (IndexError, ValueError, UnsafePickleError, OSError) as e:  # IndexError: Wild6D frame not annotated
            r.errors.append(str(e))
        else:
            if gt is not None:
                r.objects.extend(category(int(c)).name for c in gt.class_ids)
    return r


# ----------------------------------------------------------------------------------------------
# A split: which frames, which orphans, and the inspection of the chosen frames.
# ----------------------------------------------------------------------------------------------


def sample_indices(n: int, k: int, seed: int = QUICK_SEED) -> list[int]:
    """``k`` sorted indices of ``range(n)`` (all when ``k >= n``): one drawn at random (seeded) in
    each of ``k`` equal strata, so the sample covers the whole list."""
    if k >= n:
        return list(range(n))
    bounds = np.floor(np.linspace(0, n, k + 1)).astype(np.int64)  # strictly increasing: n / k > 1
    rng = np.random.default_rng(seed)
    return [int(i) for i in rng.integers(bounds[:-1], bounds[1:])]


def _choose(refs: Sequence[_T], max_frames: int | None, quick: int | None) -> list[_T]:
    if quick is not None:
        return [refs[i] for i in sample_indices(len(refs), quick)]
    return list(refs if max_frames is None else refs[:max_frames])


def _scan_split(base: Path) -> tuple[dict[tuple[str, str], frozenset[str]], list[Path]]:
    """One listing of a split folder: (scene, frame) -> the suffixes of its ``<frame>_<suffix>`` files,
    and the files that fit no frame (loose in the split folder, or without ``_`` in a scene folder).

    The suffix sets are shared between frames that have the same files (CAMERA train: 275K frames,
    a handful of distinct sets), so the listing stays small.
    """
    groups: dict[tuple[str, str], frozenset[str]] = {}
    shared: dict[frozenset[str], frozenset[str]] = {}
    loose: list[Path] = []
    with os.scandir(base) as scenes:
        for scene in sorted(scenes, key=lambda e: e.name):
            if not scene.is_dir():
                loose.append(Path(scene.path))
                continue
            frames: dict[str, set[str]] = {}
            with os.scandir(scene.path) as entries:
                for e in entries:
                    if not e.is_file():
                        continue
                    frame, sep, suffix = e.name.partition("_")
                    if not sep or not frame or not suffix:
                        loose.append(Path(e.path))
                        continue
                    frames.setdefault(frame, set()).add(suffix)
            for frame, sfx in frames.items():
                key = frozenset(sfx)
                groups[(scene.name, frame)] = shared.setdefault(key, key)
    return groups, loose


def _inspect(report: SplitReport, chosen: Sequence[_T], inspect: Callable[[_T], _FrameResult], workers: int) -> None:
    """Inspect ``chosen`` (in ``workers`` threads, in chunks: memory stays flat) and merge in frame order."""
    t0 = time.perf_counter()
    if workers > 1 and len(chosen) > 1:
        step = 64 * workers
        with ThreadPoolExecutor(max_workers=workers) as pool:
            for i in range(0, len(chosen), step):
                for res in pool.map(inspect, chosen[i : i + step]):
                    res.merge_into(report)
    else:
        for ref in chosen:
            inspect(ref).merge_into(report)
    report.seconds = time.perf_counter() - t0


def _check_nocs(
    root: Path,
    folder: str,
    split: str,
    dataset: str,
    max_frames: int | None,
    quick: int | None,
    read_labels: bool,
    extents: dict | None,
    workers: int,
) -> SplitReport | None:
    lp = list_path(root, folder, split)
    base = root / dataset_folder(root, folder) / split
    report = SplitReport(f"{folder}/{split}")
    groups: dict[tuple[str, str], frozenset[str]] = {}
    loose: list[Path] = []
    if base.is_dir():
        groups, loose = _scan_split(base)
    if lp.is_file():
        try:
            refs = nocs_frames(root, dataset, split)
        except ValueError as e:
            report._error(str(e))
            return report
        listed = {(r.scene, r.frame) for r in refs}
        unlisted = sorted(k for k in groups if k not in listed)
        if unlisted:
            report.notes.append(
                f"{len(unlisted)} frames in {base.relative_to(root)}/ are not in {lp.relative_to(root)} "
                "(their files are counted as orphans)"
            )
    elif base.is_dir():
        frames = sorted(k for k, sfx in groups.items() if sfx & NOCS_FRAME_SUFFIXES)
        no_colour = sum(1 for k in frames if "color.png" not in groups[k])
        note = f"no split list {lp.relative_to(root)}; {len(frames)} frames found by their files"
        report.notes.append(note + (f" ({no_colour} without *_color.png)" if no_colour else ""))
        try:
            intr = synthetic_intrinsics(root, split) if dataset == "synthetic" else DATASET_INTRINSICS[dataset]
        except ValueError as e:
            report._error(str(e))
            return report
        refs = [NocsFrameRef(root, f"{base.relative_to(root)}/{s}/{f}", dataset, split, intr) for s, f in frames]
        listed = set(frames)
    else:
        return None
    for path in loose:
        report._orphan(path)
    for (scene, frame), sfx in sorted(groups.items()):
        if (scene, frame) not in listed:
            for s in sorted(sfx):
                report._orphan(base / scene / f"{frame}_{s}")
    report.frames = len(refs)
    chosen = _choose(refs, max_frames, quick)
    report.checked = len(chosen)
    det_dir = root / "mrcnn_results" / RESULTS_SUBDIRS[(folder, split)]
    if det_dir.is_dir():
        report.detections = 0
    else:
        det_dir = None

    def inspect(ref: NocsFrameRef) -> _FrameResult:
        sfx = groups.get((ref.scene, ref.frame), frozenset())
        return _inspect_nocs(ref, read_labels, extents, det_dir, sfx)

    _inspect(report, chosen, inspect, workers)
    return report


def _check_wild6d(
    root: Path, max_frames: int | None, quick: int | None, read_labels: bool, workers: int
) -> list[SplitReport]:
    base = wild6d_test_dir(root)
    if not base.is_dir():
        return []
    out = []
    for name in WILD6D_CATEGORIES:
        if not (base / f"test_list_{name}.txt").is_file():
            continue
        report = SplitReport(f"Wild6D/{name}")
        try:
            refs = wild6d_frames(root, name)
        except ValueError as e:
            report._error(str(e))
            out.append(report)
            continue
        report.frames = len(refs)
        chosen = _choose(refs, max_frames, quick)
        report.checked = len(chosen)
        _inspect(report, chosen, lambda ref: _inspect_frame(ref, read_labels), workers)
        out.append(report)
    return out


def check_root(
    root: str | os.PathLike[str] | None = None,
    *,
    max_frames: int | None = None,
    quick: int | None = None,
    read_labels: bool = True,
    workers: int = 1,
) -> RootReport:
    """Inspect a dataset root (None: ``$MONODIFF9D_DATA``); see the module docstring for what is decoded
    and which disagreements between a frame's files are errors.

    Args:
        max_frames: inspect the first ``max_frames`` frames of each split (None: all; CAMERA train has 275K).
        quick: inspect a seeded sample of ``quick`` frames spread over each split instead
            (:func:`sample_indices`); not together with ``max_frames``.
        read_labels: read every inspected label (object counts, label checks against mask and meta).
        workers: threads decoding frames (the report is the same for any number).
    Raises:
        ValueError: no root given, ``max_frames`` / ``quick`` / ``workers`` below 1, or both of
            ``max_frames`` and ``quick``.
        NotADirectoryError: the root is not a folder.
    """
    for name, value in (("max_frames", max_frames), ("quick", quick)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise ValueError(f"{name} must be a whole number of frames, at least 1, got {value!r}")
    if max_frames is not None and quick is not None:
        raise ValueError("give max_frames (the first frames) or quick (a spread-out sample), not both")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a whole number, at least 1, got {workers!r}")
    root = resolve_root(root)
    report = RootReport(root, synthetic=(root / "dataset.json").is_file())
    for folder, split in NOCS_SPLITS:
        dataset = "synthetic" if report.synthetic and folder == "CAMERA" else folder
        if not (list_path(root, folder, split).is_file() or (root / dataset_folder(root, folder) / split).is_dir()):
            continue
        # The split's model points complete labels without sizes (SPD's train labels).
        model_file, extents = MODEL_FILES[(folder, split)], None
        try:
            models = read_model_points(root / model_file)
            report.models[model_file] = len(models)
            extents = model_extents(models)
        except FileNotFoundError:
            report.models[model_file] = "missing"
        except (ValueError, UnsafePickleError) as e:
            report.models[model_file] = f"unreadable ({e})"
        sr = _check_nocs(root, folder, split, dataset, max_frames, quick, read_labels, extents, workers)
        if sr is not None:
            report.splits.append(sr)
    report.splits.extend(_check_wild6d(root, max_frames, quick, read_labels, workers))
    for parent in ("mrcnn_results", "segmentation_results", "gts"):
        p = root / parent
        if p.is_dir():
            for d in sorted(x for x in p.iterdir() if x.is_dir()):
                report.result_dirs[f"{parent}/{d.name}"] = sum(1 for _ in d.glob("results_*.pkl"))
    if (root / "CAMERA").is_dir() and not report.synthetic and not (root / "camera_full_depths").is_dir():
        report.notes.append("no camera_full_depths/: CAMERA samples use the objects-only _depth.png (same under masks)")
    return report


# ----------------------------------------------------------------------------------------------
# A figure of a frame's crops.
# ----------------------------------------------------------------------------------------------


def draw_crop_figure(rgb: np.ndarray, samples: Sequence[ObjectSample], point_step: int = 8) -> np.ndarray:
    """Frame and crops side by side: the frame with each crop window (a box in its category's
    colour) and sampled points, then each de-normalised crop with the same points mapped into it.

    Args:
        rgb: (H, W, 3) uint8 RGB frame.
        samples: samples of that frame (their ``window`` and ``pixels`` are drawn).
        point_step: draw every ``point_step``-th point.
    Returns:
        (H', W', 3) uint8 RGB image.
    """
    from PIL import Image, ImageDraw

    H, W = rgb.shape[:2]
    S = samples[0].rgb.shape[-1] if samples else 192
    cols = max(1, (len(samples) + 1) // 2)
    rows = 2 if len(samples) > 1 else 1
    canvas = Image.new("RGB", (W + 10 + cols * (S + 6), max(H, rows * (S + 6))), (255, 255, 255))
    canvas.paste(Image.fromarray(rgb), (0, 0))
    draw = ImageDraw.Draw(canvas)
    for n, s in enumerate(samples):
        colour = category(s.category).colour
        rmin, rmax, cmin, cmax = s.window
        draw.rectangle([cmin, rmin, cmax - 1, rmax - 1], outline=colour, width=2)
        ox, oy = W + 10 + (n % cols) * (S + 6), (n // cols) * (S + 6)
        canvas.paste(Image.fromarray(denormalize_rgb(s.rgb)), (ox, oy))
        draw.rectangle([ox - 1, oy - 1, ox + S, oy + S], outline=colour, width=1)
        if s.pixels is None:
            continue
        scale = S / (rmax - rmin)
        for r, c in s.pixels[::point_step]:
            draw.point((int(c), int(r)), fill=colour)
            u, v = ox + (c - cmin + 0.5) * scale - 0.5, oy + (r - rmin + 0.5) * scale - 0.5
            draw.ellipse([u - 1, v - 1, u + 1, v + 1], fill=colour)
    return np.asarray(canvas)
