"""``monodiff9d train --config CONFIG [--resume [CKPT] | --force] [--set KEY=VALUE ...]``.

Multi-GPU / multi-node: ``torchrun --nproc_per_node N -m monodiff9d.cli.main train --config C``.

What every training command (``train``, ``train-depth``, ``train-segmenter``) shares, here (:func:`run_training`;
the three commands differ in their config class, their task and their help):

* the output folder (the config's ``out_dir``) follows :mod:`monodiff9d.outputs`' rule: a folder that
  is not empty is refused unless ``--resume`` (continue its run; the folder is accepted and marked) or
  ``--force`` (start over: the folder is emptied, only if the same command wrote it, and never while it
  holds one of the run's inputs: the config, a data root, a pretrained start); both together are refused.
  Each command is its own: ``train`` never empties or continues into a ``train-depth`` run, and so on. What
  can refuse the run (the config, the data and its frames, the network, the checkpoint to resume) is read
  before the folder is claimed, so a run that cannot start leaves no folder behind. Under torchrun rank 0
  alone applies the rule, and the other ranks wait for its outcome (a broadcast) before they go on, so none
  starts while the folder is being emptied and all stop on a refusal;
* Ctrl-C (SIGINT) or SIGTERM stops the run at the end of the current step with a checkpoint of that
  step (:mod:`monodiff9d.training.interrupt`); the command prints one line naming the step, the
  checkpoint and the command that resumes it, and exits with 130 (SIGINT) or 143 (SIGTERM).
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from monodiff9d.cli._help import command_help, dotted_key_value


def add_training_arguments(p: argparse.ArgumentParser, config_help: str, example: str) -> None:
    """``--config``, ``--resume [CKPT]`` or ``--force``, ``--set KEY=VALUE`` and ``--no-progress``: the options
    every training command (``train``, ``train-depth``, ``train-segmenter``) shares."""
    p.add_argument("--config", required=True, help=config_help)
    start = p.add_mutually_exclusive_group()
    start.add_argument(
        "--resume",
        nargs="?",
        const="last",
        metavar="CKPT",
        help="continue a run from a training checkpoint (default: OUT/checkpoints/last.pt); OUT is kept as it is",
    )
    start.add_argument(
        "--force",
        action="store_true",
        help="start over: remove what an earlier run left in OUT (only from a folder this command wrote, and never "
        "one that holds the run's config or data); without --resume or --force a non-empty OUT is refused",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        type=dotted_key_value,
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


#: What a training run's refusal of its folder suggests (``--resume``, not only ``--force``).
_ALTERNATIVES = "use --resume to continue its run, or --force to start over (or set another out_dir)"
_BROADCAST_ERRORS = {
    e.__name__: e for e in (FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError, OSError)
} | {"ValueError": ValueError}


def claim_training_output(
    out_dir: str | os.PathLike[str],
    *,
    resume: bool,
    force: bool,
    command: str,
    info: Any = None,
    inputs: Any = (),
) -> None:
    """The output-folder rule for a training run that starts (see the module docstring).

    A fresh run (``resume`` False) gets an empty, marked ``out_dir`` (``force``: an earlier output of ``command`` is
    emptied first, unless it holds one of ``inputs``, the run's config, data roots and other input paths) or a
    ``FileExistsError`` naming it. A resumed run keeps the folder as it is; only a folder another command wrote is
    refused (call :func:`mark_training_output` once its checkpoint has loaded). ``info`` (a
    :class:`~monodiff9d.training.distributed.DistInfo`): under DDP only rank 0 touches the folder and every rank
    raises rank 0's error; the broadcast also keeps the other ranks from going on before the folder is ready.
    """
    from monodiff9d.outputs import check_writer, claim_output_dir

    main = info is None or info.is_main
    error: Exception | None = None
    if main:
        try:
            if resume:
                check_writer(out_dir, command, flag="out_dir")
            else:
                claim_output_dir(
                    out_dir, force=force, command=command, flag="out_dir", inputs=inputs, alternatives=_ALTERNATIVES
                )
        except (OSError, ValueError) as e:
            error = e
    if info is not None and info.enabled:
        import torch.distributed as dist

        box = [None if error is None else (type(error).__name__, str(error))]
        dist.broadcast_object_list(box, src=0)
        if box[0] is not None and not main:
            name, message = box[0]
            error = _BROADCAST_ERRORS.get(name, OSError)(message)
    if error is not None:
        if info is not None and info.enabled:
            from monodiff9d.training.distributed import cleanup

            cleanup(info)
        raise error


def mark_training_output(out_dir: str | os.PathLike[str], command: str, info: Any = None) -> None:
    """Mark ``out_dir`` as a monodiff9d output for a resumed run (rank 0 only; created if missing)."""
    from monodiff9d.outputs import mark_output_dir

    if info is None or info.is_main:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        mark_output_dir(out_dir, command, flag="out_dir")


def resume_command(command: str, args: argparse.Namespace) -> str:
    """The command line that resumes an interrupted run: this one's config and ``--set`` options, with ``--resume``."""
    sets = [a for o in args.overrides for a in ("--set", getattr(o, "text", f"{o[0]}={o[1]}"))]
    tail = shlex.join([command, "--config", args.config, "--resume", *sets])
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        return f"torchrun <the same torchrun options> -m monodiff9d.cli.main {tail}"
    return f"monodiff9d {tail}"


def report_interrupt(command: str, e: Any, args: argparse.Namespace) -> int:
    """Print the one line an interrupted training run ends with (to stderr); returns the exit code."""
    from monodiff9d.training.interrupt import signal_name

    print(
        f"monodiff9d {command}: stopped by {signal_name(e.signum)} after step {e.step}; checkpoint "
        f"{e.checkpoint}; resume with: {resume_command(command, args)}",
        file=sys.stderr,
        flush=True,
    )
    return e.exit_code


def _progress(total: int, initial: int, desc: str = "train", unit: str = "step"):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit=unit)


def run_training(
    args: argparse.Namespace,
    command: str,
    config_cls: Any,
    task_cls: Any,
    describe: Callable[[Any], str],
) -> int:
    """What every training command runs: read the config (``--config`` with ``--set``), build the
    :class:`~monodiff9d.training.loop.Trainer` of ``task_cls`` (resumed with ``--resume``) and check the task's
    inputs, then apply the output-folder rule, train under the signal handler, and report the end, or the
    interruption's one line; returns the exit code. ``describe(trainer)`` names what is trained in the first line."""
    from monodiff9d.outputs import paths_named
    from monodiff9d.training.distributed import init_distributed
    from monodiff9d.training.interrupt import TrainingInterrupted, stop_on_signals
    from monodiff9d.training.loop import Trainer

    cfg = config_cls.load(args.config, dict(args.overrides))
    resume = resume_path(args.resume, cfg.out_dir)
    info = init_distributed(cfg.device)
    # Everything that can refuse the run (the config, the data roots and their frames, the network and its start,
    # the checkpoint to resume) is read before the output folder is claimed: a run that cannot start leaves no
    # folder behind, and --force never empties an earlier run for nothing. Nothing here writes.
    task = task_cls(cfg)
    trainer = Trainer(task, resume=resume, progress=None if args.no_progress else _progress, info=info)
    task.check_inputs()
    inputs = [args.config, *paths_named(task.config.to_dict(), exclude=("out_dir",))]
    claim_training_output(
        cfg.out_dir, resume=resume is not None, force=args.force, command=command, info=info, inputs=inputs
    )
    if resume is not None:
        mark_training_output(cfg.out_dir, command, info)
    main = info.is_main
    if main:
        print(
            f"training {describe(trainer)} on {trainer.device} x{info.world_size} from step {trainer.step} to "
            f"{cfg.max_steps}; output in {cfg.out_dir}",
            flush=True,
        )
    try:
        with stop_on_signals() as stop:
            logs = trainer.fit(stop=stop)
    except TrainingInterrupted as e:
        return report_interrupt(command, e, args) if main else e.exit_code
    if main:
        weights = Path(cfg.out_dir) / trainer.task.weights_name
        done = f"step {logs[-1].step}, loss {logs[-1].loss:.4f}" if logs else f"nothing to do at step {trainer.step}"
        print(f"done: {done}; weights in {weights}, checkpoints in {Path(cfg.out_dir) / 'checkpoints'}")
    return 0


def parameters(net: Any, trainable: bool = False) -> int:
    """The parameter count of ``net`` (only those that train with ``trainable``)."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad or not trainable)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train a MonoDiff9D model from a YAML config",
        **command_help(
            "Train with the DDPM objective (Adam, cyclic LR). Logs to OUT/train_log.csv, val_log.csv and "
            "TensorBoard; checkpoints to OUT/checkpoints/; the weights to OUT/model.pt. Run under torchrun for "
            "DistributedDataParallel. Ctrl-C (or SIGTERM) stops at the end of the current step with a checkpoint "
            "of it; --resume continues the same run.",
            "monodiff9d train --config configs/compact.yaml --set optim.lr_max=1e-3",
            "torchrun --nproc_per_node 4 -m monodiff9d.cli.main train --config configs/paper.yaml --resume",
        ),
    )
    add_training_arguments(p, "YAML training config (see configs/)", "optim.lr_max=1e-3")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from monodiff9d.training.pose import PoseTrainConfig, PoseTraining

    return run_training(args, "train", PoseTrainConfig, PoseTraining, lambda tr: f"{parameters(tr.net):,} parameters")
