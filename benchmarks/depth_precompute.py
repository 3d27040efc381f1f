"""Images per second of ``monodiff9d depth precompute`` (and, optionally, the depth error it gives).

    python benchmarks/depth_precompute.py                                  # simulated-lvm, generated scenes
    python benchmarks/depth_precompute.py --scenes 100 --frames 2 --split val --seed 7 --measure-error
    python benchmarks/depth_precompute.py --estimator dinov2-dpt --model /models/dinov2-large-nyu \\
        --device cuda --batch-sizes 1,8 --root /data/NOCS --splits Real/test --max-frames 200 --measure-error

Data: freshly generated synthetic scenes (``monodiff9d synth`` in a child process, 640x480, CAMERA25
camera) unless ``--root`` names a NOCS-layout root. Timed: :func:`monodiff9d.perception.depth.precompute.
precompute_depth` writing every frame (colour PNG decode, the backend, the atomic ``.npy`` write) for each
batch size, a resume pass over the finished files (the skip check), and on generated scenes the whole
``monodiff9d depth precompute`` command in a fresh process (start-up and imports included).
``--measure-error``: the mean/median absolute depth error of the object points against the sensor depth
under the ground-truth masks (:func:`monodiff9d.perception.depth.evaluate.object_depth_error`).

The benchmark's files use the suffix ``bench_<suffix>`` and are removed afterwards (``--keep`` keeps them).
Writes the ``depth_precompute`` section of docs/benchmarks.md (``--no-write``: print only).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from monodiff9d import perception
from monodiff9d.perception.depth.evaluate import object_depth_error
from monodiff9d.perception.depth.precompute import default_suffix, parse_split, precompute_depth, split_frames

sys.path.insert(0, str(Path(__file__).parent))
from _docs import machine, update_section


def generate(out: Path, scenes: int, frames: int, split: str, seed: int) -> None:
    """The project's generator in a child process (rendering loads Mesa's LLVM; keep it out of this one)."""
    cmd = [sys.executable, "-m", "monodiff9d.cli.main", "synth", "--out", str(out), "--scenes", str(scenes)]
    cmd += ["--frames", str(frames), "--split", split, "--seed", str(seed), "--workers", "1", "--no-progress"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)


#: The DINOv2 sizes of the dpt-dinov2-*-nyu family: (hidden, layers, heads, DPT neck widths), as the
#: transformers conversion script (convert_dinov2_depth_to_hf.py) builds them.
DINOV2_DPT_ARCH = {
    "small": (384, 12, 6, [48, 96, 192, 384]),
    "base": (768, 12, 12, [96, 192, 384, 768]),
    "large": (1024, 24, 16, [128, 256, 512, 1024]),
}


def random_dinov2_dpt(size: str, folder: Path) -> Path:
    """The real ``dpt-dinov2-<size>-nyu`` architecture with random weights, saved as a transformers folder.

    No weights can be downloaded here; the architecture alone sets the speed (the numbers it outputs are
    meaningless, and the docs say so)."""
    import torch
    import transformers

    hidden, layers, heads, neck = DINOV2_DPT_ARCH[size]
    q = layers // 4
    backbone = transformers.Dinov2Config(
        hidden_size=hidden,
        num_hidden_layers=layers,
        num_attention_heads=heads,
        intermediate_size=4 * hidden,
        patch_size=14,
        image_size=518,
        out_indices=[q, 2 * q, 3 * q, 4 * q],
        apply_layernorm=True,
        reshape_hidden_states=False,
    )
    config = transformers.DPTConfig(
        backbone_config=backbone, neck_hidden_sizes=neck, use_bias_in_fusion_residual=False, add_projection=True
    )
    torch.manual_seed(0)
    transformers.DPTForDepthEstimation(config).save_pretrained(folder / f"dpt-dinov2-{size}-nyu-random")
    return folder / f"dpt-dinov2-{size}-nyu-random"


def option(text: str) -> tuple[str, object]:
    key, _, value = text.partition("=")
    try:
        return key, json.loads(value)
    except ValueError:
        return key, value


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--estimator", default="simulated-lvm", help="any depth backend (default simulated-lvm)")
    ap.add_argument("--model", help="model folder or hub id (option 'model', e.g. a transformers folder)")
    ap.add_argument("--size", help="option 'size'")
    ap.add_argument("--device", help="option 'device'")
    ap.add_argument("--dtype", help="option 'dtype'")
    ap.add_argument("--option", type=option, action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--batch-sizes", default="1", help="comma-separated batch sizes to time (default 1)")
    ap.add_argument("--root", type=Path, help="a NOCS-layout root to use instead of generated scenes")
    ap.add_argument("--splits", default=None, help="comma-separated DATASET/SPLIT (with --root; default: all)")
    ap.add_argument("--max-frames", type=int, default=None, help="time at most this many frames (with --root)")
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=4, help="frames per generated scene")
    ap.add_argument("--split", choices=("train", "val"), default="train", help="the generated split")
    ap.add_argument("--seed", type=int, default=0, help="the generator's seed")
    ap.add_argument("--measure-error", action="store_true", help="also measure the object-point depth error")
    ap.add_argument("--keep", action="store_true", help="keep the benchmark's depth files")
    ap.add_argument("--no-write", action="store_true", help="print only, leave docs/benchmarks.md alone")
    ap.add_argument(
        "--random-dinov2-dpt",
        choices=sorted(DINOV2_DPT_ARCH),
        help="time dinov2-dpt on the real architecture of that size with random weights (speed only)",
    )
    ap.add_argument("--section", default="depth_precompute", help="the docs/benchmarks.md section to write")
    args = ap.parse_args()
    random_note = ""
    if args.random_dinov2_dpt:
        args.estimator, args.size = "dinov2-dpt", args.random_dinov2_dpt
        args.model = str(random_dinov2_dpt(args.random_dinov2_dpt, Path(tempfile.mkdtemp())))
        random_note = (
            f" (the real `dpt-dinov2-{args.size}-nyu` architecture with RANDOM weights: a speed measurement only; "
            "its depth is meaningless)"
        )

    options = dict(args.option)
    options.update({k: getattr(args, k) for k in ("model", "size", "device", "dtype") if getattr(args, k) is not None})
    batch_sizes = [int(b) for b in args.batch_sizes.split(",")]
    suffix = f"bench_{default_suffix(args.estimator)}"
    with tempfile.TemporaryDirectory() as tmp:
        if args.root is None:
            root = Path(tmp) / "synth"
            t0 = time.perf_counter()
            generate(root, args.scenes, args.frames, args.split, args.seed)
            data = (
                f"{args.scenes} x {args.frames} generated 640x480 frames (`monodiff9d synth --split {args.split} "
                f"--seed {args.seed}`, {time.perf_counter() - t0:.0f} s to generate)"
            )
            splits = None
        else:
            root = args.root
            splits = [parse_split(s) for s in args.splits.split(",")] if args.splits else None
            data = f"{root} ({args.splits or 'every split'})"
        frames = split_frames(root, splits)[: args.max_frames]
        source = perception.depth_source(args.estimator, **options)
        batches = any(hasattr(x, "estimate_batch") for x in (source, getattr(source, "estimator", None)))
        rows, summary = [], None
        try:
            for b in batch_sizes:
                summary = precompute_depth(
                    frames, source, suffix=suffix, overwrite=True, batch_size=b, estimator=args.estimator
                )
                if summary.failed:
                    raise RuntimeError(summary.format())
                batched = "yes" if batches and b > 1 else "no"
                rows.append(
                    f"| {b} | {batched} | {summary.done} | {summary.seconds:.1f} s | {summary.images_per_second:.1f} |"
                )
                print(rows[-1], flush=True)
            t0 = time.perf_counter()
            resume = precompute_depth(frames, source, suffix=suffix, estimator=args.estimator)
            resume_rate = resume.skipped / (time.perf_counter() - t0)
            cli = ""
            if args.root is None:
                cmd = [sys.executable, "-m", "monodiff9d.cli.main", "depth", "precompute", str(root)]
                cmd += ["--estimator", args.estimator, "--suffix", f"cli_{suffix}", "--no-progress", "--overwrite"]
                cmd += [f"--option={k}={json.dumps(v)}" for k, v in options.items()]
                t0 = time.perf_counter()
                subprocess.run(cmd, check=True, capture_output=True, text=True)
                wall = time.perf_counter() - t0
                cli = (
                    f"The whole command in a fresh process (`monodiff9d depth precompute`, {len(frames)} frames, "
                    f"imports included): {wall:.1f} s, {len(frames) / wall:.1f} images/s."
                )
            error = ""
            if args.measure_error:
                stats = object_depth_error(frames, source)
                print(stats.format())
                error = (
                    f"Depth error of the object points (ground-truth masks, sensor depth as truth): {stats.format()}."
                )
        finally:
            if not args.keep:
                for f in frames:
                    for s in (suffix, f"cli_{suffix}"):
                        f.side_file(s).unlink(missing_ok=True)
    name = args.estimator + (" (SIMULATED: the sensor depth corrupted, a benchmark tool)" if summary.simulated else "")
    name += random_note
    if random_note:
        options["model"] = f"<dpt-dinov2-{args.size}-nyu-random>"
    gpu = ""
    if str(options.get("device", "")).startswith("cuda"):
        import torch

        gpu = f", GPU {torch.cuda.get_device_name(torch.device(options['device']))}"
    body = "\n".join(
        [
            f"## Depth precompute (`benchmarks/depth_precompute.py`{', ' + args.estimator if random_note else ''})",
            "",
            f"Machine: {machine()}{gpu}; load average {'/'.join(f'{x:.1f}' for x in os.getloadavg())} while measured.",
            "",
            f"Estimator: {name}; options {json.dumps(options) if options else 'none'}. Data: {data}. "
            "Timed: every frame decoded, estimated and written (atomic `.npy`), `overwrite=True`.",
            "",
            "| batch size | batched (`estimate_batch`) | frames | time | images/s |",
            "|---|---|---|---|---|",
            *rows,
            "",
            f"Resume pass (every file complete, header check only): {resume_rate:.0f} frames/s skipped.",
            *([cli] if cli else []),
            *([error] if error else []),
            "",
            f"Command: `.venv/bin/python benchmarks/depth_precompute.py {' '.join(sys.argv[1:])}` "
            "(`--estimator dinov2-dpt --model DIR --device cuda --batch-sizes 1,8` for real weights).",
        ]
    )
    print(body)
    if not args.no_write:
        update_section(args.section, body)


if __name__ == "__main__":
    main()
