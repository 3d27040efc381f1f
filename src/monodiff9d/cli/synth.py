"""``monodiff9d synth``: write a synthetic CAMERA25-like dataset in the NOCS layout.

Registered in :mod:`monodiff9d.cli.main` through ``add_parser(subparsers)``; the handler is
``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from typing import TYPE_CHECKING

from monodiff9d.cli._help import command_help, explain_dash_values
from monodiff9d.constants import CAMERA25_INTRINSICS

if TYPE_CHECKING:
    from monodiff9d.geometry.camera import Intrinsics


def _intrinsics(text: str) -> Intrinsics:
    from monodiff9d.geometry.camera import Intrinsics

    parts = text.split(",")
    try:
        fx, fy, cx, cy = (float(x) for x in parts[:4])
        w, h = (int(x) for x in parts[4:])  # 640.5 is not a size: refused, not truncated
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected fx,fy,cx,cy,width,height (pixels), got {text!r}") from None
    try:
        return Intrinsics.checked(fx, fy, cx, cy, w, h, what="--intrinsics")
    except ValueError as e:  # the camera validator; argparse names the option itself
        raise argparse.ArgumentTypeError(str(e).removeprefix("--intrinsics: ")) from None


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``synth`` sub-command to ``subparsers``; returns its parser."""
    p = subparsers.add_parser(
        "synth",
        help="generate a synthetic NOCS-format dataset (CAMERA25-like scenes)",
        **command_help(
            "Render procedural scenes of the six NOCS categories and write them in the NOCS/SPD "
            "layout (CAMERA/<split>/<scene>/<frame>_*.png|txt|pkl, lists, obj_models, dataset.json). "
            "Deterministic for a seed. Each frame gets a record of its files' sizes and sha256 "
            "(<frame>_files.json, written last); rerunning the same command verifies every frame against it and "
            "re-renders the frames that fail or have none. A split never shrinks: --scenes below what the split "
            "holds keeps (and completes) all of its scenes; use a new --out for a smaller split. Ctrl-C (SIGINT) or "
            "SIGTERM stops at once, leaves only complete frames and exits 130 (143); rerun to resume. The defaults "
            "randomise for sim-to-real: lights and shadows, materials, rooms, distractors, per-frame cameras, "
            "sensor-like depth (the exact depth in <frame>_depth_clean.png) and colour-camera effects; "
            "--ideal-sensor keeps the depth, colour and camera exact.",
            "monodiff9d synth --out data/ --scenes 10 --frames 10 --workers 2",
        ),
    )
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.add_argument(
        "--scenes",
        type=int,
        default=10,
        help="scene folders to generate (default 10); fewer than the split already holds do not shrink it",
    )
    p.add_argument("--frames", type=int, default=10, help="frames (camera views) per scene (default 10)")
    p.add_argument("--split", choices=("train", "val"), default="train")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--min-objects", type=int, default=1)
    p.add_argument("--max-objects", type=int, default=6)
    p.add_argument(
        "--intrinsics",
        type=_intrinsics,
        default=None,
        metavar="FX,FY,CX,CY,W,H",
        help=f"camera (default CAMERA25: {','.join(f'{v:g}' for v in CAMERA25_INTRINSICS)})",
    )
    p.add_argument(
        "--ideal-sensor",
        action="store_true",
        help="exact depth and colour and the one camera (no depth noise or holes, no blur, noise, JPEG or colour "
        "jitter, no intrinsics jitter); scenes, lights, materials, rooms and distractors still vary",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=run)
    explain_dash_values(p, {"--intrinsics": "focal lengths must be positive anyway"})
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``synth``; returns the exit status (0 ok, 2 bad parameters or folder, 1 rendering failed,
    130 interrupted by SIGINT, 143 by SIGTERM)."""
    try:
        return _run(args)
    except KeyboardInterrupt as e:  # before any worker started (while importing, say): nothing half written
        _forget_unhandled_interrupt()
        print("interrupted; rerun the same command to resume", file=sys.stderr)
        return 128 + int(getattr(e, "signum", signal.SIGINT))  # the CLI's handler names SIGTERM: 143


def _forget_unhandled_interrupt() -> None:
    """CPython (3.11 ``run_eval_code_obj``) sets a flag when a KeyboardInterrupt leaves an ``exec`` of a
    string (dataclasses and namedtuples are made that way while modules import) and, if the flag is
    still set at exit, kills itself with SIGINT instead of exiting with our status. The next such
    ``exec`` clears it; this is one."""
    exec("pass")


@contextlib.contextmanager
def _sigint_kept() -> Iterator[None]:
    """Raise KeyboardInterrupt after the body if a SIGINT came during it, even if the body swallowed it:
    trimesh's import catches BaseException around its optional imports, so a Ctrl-C in the first second
    (while the library loads) was lost and the run went on."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    seen: list[int] = []

    def note(signum: int, frame: object) -> None:
        seen.append(signum)
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGINT, note)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if seen:
        raise KeyboardInterrupt


def _run(args: argparse.Namespace) -> int:
    with _sigint_kept():
        from tqdm import tqdm

        from monodiff9d.data.synthetic import Interrupted, SynthConfig, existing_scenes, generate
        from monodiff9d.data.synthetic.config import IDEAL_SENSOR
        from monodiff9d.geometry.camera import CAMERA25
        from monodiff9d.outputs import check_writer

    try:
        config = SynthConfig(
            **(IDEAL_SENSOR if args.ideal_sensor else {}),
            split=args.split,
            seed=args.seed,
            scenes=args.scenes,
            frames_per_scene=args.frames,
            intrinsics=CAMERA25 if args.intrinsics is None else args.intrinsics,
            objects=(args.min_objects, args.max_objects),
        )
        if args.workers < 1:
            raise ValueError(f"--workers: expected a positive integer, got {args.workers}")
        if os.path.exists(args.out) and not os.path.isdir(args.out):
            raise ValueError(f"--out {args.out}: exists and is not a folder")
        # synth completes its own splits in any folder, but never adds a dataset to another command's output: that
        # command's next --force would delete it with its own files.
        check_writer(args.out, "synth")
        held = existing_scenes(args.out, config.split)
    except (ValueError, FileExistsError) as e:
        print(f"monodiff9d synth: error: {e}", file=sys.stderr)
        return 2
    if held > config.scenes:
        print(
            f"monodiff9d synth: the {config.split} split holds {held} scenes; --scenes {config.scenes} does not "
            f"shrink it ({held} kept; use a new --out for a smaller split)",
            file=sys.stderr,
        )
    total = max(held, config.scenes) * config.frames_per_scene
    with tqdm(total=total, unit="frame", desc=f"synth {config.split}", disable=args.no_progress) as bar:
        try:
            summary = generate(args.out, config, workers=args.workers, on_progress=bar.update)
        except (PermissionError, ValueError, RuntimeError) as e:  # bad workers/folder: 2, no GL: 1
            bar.close()
            print(f"monodiff9d synth: error: {e}", file=sys.stderr)
            return 1 if isinstance(e, RuntimeError) else 2
        except Interrupted as e:
            _forget_unhandled_interrupt()
            bar.close()
            print(
                f"interrupted; {e.frames_complete} of {e.frames_total} frames complete, "
                "rerun the same command to resume",
                file=sys.stderr,
            )
            return e.exit_status
    kept = summary.frames - summary.frames_written
    print(
        f"{summary.out_dir}: {summary.split}: {summary.frames} frames ({summary.frames_written} written, "
        f"{summary.frames_repaired} of them repaired; {kept} verified complete), {summary.frames_listed} listed; "
        "instances " + ", ".join(f"{k} {v}" for k, v in summary.instances.items())
    )
    return 0
