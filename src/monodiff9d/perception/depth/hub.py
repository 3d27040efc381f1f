"""Finding a Hugging Face model's files on this machine, never on the network: a local folder as given, or a hub id
(``org/name``) looked up in the offline hub cache.

The cache is the one ``huggingface_hub`` fills (``hf download``), laid out as::

    <cache>/models--<org>--<name>/
        refs/<branch or tag>          # a text file holding the commit hash
        snapshots/<commit>/<file>     # the repository's files (links into blobs/)
        blobs/<hash>

:func:`hub_cache_dir` says where the cache is, :func:`resolve_model_folder` turns a folder or hub id into the
folder holding the files. Nothing here imports ``huggingface_hub`` or downloads anything, whatever
``HF_HUB_OFFLINE`` says.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

from monodiff9d.environment import hf_hub_cache_dir

__all__ = ["hub_cache_dir", "is_hub_id", "resolve_model_folder"]

_COMMIT = re.compile(r"[0-9a-f]{40}")
_HUB_ID = re.compile(r"[A-Za-z0-9][\w.-]*/[\w.-]+")


def hub_cache_dir(cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """The Hugging Face hub cache folder: ``cache_dir`` if given (``~`` expanded), else the one the environment
    names, :func:`monodiff9d.environment.hf_hub_cache_dir` (``HF_HUB_CACHE``, else ``HF_HOME/hub``, ..., read at
    each call), the folder ``monodiff9d env`` lists."""
    return Path(cache_dir).expanduser() if cache_dir is not None else hf_hub_cache_dir()


def is_hub_id(model: str) -> bool:
    """Whether ``model`` has the shape of a hub id, ``org/name`` (letters, digits, ``_``, ``.``, ``-``; the org
    not starting with a dot, so ``./x`` and ``../x`` are paths)."""
    return bool(_HUB_ID.fullmatch(model)) and not model.startswith(".")


def resolve_model_folder(
    model: str | os.PathLike[str], cache_dir: str | os.PathLike[str] | None, revision: str, what: str
) -> tuple[Path, dict[str, Any]]:
    """The folder holding the model files, and how it was found (for the metadata: ``model_path``, and for a hub
    id also ``hub_id``, ``revision``, ``commit``).

    A path to an existing folder is used as is; a hub id (``org/name``) that is not a folder is looked up in the
    offline cache (:func:`hub_cache_dir` of ``cache_dir``): ``<cache>/models--org--name/refs/<revision>`` names
    the commit whose files lie in ``snapshots/<commit>/`` (a 40-hex-digit ``revision`` is that commit itself).
    The folder's contents are not checked here.

    Raises:
        FileNotFoundError: ``model`` is a file, a missing folder, or a hub id the cache lacks (no repository,
            revision or snapshot); the message starts with ``what`` and says how to provide the files.
    """
    text = os.fspath(model)
    path = Path(text).expanduser()
    if path.is_dir():
        return path, {"model_path": str(path)}
    if path.exists():
        raise FileNotFoundError(
            f"{what}: model={text!r} is a file; expected a folder with config.json and model.safetensors "
            "(what save_pretrained writes) or a hub id in the offline Hugging Face cache"
        )
    if not is_hub_id(text):
        raise FileNotFoundError(
            f"{what}: model folder {str(path)!r} does not exist; expected a folder with config.json and "
            "model.safetensors (+ preprocessor_config.json) or a hub id such as 'facebook/dpt-dinov2-large-nyu'"
        )
    snapshot, commit = _cached_snapshot(text, hub_cache_dir(cache_dir), revision, what)
    return snapshot, {"model_path": str(snapshot), "hub_id": text, "revision": revision, "commit": commit}


def _cached_snapshot(hub_id: str, cache: Path, revision: str, what: str) -> tuple[Path, str]:
    """The snapshot folder of ``hub_id`` at ``revision`` in ``cache``, and its commit hash."""
    repo = cache / ("models--" + hub_id.replace("/", "--"))
    hint = (
        f"nothing is downloaded: put the repository's files (config.json, model.safetensors, "
        f"preprocessor_config.json) in a folder and pass model=<folder>, or fill the cache where there is internet "
        f"(`hf download {hub_id}`) and point HF_HUB_CACHE or HF_HOME at it"
    )
    if not repo.is_dir():
        raise FileNotFoundError(
            f"{what}: model={hub_id!r} is neither a folder nor a hub id in the offline Hugging Face cache "
            f"{str(cache)!r} (no {repo.name}/); {hint}"
        )
    if _COMMIT.fullmatch(revision):
        commit = revision
    else:
        ref = repo / "refs" / revision
        if not ref.is_file():
            raise FileNotFoundError(
                f"{what}: hub id {hub_id!r} is in the cache {str(cache)!r} but has no revision {revision!r} "
                f"({ref} is missing); {hint}"
            )
        commit = ref.read_text().strip()
    snapshot = repo / "snapshots" / commit
    if not snapshot.is_dir():
        raise FileNotFoundError(
            f"{what}: hub id {hub_id!r} revision {revision!r} points at commit {commit} but {snapshot} is missing; "
            f"{hint}"
        )
    return snapshot, commit
