"""The one device resolver: what every command, the pipeline, the perception backends and the trainers do with a
device a user names (``--device``, a config's ``device``, a backend's ``device=`` option).

``None``: CUDA when available, else the CPU. ``cpu``; ``cuda`` (device 0, or the rank's ``LOCAL_RANK`` under
torchrun); ``cuda:N``; ``mps`` (Apple's GPU). Anything else (``meta``, ``tpu``, ``cuda:x``), or a device this machine
lacks, is a ``ValueError`` that names the argument, before any model is built or any output is written.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torch is imported where a device is resolved (a command's --help never loads it)
    import torch

#: The device names a user may write.
DEVICE_PATTERN = re.compile(r"(cpu|cuda|mps)(:\d+)?")


def check_device_name(device: Any, key: str = "device") -> str | None:
    """``device`` if it is None or a device name of :data:`DEVICE_PATTERN` (a syntax check; torch is not imported).

    Raises:
        ValueError: ``{key}: expected ...`` naming the value.
    """
    if device is None:
        return None
    if isinstance(device, str) and DEVICE_PATTERN.fullmatch(device):
        return device
    if key.startswith("--"):  # a command-line flag: leaving it out is the default, not null
        raise ValueError(f"{key}: expected cpu, cuda, cuda:N or mps (left out: CUDA when available), got {device!r}")
    raise ValueError(f"{key}: expected null (CUDA when available), 'cpu', 'cuda', 'cuda:N' or 'mps', got {device!r}")


def resolve_device(device: Any, key: str = "device", *, local_rank: int = 0, world_size: int = 1) -> torch.device:
    """The ``torch.device`` that ``device`` (a name, a ``torch.device`` or None) stands for on this machine.

    Args:
        key: the argument that holds ``device``, named in errors (``--device``, ``device``, ``depth_options.device``).
        local_rank, world_size: under torchrun, ``cuda`` and ``cuda:N`` mean the rank's ``cuda:LOCAL_RANK``.

    Raises:
        ValueError: not a device name, or a device this machine does not have (naming ``key`` and what is there).
    """
    import torch

    if isinstance(device, torch.device):
        device = str(device)
    check_device_name(device, key)
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    kind, _, index = device.partition(":")
    if kind == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{key}: {device!r} requested, but this machine has no CUDA device (use 'cpu' or null)")
        n = int(index) if index and world_size == 1 else local_rank
        if n >= torch.cuda.device_count():
            have = torch.cuda.device_count()
            raise ValueError(f"{key}: cuda:{n} requested, but this machine has {have} CUDA device(s)")
        return torch.device(f"cuda:{n}")
    if kind == "mps":
        if not torch.backends.mps.is_available():
            raise ValueError(f"{key}: {device!r} requested, but MPS is not available here (use 'cpu' or null)")
        return torch.device("mps")
    return torch.device("cpu")
