"""Where the release weights are found, and what happens when one is missing."""

from __future__ import annotations

from pathlib import Path

import pytest

from monodiff9d.release import (
    RELEASE_FILES,
    WEIGHTS_ENV,
    release_weight,
    weights_dir,
    with_release_checkpoint,
)

REPO = Path(__file__).resolve().parents[1]


def test_the_checkout_folder_is_the_default(monkeypatch):
    monkeypatch.delenv(WEIGHTS_ENV, raising=False)
    assert weights_dir() == REPO / "weights"


def test_the_environment_names_another_folder(release_weights):
    assert weights_dir() == release_weights
    for kind, name in RELEASE_FILES.items():
        assert release_weight(kind) == release_weights / name


def test_a_missing_file_says_where_and_how_to_make_it(tmp_path, monkeypatch):
    monkeypatch.setenv(WEIGHTS_ENV, str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"pose_model\.pt: the release pose weights are missing.*make weights"):
        release_weight("pose")
    with pytest.raises(ValueError, match="kind: expected one of"):
        release_weight("pointnet")


def test_only_the_release_backend_gets_the_release_checkpoint(release_weights):
    opts = with_release_checkpoint("depth", "synthetic-trained", {"device": "cpu"})
    assert opts == {"device": "cpu", "checkpoint": str(release_weights / "depth_net.pt")}
    given = {"checkpoint": "mine.pt"}
    assert with_release_checkpoint("depth", "synthetic-trained", given) == given
    assert with_release_checkpoint("segmenter", "maskrcnn", {}) == {}
    # pairs, as argparse collects KEY=VALUE options
    assert with_release_checkpoint("segmenter", "synthetic-trained", [("score_threshold", 0.3)])["checkpoint"] == str(
        release_weights / "segmenter.pt"
    )
