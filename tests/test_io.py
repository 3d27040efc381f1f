"""The restricted unpickler and atomic writes."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from monodiff9d.io import UnsafePickleError, atomic_open, atomic_write_bytes, load_pickle, loads_pickle, save_pickle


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


# --------------------------------------------------------------------------------------------------
# What a pickle may make the unpickler allocate is bounded by its own size.
# --------------------------------------------------------------------------------------------------

# 42 bytes: builtins.bytearray(2**58), protocol 4 opcodes written by hand (MemoryError before the bound).
BYTEARRAY_BOMB = (
    b"\x80\x04\x8c\x08builtins\x94\x8c\x09bytearray\x94\x93\x94\x8a\x08"
    + (2**58).to_bytes(8, "little")
    + b"\x85\x94R\x94."
)


class _Claim:
    """Pickles as ``reduce`` (no code of its own runs at load): a forged array or call."""

    def __init__(self, reduce):
        self._reduce = reduce

    def __reduce__(self):
        return self._reduce


def _forged_array(shape, dtype, data):
    func, args, _ = np.zeros(1).__reduce__()  # numpy's own (_reconstruct, (ndarray, (0,), b'b'))
    return pickle.dumps(_Claim((func, args, (1, shape, np.dtype(dtype), False, data))), protocol=4)


def test_size_argument_bomb_is_refused(tmp_path):
    assert len(BYTEARRAY_BOMB) == 42
    with pytest.raises(UnsafePickleError, match=r"bomb\.pkl: refusing bytearray\(288230376151711744\)"):
        loads_pickle(BYTEARRAY_BOMB, source="bomb.pkl")
    # ...and the other ways of asking for memory by a size argument.
    for claim in [(bytearray, (2**40,)), (np.ndarray, ((10**12,),)), (bytearray, ("x" * 10, "utf-16"))]:
        with pytest.raises(UnsafePickleError, match=r"x\.pkl: refusing"):
            loads_pickle(pickle.dumps(_Claim(claim), protocol=4), source="x.pkl")
    # A refusal is a ValueError too: the command line prints it as one line, exit code 2.
    from monodiff9d.cli.main import main

    (tmp_path / "results_0000.pkl").write_bytes(BYTEARRAY_BOMB)
    assert main(["evaluate-results", str(tmp_path)]) == 2


@pytest.mark.parametrize("dtype", ["f8", "O"])
def test_array_larger_than_its_file_is_refused(dtype):
    # The state claims 10^12 elements; numpy would allocate the object array before checking the data.
    data = _forged_array((10**12,), dtype, b"\0" * 8 if dtype == "f8" else [0])
    with pytest.raises(UnsafePickleError, match=r"a\.pkl: refusing a numpy array of shape \(1000000000000,\).*needs"):
        loads_pickle(data, source="a.pkl")
    func, _, _ = np.zeros(1).__reduce__()
    with pytest.raises(UnsafePickleError, match="refusing a numpy array"):
        loads_pickle(pickle.dumps(_Claim((func, (np.ndarray, (10**12,), b"b"))), protocol=4), source="a.pkl")
    # The same forged pickle with a shape its data fits loads.
    small = loads_pickle(_forged_array((1,), dtype, b"\0" * 8 if dtype == "f8" else [0]))
    assert small.shape == (1,) and small.dtype == np.dtype(dtype)


def test_repeated_copies_are_charged():
    # 2000 sets, each a copy of one memoised 20000-item list: 320 MB from a 60 kB file.
    items = list(range(20000))
    sets = [_Claim((set, (items,))) for _ in range(2000)]
    data = pickle.dumps(sets, protocol=4)
    assert len(data) < 100_000
    with pytest.raises(UnsafePickleError, match="refusing a set: it needs 160000 bytes"):
        loads_pickle(data, source="s.pkl")


def test_truncated_and_fuzzed_real_pickles_are_value_errors(real275_dir):
    data = (real275_dir / "mrcnn_results/real_test/results_test_scene_4_0004.pkl").read_bytes()
    for cut in (0, 1, 2, 17, 100, len(data) // 3, len(data) // 2, len(data) - 1):
        with pytest.raises(ValueError, match=r"results_x\.pkl: not a readable pickle .*expected a complete"):
            loads_pickle(data[:cut], source="results_x.pkl")
    label = (real275_dir / "Real/test/scene_4/0004_label.pkl").read_bytes()
    rng = np.random.default_rng(0)
    for _ in range(300):
        b = bytearray(label)
        for i in rng.integers(0, len(b), size=int(rng.integers(1, 4))):
            b[i] = int(rng.integers(0, 256))
        try:
            loads_pickle(bytes(b), source="f.pkl")
        except ValueError as e:  # UnsafePickleError is one too; nothing else may escape
            assert str(e).startswith("f.pkl: ")


def test_huge_memo_index_allocates_nothing():
    # LONG_BINPUT 2**32 - 1: the C unpickler sizes its memo array by the index (32 GiB).
    assert loads_pickle(b"\x80\x04N" + b"r" + (2**32 - 1).to_bytes(4, "little") + b".") is None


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
    from monodiff9d.io import read_yaml_config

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


def test_weights_are_cast_to_float32_and_must_be_finite(tmp_path):
    import torch

    from monodiff9d.io import float32_state_dict

    state = {
        "a": torch.ones(2, dtype=torch.float16),
        "b": torch.full((2,), 0.1, dtype=torch.float64),
        "c": torch.tensor([3, 4]),
        "d": torch.ones(1, dtype=torch.bfloat16),
    }
    got = float32_state_dict(state, "w.pt")
    assert [got[k].dtype for k in "abcd"] == [torch.float32, torch.float32, torch.int64, torch.float32]
    assert torch.equal(got["b"], torch.full((2,), 0.1, dtype=torch.float32)) and got["c"] is state["c"]
    f32 = torch.zeros(3)
    assert float32_state_dict({"x": f32}, "w.pt")["x"] is f32  # no copy of what already fits
    for bad, message in (
        ({"w": torch.tensor([1.0, float("nan")])}, r"w\.pt: weight 'w' holds 1 non-finite value"),
        ({"w": torch.tensor([float("inf")], dtype=torch.float16)}, r"w\.pt: weight 'w' holds 1 non-finite"),
        ({"w": torch.ones(2, dtype=torch.complex64)}, r"w\.pt: weight 'w' is complex"),
        ({"w": [1.0]}, r"w\.pt: weight 'w' is a list, not a tensor"),
    ):
        with pytest.raises(ValueError, match=message):
            float32_state_dict(bad, "w.pt")


def test_a_pose_weights_file_in_half_precision_loads_as_float32(tmp_path, tiny_net):
    import torch

    from monodiff9d.model.weights import load_checkpoint, save_weights

    net = tiny_net()
    half = {k: v.half() if v.is_floating_point() else v for k, v in net.state_dict().items()}
    save_weights(tmp_path / "half.pt", half, net.config)
    got = load_checkpoint(tmp_path / "half.pt")
    assert all(p.dtype == torch.float32 for p in got.parameters())
    for k, v in got.state_dict().items():
        assert torch.equal(v, half[k].float() if half[k].is_floating_point() else half[k])


def test_expanded_size_counts_every_reference():
    from monodiff9d.io import _expanded_bytes

    a = np.zeros(10)  # 80 bytes
    value = {"a": [a] * 3, "b": "xyz", "c": [True, 1, 2.0, 1j, None]}
    # keys 3 + three references to a 3 * 80 + 'xyz' 3 + bool 1, int 8, float 8, complex 16, None 8
    assert _expanded_bytes(value, 10**9) == 3 + 240 + 3 + 41
    cycle: list = [a]
    cycle.append(cycle)
    assert _expanded_bytes(cycle, 10**9) == 80  # the cycle closes at 0
    nested = [[a] * 1000] * 1000  # two lists, walked once each: 10^6 references
    assert _expanded_bytes(nested, 10**12) == 80 * 10**6
    assert _expanded_bytes(nested, 10**5) > 10**5  # stops at the first total above the limit


def test_shared_references_cannot_expand_past_the_file(real275_dir, tmp_path):
    mrcnn = load_pickle(real275_dir / "mrcnn_results/real_test/results_test_scene_4_0004.pkl")
    mask = np.ascontiguousarray(mrcnn["masks"][..., 0])  # one real (480, 640) mask, 307200 bytes
    # a million references to it: a 0.3 MB file that np.asarray would turn into 307 GB
    path = tmp_path / "m.pkl"
    save_pickle(path, {**mrcnn, "masks": [[mask] * 1000] * 1000})
    assert path.stat().st_size < 400_000
    with pytest.raises(
        UnsafePickleError,
        match=r"m\.pkl: refusing a pickle whose shared references expand to more "
        r"than \d+ bytes \(\d+ found so far\), more than a \d+-byte data pickle can hold",
    ):
        load_pickle(path)
    # A shared string is counted per reference too; a few references (as real files make: keys, dtypes) load.
    with pytest.raises(UnsafePickleError, match="shared references"):
        loads_pickle(pickle.dumps(["x" * 10_000] * 10_000, protocol=4), source="s.pkl")
    few = loads_pickle(pickle.dumps({"masks": [mask] * 4, "k": [{"id": 1}] * 100}, protocol=4))
    assert len(few["masks"]) == 4 and few["masks"][0].shape == (480, 640)
    cycle: list = [1]
    cycle.append(cycle)
    loaded = loads_pickle(pickle.dumps(cycle, protocol=4))
    assert loaded[1] is loaded
