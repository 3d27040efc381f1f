"""The perception registry: names, kinds, options, and the errors a user sees."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from monodiff9d import perception
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.sources import DepthFile, GroundTruthMasks, MrcnnMasks, SensorDepth


def test_every_backend_is_importable_and_documented():
    for table in (perception.DEPTH_BACKENDS, perception.MASK_BACKENDS):
        for name, b in table.items():
            assert b.name == name and b.weights
            assert callable(b.load_factory())


def test_dataset_backends_by_name(real275_dir, tmp_path):
    shutil.copytree(real275_dir / "Real", tmp_path / "Real")
    shutil.copytree(real275_dir / "mrcnn_results", tmp_path / "mrcnn_results")
    ref = nocs_frames(tmp_path, "Real", "test", discover=True)[0]
    rgb = ref.read_color()
    assert isinstance(perception.depth_source("sensor"), SensorDepth)
    d = perception.depth_source("sensor")(ref, rgb, ref.intrinsics)
    np.testing.assert_array_equal(d, ref.read_sensor_depth())
    f = perception.depth_source("precomputed", suffix="_dinov2_large_depth.npy")
    assert isinstance(f, DepthFile) and f.suffix == "dinov2_large_depth.npy"
    assert isinstance(perception.mask_source("ground-truth"), GroundTruthMasks)
    m = perception.mask_source("nocs-results", min_score=0.98)
    assert isinstance(m, MrcnnMasks) and len(m(ref, rgb)) == 4
    assert len(perception.mask_source("nocs-results")(ref, rgb)) == 6


def test_errors_name_the_backend_and_what_is_known():
    with pytest.raises(ValueError, match=r"unknown depth backend 'dinov3'; known: .*precomputed, sensor"):
        perception.depth_source("dinov3")
    with pytest.raises(ValueError, match=r"unknown mask backend \(segmenter\) 'yolo'; known: .*ground-truth"):
        perception.mask_source("yolo")
    with pytest.raises(ValueError, match=r"'sensor' reads a dataset frame's files.*depth_source\('sensor'\)"):
        perception.depth_estimator("sensor")
    with pytest.raises(ValueError, match=r"'nocs-results' reads a dataset frame's files.*mask_source"):
        perception.segmenter("nocs-results")
    with pytest.raises(ValueError, match=r"depth backend 'precomputed': .*'sufix'.*its options are \['suffix'\]"):
        perception.depth_source("precomputed", sufix="x.npy")
    with pytest.raises(ValueError, match=r"'ground-truth': has no score to threshold"):
        perception.mask_source("ground-truth", min_score=0.5)
    with pytest.raises(ValueError, match="expected 'depth' or 'masks'"):
        perception.backend("normals", "x")


def test_data_never_imports_perception():
    """The dependency is one-way: importing every data module loads no perception module."""
    import subprocess
    import sys

    code = (
        "import importlib, pkgutil, sys, monodiff9d.data as d\n"
        "for m in pkgutil.walk_packages(d.__path__, 'monodiff9d.data.'): importlib.import_module(m.name)\n"
        "bad = sorted(k for k in sys.modules if k.startswith('monodiff9d.perception'))\n"
        "assert not bad, bad\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_readme_table_lists_every_backend():
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    table = readme[readme.index("| name | kind | weights") :]
    for name in (*perception.DEPTH_BACKENDS, *perception.MASK_BACKENDS):
        assert f"| `{name}` |" in table, f"README's perception table misses {name!r}"
