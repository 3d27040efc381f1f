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
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from monodiff9d.data.io import atomic_write_bytes

FRAME_SUFFIXES: tuple[str, ...] = ("color.png", "depth.png", "mask.png", "coord.png", "meta.txt", "label.pkl")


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
    """Suffix -> final path of each file of a frame."""
    return {s: scene_dir / f"{frame:04d}_{s}" for s in FRAME_SUFFIXES}


def frame_complete(scene_dir: Path, frame: int) -> bool:
    """Whether every file of the frame exists (they are renamed into place label last)."""
    return all(p.is_file() for p in frame_paths(scene_dir, frame).values())


def write_frame(scene_dir: Path, frame: int, files: dict[str, bytes]) -> None:
    """Write a frame's files, each atomically (:func:`monodiff9d.data.io.atomic_write_bytes`), the label last.

    A crash leaves at most a frame without its label, which :func:`frame_complete` reports as
    incomplete, so the next run rewrites it.
    """
    paths = frame_paths(scene_dir, frame)
    if set(files) != set(paths):
        raise ValueError(f"write_frame: expected files {sorted(paths)}, got {sorted(files)}")
    for suffix in FRAME_SUFFIXES:
        atomic_write_bytes(paths[suffix], files[suffix])


def encode_label(label: dict) -> bytes:
    """Pickle of a label of numpy/builtin types (protocol 4, as :func:`monodiff9d.data.io.save_pickle`).

    Not protocol 2: Python 3 writes ``bytes`` there through ``_codecs.encode``, a global the
    restricted unpickler rightly refuses."""
    return pickle.dumps(label, protocol=4)


def encode_meta(lines: list[tuple[int, int, str]]) -> bytes:
    """``instance_id class_id model_name`` lines, ``\\n``-terminated."""
    return "".join(f"{i} {c} {m}\n" for i, c, m in lines).encode("utf-8")
