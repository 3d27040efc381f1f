"""Sources that run a perception model: a segmenter's and an estimator's output feed the same samples."""

from __future__ import annotations

import shutil
from types import MappingProxyType

import numpy as np
import pytest

from monodiff9d.data.loaders import TestDataset
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.sources import GroundTruthMasks
from monodiff9d.perception import Instance
from monodiff9d.perception.adapters import EstimatorDepth, SegmenterMasks


@pytest.fixture
def real_copy(real275_dir, tmp_path):
    shutil.copytree(real275_dir / "Real", tmp_path / "Real")
    return nocs_frames(tmp_path, "Real", "test", discover=True)


def test_estimator_and_segmenter_sources(real_copy):
    ref = real_copy[0]
    gt = ref.read_ground_truth()
    imap = ref.read_instance_map()
    depth = ref.read_sensor_depth()

    class Oracle:  # a "segmenter" returning the ground-truth masks, an "estimator" the sensor depth
        name = "oracle"
        metadata = MappingProxyType({"kind": "test"})

        def __call__(self, image, intrinsics=None):
            if intrinsics is not None:
                return depth
            return [
                Instance(int(c), 1.0, imap == i, tuple(b))
                for c, i, b in zip(gt.class_ids, gt.instance_ids, gt.bboxes, strict=True)
            ]

    a = TestDataset(real_copy, GroundTruthMasks(), seed=1)[0]
    b = TestDataset(real_copy, SegmenterMasks(Oracle()), EstimatorDepth(Oracle()), seed=1)[0]
    assert SegmenterMasks(Oracle()).name == "segmenter:oracle" and EstimatorDepth(Oracle()).name == "estimator:oracle"
    assert [o.category for o in a.objects] == [o.category for o in b.objects]
    for x, y in zip(a.objects, b.objects, strict=True):
        np.testing.assert_array_equal(x.points, y.points)

    class Bad:
        name = "bad"
        metadata = MappingProxyType({})

        def __call__(self, image, intrinsics):
            return np.zeros((10, 10))

    with pytest.raises(ValueError, match=r"estimator:bad on Real/test/scene_4/0004: expected an \(480, 640\) depth"):
        TestDataset(real_copy, GroundTruthMasks(), EstimatorDepth(Bad()))[0]
    with pytest.raises(TypeError, match="expected a DepthEstimator"):
        EstimatorDepth(object())
    with pytest.raises(TypeError, match="expected a callable image"):
        SegmenterMasks(object())
