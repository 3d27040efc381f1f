"""End-to-end latency of one 640x480 frame with 5 objects, per stage, with peak memory.

Run: ``.venv/bin/python benchmarks/end_to_end.py [--baseline-src OLD/src] [--repeats 7]``; prints a markdown
section and writes it as the ``end_to_end`` section of docs/benchmarks.md (``--no-write``: print only).

The frame is a generated scene (``monodiff9d synth``, val split, seed 9, one scene of five objects, the CAMERA25
camera), made in a child process in a temporary folder. It goes through :class:`~monodiff9d.pipeline.MonoDiff9DPipeline`
with the embedded defaults of ``monodiff9d predict``: the ``synthetic-trained`` segmenter and depth network of
``weights/`` (:func:`monodiff9d.release.release_weight`) and a ``compact`` pose network (random weights, seed 0,
saved with :func:`~monodiff9d.model.weights.save_checkpoint` and loaded by ``from_pretrained``: speed does not
depend on the values), sampled with the ``paper`` diffusion preset (S = 2 DDIM steps, one hypothesis).

Stages, timed one after the other as ``MonoDiff9DPipeline.__call__`` runs them: segmentation (``segmenter(rgb)``),
depth (``depth(rgb, intrinsics)``), crops + points (``frame_samples`` + ``collate_frames``: the masked 192x192 crops
and 1024 back-projected points per object), then ``predict_objects``, split into encode (the condition encoder, timed
by hooks on it) and sampling (the rest: the DDIM steps and the decoding into poses). The last row times one whole
``pipe(rgb, intrinsics)`` call. Peak memory: the process's peak resident set (``VmHWM``, reset before each stage
through ``/proc/self/clear_refs``) above what was resident when the stage began, and the process's peak overall
(models and backends loaded). Each tree runs in its own worker process (built once, one warm-up frame); the rounds
alternate between the trees; medians over the rounds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))  # this tree's package, wherever it is installed
sys.path.insert(0, str(Path(__file__).parent))
from _docs import machine, run_child, run_main, update_section
from model_speed import Worker, describe

SRC = Path(__file__).resolve().parents[1] / "src"
SEED = 9  # the segmenter finds exactly the five objects of this scene

WORKER = r"""
import json, os, sys, time
import torch
from monodiff9d.data.codecs import read_color
from monodiff9d.data.loaders import collate_frames, frame_samples
from monodiff9d.data.sources import Detection
from monodiff9d.geometry.camera import CAMERA25
from monodiff9d.pipeline import MonoDiff9DPipeline

spec = json.loads(sys.argv[1])
if spec["threads"]:
    torch.set_num_threads(spec["threads"])
pipe = MonoDiff9DPipeline.from_pretrained(
    spec["checkpoint"], device="cpu",
    depth="synthetic-trained", depth_options={"checkpoint": spec["depth"]},
    segmenter="synthetic-trained", segmenter_options={"checkpoint": spec["segmenter"]},
)
rgb, intr = read_color(spec["image"]), CAMERA25


def status(field):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024  # MiB
    return float("nan")


def reset_peak():
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


marks, peak = {}, [0.0]  # peak: the largest resident set seen (VmHWM is reset before each stage)
enc = pipe.model.encoder
enc.register_forward_pre_hook(lambda m, a: marks.__setitem__("enc0", time.perf_counter()))
enc.register_forward_hook(lambda m, a, o: marks.__setitem__("enc1", time.perf_counter()))


def frame():
    out, mem = {}, {}

    def stage(name, fn):
        reset_peak()
        rss = status("VmRSS")
        t0 = time.perf_counter()
        value = fn()
        out[name] = time.perf_counter() - t0
        hwm = status("VmHWM")
        mem[name] = hwm - rss
        peak[0] = max(peak[0], hwm)
        return value

    inst = stage("segmentation", lambda: pipe.segmenter(rgb))
    dets = [Detection(i.category, i.score, i.box, i.mask) for i in inst if i.score >= pipe.min_score]
    depth = stage("depth", lambda: pipe.depth(rgb, intr))
    batch = stage("crops + points", lambda: collate_frames(
        [frame_samples("frame", rgb, intr, dets, depth, pipe.sample, pipe.point_seed, 0)]))
    stage("predict_objects", lambda: pipe.predict_objects(batch.objects))
    out["encode"] = marks["enc1"] - marks["enc0"]
    out["sampling"] = out["predict_objects"] - out["encode"]
    return {"times": out, "mem": mem, "objects": len(batch.objects), "detections": len(inst)}


loaded = status("VmRSS")
first = frame()  # warm-up; its memory is the cold-start one (the allocators grow)
print(json.dumps({"ready": True, "threads": torch.get_num_threads(), "loaded": loaded, "first": first}), flush=True)
for line in sys.stdin:
    cmd = line.strip()
    if cmd == "frame":
        print(json.dumps(frame()), flush=True)
    elif cmd == "call":
        t0 = time.perf_counter()
        res = pipe(rgb, intr)
        wall = time.perf_counter() - t0
        peak[0] = max(peak[0], status("VmHWM"))
        # a MonoDiff9DPipelineOutput; a --baseline-src tree older than it returns the PoseOutput itself
        res = res.poses[0] if hasattr(res, "poses") else res
        print(json.dumps({"wall": wall, "objects": len(res.objects)}), flush=True)
    elif cmd == "peak":
        print(json.dumps({"peak": peak[0]}), flush=True)
"""

STAGES = ("segmentation", "depth", "crops + points", "encode", "sampling")


def make_frame(tmp: Path) -> Path:
    code = (
        # generate's own interrupt handling stops its worker processes; the parent reports the Ctrl-C
        "import sys\n"
        "if __name__ == '__main__':\n"
        "    try:\n"
        "        from monodiff9d.data.synthetic import SynthConfig, generate\n"
        f"        generate(sys.argv[1], SynthConfig(split='val', seed={SEED}, scenes=1, frames_per_scene=1, "
        "objects=(5, 5)))\n"
        "    except KeyboardInterrupt:\n"
        "        sys.exit(130)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    run_child([sys.executable, "-c", code, str(tmp / "synth")], env=env)
    return tmp / "synth" / "CAMERA" / "val" / "00000" / "0000_color.png"


def make_checkpoint(path: Path) -> Path:
    import torch

    from monodiff9d.diffusion.config import preset as diffusion_preset
    from monodiff9d.model.config import ModelConfig
    from monodiff9d.model.network import MonoDiff9DNet
    from monodiff9d.model.weights import save_checkpoint

    torch.manual_seed(0)
    save_checkpoint(path, MonoDiff9DNet(ModelConfig.preset("compact")), diffusion=diffusion_preset("paper").to_dict())
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-src", type=Path, help="the src/ folder of the code to compare with")
    ap.add_argument("--repeats", type=int, default=7, help="frames per tree")
    ap.add_argument("--threads", type=int, default=0, help="torch threads in the workers (0: torch's default)")
    ap.add_argument("--no-write", action="store_true", help="print only, leave docs/benchmarks.md alone")
    args = ap.parse_args()
    if args.baseline_src is not None and not (args.baseline_src / "monodiff9d").is_dir():
        ap.error(f"--baseline-src {args.baseline_src}: no monodiff9d package there (give a checkout's src/ folder)")
    if args.repeats < 1:
        ap.error(f"--repeats {args.repeats}: expected at least 1 frame per tree")
    if args.threads < 0:
        ap.error(f"--threads {args.threads}: expected 0 (torch's default) or a positive thread count")
    from monodiff9d.release import release_weight

    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        image = make_frame(tmp)
        spec = {
            "image": str(image),
            "checkpoint": str(make_checkpoint(tmp / "compact.pt")),
            "depth": str(release_weight("depth")),
            "segmenter": str(release_weight("segmenter")),
            "threads": args.threads,
        }
        trees = {"this tree": Worker(WORKER, SRC, spec)}
        if args.baseline_src is not None:
            trees["baseline"] = Worker(WORKER, args.baseline_src, spec)
        names = list(trees)
        frames: dict[str, list[dict]] = {n: [] for n in names}
        calls: dict[str, list[float]] = {n: [] for n in names}
        for r in range(args.repeats):
            for n in names if r % 2 == 0 else names[::-1]:
                frames[n].append(trees[n].ask("frame"))
                calls[n].append(trees[n].ask("call")["wall"])
                t = frames[n][-1]["times"]
                times = ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in t.items())
                print(f"  round {r + 1}/{args.repeats} {n}: {times}", flush=True)
        peaks = {n: trees[n].ask("peak") for n in names}
        trees_ready = {n: trees[n].ready for n in names}
        trees_threads = trees["this tree"].threads
        for w in trees.values():
            w.close()

    def med(n: str, key: str) -> float:
        return statistics.median(f["times"][key] for f in frames[n])

    base = "baseline" in names
    rows = []
    for stage in (*STAGES, "predict_objects"):
        label = "predict_objects (encode + sampling)" if stage == "predict_objects" else stage
        row = f"| {label} | {med('this tree', stage) * 1000:.1f} ms |"
        if base:
            row += (
                f" {med('baseline', stage) * 1000:.1f} ms | {med('baseline', stage) / med('this tree', stage):.2f}x |"
            )
        rows.append(row)
    total = {n: statistics.median(calls[n]) for n in names}
    row = f"| one whole `pipe(rgb, intrinsics)` call | **{total['this tree'] * 1000:.1f} ms** |"
    if base:
        q = [b / a for a, b in zip(calls["this tree"], calls["baseline"], strict=True)]
        row += f" {total['baseline'] * 1000:.1f} ms | **{statistics.median(q):.2f}x** ({min(q):.2f}-{max(q):.2f}) |"
    rows.append(row)

    mem_rows = []
    for stage in ("segmentation", "depth", "crops + points", "predict_objects"):
        cells = " | ".join(f"{trees_ready[n]['first']['mem'][stage]:.0f} MiB" for n in names)
        mem_rows.append(f"| {stage} | {cells} |")
    mem_rows.append(
        "| resident with the models loaded | " + " | ".join(f"{trees_ready[n]['loaded']:.0f} MiB" for n in names) + " |"
    )
    mem_rows.append("| process peak (all frames) | " + " | ".join(f"{peaks[n]['peak']:.0f} MiB" for n in names) + " |")
    first = trees_ready["this tree"]["first"]
    head = "| stage | this tree |" + (" baseline | speed-up |" if base else "")
    rule = "|---|---|" + ("---|---|" if base else "")
    mem_head = "| peak resident memory above the stage's start, first frame | " + " | ".join(names) + " |"
    mem_rule = "|---|" + "---|" * len(names)
    load = "/".join(f"{x:.1f}" for x in os.getloadavg())
    cmd = " ".join(["benchmarks/end_to_end.py", *sys.argv[1:]])
    trees_desc = describe(SRC) + (f", baseline: {describe(args.baseline_src)}" if base else "")
    body = f"""## End-to-end latency of one frame (`benchmarks/end_to_end.py`)

Machine: {machine()}, {trees_threads} torch threads; load average {load} at the end (its own workers included).
Command: `.venv/bin/python {cmd}`; this tree: {trees_desc}.

One 640x480 generated frame (val split, seed {SEED}) with 5 objects ({first["detections"]} found by the segmenter,
{first["objects"]} posed) through `MonoDiff9DPipeline` with the embedded defaults of `monodiff9d predict`: the
`synthetic-trained` segmenter and depth network (`weights/`), a `compact` pose network (random weights), the `paper`
diffusion preset (S = 2, one hypothesis), float32 on the CPU. Median of {args.repeats} frames per tree, the trees
alternating; each stage timed as `__call__` runs it (encode: hooks on the condition encoder; sampling: the rest of
`predict_objects`, i.e. the DDIM steps and the decoding into poses). Segmentation and depth are the perception
backends' own code, the same in both trees.

{head}
{rule}
{chr(10).join(rows)}

Memory (`/proc/self/status`; the peak reset through `/proc/self/clear_refs` before each stage). Later frames reuse
what the first one allocated:

{mem_head}
{mem_rule}
{chr(10).join(mem_rows)}
"""
    print()
    print(body)
    if not args.no_write:
        update_section("end_to_end", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main, "end_to_end.py"))
