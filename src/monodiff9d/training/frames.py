"""What the runs on the frames of one NOCS-layout dataset share (the depth network's and the segmenter's): their
training and validation frames, read once from the config (:class:`~monodiff9d.training.config.FrameSetConfig`),
and the part of the weights' provenance that says which data they were.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from monodiff9d.data.frames import DATA_ENV, FrameRef
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.subsets import evenly_spaced
from monodiff9d.training.config import FrameSetConfig
from monodiff9d.training.loop import TrainingTask


def dataset_frames(root: str | None, dataset: str, split: str, key: str = "data_root") -> list[FrameRef]:
    """The frames of ``dataset``/``split`` under ``root``; a null root is an error naming ``key``."""
    if root is None:
        raise ValueError(f"{key}: no dataset root; set {key} (or ${DATA_ENV})")
    return nocs_frames(root, dataset, split)


class FrameSetTraining(TrainingTask):
    """A task on a :class:`~monodiff9d.training.config.FrameSetConfig` run: :attr:`frames` (``max_frames`` of the
    training split, evenly spaced) and :attr:`val_frames` (``val_frames`` of the validation split, when the run
    validates; else none).

    Args:
        config: the run.
        frames, val_frames: the frames to use instead of the config's splits (subsets are still taken).

    Raises:
        ValueError: no root (naming ``data_root`` / ``val_root``), or no training frame under it.
    """

    config: FrameSetConfig

    def __init__(
        self,
        config: FrameSetConfig,
        frames: Sequence[FrameRef] | None = None,
        val_frames: Sequence[FrameRef] | None = None,
    ) -> None:
        super().__init__(config)
        cfg = self.config
        if frames is None:
            frames = dataset_frames(cfg.data_root, cfg.dataset, cfg.split, "data_root")
        self.frames = [frames[i] for i in evenly_spaced(len(frames), cfg.max_frames)]
        if not self.frames:
            raise ValueError(f"data_root: no {cfg.dataset}/{cfg.split} frames under {cfg.data_root}")
        if val_frames is None and cfg.has_validation:
            val_frames = dataset_frames(cfg.val_root, cfg.val_dataset, cfg.val_split, "val_root")
        self.val_frames = [val_frames[i] for i in evenly_spaced(len(val_frames), cfg.val_frames)] if val_frames else []

    def provenance(self) -> dict[str, Any]:
        """The data: root, dataset, split, frame count and images a step."""
        cfg = self.config
        return {
            "data_root": cfg.data_root,
            "dataset": cfg.dataset,
            "split": cfg.split,
            "frames": len(self.frames),
            "batch_size": cfg.batch_size,
        }
