"""The one config base every training run shares: :class:`RunConfig`.

A run's config is a frozen dataclass read from a YAML file with dotted ``--set`` overrides
(:meth:`RunConfig.load`), checked field by field against its annotations (the error names the key), written into
every checkpoint (:meth:`RunConfig.to_dict`) and built back from it (:meth:`RunConfig.from_dict`). The base holds
what the harness (:mod:`monodiff9d.training.loop`) reads — the output folder, the step counts and periods, the seed,
the device and threads, TensorBoard and autocast — and the checks they need; each network's config
(:class:`~monodiff9d.training.pose.PoseTrainConfig`, :class:`~monodiff9d.training.depth.DepthTrainConfig`,
:class:`~monodiff9d.training.segmenter.SegmenterTrainConfig`) adds its own fields, nested sections
(:attr:`RunConfig.SECTIONS`) and checks (:meth:`RunConfig.check`).

:class:`FrameSetConfig` adds the frames of one NOCS-layout dataset (a training split and a validation split under a
root that defaults to ``$MONODIFF9D_DATA``), which the depth and segmenter runs share.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from monodiff9d.config_check import check_types
from monodiff9d.data.frames import DATA_ENV
from monodiff9d.devices import check_device_name
from monodiff9d.io import read_yaml_config

C = TypeVar("C", bound="RunConfig")


def section(cls: type, d: Mapping[str, Any] | None, name: str) -> Any:
    """The dataclass ``cls`` from the mapping ``d`` (a config section): unknown keys name the section and list the
    known ones; YAML lists become tuples."""
    d = dict(d or {})
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"unknown {name} key(s) {unknown}; expected some of {sorted(known)}")
    return cls(**{k: _tuples(v) for k, v in d.items()})


def _tuples(v: Any) -> Any:
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


@dataclass(frozen=True)
class RunConfig:
    """What every training run has (the harness reads these fields).

    Attributes:
        out_dir: the run's folder (logs, checkpoints, the weights file).
        max_steps: optimisation steps of the whole run (a resumed run continues to it).
        log_every: the period of the CSV / TensorBoard rows, in steps (and the last step).
        ckpt_every: the period of the resumable checkpoints, in steps (and the last step).
        val_every: the period of the validation, in steps (and the last step); None: no validation.
        seed: the initialisation, the data draws, the augmentations and the noise (a run is a function of it).
        device: ``cpu``, ``cuda``, ``cuda:N`` or ``mps``; None: CUDA when available, else the CPU.
        threads: torch's CPU threads for the run (``torch.set_num_threads``); None: torch's default.
        tensorboard: also log to ``out_dir/tensorboard``.
        amp: bfloat16 (float16 where bfloat16 is missing) autocast on CUDA.
        cpu_amp: bfloat16 autocast on the CPU (fast with AMX / AVX512-BF16, slower without).
    """

    out_dir: str = "runs/run"
    max_steps: int = 1000
    log_every: int = 20
    ckpt_every: int = 500
    val_every: int | None = None
    seed: int = 0
    device: str | None = None
    threads: int | None = None
    tensorboard: bool = True
    amp: bool = False
    cpu_amp: bool = False

    #: Nested sections: field name -> builder from the section's mapping (a preset may be named there).
    SECTIONS: ClassVar[Mapping[str, Callable[[Mapping[str, Any]], Any]]] = {}
    #: What a config file of this class is, for errors about the file.
    WHAT: ClassVar[str] = "YAML training config"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # a list (YAML has no tuples) is the tuple a field holds
            if isinstance(getattr(self, f.name), list):
                object.__setattr__(self, f.name, _tuples(getattr(self, f.name)))
        check_types(self, "")  # every field against its annotation, the key named (seed: x, lr: '1e-3', ...)
        for name in ("max_steps", "log_every", "ckpt_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        for name in ("val_every", "threads"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"{name}: expected a positive integer or null, got {v}")
        if self.seed < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {self.seed}")
        check_device_name(self.device, "device")
        self.check()

    def check(self) -> None:
        """The checks of a subclass's own fields (``ValueError`` naming the key); called after the base's."""

    def to_dict(self) -> dict[str, Any]:
        """Plain dicts and values (what a checkpoint stores and :meth:`from_dict` reads)."""
        return dataclasses.asdict(self)

    def replace(self: C, **changes: Any) -> C:
        return dataclasses.replace(self, **changes)

    def resolved(self: C, environ: Mapping[str, str] | None = None) -> C:
        """A copy with defaults that depend on the environment filled in (data roots from ``$MONODIFF9D_DATA``);
        what the run actually uses and records. The base has none."""
        return self

    @classmethod
    def from_dict(cls: type[C], d: Mapping[str, Any], source: str = "<config>") -> C:
        """Build from plain dicts (a YAML file, a checkpoint's ``config``); unknown keys are an error naming them.

        Raises:
            ValueError: ``{source}: ...`` naming the key that is unknown or does not fit.
        """
        d = dict(d)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown top-level key(s) {unknown}; expected some of {sorted(known)}")
        try:
            for name, build in cls.SECTIONS.items():
                if name in d:
                    value = d[name]
                    if value is not None and not isinstance(value, Mapping):
                        raise ValueError(f"{name}: expected a section (a mapping), got {value!r:.60}")
                    d[name] = build(dict(value or {}))
            return cls(**d)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: {e}") from e

    @classmethod
    def load(cls: type[C], path: str | os.PathLike[str], overrides: Mapping[str, Any] | None = None) -> C:
        """Read a YAML config; ``overrides`` (dotted keys, e.g. ``{'optim.lr_max': 1e-3}``) win over the file.

        Raises:
            FileNotFoundError: no such file.
            ValueError: invalid YAML, an unknown key, a value that does not fit (the message names the file and key).
        """
        defaults = cls().to_dict()
        d = read_yaml_config(path, overrides, cls.WHAT, defaults=defaults)
        return cls.from_dict(d, source=str(path))


def data_root(root: str | None, environ: Mapping[str, str] | None = None) -> str | None:
    """``root``, or ``$MONODIFF9D_DATA`` when it is None (None when that is unset too), made absolute (so checkpoints
    record the folder used)."""
    env = (os.environ if environ is None else environ).get(DATA_ENV) or None
    root = root if root is not None else env
    return None if root is None else str(Path(root).expanduser().resolve())


@dataclass(frozen=True)
class FrameSetConfig(RunConfig):
    """A run on the frames of one NOCS-layout dataset (the depth and segmenter runs).

    Attributes:
        data_root: the dataset root (None: ``$MONODIFF9D_DATA``).
        dataset, split: the training frames (``synthetic``: the project's generated scenes).
        max_frames: an evenly spaced subset of the training frames (None: all).
        val_root: the validation root (None: ``data_root``).
        val_dataset, val_split: the validation frames; either None: no validation.
        val_frames: an evenly spaced subset of the validation frames (None: all).
        batch_size: images a step (a rank's, under DDP).
    """

    data_root: str | None = None
    dataset: str = "synthetic"
    split: str = "train"
    max_frames: int | None = None
    val_root: str | None = None
    val_dataset: str | None = "synthetic"
    val_split: str | None = "val"
    val_frames: int | None = 20
    batch_size: int = 2

    def check(self) -> None:
        if self.batch_size < 1:
            raise ValueError(f"batch_size: expected a positive integer, got {self.batch_size}")
        for name in ("max_frames", "val_frames"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"{name}: expected a positive integer or null, got {v}")

    @property
    def has_validation(self) -> bool:
        """Whether the run validates: a validation split, and a period."""
        return self.val_dataset is not None and self.val_split is not None and self.val_every is not None

    def resolved(self: C, environ: Mapping[str, str] | None = None) -> C:
        """A copy with a null ``data_root`` taken from ``$MONODIFF9D_DATA`` and a null ``val_root`` from
        ``data_root``, both absolute."""
        root = data_root(self.data_root, environ)
        val = data_root(self.val_root, {}) if self.val_root is not None else root
        return self.replace(data_root=root, val_root=val)
