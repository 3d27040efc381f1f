"""simulated-lvm: deterministic per frame, zeros kept, each corruption switchable, error in the documented band."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from simlvm_synth import synth_set

from monodiff9d import perception
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.perception.depth.evaluate import object_depth_error
from monodiff9d.perception.depth.simulated import SimulatedLVMConfig, SimulatedLVMDepth, corrupt_depth


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    return nocs_frames(synth_set(tmp_path_factory), "synthetic", "train")


def run(source, refs):
    return {r.key: source(r, r.read_color(), r.intrinsics) for r in refs}


def test_registered_as_a_benchmark_tool():
    b = perception.backend("depth", "simulated-lvm")
    assert not b.image_only and "BENCHMARK TOOL" in b.weights
    src = perception.depth_source("simulated-lvm", seed=4, thin_px=0)
    assert isinstance(src, SimulatedLVMDepth) and src.name == "simulated-lvm"
    assert src.metadata["simulated"] is True and src.metadata["config"]["seed"] == 4
    assert src.config == SimulatedLVMConfig(seed=4, thin_px=0)
    with pytest.raises(
        ValueError, match=r"'simulated-lvm': unknown options \['sed'\]; its options are \['config', 'seed'"
    ):
        perception.depth_source("simulated-lvm", sed=1)
    with pytest.raises(ValueError, match="scale_sigma: expected a non-negative number"):
        SimulatedLVMConfig(scale_sigma=-0.1)
    with pytest.raises(ValueError, match="thin_px: expected an integer"):
        SimulatedLVMConfig(thin_px=1.5)
    with pytest.raises(ValueError, match="seed: expected a non-negative integer"):
        SimulatedLVMConfig(seed=-1)


def test_deterministic_per_frame_whatever_the_order(frames):
    a = run(SimulatedLVMDepth(), frames)
    b = run(pickle.loads(pickle.dumps(SimulatedLVMDepth())), frames[::-1])  # another "worker", reversed
    for k in a:
        assert a[k].dtype == np.float32 and a[k].shape == (480, 640)
        np.testing.assert_array_equal(a[k], b[k])
    c = run(SimulatedLVMDepth(seed=1), frames)
    assert all(not np.array_equal(a[k], c[k]) for k in a)
    # The same depth under another frame key gets another corruption.
    d = frames[0].read_sensor_depth()
    assert not np.array_equal(corrupt_depth(d, "x/0"), corrupt_depth(d, "x/1"))
    np.testing.assert_array_equal(corrupt_depth(d, "x/0"), corrupt_depth(d, "x/0"))


def test_invalid_pixels_stay_zero(frames):
    d = frames[1].read_sensor_depth().copy()
    assert (d == 0).any()  # the sky of the synthetic scenes has no depth
    d[100:110, 200:260] = 0  # and a hole in the middle
    d[5, 5] = np.nan
    out = corrupt_depth(d, frames[1].key)
    invalid = ~(np.isfinite(d) & (d > 0))
    assert np.all(out[invalid] == 0) and np.all(out[~invalid] > 0) and np.isfinite(out).all()
    assert not corrupt_depth(np.zeros((8, 9)), "k").any()


def test_each_component_can_be_switched_off(frames):
    ref = frames[0]
    d = ref.read_sensor_depth()
    np.testing.assert_array_equal(corrupt_depth(d, ref.key, SimulatedLVMConfig.off()), d)
    full = corrupt_depth(d, ref.key)
    valid = d > 0
    for name, on in {"scale_sigma": 0.14, "warp_amplitude": 0.07, "edge_blur_px": 6.0, "thin_px": 4}.items():
        alone = corrupt_depth(d, ref.key, SimulatedLVMConfig.off(**{name: on}))
        assert not np.array_equal(alone, d), name
        without = corrupt_depth(d, ref.key, SimulatedLVMConfig(**{name: 0}))
        assert not np.array_equal(without, full), name
    # The global scale alone is one factor per image; the warp alone is smooth (low-frequency).
    ratio = corrupt_depth(d, ref.key, SimulatedLVMConfig.off(scale_sigma=0.14))[valid] / d[valid]
    assert np.ptp(ratio) < 1e-5 and abs(ratio[0] - 1) > 1e-3
    warp = np.where(
        valid, corrupt_depth(d, ref.key, SimulatedLVMConfig.off(warp_amplitude=0.07)) / np.where(valid, d, 1), 1
    )
    step = np.abs(np.diff(np.log(warp), axis=1))[valid[:, 1:] & valid[:, :-1]]
    assert step.max() < 0.01 and np.ptp(np.log(warp[valid])) > 0.02


def test_thin_parts_dropped_and_edges_blurred():
    d = np.full((60, 80), 2.0, np.float32)
    d[10:50, 10:30] = 1.0  # a 20 px wide box in front of a wall
    d[10:50, 50:53] = 1.0  # a 3 px wide rod
    thin = corrupt_depth(d, "k", SimulatedLVMConfig.off(thin_px=2))
    np.testing.assert_array_equal(thin[10:50, 50:53], 2.0)  # the rod is gone: background
    np.testing.assert_array_equal(thin[:, :40], d[:, :40])  # the box is kept
    blur = corrupt_depth(d, "k", SimulatedLVMConfig.off(edge_blur_px=2.0))
    near = blur[30, 27:33]  # across the box's right edge (x = 29 | 30)
    assert np.all((near > 1.0) & (near < 2.0))
    assert blur[30, 40] == pytest.approx(2.0, abs=1e-6) and blur[30, 20] == pytest.approx(1.0, abs=1e-6)


def test_error_of_the_object_points_is_in_the_documented_band(frames):
    stats = object_depth_error(frames, SimulatedLVMDepth())
    assert stats.frames == 4 and stats.objects >= 8
    assert 0.05 < stats.mean_abs < 0.30 and 0.03 < stats.median_abs < 0.25, stats.format()
    assert stats.scale_log_std > 0.03  # a global scale error per image
    exact = object_depth_error(frames, SimulatedLVMDepth(SimulatedLVMConfig.off()))
    assert exact.mean_abs == 0.0 and exact.scale_log_std == 0.0
