"""``monodiff9d train-depth --config CONFIG [--resume [CKPT] | --force] [--set KEY=VALUE ...]``: train the
``synthetic-trained`` depth network (:mod:`monodiff9d.training.depth`).

The output-folder rule and Ctrl-C / SIGTERM as for ``train`` (:mod:`monodiff9d.cli.train`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from monodiff9d.cli._help import command_help
from monodiff9d.cli.train import (
    add_training_arguments,
    claim_training_output,
    mark_training_output,
    report_interrupt,
    resume_path,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train-depth",
        help="train the synthetic-trained monocular depth network from a YAML config",
        **command_help(
            "Train the small metric-depth network on synthetic frames (colour + rendered depth; SILog loss, "
            "Adam, cosine LR). Logs to OUT/train_log.csv (and val_log.csv); checkpoints to OUT/checkpoints/; the "
            "weights the 'synthetic-trained' depth backend loads to OUT/depth_net.pt. Ctrl-C (or SIGTERM) stops at the "
            "end of the current step with a checkpoint of it; --resume continues the same run.",
            "monodiff9d train-depth --config configs/depth.yaml --set net.encoder=tiny_cnn",
        ),
    )
    add_training_arguments(p, "YAML depth-training config (see configs/depth.yaml)", "net.encoder=tiny_cnn")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from monodiff9d.training.depth import WEIGHTS_NAME, DepthTrainer, load_depth_config
    from monodiff9d.training.interrupt import TrainingInterrupted, stop_on_signals

    cfg = load_depth_config(args.config, dict(args.overrides))
    resume = resume_path(args.resume, cfg.out_dir)
    claim_training_output(cfg.out_dir, resume=resume is not None, force=args.force, command="train-depth")
    bars = not args.no_progress
    progress = (lambda total, initial: tqdm(total=total, initial=initial, unit="step")) if bars else None
    trainer = DepthTrainer(cfg, resume=resume, progress=progress)
    if resume is not None:
        mark_training_output(cfg.out_dir, "train-depth")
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
    try:
        with stop_on_signals() as stop:
            logs = trainer.fit(stop=stop)
    except TrainingInterrupted as e:
        return report_interrupt("train-depth", e, args)
    last = f", loss {logs[-1].loss:.4f}" if logs else ""
    print(f"done: step {trainer.step}{last}; weights in {Path(cfg.out_dir) / WEIGHTS_NAME}")
    return 0
