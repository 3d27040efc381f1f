"""One rule for every command that writes an output: a folder (``--out``, a training run's ``out_dir``) or a file
(``depth precompute --summary``, ``convert-official OUT``).

* A new or empty folder, or a missing file, is used as is.
* An existing output is refused with an error naming its option, unless ``force`` is given (the CLI's ``--force``):
  then it is replaced, but only if **the same command** wrote it. A folder records the command that wrote it in
  :data:`MARKER` (``written by monodiff9d train-depth``); a file records it inside (a JSON key, a weights file's
  provenance: see :func:`check_output_file`). Every command is its own: ``predict --force`` never replaces a
  ``train-depth`` run, ``train --force`` never a ``train-depth`` or ``train-segmenter`` one, and the error names the
  command that wrote it. An output monodiff9d did not write is never deleted, whatever the flags: a typo in
  ``--out ~`` must not cost a home directory.
* ``force`` never deletes an input of the run: a folder is not replaced while one of the run's input paths (its
  images, depth files, masks, checkpoints, configs, data roots: ``inputs``, see :func:`paths_named`) is the folder
  or lies in it, and a file option that names an input is refused.
* Names: an output name longer than the file system allows is an error naming the option; the hidden names this
  module stages under are derived so that they never make a legal output name illegal (:func:`hidden_sibling`).
* Commands that continue their own output by design say so instead: ``synth`` completes a split made with the same
  parameters, ``train --resume`` continues a run, ``depth precompute`` skips complete frames and replaces its own
  earlier summary, and ``demo`` reuses steps whose inputs are unchanged. ``synth``, ``train --resume`` and ``demo``
  too refuse a folder another command wrote (:func:`check_writer`), and a marker is never relabelled
  (:func:`mark_output_dir`).

Two ways to write a folder under the rule:

* :func:`staged_output_dir` (``predict``, ``evaluate``, ``evaluate-results``): the command fills a hidden sibling
  folder, and only when it finishes is the sibling put in the target's place. An error, Ctrl-C or SIGTERM (under
  :func:`monodiff9d.training.interrupt.raise_on_signals`, as the CLI runs every command) leaves the previous output
  untouched and nothing half-written; the output is exactly this run's.
* :func:`claim_output_dir` (``train``, ``train-depth``, ``train-segmenter``, ``demo --force``: they write as they
  go, so that a checkpoint survives a crash): checks the rule, removes a forced folder's old contents and marks the
  folder as this command's. A command validates its inputs before it claims, so a run that cannot start leaves no
  folder behind.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import signal
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

#: The file a monodiff9d command leaves in each output folder it writes: ``written by monodiff9d <command>``.
MARKER = ".monodiff9d-output"
_MARKER_TEXT = re.compile(r"written by monodiff9d ([^\n]+)")
#: The longest file name assumed where the file system does not say (Linux's and macOS's common limit).
NAME_MAX = 255


def _listing(path: Path, limit: int = 3) -> str:
    names = sorted(p.name for p in path.iterdir() if p.name != MARKER)
    shown = ", ".join(names[:limit]) + (f" and {len(names) - limit} more" if len(names) > limit else "")
    return shown


def marker_text(command: str) -> str:
    """What :data:`MARKER` holds in a folder ``command`` wrote (and what a file's ``written_by`` records)."""
    return f"written by monodiff9d {command}"


def parse_writer(text: object) -> str | None:
    """The command a marker text names (``'train-depth'`` from ``written by monodiff9d train-depth``); ``''`` for a
    text that names none (monodiff9d's, the command unknown); None when ``text`` is not a string."""
    if not isinstance(text, str):
        return None
    m = _MARKER_TEXT.search(text)
    return m[1].strip() if m else ""


def folder_writer(path: str | os.PathLike[str]) -> str | None:
    """The command that wrote folder ``path`` as its :data:`MARKER` records it; ``''`` when the marker names none;
    None when there is no marker (monodiff9d did not write the folder)."""
    marker = Path(path) / MARKER
    if not marker.is_file():
        return None
    try:
        return parse_writer(marker.read_text(errors="replace")[:1000])
    except OSError:
        return ""


def is_monodiff9d_output(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a folder a monodiff9d command wrote (it holds :data:`MARKER`)."""
    return folder_writer(path) is not None


def _who(writer: str) -> str:
    return f"monodiff9d {writer}" if writer else "another monodiff9d command"


# --- names ------------------------------------------------------------------------------------------------------


def name_max(folder: str | os.PathLike[str]) -> int:
    """The longest file name (bytes) the file system of ``folder`` (or of its nearest existing parent) allows."""
    p = Path(os.path.abspath(folder))
    while not os.path.isdir(p) and p != p.parent:  # os.path, not Path: a name too long is False here, not raised
        p = p.parent
    try:
        return int(os.pathconf(p, "PC_NAME_MAX"))
    except (OSError, ValueError, AttributeError):  # no pathconf (Windows) or no answer
        return NAME_MAX


def check_name(path: str | os.PathLike[str], flag: str) -> None:
    """Refuse an output path with a name the file system cannot hold, naming ``flag`` (the OS error would name only
    the path, and for a folder the hidden staging name, not the option to change).

    Raises:
        ValueError: a part of ``path`` is longer than the file system allows.
    """
    p = Path(os.path.abspath(path))
    limit = name_max(p.parent)
    for part in p.parts[1:]:
        size = len(os.fsencode(part))
        if size > limit:
            raise ValueError(
                f"{flag} {path}: the name {part[:20]}... is {size} bytes long; the file system allows {limit}"
            )


def hidden_sibling(target: str | os.PathLike[str], tag: str) -> Path:
    """The hidden sibling ``.<name>.<tag>`` of ``target`` a command stages under, always a legal name.

    For a name too long to take the dot and the tag, a shortened name with a hash of the whole one
    (``.<first 32 characters>~<hash>.<tag>``): still one name per target and the same on every run, so that an
    earlier run's leftover is found and cleared."""
    target = Path(target)
    name = f".{target.name}.{tag}"
    if len(os.fsencode(name)) <= name_max(target.parent):
        return target.with_name(name)
    digest = hashlib.sha256(os.fsencode(target.name)).hexdigest()[:16]
    return target.with_name(f".{target.name[:32]}~{digest}.{tag}")


# --- inputs -----------------------------------------------------------------------------------------------------


def _is_within(path: Path, folder: Path) -> bool:
    # Both as written (a link inside the folder is deleted with it) and resolved (the file a link points to).
    for a, b in ((os.path.abspath(path), os.path.abspath(folder)), (os.path.realpath(path), os.path.realpath(folder))):
        if a == b or a.startswith(b.rstrip(os.sep) + os.sep):
            return True
    return False


def _path_exists(text: str | os.PathLike[str]) -> bool:
    try:
        return os.path.lexists(text)
    except (OSError, ValueError):  # a NUL character, a name too long: not a path
        return False


def paths_named(values: Any, exclude: Iterable[str] = ()) -> list[Path]:
    """Every existing path that ``values`` name: its strings and path objects, searched through mappings (an
    ``argparse.Namespace``'s ``vars``, a config's ``to_dict``), lists and tuples; the keys of ``exclude`` (the
    output options themselves) at the top level are skipped.

    What a command reads is named by its arguments and its config (images, checkpoints, ``KEY=VALUE`` options with
    a path, data roots), so this is the list of inputs the output rule protects (``inputs`` of
    :func:`check_output_dir`). A word that happens to name a file too (``--camera real275`` beside a file called
    ``real275``) only ever makes a replacement be refused, never one happen."""
    skip = set(exclude)
    found: list[Path] = []

    def walk(v: Any) -> None:
        if isinstance(v, (str, os.PathLike)):
            if str(v) and _path_exists(v):
                found.append(Path(v))
        elif isinstance(v, Mapping):
            for x in v.values():
                walk(x)
        elif isinstance(v, (list, tuple)):
            for x in v:
                walk(x)

    if isinstance(values, Mapping):
        for key, v in values.items():
            if key not in skip:
                walk(v)
    else:
        walk(values)
    return found


def _refuse_inputs_within(folder: Path, inputs: Iterable[str | os.PathLike[str]], flag: str) -> None:
    for item in inputs:
        if _is_within(Path(item), folder):
            raise FileExistsError(
                f"{flag} {folder}: holds {item}, an input of this run; --force never deletes an input, so move it out "
                "or choose another folder"
            )


# --- folders ----------------------------------------------------------------------------------------------------


def check_output_dir(
    path: str | os.PathLike[str],
    *,
    force: bool,
    command: str,
    flag: str = "--out",
    inputs: Iterable[str | os.PathLike[str]] = (),
    alternatives: str = "use --force to replace it, or another folder",
) -> bool:
    """Apply the rule to ``path`` for ``command`` without changing anything.

    Args:
        force: the earlier output may be replaced (``--force``).
        command: the command that would write the folder (``predict``, ``train-depth``, ...).
        flag: the option that named ``path``, for the messages.
        inputs: the run's input paths; a folder that holds one is never replaced.
        alternatives: what the message for a non-empty folder without ``force`` suggests.
    Returns:
        True when ``path`` holds an earlier output of ``command`` that ``force`` allows replacing; False when it is
        missing or empty.
    Raises:
        ValueError: a name in ``path`` is too long for the file system.
        NotADirectoryError: ``path`` is a file.
        FileExistsError: ``path`` is not empty and ``force`` is False; or it holds the output of another command
            (or none monodiff9d wrote), or an input of the run. The message names ``flag`` and the folder.
    """
    p = Path(path)
    check_name(p, flag)
    if not p.exists():
        return False
    if not p.is_dir():
        raise NotADirectoryError(f"{flag} {p}: exists and is not a folder")
    if not any(p.iterdir()):
        return False
    writer = folder_writer(p)
    if writer is not None and writer != command:
        raise FileExistsError(
            f"{flag} {p}: holds the output of {_who(writer)}; --force replaces only an earlier {command} output, so "
            "choose another folder"
        )
    if not force:
        raise FileExistsError(f"{flag} {p}: exists and is not empty ({_listing(p)}); {alternatives}")
    if writer is None:
        raise FileExistsError(
            f"{flag} {p}: not a folder monodiff9d wrote (no {MARKER} in it); --force replaces only those, "
            "so choose a new or empty folder"
        )
    _refuse_inputs_within(p, inputs, flag)
    return True


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM wait: they are noted, and the first is raised again when the block ends
    (so the handler that was in place, e.g. :func:`~monodiff9d.training.interrupt.raise_on_signals`', acts on it
    then). For the few steps that must not stop half-way: emptying a folder and marking it, swapping a staged folder
    in. Main thread only (elsewhere nothing is deferred).

    Handlers, not a blocked signal mask: a process-directed signal that the main thread blocks is delivered to
    another thread (torch's, tqdm's), and Python then runs its handler in the main thread all the same."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    seen: list[int] = []

    def note(signum: int, frame: object) -> None:
        seen.append(signum)

    previous = {s: signal.signal(s, note) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            # None: a handler not installed from Python; the default is the best to give back.
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        if seen:
            signal.raise_signal(seen[0])


def _mark(path: Path, command: str) -> None:
    from monodiff9d.io import atomic_write_text

    atomic_write_text(path / MARKER, marker_text(command) + "\n")


def claim_output_dir(
    path: str | os.PathLike[str],
    *,
    force: bool,
    command: str,
    flag: str = "--out",
    inputs: Iterable[str | os.PathLike[str]] = (),
    alternatives: str = "use --force to replace it, or another folder",
) -> Path:
    """Make ``path`` this run's output folder for a command that writes as it goes.

    An earlier output of ``command`` is removed when ``force`` allows it (:func:`check_output_dir`); the folder is
    created and marked. Removing and marking happen with signals deferred, so an interrupted claim never leaves a
    half-emptied folder without its marker. Returns the folder.
    """
    p = Path(path)
    replace = check_output_dir(p, force=force, command=command, flag=flag, inputs=inputs, alternatives=alternatives)
    with signals_deferred():
        if replace:
            shutil.rmtree(p)
        p.mkdir(parents=True, exist_ok=True)
        _mark(p, command)
    return p


def check_writer(path: str | os.PathLike[str], command: str, flag: str = "--out") -> None:
    """Refuse a folder another command wrote (for a command that continues its own output: ``train --resume``,
    ``demo``); a folder without a marker passes (an output that predates it).

    Raises:
        FileExistsError: the folder's marker names another command.
    """
    writer = folder_writer(path)
    if writer is not None and writer != command:
        raise FileExistsError(
            f"{flag} {path}: holds the output of {_who(writer)}, not of {command}; choose another folder"
        )


def mark_output_dir(path: str | os.PathLike[str], command: str, flag: str = "--out") -> None:
    """Mark an existing folder as ``command``'s output (a resumed run that predates the marker; ``demo``'s folder).

    Raises:
        FileExistsError: another command's marker is there (:func:`check_writer`): a marker is never relabelled, or
            the next ``--force`` of this command would delete that command's output.
    """
    check_writer(path, command, flag)
    _mark(Path(path), command)


def _clear_leftover(path: Path, flag: str) -> None:
    """Remove what an earlier run that was killed (SIGKILL, a power cut) left under a staging name: an empty
    folder, or one with the marker. Anything else there is not monodiff9d's to delete."""
    if not os.path.lexists(path):
        return
    if path.is_dir() and not path.is_symlink() and (folder_writer(path) is not None or not any(path.iterdir())):
        shutil.rmtree(path)
        return
    raise FileExistsError(f"{flag}: {path} is in the way of the staging folder and monodiff9d did not write it")


@contextmanager
def staged_output_dir(
    path: str | os.PathLike[str],
    *,
    force: bool,
    command: str,
    flag: str = "--out",
    inputs: Iterable[str | os.PathLike[str]] = (),
) -> Iterator[Path]:
    """Yield a fresh hidden sibling of ``path`` to fill; on success it replaces ``path``.

    The rule is checked before anything is written. On an exception (Ctrl-C, or a signal under
    :func:`~monodiff9d.training.interrupt.raise_on_signals`, included) the sibling is removed and ``path`` is left
    as it was. The swap runs with signals deferred, and puts the earlier output back if it fails half-way.
    """
    check_output_dir(path, force=force, command=command, flag=flag, inputs=inputs)
    target = Path(path).resolve()  # "." has no name to put a sibling beside
    target.parent.mkdir(parents=True, exist_ok=True)
    partial, old = hidden_sibling(target, "partial"), hidden_sibling(target, "old")
    for leftover in (partial, old):
        _clear_leftover(leftover, flag)
    try:
        # Inside the try: a signal deferred here is raised when the block ends, and must remove the folder too (a
        # SIGTERM arriving just as the folder was made left it behind).
        with signals_deferred():
            partial.mkdir()
            _mark(partial, command)  # from the start: a leftover of a killed run is recognised as this module's
        yield partial
    except BaseException:
        with signals_deferred():
            shutil.rmtree(partial, ignore_errors=True)
        raise
    with signals_deferred():
        _swap(partial, target, old)


def _swap(partial: Path, target: Path, old: Path) -> None:
    moved = False
    try:
        if target.exists():
            moved = True  # before the rename: a failure after it must put the earlier output back
            target.rename(old)
        partial.rename(target)
    except BaseException:
        if moved and old.exists() and not target.exists():
            old.rename(target)
        shutil.rmtree(partial, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)


# --- files ------------------------------------------------------------------------------------------------------


def json_writer(path: str | os.PathLike[str], limit: int = 16 << 20) -> str | None:
    """The command a JSON file's ``written_by`` key names (:func:`marker_text`); None when the file is not a JSON
    object with one (or is larger than ``limit`` bytes: no output of ours is)."""
    import json

    try:
        p = Path(path)
        if p.stat().st_size > limit:
            return None
        d = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return parse_writer(d.get("written_by")) if isinstance(d, dict) else None


def check_output_file(
    path: str | os.PathLike[str],
    *,
    force: bool,
    command: str,
    flag: str,
    written_by: Callable[[Path], str | None],
    inputs: Iterable[str | os.PathLike[str]] = (),
    own_replaced: bool = False,
) -> bool:
    """Apply the rule to a file option (``--summary``, ``convert-official OUT``) without changing anything.

    Args:
        force: an earlier output of ``command`` may be replaced (``--force``).
        command: the command that would write the file.
        flag: the option that named ``path``, for the messages.
        written_by: the command that wrote an existing file, read from the file (``''``: monodiff9d, the command
            unknown; None: not monodiff9d's), e.g. :func:`json_writer`.
        inputs: the run's input paths; the file is never one of them.
        own_replaced: an earlier output of ``command`` is replaced without ``force`` (a command that resumes by
            design and rewrites its record, as ``depth precompute`` its summary).
    Returns:
        True when ``path`` is an earlier output that may be replaced; False when it is missing.
    Raises:
        ValueError: the name is too long for the file system.
        IsADirectoryError: ``path`` is a folder.
        FileExistsError: ``path`` is an input of the run, another command's output or a file monodiff9d did not
            write, or an earlier output of ``command`` without ``force``.
    """
    p = Path(path)
    check_name(p, flag)
    for item in inputs:
        if _is_within(p, Path(item)) and not Path(item).is_dir():  # the file itself (a folder input may hold it)
            raise FileExistsError(f"{flag} {p}: is an input of this run ({item}); choose another file")
    if not os.path.lexists(p):
        return False
    if p.is_dir():
        raise IsADirectoryError(f"{flag} {p}: is a folder; expected a file name")
    writer = written_by(p) if p.is_file() and not p.is_symlink() else None
    if writer is None:
        raise FileExistsError(
            f"{flag} {p}: exists and monodiff9d did not write it; --force replaces only an earlier {command} output, "
            "so choose another file"
        )
    if writer != command:
        raise FileExistsError(
            f"{flag} {p}: holds the output of {_who(writer)}; --force replaces only an earlier {command} output, so "
            "choose another file"
        )
    if not (force or own_replaced):
        raise FileExistsError(f"{flag} {p}: exists (an earlier {command} output); use --force to replace it")
    return True
