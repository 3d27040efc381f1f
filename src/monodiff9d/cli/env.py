"""``monodiff9d env [--json] [--root DIR]``: versions, torch devices and threads, and the weights found.

The facts come from :func:`monodiff9d.environment.gather`; this module only prints them.
"""

from __future__ import annotations

import argparse
import json

from monodiff9d.cli._help import command_help


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "env",
        help="report package versions, torch devices and threads, and the weights this machine has",
        **command_help(
            "Print the Python and package versions (python, monodiff9d, torch, torchvision, numpy, diffusers, "
            "transformers, timm, safetensors), the torch device situation (CUDA devices and bf16 support, MPS, "
            "threads) and the weights found: the torchvision cache ($TORCH_HOME/hub/checkpoints), the Hugging Face "
            "cache ($HF_HUB_CACHE or $HF_HOME/hub: DINOv2, DPT, Depth Anything, ZoeDepth models), the packaged "
            "EfficientNet-Lite0 weights, and *.pt/*.pth checkpoints under ROOT/runs and ROOT/weights.",
            "monodiff9d env --json --root /path/to/project > env.json",
        ),
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--root", default=".", metavar="DIR", help="where to look for runs/ and weights/ (default: .)")
    p.set_defaults(run=run)


def _format(facts: dict) -> str:
    v, t, w = facts["versions"], facts["torch"], facts["weights"]
    lines = ["versions:"]
    lines += [f"  {name:<13} {version}" for name, version in v.items()]
    lines.append("torch:")
    cpus = f"{t['cpu_count']} CPUs" + (f" ({t['cpus_usable']} usable)" if "cpus_usable" in t else "")
    if not t["installed"]:
        lines += [f"  not installed ({t['error']})", f"  {cpus}"]
    else:
        cuda = f"yes, CUDA {t['cuda_version']}" if t["cuda_available"] else "no"
        lines.append(f"  CUDA available: {cuda}")
        for d in t["cuda_devices"]:
            bf16 = "bf16" if d["bf16"] else "no bf16"
            lines.append(f"    cuda:{d['index']}: {d['name']}, {d['memory_gib']} GiB, sm {d['capability']}, {bf16}")
        lines.append(f"  MPS available: {'yes' if t['mps_available'] else 'no'}")
        lines.append(f"  threads: {t['num_threads']} (interop {t['num_interop_threads']}); {cpus}")
    lines.append("weights:")
    tv = w["torchvision"]
    files = ", ".join(tv["files"]) or "none"
    lines.append(f"  torchvision cache {tv['dir']}: " + (files if tv["exists"] else "absent"))
    hf = w["huggingface"]
    models = ", ".join(m["id"] for m in hf["models"])
    lines.append(f"  Hugging Face cache {hf['dir']}: " + ((models or "none") if hf["exists"] else "absent"))
    lite0 = w["efficientnet_lite0"]
    lines.append(f"  EfficientNet-Lite0: {lite0['path'] or lite0['error']}")
    local = w["local"]
    where = " and ".join(f"{d}/" for d in local["dirs"])
    lines.append(f"  local checkpoints under {local['root']} ({where}):" + ("" if local["files"] else " none"))
    lines += [f"    {f['path']} ({f['kind']}, {f['mib']} MiB)" for f in local["files"]]
    if local["truncated"]:
        lines.append("    ... (more not listed)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from monodiff9d.environment import gather

    # A missing --root (or a file) would otherwise read as "no checkpoints": a wrong answer, not an error.
    root = Path(args.root)
    if not root.is_dir():
        what = "is a file, not a folder" if root.exists() else "no such folder"
        raise NotADirectoryError(f"--root {root}: {what}; expected the project folder that holds runs/ and weights/")
    facts = gather(args.root)
    print(json.dumps(facts, indent=2) if args.json else _format(facts))
    return 0
