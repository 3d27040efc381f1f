"""Where the project's release weights live: the pose model, the synthetic-trained depth network and segmenter
(``weights/``, made by ``make weights``; ``weights/README.md`` says how and from what).

Light on purpose (no torch): the command-line defaults are computed from it at start-up, and the pipeline's
:meth:`~monodiff9d.pipeline.MonoDiff9DPipeline.from_pretrained` with no path reads it.
"""

from __future__ import annotations

import os
from pathlib import Path

WEIGHTS_ENV = "MONODIFF9D_WEIGHTS"
#: kind -> file name inside the weights folder.
RELEASE_FILES = {"pose": "pose_model.pt", "depth": "depth_net.pt", "segmenter": "segmenter.pt"}
#: kind -> how a command names another file of that kind.
_OPTION = {
    "pose": "--checkpoint PATH",
    "depth": "--depth-option checkpoint=PATH",
    "segmenter": "--segmenter-option checkpoint=PATH",
}


def weights_dir() -> Path:
    """``$MONODIFF9D_WEIGHTS`` when set; else ``weights/`` of the source checkout the package runs from (an editable
    install, as ``make`` sets up); else ``./weights``."""
    env = os.environ.get(WEIGHTS_ENV)
    if env:
        return Path(env)
    checkout = Path(__file__).resolve().parents[2] / "weights"
    return checkout if checkout.is_dir() else Path("weights")


def release_weight(kind: str) -> Path:
    """The release weights file of ``kind`` (``pose``, ``depth`` or ``segmenter``).

    Raises:
        ValueError: unknown ``kind``.
        FileNotFoundError: the file is not there, naming the path and how to make it or name another.
    """
    if kind not in RELEASE_FILES:
        raise ValueError(f"kind: expected one of {sorted(RELEASE_FILES)}, got {kind!r}")
    path = weights_dir() / RELEASE_FILES[kind]
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: the release {kind} weights are missing (run `make weights`, set ${WEIGHTS_ENV} to a folder "
            f"holding {RELEASE_FILES[kind]}, or pass {_OPTION[kind]})"
        )
    return path


#: The perception backend whose default ``checkpoint`` is the release file of its kind.
RELEASE_BACKEND = "synthetic-trained"


def with_release_checkpoint(kind: str, backend: str, options: dict[str, object]) -> dict[str, object]:
    """``options`` of a ``depth`` or ``segmenter`` ``backend``, with the release weights as ``checkpoint`` when the
    backend is :data:`RELEASE_BACKEND` and no checkpoint is given (a copy; other backends' options unchanged).

    Raises:
        FileNotFoundError: the release file is needed and missing (:func:`release_weight`).
    """
    options = dict(options)
    if backend == RELEASE_BACKEND and "checkpoint" not in options:
        options["checkpoint"] = str(release_weight(kind))
    return options
