"""``monodiff9d demo``: the main job on the embedded default, end to end, with the commands a user runs.

1. ``synth``: a train split (40 scenes x 5 frames, seed 100) and a held-out val split (8 x 5, seed 101).
2. ``train --config configs/compact.yaml``: the compact pose model within the demo's CPU budget.
3. ``evaluate`` on val twice: sensor depth with ground-truth masks, and RGB only (the release synthetic-trained
   depth network and segmenter, the paper's monocular setting in our world).
4. ``predict`` on the unannotated real frame in ``../shared/data/real275-demo`` (RGB only).
5. ``report.md``: both tables, the AP curves, a gallery, the real frame, and what these numbers mean.

Each step is a subprocess of ``monodiff9d`` itself (the renderer must not share a process with torchvision). A
rerun reuses what an earlier run made when its inputs are unchanged: the generator skips complete frames, and the
training and evaluation steps are skipped when the content hash of their inputs (the package's source files, config,
data description, model file, options) matches the one stored next to their outputs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from monodiff9d.cli._help import command_help

REPO = Path(__file__).resolve().parents[3]
TRAIN = {"scenes": 40, "frames": 5, "seed": 100}
VAL = {"scenes": 8, "frames": 5, "seed": 101}
REAL_DEMO_ENV = "MONODIFF9D_DEMO_IMAGE"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the main job on the embedded default: generate, train, evaluate, predict, report",
        **command_help(
            "Generate a synthetic train and val split, train the compact pose model (configs/compact.yaml), evaluate "
            "it on val with sensor depth + ground-truth masks and RGB only (the release synthetic-trained depth "
            "network and segmenter), predict on a real photo, and write OUT/report.md. A rerun reuses unchanged "
            "steps (content hashes).",
            "monodiff9d demo --out demo_output",
            "monodiff9d demo --out demo_output --steps 150 --train-scenes 10   # a quicker, weaker run",
        ),
    )
    p.add_argument(
        "--out",
        default="demo_output",
        help="output folder; a rerun reuses the steps whose inputs are unchanged (default: %(default)s)",
    )
    p.add_argument("--force", action="store_true", help="start over: delete an earlier demo output in --out first")
    p.add_argument("--config", default=str(REPO / "configs" / "compact.yaml"), help="pose training config")
    p.add_argument("--steps", type=int, default=None, help="training steps (default: the config's max_steps)")
    p.add_argument("--train-scenes", type=int, default=TRAIN["scenes"], help="train split scenes (x 5 frames)")
    p.add_argument("--val-scenes", type=int, default=VAL["scenes"], help="val split scenes (x 5 frames)")
    p.add_argument("--workers", type=int, default=2, help="generator processes (default 2)")
    p.add_argument("--image", default=None, help="the real photo for predict (default: shared/data/real275-demo)")
    p.set_defaults(run=run)


def _digest(*parts: object) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, Path):
            with p.open("rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"\0")
    return h.hexdigest()


def _step(name: str, cmd: list[str], log: Path) -> float:
    """Run one ``monodiff9d`` command (its output to ``log``); raise naming the log when it fails."""
    print(f"[demo] {name}: monodiff9d {' '.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as f:
        r = subprocess.run([sys.executable, "-m", "monodiff9d.cli.main", *cmd], stdout=f, stderr=subprocess.STDOUT)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        tail = log.read_text(errors="replace").strip().splitlines()[-3:]
        raise ChildProcessError(f"demo step '{name}' failed (exit {r.returncode}); see {log}: " + " | ".join(tail))
    print(f"[demo] {name}: done in {dt:.0f} s", flush=True)
    return dt


def _code_digest() -> str:
    """A hash of the package's source files: a code change is a changed input too."""
    pkg = Path(__file__).resolve().parents[1]
    return _digest(*sorted(pkg.rglob("*.py")))


def _cached(stamp: Path, digest: str, outputs: list[Path]) -> bool:
    return stamp.is_file() and stamp.read_text().strip() == digest and all(p.exists() for p in outputs)


def run(args: argparse.Namespace) -> int:
    from monodiff9d.data.codecs import read_color
    from monodiff9d.io import atomic_write_text
    from monodiff9d.outputs import check_output_dir, claim_output_dir, mark_output_dir
    from monodiff9d.release import release_weight

    for flag, v in (
        ("--steps", args.steps),
        ("--train-scenes", args.train_scenes),
        ("--val-scenes", args.val_scenes),
        ("--workers", args.workers),
    ):
        if v is not None and v < 1:
            raise ValueError(f"{flag}: expected a positive integer, got {v}")
    config = Path(args.config)
    if not config.is_file():
        raise FileNotFoundError(f"--config {config}: no such file (the demo runs from a source checkout)")
    image = Path(args.image or os.environ.get(REAL_DEMO_ENV) or REPO.parent / "shared/data/real275-demo/0000_color.png")
    if not image.is_file():
        raise FileNotFoundError(f"--image {image}: no such file (the real photo predict runs on)")
    # Decoded now, not by the predict step at the end: a depth PNG or a broken file is refused before minutes of
    # data generation and training.
    try:
        read_color(image)
    except ValueError as e:
        raise ValueError(f"--image {e}") from None
    depth_w, seg_w = release_weight("depth"), release_weight("segmenter")  # fail early, naming make weights
    out = Path(args.out)
    data, logs, pose = out / "data", out / "logs", out / "pose"
    # No validation during training: the evaluate steps below score the finished model on the whole val split.
    sets = [f"out_dir={pose}", f"data.synthetic_root={data}", f"data.val_root={data}", "tensorboard=false"]
    sets.append("val_every=null")
    if args.steps:
        sets.append(f"max_steps={args.steps}")
    _check_train_config(config, sets)
    # The demo folder resumes by design (steps whose inputs are unchanged are reused); --force starts over, but
    # never deletes the demo's own inputs. Either way it must be new or empty, or a folder demo wrote.
    if args.force:
        claim_output_dir(out, force=True, command="demo", inputs=[config, image, depth_w, seg_w])
    else:
        check_output_dir(out, force=True, command="demo")
        out.mkdir(parents=True, exist_ok=True)
        mark_output_dir(out, "demo")
    t_start = time.perf_counter()
    times: dict[str, float] = {}

    # 1. data (the generator skips frames that are complete)
    for split, spec, scenes in (("train", TRAIN, args.train_scenes), ("val", VAL, args.val_scenes)):
        cmd = ["synth", "--out", str(data), "--split", split, "--scenes", str(scenes), "--frames", str(spec["frames"])]
        times[f"synth {split}"] = _step(
            f"synth {split}", [*cmd, "--seed", str(spec["seed"]), "--workers", str(args.workers)], logs / f"{split}.log"
        )
    dataset_json = data / "dataset.json"

    # 2. the pose model (skipped when config, overrides and data are unchanged)
    code = _code_digest()
    digest = _digest(code, config.read_text(), sets, json.loads(dataset_json.read_text()).get("splits"))
    model = pose / "model.pt"
    if _cached(pose / "inputs.sha256", digest, [model]):
        print(f"[demo] train: inputs unchanged, reusing {model}")
        times["train"] = 0.0
    else:
        # --force: the inputs changed, so the earlier model in pose/ is replaced (the rule every command follows)
        cmd = ["train", "--config", str(config), "--force", "--no-progress"] + [a for s in sets for a in ("--set", s)]
        times["train"] = _step("train", cmd, logs / "train.log")
        atomic_write_text(pose / "inputs.sha256", digest + "\n")

    # 3. evaluation, twice
    runs = {
        "sensor": ["--depth", "sensor", "--masks", "gt"],
        "rgb": [
            *("--depth", "synthetic-trained", "--depth-option", f"checkpoint={depth_w}"),
            *("--masks", "synthetic-trained", "--masks-option", f"checkpoint={seg_w}"),
        ],
    }
    for name, extra in runs.items():
        target = out / f"eval_{name}"
        cmd = ["evaluate", "--data", str(data), "--split", "synthetic_val", "--checkpoint", str(model), *extra]
        cmd += ["--gallery", "6", "--out", str(target), "--force", "--no-progress"]
        digest = _digest(code, model, depth_w, seg_w, cmd, json.loads(dataset_json.read_text()).get("splits"))
        if _cached(target / "inputs.sha256", digest, [target / "report.md"]):
            print(f"[demo] evaluate {name}: inputs unchanged, reusing {target}")
            times[f"evaluate {name}"] = 0.0
            continue
        times[f"evaluate {name}"] = _step(f"evaluate {name}", cmd, logs / f"eval_{name}.log")
        atomic_write_text(target / "inputs.sha256", digest + "\n")

    # 4. the real photo, RGB only
    real = out / "real"
    cmd = ["predict", str(image), "--camera", "real275", "--checkpoint", str(model), "--out", str(real), "--force"]
    cmd += ["--depth-option", f"checkpoint={depth_w}", "--segmenter-option", f"checkpoint={seg_w}", "--side-view"]
    times["predict"] = _step("predict (real photo)", cmd, logs / "predict.log")

    total = time.perf_counter() - t_start
    report = _report(out, image, times, total, args)
    atomic_write_text(out / "report.md", report)
    print(report)
    print(f"[demo] done in {total / 60:.1f} min; report: {out / 'report.md'}")
    return 0


def _check_train_config(config: Path, sets: list[str]) -> None:
    """Read ``config`` with the demo's ``--set`` values as ``train`` will: a config that ``train`` would refuse
    (not a mapping, an unknown key, a value of the wrong type) is refused before the demo writes anything, not
    after it has generated the data."""
    from monodiff9d.cli._help import dotted_key_value
    from monodiff9d.training.pose import PoseTrainConfig

    PoseTrainConfig.load(config, dict(dotted_key_value(s) for s in sets))


def _section(path: Path, start: str, stop: str) -> str:
    text = path.read_text()
    i = text.index(start)
    j = text.find(stop, i + len(start))
    return text[i : j if j >= 0 else len(text)].strip() + "\n"


def _report(out: Path, image: Path, times: dict[str, float], total: float, args: argparse.Namespace) -> str:
    pose = json.loads((out / "eval_sensor" / "settings.json").read_text())
    real = json.loads(next((out / "real").glob("*.json")).read_text())
    stem = next((out / "real").glob("*_poses.png")).name
    side = next((out / "real").glob("*_side.png")).name
    lines = [
        "# monodiff9d demo",
        "",
        "What ran (every step is a `monodiff9d` command; logs in `logs/`):",
        "",
        "| step | time |",
        "|---|---|",
        *[f"| {k} | {'reused' if v == 0 else f'{v:.0f} s'} |" for k, v in times.items()],
        f"| **total** | **{total / 60:.1f} min** |",
        "",
        f"The pose model: the compact preset trained by this run ({pose.get('provenance_steps')} steps of "
        f"`{args.config}` on {args.train_scenes} x 5 generated frames, seed 100); scored on the held-out val split "
        f"({args.val_scenes} x 5 frames, generator seed 101).",
        "",
        "## Held-out synthetic val: sensor depth, ground-truth masks",
        "",
        _section(out / "eval_sensor" / "report.md", "| 3D IoU |", "`aabb`"),
        "![AP curves](eval_sensor/ap_curves.png)",
        "",
        "## Held-out synthetic val: RGB only (synthetic-trained depth network and segmenter)",
        "",
        "The paper's setting in our world: masks and metric depth both estimated from the colour image by the "
        "release networks in `weights/` (trained by `make weights` on other generated scenes).",
        "",
        _section(out / "eval_rgb" / "report.md", "| 3D IoU |", "`aabb`"),
        "![AP curves](eval_rgb/ap_curves.png)",
        "",
        "## Gallery (val, RGB only)",
        "",
        *[f"![{g.name}](eval_rgb/gallery/{g.name})" for g in sorted((out / "eval_rgb" / "gallery").iterdir())],
        "",
        f"## A real photo: `{image}` (RGB only)",
        "",
        f"{len(real['objects'])} object(s) found. **A model trained only on synthetic scenes, on a real RealSense "
        "photo**: the segmenter, the depth network and the pose model never saw a real image, so expect misses and "
        "wrong boxes; this shows the command, not sim-to-real accuracy.",
        "",
        f"![real photo](real/{stem})",
        "",
        f"Seen from the side (depth estimated by the release depth network): ![side view](real/{side})",
        "",
        "## What these numbers mean",
        "",
        "A small model (the compact preset) trained for minutes on a CPU on a few hundred generated frames, scored on "
        "generated frames of other scenes: a check that the whole job works and learns, not a reproduction of the "
        "paper. The paper's setting needs the NOCS data (CAMERA25 + REAL275), DINOv2 ViT-L depth, the paper preset "
        "and GPUs; the README gives the commands.",
        "",
    ]
    return "\n".join(lines)
