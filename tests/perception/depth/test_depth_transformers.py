"""The transformers depth estimators on tiny random models of the real architectures, saved the way the hub
repositories are (config.json + model.safetensors + preprocessor_config.json) and loaded by the real code."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

transformers = pytest.importorskip("transformers")

from monodiff9d import perception  # noqa: E402
from monodiff9d.geometry.camera import Intrinsics  # noqa: E402
from monodiff9d.perception.adapters import EstimatorDepth  # noqa: E402
from monodiff9d.perception.depth.transformers import DepthAnythingMetricEstimator, Dinov2DptEstimator, ZoeDepthEstimator  # noqa: E402

H, W = 45, 61  # odd, non-square: padding and resizing are not symmetric
DINOV2_MEAN, DINOV2_STD = (123.675, 116.28, 103.53), (58.395, 57.12, 57.375)


def _image(seed: int, h: int = H, w: int = W) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # smooth structure plus noise, so resizing is not a no-op on white noise alone
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([128 + 100 * np.sin(xx / 7 + c) * np.cos(yy / 5 - c) for c in range(3)], axis=-1)
    return np.clip(base + rng.normal(0, 20, (h, w, 3)), 0, 255).astype(np.uint8)


def _intrinsics(h: int = H, w: int = W) -> Intrinsics:
    return Intrinsics(50.0, 50.0, w / 2, h / 2, w, h)


def _jitter(model: torch.nn.Module, seed: int, scale: float) -> torch.nn.Module:
    """Random init leaves some heads at constant outputs; perturb every weight so the depth varies per pixel."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * (scale if p.ndim > 1 else scale / 4))
    return model


def _dinov2(**kw):
    # hidden 384 = the ViT-S width the size check expects; 4 thin layers keep it tiny
    return transformers.Dinov2Config(
        hidden_size=384,
        num_hidden_layers=4,
        num_attention_heads=6,
        intermediate_size=64,
        image_size=56,
        patch_size=14,
        out_indices=[1, 2, 3, 4],
        reshape_hidden_states=False,
        **kw,
    )


def _save(model, processor, folder: Path) -> Path:
    model.save_pretrained(folder)
    if processor is not None:
        processor.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("depth_models")
    torch.manual_seed(0)
    # as facebook/dpt-dinov2-*-nyu: DINOv2 backbone without final layernorm, DPT neck, no fusion-residual bias
    dpt = transformers.DPTForDepthEstimation(
        transformers.DPTConfig(
            backbone_config=_dinov2(apply_layernorm=False),
            neck_hidden_sizes=[8, 16, 32, 32],
            fusion_hidden_size=16,
            use_bias_in_fusion_residual=False,
        )
    )
    dpt_proc = transformers.DPTImageProcessor(
        do_resize=False, do_rescale=False, do_pad=True, size_divisor=14, image_mean=DINOV2_MEAN, image_std=DINOV2_STD
    )
    # as depth-anything/Depth-Anything-V2-Metric-Indoor-*-hf (input 70 instead of 518 to stay small)
    da = transformers.DepthAnythingForDepthEstimation(
        transformers.DepthAnythingConfig(
            backbone_config=_dinov2(),
            reassemble_hidden_size=384,
            neck_hidden_sizes=[8, 16, 32, 32],
            fusion_hidden_size=16,
            head_hidden_size=8,
            depth_estimation_type="metric",
            max_depth=20,
        )
    )
    da_proc = transformers.DPTImageProcessor(
        do_resize=True,
        size={"height": 70, "width": 70},
        keep_aspect_ratio=True,
        ensure_multiple_of=14,
        resample=3,
        image_mean=[0.485, 0.456, 0.406],
        image_std=[0.229, 0.224, 0.225],
    )
    # as Intel/zoedepth-nyu: BEiT backbone, one "nyu" bin configuration (input 64x96 instead of 384x512)
    zoe = transformers.ZoeDepthForDepthEstimation(
        transformers.ZoeDepthConfig(
            backbone_config=transformers.BeitConfig(
                image_size=64,
                patch_size=16,
                hidden_size=32,
                num_hidden_layers=4,
                num_attention_heads=2,
                intermediate_size=64,
                use_relative_position_bias=True,
                reshape_hidden_states=False,
                out_features=["stage1", "stage2", "stage3", "stage4"],
            ),
            neck_hidden_sizes=[8, 16, 32, 32],
            fusion_hidden_size=16,
            bottleneck_features=16,
            bin_embedding_dim=16,
            num_relative_features=8,
            num_attractors=[4, 4, 2, 1],
            bin_configurations=[{"name": "nyu", "n_bins": 8, "min_depth": 0.001, "max_depth": 10.0}],
            num_patch_transformer_layers=1,
            patch_transformer_hidden_size=16,
            patch_transformer_intermediate_size=32,
            patch_transformer_num_attention_heads=2,
        )
    )
    zoe_proc = transformers.ZoeDepthImageProcessor(
        size={"height": 64, "width": 96}, ensure_multiple_of=32, keep_aspect_ratio=True, resample=2, do_pad=True
    )
    return {
        "dpt": _save(_jitter(dpt, 1, 0.05), dpt_proc, root / "dpt-dinov2-small-nyu"),
        "da": _save(_jitter(da, 2, 0.1), da_proc, root / "Depth-Anything-V2-Metric-Indoor-Small-hf"),
        "zoe": _save(_jitter(zoe, 3, 0.1), zoe_proc, root / "zoedepth-nyu"),
    }


@pytest.fixture(scope="module")
def dpt_est(folders) -> Dinov2DptEstimator:
    return Dinov2DptEstimator("small", model=folders["dpt"], batch_size=2)


def _variant(src: Path, dst: Path, edit_config=None, edit_pre=None) -> Path:
    shutil.copytree(src, dst)
    for name, edit in (("config.json", edit_config), ("preprocessor_config.json", edit_pre)):
        if edit is not None:
            data = json.loads((dst / name).read_text())
            edit(data)
            (dst / name).write_text(json.dumps(data))
    return dst


def _check_depth(d: np.ndarray, shape=(H, W)) -> None:
    assert d.shape == shape and d.dtype == np.float32
    assert np.isfinite(d).all() and (d >= 0).all() and d.std() > 0


# ---------------------------------------------------------------------------------------------------------------


def test_dinov2_dpt_output_and_metadata(dpt_est, folders):
    img = _image(0)
    d = dpt_est(img, _intrinsics())
    _check_depth(d)
    assert isinstance(dpt_est, perception.DepthEstimator)
    assert dpt_est.name == "dinov2-dpt-small-nyu"
    md = dpt_est.metadata
    assert md["size"] == "small" and md["hidden_size"] == 384 and md["patch_size"] == 14
    assert md["model_path"] == str(folders["dpt"]) and md["weights"].endswith("model.safetensors")
    assert md["dtype"] == "float32" and md["device"] == "cpu" and md["units"] == "metres"
    assert "padded to a multiple of 14" in md["input_size"]
    assert md["preprocessing"]["image_mean"] == DINOV2_MEAN and md["preprocessing"]["size_divisor"] == 14
    np.testing.assert_array_equal(d, dpt_est(img, _intrinsics()))  # deterministic


def test_dinov2_dpt_matches_the_library_processor_and_a_direct_forward(dpt_est, folders):
    """Known values: the pixel values equal transformers' DPTImageProcessor's, and the depth equals the model run
    on them, resized to the padded input (bilinear) and cropped to the image."""
    img = _image(1)
    lib = transformers.DPTImageProcessor.from_pretrained(folders["dpt"])(img, return_tensors="pt").pixel_values
    ours, _, _ = dpt_est.preprocess([img])
    assert ours.shape == lib.shape == (1, 3, 56, 70)
    torch.testing.assert_close(ours, lib, rtol=0, atol=1e-5)
    with torch.no_grad():
        pred = dpt_est.model(pixel_values=lib).predicted_depth
    full = F.interpolate(pred[:, None], size=(56, 70), mode="bilinear", align_corners=False)[0, 0]
    top, left = (56 - H) // 2, (70 - W) // 2
    np.testing.assert_allclose(dpt_est(img), full[top : top + H, left : left + W].numpy(), rtol=1e-5, atol=1e-5)


def test_dinov2_dpt_preprocessor_variants(dpt_est, folders, tmp_path):
    """The conversion script's ``size_divisibility`` key and a folder without preprocessor_config.json (the
    published defaults) give the same depth."""
    img = _image(2)
    ref = dpt_est(img)

    def legacy(p):
        p["size_divisibility"] = p.pop("size_divisor")

    a = Dinov2DptEstimator("small", model=_variant(folders["dpt"], tmp_path / "legacy", edit_pre=legacy))
    np.testing.assert_array_equal(a(img), ref)
    bare = _variant(folders["dpt"], tmp_path / "bare")
    (bare / "preprocessor_config.json").unlink()
    b = Dinov2DptEstimator("small", model=bare)
    assert b.metadata["preprocessor_config"] is None
    np.testing.assert_array_equal(b(img), ref)


def test_batching_equals_one_by_one(dpt_est, folders):
    imgs = [_image(10), _image(11), _image(12, 32, 40), _image(13)]  # three of one size, one other
    batched = dpt_est.estimate_batch(imgs, _intrinsics())
    one = Dinov2DptEstimator("small", model=folders["dpt"], batch_size=1)
    assert len(batched) == 4 and batched[2].shape == (32, 40)
    for b, im in zip(batched, imgs, strict=True):
        np.testing.assert_allclose(b, one(im), rtol=1e-5, atol=1e-5)
    assert dpt_est.estimate_batch([]) == []
    with pytest.raises(ValueError, match="got 2 images but 1 intrinsics"):
        dpt_est.estimate_batch(imgs[:2], [_intrinsics()])
    with pytest.raises(ValueError, match=r"dinov2-dpt-small-nyu: image 0: expected an \(H, W, 3\) uint8 RGB array"):
        dpt_est(_image(0).astype(np.float32), _intrinsics())


def test_flip_average(dpt_est, folders):
    img = _image(3, 42, 56)  # multiples of 14: no padding, so mirroring the input mirrors the network input
    f = Dinov2DptEstimator("small", model=folders["dpt"], flip_average=True)
    mirrored = dpt_est(np.ascontiguousarray(img[:, ::-1]))[:, ::-1]
    np.testing.assert_allclose(f(img), (dpt_est(img) + mirrored) / 2, rtol=1e-5, atol=1e-5)
    assert not np.allclose(f(img), dpt_est(img), rtol=1e-3)
    assert f.metadata["flip_average"] is True


def test_dtypes_and_devices(dpt_est, folders):
    img = _image(4)
    bf = Dinov2DptEstimator("small", model=folders["dpt"], dtype="bfloat16")
    assert bf.metadata["dtype"] == "bfloat16" and next(bf.model.parameters()).dtype == torch.bfloat16
    d = bf(img)
    _check_depth(d)
    assert np.median(np.abs(d - dpt_est(img)) / dpt_est(img).mean()) < 0.1
    with pytest.raises(ValueError, match=r"dtype='float16' needs a CUDA device.*'bfloat16' or 'float32'"):
        Dinov2DptEstimator("small", model=folders["dpt"], dtype="float16")
    with pytest.raises(ValueError, match=r"dtype='float64'; expected one of float32, bfloat16, float16"):
        Dinov2DptEstimator("small", model=folders["dpt"], dtype="float64")
    with pytest.raises(ValueError, match="batch_size should be an integer >= 1"):
        Dinov2DptEstimator("small", model=folders["dpt"], batch_size=0)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match=r"dinov2-dpt: device: 'cuda' requested, but this machine has no CUDA"):
            Dinov2DptEstimator("small", model=folders["dpt"], device="cuda")


def test_non_finite_output_is_rejected(folders):
    est = Dinov2DptEstimator("small", model=folders["dpt"])
    with torch.no_grad():
        est.model.head.head[-2].bias.fill_(float("nan"))
    with pytest.raises(RuntimeError, match="dinov2-dpt-small-nyu: the network produced non-finite depth"):
        est(_image(0))


def test_size_is_explicit_and_checked(folders):
    with pytest.raises(ValueError, match=r"size must be chosen explicitly: one of small, base, large, giant"):
        Dinov2DptEstimator(model=folders["dpt"])
    with pytest.raises(ValueError, match=r"size='huge'; expected one of small, base, large, giant"):
        Dinov2DptEstimator("huge", model=folders["dpt"])
    with pytest.raises(
        ValueError, match=r"size='large' expects a DINOv2 hidden size of 1024, but .*config.json has hidden_size 384"
    ):
        Dinov2DptEstimator("large", model=folders["dpt"])
    with pytest.raises(ValueError, match=r"size='base' expects a DINOv2 hidden size of 768.*pass size='small'"):
        DepthAnythingMetricEstimator("base", model=folders["da"])


def test_missing_and_bad_folders(folders, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"model folder '.*nowhere' does not exist"):
        Dinov2DptEstimator("small", model=tmp_path / "nowhere")
    (tmp_path / "file.bin").write_bytes(b"x")
    with pytest.raises(FileNotFoundError, match=r"is a file; expected a folder with config\.json"):
        Dinov2DptEstimator("small", model=tmp_path / "file.bin")
    no_config = _variant(folders["dpt"], tmp_path / "no_config")
    (no_config / "config.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"no_config/config.json is missing"):
        Dinov2DptEstimator("small", model=no_config)
    no_weights = _variant(folders["dpt"], tmp_path / "no_weights")
    (no_weights / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match=r"no weights in .*no_weights; expected model.safetensors"):
        Dinov2DptEstimator("small", model=no_weights)
    bad_json = _variant(folders["dpt"], tmp_path / "bad_json")
    (bad_json / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"could not read .*bad_json/config.json as JSON"):
        Dinov2DptEstimator("small", model=bad_json)


def test_corrupt_or_incomplete_weights(folders, tmp_path):
    truncated = _variant(folders["dpt"], tmp_path / "truncated")
    blob = (truncated / "model.safetensors").read_bytes()
    (truncated / "model.safetensors").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(RuntimeError, match=r"dinov2-dpt: could not load the weights .*truncated/model.safetensors"):
        Dinov2DptEstimator("small", model=truncated)
    from safetensors.torch import load_file, save_file

    partial = _variant(folders["dpt"], tmp_path / "partial")
    tensors = {k: v for k, v in load_file(partial / "model.safetensors").items() if not k.startswith("head.")}
    save_file(tensors, partial / "model.safetensors", metadata={"format": "pt"})
    with pytest.raises(RuntimeError, match=r"lacks \d+ of the DPTForDepthEstimation weights .*head\."):
        Dinov2DptEstimator("small", model=partial)


def test_wrong_architecture(folders, tmp_path):
    with pytest.raises(ValueError, match=r"is a 'zoedepth' model; expected a DPT depth model with a DINOv2 backbone.*"
                       r"for the 'zoedepth' backend"):  # fmt: skip
        Dinov2DptEstimator("small", model=folders["zoe"])
    with pytest.raises(ValueError, match=r"is a 'depth_anything' model.*for the 'depth-anything-metric' backend"):
        Dinov2DptEstimator("small", model=folders["da"])
    with pytest.raises(ValueError, match=r"is a 'dpt' model; expected a ZoeDepth model.*'dinov2-dpt' backend"):
        ZoeDepthEstimator(model=folders["dpt"])

    def relative(c):
        c["depth_estimation_type"] = "relative"

    rel = _variant(folders["da"], tmp_path / "relative", edit_config=relative)
    with pytest.raises(ValueError, match=r"is a 'relative' Depth Anything .*expected depth_estimation_type 'metric'"):
        DepthAnythingMetricEstimator("small", model=rel)

    def zoe_processor(p):
        p["image_processor_type"] = "ZoeDepthImageProcessor"

    wrong_pre = _variant(folders["dpt"], tmp_path / "wrong_pre", edit_pre=zoe_processor)
    with pytest.raises(ValueError, match=r"preprocessor_config.json is for a ZoeDepthImageProcessor; expected a DPT"):
        Dinov2DptEstimator("small", model=wrong_pre)


def _fake_cache(cache: Path, repo_id: str, src: Path, commit: str = "0123456789abcdef0123456789abcdef01234567") -> Path:
    """The hub cache layout: blobs/<hash> files, snapshots/<commit>/<name> links to them, refs/main = commit."""
    repo = cache / ("models--" + repo_id.replace("/", "--"))
    (repo / "blobs").mkdir(parents=True)
    (repo / "refs").mkdir()
    snap = repo / "snapshots" / commit
    snap.mkdir(parents=True)
    for i, f in enumerate(sorted(src.iterdir())):
        blob = repo / "blobs" / f"{i:040x}"
        shutil.copy(f, blob)
        (snap / f.name).symlink_to(Path("..", "..", "blobs", blob.name))
    (repo / "refs" / "main").write_text(commit)
    return snap


def test_offline_hub_cache(folders, tmp_path, monkeypatch):
    img = _image(5)
    ref = Dinov2DptEstimator("small", model=folders["dpt"])(img)
    snap = _fake_cache(tmp_path / "hub", "facebook/dpt-dinov2-small-nyu", folders["dpt"])
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.delenv("HUGGINGFACE_HUB_CACHE", raising=False)
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    est = Dinov2DptEstimator("small")  # the default hub id of the size
    assert est.name == "dinov2-dpt-small-nyu"
    assert est.metadata["hub_id"] == "facebook/dpt-dinov2-small-nyu" and est.metadata["model_path"] == str(snap)
    assert est.metadata["commit"] == snap.name and est.metadata["revision"] == "main"
    np.testing.assert_array_equal(est(img), ref)
    # a commit hash as the revision; HF_HOME/hub when HF_HUB_CACHE is unset
    monkeypatch.delenv("HF_HUB_CACHE")
    (tmp_path / "home").mkdir()
    (tmp_path / "hub").rename(tmp_path / "home" / "hub")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "home"))
    assert Dinov2DptEstimator("small", revision=snap.name).metadata["commit"] == snap.name
    with pytest.raises(FileNotFoundError, match=r"has no revision 'v2'"):
        Dinov2DptEstimator("small", revision="v2")
    with pytest.raises(
        FileNotFoundError,
        match=r"model='facebook/dpt-dinov2-large-nyu' is neither a folder nor a hub id in the offline Hugging Face "
        r"cache '.*home/hub'.*nothing is downloaded.*HF_HUB_CACHE or HF_HOME",
    ):
        Dinov2DptEstimator("large")
    # a snapshot whose weights blob is gone (an interrupted download) is missing weights, not a crash
    blob = (tmp_path / "home" / "hub" / "models--facebook--dpt-dinov2-small-nyu" / "snapshots" / snap.name).resolve()
    (blob / "model.safetensors").resolve().unlink()
    with pytest.raises(FileNotFoundError, match="no weights in"):
        Dinov2DptEstimator("small")


def test_depth_anything_metric(folders):
    est = DepthAnythingMetricEstimator("small", model=folders["da"])
    assert est.name == "depth-anything-metric-indoor-small" and est.metadata["max_depth"] == 20.0
    img = _image(6)
    d = est(img)
    _check_depth(d)
    assert d.max() <= 20.0
    # known values: transformers' processor (resize keeping the aspect ratio to multiples of 14, bicubic), and
    # the prediction at the network input bilinearly resized to the image
    lib = transformers.DPTImageProcessor.from_pretrained(folders["da"])(img, return_tensors="pt").pixel_values
    ours, _, _ = est.preprocess([img])
    assert ours.shape == lib.shape == (1, 3, 56, 70)
    torch.testing.assert_close(ours, lib, rtol=0, atol=1e-5)
    with torch.no_grad():
        pred = est.model(pixel_values=lib).predicted_depth
    expect = F.interpolate(pred[:, None], size=(H, W), mode="bilinear", align_corners=False)[0, 0]
    np.testing.assert_allclose(d, expect.numpy(), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match=r"size='giant'; expected one of small, base, large"):
        DepthAnythingMetricEstimator("giant", model=folders["da"])


def test_zoedepth(folders):
    est = ZoeDepthEstimator(model=folders["zoe"], batch_size=3)
    assert est.name == "zoedepth-nyu" and est.metadata["backbone"] == "beit"
    imgs = [_image(7), _image(8)]
    out = est.estimate_batch(imgs, _intrinsics())
    for d in out:
        _check_depth(d)
    np.testing.assert_allclose(out[1], ZoeDepthEstimator(model=folders["zoe"])(imgs[1]), rtol=1e-5, atol=1e-5)
    # known values: transformers' ZoeDepth processor (reflect padding, align-corners resize, mean/std 0.5)
    lib = transformers.ZoeDepthImageProcessor.from_pretrained(folders["zoe"])(imgs[0], return_tensors="pt")
    ours, _, _ = est.preprocess(imgs[:1])
    assert ours.shape == lib.pixel_values.shape == (1, 3, 64, 96)
    torch.testing.assert_close(ours, lib.pixel_values, rtol=0, atol=1e-5)


def test_registry(folders):
    for name in ("dinov2-dpt", "depth-anything-metric", "zoedepth"):
        b = perception.backend("depth", name)
        assert b.image_only and "nothing is downloaded" in b.weights
    assert "DINOv2 ViT-L + DPT, NYU" in perception.backend("depth", "dinov2-dpt").paper
    est = perception.depth_estimator("dinov2-dpt", model=folders["dpt"], size="small", batch_size=2)
    assert isinstance(est, Dinov2DptEstimator) and est.batch_size == 2
    src = perception.depth_source("dinov2-dpt", model=str(folders["dpt"]), size="small")
    assert isinstance(src, EstimatorDepth) and src.name == "estimator:dinov2-dpt-small-nyu"
    img = _image(9)
    np.testing.assert_array_equal(src(SimpleNamespace(key="test/0000"), img, _intrinsics()), est(img))
    assert isinstance(perception.depth_estimator("zoedepth", model=folders["zoe"]), ZoeDepthEstimator)
    with pytest.raises(ValueError, match=r"depth backend 'dinov2-dpt': .*'sise'.*its options are \['size', 'model'"):
        perception.depth_estimator("dinov2-dpt", model=folders["dpt"], sise="small")
