"""The perception protocols: Instance validation and structural protocol checks."""

from __future__ import annotations

from types import MappingProxyType

import numpy as np
import pytest

from monodiff9d.geometry.camera import REAL275
from monodiff9d.perception import DepthEstimator, Instance, Segmenter, check_depth_output


class ConstantDepth:
    name = "constant"
    metadata = MappingProxyType({"metres": 1.0})

    def __call__(self, image, intrinsics):
        return np.ones(image.shape[:2])


class OneBox:
    def __call__(self, image):
        m = np.zeros(image.shape[:2], bool)
        m[2:5, 3:9] = True
        return [Instance("mug", 0.9, m)]


def test_protocols_are_structural():
    assert isinstance(ConstantDepth(), DepthEstimator)
    assert isinstance(OneBox(), Segmenter)
    assert not isinstance(object(), DepthEstimator)
    d = ConstantDepth()(np.zeros((4, 6, 3), np.uint8), REAL275)
    assert check_depth_output(d, (4, 6, 3), "x").dtype == np.float32


def test_instance_normalises_and_validates():
    (inst,) = OneBox()(np.zeros((10, 12, 3), np.uint8))
    assert inst.category == 6 and inst.box == (2, 3, 5, 9) and inst.mask.dtype == bool and inst.score == 0.9
    assert Instance(1, 1, np.ones((2, 2)), (0, 0, 2, 2)).box == (0, 0, 2, 2)
    assert Instance(2, 0.5, np.zeros((3, 3))).box == (0, 0, 0, 0)
    with pytest.raises(KeyError, match="unknown category 'cup'"):
        Instance("cup", 1.0, np.ones((2, 2)))
    with pytest.raises(KeyError, match="unknown category 7"):
        Instance(7, 1.0, np.ones((2, 2)))
    with pytest.raises(ValueError, match=r"Instance.mask: expected an \(H, W\) array"):
        Instance(1, 1.0, np.ones((2, 2, 1)))
    with pytest.raises(ValueError, match=r"Instance.box: expected y1 <= y2"):
        Instance(1, 1.0, np.ones((2, 2)), (2, 0, 1, 2))
    with pytest.raises(ValueError, match=r"Instance.score: expected a finite number"):
        Instance(1, float("nan"), np.ones((2, 2)))


def test_depth_output_checks():
    d = check_depth_output(np.array([[[np.nan, -1.0, 2.0]]]), (1, 3, 3), "est")
    assert d.tolist() == [[0.0, 0.0, 2.0]]
    with pytest.raises(ValueError, match=r"est: expected an \(4, 6\) depth map in metres, got float64 shape \(4, 5\)"):
        check_depth_output(np.zeros((4, 5)), (4, 6, 3), "est")


def test_depth_output_is_the_one_depth_check():
    torch = pytest.importorskip("torch")
    assert check_depth_output(torch.full((1, 2, 3), 0.5), (2, 3, 3), "est").tolist() == [[0.5] * 3] * 2
    with pytest.raises(ValueError, match=r"est: integer depth \(int64\).*median 1274, up to 1274\) look like milli"):
        check_depth_output(np.full((2, 3), 1274), (2, 3, 3), "est")
    with pytest.raises(ValueError, match=r"est: complex depth"):
        check_depth_output(np.full((2, 3), 1.0 + 0.5j), (2, 3, 3), "est")
    with pytest.raises(ValueError, match=r"est: depths up to 1e\+30 m \(6 pixels beyond 100 m"):
        check_depth_output(np.full((2, 3), 1e30), (2, 3, 3), "est")
    assert check_depth_output(np.full((2, 3), 100.0), (2, 3, 3), "est").max() == 100.0
