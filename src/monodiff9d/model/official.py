"""The authors' checkpoint: key mapping onto the ``paper`` preset, safe loading, and the spec weights.

The official ``DIFFUSION`` module has 702 ``state_dict`` entries (394,560,664 parameters; see
``../shared/golden/model_manifest.json``). :func:`map_key` renames each onto our module tree:

* the ResNet18 keeps torchvision's names under ``encoder.rgb_backbone``;
* PointNet's 1x1 ``Conv1d`` weights ``(out, in, 1)`` become per-point ``Linear`` weights ``(out, in)``;
* ``FSAM``/``FCAM`` blocks: ``norm_1`` is the attention's pre-norm, ``norm`` the MLP's; ``FCAM``'s
  ``norm_2`` normalises the key/value stream. The ``norm_2``/``norm_3`` of every ``FSAM`` and the
  ``norm_3`` of every ``FCAM`` are never used by the official forward: they are dropped (96 entries,
  124,416 parameters), so our model has 606 entries and 394,436,248 parameters, all of them used.

:func:`spec_weights` regenerates the deterministic weight schemes W1 and W2 of
``../shared/golden/WEIGHTS_SPEC.md``, one tensor at a time, for the parity tests.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from monodiff9d.io import safe_torch_load
from monodiff9d.model.config import ModelConfig

#: Totals of the official ``DIFFUSION().state_dict()`` (manifest ``total_parameters``, entry count).
OFFICIAL_NUM_PARAMETERS = 394_560_664
OFFICIAL_NUM_ENTRIES = 702

_PART = {"s": "size", "t": "translation", "R": "rotation"}
_FSAM = {
    "norm_1": "norm_attn",
    "norm_2": None,  # built, never used in FSAM.forward
    "norm_3": None,  # built, never used in FSAM.forward
    "norm": "norm_mlp",
    "attn_1.linear_q": "attn.q",
    "attn_1.linear_k": "attn.k",
    "attn_1.linear_v": "attn.v",
    "attn_1.proj": "attn.proj",
    "mlp.fc1": "mlp.fc1",
    "mlp.fc2": "mlp.fc2",
}
_FCAM = {**_FSAM, "norm_1": "norm_query", "norm_2": "norm_context", "norm_3": None}
_BLOCK_RE = re.compile(r"(?P<mod>norm_\d|norm|attn_1\.linear_[qkv]|attn_1\.proj|mlp\.fc[12])\.(?P<p>weight|bias)")
_ENCODER_BLOCKS = {
    "rgb_FSAM.rgb_FSAM.": ("encoder.rgb_self.", _FSAM),
    "pts_FSAM.pts_FSAM.": ("encoder.points_self.", _FSAM),
    "pts_to_rgb1.pts_to_rgb_FCAM1.": ("encoder.rgb_cross.", _FCAM),
    "rgb_to_pts1.rgb_to_pts_FCAM1.": ("encoder.points_cross.", _FCAM),
}
_RULES: tuple[tuple[re.Pattern[str], Any], ...] = (
    (re.compile(r"rgb_cam_extractor\.(?P<rest>.+)"), lambda m: f"encoder.rgb_backbone.{m['rest']}"),
    (
        re.compile(r"pts_mlp\.(?P<t>stn|fstn)\.(?P<kind>conv|fc)(?P<n>[123])\.(?P<p>weight|bias)"),
        lambda m: "encoder.pointnet.{}.{}s.{}.{}".format(
            "input_tnet" if m["t"] == "stn" else "feature_tnet", m["kind"], int(m["n"]) - 1, m["p"]
        ),
    ),
    (re.compile(r"pts_mlp\.conv1\.(?P<p>weight|bias)"), lambda m: f"encoder.pointnet.stem.{m['p']}"),
    (
        re.compile(r"pts_mlp\.conv(?P<n>[234])\.(?P<p>weight|bias)"),
        lambda m: f"encoder.pointnet.layers.{int(m['n']) - 2}.{m['p']}",
    ),
    (re.compile(r"time_cond\.time_mlp\.1\.(?P<p>weight|bias)"), lambda m: f"time_embed.linear.{m['p']}"),
    (
        re.compile(r"pose_(?P<x>[stR])_mlp\.pose_(?P=x)_mlp\.(?P<n>[02])\.(?P<p>weight|bias)"),
        lambda m: f"denoisers.{_PART[m['x']]}.embed.layers.{int(m['n']) // 2}.{m['p']}",
    ),
    (
        re.compile(r"pose_(?P<x>[stR])_condition_concat(?P<n>\d+)\.concat\.(?P<p>weight|bias)"),
        lambda m: f"denoisers.{_PART[m['x']]}.skips.{int(m['n'])}.{m['p']}",
    ),
    (
        re.compile(
            r"pose_(?P<x>[stR])_decoder\.(size|translation|rotation)_estimator\.(?P<n>[024])\.(?P<p>weight|bias)"
        ),
        lambda m: f"denoisers.{_PART[m['x']]}.head.layers.{int(m['n']) // 2}.{m['p']}",
    ),
)
_DENOISER_BLOCK_RE = re.compile(r"denoise_(?P<x>[stR])_net_FCAM(?P<n>\d+)\.denoise_net_FCAM12\.(?P<rest>.+)")
# Official Conv1d(k=1) weights (out, in, 1) that we hold as Linear weights (out, in).
_CONV1D_RE = re.compile(r"pts_mlp\.(?:(?:stn|fstn)\.)?conv\d\.weight")


def _map_block(rest: str, table: Mapping[str, str | None], prefix: str, key: str) -> str | None:
    m = _BLOCK_RE.fullmatch(rest)
    if m is None or m["mod"] not in table:
        raise KeyError(key)
    ours = table[m["mod"]]
    return None if ours is None else f"{prefix}{ours}.{m['p']}"


def map_key(official_key: str) -> str | None:
    """Our ``state_dict`` key for an official one, or ``None`` for an unused LayerNorm (dropped).

    Raises ``KeyError(official_key)`` for a key that no rule knows.
    """
    for src, (dst, table) in _ENCODER_BLOCKS.items():
        if official_key.startswith(src):
            return _map_block(official_key[len(src) :], table, dst, official_key)
    m = _DENOISER_BLOCK_RE.fullmatch(official_key)
    if m is not None:
        prefix = f"denoisers.{_PART[m['x']]}.blocks.{int(m['n']) - 1}."
        return _map_block(m["rest"], _FSAM, prefix, official_key)
    for pattern, fmt in _RULES:
        m = pattern.fullmatch(official_key)
        if m is not None:
            return fmt(m)
    raise KeyError(official_key)


def convert_tensor(official_key: str, tensor: torch.Tensor) -> torch.Tensor:
    """The official tensor in our layout (a view: 1x1 Conv1d weights lose their kernel axis)."""
    if _CONV1D_RE.fullmatch(official_key):
        if tensor.ndim != 3 or tensor.shape[-1] != 1:
            raise ValueError(f"{official_key}: expected a 1x1 Conv1d weight (out, in, 1), got {tuple(tensor.shape)}")
        return tensor.squeeze(-1)
    return tensor


def build_meta_model(config: ModelConfig | None = None) -> nn.Module:
    """The network (default: ``paper`` preset) on the meta device: shapes and keys, no memory."""
    from monodiff9d.model.network import MonoDiff9DNet

    with torch.device("meta"):
        return MonoDiff9DNet(config or ModelConfig.preset("paper"))


def _expected_shapes(config: ModelConfig | None) -> dict[str, torch.Size]:
    return {k: v.shape for k, v in build_meta_model(config).state_dict().items()}


def _problems_message(what: str, missing: list[str], unexpected: list[str], mismatched: list[str]) -> str:
    lines = [f"{what}: the official state_dict does not match the paper preset"]
    for name, items in (("missing", missing), ("unexpected", unexpected), ("shape mismatch", mismatched)):
        if items:
            shown = ", ".join(items[:8]) + (f", ... ({len(items)} in all)" if len(items) > 8 else "")
            lines.append(f"  {name}: {shown}")
    return "\n".join(lines)


def _mapped_entries(
    items: Iterable[tuple[str, torch.Tensor]], expected: Mapping[str, torch.Size], what: str
) -> Iterator[tuple[str, torch.Tensor]]:
    """Yield ``(our key, converted tensor)`` for each official entry that maps onto an expected key with the
    expected shape, each key once. After the last item, raises ``ValueError`` listing every missing,
    unexpected and mis-shaped entry (so a consumer must exhaust it)."""
    seen: set[str] = set()
    unexpected: list[str] = []
    mismatched: list[str] = []
    for key, tensor in items:
        if not isinstance(tensor, torch.Tensor):
            raise ValueError(f"{what}: entry {key!r} is a {type(tensor).__name__}, not a tensor")
        try:
            ours = map_key(key)
        except KeyError:
            unexpected.append(key)
            continue
        if ours is None:
            continue
        t = convert_tensor(key, tensor)
        if ours not in expected:
            unexpected.append(key)
        elif ours in seen:
            unexpected.append(f"{key} (duplicate of {ours})")
        elif t.shape != expected[ours]:
            mismatched.append(f"{key} {tuple(tensor.shape)} (-> {ours}, expected {tuple(expected[ours])})")
            seen.add(ours)
        else:
            seen.add(ours)
            yield ours, t
    missing = sorted(set(expected) - seen)
    if missing or unexpected or mismatched:
        raise ValueError(_problems_message(what, missing, unexpected, mismatched))


def official_to_ours(
    state_dict: Mapping[str, torch.Tensor], config: ModelConfig | None = None, *, what: str = "official_to_ours"
) -> dict[str, torch.Tensor]:
    """Map an official ``state_dict`` onto ours (``paper`` preset unless ``config`` says otherwise).

    Renames keys, drops the unused LayerNorms and reshapes the PointNet Conv1d weights (views, no
    copies). Raises ``ValueError`` listing every missing, unexpected and mis-shaped entry.
    """
    return dict(_mapped_entries(state_dict.items(), _expected_shapes(config), what))


@torch.no_grad()
def load_official_weights(model: nn.Module, items: Iterable[tuple[str, torch.Tensor]]) -> None:
    """Copy official ``(key, tensor)`` pairs into ``model`` one at a time (strict: every entry once).

    The streaming twin of :func:`official_to_ours` + ``load_state_dict(strict=True)``: the same
    mapping, without holding a second copy of the weights.
    """
    own = model.state_dict()
    for ours, t in _mapped_entries(items, {k: v.shape for k, v in own.items()}, "load_official_weights"):
        own[ours].copy_(t)


_WRAPPER_KEYS = ("model", "state_dict", "model_state_dict", "net", "network")


def unwrap_state_dict(obj: Any, source: str = "checkpoint") -> dict[str, torch.Tensor]:
    """The state_dict inside a loaded checkpoint: unwraps ``{'model': ...}``-style dicts, strips ``module.``."""
    for _ in range(3):
        if not isinstance(obj, Mapping):
            raise ValueError(f"{source}: expected a dict (a state_dict or a wrapper), got {type(obj).__name__}")
        if obj and all(isinstance(v, torch.Tensor) for v in obj.values()):
            break
        inner = next((obj[k] for k in _WRAPPER_KEYS if isinstance(obj.get(k), Mapping)), None)
        if inner is None:
            raise ValueError(
                f"{source}: no state_dict found (not all values are tensors and none of the keys "
                f"{list(_WRAPPER_KEYS)} holds one; top-level keys: {sorted(map(str, obj))[:10]})"
            )
        obj = inner
    else:
        raise ValueError(f"{source}: no state_dict found within three levels of wrapping")
    sd = {str(k): v for k, v in obj.items()}
    # DataParallel / DistributedDataParallel wrap the model as `.module`.
    while sd and all(k.startswith("module.") for k in sd):
        sd = {k[len("module.") :]: v for k, v in sd.items()}
    return sd


def load_official_checkpoint(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """Load the authors' ``.pth`` (e.g. ``epoch_300.pth``) safely and return its model state_dict.

    Uses ``torch.load(weights_only=True)``: no arbitrary code runs. The file may hold the bare
    state_dict or wrap it (``{'model': ..., 'optimizer': ..., 'meta': ...}`` as gorilla's
    ``save_checkpoint`` writes), with or without DataParallel's ``module.`` prefixes.
    """
    # mmap: the optimizer state that training checkpoints also carry (twice the model's size for
    # Adam) is never read into memory.
    obj = safe_torch_load(path, mmap=True)
    return unwrap_state_dict(obj, source=str(path))


# --- deterministic spec weights (../shared/golden/WEIGHTS_SPEC.md) -----------------------------------


@dataclass(frozen=True)
class ManifestEntry:
    """One official state_dict entry: position ``index`` in ``state_dict()`` order, key, shape, dtype."""

    index: int
    key: str
    shape: tuple[int, ...]
    dtype: str

    @property
    def numel(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))


def read_manifest(path: str | os.PathLike[str]) -> list[ManifestEntry]:
    """The entries of ``model_manifest.json``, in order (checked: indices are 0..n-1)."""
    data = json.loads(Path(path).read_text())
    entries = [ManifestEntry(int(e["index"]), e["key"], tuple(e["shape"]), e["dtype"]) for e in data["entries"]]
    if [e.index for e in entries] != list(range(len(entries))):
        raise ValueError(f"{path}: entry indices are not 0..{len(entries) - 1} in order")
    return entries


Scheme = Literal["W1", "W2"]

_SM1, _SM2, _SM3 = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)


def _splitmix_unit(i: int, n: int) -> np.ndarray:
    """W2's hash ``r`` in [-1, 1) (float64) for entry ``i``, elements ``j = 0..n-1`` (uint64, wrapping)."""
    z = np.arange(n, dtype=np.uint64) + np.uint64(i * 2**32 + 1)
    z *= _SM1
    z = (z ^ (z >> np.uint64(30))) * _SM2
    z = (z ^ (z >> np.uint64(27))) * _SM3
    z ^= z >> np.uint64(31)
    k = (z >> np.uint64(40)).astype(np.float64)
    return 2.0 * k / 2.0**24 - 1.0


def spec_values(entry: ManifestEntry, scheme: Scheme) -> np.ndarray:
    """The float64 values (before the float32 cast) of one float entry under W1 or W2, flat."""
    i, n, key = entry.index, entry.numel, entry.key
    rank1_weight = len(entry.shape) == 1 and key.endswith(".weight")
    if scheme == "W1":
        j = np.arange(n, dtype=np.float64)
        if key.endswith("running_mean"):
            return 0.01 * np.cos(0.3 * j + float(i))
        s = np.sin(0.7 * j + 1.3 * i)
        if key.endswith("running_var"):
            return 1.0 + 0.5 * s**2
        return 1.0 + 0.1 * s if rank1_weight else 0.02 * s
    if scheme == "W2":
        r = _splitmix_unit(i, n)
        if len(entry.shape) >= 2:
            fan_in = int(np.prod(entry.shape[1:], dtype=np.int64))
            return r * np.sqrt(3.0 / fan_in)
        if key.endswith("running_var"):
            return 1.0 + 0.5 * r**2
        if key.endswith("running_mean"):
            return 0.1 * r
        return 1.0 + 0.1 * r if rank1_weight else 0.02 * r
    raise ValueError(f"unknown weight scheme {scheme!r}; expected 'W1' or 'W2'")


def spec_tensor(entry: ManifestEntry, scheme: Scheme) -> torch.Tensor:
    """One entry's tensor under the scheme: integer entries are 0, float ones float32 of :func:`spec_values`."""
    if entry.dtype.startswith("int"):
        return torch.zeros(entry.shape, dtype=getattr(torch, entry.dtype))
    if entry.dtype != "float32":
        raise ValueError(f"{entry.key}: unsupported dtype {entry.dtype!r}")
    return torch.from_numpy(spec_values(entry, scheme).astype(np.float32).reshape(entry.shape))


def spec_weights(manifest: Iterable[ManifestEntry], scheme: Scheme) -> Iterator[tuple[str, torch.Tensor]]:
    """``(official key, tensor)`` for every manifest entry under W1 or W2, generated one at a time."""
    for entry in manifest:
        yield entry.key, spec_tensor(entry, scheme)
