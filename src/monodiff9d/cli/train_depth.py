"""``monodiff9d train-depth --config CONFIG [--resume [CKPT] | --force] [--set KEY=VALUE ...]``: train the
``synthetic-trained`` depth network (:mod:`monodiff9d.training.depth`).

Everything else as for ``train`` (:func:`monodiff9d.cli.train.run_training`: the output-folder rule, Ctrl-C /
SIGTERM, ``--resume``, torchrun)."""

from __future__ import annotations

import argparse

from monodiff9d.cli._help import command_help
from monodiff9d.cli.train import add_training_arguments, parameters, run_training


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train-depth",
        help="train the synthetic-trained monocular depth network from a YAML config",
        **command_help(
            "Train the small metric-depth network on synthetic frames (colour + rendered depth; SILog loss, "
            "Adam, cosine LR). Logs to OUT/train_log.csv (and val_log.csv) and TensorBoard; checkpoints to "
            "OUT/checkpoints/; the weights the 'synthetic-trained' depth backend loads to OUT/depth_net.pt. Ctrl-C "
            "(or SIGTERM) stops at the end of the current step with a checkpoint of it; --resume continues the same "
            "run.",
            "monodiff9d train-depth --config configs/depth.yaml --set net.encoder=tiny_cnn",
        ),
    )
    add_training_arguments(p, "YAML depth-training config (see configs/depth.yaml)", "net.encoder=tiny_cnn")
    p.set_defaults(run=run)


def _describe(trainer) -> str:
    net, task = trainer.task.config.net, trainer.task
    return (
        f"the {net.encoder} depth network ({parameters(trainer.net):,} parameters, input {net.input_width}x"
        f"{net.input_height}) on {len(task.frames)} frames"
    )


def run(args: argparse.Namespace) -> int:
    from monodiff9d.training.depth import DepthTrainConfig, DepthTraining

    return run_training(args, "train-depth", DepthTrainConfig, DepthTraining, _describe)
