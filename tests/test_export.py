"""ONNX export (monodiff9d.export, ``monodiff9d export``): each graph run by onnxruntime against the PyTorch code
users run (the pipeline's sampler, the depth estimator with the documented post-processing, the segmenter), on the
real REAL275 frame where it matters, and the refusals (a failed parity check or a bad file writes nothing)."""

from __future__ import annotations

import json
import math

import numpy as np
import onnxruntime as ort
import pytest
import torch
import torch.nn.functional as F

from monodiff9d import export as ex
from monodiff9d.data.codecs import read_color
from monodiff9d.geometry.camera import REAL275
from monodiff9d.perception.depth.trained import (
    DepthNet,
    DepthNetConfig,
    SyntheticTrainedDepth,
    focal_in_net_pixels,
    save_depth_weights,
)
from tiny_models import TINY_DEPTH_NET

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


@pytest.fixture(scope="module")
def real_rgb(real275_dir):
    return read_color(real275_dir / "Real/test/scene_4/0004_color.png")


@pytest.fixture
def tiny_depth(tmp_path):
    torch.manual_seed(0)
    cfg = DepthNetConfig(**TINY_DEPTH_NET)
    return save_depth_weights(tmp_path / "depth_net.pt", DepthNet(cfg).eval(), {"seed": 0})


def test_the_pose_graph_is_the_pipelines_sampler_for_any_batch_and_k(tiny_weights, tmp_path):
    from monodiff9d.diffusion.sampling import sample_poses
    from monodiff9d.pipeline import MonoDiff9DPipeline

    result = ex.export_pose(tiny_weights, tmp_path)  # checked at B = 2, K = 1
    assert result.model == tmp_path / "pose_sampler.onnx" and result.max_abs_error["hypotheses"] <= ex.POSE_TOLERANCE
    pipe = MonoDiff9DPipeline.from_pretrained(tiny_weights, device="cpu")
    S = pipe.model.config.crop_size
    g = torch.Generator().manual_seed(5)
    B, K = 3, 4  # other sizes than the export's
    rgb = torch.randn((B, 3, S, S), generator=g)
    points = torch.randn((B, 700, 3), generator=g) * 0.04 + torch.tensor([0.1, -0.05, 0.9])
    noise = torch.randn((B, K, 15), generator=g)
    (out,) = _session(result.model).run(None, {"rgb": rgb.numpy(), "points": points.numpy(), "noise": noise.numpy()})
    with torch.no_grad():
        cond = pipe.model.encode(rgb, points)
        ref = sample_poses(pipe.model, cond, None, pipe.diffusion, noise=noise, num_hypotheses=K)
    want = ref.hypotheses.clone()
    want[..., 3:6] += ref.centroid[:, None]
    assert out.shape == (B, K, 15)
    np.testing.assert_allclose(out, want.numpy(), atol=ex.POSE_TOLERANCE, rtol=0)
    assert np.abs(out[..., 3:6] - want[..., 3:6].numpy()).max() < 1e-5 and np.abs(out).max() > 0.1
    meta = json.loads(result.meta.read_text())
    assert meta["source"]["sha256"] == ex._sha256(tiny_weights) and meta["source"]["provenance"] == {"steps": 0}
    assert meta["sampler"]["timesteps"] == [int(t) for t in pipe._scheduler(pipe.diffusion.sampling_steps).timesteps]
    assert meta["sampler"]["prediction_type"] == "sample"  # the x0 preset of the fixture
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pose_sampler.json", "pose_sampler.onnx"]


def test_the_depth_graph_with_the_documented_post_processing_is_the_estimator(real_rgb, tmp_path):
    from monodiff9d.release import release_weight

    weights = release_weight("depth")
    result = ex.export_depth(weights, tmp_path, check_image=real_rgb)
    est = SyntheticTrainedDepth(weights)
    x = torch.stack([est.preprocess(real_rgb), est.preprocess(real_rgb[:, ::-1].copy())])  # a batch of two
    (out,) = _session(result.model).run(None, {"image": x.numpy()})
    meta = json.loads(result.meta.read_text())
    post = meta["postprocessing"]
    H, W = real_rgb.shape[:2]
    # what the JSON tells a non-Python caller to do: bilinear to the image, times f / focal_px
    f = math.sqrt(REAL275.fx * (x.shape[3] / W) * REAL275.fy * (x.shape[2] / H))
    assert math.isclose(f, focal_in_net_pixels(REAL275, (H, W), est.config.input_size))
    depth = F.interpolate(torch.from_numpy(out[:1]), size=(H, W), mode="bilinear", align_corners=False)[0, 0]
    depth = depth.numpy() * f / post["focal_px"]
    want = est(real_rgb, REAL275)
    np.testing.assert_allclose(depth, want, atol=1e-4, rtol=0)
    assert 0.3 < float(np.median(want)) < 3.0  # a real estimate of the real frame, not a constant
    assert meta["parity"]["max_abs_error"]["depth"] <= ex.DEPTH_TOLERANCE and meta["check_input"] == "the given image"


def test_the_segmenter_graph_finds_the_segmenters_objects_in_the_real_frame(real_rgb, tmp_path):
    from monodiff9d.perception.segment.trained import SyntheticTrainedSegmenter, image_tensor
    from monodiff9d.release import release_weight

    weights = release_weight("segmenter")
    result = ex.export_segmenter(weights, tmp_path, check_image=real_rgb)
    seg = SyntheticTrainedSegmenter(weights, device="cpu")
    want = seg(real_rgb)
    assert want, "the release segmenter finds objects in the real frame"
    session = _session(result.model)
    _boxes, labels, scores, masks = session.run(None, {"image": image_tensor(real_rgb).numpy()})
    meta = json.loads(result.meta.read_text())
    keep = [(masks[i, 0] > meta["postprocessing"]["mask_threshold"]) for i in range(len(scores))]
    got = [(int(labels[i]), float(scores[i]), keep[i]) for i in np.argsort(-scores, kind="stable") if keep[i].any()]
    assert [c for c, _, _ in got] == [w.category for w in want]
    np.testing.assert_allclose([s for _, s, _ in got], [w.score for w in want], atol=1e-4)
    for (_, _, m), w in zip(got, want, strict=True):
        assert (m != w.mask).sum() <= 0.001 * m.size  # pixels on the threshold may flip
    # any image size: a smaller picture runs too
    small = real_rgb[::2, ::2].copy()
    out = session.run(None, {"image": image_tensor(small).numpy()})
    assert out[3].shape[2:] == small.shape[:2]


def test_a_failed_parity_check_writes_nothing(tiny_depth, tmp_path, monkeypatch):
    monkeypatch.setattr(ex, "DEPTH_TOLERANCE", -1.0)  # no graph can meet it
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="beyond the tolerance"):
        ex.export_depth(tiny_depth, out)
    assert list(out.iterdir()) == []
    monkeypatch.undo()
    ex.export_depth(tiny_depth, out)
    assert sorted(p.name for p in out.iterdir()) == ["depth_net.json", "depth_net.onnx"]


def test_what_is_not_the_network_is_refused_naming_the_file(tiny_weights, tiny_depth, tmp_path):
    with pytest.raises(ValueError, match=r"depth_net\.pt"):
        ex.export_pose(tiny_depth, tmp_path / "a")  # a depth network is not a pose model
    with pytest.raises(ValueError, match=r"model\.pt"):
        ex.export_depth(tiny_weights, tmp_path / "b")
    bad = tmp_path / "trunc.pt"
    bad.write_bytes(tiny_weights.read_bytes()[:1000])
    with pytest.raises(ValueError, match=r"trunc\.pt"):
        ex.export_segmenter(bad, tmp_path / "c")
    assert not any(p.suffix == ".onnx" for p in tmp_path.rglob("*"))


def test_the_command_writes_the_models_and_refuses_bad_input(tiny_weights, tiny_depth, tmp_path, capsys):
    from monodiff9d.cli.main import main

    out = tmp_path / "onnx"
    argv = ["export", "--format", "onnx", "--only", "depth,pose", "--checkpoint", str(tiny_weights)]
    argv += ["--depth-checkpoint", str(tiny_depth), "--out", str(out)]
    assert main(argv) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [".monodiff9d-output", "depth_net.json", "depth_net.onnx", "pose_sampler.json", "pose_sampler.onnx"]
    )
    assert "max |onnxruntime - torch|" in capsys.readouterr().err
    assert main(argv) == 2 and "--force" in capsys.readouterr().err  # an earlier export is not replaced silently
    truncated = tmp_path / "photo.png"
    truncated.write_bytes(b"\x89PNG\r\n\x1a\n\0\0")
    for extra, words in (
        (["--only", "pose,nope"], "--only"),
        (["--check-image", str(truncated)], "photo.png"),
        (["--depth-checkpoint", str(tmp_path / "missing.pt")], "missing.pt"),
        (["--steps", "0"], "--steps"),
    ):
        assert main([*argv[:-2], *extra, "--out", str(tmp_path / "other")]) == 2
        assert words in capsys.readouterr().err
        assert not (tmp_path / "other").exists()
