"""The restricted unpickler and atomic writes."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from monodiff9d.data.io import (
    UnsafePickleError,
    atomic_open,
    atomic_write_bytes,
    load_pickle,
    loads_pickle,
    save_pickle,
)


def test_real_pickles_load(real275_dir):
    label = load_pickle(real275_dir / "Real/test/scene_4/0004_label.pkl")
    assert label["class_ids"].tolist() == [6, 1, 1, 3, 4, 4, 5]
    assert label["poses"].shape == (7, 4, 4)
    mrcnn = load_pickle(real275_dir / "mrcnn_results/real_test/results_test_scene_4_0004.pkl")
    assert mrcnn["masks"].shape == (480, 640, 6) and mrcnn["masks"].dtype == bool
    models = load_pickle(real275_dir / "obj_models/real_test.pkl")
    assert len(models) == 18 and all(v.shape == (1024, 3) for v in models.values())


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def test_code_execution_is_refused(tmp_path):
    f = tmp_path / "evil.pkl"
    f.write_bytes(pickle.dumps({"a": _Evil()}))
    with pytest.raises(UnsafePickleError, match=r"evil\.pkl.*(posix|os)\.system"):
        load_pickle(f)


def test_arbitrary_class_is_refused():
    data = pickle.dumps({"when": __import__("datetime").date(2020, 1, 1)})
    with pytest.raises(UnsafePickleError, match="datetime"):
        loads_pickle(data, source="x.pkl")


def test_round_trip_numpy_and_builtins(tmp_path):
    obj = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": [1, 2.5, "x"], "c": {1, 2}, "d": np.int64(3)}
    save_pickle(tmp_path / "o.pkl", obj)
    back = load_pickle(tmp_path / "o.pkl")
    np.testing.assert_array_equal(back["a"], obj["a"])
    assert back["a"].dtype == np.float32
    assert back["b"] == obj["b"] and back["c"] == obj["c"] and back["d"] == 3


def test_python2_style_pickle_loads():
    # Protocol 2 with bytes payloads, as Python 2 research code wrote them.
    data = pickle.dumps({"x": np.ones(3)}, protocol=2)
    assert loads_pickle(data)["x"].tolist() == [1.0, 1.0, 1.0]


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope\.pkl"):
        load_pickle(tmp_path / "nope.pkl")
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(pickle.dumps({"x": np.ones(3)})[:-5])
    with pytest.raises(ValueError, match=r"bad\.pkl: not a readable pickle"):
        load_pickle(bad)


def test_atomic_write_leaves_nothing_half_written(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")

    with pytest.raises(TypeError):
        atomic_write_bytes(target, object())  # type: ignore[arg-type]
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]
    atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"new"


def test_atomic_write_gives_normal_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_bytes(tmp_path / "f.bin", b"x")
        assert (tmp_path / "f.bin").stat().st_mode & 0o777 == 0o644
    finally:
        os.umask(old)


def test_atomic_open_replaces_only_on_success(tmp_path):
    target = tmp_path / "sub" / "out.bin"
    with atomic_open(target) as f:
        f.write(b"first")
        assert not target.exists()  # nothing visible before the body completes
    assert target.read_bytes() == b"first"
    with pytest.raises(RuntimeError, match="boom"), atomic_open(target) as f:
        f.write(b"half")
        raise RuntimeError("boom")
    assert target.read_bytes() == b"first"
    assert [p.name for p in target.parent.iterdir()] == ["out.bin"]


def test_read_yaml_config_applies_dotted_overrides_and_names_the_file(tmp_path):
    from monodiff9d.data.io import read_yaml_config

    path = tmp_path / "c.yaml"
    path.write_text("optim: {lr_max: 1.0e-4}\nseed: 3\n")
    d = read_yaml_config(path, {"optim.lr_max": 1e-3, "data.depth": "sensor"})
    assert d == {"optim": {"lr_max": 1e-3}, "seed": 3, "data": {"depth": "sensor"}}
    with pytest.raises(ValueError, match=r"c\.yaml: override 'seed\.x': 'seed' is not a section"):
        read_yaml_config(path, {"seed.x": 1})
    with pytest.raises(FileNotFoundError, match=r"nope\.yaml: no such config file \(expected a YAML depth config\)"):
        read_yaml_config(tmp_path / "nope.yaml", what="YAML depth config")
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match="expected a mapping at the top level, got list"):
        read_yaml_config(path)
