"""One rule for every command that writes an output folder.

* A new or empty folder is used as is.
* A folder that is not empty is refused with an error naming it, unless ``force`` is given (the
  CLI's ``--force``): then it is replaced, but only if a monodiff9d command wrote it (it holds
  :data:`MARKER`). A folder monodiff9d did not write is never deleted, whatever the flags: a typo in
  ``--out ~`` must not cost a home directory.
* Commands that resume by design say so instead: ``synth`` completes a split made with the same
  parameters, ``train --resume`` continues a run, ``depth precompute`` skips complete frames, and
  ``demo`` reuses steps whose inputs are unchanged.

Two ways to write under the rule:

* :func:`staged_output_dir` (``predict``, ``evaluate``, ``evaluate-results``): the command fills a
  hidden sibling folder, and only when it finishes is the sibling put in the target's place. An
  error or Ctrl-C leaves the previous output untouched and nothing half-written; the output is
  exactly this run's.
* :func:`claim_output_dir` (``train``, ``train-depth``, ``train-segmenter``: they write as they go,
  so that a checkpoint survives a crash): checks the rule, removes a forced folder's old contents
  and marks the folder as monodiff9d's.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

#: The file a monodiff9d command leaves in each output folder it writes (what ``--force`` may replace).
MARKER = ".monodiff9d-output"


def _listing(path: Path, limit: int = 3) -> str:
    names = sorted(p.name for p in path.iterdir() if p.name != MARKER)
    shown = ", ".join(names[:limit]) + (f" and {len(names) - limit} more" if len(names) > limit else "")
    return shown


def is_monodiff9d_output(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a folder a monodiff9d command wrote (it holds :data:`MARKER`)."""
    return (Path(path) / MARKER).is_file()


def check_output_dir(path: str | os.PathLike[str], *, force: bool, flag: str = "--out") -> bool:
    """Apply the rule to ``path`` without changing anything.

    Returns:
        True when ``path`` holds an earlier output that ``force`` allows replacing; False when it is
        missing or empty.
    Raises:
        NotADirectoryError: ``path`` is a file.
        FileExistsError: ``path`` is not empty and ``force`` is False, or ``force`` is True but
            monodiff9d did not write it. The message names ``flag`` and the folder.
    """
    p = Path(path)
    if not p.exists():
        return False
    if not p.is_dir():
        raise NotADirectoryError(f"{flag} {p}: exists and is not a folder")
    if not any(p.iterdir()):
        return False
    if not force:
        raise FileExistsError(
            f"{flag} {p}: exists and is not empty ({_listing(p)}); use --force to replace it, or another folder"
        )
    if not is_monodiff9d_output(p):
        raise FileExistsError(
            f"{flag} {p}: not a folder monodiff9d wrote (no {MARKER} in it); --force replaces only those, "
            "so choose a new or empty folder"
        )
    return True


def _mark(path: Path, command: str) -> None:
    from monodiff9d.io import atomic_write_text

    atomic_write_text(path / MARKER, f"written by monodiff9d {command}\n")


def claim_output_dir(path: str | os.PathLike[str], *, force: bool, command: str, flag: str = "--out") -> Path:
    """Make ``path`` this run's output folder for a command that writes as it goes.

    An earlier output is removed when ``force`` allows it (:func:`check_output_dir`); the folder is
    created and marked. Returns the folder.
    """
    p = Path(path)
    if check_output_dir(p, force=force, flag=flag):
        shutil.rmtree(p)
    p.mkdir(parents=True, exist_ok=True)
    _mark(p, command)
    return p


def mark_output_dir(path: str | os.PathLike[str], command: str) -> None:
    """Mark an existing folder as a monodiff9d output (for a resumed run that predates the marker)."""
    _mark(Path(path), command)


@contextmanager
def staged_output_dir(
    path: str | os.PathLike[str], *, force: bool, command: str, flag: str = "--out"
) -> Iterator[Path]:
    """Yield a fresh hidden sibling of ``path`` to fill; on success it replaces ``path``.

    The rule is checked before anything is written. On an exception (Ctrl-C included) the sibling is
    removed and ``path`` is left as it was.
    """
    target = Path(path).resolve()  # "." has no name to put a sibling beside
    check_output_dir(target, force=force, flag=flag)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(f".{target.name}.partial")
    old = target.with_name(f".{target.name}.old")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir()
    try:
        yield partial
        _mark(partial, command)
        shutil.rmtree(old, ignore_errors=True)
        if target.exists():
            target.rename(old)
        partial.rename(target)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)
