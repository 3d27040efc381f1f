"""``monodiff9d export --format onnx --out DIR``: the pose network (with its sampler), the depth network and the
segmenter as ONNX models for runtimes without the Python stack.

The work is :mod:`monodiff9d.export`; this module picks the weights (the release files unless named), checks the
output folder and the check image before anything heavy, writes into a staging folder that replaces ``--out`` only
when every model passed its parity check, and prints one line per model. Exit status: 0 written, 2 bad arguments or
a failed export (nothing written), 130 / 143 interrupted (nothing written).
"""

from __future__ import annotations

import argparse
import sys

from monodiff9d.cli._help import command_help

FORMATS = ("onnx",)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="export the pose network, depth network and segmenter to ONNX",
        **command_help(
            "Export the pose network with its DDIM sampler unrolled (pose_sampler.onnx), the synthetic-trained depth "
            "network (depth_net.onnx) and segmenter (segmenter.onnx), each with a JSON of its inputs, outputs, "
            "pre- and post-processing, source weights and the parity against PyTorch measured at export "
            "(an export that misses its tolerance is not written). Needs the extra monodiff9d[onnx].",
            "monodiff9d export --format onnx --out onnx/",
            "monodiff9d export --format onnx --checkpoint runs/compact/model.pt --only pose --out onnx/",
        ),
    )
    p.add_argument("--format", choices=FORMATS, required=True, help="the export format (onnx)")
    p.add_argument("--out", required=True, help="output folder (a new or empty folder, or an earlier export's)")
    p.add_argument("--force", action="store_true", help="replace an earlier export in --out")
    p.add_argument("--checkpoint", default=None, help="the pose model (default: the release weights/pose_model.pt)")
    p.add_argument("--depth-checkpoint", default=None, help="the depth network (default: weights/depth_net.pt)")
    p.add_argument("--segmenter-checkpoint", default=None, help="the segmenter (default: weights/segmenter.pt)")
    p.add_argument(
        "--only",
        default=None,
        metavar="NAMES",
        help="comma-separated subset of pose,depth,segmenter (default: all three)",
    )
    p.add_argument(
        "--check-image",
        default=None,
        metavar="IMAGE",
        help="an RGB image (PNG/JPEG) the depth network's and segmenter's parity is checked on (default: seeded "
        "noise; a real photo also checks the detections)",
    )
    p.add_argument("--steps", type=int, default=None, help="DDIM steps unrolled (default: the model's config)")
    p.set_defaults(run=run)


def _networks(text: str | None) -> list[str]:
    from monodiff9d.export import EXPORTS

    if text is None:
        return list(EXPORTS)
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in EXPORTS]
    if not names or bad:
        raise ValueError(f"--only: expected a comma-separated subset of {','.join(EXPORTS)}, got {text!r}")
    return list(dict.fromkeys(names))


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from monodiff9d import export as ex
    from monodiff9d.outputs import check_output_dir, paths_named, staged_output_dir
    from monodiff9d.release import release_weight

    networks = _networks(args.only)
    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps: expected a positive integer, got {args.steps}")
    if not ex.onnx_available():
        print(
            f"monodiff9d export: error: --format onnx needs onnx, onnxscript and onnxruntime: pip install "
            f"'{ex.ONNX_EXTRA}'",
            file=sys.stderr,
        )
        return 2
    option = {"pose": "checkpoint", "depth": "depth_checkpoint", "segmenter": "segmenter_checkpoint"}
    sources = {}
    for name in networks:
        given = getattr(args, option[name])
        path = Path(given) if given is not None else release_weight(name)
        if not path.is_file():
            raise FileNotFoundError(f"--{option[name].replace('_', '-')} {path}: no such file")
        sources[name] = path
    image = None
    if args.check_image is not None:
        from monodiff9d.data.codecs import read_color

        try:
            image = read_color(args.check_image)
        except (OSError, ValueError) as e:
            raise ValueError(f"--check-image {args.check_image}: {e}") from None
    inputs = [*sources.values(), *paths_named(vars(args), exclude=("out",))]
    check_output_dir(args.out, force=args.force, command="export", inputs=inputs)
    with staged_output_dir(args.out, force=args.force, command="export", inputs=inputs) as stage:
        for name in networks:
            if name == "pose":
                r = ex.export_pose(sources[name], stage, steps=args.steps)
            elif name == "depth":
                r = ex.export_depth(sources[name], stage, check_image=image)
            else:
                r = ex.export_segmenter(sources[name], stage, check_image=image)
            errors = ", ".join(f"{k} {v:.2g}" for k, v in r.max_abs_error.items())
            print(f"{r.model.name}: from {sources[name]}; max |onnxruntime - torch|: {errors}", file=sys.stderr)
    print(f"wrote {len(networks)} ONNX model(s) with their JSON to {args.out}")
    return 0
