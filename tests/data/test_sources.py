"""Mask and depth sources: monocular depth files, estimators and segmenters feed the same samples."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from monodiff9d.data.loaders import TestDataset
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.sources import (
    DINOV2_LARGE_DEPTH,
    DepthFile,
    GroundTruthMasks,
    MrcnnMasks,
    SegmentationMasks,
    SensorDepth,
)


@pytest.fixture
def real_copy(real275_dir, tmp_path):
    shutil.copytree(real275_dir / "Real", tmp_path / "Real")
    shutil.copytree(real275_dir / "mrcnn_results", tmp_path / "mrcnn_results")
    return nocs_frames(tmp_path, "Real", "test", discover=True)


def test_monocular_depth_file_gives_the_same_samples_as_the_same_depth(real_copy):
    ref = real_copy[0]
    depth = ref.read_sensor_depth()
    np.save(ref.side_file(DINOV2_LARGE_DEPTH), depth[None, None])  # the official (1, 1, H, W) layout
    a = TestDataset(real_copy, GroundTruthMasks(), SensorDepth(), seed=2)[0]
    b = TestDataset(real_copy, GroundTruthMasks(), DepthFile(DINOV2_LARGE_DEPTH), seed=2)[0]
    for x, y in zip(a.objects, b.objects, strict=True):
        np.testing.assert_array_equal(x.points, y.points)
        np.testing.assert_array_equal(x.rgb, y.rgb)
    with pytest.raises(FileNotFoundError, match=r"0004_dinov2_depth\.npy: no such file \(expected a monocular"):
        TestDataset(real_copy, GroundTruthMasks(), DepthFile())[0]
    with pytest.raises(ValueError, match=r"expected a \.npy suffix"):
        DepthFile("depth.png")


def test_result_file_sources(real_copy, tmp_path):
    ref = real_copy[0]
    dets = MrcnnMasks()(ref, ref.read_color())
    assert len(dets) == 6 and dets[0].mask.shape == (480, 640)
    assert len(MrcnnMasks(min_score=0.98)(ref, ref.read_color())) == 4
    with pytest.raises(FileNotFoundError, match=r"segmentation_results/x/results_test_scene_4_0004\.pkl: no such"):
        SegmentationMasks(tmp_path / "segmentation_results/x")(ref, ref.read_color())
    small = np.zeros((240, 320, 3), np.uint8)
    with pytest.raises(ValueError, match=r"results_test_scene_4_0004\.pkl: masks are 640x480 but the image is 320x240"):
        MrcnnMasks()(ref, small)
    with pytest.raises(ValueError, match=r"sensor depth is 640x480 but the image is 320x240"):
        SensorDepth()(ref, small, ref.intrinsics)
