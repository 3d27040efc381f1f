"""``monodiff9d convert-official IN OUT``: the authors' checkpoint -> our weights file (``paper`` preset)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from monodiff9d.cli._help import command_help


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "convert-official",
        help="convert the authors' checkpoint (e.g. epoch_300.pth) to a monodiff9d weights file",
        **command_help(
            "Read the official MonoDiff9D checkpoint safely (torch.load weights_only=True; a wrapping "
            "{'model': ...} dict and DataParallel 'module.' prefixes are handled), map its keys onto the "
            "'paper' preset (dropping the LayerNorms the official forward never uses), check that it loads "
            "strictly, and write a monodiff9d weights file (model.weights' format) atomically.",
            "monodiff9d convert-official epoch_300.pth weights/paper.pt",
        ),
    )
    p.add_argument("input", metavar="IN", help="official checkpoint (.pth)")
    p.add_argument("output", metavar="OUT", help="weights file to write")
    p.add_argument(
        "--force", action="store_true", help="replace OUT if an earlier convert-official wrote it (never another file)"
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from monodiff9d.diffusion.config import preset as diffusion_preset
    from monodiff9d.model.config import ModelConfig
    from monodiff9d.model.official import build_meta_model, load_official_checkpoint, official_to_ours
    from monodiff9d.model.weights import save_checkpoint, weights_writer
    from monodiff9d.outputs import check_output_file, marker_text

    src, dst = Path(args.input), Path(args.output)
    # Before the (long) conversion: an existing OUT is replaced only with --force and only if convert-official
    # wrote it; IN itself, another command's weights (train's model.pt) and any other file are never overwritten.
    check_output_file(
        dst, force=args.force, command="convert-official", flag="OUT", written_by=weights_writer, inputs=[src]
    )
    t0 = time.perf_counter()
    official = load_official_checkpoint(src)
    config = ModelConfig.preset("paper")
    ours = official_to_ours(official, config, what=str(src))
    # Validate by a strict load into the paper preset; on the meta device with assign=True the model
    # adopts the loaded tensors, so no second 1.6 GB copy is made.
    model = build_meta_model(config)
    model.load_state_dict(ours, strict=True, assign=True)
    # The official sampler: the paper diffusion preset (epsilon, linear schedule, DDIM 2 steps from t = 500).
    save_checkpoint(
        dst,
        model,
        diffusion=diffusion_preset("paper").to_dict(),
        provenance={"converted_from": str(src), "written_by": marker_text("convert-official")},
    )
    n_params = model.num_parameters()
    print(
        f"converted {src} -> {dst}: {len(official)} official entries, {len(official) - len(ours)} unused "
        f"LayerNorm entries dropped, {len(ours)} written ({n_params:,} parameters) "
        f"in {time.perf_counter() - t0:.1f} s"
    )
    return 0
