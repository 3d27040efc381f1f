"""``monodiff9d train-segmenter --config CONFIG [--resume [CKPT] | --force] [--set KEY=VALUE ...]``.

Trains the ``synthetic-trained`` Mask R-CNN (:mod:`monodiff9d.training.segmenter`) on generated scenes;
``OUT/segmenter.pt`` is what ``perception.segmenter("synthetic-trained", checkpoint=...)`` loads. Everything else as
for ``train`` (:func:`monodiff9d.cli.train.run_training`: the output-folder rule, Ctrl-C / SIGTERM, ``--resume``,
torchrun).
"""

from __future__ import annotations

import argparse

from monodiff9d.cli._help import command_help
from monodiff9d.cli.train import add_training_arguments, parameters, run_training


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train-segmenter",
        help="train the synthetic-trained instance segmenter (Mask R-CNN) from a YAML config",
        **command_help(
            "Train torchvision's Mask R-CNN on an ImageNet EfficientNet-Lite0 + FPN backbone on the project's "
            "generated scenes (see configs/segmenter.yaml). Logs to OUT/train_log.csv, val_log.csv and TensorBoard; "
            "checkpoints to OUT/checkpoints/; the segmenter's weights to OUT/segmenter.pt. Ctrl-C (or SIGTERM) stops "
            "at the end of the current step with a checkpoint of it; --resume continues the same run.",
            "monodiff9d train-segmenter --config configs/segmenter.yaml --set net.min_size=256",
        ),
    )
    add_training_arguments(p, "YAML segmenter training config (see configs/segmenter.yaml)", "net.min_size=256")
    p.set_defaults(run=run)


def _describe(trainer) -> str:
    return (
        f"the segmenter ({parameters(trainer.net, trainable=True):,} trainable parameters) on "
        f"{len(trainer.task.frames)} frames"
    )


def run(args: argparse.Namespace) -> int:
    from monodiff9d.training.segmenter import SegmenterTrainConfig, SegmenterTraining

    return run_training(args, "train-segmenter", SegmenterTrainConfig, SegmenterTraining, _describe)
