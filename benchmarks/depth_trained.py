"""The synthetic-trained depth network: trained (or loaded), scored on a held-out synthetic split and on the real
REAL275 frame.

Run: ``.venv/bin/python benchmarks/depth_trained.py [--config configs/depth.yaml] [--checkpoint CKPT]
[--set KEY=VALUE ...]``; writes the ``depth_trained`` section of docs/benchmarks.md.

* Data: the config's ``data_root`` (``data/release``, the release set of configs/depth.yaml); when its train / val
  split is missing it is generated first (``monodiff9d synth``: train 1000 scenes x 4 frames, seed 100; val 25 x 4,
  seed 101, in a child process). Two more held-out splits are generated when missing, of seeds no training or
  validation uses: ``--test-root`` (``data/heldout``, seed 900, 20 x 4 frames, the generator's default cameras) and
  ``--focal-root`` (``data/heldout_f900``, seed 901, 20 x 4 frames, base focal length 900 px instead of CAMERA25's
  577.5: with the generator's 0.85-1.2 jitter, 765-1080 px, beyond the 491-693 px the network trained on, so the
  row checks the focal correction of :class:`~monodiff9d.perception.depth.trained.SyntheticTrainedDepth`).
* Model: ``--checkpoint`` when given; else ``<out_dir>/depth_net.pt`` when it was trained with this very config
  for all of ``max_steps``; else the config is trained (``Trainer(DepthTraining(cfg))``, resuming
  ``<out_dir>/checkpoints/last.pt`` when it belongs to the same run), about 15-23 minutes on a 2-core CPU for
  configs/depth.yaml (an estimate).
* Scores (:func:`monodiff9d.perception.depth.evaluate.evaluate_depth`, at 640x480, against the exact rendered depth
  of generated frames and the sensor depth of the real one): AbsRel,
  RMSE (m), the mean |error| of the object pixels under the ground-truth masks (cm) and the median scale ratio
  (estimate / sensor), on every frame of the held-out val split (another seed than the training split), on a
  spread-out subset of the training frames (the gap shows over-fitting), and on the one REAL275 test frame of
  ``shared/data/real275`` (one real frame, sim-to-real: a RealSense image the network never saw anything like).
  A constant predictor (the training frames' median depth everywhere) gives the floor to beat.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _docs import DOCS, machine, median_time, update_section
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.subsets import evenly_spaced
from monodiff9d.io import safe_torch_load
from monodiff9d.perception.depth.evaluate import DepthMetrics, evaluate_depth
from monodiff9d.perception.depth.trained import DEPTH_TRAIN_FORMAT, SyntheticTrainedDepth
from monodiff9d.training.depth import WEIGHTS_NAME, DepthTrainConfig, DepthTraining
from monodiff9d.training.loop import Trainer

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MONODIFF9D_SHARED", REPO.parent / "shared"))


def _override(text: str) -> tuple[str, object]:
    import yaml

    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    return key.strip(), yaml.safe_load(value)


#: The base camera of the ``--focal-root`` split: 900 px focal length, CAMERA25's image and principal point.
LONG_FOCAL = "900,900,319.5,239.5,640,480"


def generate(root: Path, split: str, scenes: int, frames: int, seed: int, intrinsics: str | None = None) -> None:
    if (root / "CAMERA" / f"{split}_list.txt").is_file():
        return
    # A child process: rendering loads Mesa's LLVM, which clashes with triton in this process.
    cmd = [sys.executable, "-m", "monodiff9d.cli.main", "synth", "--out", str(root), "--split", split]
    cmd += ["--scenes", str(scenes), "--frames", str(frames), "--seed", str(seed), "--workers", "2", "--no-progress"]
    if intrinsics is not None:
        cmd += ["--intrinsics", intrinsics]
    print("generating:", " ".join(cmd[2:]), flush=True)
    subprocess.run(cmd, check=True)


def trained_checkpoint(cfg: DepthTrainConfig) -> tuple[Path, float | None]:
    """``<out_dir>/depth_net.pt`` of this config, trained now if it is missing or another config's; returns the
    file and the training wall time of this call (None when reused)."""
    out = Path(cfg.out_dir)
    weights = out / WEIGHTS_NAME
    resolved = cfg.resolved().to_dict()
    if weights.is_file():
        prov = safe_torch_load(weights).get("training", {})
        if prov.get("train_config") == resolved and prov.get("steps") == cfg.max_steps:
            print(f"reusing {weights} (trained with this config)", flush=True)
            return weights, None
        print(f"{weights} was trained with another config or fewer steps: training", flush=True)
    last = out / "checkpoints" / "last.pt"
    resume = None
    if last.is_file():
        ck = safe_torch_load(last)
        if ck.get("format") == DEPTH_TRAIN_FORMAT and ck.get("config") == resolved:
            resume = last
    from tqdm import tqdm

    t0 = time.perf_counter()
    task = DepthTraining(cfg)
    trainer = Trainer(
        task, resume=resume, progress=lambda total, initial, **kw: tqdm(total=total, initial=initial, **kw)
    )
    print(f"training {cfg.net.encoder} from step {trainer.step} to {cfg.max_steps} on {len(task.frames)} frames")
    trainer.fit()
    return weights, time.perf_counter() - t0


def split_seed(root: Path, split: str) -> int | None:
    """The generator's seed of ``split`` (from ``<root>/dataset.json``), None when unrecorded."""
    try:
        return int(json.loads((root / "dataset.json").read_text())["splits"][split]["params"]["seed"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def real_picture(rgb: np.ndarray, sensor: np.ndarray, estimate: np.ndarray, path: Path) -> None:
    """The real frame, its RealSense depth and the network's, on one colour scale (metres)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    valid = sensor[sensor > 0]
    lo, hi = float(np.percentile(valid, 1)), float(np.percentile(valid, 99))
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    panels = (("RGB", rgb), ("RealSense depth", sensor), ("depth network", estimate))
    for ax, (title, im) in zip(axes, panels, strict=True):
        if im.ndim == 2:
            shown = ax.imshow(np.where(im > 0, im, np.nan), vmin=lo, vmax=hi, cmap="turbo")
        else:
            ax.imshow(im)
        ax.set_title(title)
        ax.axis("off")
    fig.colorbar(shown, ax=axes, fraction=0.02, label="metres")
    fig.savefig(path, dpi=80)
    plt.close(fig)


def constant_depth(frames) -> float:
    """The median sensor depth of ``frames`` (the constant predictor's value)."""
    values = [f.read_sensor_depth() for f in frames]
    return float(np.median(np.concatenate([v[v > 0] for v in values])))


def row(label: str, m: DepthMetrics) -> str:
    obj = f"{m.object_mae_cm:.1f}" if m.object_mae_cm is not None else "n/a"
    return f"| {label} | {m.frames} | {m.abs_rel:.3f} | {m.rmse_m:.3f} | {obj} | {m.scale:.3f} |"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "depth.yaml")
    ap.add_argument("--set", dest="overrides", type=_override, action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--checkpoint", type=Path, default=None, help="score this checkpoint instead of training")
    ap.add_argument("--train-scenes", type=int, default=1000)
    ap.add_argument("--val-scenes", type=int, default=25)
    ap.add_argument("--frames", type=int, default=4, help="frames per scene of generated splits")
    ap.add_argument("--test-root", type=Path, default=REPO / "data" / "heldout", help="held-out split, seed 900")
    ap.add_argument("--focal-root", type=Path, default=REPO / "data" / "heldout_f900", help="900 px focal, seed 901")
    ap.add_argument("--test-scenes", type=int, default=20, help="scenes of each of the two extra held-out splits")
    ap.add_argument("--data-seed", type=int, default=100, help="train seed; val uses seed + 1")
    ap.add_argument("--train-eval-frames", type=int, default=40, help="training frames scored (spread out)")
    ap.add_argument("--real-root", type=Path, default=SHARED / "data" / "real275")
    ap.add_argument("--docs", type=Path, default=DOCS, help="the markdown file to write the section into")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()

    cfg = DepthTrainConfig.load(args.config, dict(args.overrides)).resolved()
    if cfg.data_root is None or cfg.val_split is None:
        ap.error("the config needs a data_root and a val_split (the held-out split)")
    root = Path(cfg.data_root)
    generate(root, cfg.split, args.train_scenes, args.frames, args.data_seed)
    generate(Path(cfg.val_root), cfg.val_split, args.val_scenes, args.frames, args.data_seed + 1)
    generate(args.test_root, "val", args.test_scenes, args.frames, 900)
    generate(args.focal_root, "val", args.test_scenes, args.frames, 901, LONG_FOCAL)

    train_time = None
    ckpt = args.checkpoint
    if ckpt is None:
        ckpt, train_time = trained_checkpoint(cfg)
    est = SyntheticTrainedDepth(ckpt)
    prov = est.metadata["training"]

    train_frames = nocs_frames(root, cfg.dataset, cfg.split)
    val_frames = nocs_frames(cfg.val_root, cfg.val_dataset, cfg.val_split)
    train_sub = [train_frames[i] for i in evenly_spaced(len(train_frames), args.train_eval_frames)]
    real_frames = nocs_frames(args.real_root, "Real", "test", discover=True)
    test_frames = nocs_frames(args.test_root, "synthetic", "val")
    focal_frames = nocs_frames(args.focal_root, "synthetic", "val")

    results = {
        "test": evaluate_depth(est, test_frames),
        "focal": evaluate_depth(est, focal_frames),
        "val": evaluate_depth(est, val_frames),
        "train": evaluate_depth(est, train_sub),
        "real": evaluate_depth(est, real_frames),
    }
    med = constant_depth(train_sub)

    def constant(rgb, cam):
        return np.full(rgb.shape[:2], med, np.float32)

    floor = {k: evaluate_depth(constant, f) for k, f in (("test", test_frames), ("real", real_frames))}
    rgb, cam = real_frames[0].read_color(), real_frames[0].read_intrinsics()
    infer_ms = 1000 * median_time(lambda: est(rgb, cam), 5)
    if not args.no_write:
        real_picture(rgb, real_frames[0].read_sensor_depth(), est(rgb, cam), args.docs.parent / "depth_real.png")
    for k, m in results.items():
        print(f"{k}: {m.format()}")

    c = est.config
    tc = prov.get("train_config", {})
    if train_time is not None:
        trained = f"trained by this run in {train_time / 60:.1f} min"
    elif prov.get("train_seconds"):
        trained = f"trained in {prov['train_seconds'] / 60:.1f} min of steps (loaded from `{ckpt}`)"
    else:
        trained = f"loaded from `{ckpt}`"
    train_seed, val_seed = split_seed(root, cfg.split), split_seed(Path(cfg.val_root), cfg.val_split)
    test_seed, focal_seed = split_seed(args.test_root, "val"), split_seed(args.focal_root, "val")
    other = "another seed" if train_seed is None or train_seed != val_seed else "THE SAME SEED as the training split"
    body = f"""## Synthetic-trained depth

`benchmarks/depth_trained.py`: the `synthetic-trained` depth backend, {c.encoder}
({"ImageNet start" if c.pretrained else "random start"}) + U-Net decoder {list(c.decoder_widths)}, input
{c.input_width}x{c.input_height}, {prov.get("steps")} steps of batch {prov.get("batch_size")} on
{prov.get("frames")} generated frames ({cfg.split} split of `{root}`, generator seed {train_seed}),
SILog (lambda {tc.get("silog_lambda")}), seed {prov.get("seed")}; {trained}; git {prov.get("git_commit")}.
Scored at 640x480 against the exact rendered depth (generated frames) or the RealSense depth (the real frame);
object pixels: under the ground-truth masks. The held-out rows come from generator seeds no training or validation
used (900, 901); the 900 px row's cameras have 765-1080 px focal lengths, beyond the 491-693 px of training.
Scale: median of estimate / sensor (1 = right on average). Inference {infer_ms:.0f} ms a 640x480 frame.

| frames | n | AbsRel | RMSE (m) | object pixels, mean abs error (cm) | scale |
|---|---|---|---|---|---|
{row(f"held-out synthetic (`{args.test_root.name}`, seed {test_seed})", results["test"])}
{row(f"held-out synthetic, 900 px focal (`{args.focal_root.name}`, seed {focal_seed})", results["focal"])}
{row(f"validation frames ({cfg.val_split} split, {other}: {val_seed})", results["val"])}
{row("training frames (spread-out subset)", results["train"])}
{row(f"REAL275 {real_frames[0].key}: one real frame, sim-to-real", results["real"])}
{row(f"constant {med:.2f} m (the floor), held-out synthetic", floor["test"])}
{row(f"constant {med:.2f} m (the floor), the real frame", floor["real"])}

The real row is one frame: an indication of the sim-to-real gap, not a measurement of it.

![the real frame: RGB, RealSense depth, the network's depth](depth_real.png)

Machine: {machine()}.
"""
    print(body)
    if not args.no_write:
        update_section("depth_trained", body, args.docs)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
