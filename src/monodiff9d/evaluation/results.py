"""Per-image results in the standard NOCS results layout, validated, and their files.

Every NOCS-based paper writes one ``results_*.pkl`` per test image holding a dict with (at least)
these keys; ``G`` ground-truth objects and ``P`` predictions:

=========================  ============  =====================================================
key                        shape         meaning
=========================  ============  =====================================================
``gt_class_ids``           (G,) int      1..6 (bottle, bowl, camera, can, laptop, mug)
``gt_RTs``                 (G, 4, 4)     sRT: ``[[scale * R, t], [0, 0, 0, 1]]``, metres, camera frame
``gt_scales``              (G, 3)        NOCS-normalised box extents (unit diagonal)
``gt_handle_visibility``   (G,) int      0 where a mug's handle is hidden (else 1)
``pred_class_ids``         (P,) int      predicted class
``pred_RTs``               (P, 4, 4)     predicted sRT, same convention
``pred_scales``            (P, 3)        predicted normalised extents
``pred_scores``            (P,) float    detection confidence, used to rank predictions
``pred_bboxes``            (P, 4) int    optional 2D boxes (y1, x1, y2, x2); not used by the metrics
=========================  ============  =====================================================

Validation (:meth:`ImageResult.from_dict`) treats every field the same way. Besides missing keys and
wrong shapes it refuses, with a ``ValueError`` naming the file, the key and (for rows) the row:

* class ids and handle flags that are not integer-valued (``1.7`` or NaN is never truncated to ``1``),
  class ids outside ``1..6``, handle flags other than 0 and 1;
* sRTs whose last row is not exactly ``[0, 0, 0, 1]``;
* a **degenerate ground-truth** row: a non-finite ``gt_RTs`` entry, a ``gt_RTs`` rotation block
  ``scale * R`` with ``|det| <= 1e-12`` (no scale or rotation can be read from it), or a ``gt_scales``
  entry that is non-finite or ``<= 0``;
* a **degenerate prediction** row: the same tests on ``pred_RTs`` and ``pred_scales``, or a non-finite
  ``pred_score``. Such a row has no box or pose the protocol can measure (its IoU or rotation error
  would be NaN or a division by zero, and the published matching lets NaN errors *pass* thresholds).

With ``lenient=True`` (``evaluate-results --lenient``) degenerate predictions are instead **scored as
misses**: the rows are dropped, so they match nothing and every ground truth they would have matched
is unmatched (it still counts in the recall of the IoU APs; as for any missed detection, the pose APs
of the protocol only cover IoU-matched pairs). The number dropped is kept in
``extra['dropped_predictions']``. Degenerate ground truth is always an error: it cannot be scored.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from monodiff9d.io import load_pickle, save_pickle

REQUIRED_KEYS: tuple[str, ...] = (
    "gt_class_ids",
    "gt_RTs",
    "gt_scales",
    "gt_handle_visibility",
    "pred_class_ids",
    "pred_RTs",
    "pred_scales",
    "pred_scores",
)

#: A rotation block ``scale * R`` whose determinant (``scale**3``) is this small in absolute value is degenerate.
DEGENERATE_DET = 1e-12


def _show(values: np.ndarray) -> str:
    """``[0, 0.5, nan]``: values as short numbers (at most 8)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    text = ", ".join(f"{x:g}" for x in v[:8])
    return f"[{text}{', ...' if v.size > 8 else ''}]"


def _degenerate_rows(RTs: np.ndarray, scales: np.ndarray, scores: np.ndarray | None) -> dict[str, tuple]:
    """Per key (``*_RTs``, ``*_scales``, ``pred_scores``): (row mask, row -> what it shows, what was expected)."""
    side = "gt" if scores is None else "pred"
    M = RTs[:, :3, :3]
    finite = np.all(np.isfinite(RTs.reshape(RTs.shape[0], 16)), axis=1)
    with np.errstate(all="ignore"):
        det = np.linalg.det(np.where(np.isfinite(M), M, 0.0)) if M.shape[0] else np.zeros(0)
    flat = ~finite | ~np.isfinite(det) | (np.abs(det) <= DEGENERATE_DET)
    out: dict[str, tuple] = {
        f"{side}_RTs": (
            ~finite | flat,
            lambda i: (
                "holds non-finite values" if not finite[i] else f"has a rotation block with determinant {det[i]:g}"
            ),
            "a finite sRT with an invertible rotation block scale * R (|det| > 1e-12)",
        ),
        f"{side}_scales": (
            ~np.all(np.isfinite(scales) & (scales > 0), axis=1),
            lambda i: f"is {_show(scales[i])}",
            "finite positive extents",
        ),
    }
    if scores is not None:
        out["pred_scores"] = (~np.isfinite(scores), lambda i: f"is {scores[i]:g}", "a finite score")
    return out


@dataclass(frozen=True, eq=False)
class ImageResult:
    """Ground truth and predictions of one image (see the module docstring for shapes)."""

    gt_class_ids: np.ndarray
    gt_RTs: np.ndarray
    gt_scales: np.ndarray
    gt_handle_visibility: np.ndarray
    pred_class_ids: np.ndarray
    pred_RTs: np.ndarray
    pred_scales: np.ndarray
    pred_scores: np.ndarray
    pred_bboxes: np.ndarray | None = None
    image_id: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def num_gt(self) -> int:
        return int(self.gt_class_ids.shape[0])

    @property
    def num_pred(self) -> int:
        return int(self.pred_class_ids.shape[0])

    @classmethod
    def from_dict(
        cls, d: Mapping[str, Any], source: str = "<dict>", num_classes: int = 6, lenient: bool = False
    ) -> ImageResult:
        """Validate and convert a results dict (lists or arrays) to float64/int64 numpy arrays.

        ``lenient``: drop degenerate predictions (scored as misses; their number in
        ``extra['dropped_predictions']``) instead of raising (see the module docstring).

        Raises:
            ValueError: naming ``source`` and the key (and row), on a missing key, a wrong shape, a class
                id that is not an integer in 1..num_classes, an sRT whose last row is not [0, 0, 0, 1],
                degenerate ground truth, or (unless ``lenient``) a degenerate prediction.
        """
        if not isinstance(d, Mapping):
            raise ValueError(f"{source}: expected a dict in the NOCS results layout, got {type(d).__name__}")
        missing = [k for k in REQUIRED_KEYS if k not in d]
        if missing:
            raise ValueError(f"{source}: missing results key(s) {missing}; expected all of {list(REQUIRED_KEYS)}")

        def arr(key: str, dtype: Any, tail: tuple[int, ...]) -> np.ndarray:
            try:
                a = np.asarray(d[key], dtype=np.float64 if dtype is np.int64 else dtype)
            except (TypeError, ValueError) as e:
                raise ValueError(f"{source}: '{key}' is not numeric ({e})") from e
            if a.size == 0:
                a = a.reshape((0, *tail))
            if a.ndim != 1 + len(tail) or tuple(a.shape[1:]) != tail:
                want = "(N" + "".join(f", {t}" for t in tail) + ")"
                raise ValueError(f"{source}: '{key}' must have shape {want}, got {a.shape}")
            if dtype is np.int64:
                # Checked as floats first: a cast to int would truncate 1.7 to 1 (NaN raises oddly).
                bad = ~np.isfinite(a) | (a != np.round(a))
                if bad.any():
                    raise ValueError(f"{source}: '{key}' holds non-integer values {_show(a[bad])}: expected integers")
                a = a.astype(np.int64)
            return a

        gt_ids = arr("gt_class_ids", np.int64, ())
        G = gt_ids.shape[0]
        gt_RTs = arr("gt_RTs", np.float64, (4, 4))
        gt_scales = arr("gt_scales", np.float64, (3,))
        hv = arr("gt_handle_visibility", np.int64, ())
        pred_ids = arr("pred_class_ids", np.int64, ())
        P = pred_ids.shape[0]
        pred_RTs = arr("pred_RTs", np.float64, (4, 4))
        pred_scales = arr("pred_scales", np.float64, (3,))
        scores = arr("pred_scores", np.float64, ())
        for key, a, n in (
            ("gt_RTs", gt_RTs, G),
            ("gt_scales", gt_scales, G),
            ("gt_handle_visibility", hv, G),
            ("pred_RTs", pred_RTs, P),
            ("pred_scales", pred_scales, P),
            ("pred_scores", scores, P),
        ):
            if a.shape[0] != n:
                side = "gt_class_ids" if key.startswith("gt") else "pred_class_ids"
                raise ValueError(f"{source}: '{key}' has {a.shape[0]} rows but '{side}' has {n}")
        for key, ids in (("gt_class_ids", gt_ids), ("pred_class_ids", pred_ids)):
            bad = ids[(ids < 1) | (ids > num_classes)]
            if bad.size:
                raise ValueError(f"{source}: '{key}' holds {bad.tolist()}; expected class ids 1..{num_classes}")
        bad = hv[(hv != 0) & (hv != 1)]
        if bad.size:
            raise ValueError(f"{source}: 'gt_handle_visibility' holds {bad.tolist()}; expected 0 (hidden) or 1")
        for key, RT in (("gt_RTs", gt_RTs), ("pred_RTs", pred_RTs)):
            finite = np.all(np.isfinite(RT[:, 3, :]), axis=-1)
            if not np.array_equal(RT[finite, 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (int(finite.sum()), 4))):
                raise ValueError(f"{source}: '{key}' last rows must be exactly [0, 0, 0, 1]")

        # Degenerate rows: (mask over rows, what the row shows, what was expected) per key.
        gt_bad = _degenerate_rows(gt_RTs, gt_scales, None)
        for key, (mask, shown, expected) in gt_bad.items():
            if mask.any():
                i = int(np.argmax(mask))
                raise ValueError(f"{source}: '{key}' row {i} {shown(i)}: expected {expected}")
        pred_bad = _degenerate_rows(pred_RTs, pred_scales, scores)
        degenerate = np.zeros(P, dtype=bool)
        for mask, _, _ in pred_bad.values():
            degenerate |= mask
        bboxes = None
        if d.get("pred_bboxes") is not None:
            bboxes = np.asarray(d["pred_bboxes"]).reshape(-1, 4) if np.size(d["pred_bboxes"]) else np.zeros((0, 4))
        known = {*REQUIRED_KEYS, "pred_bboxes", "image_id"}
        extra = {k: v for k, v in d.items() if k not in known}
        if degenerate.any() and not lenient:
            i = int(np.argmax(degenerate))
            key, (_, shown, expected) = next((k, v) for k, v in pred_bad.items() if v[0][i])
            raise ValueError(
                f"{source}: '{key}' row {i} {shown(i)}: expected {expected} (a degenerate prediction; "
                f"{int(degenerate.sum())} in this file; evaluate-results --lenient scores them as misses)"
            )
        if lenient:
            keep = ~degenerate
            pred_ids, pred_RTs, pred_scales, scores = pred_ids[keep], pred_RTs[keep], pred_scales[keep], scores[keep]
            if bboxes is not None and bboxes.shape[0] == P:
                bboxes = bboxes[keep]
            extra["dropped_predictions"] = int(degenerate.sum())
        return cls(
            gt_ids,
            gt_RTs,
            gt_scales,
            hv,
            pred_ids,
            pred_RTs,
            pred_scales,
            scores,
            bboxes,
            image_id=str(d.get("image_id", source)),
            extra=extra,
        )

    def to_dict(self) -> dict[str, Any]:
        """The results dict (numpy arrays), as the official code writes it."""
        d: dict[str, Any] = {k: getattr(self, k) for k in REQUIRED_KEYS}
        if self.pred_bboxes is not None:
            d["pred_bboxes"] = self.pred_bboxes
        d["image_id"] = self.image_id
        d.update(self.extra)
        return d


def load_results_dir(
    path: str | os.PathLike[str], pattern: str = "results_*.pkl", lenient: bool = False
) -> list[ImageResult]:
    """Read every ``results_*.pkl`` of a folder (sorted by name) with the safe unpickler.

    ``lenient``: degenerate predictions are scored as misses (see :meth:`ImageResult.from_dict`).

    Raises:
        FileNotFoundError: the folder does not exist or holds no matching file.
        ValueError / UnsafePickleError: a file is unreadable or not in the results layout (named); a ``pattern``
            that names folders.
    """
    path = Path(path)
    if not pattern or os.path.isabs(pattern) or "/" in pattern or "\\" in pattern or ".." in pattern:
        raise ValueError(f"pattern {pattern!r}: expected a file-name pattern inside the folder, e.g. 'results_*.pkl'")
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: not a folder (expected a folder of {pattern} files)")
    files = sorted(path.glob(pattern))
    if not files:
        raise FileNotFoundError(f"{path}: no {pattern} files found")
    out = []
    for f in files:
        res = ImageResult.from_dict(load_pickle(f), source=str(f), lenient=lenient)
        if res.image_id == str(f):
            res = ImageResult(**{**res.__dict__, "image_id": f.stem.removeprefix("results_")})
        out.append(res)
    return out


def save_results_dir(path: str | os.PathLike[str], results: Iterable[ImageResult]) -> list[Path]:
    """Write one ``results_<image_id or index>.pkl`` per image (atomically); returns the paths."""
    path = Path(path)
    written = []
    for i, r in enumerate(results):
        name = r.image_id if r.image_id and "/" not in r.image_id else f"{i:05d}"
        f = path / f"results_{name}.pkl"
        save_pickle(f, r.to_dict())
        written.append(f)
    return written
