"""Dataset generation: scenes in parallel worker processes, resumable, deterministic per seed.

Output layout under ``out_dir`` (the NOCS/SPD one)::

    CAMERA/<split>/<scene:05d>/<frame:04d>_{color,depth,mask,coord}.png, _meta.txt, _label.pkl
    CAMERA/<split>/<scene:05d>/<frame:04d>_depth_clean.png   the exact depth, when the depth has sensor effects
    CAMERA/<split>/<scene:05d>/<frame:04d>_files.json   the frame's record (sizes, sha256, camera), written last
    CAMERA/<split>_list.txt          frames with at least one instance, as '<split>/<scene>/<frame>'
    obj_models/camera_<split>.pkl    model name -> (model_points, 3) float64 NOCS points
    dataset.json                     generator version, seed, parameters and counts per split

Random streams (``SeedSequence(seed, spawn_key=(split, i, ...))`` for scene ``i``): the objects,
table and backdrop from ``(split, i, 0)``, the model points from ``(split, i, 1)``, the room from
``(split, i, 3)``, the distractors from ``(split, i, 8)``, the materials of objects and distractors
from ``(split, i, 7)``;
frame ``j``'s camera pose and lights from ``(split, i, 2, j)``, its intrinsics from
``(split, i, 4, j)``, its sensor depth from ``(split, i, 5, j)`` and its colour-camera effects from
``(split, i, 6, j)``. So the data do not depend on the number of workers, on the order scenes
finish, nor on resuming; and turning, say, the distractors, a material range or the image noise
off leaves every other draw as it was.

A frame is complete when its record exists and its files match it; a rerun verifies every
frame and re-renders the others (the same bytes, as the streams are fixed). An interrupt (SIGINT,
or SIGTERM to the calling process) stops the workers at once and removes what they left half
done (:class:`Interrupted`), so the folder holds only complete frames and a rerun resumes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import multiprocessing
import signal
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from monodiff9d.data.categories import SYNSET_NAMES
from monodiff9d.data.codecs import encode_png
from monodiff9d.data.frames import BACKGROUND_ID
from monodiff9d.data.samples import mask_box
from monodiff9d.data.synthetic.config import GENERATOR_VERSION, SPLITS, SynthConfig
from monodiff9d.data.synthetic.render import Renderer, RenderOutput
from monodiff9d.data.synthetic.scene import (
    Scene,
    View,
    build_scene,
    draw_items,
    frame_intrinsics,
    object_pose,
    sample_view,
)
from monodiff9d.data.synthetic.sensor import camera_image, sensor_depth
from monodiff9d.data.synthetic.writer import (
    FrameState,
    depth_to_png_array,
    encode_label,
    encode_meta,
    nocs_to_coord_array,
    record_path,
    remove_partial_frames,
    verify_frame,
    write_frame,
)
from monodiff9d.geometry.transforms import compose_srt
from monodiff9d.io import atomic_write_text, save_pickle


@dataclass(frozen=True)
class FrameRecord:
    """A frame of the dataset: its list name, the class ids it labels, whether this run wrote it, and
    whether that was a repair (the frame had a record that its files no longer matched)."""

    name: str
    class_ids: tuple[int, ...]
    written: bool
    repaired: bool = False


@dataclass(frozen=True)
class SceneResult:
    """What a worker returns for a scene: its frames and its models' points (name -> (P, 3))."""

    scene: int
    frames: tuple[FrameRecord, ...]
    models: dict[str, np.ndarray]


@dataclass(frozen=True)
class Summary:
    """Counts of a finished :func:`generate` call.

    ``frames_written`` counts every frame this call rendered, ``frames_repaired`` those of them
    that had a record their files no longer matched; the other ``frames - frames_written`` were
    verified complete. ``scenes`` is the split's size, which is more than ``scenes_requested``
    when the folder already held a larger split (a split never shrinks).
    """

    out_dir: Path
    split: str
    frames: int
    frames_written: int
    frames_listed: int
    instances: dict[str, int]
    frames_repaired: int = 0
    scenes: int = 0
    scenes_requested: int = 0


class Interrupted(KeyboardInterrupt):
    """:func:`generate` stopped by SIGINT (or SIGTERM): workers stopped, partial frames removed.

    The folder then holds only complete frames and ``dataset.json`` says ``"complete": false``;
    calling :func:`generate` again with the same config resumes. ``exit_status`` is the shell's
    ``128 + signal`` (130 for SIGINT, 143 for SIGTERM).
    """

    def __init__(self, signum: int, frames_complete: int, frames_total: int) -> None:
        self.signum = int(signum)
        self.frames_complete = frames_complete
        self.frames_total = frames_total
        super().__init__(
            f"interrupted by {signal.Signals(self.signum).name}; {frames_complete} of {frames_total} frames complete"
        )

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


class _Terminated(KeyboardInterrupt):
    """SIGTERM received by the process running :func:`generate` (raised by its handler)."""


def _rng(config: SynthConfig, *key: int) -> np.random.Generator:
    ss = np.random.SeedSequence(config.seed, spawn_key=(SPLITS.index(config.split), *key))
    return np.random.default_rng(ss)


def scene_dir(out_dir: Path, config: SynthConfig, scene: int) -> Path:
    """The folder of scene ``scene``: ``out_dir/CAMERA/<split>/<scene:05d>``."""
    return Path(out_dir) / "CAMERA" / config.split / f"{scene:05d}"


def frame_label(config: SynthConfig, scene: Scene, view: View, out: RenderOutput) -> tuple[dict[str, Any], np.ndarray]:
    """The label dict (keys and dtypes of REAL275's ``_label.pkl``) and the (H, W) uint8 mask.

    Only instances with at least one visible pixel are labelled; ids keep their scene values.
    """
    ids = np.floor(out.code).astype(np.int64)
    mask = np.full(ids.shape, BACKGROUND_ID, dtype=np.uint8)
    objs = [o for o in scene.objects if np.any(ids == o.instance_id)]
    class_ids, bboxes, names, sizes, scales, rots, trans, poses, handles = [], [], [], [], [], [], [], [], []
    for o in objs:
        m = ids == o.instance_id
        mask[m] = o.instance_id
        R, t = object_pose(o, view)
        class_ids.append(o.class_id)
        bboxes.append(mask_box(m))
        names.append(o.model_name)
        sizes.append(o.model.size)
        scales.append(o.scale)
        rots.append(R)
        trans.append(t)
        poses.append(compose_srt(R, t, o.scale))
        if o.model.category == "mug":
            handles.append(int(np.count_nonzero(out.code == o.instance_id + 0.5) >= config.handle_min_pixels))
        else:
            handles.append(1)  # as in the real labels: only a mug's handle can be hidden
    label = {
        "class_ids": np.array(class_ids, dtype=np.int64),
        "bboxes": np.array(bboxes, dtype=np.int32).reshape(-1, 4),
        "instance_ids": [int(o.instance_id) for o in objs],
        "model_list": names,
        "size": np.array(sizes, dtype=np.float64).reshape(-1, 3),
        "scales": np.array(scales, dtype=np.float32),
        "rotations": np.array(rots, dtype=np.float32).reshape(-1, 3, 3),
        "translations": np.array(trans, dtype=np.float32).reshape(-1, 3),
        "poses": np.array(poses, dtype=np.float32).reshape(-1, 4, 4),
        "handle_visibility": np.array(handles, dtype=np.int64),
    }
    return label, mask


def render_frame_files(
    config: SynthConfig,
    scene: Scene,
    view: View,
    renderer: Renderer,
    depth_rng: np.random.Generator,
    image_rng: np.random.Generator,
) -> tuple[dict[str, bytes], dict[str, Any]]:
    """Render one frame and encode its files; returns (suffix -> bytes, label).

    The label, mask, NOCS map and ``depth_clean.png`` come from the exact render; ``color.png`` is the render
    through the colour-camera effects (``image_rng``), ``depth.png`` the sensor depth (``depth_rng``), which is the
    exact depth, and the only depth file, when the config has no depth effects.
    """
    out = renderer.render(draw_items(scene, view), view.lighting, scene.background, view.intrinsics)
    label, mask = frame_label(config, scene, view, out)
    lvl = config.png_compress_level
    valid = mask != BACKGROUND_ID
    meta = [
        (i, int(c), n) for i, c, n in zip(label["instance_ids"], label["class_ids"], label["model_list"], strict=True)
    ]
    exact_depth = encode_png(depth_to_png_array(out.depth), lvl)
    files = {
        "color.png": encode_png(camera_image(out.rgb, config, image_rng), lvl),
        "depth.png": exact_depth,
        "mask.png": encode_png(mask, lvl),
        "coord.png": encode_png(nocs_to_coord_array(out.nocs, valid), lvl),
        "meta.txt": encode_meta(meta),
        "label.pkl": encode_label(label),
    }
    if config.sensor_depth:
        files["depth.png"] = encode_png(depth_to_png_array(sensor_depth(out.depth, out.rgb, config, depth_rng)), lvl)
        files["depth_clean.png"] = exact_depth
    return files, label


def generate_scene(out_dir: str | Path, config: SynthConfig, scene_index: int) -> SceneResult:
    """Build scene ``scene_index``, verify its frames against their records and (re)write the others."""
    out_dir = Path(out_dir)
    streams = [_rng(config, scene_index, k) for k in (0, 3, 8, 7)]  # objects, room, distractors, materials
    scene = build_scene(config, scene_index, *streams)
    prng = _rng(config, scene_index, 1)
    models = {o.model_name: o.model.sample_points(config.model_points, prng) for o in scene.objects}
    sdir = scene_dir(out_dir, config, scene_index)
    records = []
    renderer: Renderer | None = None
    try:
        for f in range(config.frames_per_scene):
            name = f"{config.split}/{scene_index:05d}/{f:04d}"
            check = verify_frame(sdir, f)
            if check.state is FrameState.COMPLETE:
                records.append(FrameRecord(name, check.class_ids, False))
                continue
            if renderer is None:
                renderer = Renderer(config.intrinsics, shadow_map_px=config.shadow_map_px)
            intr = frame_intrinsics(config, _rng(config, scene_index, 4, f))
            view = sample_view(config, scene, _rng(config, scene_index, 2, f), intr)
            files, label = render_frame_files(
                config, scene, view, renderer, _rng(config, scene_index, 5, f), _rng(config, scene_index, 6, f)
            )
            class_ids = tuple(int(c) for c in label["class_ids"])
            write_frame(sdir, f, files, class_ids, intrinsics=intr)
            records.append(FrameRecord(name, class_ids, True, check.state is FrameState.DAMAGED))
    finally:
        if renderer is not None:
            renderer.release()
    return SceneResult(scene_index, tuple(records), models)


def _fresh(a: np.ndarray) -> np.ndarray:
    """A float64 copy with numpy's own dtype object. Arrays unpickled from a worker each carry a
    distinct (equal) dtype object, which changes the pickle's memo references and so its bytes."""
    out = np.empty(a.shape, dtype=np.float64)
    out[...] = a
    return out


def _check_writable(out_dir: Path) -> None:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out_dir, prefix=".write-test-"):
            pass
    except OSError as e:
        raise PermissionError(f"out_dir {out_dir}: cannot write there ({e.strerror or e})") from e


def _dataset_json(out_dir: Path) -> dict[str, Any]:
    path = out_dir / "dataset.json"
    if not path.is_file():
        return {"generator": "monodiff9d synth", "version": GENERATOR_VERSION, "splits": {}}
    try:
        d = json.loads(path.read_text())
        if not all(isinstance(v, dict) for v in d["splits"].values()):
            raise TypeError("a split entry is not a mapping")
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"{path}: not a dataset.json written by monodiff9d synth ({e})") from e
    return d


def _write_json(out_dir: Path, d: dict[str, Any]) -> None:
    atomic_write_text(out_dir / "dataset.json", json.dumps(d, indent=2, sort_keys=True) + "\n")


def existing_scenes(out_dir: str | Path, split: str) -> int:
    """Scenes the ``split`` of the dataset in ``out_dir`` already holds per its ``dataset.json`` (0: none).

    :func:`generate` never makes a split smaller than this.

    Raises:
        ValueError: ``out_dir/dataset.json`` is not one written by ``monodiff9d synth``.
    """
    prev = _dataset_json(Path(out_dir))["splits"].get(split)
    return int(prev.get("scenes", 0)) if prev else 0


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _worker_init() -> None:
    """A worker ignores SIGINT (a terminal's Ctrl-C reaches the whole process group; the parent
    stops the workers) and dies at once on SIGTERM (the parent then removes what it left half done).

    Workers start with SIGINT blocked (:func:`_sigint_blocked`); unblocking it here, once ignored,
    drops a Ctrl-C that came during start-up (the parent receives it as well).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """Block SIGINT in this thread while workers are spawned (a child inherits the mask across exec,
    so a Ctrl-C cannot kill one half started); a SIGINT that comes meanwhile is delivered when the
    block ends. SIGTERM stays unblocked: the parent must be able to end a worker still starting."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _raise_terminated(signum: int, frame: Any) -> None:
    raise _Terminated()


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    """While generating, SIGTERM raises :class:`_Terminated` in the main thread, as SIGINT raises
    KeyboardInterrupt, so the workers are stopped and the folder is left resumable. Only from the
    main thread and over the default disposition (a caller's own handler is left alone); restored after."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextlib.contextmanager
def _shielded() -> Iterator[None]:
    """Ignore SIGINT and SIGTERM for the few milliseconds of the clean-up after an interrupt, so a
    second Ctrl-C cannot leave workers running or a frame half removed (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in _STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _stop_workers(pool: ProcessPoolExecutor, grace_s: float = 1.0) -> None:
    """Cancel the scenes not started and end the workers now: SIGTERM, SIGKILL after ``grace_s``.

    ``ProcessPoolExecutor.shutdown`` would wait for the running scenes; the workers are CPython's
    ``pool._processes`` (pid -> Process).
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(OSError, ValueError):
            p.terminate()
    deadline = time.monotonic() + grace_s
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in procs:
        if p.is_alive():
            with contextlib.suppress(OSError, ValueError):
                p.kill()
            p.join(1.0)
    if manager is not None:
        manager.join(2.0)  # it sees the workers gone and fails the running futures


def _recorded_frames(sdir: Path, frames: int) -> int:
    return sum(record_path(sdir, f).is_file() for f in range(frames))


def generate(
    out_dir: str | Path,
    config: SynthConfig,
    workers: int = 1,
    on_progress: Callable[[int], None] | None = None,
) -> Summary:
    """Generate (or complete) the ``config.split`` split of a synthetic NOCS dataset in ``out_dir``.

    A rerun with the same parameters verifies every frame against its record (sizes and sha256 of
    its files, ``<frame>_files.json``, written last when the frame is made) and re-renders the
    frames that fail (:attr:`Summary.frames_repaired`) or have no record (a frame cut short, or one
    written before frames had records); the random streams are fixed, so the bytes are the same.

    A split never shrinks: with fewer ``config.scenes`` than the split already holds
    (:func:`existing_scenes`), all of them are kept and completed (``Summary.scenes`` says how
    many); a smaller split needs a new ``out_dir``. More scenes extend the split.

    Interrupts: SIGINT (Ctrl-C, to the process group or to this process only) or SIGTERM to this
    process (when called from the main thread with SIGTERM's default disposition) cancels the
    scenes not started, terminates the workers (SIGKILL after 1 s), removes the files of frames
    left without a record and the temporary files, and raises :class:`Interrupted`. The folder
    then holds only complete frames, ``dataset.json`` says ``"complete": false``, and the same call
    resumes. Other errors stop the workers the same way before they propagate.

    Args:
        out_dir: output root; created if missing.
        config: the parameters; rerunning with the same ones keeps verified frames, and more
            ``scenes`` extend the split (fewer do not shrink it).
        workers: worker processes. Rendering always happens in spawned worker processes, never in
            the caller's: Mesa's llvmpipe loads an LLVM that clashes with the one triton brings
            (``import torchvision.models`` after an in-process render segfaults).
        on_progress: called with the number of frames each finished scene covered.
    Raises:
        PermissionError: ``out_dir`` cannot be written.
        ValueError: bad ``workers``, or ``out_dir`` holds this split made with other parameters.
        RuntimeError: no headless OpenGL context (see :class:`Renderer`), or a worker died.
        Interrupted: SIGINT or SIGTERM (a ``KeyboardInterrupt``).
    """
    if not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
        raise ValueError(f"workers: expected a positive integer, got {workers!r}")
    out_dir = Path(out_dir)
    _check_writable(out_dir)
    meta = _dataset_json(out_dir)
    prev = meta["splits"].get(config.split)
    params = config.content_params()
    if prev is not None and (prev.get("params") != params or meta.get("version") != GENERATOR_VERSION):
        raise ValueError(
            f"{out_dir / 'dataset.json'}: split {config.split!r} was generated with other parameters or another "
            f"generator version; use a new output folder or the same parameters (seed {prev.get('seed')})"
        )
    requested = config.scenes
    scenes = max(config.scenes, int(prev.get("scenes", 0)) if prev else 0)
    if scenes != config.scenes:
        config = dataclasses.replace(config, scenes=scenes)  # never shrink a split on resume
    meta["splits"][config.split] = {"seed": config.seed, "params": params, "scenes": scenes, "complete": False}
    _write_json(out_dir, meta)

    results: list[SceneResult] = []
    futs: dict[Future, int] = {}
    # spawn, not fork: a forked child must not inherit GL or torch thread state; and never render
    # in this process (see ``workers`` above).
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init
    )
    with _sigterm_raises():
        try:
            with _sigint_blocked():  # the workers start on the first submits
                for i in range(scenes):
                    futs[pool.submit(generate_scene, str(out_dir), config, i)] = i
            for fut in as_completed(futs):
                results.append(fut.result())
                if on_progress:
                    on_progress(len(results[-1].frames))
            pool.shutdown(wait=True)
            summary = _finish(out_dir, config, meta, params, results, requested)
        except BaseException as e:
            with _shielded():
                _stop_workers(pool)
                done = {r.scene for r in results}
                started = [i for f, i in futs.items() if i not in done and not f.cancelled()]
                for i in started:
                    remove_partial_frames(scene_dir(out_dir, config, i), config.frames_per_scene)
                if not isinstance(e, KeyboardInterrupt):
                    raise
                complete = sum(len(r.frames) for r in results) + sum(
                    _recorded_frames(scene_dir(out_dir, config, i), config.frames_per_scene)
                    for i in range(scenes)
                    if i not in done
                )
                # the caller's own handler (the CLI's raise_on_signals) names its signal; ours raises _Terminated
                signum = getattr(e, "signum", None) or (signal.SIGTERM if isinstance(e, _Terminated) else signal.SIGINT)
                raise Interrupted(signum, complete, scenes * config.frames_per_scene) from None
    return summary


def _finish(
    out_dir: Path,
    config: SynthConfig,
    meta: dict[str, Any],
    params: dict[str, Any],
    results: list[SceneResult],
    requested: int,
) -> Summary:
    """Write the list, the model points and the final dataset.json (``"complete": true``) last."""
    results = sorted(results, key=lambda r: r.scene)
    frames = [fr for r in results for fr in r.frames]
    listed = [fr.name for fr in frames if fr.class_ids]
    atomic_write_text(out_dir / "CAMERA" / f"{config.split}_list.txt", "".join(n + "\n" for n in listed))
    models = {k: _fresh(v) for r in results for k, v in sorted(r.models.items())}
    save_pickle(out_dir / "obj_models" / f"camera_{config.split}.pkl", models)
    inst = {name: 0 for name in SYNSET_NAMES[1:]}
    for fr in frames:
        for c in fr.class_ids:
            inst[SYNSET_NAMES[c]] += 1
    counts = {
        "scenes": config.scenes,
        "frames": len(frames),
        "frames_listed": len(listed),
        "models": len(models),
        "instances": inst,
    }
    meta["splits"][config.split] = {
        "seed": config.seed,
        "params": params,
        "scenes": config.scenes,
        "complete": True,
        "counts": counts,
    }
    _write_json(out_dir, meta)
    return Summary(
        out_dir,
        config.split,
        len(frames),
        sum(fr.written for fr in frames),
        len(listed),
        inst,
        frames_repaired=sum(fr.repaired for fr in frames),
        scenes=config.scenes,
        scenes_requested=requested,
    )
