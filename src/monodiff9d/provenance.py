"""Where a weights file comes from: the code (git commit, package versions) and when it was written.

Every training run records :func:`provenance` in its checkpoints and weights files, beside its own config and seed,
so a released file says which commit, which library versions and which data made it.
"""

from __future__ import annotations

import importlib.metadata
import os
import subprocess
import time
from pathlib import Path
from typing import Any

#: The distributions whose versions a weights file records.
PROVENANCE_PACKAGES: tuple[str, ...] = ("monodiff9d", "torch", "torchvision")


def provenance() -> dict[str, Any]:
    """``{'git_commit', 'versions': {package: version}, 'saved_at'}`` of this process's code, now."""
    versions = {}
    for name in PROVENANCE_PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return {"git_commit": git_commit(), "versions": versions, "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def git_commit(path: str | os.PathLike[str] | None = None) -> str | None:
    """The commit of the git checkout holding ``path`` (default: this package), ``+dirty`` when tracked files
    have local changes; None outside a checkout or without git. Recorded in checkpoints as provenance."""
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "") if head else None
