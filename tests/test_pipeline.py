"""MonoDiff9DPipeline: loading, the image path, and that it is the same code the evaluation runs.

Real inputs: the REAL275 test frame in ``shared/data/real275`` (its RealSense depth, its ground-truth masks and the
NOCS Mask R-CNN detections); a tiny randomly initialised network of the compact layout saved in our weights format.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from monodiff9d.data.loaders import TestDataset, collate_frames, make_test_loader
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.sources import GroundTruthMasks, MrcnnMasks, SensorDepth
from monodiff9d.diffusion.config import MAX_HYPOTHESES
from monodiff9d.diffusion.config import preset as diffusion_preset
from monodiff9d.geometry.camera import REAL275
from monodiff9d.geometry.rotations import project_to_so3
from monodiff9d.model.config import RGB_BACKBONES
from monodiff9d.model.weights import read_checkpoint, save_checkpoint
from monodiff9d.perception.base import Instance
from monodiff9d.pipeline import (
    MonoDiff9DPipeline,
    MonoDiff9DPipelineOutput,
    ObjectPredictions,
    PoseOutput,
    as_intrinsics,
    frame_results,
)


@pytest.fixture(scope="module")
def weights(tiny_weights):
    return tiny_weights


@pytest.fixture(scope="module")
def frame(real275_dir):
    (ref,) = nocs_frames(real275_dir, "Real", "test", discover=True)
    return ref


def instances(detections) -> list[Instance]:
    return [Instance(d.class_id, d.score, d.mask, d.box) for d in detections]


def test_from_pretrained_reads_the_stored_diffusion_config(weights):
    pipe = MonoDiff9DPipeline.from_pretrained(weights, device="cpu")
    assert pipe.diffusion == diffusion_preset("x0")
    assert pipe.provenance == {"steps": 0}
    assert pipe.device.type == "cpu" and not pipe.model.training


def test_a_weights_file_without_diffusion_samples_with_the_paper_preset(tmp_path, tiny_net):
    path = tmp_path / "old.pt"
    save_checkpoint(path, tiny_net())
    assert read_checkpoint(path)["diffusion"] is None
    assert MonoDiff9DPipeline.from_pretrained(path).diffusion == diffusion_preset("paper")


@pytest.mark.parametrize("backbone", RGB_BACKBONES)
def test_a_saved_network_of_every_rgb_backbone_loads_and_poses_as_it_was(backbone, tmp_path, tiny_net, frame):
    """from_pretrained builds the network on the meta device and assigns the file's tensors: nothing the network
    holds may be missing from its state_dict (the Lite0 input affine once was a non-persistent buffer, left
    without values: every Lite0-trained model failed to load)."""
    net = tiny_net(rgb_backbone=backbone)
    path = tmp_path / "model.pt"
    save_checkpoint(path, net, diffusion=diffusion_preset("x0").to_dict())
    loaded = MonoDiff9DPipeline.from_pretrained(path, device="cpu")
    assert not any(t.is_meta for t in (*loaded.model.parameters(), *loaded.model.buffers()))
    rgb, depth = frame.read_color(), frame.read_sensor_depth()
    masks = instances(GroundTruthMasks()(frame, rgb))[:2]
    (out,) = loaded(rgb, REAL275, masks=masks, depth=depth).poses
    (ref,) = MonoDiff9DPipeline(net, diffusion_preset("x0"))(rgb, REAL275, masks=masks, depth=depth).poses
    assert len(out.objects) == len(ref.objects) == 2
    np.testing.assert_array_equal(np.stack([o.srt for o in out.objects]), np.stack([o.srt for o in ref.objects]))


def test_real_frame_poses_with_sensor_depth_and_mrcnn_masks(weights, frame):
    rgb, depth = frame.read_color(), frame.read_sensor_depth()
    dets = MrcnnMasks()(frame, rgb)
    pipe = MonoDiff9DPipeline.from_pretrained(weights)
    (out,) = pipe(frame.color_path, REAL275, masks=instances(dets), depth=depth).poses
    assert out.num_detections == len(dets) > 0
    assert len(out.objects) + sum(1 for j, _ in out.skipped if j >= 0) == len(dets)
    for o in out.objects:
        assert o.rotation.shape == (3, 3) and o.translation.shape == (3,) and o.size.shape == (3,)
        np.testing.assert_allclose(o.rotation @ o.rotation.T, np.eye(3), atol=1e-6)  # x0 preset projects
        np.testing.assert_allclose(o.srt[:3, :3], o.scale * o.rotation)
        np.testing.assert_allclose(o.corners.mean(axis=0), o.translation, atol=1e-9)
        assert o.box == dets[o.detection].box and o.score == pytest.approx(dets[o.detection].score)
        assert o.spread is None
    d = out.to_dict()
    assert d["intrinsics"]["fx"] == REAL275.fx and len(d["objects"]) == len(out.objects)
    # Reproducible: the same call gives the same poses; another seed other ones.
    (again,) = pipe(rgb, REAL275, masks=instances(dets), depth=depth).poses
    np.testing.assert_array_equal(again.objects[0].translation, out.objects[0].translation)
    gen = torch.Generator().manual_seed(1)
    (other,) = pipe(rgb, REAL275, masks=instances(dets), depth=depth, generator=gen).poses
    assert not np.array_equal(other.objects[0].rotation, out.objects[0].rotation)


def test_images_and_evaluation_share_one_inference_path(weights, frame):
    """The image path and the dataset path (TestDataset + predict_frames, what validation and evaluate run) give
    bit-identical NOCS results for the same frame, masks, depth and seeds."""
    pipe = MonoDiff9DPipeline.from_pretrained(weights)
    loader = make_test_loader(TestDataset([frame], GroundTruthMasks(), SensorDepth(), seed=0))
    (res,) = pipe.predict_frames(loader, torch.Generator().manual_seed(0))

    rgb = frame.read_color()
    (out,) = pipe(
        Image.fromarray(rgb), REAL275, masks=instances(GroundTruthMasks()(frame, rgb)), depth=frame.read_sensor_depth()
    ).poses
    assert len(out.objects) == len(res.pred_class_ids) > 0
    np.testing.assert_array_equal(np.stack([o.srt for o in out.objects]), res.pred_RTs)
    np.testing.assert_array_equal([o.category for o in out.objects], res.pred_class_ids)


def test_hypotheses_give_a_spread_and_steps_are_honoured(weights, frame):
    rgb, depth = frame.read_color(), frame.read_sensor_depth()
    masks = instances(GroundTruthMasks()(frame, rgb))[:2]
    pipe = MonoDiff9DPipeline.from_pretrained(weights)
    (out,) = pipe(rgb, REAL275, masks=masks, depth=depth, num_hypotheses=4).poses
    assert all(o.spread is not None and o.spread.translation_m >= 0 for o in out.objects)
    assert "spread" in out.objects[0].to_dict()
    (one,) = pipe(rgb, REAL275, masks=masks, depth=depth, num_inference_steps=1).poses
    (two,) = pipe(rgb, REAL275, masks=masks, depth=depth, num_inference_steps=2).poses
    assert not np.array_equal(one.objects[0].translation, two.objects[0].translation)


def test_a_list_of_images_is_batched_and_returned_in_order(weights, frame):
    rgb, depth = frame.read_color(), frame.read_sensor_depth()
    masks = instances(GroundTruthMasks()(frame, rgb))
    pipe = MonoDiff9DPipeline.from_pretrained(weights)
    outs = pipe([rgb, rgb[:, ::-1].copy()], [REAL275, REAL275], masks=[masks, masks[:1]], depth=[depth, depth]).poses
    assert [o.key for o in outs] == ["image_0", "image_1"]
    assert len(outs[0].objects) == len(masks) and len(outs[1].objects) <= 1
    assert pipe([rgb], (591.0125, 590.16775, 322.525, 244.11084), masks=[masks], depth=[depth]).poses[0].objects


def test_every_call_returns_one_output_type_with_a_pose_output_per_image(weights, frame):
    """As a diffusers pipeline: one image, a list or a tuple of images all give a MonoDiff9DPipelineOutput whose
    ``poses`` has one PoseOutput per image; ``return_dict=False`` gives the tuple ``(poses,)``."""
    rgb, depth = frame.read_color(), frame.read_sensor_depth()
    masks = instances(GroundTruthMasks()(frame, rgb))[:2]
    pipe = MonoDiff9DPipeline.from_pretrained(weights)
    one = pipe(rgb, REAL275, masks=masks, depth=depth)
    listed = pipe([rgb], REAL275, masks=[masks], depth=[depth])
    pair = pipe((rgb, rgb), REAL275, masks=(masks, masks), depth=(depth, depth))
    for out, n in ((one, 1), (listed, 1), (pair, 2)):
        assert type(out) is MonoDiff9DPipelineOutput and isinstance(out.poses, list) and len(out.poses) == n
        assert all(type(p) is PoseOutput and len(p.objects) == 2 for p in out.poses)
    np.testing.assert_array_equal(one.poses[0].objects[0].srt, listed.poses[0].objects[0].srt)
    plain = pipe(rgb, REAL275, masks=masks, depth=depth, return_dict=False)
    assert type(plain) is tuple and len(plain) == 1 and len(plain[0]) == 1
    assert [o.to_dict() for o in plain[0]] == [o.to_dict() for o in one.to_tuple()[0]]


def test_segmenter_and_depth_estimator_objects_are_used(weights, frame):
    rgb, depth = frame.read_color(), frame.read_sensor_depth()
    calls = []

    def segmenter(image):
        calls.append("seg")
        return instances(GroundTruthMasks()(frame, image))

    def estimator(image, intrinsics):
        calls.append("depth")
        assert intrinsics == REAL275
        return depth

    pipe = MonoDiff9DPipeline.from_pretrained(weights, segmenter=segmenter, depth=estimator)
    (out,) = pipe(rgb, REAL275).poses
    assert calls == ["seg", "depth"] and len(out.objects) > 0
    # Per-call inputs override the backends.
    calls.clear()
    pipe(rgb, REAL275, masks=instances(GroundTruthMasks()(frame, rgb)), depth=depth)
    assert calls == []


def test_regression_twin_goes_through_the_same_path(tmp_path, frame, tiny_net):
    path = tmp_path / "reg.pt"
    save_checkpoint(path, tiny_net(diffusion=False), diffusion=diffusion_preset("x0").to_dict())
    rgb = frame.read_color()
    (out,) = MonoDiff9DPipeline.from_pretrained(path)(
        rgb, REAL275, masks=instances(GroundTruthMasks()(frame, rgb)), depth=frame.read_sensor_depth()
    ).poses
    assert len(out.objects) > 0 and np.isfinite(out.objects[0].translation).all()


def test_frame_results_follow_the_official_layout(frame):
    loader = make_test_loader(TestDataset([frame], GroundTruthMasks(), SensorDepth()))
    (batch,) = list(loader)
    B = len(batch.objects)
    R = project_to_so3(torch.randn(B, 3, 3, generator=torch.Generator().manual_seed(0))).double().numpy()
    t, s = np.random.default_rng(0).normal(size=(B, 3)), np.full((B, 3), 0.1)
    (res,) = frame_results(batch, ObjectPredictions(R, t, s))
    np.testing.assert_allclose(res.pred_RTs[:, :3, :3], R * np.linalg.norm(s, axis=1)[:, None, None])
    np.testing.assert_allclose(res.pred_scales, s / np.linalg.norm(s, axis=1, keepdims=True))
    assert len(res.gt_class_ids) == B


def test_bad_inputs_raise_clear_errors(weights, frame, tmp_path):
    rgb, depth = frame.read_color(), frame.read_sensor_depth()
    masks = instances(GroundTruthMasks()(frame, rgb))
    pipe = MonoDiff9DPipeline.from_pretrained(weights)
    with pytest.raises(ValueError, match="no segmenter"):
        pipe(rgb, REAL275, depth=depth)
    with pytest.raises(ValueError, match="no depth estimator"):
        pipe(rgb, REAL275, masks=masks)
    with pytest.raises(ValueError, match="320x240"):
        pipe(rgb[::2, ::2].copy(), REAL275, masks=masks, depth=depth)
    with pytest.raises(ValueError, match="uint8"):
        pipe(rgb.astype(np.float32), REAL275, masks=masks, depth=depth)
    with pytest.raises(ValueError, match=r"depth of image_0: expected an \(480, 640\)"):
        pipe(rgb, REAL275, masks=masks, depth=depth[:10])
    # the depth= argument goes through the one depth check: millimetres as integers, 1e30, complex
    mm = np.round(depth * 1000).astype(np.uint16)
    with pytest.raises(ValueError, match=r"depth of image_0: integer depth \(uint16\).*look like millimetres"):
        pipe(rgb, REAL275, masks=masks, depth=mm)
    with pytest.raises(ValueError, match=r"depth of image_0: depths up to 1e\+30 m"):
        pipe(rgb, REAL275, masks=masks, depth=np.full_like(depth, 1e30))
    with pytest.raises(ValueError, match=r"depth of image_0: complex depth"):
        pipe(rgb, REAL275, masks=masks, depth=depth.astype(np.complex64))
    with pytest.raises(ValueError, match="mask shape"):
        pipe(rgb, REAL275, masks=[Instance(1, 1.0, np.ones((10, 10), bool))], depth=depth)
    with pytest.raises(ValueError, match="one entry per image"):
        pipe([rgb, rgb], REAL275, masks=[masks], depth=[depth, depth])
    with pytest.raises(ValueError, match="intrinsics"):
        as_intrinsics((1.0, 2.0), (480, 640))
    with pytest.raises(ValueError, match=r"generator: expected a torch.Generator"):
        pipe(rgb, REAL275, masks=masks, depth=depth, generator=123)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"bad\.pt"):
        MonoDiff9DPipeline.from_pretrained(bad)
    with pytest.raises(FileNotFoundError):
        MonoDiff9DPipeline.from_pretrained(tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="unknown depth"):
        MonoDiff9DPipeline.from_pretrained(weights, depth="no-such-estimator")
    # the pipeline's settings: numbers of the wrong type are errors naming the setting, never truncated
    for kw, message in (
        ({"num_inference_steps": 2.5}, "num_inference_steps: expected an integer, got 2.5"),
        ({"num_inference_steps": 0}, r"num_inference_steps: expected an integer in \[1, 1000\], got 0"),
        ({"num_hypotheses": True}, "num_hypotheses: expected an integer, got True"),
    ):
        with pytest.raises(ValueError, match=message):
            pipe(rgb, REAL275, masks=masks, depth=depth, **kw)
    with pytest.raises(ValueError, match=r"point_seed: expected an integer in \[0, 2\*\*64 - 1\], got '1'"):
        MonoDiff9DPipeline.from_pretrained(weights, point_seed="1")
    with pytest.raises(ValueError, match="min_score: expected a finite number, got nan"):
        MonoDiff9DPipeline.from_pretrained(weights, min_score=float("nan"))


def test_numbers_are_bounded_before_any_work(weights, frame):
    """Steps, hypotheses, seeds and the score threshold are refused with their range, before an image is read
    (an empty batch included), through every entry point: ``__call__``, ``predict_objects``, ``predict_frames``."""
    rgb, depth = frame.read_color(), frame.read_sensor_depth()
    masks = instances(GroundTruthMasks()(frame, rgb))
    pipe = MonoDiff9DPipeline.from_pretrained(weights)
    T = pipe.diffusion.num_train_timesteps
    steps = rf"num_inference_steps: expected an integer in \[1, {T}\], got 1000000000 \(at most the {T} timesteps"
    hyps = r"num_hypotheses: expected an integer in \[1, 256\], got 200000 \(at most 256: all hypotheses"
    for kw, message in (({"num_inference_steps": 10**9}, steps), ({"num_hypotheses": 200_000}, hyps)):
        with pytest.raises(ValueError, match=message):
            pipe(rgb, REAL275, masks=masks, depth=depth, **kw)
        with pytest.raises(ValueError, match=message):  # no object: nothing to sample, still refused
            pipe(rgb, REAL275, masks=[], depth=depth, **kw)
        with pytest.raises(ValueError, match=message):
            pipe.predict_frames(iter(()), **kw)
    objects = collate_frames([TestDataset([frame], GroundTruthMasks(), SensorDepth())[0]]).objects
    with pytest.raises(ValueError, match=hyps):
        pipe.predict_objects(objects, num_hypotheses=200_000)
    assert pipe.check_sampling(T, MAX_HYPOTHESES) == (T, MAX_HYPOTHESES)
    assert pipe.check_sampling() == (pipe.diffusion.sampling_steps, pipe.diffusion.num_hypotheses)
    with pytest.raises(ValueError, match=r"--steps: expected an integer in \[1, 1000\], got 1001"):
        pipe.check_sampling(1001, None, names=("--steps", "--hypotheses"))
    for seed in (-1, 2**64, 1.0, True):
        with pytest.raises(ValueError, match=r"point_seed: expected an integer in \[0, 2\*\*64 - 1\]"):
            MonoDiff9DPipeline.from_pretrained(weights, point_seed=seed)
    assert MonoDiff9DPipeline.from_pretrained(weights, point_seed=2**64 - 1).point_seed == 2**64 - 1
    for score in (2.0, -0.1, True):
        with pytest.raises(ValueError, match="min_score: expected"):
            pipe.min_score = score
    pipe.min_score = 1  # keeps only detections of score 1
    assert pipe.min_score == 1.0


def test_bad_cameras_are_refused_naming_the_image(weights, frame):
    rgb, depth = frame.read_color(), frame.read_sensor_depth()
    masks = instances(GroundTruthMasks()(frame, rgb))
    pipe = MonoDiff9DPipeline.from_pretrained(weights)
    skewed = REAL275.K.copy()
    skewed[0, 1] = 0.5
    for camera, message in (
        (REAL275.K.T, r"intrinsics of image_0: the last row must be \[0, 0, 1\]"),  # transposed
        (skewed, r"intrinsics of image_0: K\[0, 1\] = 0.5 is a skew"),
        ((591.0, 590.0, 1e9, 244.0), "intrinsics of image_0: cx=1e.09 px puts the principal point far outside"),
        ((1e300, 590.0, 322.0, 244.0), "intrinsics of image_0: fx=1e.300 px is not a plausible focal length"),
        ((True, 590.0, 322.0, 244.0), "intrinsics of image_0: fx must be a number, got True"),
        (np.zeros((3, 3)), "intrinsics of image_0: singular matrix"),
    ):
        with pytest.raises(ValueError, match=message):
            pipe(rgb, camera, masks=masks, depth=depth)
    (out,) = pipe(rgb, REAL275.K, masks=masks, depth=depth).poses  # the real camera as a K
    assert out.intrinsics == REAL275


def test_degenerate_predictions_are_scored_as_misses_not_a_crash(frame):
    """An untrained paper-preset model can output a singular raw rotation or a zero size: validation and evaluate
    keep going and count it, the prediction cannot match."""
    loader = make_test_loader(TestDataset([frame], GroundTruthMasks(), SensorDepth()))
    (batch,) = list(loader)
    B = len(batch.objects)
    R = np.repeat(np.eye(3)[None], B, axis=0)
    R[0] = 0.0  # singular
    s = np.full((B, 3), 0.1)
    s[1] = 0.0  # a collapsed size
    (res,) = frame_results(batch, ObjectPredictions(R, np.zeros((B, 3)), s))
    assert res.num_pred == B - 2 and res.extra["dropped_predictions"] == 2


def test_from_pretrained_with_no_path_loads_the_release_models(release_weights, frame):
    from monodiff9d.perception.depth.trained import SyntheticTrainedDepth
    from monodiff9d.perception.segment.trained import SyntheticTrainedSegmenter

    pipe = MonoDiff9DPipeline.from_pretrained(device="cpu")
    assert isinstance(pipe.depth, SyntheticTrainedDepth) and isinstance(pipe.segmenter, SyntheticTrainedSegmenter)
    assert pipe.provenance == {"steps": 0}  # the tiny pose model's, as written to pose_model.pt
    (out,) = pipe(frame.color_path, REAL275).poses
    assert out.num_detections > 0  # the release segmenter finds objects on the real frame
    for o in out.objects:  # posed on the release depth network's depth
        np.testing.assert_allclose(o.rotation @ o.rotation.T, np.eye(3), atol=1e-5)
        assert 0.2 < o.translation[2] < 5.0
    # Given backends are kept; a given checkpoint loads no release backend.
    mine = object()
    assert MonoDiff9DPipeline.from_pretrained(depth=mine, device="cpu").depth is mine
    plain = MonoDiff9DPipeline.from_pretrained(release_weights / "pose_model.pt", device="cpu")
    assert plain.depth is None and plain.segmenter is None


def test_from_pretrained_with_no_path_and_no_release_model_says_so(tmp_path, monkeypatch):
    monkeypatch.setenv("MONODIFF9D_WEIGHTS", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"pose_model\.pt: the release pose weights are missing"):
        MonoDiff9DPipeline.from_pretrained()
