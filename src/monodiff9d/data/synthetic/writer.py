"""The NOCS on-disk encodings (as in the REAL275/CAMERA25 files) and frame writing.

Per frame ``<scene>/<frame>_``:

``color.png``  8-bit RGB (a plain RGB PNG: OpenCV's ``imread`` gives BGR, as for the real data).
``depth.png``  16-bit grey, millimetres along the optical axis, 0 = no depth (the background).
``mask.png``   8-bit grey, instance ids 1..254, 255 = background.
``coord.png``  8-bit RGB NOCS map: file channels (R, G, B) = (x + 0.5, y + 0.5, 0.5 - z) * 255,
               so the NOCS readers' ``cv2.imread(...)[:, :, (2, 1, 0)] / 255``, ``z = 1 - z``,
               ``- 0.5`` give the NOCS point back; 0 off objects.
``meta.txt``   one ``instance_id class_id model_name`` line per visible instance.
``label.pkl``  the processed ground truth of SPD/DPDN (keys and dtypes of the real ``0004_label.pkl``).

All PNGs are written by Pillow with a fixed compression level and no metadata, so equal arrays
give byte-identical files.

``files.json`` is the frame's record, the generator's own file (no NOCS reader lists ``*_files.json``):
the six files' sizes and sha256 digests and the labelled class ids. It is written last, so a frame
is complete exactly when its record exists and every file matches it (:func:`verify_frame`).
"""

from __future__ import annotations

import enum
import hashlib
import json
import pickle
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from monodiff9d.io import atomic_write_bytes

FRAME_SUFFIXES: tuple[str, ...] = ("color.png", "depth.png", "mask.png", "coord.png", "meta.txt", "label.pkl")
#: The record of a frame, ``<frame>_files.json``: written after the six files, the frame's commit point.
RECORD_SUFFIX = "files.json"
_RECORD_FORMAT = "monodiff9d synth frame record 1"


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


def frame_paths(scene_dir: Path, frame: int) -> dict[str, Path]:
    """Suffix -> final path of each of the six files of a frame (not the record)."""
    return {s: scene_dir / f"{frame:04d}_{s}" for s in FRAME_SUFFIXES}


def record_path(scene_dir: Path, frame: int) -> Path:
    """The frame's record, ``<scene_dir>/<frame:04d>_files.json``."""
    return scene_dir / f"{frame:04d}_{RECORD_SUFFIX}"


def encode_record(frame: int, files: dict[str, bytes], class_ids: Sequence[int]) -> bytes:
    """The record's bytes (deterministic JSON): per file name its size and sha256, and the class ids."""
    d = {
        "format": _RECORD_FORMAT,
        "class_ids": [int(c) for c in class_ids],
        "files": {
            f"{frame:04d}_{s}": {"bytes": len(files[s]), "sha256": hashlib.sha256(files[s]).hexdigest()}
            for s in FRAME_SUFFIXES
        },
    }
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
        if d["format"] != _RECORD_FORMAT:
            raise ValueError(f"format {d['format']!r}")
        class_ids = tuple(int(c) for c in d["class_ids"])
        want = {name: (int(v["bytes"]), str(v["sha256"])) for name, v in d["files"].items()}
        if sorted(want) != sorted(p.name for p in frame_paths(scene_dir, frame).values()):
            raise ValueError("other file names")
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        return FrameCheck(FrameState.DAMAGED, reason=f"{rec.name}: not a frame record ({e})")
    paths = frame_paths(scene_dir, frame).values()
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


def write_frame(scene_dir: Path, frame: int, files: dict[str, bytes], class_ids: Sequence[int]) -> None:
    """Write a frame: drop its old record, write the six files, then its record, each atomically.

    Each file goes through :func:`monodiff9d.io.atomic_write_bytes` (a temporary name and a
    rename), so no file is ever half-written; the record, written last, commits the frame. A crash
    or kill in between leaves a frame without a record, which the next run rewrites.
    """
    paths = frame_paths(scene_dir, frame)
    if set(files) != set(paths):
        raise ValueError(f"write_frame: expected files {sorted(paths)}, got {sorted(files)}")
    record_path(scene_dir, frame).unlink(missing_ok=True)
    for suffix in FRAME_SUFFIXES:
        atomic_write_bytes(paths[suffix], files[suffix])
    atomic_write_bytes(record_path(scene_dir, frame), encode_record(frame, files, class_ids))


def remove_partial_frames(scene_dir: Path, frames: int) -> int:
    """Remove what an interrupted write left in ``scene_dir``: temporary files of frame files and
    the files of frames ``0..frames-1`` that have no record. Returns the number of frames cleared.

    Only for a scene no process is writing (the caller has stopped its workers).
    """
    if not scene_dir.is_dir():
        return 0
    names = {p.name for f in range(frames) for p in (*frame_paths(scene_dir, f).values(), record_path(scene_dir, f))}
    for p in scene_dir.iterdir():  # atomic_open's temporaries: .<name>.<random>.tmp
        if p.name.startswith(".") and p.name.endswith(".tmp") and p.name[1:].rsplit(".", 2)[0] in names:
            p.unlink(missing_ok=True)
    cleared = 0
    for f in range(frames):
        if record_path(scene_dir, f).is_file():
            continue
        present = [p for p in frame_paths(scene_dir, f).values() if p.is_file()]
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
