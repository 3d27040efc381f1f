"""Dataset generation: scenes in parallel worker processes, resumable, deterministic per seed.

Output layout under ``out_dir`` (the NOCS/SPD one)::

    CAMERA/<split>/<scene:05d>/<frame:04d>_{color,depth,mask,coord}.png, _meta.txt, _label.pkl
    CAMERA/<split>_list.txt          frames with at least one instance, as '<split>/<scene>/<frame>'
    obj_models/camera_<split>.pkl    model name -> (model_points, 3) float64 NOCS points
    dataset.json                     generator version, seed, parameters and counts per split

Random streams: scene ``i`` draws its layout from ``SeedSequence(seed, spawn_key=(split, i, 0))``,
its model points from ``(split, i, 1)`` and frame ``j`` from ``(split, i, 2, j)``, so the data
do not depend on the number of workers, on the order scenes finish, nor on resuming.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import tempfile
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from monodiff9d.data.categories import SYNSET_NAMES
from monodiff9d.data.frames import BACKGROUND_ID
from monodiff9d.data.io import atomic_write_text, encode_png, load_pickle, save_pickle
from monodiff9d.data.samples import mask_box
from monodiff9d.data.synthetic.config import GENERATOR_VERSION, SPLITS, SynthConfig
from monodiff9d.data.synthetic.render import Renderer, RenderOutput
from monodiff9d.data.synthetic.scene import Scene, View, build_scene, draw_items, object_pose, sample_view
from monodiff9d.data.synthetic.writer import (
    depth_to_png_array,
    encode_label,
    encode_meta,
    frame_complete,
    nocs_to_coord_array,
    write_frame,
)
from monodiff9d.geometry.transforms import compose_srt


@dataclass(frozen=True)
class FrameRecord:
    """A frame of the dataset: its list name, the class ids it labels, and whether this run wrote it."""

    name: str
    class_ids: tuple[int, ...]
    written: bool


@dataclass(frozen=True)
class SceneResult:
    """What a worker returns for a scene: its frames and its models' points (name -> (P, 3))."""

    scene: int
    frames: tuple[FrameRecord, ...]
    models: dict[str, np.ndarray]


@dataclass(frozen=True)
class Summary:
    """Counts of a finished :func:`generate` call."""

    out_dir: Path
    split: str
    frames: int
    frames_written: int
    frames_listed: int
    instances: dict[str, int]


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
    config: SynthConfig, scene: Scene, view: View, renderer: Renderer
) -> tuple[dict[str, bytes], dict[str, Any]]:
    """Render one frame and encode its six files; returns (suffix -> bytes, label)."""
    out = renderer.render(draw_items(scene, view), view.lighting, scene.background)
    label, mask = frame_label(config, scene, view, out)
    lvl = config.png_compress_level
    valid = mask != BACKGROUND_ID
    meta = [
        (i, int(c), n) for i, c, n in zip(label["instance_ids"], label["class_ids"], label["model_list"], strict=True)
    ]
    files = {
        "color.png": encode_png(out.rgb, lvl),
        "depth.png": encode_png(depth_to_png_array(out.depth), lvl),
        "mask.png": encode_png(mask, lvl),
        "coord.png": encode_png(nocs_to_coord_array(out.nocs, valid), lvl),
        "meta.txt": encode_meta(meta),
        "label.pkl": encode_label(label),
    }
    return files, label


def generate_scene(out_dir: str | Path, config: SynthConfig, scene_index: int) -> SceneResult:
    """Build scene ``scene_index`` and write its frames that are not complete yet."""
    out_dir = Path(out_dir)
    scene = build_scene(config, scene_index, _rng(config, scene_index, 0))
    prng = _rng(config, scene_index, 1)
    models = {o.model_name: o.model.sample_points(config.model_points, prng) for o in scene.objects}
    sdir = scene_dir(out_dir, config, scene_index)
    records = []
    renderer: Renderer | None = None
    try:
        for f in range(config.frames_per_scene):
            name = f"{config.split}/{scene_index:05d}/{f:04d}"
            if frame_complete(sdir, f):
                label = load_pickle(sdir / f"{f:04d}_label.pkl")
                records.append(FrameRecord(name, tuple(int(c) for c in label["class_ids"]), False))
                continue
            if renderer is None:
                renderer = Renderer(config.intrinsics)
            view = sample_view(config, scene, _rng(config, scene_index, 2, f))
            files, label = render_frame_files(config, scene, view, renderer)
            write_frame(sdir, f, files)
            records.append(FrameRecord(name, tuple(int(c) for c in label["class_ids"]), True))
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
        d["splits"]
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a dataset.json written by monodiff9d synth ({e})") from e
    return d


def _write_json(out_dir: Path, d: dict[str, Any]) -> None:
    atomic_write_text(out_dir / "dataset.json", json.dumps(d, indent=2, sort_keys=True) + "\n")


def generate(
    out_dir: str | Path,
    config: SynthConfig,
    workers: int = 1,
    on_progress: Callable[[int], None] | None = None,
) -> Summary:
    """Generate (or complete) the ``config.split`` split of a synthetic NOCS dataset in ``out_dir``.

    Args:
        out_dir: output root; created if missing.
        config: the parameters; rerunning with the same ones skips complete frames, and more
            ``scenes`` extend the split.
        workers: worker processes. Rendering always happens in spawned worker processes, never in
            the caller's: Mesa's llvmpipe loads an LLVM that clashes with the one triton brings
            (``import torchvision.models`` after an in-process render segfaults).
        on_progress: called with the number of frames each finished scene covered.
    Raises:
        PermissionError: ``out_dir`` cannot be written.
        ValueError: bad ``workers``, or ``out_dir`` holds this split made with other parameters.
        RuntimeError: no headless OpenGL context (see :class:`Renderer`).
    """
    if not (isinstance(workers, int) and workers >= 1):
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
    scenes = max(config.scenes, int(prev.get("scenes", 0)) if prev else 0)
    if scenes != config.scenes:
        config = dataclasses.replace(config, scenes=scenes)  # never shrink a split on resume
    meta["splits"][config.split] = {"seed": config.seed, "params": params, "scenes": scenes, "complete": False}
    _write_json(out_dir, meta)

    results: list[SceneResult] = []
    # spawn, not fork: a forked child must not inherit GL or torch thread state; and never render
    # in this process (see ``workers`` above).
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futs = [pool.submit(generate_scene, str(out_dir), config, i) for i in range(scenes)]
        for fut in as_completed(futs):
            results.append(fut.result())
            if on_progress:
                on_progress(len(results[-1].frames))
    results.sort(key=lambda r: r.scene)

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
        "scenes": scenes,
        "frames": len(frames),
        "frames_listed": len(listed),
        "models": len(models),
        "instances": inst,
    }
    meta["splits"][config.split] = {
        "seed": config.seed,
        "params": params,
        "scenes": scenes,
        "complete": True,
        "counts": counts,
    }
    _write_json(out_dir, meta)
    return Summary(out_dir, config.split, len(frames), sum(fr.written for fr in frames), len(listed), inst)
