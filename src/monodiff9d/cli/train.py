"""``monodiff9d train --config CONFIG [--resume [CKPT]] [--set KEY=VALUE ...]``.

Multi-GPU / multi-node: ``torchrun --nproc_per_node N -m monodiff9d.cli.main train --config C``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from monodiff9d.cli._help import command_help


def _override(text: str) -> tuple[str, object]:
    import yaml

    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. optim.lr_max=1e-3), got {text!r}")
    key, value = text.split("=", 1)
    return key.strip(), yaml.safe_load(value)


def add_training_arguments(p: argparse.ArgumentParser, config_help: str, example: str) -> None:
    """``--config``, ``--resume [CKPT]``, ``--set KEY=VALUE`` and ``--no-progress``: the options every
    training command (``train``, ``train-depth``, ``train-segmenter``) shares."""
    p.add_argument("--config", required=True, help=config_help)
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
        help=f"override a config value, dotted keys (e.g. {example}; repeatable)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def resume_path(resume: str | None, out_dir: str) -> Path | None:
    """The checkpoint ``--resume`` names (``last``: ``OUT/checkpoints/last.pt``), or None."""
    if resume is None:
        return None
    return Path(out_dir) / "checkpoints" / "last.pt" if resume == "last" else Path(resume)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train a MonoDiff9D model from a YAML config",
        **command_help(
            "Train with the DDPM objective (Adam, cyclic LR). Logs to OUT/train_log.csv, val_log.csv and "
            "TensorBoard; checkpoints to OUT/checkpoints/. Run under torchrun for DistributedDataParallel.",
            "monodiff9d train --config configs/compact.yaml --set optim.lr_max=1e-3",
            "torchrun --nproc_per_node 4 -m monodiff9d.cli.main train --config configs/paper.yaml --resume",
        ),
    )
    add_training_arguments(p, "YAML training config (see configs/)", "optim.lr_max=1e-3")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from monodiff9d.training.config import load_config
    from monodiff9d.training.trainer import Trainer

    cfg = load_config(args.config, dict(args.overrides))
    resume = resume_path(args.resume, cfg.out_dir)
    progress = None if args.no_progress else (lambda total, initial: tqdm(total=total, initial=initial, unit="step"))
    trainer = Trainer(cfg, resume=resume, progress=progress)
    if trainer.info.is_main:
        n = sum(p.numel() for p in trainer.net.parameters())
        print(
            f"training {n:,} parameters on {trainer.device} x{trainer.info.world_size} from step {trainer.step} "
            f"to {cfg.max_steps}; output in {cfg.out_dir}"
        )
    logs = trainer.fit()
    if trainer.info.is_main and logs:
        print(f"done: step {logs[-1].step}, loss {logs[-1].loss:.4f}; checkpoints in {cfg.out_dir}/checkpoints")
    return 0
