"""The bad-input matrix: every command, every input, as a hostile new user would try them.

Each case runs the real command line in-process and must give exit code 2, exactly one ``error:`` line on stderr
that names the file or option (the ``expect`` fragment), no traceback (an exception the entry point does not turn
into a message escapes ``main`` and fails the test), and no change on disk: the case's working folder and the
shared inputs are compared file by file before and after, so nothing half-written is left and nothing is
overwritten. Inputs are real files (the REAL275 frame, its Mask R-CNN pickle, a weights file as ``train`` writes
it) or real files damaged the way users damage them (truncated, zero bytes, the wrong bit depth, a malicious
pickle). The classes and the promised behaviour are listed in the README ("What happens with bad input");
add a case here with every new command or input.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from monodiff9d.cli.main import main
from monodiff9d.outputs import MARKER

REPO = Path(__file__).resolve().parents[2]
FRAME = "Real/test/scene_4/0004"


class _Payload:
    """A pickle that runs a shell command when a plain ``pickle.load`` reads it."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


@dataclasses.dataclass(frozen=True)
class Inputs:
    """Real files and damaged copies, made once (read-only for the cases)."""

    root: Path
    color: Path
    depth: Path
    mrcnn: Path
    weights: Path
    results: Path
    real275: Path
    pwned: Path  # must never exist: the malicious pickles would create it

    def p(self, name: str) -> Path:
        return self.root / name


@pytest.fixture(scope="module")
def inputs(real275_dir, tiny_weights, tmp_path_factory) -> Inputs:
    root = tmp_path_factory.mktemp("bad_inputs")
    frame = real275_dir / FRAME
    color, depth = frame.parent / "0004_color.png", frame.parent / "0004_depth.png"
    mrcnn = real275_dir / "mrcnn_results/real_test/results_test_scene_4_0004.pkl"
    pwned = root / "PWNED"
    raw = color.read_bytes()
    (root / "truncated.png").write_bytes(raw[: len(raw) // 3])
    (root / "empty.png").write_bytes(b"")
    (root / "text.png").write_text("not an image\n")
    Image.fromarray(np.zeros((480, 640), np.uint8)).save(root / "depth8.png")
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(root / "mask_small.png")
    np.save(root / "depth_small.npy", np.ones((10, 10), np.float32))
    np.save(root / "depth_nan.npy", np.full((480, 640), np.nan, np.float32))
    (root / "garbage.pt").write_bytes(b"\x00not a checkpoint" * 10)
    (root / "evil.pt").write_bytes(pickle.dumps(_Payload(pwned), protocol=2))
    (root / "config.yaml").write_text((REPO / "configs" / "compact.yaml").read_text())
    # results folders: one NaN size row, one malicious pickle, one float class id
    good = {k: v for k, v in _load(mrcnn).items()}
    for name, change in {
        "res_nan": {"pred_scales": "nan"},
        "res_zero_rot": {"pred_RTs": "zero"},
        "res_float_class": {"pred_class_ids": "float"},
    }.items():
        d = _results_dict(good, change)
        (root / name).mkdir()
        with (root / name / "results_0000.pkl").open("wb") as f:
            pickle.dump(d, f, protocol=4)
    (root / "res_evil").mkdir()
    (root / "res_evil" / "results_0000.pkl").write_bytes(pickle.dumps(_Payload(pwned), protocol=2))
    (root / "res_ok").mkdir()
    with (root / "res_ok" / "results_0000.pkl").open("wb") as f:
        pickle.dump(_results_dict(good, {}), f, protocol=4)
    (root / "foreign").mkdir()
    (root / "foreign" / "thesis.tex").write_text("precious\n")
    (root / "a_file").write_text("x\n")
    # weights files damaged inside: a NaN weight, a config field this version does not know
    import torch

    ck = torch.load(tiny_weights, weights_only=True)
    first = next(iter(ck["model"]))
    torch.save(
        {**ck, "model": {**ck["model"], first: torch.full_like(ck["model"][first], float("nan"))}},
        root / "nan_weights.pt",
    )
    torch.save({**ck, "config": {**ck["config"], "bogus_field": 3}}, root / "unknown_field.pt")
    _camera_files(root, frame.parent)
    # depth arrays, bounded reads, images (data): each a real file damaged the way users damage them
    depth_mm = np.asarray(Image.open(depth)).astype(np.int64)  # the sensor's integer millimetres as an array
    np.save(root / "depth_mm.npy", depth_mm)
    np.save(root / "depth_1e30.npy", np.full((480, 640), 1e30, np.float32))
    _npy_with_shape(root / "depth_160gb.npy", (depth_mm / 1000).astype(np.float32), (200_000, 200_000))
    masks = np.moveaxis(np.asarray(good["masks"]), 2, 0)
    # a million references to one real mask: a 0.3 MB pickle that np.asarray would expand to 307 GB
    bomb = {**good, "masks": [[masks[0]] * 1000] * 1000}
    with (root / "masks_bomb.pkl").open("wb") as f:
        pickle.dump(bomb, f, protocol=4)
    for name, key, value in (("masks_class9.pkl", "class_ids", 9), ("masks_nan_score.pkl", "scores", np.nan)):
        bad = {k: np.array(v, copy=True) for k, v in good.items()}
        bad[key][1] = value
        with (root / name).open("wb") as f:
            pickle.dump(bad, f, protocol=4)
    (root / "bomb.png").write_bytes(_png_with_size(raw, 20_000, 20_000))
    # the output rule: a predict output holding the photo it is asked to read, another command's run, an empty
    # dataset root, a config whose top level is a list
    (root / "pred_out").mkdir()
    (root / "pred_out" / MARKER).write_text("written by monodiff9d predict\n")
    (root / "pred_out" / "photo_color.png").write_bytes(raw)
    (root / "depth_run" / "checkpoints").mkdir(parents=True)
    (root / "depth_run" / MARKER).write_text("written by monodiff9d train-depth\n")
    (root / "depth_run" / "depth_net.pt").write_bytes(b"weights a day of training made\n")
    (root / "depth_run" / "checkpoints" / "last.pt").write_bytes(b"and their checkpoint\n")
    (root / "empty_root" / "Real").mkdir(parents=True)
    (root / "empty_root" / "Real" / "test_list.txt").write_text("")  # a split of no frames: done at once
    (root / "list.yaml").write_text("- max_steps: 1\n- seed: 2\n")
    return Inputs(root, color, depth, mrcnn, tiny_weights, root / "res_ok", real275_dir, pwned)


def _load(path: Path) -> dict:
    from monodiff9d.io import load_pickle

    return dict(load_pickle(path))


def _npy_with_shape(path: Path, data: np.ndarray, shape: tuple[int, ...]) -> None:
    """A real array's .npy whose header claims ``shape`` (the data stays as it was: far fewer bytes)."""
    with path.open("wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": data.dtype.str, "fortran_order": False, "shape": shape})
        f.write(data.tobytes())


def _png_with_size(png: bytes, width: int, height: int) -> bytes:
    """A real PNG whose header (IHDR, with its CRC) claims ``width`` x ``height`` pixels: a decompression bomb."""
    import struct
    import zlib

    assert png[12:16] == b"IHDR"
    ihdr = b"IHDR" + struct.pack(">II", width, height) + png[24:29]
    return png[:12] + ihdr + struct.pack(">I", zlib.crc32(ihdr)) + png[33:]


def _results_dict(mrcnn: dict, change: dict) -> dict:
    """A results pickle of the official layout for the real frame: one prediction per detected mask."""
    n = len(mrcnn["class_ids"])
    RT = np.tile(np.eye(4), (n, 1, 1))
    RT[:, 2, 3] = 1.0
    d = {
        "image_id": "0000",
        "gt_class_ids": np.asarray(mrcnn["class_ids"], np.int64),
        "gt_RTs": RT.copy(),
        "gt_scales": np.full((n, 3), 0.1),
        "gt_handle_visibility": np.ones(n, np.int64),
        "pred_class_ids": np.asarray(mrcnn["class_ids"], np.int64),
        "pred_RTs": RT.copy(),
        "pred_scales": np.full((n, 3), 0.1),
        "pred_scores": np.ones(n),
    }
    if change.get("pred_scales") == "nan":
        d["pred_scales"][0, 1] = np.nan
    if change.get("pred_RTs") == "zero":
        d["pred_RTs"][0, :3, :3] = 0.0
    if change.get("pred_class_ids") == "float":
        d["pred_class_ids"] = d["pred_class_ids"].astype(np.float64) + 0.7
    return d


def _camera_files(root: Path, frame_dir: Path) -> None:
    """Intrinsics files as users get them wrong (a transposed or skewed K, a JSON ``true``, a negative fx, Latin-1
    bytes), and the REAL275 frame turned clockwise to portrait (colour, depth .npy, instance PNG + categories)."""
    import json

    from monodiff9d.data.codecs import read_depth, read_mask, read_meta
    from monodiff9d.geometry.camera import REAL275

    np.savetxt(root / "K_transposed.txt", REAL275.K.T)
    skewed = REAL275.K.copy()
    skewed[0, 1] = 0.5
    np.savetxt(root / "K_skew.txt", skewed)
    values = {"fx": 591.0125, "fy": 590.16775, "cx": 322.525, "cy": 244.11084}
    (root / "intr_true.json").write_text(json.dumps({**values, "fx": True}))
    (root / "intr_negative.json").write_text(json.dumps({**values, "fx": -591.0125}))
    (root / "intr_latin1.json").write_bytes(
        json.dumps({**values, "camera": "caméra"}, ensure_ascii=False).encode("latin-1")
    )
    turn = lambda a: np.ascontiguousarray(np.rot90(a, k=-1))  # noqa: E731 (clockwise)
    Image.open(frame_dir / "0004_color.png").transpose(Image.Transpose.ROTATE_270).save(root / "portrait.png")
    np.save(root / "portrait_depth.npy", turn(read_depth(frame_dir / "0004_depth.png")))
    imap = read_mask(frame_dir / "0004_mask.png")
    Image.fromarray(turn(imap)).save(root / "portrait_mask.png")
    cats = {str(k): int(c) for k, c, _ in read_meta(frame_dir / "0004_meta.txt") if np.any(imap == k)}
    (root / "portrait_cats.json").write_text(json.dumps(cats))


def _snapshot(*folders: Path) -> dict[str, bytes]:
    out = {}
    for folder in folders:
        for p in sorted(folder.rglob("*")):
            out[str(p)] = p.read_bytes() if p.is_file() else b"<dir>"
    return out


@dataclasses.dataclass(frozen=True)
class Case:
    id: str
    argv: Callable[[Inputs, Path], list]
    expect: Callable[[Inputs, Path], str]


def _s(text: str) -> Callable[[Inputs, Path], str]:
    return lambda i, w: text


def _predict(i: Inputs, w: Path, *extra, image=None, checkpoint=None) -> list:
    image = i.color if image is None else image
    ck = i.weights if checkpoint is None else checkpoint
    base = ["predict", image, "--camera", "real275", "--checkpoint", ck, "--depth-file", i.depth]
    if not any(str(e).startswith("--masks") for e in extra):
        base += ["--masks", i.mrcnn]
    if "--out" not in extra:
        base += ["--out", w / "out"]
    return [*base, *extra]


def _train(i: Inputs, w: Path, *sets, config=None) -> list:
    cfg = i.p("config.yaml") if config is None else config
    argv = ["train", "--config", cfg, "--set", f"out_dir={w / 'run'}", "--no-progress"]
    for s in sets:
        argv += ["--set", s]
    return argv


def _eval(i: Inputs, w: Path, *extra, checkpoint=None) -> list:
    ck = i.weights if checkpoint is None else checkpoint
    base = ["evaluate", "--data", i.real275, "--split", "real_test", "--checkpoint", ck, "--no-progress"]
    return [*base, *extra] if "--out" in extra else [*base, *extra, "--out", w / "out"]


CASES = [
    # --- predict: the image, the camera, the model, depth, masks, numbers, the output folder -------------------
    Case("predict-missing-image", lambda i, w: _predict(i, w, image=w / "nope.png"), lambda i, w: str(w / "nope.png")),
    Case("predict-truncated-png", lambda i, w: _predict(i, w, image=i.p("truncated.png")), _s("truncated.png")),
    Case("predict-zero-byte-png", lambda i, w: _predict(i, w, image=i.p("empty.png")), _s("empty.png")),
    Case("predict-text-as-png", lambda i, w: _predict(i, w, image=i.p("text.png")), _s("text.png")),
    Case("predict-missing-weights", lambda i, w: _predict(i, w, checkpoint=w / "m.pt"), lambda i, w: str(w / "m.pt")),
    Case("predict-garbage-weights", lambda i, w: _predict(i, w, checkpoint=i.p("garbage.pt")), _s("garbage.pt")),
    Case("predict-malicious-weights", lambda i, w: _predict(i, w, checkpoint=i.p("evil.pt")), _s("evil.pt")),
    Case("predict-steps-zero", lambda i, w: _predict(i, w, "--steps", "0"), _s("--steps")),
    Case("predict-hypotheses-neg", lambda i, w: _predict(i, w, "--hypotheses", "-1"), _s("--hypotheses")),
    Case("predict-steps-float", lambda i, w: _predict(i, w, "--steps", "2.5"), _s("--steps")),
    Case(
        "predict-bad-intrinsics",
        lambda i, w: ["predict", i.color, "--intrinsics", "1,2", "--out", w],
        _s("--intrinsics"),
    ),
    Case(
        "predict-nan-intrinsics",
        lambda i, w: [*_predict(i, w)[:2], "--intrinsics", "nan,1,1,1", *_predict(i, w)[4:]],
        _s("intrinsics"),
    ),
    Case(
        "predict-depth-wrong-shape",
        lambda i, w: [*_predict(i, w)[:6], "--depth-file", i.p("depth_small.npy"), *_predict(i, w)[8:]],
        _s("depth_small.npy"),
    ),
    Case(
        "predict-depth-8-bit",
        lambda i, w: [*_predict(i, w)[:6], "--depth-file", i.p("depth8.png"), *_predict(i, w)[8:]],
        _s("depth8.png"),
    ),
    Case(
        "predict-mask-wrong-size",
        lambda i, w: _predict(i, w, "--masks", i.p("mask_small.png")),
        _s("mask_small.png"),
    ),
    Case("predict-garbage-masks-pickle", lambda i, w: _predict(i, w, "--masks", i.p("garbage.pt")), _s("garbage.pt")),
    Case("predict-malicious-masks-pickle", lambda i, w: _predict(i, w, "--masks", i.p("evil.pt")), _s("evil.pt")),
    Case("predict-nan-min-score", lambda i, w: _predict(i, w, "--min-score", "nan"), _s("--min-score")),
    Case("predict-unknown-device", lambda i, w: _predict(i, w, "--device", "tpu"), _s("device")),
    Case("predict-out-is-a-file", lambda i, w: _predict(i, w, "--out", i.p("a_file")), _s("a_file")),
    Case("predict-out-not-empty", lambda i, w: _predict(i, w, "--out", i.p("foreign")), _s("--force")),
    Case(
        "predict-force-foreign-folder",
        lambda i, w: _predict(i, w, "--out", i.p("foreign"), "--force"),
        _s("not a folder monodiff9d wrote"),
    ),
    # --- evaluate ------------------------------------------------------------------------------------------------
    Case("evaluate-missing-root", lambda i, w: [*_eval(i, w)[:2], w / "none", *_eval(i, w)[3:]], _s("none")),
    Case("evaluate-bad-split", lambda i, w: [*_eval(i, w)[:4], "real_tset", *_eval(i, w)[5:]], _s("real_tset")),
    Case("evaluate-garbage-weights", lambda i, w: _eval(i, w, checkpoint=i.p("garbage.pt")), _s("garbage.pt")),
    Case("evaluate-malicious-weights", lambda i, w: _eval(i, w, checkpoint=i.p("evil.pt")), _s("evil.pt")),
    Case("evaluate-frames-zero", lambda i, w: _eval(i, w, "--frames", "0"), _s("--frames")),
    Case("evaluate-out-not-empty", lambda i, w: _eval(i, w, "--out", i.p("foreign")), _s("--force")),
    # --- evaluate-results: degenerate rows, unsafe pickles, the pattern, the report folder -----------------------
    Case("results-missing-dir", lambda i, w: ["evaluate-results", w / "none"], _s("none")),
    Case("results-nan-scale", lambda i, w: ["evaluate-results", i.p("res_nan")], _s("pred_scales")),
    Case("results-zero-rotation", lambda i, w: ["evaluate-results", i.p("res_zero_rot")], _s("pred_RTs")),
    Case("results-float-class", lambda i, w: ["evaluate-results", i.p("res_float_class")], _s("pred_class_ids")),
    Case("results-malicious", lambda i, w: ["evaluate-results", i.p("res_evil")], _s("results_0000.pkl")),
    Case(
        "results-absolute-pattern",
        lambda i, w: ["evaluate-results", i.results, "--pattern", "/etc/*.pkl"],
        _s("pattern"),
    ),
    Case("results-out-not-empty", lambda i, w: ["evaluate-results", i.results, "--out", i.p("foreign")], _s("--force")),
    Case("results-force-without-out", lambda i, w: ["evaluate-results", i.results, "--force"], _s("--force")),
    # --- convert-official ----------------------------------------------------------------------------------------
    Case(
        "convert-missing-input",
        lambda i, w: ["convert-official", w / "none.pth", w / "m.pt"],
        lambda i, w: str(w / "none.pth"),
    ),
    Case(
        "convert-garbage",
        lambda i, w: ["convert-official", i.p("garbage.pt"), w / "m.pt"],
        _s("garbage.pt"),
    ),
    Case(
        "convert-malicious",
        lambda i, w: ["convert-official", i.p("evil.pt"), w / "m.pt"],
        _s("evil.pt"),
    ),
    Case(
        "convert-out-exists",
        lambda i, w: ["convert-official", i.p("garbage.pt"), i.p("a_file")],
        _s("--force"),
    ),
    # --- export --------------------------------------------------------------------------------------------------
    Case(
        "export-missing-weights",
        lambda i, w: ["export", "--format", "onnx", "--checkpoint", w / "m.pt", "--only", "pose", "--out", w / "o"],
        lambda i, w: str(w / "m.pt"),
    ),
    Case(
        "export-garbage-weights",
        lambda i, w: ["export", "--format", "onnx", "--checkpoint", i.p("garbage.pt"), "--only", "pose", "--out", w],
        _s("garbage.pt"),
    ),
    Case(
        "export-malicious-weights",
        lambda i, w: ["export", "--format", "onnx", "--checkpoint", i.p("evil.pt"), "--only", "pose", "--out", w / "o"],
        _s("evil.pt"),
    ),
    Case(
        "export-truncated-check-image",
        lambda i, w: [
            "export",
            "--format",
            "onnx",
            "--only",
            "depth",
            "--check-image",
            i.p("truncated.png"),
            "--out",
            w,
        ],
        _s("truncated.png"),
    ),
    Case(
        "export-unknown-network",
        lambda i, w: ["export", "--format", "onnx", "--only", "pose,camera", "--out", w / "o"],
        _s("--only"),
    ),
    Case(
        "export-out-not-empty",
        lambda i, w: [
            "export",
            "--format",
            "onnx",
            "--checkpoint",
            i.weights,
            "--only",
            "pose",
            "--out",
            i.p("foreign"),
        ],
        _s("--force"),
    ),
    # --- train: the config file and its values -------------------------------------------------------------------
    Case("train-missing-config", lambda i, w: _train(i, w, config=w / "none.yaml"), _s("none.yaml")),
    Case("train-config-is-garbage", lambda i, w: _train(i, w, config=i.p("garbage.pt")), _s("garbage.pt")),
    Case("train-seed-string", lambda i, w: _train(i, w, "seed=x"), _s("seed: expected an integer")),
    Case("train-max-steps-float", lambda i, w: _train(i, w, "max_steps=2.7"), _s("max_steps")),
    Case("train-device-tpu", lambda i, w: _train(i, w, "device=tpu9"), _s("device")),
    Case("train-batch-sizes-float", lambda i, w: _train(i, w, "data.batch_sizes=[2.5]"), _s("data.batch_sizes")),
    Case("train-batch-sizes-string", lambda i, w: _train(i, w, "data.batch_sizes=abc"), _s("data.batch_sizes")),
    Case("train-set-into-scalar", lambda i, w: _train(i, w, "seed.b=1"), _s("seed")),
    Case("train-unknown-key", lambda i, w: _train(i, w, "optim.lr_maxx=1"), _s("lr_maxx")),
    Case("train-model-heads-float", lambda i, w: _train(i, w, "model.num_heads=2.5"), _s("model.num_heads")),
    Case("train-diffusion-steps-zero", lambda i, w: _train(i, w, "diffusion.sampling_steps=0"), _s("sampling_steps")),
    Case("train-set-without-equals", lambda i, w: [*_train(i, w), "--set", "seed"], _s("KEY=VALUE")),
    Case(
        "train-resume-missing",
        lambda i, w: [*_train(i, w), "--resume", w / "no.pt"],
        lambda i, w: str(w / "no.pt"),
    ),
    Case("train-resume-malicious", lambda i, w: [*_train(i, w), "--resume", i.p("evil.pt")], _s("evil.pt")),
    # --- synth, data check ---------------------------------------------------------------------------------------
    Case("synth-scenes-zero", lambda i, w: ["synth", "--out", w / "d", "--scenes", "0"], _s("scenes")),
    Case("synth-workers-zero", lambda i, w: ["synth", "--out", w / "d", "--workers", "0"], _s("workers")),
    Case(
        "synth-objects-reversed",
        lambda i, w: ["synth", "--out", w / "d", "--min-objects", "5", "--max-objects", "2"],
        _s("objects"),
    ),
    Case("synth-out-is-a-file", lambda i, w: ["synth", "--out", i.p("a_file"), "--scenes", "1"], _s("a_file")),
    Case("data-check-missing-root", lambda i, w: ["data", "check", w / "none"], _s("none")),
    Case("data-check-root-is-a-file", lambda i, w: ["data", "check", i.p("a_file")], _s("a_file")),
    Case(
        "data-check-max-frames-zero", lambda i, w: ["data", "check", i.real275, "--max-frames", "0"], _s("--max-frames")
    ),
    # --- depth precompute, train-depth, train-segmenter ----------------------------------------------------------
    Case(
        "depth-unknown-estimator",
        lambda i, w: ["depth", "precompute", i.real275, "--estimator", "dinov9"],
        _s("dinov9"),
    ),
    Case(
        "depth-missing-root",
        lambda i, w: ["depth", "precompute", w / "none", "--estimator", "simulated-lvm"],
        _s("none"),
    ),
    Case(
        "depth-bad-option",
        lambda i, w: ["depth", "precompute", i.real275, "--estimator", "simulated-lvm", "--option", "warp_terms=2.5"],
        _s("warp_terms"),
    ),
    Case(
        "depth-bad-shard",
        lambda i, w: ["depth", "precompute", i.real275, "--estimator", "sensor", "--shard", "3/2"],
        _s("--shard"),
    ),
    Case(
        "train_depth-seed-string",
        lambda i, w: [
            "train-depth",
            "--config",
            REPO / "configs/depth.yaml",
            "--set",
            "seed=x",
            "--set",
            f"out_dir={w}/r",
        ],
        _s("seed: expected an integer"),
    ),
    Case(
        "train_depth-net-string",
        lambda i, w: ["train-depth", "--config", REPO / "configs/depth.yaml", "--set", "net.min_depth=near"],
        _s("net.min_depth"),
    ),
    Case(
        "train_segmenter-missing-config",
        lambda i, w: ["train-segmenter", "--config", w / "seg.yaml"],
        _s("seg.yaml"),
    ),
    Case(
        "train_segmenter-float-steps",
        lambda i, w: ["train-segmenter", "--config", REPO / "configs/segmenter.yaml", "--set", "max_steps=2.5"],
        _s("max_steps"),
    ),
    # --- demo ----------------------------------------------------------------------------------------------------
    Case("demo-steps-zero", lambda i, w: ["demo", "--out", w / "d", "--steps", "0"], _s("--steps")),
    Case("demo-missing-image", lambda i, w: ["demo", "--out", w / "d", "--image", w / "n.png"], _s("n.png")),
    Case("demo-missing-config", lambda i, w: ["demo", "--out", w / "d", "--config", w / "c.yaml"], _s("c.yaml")),
    Case("demo-out-foreign", lambda i, w: ["demo", "--out", i.p("foreign")], _s("not a folder monodiff9d wrote")),
    # --- weights damaged inside (main) ---------------------------------------------------------------------------
    Case(
        "predict-nan-weights",
        lambda i, w: _predict(i, w, checkpoint=i.p("nan_weights.pt")),
        _s("nan_weights.pt: weight 'encoder"),
    ),
    Case(
        "predict-unknown-config-field",
        lambda i, w: _predict(i, w, checkpoint=i.p("unknown_field.pt")),
        _s("unknown_field.pt: its network config does not fit this version (ModelConfig: unknown field(s) ['bogus"),
    ),
    Case(
        "evaluate-nan-weights",
        lambda i, w: _eval(i, w, "--masks", "gt", checkpoint=i.p("nan_weights.pt")),
        _s("nan_weights.pt: weight"),
    ),
    # --- one device resolver, one KEY=VALUE parser (main) ----------------------------------------------------------
    Case("predict-device-meta", lambda i, w: _predict(i, w, "--device", "meta"), _s("--device: expected cpu, cuda")),
    Case("evaluate-device-meta", lambda i, w: _eval(i, w, "--device", "meta"), _s("--device: expected cpu, cuda")),
    Case(
        "depth-precompute-device-meta",
        lambda i, w: ["depth", "precompute", i.real275, "--estimator", "simulated-lvm", "--device", "meta"],
        _s("--device: expected cpu, cuda"),
    ),
    Case("train-device-meta", lambda i, w: _train(i, w, "device=meta"), _s("device: expected null")),
    Case("train-set-not-yaml", lambda i, w: _train(i, w, "seed=["), _s("the value is not valid YAML")),
    Case(
        "train_depth-set-python-tag",
        lambda i, w: [
            "train-depth",
            "--config",
            REPO / "configs/depth.yaml",
            "--set",
            "seed=!!python/object:os.system",
        ],
        _s("the value is not valid YAML"),
    ),
    Case(
        "predict-option-not-yaml",
        lambda i, w: _predict(i, w, "--segmenter-option", "checkpoint=["),
        _s("the value is not valid YAML"),
    ),
    # --- intrinsics and numbers (geometry) ---
    # One camera validator (geometry/camera.py) for --intrinsics, --intrinsics-file, --camera + --resize-intrinsics
    Case(
        "predict-intrinsics-file-transposed-K",
        lambda i, w: [*_predict(i, w)[:2], "--intrinsics-file", i.p("K_transposed.txt"), *_predict(i, w)[4:]],
        _s("K_transposed.txt: the last row must be [0, 0, 1], got [322.525, 244.11084, 1.0]"),
    ),
    Case(
        "predict-intrinsics-file-skew",
        lambda i, w: [*_predict(i, w)[:2], "--intrinsics-file", i.p("K_skew.txt"), *_predict(i, w)[4:]],
        _s("K_skew.txt: K[0, 1] = 0.5 is a skew, which the model does not support"),
    ),
    Case(
        "predict-intrinsics-file-json-true",
        lambda i, w: [*_predict(i, w)[:2], "--intrinsics-file", i.p("intr_true.json"), *_predict(i, w)[4:]],
        _s("intr_true.json: fx must be a number, got True"),
    ),
    Case(
        "predict-intrinsics-huge-focal",
        lambda i, w: [*_predict(i, w)[:2], "--intrinsics", "1e300,590,322,244", *_predict(i, w)[4:]],
        _s("--intrinsics: fx=1e+300 px is not a plausible focal length for a 640x480 image"),
    ),
    Case(
        "predict-intrinsics-far-principal-point",
        lambda i, w: [*_predict(i, w)[:2], "--intrinsics", "591,590,1e9,244", *_predict(i, w)[4:]],
        _s("--intrinsics: cx=1e+09 px puts the principal point far outside the 640x480 image"),
    ),
    Case(
        "predict-intrinsics-negative-focal",
        lambda i, w: [*_predict(i, w)[:2], "--intrinsics=-591,590,322,244", *_predict(i, w)[4:]],
        _s("argument --intrinsics: focal lengths must be positive, got fx=-591"),
    ),
    Case(
        "synth-intrinsics-huge-focal",
        lambda i, w: ["synth", "--out", w / "d", "--scenes", "1", "--intrinsics", "1e300,577.5,319.5,239.5,640,480"],
        _s("argument --intrinsics: fx=1e+300 px is not a plausible focal length"),
    ),
    # --resize-intrinsics of a landscape camera to a portrait (rotated) image: fx, fy would become 443 and 787 px
    Case(
        "predict-resize-intrinsics-rotated-image",
        lambda i, w: [
            *["predict", i.p("portrait.png"), "--camera", "real275", "--resize-intrinsics", "--checkpoint", i.weights],
            *["--depth-file", i.p("portrait_depth.npy"), "--masks", i.p("portrait_mask.png")],
            *["--categories", i.p("portrait_cats.json"), "--out", w / "out"],
        ],
        _s("--resize-intrinsics with --camera real275: the image is 480x640"),
    ),
    # argparse takes a value starting with '-' for an option
    Case(
        "predict-intrinsics-dash-value",
        lambda i, w: [*_predict(i, w)[:2], "--intrinsics", "-591,590,322,244", *_predict(i, w)[4:]],
        _s("write --intrinsics=VALUE; focal lengths must be positive anyway"),
    ),
    # an intrinsics file that is not UTF-8, or with a negative fx
    Case(
        "predict-intrinsics-file-not-utf8",
        lambda i, w: [*_predict(i, w)[:2], "--intrinsics-file", i.p("intr_latin1.json"), *_predict(i, w)[4:]],
        _s("intr_latin1.json: not UTF-8 text"),
    ),
    Case(
        "predict-intrinsics-file-negative-fx",
        lambda i, w: [*_predict(i, w)[:2], "--intrinsics-file", i.p("intr_negative.json"), *_predict(i, w)[4:]],
        _s("intr_negative.json: focal lengths must be positive"),
    ),
    # numbers of predict and evaluate: the pipeline's checks, the option named with its range
    Case(
        "predict-min-score-above-one",
        lambda i, w: _predict(i, w, "--min-score", "2"),
        _s("--min-score: expected a number in [0, 1]"),
    ),
    Case(
        "predict-seed-negative",
        lambda i, w: _predict(i, w, "--seed", "-1"),
        _s("--seed: expected an integer in [0, 2**64 - 1]"),
    ),
    Case(
        "predict-seed-2-64",
        lambda i, w: _predict(i, w, "--seed", str(2**64)),
        _s("--seed: expected an integer in [0, 2**64 - 1]"),
    ),
    Case(
        "predict-steps-beyond-timesteps",
        lambda i, w: _predict(i, w, "--steps", "1000000000"),
        _s("--steps: expected an integer in [1, 1000]"),
    ),
    Case(
        "predict-hypotheses-huge",
        lambda i, w: _predict(i, w, "--hypotheses", "200000"),
        _s("--hypotheses: expected an integer in [1, 256]"),
    ),
    Case(
        "evaluate-seed-negative",
        lambda i, w: _eval(i, w, "--seed", "-1"),
        _s("--seed: expected an integer in [0, 2**64 - 1]"),
    ),
    Case(
        "evaluate-steps-beyond-timesteps",
        lambda i, w: _eval(i, w, "--steps", "1000000000"),
        _s("--steps: expected an integer in [1, 1000]"),
    ),
    Case(
        "evaluate-hypotheses-huge",
        lambda i, w: _eval(i, w, "--hypotheses", "200000"),
        _s("--hypotheses: expected an integer in [1, 256]"),
    ),
    # --- depth arrays, bounded reads, images (data) ---
    Case(
        "predict-depth-integer-millimetres",
        lambda i, w: [*_predict(i, w)[:6], "--depth-file", i.p("depth_mm.npy"), *_predict(i, w)[8:]],
        _s("depth_mm.npy: integer depth (int64)"),
    ),
    Case(
        "predict-depth-1e30",
        lambda i, w: [*_predict(i, w)[:6], "--depth-file", i.p("depth_1e30.npy"), *_predict(i, w)[8:]],
        _s("depth_1e30.npy: depths up to 1e+30 m"),
    ),
    Case(
        "predict-depth-npy-claims-160gb",
        lambda i, w: [*_predict(i, w)[:6], "--depth-file", i.p("depth_160gb.npy"), *_predict(i, w)[8:]],
        _s("depth_160gb.npy: not a readable .npy (the header promises a float32 array of shape (200000, 200000)"),
    ),
    Case(
        "predict-masks-pickle-bomb",
        lambda i, w: _predict(i, w, "--masks", i.p("masks_bomb.pkl")),
        _s("masks_bomb.pkl: refusing a pickle whose shared references expand"),
    ),
    Case(
        "predict-image-decompression-bomb",
        lambda i, w: _predict(i, w, image=i.p("bomb.png")),
        _s("bomb.png: 400000000 pixels, more than the 89478485"),
    ),
    Case(
        "predict-depth-png-as-image",
        lambda i, w: _predict(i, w, image=i.depth),
        lambda i, w: f"{i.depth}: a 16-bit single-channel image (mode 'I;16'): a depth map?",
    ),
    Case(
        "demo-depth-png-as-image",
        lambda i, w: ["demo", "--out", w / "d", "--image", i.depth],
        lambda i, w: f"--image {i.depth}: a 16-bit single-channel image",
    ),
    Case(
        "predict-masks-class-9",
        lambda i, w: _predict(i, w, "--masks", i.p("masks_class9.pkl")),
        _s("masks_class9.pkl: 'class_ids' row 1 holds 9"),
    ),
    Case(
        "predict-masks-nan-score",
        lambda i, w: _predict(i, w, "--masks", i.p("masks_nan_score.pkl")),
        _s("masks_nan_score.pkl: 'scores' row 1 holds nan"),
    ),
    # --- output rule, claims (outputs) ---
    Case(  # --force never deletes an input: the photo this run reads lies in the folder to replace
        "predict-force-out-holds-the-image",
        lambda i, w: _predict(i, w, "--out", i.p("pred_out"), "--force", image=i.p("pred_out/photo_color.png")),
        _s("photo_color.png, an input of this run"),
    ),
    Case(  # --force never deletes another command's output
        "predict-force-over-a-train_depth-run",
        lambda i, w: _predict(i, w, "--out", i.p("depth_run"), "--force"),
        _s("holds the output of monodiff9d train-depth"),
    ),
    Case(  # file options follow the rule: a file monodiff9d did not write is never overwritten
        "depth-summary-over-a-foreign-file",
        lambda i, w: ["depth", "precompute", i.p("empty_root"), "--estimator", "sensor", "--summary", i.p("a_file")],
        _s("--summary"),
    ),
    Case(
        "convert-force-over-a-foreign-file",
        lambda i, w: ["convert-official", i.p("garbage.pt"), i.p("a_file"), "--force"],
        _s("monodiff9d did not write it"),
    ),
    Case("predict-out-name-too-long", lambda i, w: _predict(i, w, "--out", w / ("n" * 300)), _s("--out")),
    Case(  # validated before the output is claimed: no run folder is left behind
        "train_depth-missing-data-root",
        lambda i, w: [
            *("train-depth", "--config", REPO / "configs/depth.yaml", "--no-progress"),
            *("--set", f"data_root={w / 'none'}", "--set", f"out_dir={w / 'r'}"),
        ],
        _s("none"),
    ),
    Case("train-missing-data-root", lambda i, w: _train(i, w, f"data.synthetic_root={w / 'none'}"), _s("none")),
    Case(
        "demo-workers-zero",
        lambda i, w: ["demo", "--out", w / "d", "--workers", "0", "--train-scenes", "1", "--val-scenes", "1"],
        _s("--workers"),
    ),
    Case(
        "demo-config-is-a-list",
        lambda i, w: [
            "demo",
            "--out",
            w / "d",
            "--config",
            i.p("list.yaml"),
            "--train-scenes",
            "1",
            "--val-scenes",
            "1",
        ],
        _s("list.yaml"),
    ),
    Case(  # the commands that continue their own output never write into another command's
        "synth-out-a-train_depth-run",
        lambda i, w: ["synth", "--out", i.p("depth_run"), "--scenes", "1", "--frames", "1"],
        _s("train-depth"),
    ),
    Case(
        "demo-out-a-train_depth-run",
        lambda i, w: ["demo", "--out", i.p("depth_run"), "--train-scenes", "1", "--val-scenes", "1", "--steps", "1"],
        _s("train-depth"),
    ),
    Case("env-missing-root", lambda i, w: ["env", "--root", w / "none"], _s("--root")),
    Case("env-root-is-a-file", lambda i, w: ["env", "--root", i.p("a_file")], _s("--root")),
]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, inputs: Inputs, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # anything written to a relative default path would show in the snapshot
    work = tmp_path / "work"
    work.mkdir()
    argv = [str(a) for a in case.argv(inputs, work)]
    before = _snapshot(tmp_path, inputs.root)
    usage = False
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's usage errors: the usage, then one error line
        code, usage = e.code, True
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, f"exit {code}, stderr:\n{err}"
    assert "Traceback" not in err
    assert len(lines) == 1 or (usage and lines[0].startswith("usage:")), f"not one line:\n{err}"
    assert lines[-1].startswith("monodiff9d ") and "error:" in lines[-1], err
    assert case.expect(inputs, work) in lines[-1], err
    assert _snapshot(tmp_path, inputs.root) == before, "files were written, changed or left behind"
    assert not inputs.pwned.exists(), "a malicious pickle ran code"


def test_the_matrix_covers_every_command():
    from monodiff9d.cli.main import SUBCOMMANDS

    covered = {c.id.split("-")[0] for c in CASES}
    aliases = {"results": "evaluate_results", "convert": "convert_official"}
    covered = {aliases.get(c, c) for c in covered}
    assert set(SUBCOMMANDS) <= covered


def test_an_interrupted_predict_keeps_the_old_output(inputs, tmp_path, capsys, monkeypatch):
    """Ctrl-C in the middle of ``predict --force`` (here: while it draws, after the JSON is written) leaves the
    earlier output exactly as it was, and no staging folder beside it."""
    import monodiff9d.drawing

    out = tmp_path / "out"
    argv = [str(a) for a in _predict(inputs, tmp_path, "--out", out)]
    assert main(argv) == 0
    assert (out / "0004_color.json").is_file()
    before = _snapshot(tmp_path)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(monodiff9d.drawing, "save_png", interrupted)
    capsys.readouterr()
    assert main([*argv, "--force", "--seed", "1"]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert _snapshot(tmp_path) == before
