"""``monodiff9d train-depth --config CONFIG [--resume [CKPT]] [--set KEY=VALUE ...]``: train the
``synthetic-trained`` depth network (:mod:`monodiff9d.perception.depth_training`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from monodiff9d.cli.train import _override


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train-depth",
        help="train the synthetic-trained monocular depth network from a YAML config",
        description="Train the small metric-depth network on synthetic frames (colour + rendered depth; SILog loss, "
        "Adam, cosine LR). Logs to OUT/train_log.csv (and val_log.csv); checkpoints to OUT/checkpoints/; the weights "
        "the 'synthetic-trained' depth backend loads to OUT/depth_net.pt.",
    )
    p.add_argument("--config", required=True, help="YAML depth-training config (see configs/depth.yaml)")
    p.add_argument(
        "--resume",
        nargs="?",
        const="last",
        metavar="CKPT",
        help="continue from a training checkpoint (default: OUT/checkpoints/last.pt)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        type=_override,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, dotted keys (e.g. net.encoder=tiny_cnn; repeatable)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from monodiff9d.perception.depth_training import WEIGHTS_NAME, DepthTrainer, load_depth_config

    cfg = load_depth_config(args.config, dict(args.overrides))
    resume = None
    if args.resume is not None:
        resume = Path(cfg.out_dir) / "checkpoints" / "last.pt" if args.resume == "last" else Path(args.resume)
    bars = not args.no_progress
    progress = (lambda total, initial: tqdm(total=total, initial=initial, unit="step")) if bars else None
    trainer = DepthTrainer(cfg, resume=resume, progress=progress)
    n = sum(p.numel() for p in trainer.net.parameters())
    print(
        f"training the {cfg.net.encoder} depth network ({n:,} parameters, input {cfg.net.input_width}x"
        f"{cfg.net.input_height}) on {len(trainer.frames)} frames, {trainer.device}, from step {trainer.step} to "
        f"{cfg.max_steps}; output in {cfg.out_dir}",
        flush=True,
    )
    if bars:
        with tqdm(total=len(trainer.frames), unit="frame", desc="reading frames") as bar:
            trainer.data(bar.update)
    logs = trainer.fit()
    last = f", loss {logs[-1].loss:.4f}" if logs else ""
    print(f"done: step {trainer.step}{last}; weights in {Path(cfg.out_dir) / WEIGHTS_NAME}")
    return 0
