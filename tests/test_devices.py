"""The one device resolver (monodiff9d.devices): the names a user may write, and the errors naming the argument."""

from __future__ import annotations

import pytest
import torch

from monodiff9d.devices import check_device_name, resolve_device


def test_names_resolve_to_this_machines_devices():
    assert resolve_device("cpu") == torch.device("cpu") and resolve_device(torch.device("cpu")).type == "cpu"
    assert resolve_device(None).type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert check_device_name(None) is None and check_device_name("cuda:3") == "cuda:3"


@pytest.mark.parametrize("bad", ["meta", "tpu", "cuda:x", "CPU", "", 3, True, ["cpu"]])
def test_anything_else_is_refused_naming_the_argument(bad):
    with pytest.raises(ValueError, match=r"^depth_options\.device: expected null \(CUDA when available\)"):
        resolve_device(bad, "depth_options.device")
    with pytest.raises(ValueError, match=r"^--device: expected cpu, cuda, cuda:N or mps \(left out: CUDA when"):
        resolve_device(bad, "--device")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_a_device_this_machine_lacks_is_refused():
    for name in ("cuda", "cuda:1"):
        with pytest.raises(ValueError, match=rf"^--device: '{name}' requested, but this machine has no CUDA device"):
            resolve_device(name, "--device")
    if not torch.backends.mps.is_available():
        with pytest.raises(ValueError, match=r"^device: 'mps' requested, but MPS is not available here"):
            resolve_device("mps")
