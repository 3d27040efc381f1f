"""Frames per second and disk per frame of ``monodiff9d synth``, and the README's example picture.

    python benchmarks/synth.py --scenes 8 --frames 10 --workers 2
    python benchmarks/synth.py --example docs/synth_example.png

The timing covers everything a run does (scene building, rendering, encoding, writing) in a
fresh temporary folder, worker start-up included; each worker count is timed for the default
config (the randomised data) and for ``SynthConfig.ideal_sensor`` (no sensor or camera effects).
Disk per frame counts every file under ``CAMERA/`` (the frames, their records, the split list).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

from monodiff9d.data.categories import CATEGORIES
from monodiff9d.data.codecs import read_color, read_depth, read_mask, read_meta
from monodiff9d.data.synthetic import GENERATOR_VERSION, SynthConfig, generate

sys.path.insert(0, str(Path(__file__).parent))
from _docs import machine, update_section


def example(path: Path, seed: int) -> None:
    """A 2x2 panel (RGB, sensor depth, instance mask, NOCS map) of one generated frame (the defaults), 640x480 PNG."""
    with tempfile.TemporaryDirectory() as tmp:
        generate(tmp, SynthConfig(scenes=1, frames_per_scene=1, seed=seed, objects=(5, 6)))
        d = Path(tmp) / "CAMERA" / "train" / "00000"
        rgb = read_color(d / "0000_color.png")
        # millimetres (read as metres: the depth check refuses a map beyond 100 m, so not with units_per_metre=1)
        depth = read_depth(d / "0000_depth.png") * 1000.0
        mask = read_mask(d / "0000_mask.png")
        coord = read_color(d / "0000_coord.png")  # the file's channels, as a picture
        meta = read_meta(d / "0000_meta.txt")
    valid = depth > 0
    lo, hi = np.percentile(depth[valid], [1, 99]) if valid.any() else (0.0, 1.0)
    dv = np.where(valid, 1.0 - np.clip((depth - lo) / max(hi - lo, 1.0), 0, 1), 0.0)
    dimg = (np.stack([dv, dv**2, 0.3 + 0.0 * dv], -1) * 255 * valid[..., None]).astype(np.uint8)
    mimg = np.zeros_like(rgb)
    colours = {c.id: c.colour for c in CATEGORIES}
    for iid, cid, _ in meta:
        mimg[mask == iid] = colours[cid]
    panels = [Image.fromarray(a).resize((320, 240), Image.Resampling.NEAREST) for a in (rgb, dimg, mimg, coord)]
    out = Image.new("RGB", (640, 480))
    for k, p in enumerate(panels):
        out.paste(p, ((k % 2) * 320, (k // 2) * 240))
    path.parent.mkdir(parents=True, exist_ok=True)
    out.save(path, format="PNG", compress_level=9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--example", type=Path, help="write the example picture here instead of timing")
    ap.add_argument("--no-write", action="store_true", help="print only, leave docs/benchmarks.md alone")
    args = ap.parse_args()
    if args.example:
        example(args.example, args.seed)
        print(f"wrote {args.example}")
        return
    rows = []
    for workers in sorted({1, args.workers}):
        for preset, make in (("default", SynthConfig), ("ideal-sensor", SynthConfig.ideal_sensor)):
            cfg = make(scenes=args.scenes, frames_per_scene=args.frames, seed=args.seed)
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                s = generate(tmp, cfg, workers=workers)
                dt = time.perf_counter() - t0
                disk = sum(p.stat().st_size for p in (Path(tmp) / "CAMERA").rglob("*") if p.is_file())
            rows.append(
                f"| {preset} | {args.scenes} x {args.frames} | {workers} | {dt:.1f} s | {s.frames / dt:.1f} "
                f"| {disk / s.frames / 1024:.0f} KiB |"
            )
            print(rows[-1])
    body = "\n".join(
        [
            "## Synthetic data generation (`benchmarks/synth.py`)",
            "",
            f"Machine: {machine()}. 640x480 frames (CAMERA25 base intrinsics, 1-6 objects), everything included "
            "(scene building, Mesa llvmpipe rendering through moderngl/EGL with the shadow pass, the sensor and "
            "colour-camera effects, PNG and pickle encoding, atomic writes). `default` is `SynthConfig()` (generator "
            f"{GENERATOR_VERSION}: lights, shadows, rooms, distractors, per-frame cameras, sensor depth with "
            "`_depth_clean.png`, colour-camera effects); `ideal-sensor` is `SynthConfig.ideal_sensor()` (the same "
            "scenes, exact depth and colour, one camera). Disk: every file under `CAMERA/` per frame.",
            "",
            "| config | scenes x frames | workers | time | frames/s | disk/frame |",
            "|---|---|---|---|---|---|",
            *rows,
            "",
            "Generator 1.x (before the randomisation, commit cfb652e), timed back to back with the rows above "
            "when they were added: 9.5-9.8 frames/s and 312 KiB per frame with 1 worker (8 x 10). The noise in the "
            "colour and depth images costs most: it makes the PNGs larger and slower to compress (REAL275's own "
            "colour PNGs are about 630 KiB, its depth PNGs 110 KiB).",
            "",
            "Target: at least 4 frames/s for the default with 1 worker on this 2-core machine. Reproduce: "
            "`.venv/bin/python benchmarks/synth.py`.",
        ]
    )
    if not args.no_write:
        update_section("synth", body)


if __name__ == "__main__":
    main()
