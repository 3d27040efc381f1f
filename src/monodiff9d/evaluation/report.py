"""Reports of an evaluation: the paper table (Markdown), the full numbers (JSON) and the AP curves (PNG).

The metric code (:mod:`monodiff9d.evaluation.metrics`) is pure; everything that formats or writes an
:class:`~monodiff9d.evaluation.metrics.EvaluationResult` lives here. Nothing here prints.

* :func:`markdown_table` -- the table of the NOCS papers: one row per class after the mean, the
  headline metrics as columns (AP x 100, one decimal), '–' for a class with no ground truth.
* :func:`result_to_json` -- a JSON-ready dict with the thresholds, the headline numbers and the
  full AP arrays (NaN as ``null``).
* :func:`plot_ap_curves` -- AP against the IoU, degree and cm thresholds, one figure with three
  panels as the NOCS papers show them; drawn with the Agg canvas, no pyplot or global state.
* :func:`write_report` -- ``report.md``, ``metrics.json`` and ``ap_curves.png`` into a folder,
  each written atomically.

Every output names the IoU variant (``legacy``, ``aabb`` or ``obb``), since numbers of different
variants are not comparable.
"""

from __future__ import annotations

import io
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from monodiff9d import __version__
from monodiff9d.data.categories import CATEGORIES
from monodiff9d.evaluation.metrics import HEADLINE, HEADLINE_LABELS, EvaluationResult
from monodiff9d.io import atomic_write_bytes, atomic_write_text

__all__ = [
    "AP_CURVES_FILE",
    "METRICS_FILE",
    "NO_GT",
    "REPORT_FILE",
    "VARIANT_DESCRIPTIONS",
    "describe_variant",
    "markdown_table",
    "plot_ap_curves",
    "render_ap_curves_png",
    "result_to_json",
    "write_report",
]

REPORT_FILE = "report.md"
METRICS_FILE = "metrics.json"
AP_CURVES_FILE = "ap_curves.png"
JSON_FORMAT = "monodiff9d.evaluation.metrics/1"

NO_GT = "–"  # the cell of an AP that is undefined (no ground truth of the class)

VARIANT_DESCRIPTIONS: dict[str, str] = {
    "legacy": "published evaluator, axis bug included",
    "aabb": "corrected axis-aligned IoU",
    "obb": "exact oriented-box IoU",
}

# The "any" thresholds of the published grids: 360° means any rotation, 100 cm any shift.
ANY_DEGREES = 360.0
ANY_SHIFT_CM = 100.0


def describe_variant(variant: str) -> str:
    """``'legacy (published evaluator, axis bug included)'`` and so on; an unknown name as it is."""
    desc = VARIANT_DESCRIPTIONS.get(variant)
    return f"{variant} ({desc})" if desc else variant


# ---------------------------------------------------------------------------------------------- Markdown


def _fmt_ap(v: float, percent: bool) -> str:
    if not math.isfinite(v):
        return NO_GT
    return f"{100.0 * v:.1f}" if percent else f"{v:.3f}"


def markdown_table(result: EvaluationResult, percent: bool = True) -> str:
    """The headline table of an evaluation, as the NOCS papers lay it out.

    A title line names the IoU variant and the counts; the table has the row ``mean`` first, then
    one row per class, and the columns 3D25 .. 10cm (those on the result's threshold grid) followed
    by the instance counts ``GT`` and ``pred``. A class without ground truth shows '–'.

    Args:
        result: the evaluation.
        percent: AP x 100 with one decimal (the papers' style); else AP in [0, 1] with three.
    Returns:
        Markdown text ending with a newline.
    """
    head = result.headline()
    keys = [k for k in HEADLINE if k in head["mean"]]
    missing = [HEADLINE_LABELS[k] for k in HEADLINE if k not in head["mean"]]
    n_gt = [int(n) for n in result.num_gt]
    n_pred = [int(n) for n in result.num_pred]

    scale = "AP × 100" if percent else "AP"
    lines = [
        f"IoU variant: {describe_variant(result.variant)}; {result.num_images} images, "
        f"{sum(n_gt)} GT, {sum(n_pred)} predictions; {scale}, "
        f"pose APs at IoU > {result.thresholds.iou_pose:g}",
        "",
        "| class | " + " | ".join(HEADLINE_LABELS[k] for k in keys) + " | GT | pred |",
        "|:---|" + "---:|" * (len(keys) + 2),
    ]
    rows = [("mean", sum(n_gt), sum(n_pred))]
    rows += list(zip(result.class_names, n_gt, n_pred, strict=True))
    for name, g, p in rows:
        cells = [_fmt_ap(head[name][k], percent) for k in keys]
        lines.append(f"| {name} | " + " | ".join([*cells, str(g), str(p)]) + " |")
    notes = []
    if any(g == 0 for g in n_gt):
        notes.append(f"{NO_GT}: no ground truth of the class; it is left out of the mean.")
    if missing:
        notes.append(f"Not on the threshold grid: {', '.join(missing)}.")
    if notes:
        lines += ["", *notes]
    return "\n".join(lines) + "\n"


# -------------------------------------------------------------------------------------------------- JSON


def _nan_to_none(a: Any) -> Any:
    """Nested lists of floats with every non-finite value as ``None`` (strict JSON)."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 0:
        v = float(a)
        return v if math.isfinite(v) else None
    obj = a.astype(object)
    obj[~np.isfinite(a)] = None
    return obj.tolist()


def result_to_json(result: EvaluationResult) -> dict[str, Any]:
    """A JSON-serialisable dict of an evaluation (``json.dumps(..., allow_nan=False)`` accepts it).

    Keys: ``format``, ``monodiff9d_version``, ``variant``, ``variant_description``, ``class_names``,
    ``num_images``, ``num_gt`` / ``num_pred`` (class -> count), ``thresholds`` (``iou``,
    ``degrees``, ``shifts_cm`` lists and ``iou_pose``), ``headline`` (class or 'mean' -> metric ->
    AP in [0, 1]), ``headline_labels``, and the full arrays ``iou_ap`` (6, T), ``iou_map`` (T,),
    ``pose_ap`` (6, D, S), ``pose_map`` (D, S). Undefined APs (no ground truth) are ``null``.
    """
    th = result.thresholds
    names = list(result.class_names)
    return {
        "format": JSON_FORMAT,
        "monodiff9d_version": __version__,
        "variant": result.variant,
        "variant_description": describe_variant(result.variant),
        "class_names": names,
        "num_images": int(result.num_images),
        "num_gt": {n: int(v) for n, v in zip(names, result.num_gt, strict=True)},
        "num_pred": {n: int(v) for n, v in zip(names, result.num_pred, strict=True)},
        "thresholds": {
            "iou": [float(v) for v in th.iou],
            "degrees": [float(v) for v in th.degrees],
            "shifts_cm": [float(v) for v in th.shifts_cm],
            "iou_pose": float(th.iou_pose),
        },
        "headline": {
            row: {k: _nan_to_none(v) for k, v in metrics.items()} for row, metrics in result.headline().items()
        },
        "headline_labels": dict(HEADLINE_LABELS),
        "iou_ap": _nan_to_none(result.iou_ap),
        "iou_map": _nan_to_none(result.iou_map),
        "pose_ap": _nan_to_none(result.pose_ap),
        "pose_map": _nan_to_none(result.pose_map),
    }


# ------------------------------------------------------------------------------------------------- Plots


def _nearest_index(grid: Sequence[float], value: float) -> int | None:
    for k, g in enumerate(grid):
        if abs(g - value) < 1e-9:
            return k
    return None


def _class_colour(name: str) -> tuple[float, float, float]:
    for c in CATEGORIES:
        if c.name == name:
            return (c.colour[0] / 255.0, c.colour[1] / 255.0, c.colour[2] / 255.0)
    return (0.5, 0.5, 0.5)


def render_ap_curves_png(result: EvaluationResult, dpi: int = 100) -> bytes:
    """The AP curves of an evaluation as PNG bytes: one figure, three panels.

    Panels: AP against the IoU thresholds; against the degree thresholds at the "any shift"
    column (100 cm; the largest shift where the grid has no 100), with the 360° catch-all left
    out; against the cm thresholds at the "any rotation" row (360°; else the largest degree),
    with the 100 cm catch-all left out. One line per class with ground truth, and the mean.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    th = result.thresholds
    deg = np.asarray(th.degrees, dtype=np.float64)
    cm = np.asarray(th.shifts_cm, dtype=np.float64)
    j_any = _nearest_index(th.shifts_cm, ANY_SHIFT_CM)
    j_any = int(np.argmax(cm)) if j_any is None else j_any
    i_any = _nearest_index(th.degrees, ANY_DEGREES)
    i_any = int(np.argmax(deg)) if i_any is None else i_any
    deg_keep = deg < ANY_DEGREES
    cm_keep = cm < ANY_SHIFT_CM
    if not deg_keep.any():
        deg_keep[:] = True
    if not cm_keep.any():
        cm_keep[:] = True
    shift_label = "any shift" if cm[j_any] >= ANY_SHIFT_CM else f"shift ≤ {cm[j_any]:g} cm"
    rot_label = "any rotation" if deg[i_any] >= ANY_DEGREES else f"rotation ≤ {deg[i_any]:g}°"

    panels = [
        ("3D IoU", "3D IoU threshold", np.asarray(th.iou, dtype=np.float64), result.iou_ap, result.iou_map),
        (
            f"Rotation ({shift_label})",
            "rotation error threshold (°)",
            deg[deg_keep],
            result.pose_ap[:, deg_keep, j_any],
            result.pose_map[deg_keep, j_any],
        ),
        (
            f"Translation ({rot_label})",
            "translation error threshold (cm)",
            cm[cm_keep],
            result.pose_ap[:, i_any, cm_keep],
            result.pose_map[i_any, cm_keep],
        ),
    ]

    # Fixed margins for this fixed-size figure: the constrained layout engine measured every tick label
    # in an extra draw and took half the rendering time.
    fig = Figure(figsize=(15.0, 5.0), dpi=dpi)
    fig.subplots_adjust(left=0.045, right=0.99, bottom=0.2, top=0.87, wspace=0.18)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    for ax, (title, xlabel, x, per_class, mean) in zip(axes, panels, strict=True):
        marker = "o" if x.size <= 12 else None
        for name, y in zip(result.class_names, per_class, strict=True):
            if np.all(np.isnan(y)):
                continue  # no ground truth: no curve
            ax.plot(x, 100.0 * y, color=_class_colour(name), lw=1.5, marker=marker, ms=3, label=name)
        if not np.all(np.isnan(mean)):
            ax.plot(x, 100.0 * mean, color="black", lw=2.5, marker=marker, ms=4, label="mean")
        ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("AP (%)")
        ax.set_ylim(0.0, 102.0)  # room for curves at 100
        if x.size:
            lo, hi = float(x.min()), float(x.max())
            ax.set_xlim(lo, hi if hi > lo else lo + 1.0)
        ax.grid(True, alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=len(handles), frameon=False)
    else:
        fig.text(0.5, 0.5, "no ground truth: nothing to plot", ha="center", va="center")
    fig.suptitle(
        f"NOCS average precision, IoU variant: {describe_variant(result.variant)} ({result.num_images} images)"
    )
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue()


# ------------------------------------------------------------------------------------------------- Files


def _prepare_dir(out_dir: str | os.PathLike[str]) -> Path:
    """Create ``out_dir`` if needed; raise naming it if it is a file or not writable."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"report folder {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OSError(f"report folder {out}: cannot be created ({e.strerror or e})") from e
    if not os.access(out, os.W_OK | os.X_OK):
        raise PermissionError(f"report folder {out}: not writable")
    return out


def plot_ap_curves(result: EvaluationResult, out_dir: str | os.PathLike[str]) -> list[Path]:
    """Write the AP curves (:func:`render_ap_curves_png`) to ``out_dir/ap_curves.png`` atomically.

    Returns:
        The paths written (one figure with three panels).
    Raises:
        NotADirectoryError / PermissionError / OSError naming the folder when it cannot be used.
    """
    out = _prepare_dir(out_dir)
    png = render_ap_curves_png(result)
    path = out / AP_CURVES_FILE
    atomic_write_bytes(path, png)
    return [path]


def write_report(result: EvaluationResult, out_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """Write ``report.md`` (the table and the plot), ``metrics.json`` and ``ap_curves.png``.

    Everything is rendered before the first file is written; each file is written atomically, the
    report last, so a ``report.md`` never refers to a missing image.

    Returns:
        file name -> path, for the three files.
    Raises:
        NotADirectoryError / PermissionError / OSError naming the folder when it cannot be used.
    """
    out = _prepare_dir(out_dir)
    png = render_ap_curves_png(result)
    metrics = json.dumps(result_to_json(result), indent=1, allow_nan=False) + "\n"
    variant = describe_variant(result.variant)
    report = (
        f"# NOCS evaluation: {variant}\n\n"
        f"{markdown_table(result)}\n"
        f"## AP curves\n\n"
        f"![AP curves, IoU variant {result.variant}]({AP_CURVES_FILE})\n\n"
        f"All numbers: [{METRICS_FILE}]({METRICS_FILE}). monodiff9d {__version__}.\n"
    )
    paths = {name: out / name for name in (AP_CURVES_FILE, METRICS_FILE, REPORT_FILE)}
    atomic_write_bytes(paths[AP_CURVES_FILE], png)
    atomic_write_text(paths[METRICS_FILE], metrics)
    atomic_write_text(paths[REPORT_FILE], report)
    return paths
