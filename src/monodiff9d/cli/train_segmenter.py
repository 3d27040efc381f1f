"""``monodiff9d train-segmenter --config CONFIG [--resume [CKPT] | --force] [--set KEY=VALUE ...]``.

Trains the ``synthetic-trained`` Mask R-CNN (:mod:`monodiff9d.training.segmenter`) on
generated scenes; ``OUT/segmenter.pt`` is what ``perception.segmenter("synthetic-trained", checkpoint=...)``
loads. The output-folder rule and Ctrl-C / SIGTERM as for ``train`` (:mod:`monodiff9d.cli.train`).
"""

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
        "train-segmenter",
        help="train the synthetic-trained instance segmenter (Mask R-CNN) from a YAML config",
        **command_help(
            "Train torchvision's Mask R-CNN on an ImageNet EfficientNet-Lite0 + FPN backbone on the project's "
            "generated scenes (see configs/segmenter.yaml). Logs to OUT/train_log.csv and val_log.csv; checkpoints "
            "to OUT/checkpoints/; the segmenter's weights to OUT/segmenter.pt. Ctrl-C (or SIGTERM) stops at the end of "
            "the current step with a checkpoint of it; --resume continues the same run.",
            "monodiff9d train-segmenter --config configs/segmenter.yaml --set net.min_size=256",
        ),
    )
    add_training_arguments(p, "YAML segmenter training config (see configs/segmenter.yaml)", "net.min_size=256")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from monodiff9d.training.interrupt import TrainingInterrupted, stop_on_signals
    from monodiff9d.training.segmenter import SegmenterTrainer, load_segmenter_config

    cfg = load_segmenter_config(args.config, dict(args.overrides))
    resume = resume_path(args.resume, cfg.out_dir)
    claim_training_output(cfg.out_dir, resume=resume is not None, force=args.force, command="train-segmenter")
    progress = None if args.no_progress else (lambda total, initial: tqdm(total=total, initial=initial, unit="step"))
    trainer = SegmenterTrainer(cfg, resume=resume, progress=progress)
    if resume is not None:
        mark_training_output(cfg.out_dir, "train-segmenter")
    n = sum(p.numel() for p in trainer.params)
    print(
        f"training the segmenter ({n:,} trainable parameters) on {trainer.device}, {len(trainer.frames)} frames, "
        f"from step {trainer.step} to {cfg.max_steps}; output in {cfg.out_dir}"
    )
    try:
        with stop_on_signals() as stop:
            logs = trainer.fit(stop=stop)
    except TrainingInterrupted as e:
        return report_interrupt("train-segmenter", e, args)
    if logs:
        print(f"done: step {logs[-1].step}, loss {logs[-1].loss:.4f}; weights in {Path(cfg.out_dir) / 'segmenter.pt'}")
    else:
        print(f"nothing to do: the run is at step {trainer.step} of {cfg.max_steps}")
    return 0
