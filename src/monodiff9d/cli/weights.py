"""Where the project's release weights live (the synthetic-trained depth network and segmenter, see ``weights/``).

Light on purpose (no torch): the command-line defaults are computed from it at start-up.
"""

from __future__ import annotations

import os
from pathlib import Path

WEIGHTS_ENV = "MONODIFF9D_WEIGHTS"
#: kind -> file name inside the weights folder.
RELEASE_FILES = {"depth": "depth_net.pt", "segmenter": "segmenter.pt"}


def weights_dir() -> Path:
    """``$MONODIFF9D_WEIGHTS`` when set; else ``weights/`` of the source checkout the package runs from (an editable
    install, as ``make`` sets up); else ``./weights``."""
    env = os.environ.get(WEIGHTS_ENV)
    if env:
        return Path(env)
    checkout = Path(__file__).resolve().parents[3] / "weights"
    return checkout if checkout.is_dir() else Path("weights")


def default_weight(kind: str) -> Path:
    """The release weights file of ``kind`` (``depth`` or ``segmenter``).

    Raises:
        FileNotFoundError: it is not there, naming the path and how to make it.
    """
    if kind not in RELEASE_FILES:
        raise ValueError(f"kind: expected one of {sorted(RELEASE_FILES)}, got {kind!r}")
    path = weights_dir() / RELEASE_FILES[kind]
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: the release {kind} weights are missing (run `make weights`, set ${WEIGHTS_ENV}, or pass "
            f"--{'depth' if kind == 'depth' else 'segmenter'}-option checkpoint=PATH)"
        )
    return path
