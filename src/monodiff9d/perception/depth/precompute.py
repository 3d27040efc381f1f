"""Precompute a depth backend's maps for every frame of a dataset: ``<frame>_<suffix>`` next to each image.

The paper trains and tests on DINOv2 depth precomputed for ~276K images (CAMERA25 + REAL275). This runs
any registered depth backend (:func:`monodiff9d.perception.depth_source`: an image-only estimator, or a
dataset source such as ``simulated-lvm``) over the frames of NOCS-layout splits and writes one
``(H, W) float32`` ``.npy`` of metres per image, the file :class:`~monodiff9d.data.sources.DepthFile`
(``data.depth: <suffix>``) reads.

* Atomic: each file is written under a temporary name and renamed (:func:`monodiff9d.io.atomic_open`);
  an interruption (Ctrl-C, an exception; SIGTERM too under the CLI, which turns it into the same exception)
  leaves no half-written file. A process killed outright (SIGKILL) may leave a hidden ``.<name>.*.tmp``
  beside the image, never a wrong ``<name>``.
* Resumable: frames whose file exists and is a complete ``.npy`` of a 2-D float array are skipped
  (``verify="header"`` checks the header and the file size, ``"full"`` loads the array); anything else
  (truncated, corrupt) is redone. ``overwrite=True`` (the CLI's ``--force``) redoes everything.
* Shardable: shard ``(i, n)`` takes frames ``i, i + n, ...`` of the list; under ``torchrun`` (``RANK`` and
  ``WORLD_SIZE`` set) each rank takes its share when no shard is given (:func:`env_shard`).
* Batched: an image-only estimator with ``estimate_batch(images, intrinsics) -> depths`` (lists of
  ``(H, W, 3) uint8`` images and their :class:`~monodiff9d.geometry.camera.Intrinsics`; ``depths`` a
  sequence or ``(B, H, W)`` array), reached through :class:`~monodiff9d.perception.adapters.EstimatorDepth`'s
  ``.estimator``, or a dataset source with ``estimate_batch(refs, images, intrinsics)``, gets ``batch_size``
  frames per call. A batch that raises is retried frame by frame, so one bad image fails alone.
* A failing frame (unreadable image, wrong output shape, ...) is counted and reported, the run goes on
  (``max_failures`` stops it); Ctrl-C is never swallowed.

Library code prints nothing: ``on_progress(n)`` is called as frames finish (the CLI passes tqdm's
``update``); :class:`PrecomputeSummary` reports what was done.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from monodiff9d.data.codecs import read_depth_array, read_npy_header
from monodiff9d.data.frames import FrameRef
from monodiff9d.data.nocs import NocsFrameRef, NocsRoot
from monodiff9d.data.sources import DINOV2_DEPTH, DepthFile, DepthSource
from monodiff9d.io import atomic_open, atomic_write_text
from monodiff9d.perception.base import check_depth_output

__all__ = [
    "DATASETS",
    "PrecomputeSummary",
    "available_splits",
    "default_suffix",
    "default_summary_path",
    "env_shard",
    "output_complete",
    "parse_shard",
    "parse_split",
    "precompute",
    "precompute_depth",
    "split_frames",
]

DATASETS: tuple[str, ...] = ("CAMERA", "Real", "synthetic")
Verify = Literal["header", "full"]
_KEEP_FAILURES = 20  # failures listed in the summary (all are counted)
_DEFAULT_SUFFIXES = {"dinov2-dpt": DINOV2_DEPTH, "simulated-lvm": "simulated_lvm_depth.npy"}


def default_suffix(estimator: str) -> str:
    """The file suffix of an estimator's maps: ``dinov2_depth.npy`` for ``dinov2-dpt`` (what the official
    code reads), ``simulated_lvm_depth.npy`` for ``simulated-lvm``, else ``<name>_depth.npy`` (``-`` -> ``_``)."""
    if estimator in _DEFAULT_SUFFIXES:
        return _DEFAULT_SUFFIXES[estimator]
    return f"{estimator.replace('-', '_').replace('/', '_')}_depth.npy"


def parse_split(text: str | tuple[str, str]) -> tuple[str, str]:
    """``'Real/test'`` -> ``('Real', 'test')``; the dataset is CAMERA, Real or synthetic."""
    parts = list(text) if isinstance(text, tuple) else str(text).strip("/").split("/")
    if len(parts) != 2 or not all(parts) or parts[0] not in DATASETS:
        raise ValueError(
            f"split {text!r}: expected DATASET/SPLIT with DATASET one of {', '.join(DATASETS)} "
            "(e.g. Real/test, CAMERA/train, synthetic/val)"
        )
    return parts[0], parts[1]


def parse_shard(text: str) -> tuple[int, int]:
    """``'i/n'`` -> ``(i, n)`` with ``0 <= i < n``."""
    try:
        i, n = (int(v) for v in str(text).split("/"))
    except ValueError:
        raise ValueError(f"shard {text!r}: expected i/n, e.g. 0/4 (frames i, i + n, ...)") from None
    if not (n >= 1 and 0 <= i < n):
        raise ValueError(f"shard {text!r}: expected i/n with 0 <= i < n, e.g. 0/{max(n, 2)}")
    return i, n


def env_shard(environ: Mapping[str, str] | None = None) -> tuple[int, int] | None:
    """``(RANK, WORLD_SIZE)`` from a ``torchrun`` environment, or None when they are not set."""
    env = os.environ if environ is None else environ
    if "RANK" not in env or "WORLD_SIZE" not in env:
        return None
    text = f"{env['RANK']}/{env['WORLD_SIZE']}"
    try:
        return parse_shard(text)
    except ValueError:
        raise ValueError(f"RANK/WORLD_SIZE environment: expected 0 <= RANK < WORLD_SIZE, got {text}") from None


def available_splits(root: str | os.PathLike[str] | NocsRoot | None) -> list[tuple[str, str]]:
    """The NOCS-layout splits present under ``root`` (a split list or ``*_color.png`` frames); the CAMERA
    splits of a synthetic root (``dataset.json`` names them) are given as ``synthetic``
    (:meth:`~monodiff9d.data.nocs.NocsRoot.splits`)."""
    return NocsRoot.resolve(root).splits()


def split_frames(
    root: str | os.PathLike[str] | NocsRoot | None, splits: Iterable[str | tuple[str, str]] | None = None
) -> list[NocsFrameRef]:
    """The frames of ``splits`` (default: :func:`available_splits`), split after split, in list order.

    ``root``: a folder (None: ``$MONODIFF9D_DATA``) or a :class:`~monodiff9d.data.nocs.NocsRoot`, which is used as
    it is (the root is not resolved again).

    Raises:
        NotADirectoryError: no such root.
        ValueError: a malformed split, or no split found under the root.
        FileNotFoundError: a split with neither a split list nor frames.
    """
    data = NocsRoot.resolve(root)
    pairs = [parse_split(s) for s in splits] if splits is not None else data.splits()
    if not pairs:
        raise ValueError(
            f"{data.path}: no NOCS-layout split found (expected CAMERA/<split>_list.txt, Real/<split>_list.txt or "
            "their <split>/<scene>/<frame>_color.png); name the splits to precompute"
        )
    frames: list[NocsFrameRef] = []
    for dataset, split in pairs:
        try:
            frames += data.frames(dataset, split, discover=True)
        except FileNotFoundError:
            found = ", ".join(f"{d}/{s}" for d, s in data.splits()) or "none"
            folder = data.folder(dataset)
            raise FileNotFoundError(
                f"split {dataset}/{split}: no {folder}/{split}_list.txt and no "
                f"{folder}/{split}/<scene>/<frame>_color.png under {data.path} (splits found: {found})"
            ) from None
    return frames


def output_complete(path: str | os.PathLike[str], verify: Verify = "header") -> bool:
    """True when ``path`` is a complete depth ``.npy``: a readable header of a float array that squeezes to 2-D,
    and exactly the bytes the header promises (``"header"``), or loadable as a depth map (``"full"``: the dtype, the
    shape and the range of :func:`~monodiff9d.data.codecs.check_depth`, which every read applies)."""
    path = Path(path)
    if not path.is_file():
        return False
    if verify == "full":
        try:
            read_depth_array(path)
        except (OSError, ValueError):
            return False
        return True
    if verify != "header":
        raise ValueError(f"verify: expected 'header' or 'full', got {verify!r}")
    try:
        shape, dtype, _, offset = read_npy_header(path)
    except (OSError, ValueError):
        return False
    if dtype.kind != "f":  # what check_depth refuses on every read (an integer or object array is redone)
        return False
    dims = list(shape)
    while len(dims) > 2 and dims[0] == 1:
        dims.pop(0)
    if len(dims) != 2 or min(dims) < 1:
        return False
    return path.stat().st_size == offset + math.prod(shape) * dtype.itemsize


def _json_safe(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


@dataclass
class PrecomputeSummary:
    """What a precompute run did.

    Attributes:
        estimator: the backend name (``simulated-lvm``, ``dinov2-dpt``, ...); source: the source's own name.
        simulated: True for a benchmark tool standing in for a model (``metadata["simulated"]``).
        metadata: the estimator's metadata; options: the options it was built with.
        suffix: the files written, ``<frame>_<suffix>``.
        frames: frames of this shard; done / skipped / failed: written, already complete, failed.
        failures: ``(frame key, error)`` of the first failures.
        seconds: wall time; images_per_second: ``done / seconds``.
        stopped: why the run stopped early ('' when it went through).
        summary_file: where the JSON summary was written ('' when it was not).
    """

    estimator: str
    source: str
    simulated: bool
    metadata: dict[str, Any]
    suffix: str
    root: str = ""
    splits: list[str] = field(default_factory=list)
    shard: str = "0/1"
    options: dict[str, Any] = field(default_factory=dict)
    batch_size: int = 1
    frames: int = 0
    done: int = 0
    skipped: int = 0
    failed: int = 0
    failures: list[tuple[str, str]] = field(default_factory=list)
    seconds: float = 0.0
    images_per_second: float = 0.0
    stopped: str = ""
    summary_file: str = ""

    def to_dict(self) -> dict[str, Any]:
        return _json_safe(asdict(self))

    def format(self) -> str:
        what = f"{self.estimator}" + (" (SIMULATED depth: a benchmark tool, not a model)" if self.simulated else "")
        lines = [
            f"depth precompute: estimator {what} -> <frame>_{self.suffix}",
            f"  {self.frames} frames (shard {self.shard}): {self.done} done, {self.skipped} skipped "
            f"(already complete), {self.failed} failed; {self.seconds:.1f} s, {self.images_per_second:.2f} images/s",
        ]
        lines += [f"  failed {k}: {e}" for k, e in self.failures]
        if self.failed > len(self.failures):
            lines.append(f"  ... and {self.failed - len(self.failures)} more failures")
        if self.stopped:
            lines.append(f"  stopped early: {self.stopped}")
        return "\n".join(lines)


def _estimator_info(source: Any) -> tuple[Any, Mapping[str, Any]]:
    """The image-only estimator behind ``source`` (None for a dataset source) and the metadata to report."""
    est = getattr(source, "estimator", None)
    meta = getattr(est, "metadata", None) if est is not None else None
    if meta is None:
        meta = getattr(source, "metadata", None)
    return est, dict(meta) if meta else {}


def _write_depth(path: Path, depth: np.ndarray) -> None:
    """Save an ``(H, W)`` depth map, metres, as float32 ``.npy``, atomically."""
    with atomic_open(path) as f:
        np.save(f, np.ascontiguousarray(depth, dtype=np.float32), allow_pickle=False)


def _checked_suffix(suffix: str, batch_size: int, max_failures: int | None) -> str:
    """``suffix`` validated, a leading ``'_'`` dropped; a bad ``batch_size`` or ``max_failures`` raises ValueError."""
    suffix = DepthFile(suffix).suffix
    if batch_size < 1:
        raise ValueError(f"batch_size: expected a positive integer, got {batch_size}")
    if max_failures is not None and max_failures < 0:
        raise ValueError(f"max_failures: expected a non-negative integer or None, got {max_failures}")
    return suffix


def _new_summary(
    source: DepthSource, suffix: str, batch_size: int, frames: int, estimator: str | None
) -> PrecomputeSummary:
    """The summary of a run of ``source`` over ``frames`` frames before any is done: names, metadata, settings."""
    src_name = str(getattr(source, "name", type(source).__name__))
    _, meta = _estimator_info(source)
    return PrecomputeSummary(
        estimator=estimator or src_name,
        source=src_name,
        simulated=bool(meta.get("simulated", False)),
        metadata=_json_safe(meta),
        suffix=suffix,
        batch_size=batch_size,
        frames=frames,
    )


_Loaded = tuple[FrameRef, np.ndarray, Any]  # a frame, its (H, W, 3) uint8 image and its Intrinsics


class _Run:
    """One precompute run: estimates and writes the frames' depth and counts what became of each in ``summary``.

    A backend with ``estimate_batch`` (the image-only estimator behind an
    :class:`~monodiff9d.perception.adapters.EstimatorDepth`, or the source itself) gets ``summary.batch_size``
    frames per call.
    """

    def __init__(
        self,
        source: DepthSource,
        summary: PrecomputeSummary,
        max_failures: int | None,
        on_progress: Callable[[int], Any] | None,
    ) -> None:
        self.source, self.summary = source, summary
        self.max_failures, self.on_progress = max_failures, on_progress
        est, _ = _estimator_info(source)
        self.est_batch = getattr(est, "estimate_batch", None) if est is not None else None
        self.src_batch = getattr(source, "estimate_batch", None)
        self.batched = summary.batch_size > 1 and (self.est_batch is not None or self.src_batch is not None)

    def tick(self) -> None:
        """Report one finished frame (done, skipped or failed) to ``on_progress``."""
        if self.on_progress is not None:
            self.on_progress(1)

    def fail(self, ref: FrameRef, e: Exception) -> None:
        """Count ``ref`` as failed with ``e`` (the first failures are listed) and stop past ``max_failures``."""
        s = self.summary
        s.failed += 1
        if len(s.failures) < _KEEP_FAILURES:
            s.failures.append((ref.key, f"{type(e).__name__}: {e}"))
        if self.max_failures is not None and s.failed > self.max_failures and not s.stopped:
            s.stopped = f"more than {self.max_failures} frames failed"
        self.tick()

    def finish(self, ref: FrameRef, rgb: np.ndarray, depth: Any) -> None:
        """Check ``depth`` against the ``(H, W, 3)`` image and write it to ``ref``'s file."""
        try:
            d = check_depth_output(depth, rgb.shape, f"{self.summary.source} on {ref.key}")
            _write_depth(ref.side_file(self.summary.suffix), d)
        except Exception as e:
            self.fail(ref, e)
            return
        self.summary.done += 1
        self.tick()

    def one_by_one(self, loaded: Sequence[_Loaded]) -> None:
        """Estimate and write each loaded frame with its own call, until the run stops."""
        for ref, rgb, intr in loaded:
            try:
                depth = self.source(ref, rgb, intr)
            except Exception as e:
                self.fail(ref, e)
            else:
                self.finish(ref, rgb, depth)
            if self.summary.stopped:
                return

    def load(self, batch: Sequence[FrameRef]) -> list[_Loaded]:
        """The frames of ``batch`` that can be read, with their image and camera; the others count as failed."""
        loaded = []
        for ref in batch:
            try:
                loaded.append((ref, ref.read_color(), ref.read_intrinsics()))
            except Exception as e:
                self.fail(ref, e)
        return loaded

    def estimate_batch(self, loaded: Sequence[_Loaded]) -> Sequence[Any]:
        """The depths of the loaded frames from one ``estimate_batch`` call (raises if it fails or miscounts)."""
        refs, images, intrs = (list(v) for v in zip(*loaded, strict=True))
        depths = self.est_batch(images, intrs) if self.est_batch is not None else self.src_batch(refs, images, intrs)
        if len(depths) != len(images):
            raise ValueError(f"estimate_batch returned {len(depths)} depth maps for {len(images)} images")
        return depths

    def process(self, batch: Sequence[FrameRef]) -> None:
        """Load, estimate and write ``batch``: in one batched call where the backend has one, frame by frame where
        it has not or where that call raises (so that a bad image fails alone)."""
        loaded = self.load(batch)
        if not self.batched or len(loaded) < 2:
            self.one_by_one(loaded)
            return
        try:
            depths = self.estimate_batch(loaded)
        except Exception:
            self.one_by_one(loaded)  # isolate the frame that fails
            return
        for (ref, rgb, _), depth in zip(loaded, depths, strict=True):
            self.finish(ref, rgb, depth)

    def run(self, frames: Sequence[FrameRef], overwrite: bool, verify: Verify) -> None:
        """Process ``frames`` in batches, skipping those whose file is complete (unless ``overwrite``)."""
        s = self.summary
        size = s.batch_size if self.batched else 1
        pending: list[FrameRef] = []
        for ref in frames:
            if s.stopped:
                break
            if not overwrite and output_complete(ref.side_file(s.suffix), verify):
                s.skipped += 1
                self.tick()
                continue
            pending.append(ref)
            if len(pending) >= size:
                self.process(pending)
                pending = []
        if pending and not s.stopped:
            self.process(pending)


def precompute_depth(
    frames: Sequence[FrameRef],
    source: DepthSource,
    *,
    suffix: str,
    overwrite: bool = False,
    batch_size: int = 1,
    verify: Verify = "header",
    max_failures: int | None = None,
    on_progress: Callable[[int], Any] | None = None,
    estimator: str | None = None,
) -> PrecomputeSummary:
    """Write ``source``'s depth of each frame to ``ref.side_file(suffix)`` (see the module docstring).

    Args:
        frames: the frames (already sharded).
        source: a depth source ``(ref, rgb, intrinsics) -> (H, W) metres``.
        suffix: the file name after the frame stem (``simulated_lvm_depth.npy``).
        overwrite: redo frames whose file is complete.
        batch_size: frames per ``estimate_batch`` call when the backend has one.
        verify: how an existing file is checked (:func:`output_complete`).
        max_failures: stop once more frames than this have failed (None: never).
        on_progress: called with the number of frames finished (done, skipped or failed).
        estimator: the backend name for the summary (default: the source's name).
    """
    suffix = _checked_suffix(suffix, batch_size, max_failures)
    s = _new_summary(source, suffix, batch_size, len(frames), estimator)
    t0 = time.perf_counter()
    _Run(source, s, max_failures, on_progress).run(frames, overwrite, verify)
    s.seconds = time.perf_counter() - t0
    s.images_per_second = s.done / s.seconds if s.seconds > 0 else 0.0
    return s


def default_summary_path(root: str | os.PathLike[str], suffix: str, shard: tuple[int, int] = (0, 1)) -> Path:
    """``<root>/<suffix stem>_precompute.json`` (``..._precompute.shard-<i>-of-<n>.json`` for a shard)."""
    stem = DepthFile(suffix).suffix[: -len(".npy")]
    tail = "" if shard[1] == 1 else f".shard-{shard[0]}-of-{shard[1]}"
    return Path(root) / f"{stem}_precompute{tail}.json"


def _resolve_shard(shard: tuple[int, int] | str | None) -> tuple[int, int]:
    """``shard`` as a checked ``(i, n)``: given, parsed from ``'i/n'``, or from ``RANK``/``WORLD_SIZE`` (else all)."""
    if isinstance(shard, str):
        shard = parse_shard(shard)
    if shard is None:
        shard = env_shard() or (0, 1)
    return parse_shard(f"{shard[0]}/{shard[1]}")


#: The command a summary file records as its writer (the output rule's ``written_by``).
SUMMARY_WRITER = "depth precompute"
#: The keys every summary has had, also before it recorded its writer (an earlier version's summary is ours too).
_SUMMARY_KEYS = frozenset({"estimator", "source", "suffix", "frames", "done", "skipped", "failed", "summary_file"})


def summary_writer(path: str | os.PathLike[str]) -> str | None:
    """The command that wrote the JSON file ``path`` (:func:`monodiff9d.outputs.json_writer`): ``'depth
    precompute'`` for a summary, also one written before summaries recorded it; None for a file monodiff9d did not
    write."""
    from monodiff9d.outputs import json_writer

    writer = json_writer(path)
    if writer is not None:
        return writer
    try:
        d = json.loads(Path(path).read_text(encoding="utf-8")) if Path(path).stat().st_size < 16 << 20 else None
    except (OSError, ValueError):
        return None
    return SUMMARY_WRITER if isinstance(d, dict) and d.keys() >= _SUMMARY_KEYS else None


def _summary_file(
    root: Path, suffix: str, shard: tuple[int, int], summary_path: str | os.PathLike[str] | None, key: str
) -> Path:
    """Where the summary goes, checked by the output rule before any frame is done: an existing file there must be
    an earlier summary (replaced: the run resumes by design and the summary records its latest pass); any other
    file is never overwritten. ``key`` names the option in the errors."""
    from monodiff9d.outputs import check_output_file

    path = Path(summary_path) if summary_path is not None else default_summary_path(root, suffix, shard)
    flag = key if summary_path is not None else f"{key} (default)"
    check_output_file(
        path, force=False, command=SUMMARY_WRITER, flag=flag, written_by=summary_writer, own_replaced=True
    )
    return path


def _record(
    s: PrecomputeSummary,
    data: NocsRoot,
    pairs: Sequence[tuple[str, str]],
    shard: tuple[int, int],
    options: Mapping[str, Any],
    path: Path | None,
) -> None:
    """Complete ``s`` with the run's root, splits, shard and options, and write it as JSON to ``path`` (None:
    nowhere), with the command that wrote it."""
    from monodiff9d.outputs import marker_text

    s.root = str(data.path)
    s.splits = [f"{d}/{sp}" for d, sp in pairs]
    s.shard = f"{shard[0]}/{shard[1]}"
    s.options = _json_safe(options)
    if path is not None:
        s.summary_file = str(path)
        record = {"written_by": marker_text(SUMMARY_WRITER), **s.to_dict()}
        atomic_write_text(path, json.dumps(record, indent=2) + "\n")


def precompute(
    root: str | os.PathLike[str] | NocsRoot | None,
    estimator: str,
    *,
    splits: Iterable[str | tuple[str, str]] | None = None,
    options: Mapping[str, Any] | None = None,
    suffix: str | None = None,
    shard: tuple[int, int] | str | None = None,
    batch_size: int = 1,
    overwrite: bool = False,
    verify: Verify = "header",
    max_failures: int | None = None,
    on_progress: Callable[[int], Any] | None = None,
    on_start: Callable[[int], Any] | None = None,
    summary_path: str | os.PathLike[str] | Literal[False] | None = None,
    summary_key: str = "summary_path",
) -> PrecomputeSummary:
    """Precompute the depth of backend ``estimator`` for the frames of ``splits`` under ``root``.

    Args:
        root: the NOCS-layout root (None: ``$MONODIFF9D_DATA``), or a resolved :class:`~monodiff9d.data.nocs.NocsRoot`.
        estimator: a registered depth backend (``simulated-lvm``, ``dinov2-dpt``, ...).
        splits: ``'DATASET/SPLIT'`` strings (``Real/test``, ``CAMERA/train``, ``synthetic/val``); default
            every split found (:func:`available_splits`).
        options: the backend's constructor options (``model``, ``size``, ``device``, ...).
        suffix: the output suffix (default :func:`default_suffix`).
        shard: ``(i, n)`` or ``'i/n'``; default from ``RANK``/``WORLD_SIZE`` (:func:`env_shard`), else all.
        on_start: called with the number of frames of the shard before the first one is processed.
        summary_path: where the JSON summary goes (default :func:`default_summary_path`; False: nowhere). An
            existing file there is replaced only if it is an earlier summary (:mod:`monodiff9d.outputs`' rule),
            which is checked before any frame is done.
        summary_key: the name of ``summary_path`` in errors (the CLI's ``--summary``).
        The rest: as :func:`precompute_depth`.
    Raises:
        FileExistsError: ``summary_path`` (or the default) is a file that is not a summary.
    """
    from monodiff9d.perception.registry import backend, depth_source

    data = NocsRoot.resolve(root)  # once: the split listing and the frame readers are handed the resolved root
    backend("depth", estimator)  # an unknown name fails before the frames are listed
    i, n = _resolve_shard(shard)
    suffix = DepthFile(suffix if suffix is not None else default_suffix(estimator)).suffix
    pairs = [parse_split(x) for x in splits] if splits is not None else data.splits()
    summary_file = (
        None if summary_path is False else _summary_file(data.path, suffix, (i, n), summary_path, summary_key)
    )
    frames = split_frames(data, pairs)[i::n]
    options = dict(options or {})
    source = depth_source(estimator, **options)
    if on_start is not None:
        on_start(len(frames))
    s = precompute_depth(
        frames,
        source,
        suffix=suffix,
        overwrite=overwrite,
        batch_size=batch_size,
        verify=verify,
        max_failures=max_failures,
        on_progress=on_progress,
        estimator=estimator,
    )
    _record(s, data, pairs, (i, n), options, summary_file)
    return s
