"""The NOCS on-disk encodings (as in the REAL275/CAMERA25 files) and frame writing.

Per frame ``<scene>/<frame>_``:

``color.png``  8-bit RGB (a plain RGB PNG: OpenCV's ``imread`` gives BGR, as for the real data).
``depth.png``  16-bit grey, millimetres along the optical axis, 0 = no depth (the background, a sensor hole):
               the depth a sensor would give (noise, holes) when the config asks for sensor effects.
``depth_clean.png``  only then: the exact rendered depth, same encoding (the depth network's target).
``mask.png``   8-bit grey, instance ids 1..254, 255 = background.
``coord.png``  8-bit RGB NOCS map: file channels (R, G, B) = (x + 0.5, y + 0.5, 0.5 - z) * 255,
               so the NOCS readers' ``cv2.imread(...)[:, :, (2, 1, 0)] / 255``, ``z = 1 - z``,
               ``- 0.5`` give the NOCS point back; 0 off objects.
``meta.txt``   one ``instance_id class_id model_name`` line per visible instance.
``label.pkl``  the processed ground truth of SPD/DPDN (keys and dtypes of the real ``0004_label.pkl``).

All PNGs are written by Pillow with a fixed compression level and no metadata, so equal arrays
give byte-identical files.

``files.json`` is the frame's record, the generator's own file (no NOCS reader lists ``*_files.json``):
the files' sizes and sha256 digests, the labelled class ids and the frame's camera (``"intrinsics"``:
fx, fy, cx, cy in pixels, width, height; frames can have different cameras). It is written last, so a
frame is complete exactly when its record exists and every file it names matches it (:func:`verify_frame`).
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import pickle
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monodiff9d.geometry.camera import Intrinsics
from monodiff9d.io import atomic_write_bytes

#: The files every frame has.
FRAME_SUFFIXES: tuple[str, ...] = ("color.png", "depth.png", "mask.png", "coord.png", "meta.txt", "label.pkl")
#: Files a frame may have as well (the record says which it has).
OPTIONAL_SUFFIXES: tuple[str, ...] = ("depth_clean.png",)
#: The record of a frame, ``<frame>_files.json``: written after the frame's files, the frame's commit point.
RECORD_SUFFIX = "files.json"
_RECORD_FORMAT = "monodiff9d synth frame record 2"  # 2: optional files and the camera
_READ_FORMATS = ("monodiff9d synth frame record 1", _RECORD_FORMAT)


def depth_to_png_array(depth_m: np.ndarray) -> np.ndarray:
    """Metres (H, W) -> uint16 millimetres, rounded; values outside (0, 65.535] m become 0."""
    mm = np.round(np.nan_to_num(depth_m, nan=0.0) * 1000.0)
    mm[(mm <= 0) | (mm > 65535)] = 0
    return mm.astype(np.uint16)


def nocs_to_coord_array(nocs: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """NOCS points (H, W, 3) in [-0.5, 0.5] -> the coord PNG's (H, W, 3) uint8 file channels."""
    c = np.stack([nocs[..., 0] + 0.5, nocs[..., 1] + 0.5, 0.5 - nocs[..., 2]], axis=-1)
    out = np.clip(np.round(c * 255.0), 0, 255).astype(np.uint8)
    out[~valid] = 0
    return out


def coord_png_to_nocs(coord_rgb: np.ndarray) -> np.ndarray:
    """Inverse of :func:`nocs_to_coord_array` for file-order (R, G, B) uint8 -> NOCS float64 (H, W, 3)."""
    c = coord_rgb.astype(np.float64) / 255.0
    return np.stack([c[..., 0], c[..., 1], 1.0 - c[..., 2]], axis=-1) - 0.5


def frame_paths(scene_dir: Path, frame: int, suffixes: Sequence[str] = FRAME_SUFFIXES) -> dict[str, Path]:
    """Suffix -> final path of each file of a frame (not the record): the six every frame has, or ``suffixes``."""
    return {s: scene_dir / f"{frame:04d}_{s}" for s in suffixes}


def _suffixes(files: Sequence[str]) -> tuple[str, ...]:
    """The frame's suffixes in file order: the six, then the optional ones it has; refuses any other set."""
    extra = set(files) - set(FRAME_SUFFIXES)
    if not set(FRAME_SUFFIXES) <= set(files) or not extra <= set(OPTIONAL_SUFFIXES):
        raise ValueError(
            f"expected the files {list(FRAME_SUFFIXES)} and optionally {list(OPTIONAL_SUFFIXES)}, got {sorted(files)}"
        )
    return FRAME_SUFFIXES + tuple(s for s in OPTIONAL_SUFFIXES if s in extra)


def record_path(scene_dir: Path, frame: int) -> Path:
    """The frame's record, ``<scene_dir>/<frame:04d>_files.json``."""
    return scene_dir / f"{frame:04d}_{RECORD_SUFFIX}"


def encode_record(
    frame: int, files: dict[str, bytes], class_ids: Sequence[int], intrinsics: Intrinsics | None = None
) -> bytes:
    """The record's bytes (deterministic JSON): per file name its size and sha256, the class ids and, when given,
    the frame's camera (``"intrinsics"``: fx, fy, cx, cy, width, height)."""
    d: dict[str, object] = {
        "format": _RECORD_FORMAT,
        "class_ids": [int(c) for c in class_ids],
        "files": {
            f"{frame:04d}_{s}": {"bytes": len(files[s]), "sha256": hashlib.sha256(files[s]).hexdigest()}
            for s in _suffixes(list(files))
        },
    }
    if intrinsics is not None:
        d["intrinsics"] = dataclasses.asdict(intrinsics)
    return (json.dumps(d, indent=1, sort_keys=True) + "\n").encode("utf-8")


class FrameState(enum.Enum):
    """What :func:`verify_frame` found."""

    COMPLETE = "complete"  # a record, and every file matches it
    UNRECORDED = "unrecorded"  # no record: never finished, or written before frames had records
    DAMAGED = "damaged"  # a record, but a file is missing or differs from it (or the record is unreadable)


@dataclass(frozen=True)
class FrameCheck:
    """A frame's state and, when complete, the class ids its label holds (from the record)."""

    state: FrameState
    class_ids: tuple[int, ...] = ()
    reason: str = ""


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def verify_frame(scene_dir: Path, frame: int) -> FrameCheck:
    """Check a frame against its record: every file present with the recorded size and sha256.

    Reads each file once (about 1 ms per 640x480 frame, see the README); sizes are compared first.
    """
    rec = record_path(scene_dir, frame)
    try:
        d = json.loads(rec.read_bytes())
    except FileNotFoundError:
        return FrameCheck(FrameState.UNRECORDED)
    except (OSError, ValueError) as e:
        return FrameCheck(FrameState.DAMAGED, reason=f"{rec.name}: unreadable ({e})")
    try:
        if d["format"] not in _READ_FORMATS:
            raise ValueError(f"format {d['format']!r}")
        class_ids = tuple(int(c) for c in d["class_ids"])
        want = {name: (int(v["bytes"]), str(v["sha256"])) for name, v in d["files"].items()}
        prefix = f"{frame:04d}_"
        if not all(name.startswith(prefix) for name in want):
            raise ValueError("other file names")
        suffixes = _suffixes([name[len(prefix) :] for name in want])
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        return FrameCheck(FrameState.DAMAGED, reason=f"{rec.name}: not a frame record ({e})")
    paths = frame_paths(scene_dir, frame, suffixes).values()
    for p in paths:  # sizes first: a truncated or missing file costs no reading
        try:
            size = p.stat().st_size
        except OSError:
            return FrameCheck(FrameState.DAMAGED, reason=f"{p.name}: missing")
        if size != want[p.name][0]:
            return FrameCheck(FrameState.DAMAGED, reason=f"{p.name}: {size} bytes, recorded {want[p.name][0]}")
    for p in paths:
        try:
            digest = _sha256_file(p)
        except OSError as e:
            return FrameCheck(FrameState.DAMAGED, reason=f"{p.name}: unreadable ({e})")
        if digest != want[p.name][1]:
            return FrameCheck(FrameState.DAMAGED, reason=f"{p.name}: content differs from the record")
    return FrameCheck(FrameState.COMPLETE, class_ids)


def frame_complete(scene_dir: Path, frame: int) -> bool:
    """Whether the frame is complete: its record exists and every file matches it (:func:`verify_frame`)."""
    return verify_frame(scene_dir, frame).state is FrameState.COMPLETE


def write_frame(
    scene_dir: Path,
    frame: int,
    files: dict[str, bytes],
    class_ids: Sequence[int],
    intrinsics: Intrinsics | None = None,
) -> None:
    """Write a frame: drop its old record, write its files (the six, and any of :data:`OPTIONAL_SUFFIXES`), then
    its record (with the frame's camera ``intrinsics`` when given), each atomically.

    Each file goes through :func:`monodiff9d.io.atomic_write_bytes` (a temporary name and a
    rename), so no file is ever half-written; the record, written last, commits the frame. A crash
    or kill in between leaves a frame without a record, which the next run rewrites. An optional
    file the frame does not have this time is removed (it would belong to no record).
    """
    try:
        suffixes = _suffixes(list(files))
    except ValueError as e:
        raise ValueError(f"write_frame: {e}") from None
    paths = frame_paths(scene_dir, frame, suffixes)
    record_path(scene_dir, frame).unlink(missing_ok=True)
    for suffix in suffixes:
        atomic_write_bytes(paths[suffix], files[suffix])
    for p in frame_paths(scene_dir, frame, tuple(s for s in OPTIONAL_SUFFIXES if s not in suffixes)).values():
        p.unlink(missing_ok=True)
    atomic_write_bytes(record_path(scene_dir, frame), encode_record(frame, files, class_ids, intrinsics))


def remove_partial_frames(scene_dir: Path, frames: int) -> int:
    """Remove what an interrupted write left in ``scene_dir``: temporary files of frame files and
    the files of frames ``0..frames-1`` that have no record. Returns the number of frames cleared.

    Only for a scene no process is writing (the caller has stopped its workers).
    """
    if not scene_dir.is_dir():
        return 0
    every = FRAME_SUFFIXES + OPTIONAL_SUFFIXES
    names = {
        p.name for f in range(frames) for p in (*frame_paths(scene_dir, f, every).values(), record_path(scene_dir, f))
    }
    for p in scene_dir.iterdir():  # atomic_open's temporaries: .<name>.<random>.tmp
        if p.name.startswith(".") and p.name.endswith(".tmp") and p.name[1:].rsplit(".", 2)[0] in names:
            p.unlink(missing_ok=True)
    cleared = 0
    for f in range(frames):
        if record_path(scene_dir, f).is_file():
            continue
        present = [p for p in frame_paths(scene_dir, f, every).values() if p.is_file()]
        for p in present:
            p.unlink(missing_ok=True)
        cleared += bool(present)
    return cleared


def encode_label(label: dict) -> bytes:
    """Pickle of a label of numpy/builtin types (protocol 4, as :func:`monodiff9d.io.save_pickle`).

    Not protocol 2: Python 3 writes ``bytes`` there through ``_codecs.encode``, a global the
    restricted unpickler rightly refuses."""
    return pickle.dumps(label, protocol=4)


def encode_meta(lines: list[tuple[int, int, str]]) -> bytes:
    """``instance_id class_id model_name`` lines, ``\\n``-terminated."""
    return "".join(f"{i} {c} {m}\n" for i, c, m in lines).encode("utf-8")
