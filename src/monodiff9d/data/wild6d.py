"""Reader of the Wild6D test set, in the layout of its release and the published test scripts.

Layout under ``<root>/Wild6D/test_set`` (``test_dir``)::

    test_list_<category>.txt                      one image path per line; the published lists say
                                                  '.../rgbd/...' where the files live in 'images/'
    <category>/<video>/<seq>/metadata             JSON; 'K' is the 3x3 camera matrix stored
                                                  column-major (the scripts' reshape(3, 3).T)
    <category>/<video>/<seq>/images/<i>.jpg       colour
    <category>/<video>/<seq>/images/<i>-depth.png 16-bit depth, millimetres
    <category>/<video>/<seq>/images/<i>-mask.png  the object: OpenCV channel 2 (the file's red
                                                  channel) equal to 255
    pkl_annotations/<category>/<category>-<video>-<seq>.pkl
                                                  {'annotations': [per frame index: {'class_id',
                                                  'rotation' (3, 3), 'translation' (3,) metres,
                                                  'size' (3,) metric extents, 'name'}]}

One object per frame; results are evaluated per category, then averaged over categories. The
published script treats any non-zero mask value as object; the masks are binary (0/255), so the
255 rule used here selects the same pixels. The annotation's own ``class_id`` numbering is not the
NOCS one; as in the published evaluation, the class comes from the list's category. The published
script keeps an object with at least 32 valid depth pixels: use ``SampleConfig(min_points=32)`` to
match it (the NOCS test code's rule, more than 16, is the default). Its crop is its own
(1.5 x the mask box); here the NOCS ``get_bbox`` window is used for every dataset, so the network
sees Wild6D objects framed as in training.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from monodiff9d.data.categories import category
from monodiff9d.data.codecs import open_image, read_color, read_depth, read_mask
from monodiff9d.data.frames import BACKGROUND_ID, FrameRef, GroundTruth, resolve_root, validate_ground_truth
from monodiff9d.data.samples import mask_box
from monodiff9d.geometry.camera import Intrinsics, check_camera_matrix
from monodiff9d.io import load_pickle, read_json

WILD6D_CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "laptop", "mug")
DEFAULT_TEST_DIR = "Wild6D/test_set"


def wild6d_test_dir(root: str | os.PathLike[str] | None, sub: str = DEFAULT_TEST_DIR) -> Path:
    """``<root>/Wild6D/test_set`` (root None: ``$MONODIFF9D_DATA``)."""
    return resolve_root(root) / sub


@dataclass(frozen=True)
class Wild6DFrameRef(FrameRef):
    """One Wild6D test image ``<test_dir>/<category>/<video>/<seq>/images/<index>.jpg``."""

    test_dir: Path
    category: str
    video: str
    seq: str
    index: int
    key: str = ""
    dataset: str = "Wild6D"
    split: str = "test"

    def __post_init__(self) -> None:
        if not self.key:
            object.__setattr__(self, "key", f"Wild6D/{self.category}/{self.video}/{self.seq}/{self.index}")

    @property
    def sequence_dir(self) -> Path:
        return self.test_dir / self.category / self.video / self.seq

    @property
    def stem(self) -> Path:
        return self.sequence_dir / "images" / str(self.index)

    @property
    def color_path(self) -> Path:
        return self.stem.with_name(f"{self.index}.jpg")

    @property
    def depth_path(self) -> Path:
        return self.stem.with_name(f"{self.index}-depth.png")

    @property
    def mask_path(self) -> Path:
        return self.stem.with_name(f"{self.index}-mask.png")

    @property
    def metadata_path(self) -> Path:
        return self.sequence_dir / "metadata"

    @property
    def annotation_path(self) -> Path:
        c = self.category
        return self.test_dir / "pkl_annotations" / c / f"{c}-{self.video}-{self.seq}.pkl"

    def read_color(self) -> np.ndarray:
        return read_color(self.color_path)

    def read_sensor_depth(self) -> np.ndarray:
        return read_depth(self.depth_path)

    def read_intrinsics(self) -> Intrinsics:
        K = read_metadata_K(self.metadata_path)
        # the header only: the size of the pixel grid K refers to
        with open_image(self.color_path, "the Wild6D colour image", load=False) as im:
            w, h = im.size
        return Intrinsics.from_matrix(K, w, h, what=f"{self.metadata_path}: 'K' (for the {w}x{h} image)")

    def read_instance_map(self) -> np.ndarray:
        """(H, W) uint8, 1 on the object, 255 elsewhere (read-only: the decode is cached, as
        :meth:`read_ground_truth` needs the same mask for the box)."""
        path = self.mask_path
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such file (expected an 8-bit instance mask PNG)")
        return _instance_map_cached(str(path), path.stat().st_mtime_ns)

    def read_ground_truth(self, model_extents: Any = None) -> GroundTruth:
        """The frame's single object; raises ``IndexError`` when the sequence annotation has no
        entry for this frame index (the published script skips such frames)."""
        anns = read_annotations(self.annotation_path)
        src = f"{self.annotation_path}[annotations][{self.index}]"
        if self.index >= len(anns):
            raise IndexError(f"{self.annotation_path}: no annotation for frame {self.index} ({len(anns)} annotated)")
        a = anns[self.index]
        if not isinstance(a, dict) or any(k not in a for k in ("rotation", "translation", "size")):
            raise ValueError(f"{src}: expected a dict with 'rotation', 'translation', 'size'")
        size = np.asarray(a["size"], dtype=np.float64).reshape(3)
        scale = float(np.linalg.norm(size))
        box = mask_box(self.read_instance_map() == 1)
        return validate_ground_truth(
            class_ids=[category(self.category).id],
            instance_ids=[1],
            bboxes=[box],
            model_names=[str(a.get("name", ""))],
            scales=[scale],
            extents=[size / scale if scale > 0 else size],
            rotations=[np.asarray(a["rotation"], dtype=np.float64).reshape(3, 3)],
            translations=[np.asarray(a["translation"], dtype=np.float64).reshape(3)],
            handle_visible=[1],
            source=src,
        )

    def files(self) -> dict[str, Path]:
        return {
            "color": self.color_path,
            "depth": self.depth_path,
            "mask": self.mask_path,
            "metadata": self.metadata_path,
            "annotation": self.annotation_path,
        }


def read_metadata_K(path: str | os.PathLike[str]) -> np.ndarray:
    """The (3, 3) row-major camera matrix of a Wild6D ``metadata`` file (its 'K' is column-major)."""
    meta = read_json(path, "Wild6D sequence metadata (JSON with a column-major 3x3 'K')")
    try:
        K = np.asarray(meta["K"], dtype=np.float64).reshape(3, 3).T
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: 'K': expected 9 numbers, column-major 3x3 ({type(e).__name__}: {e})") from None
    check_camera_matrix(K, what=f"{path}: 'K' is not a camera matrix after transposing")
    return K


@functools.lru_cache(maxsize=4)
def _instance_map_cached(path: str, mtime_ns: int) -> np.ndarray:
    m = read_mask(path)
    imap = np.where(m == 255, np.uint8(1), np.uint8(BACKGROUND_ID))
    imap.flags.writeable = False  # shared between the callers of the cache
    return imap


@functools.lru_cache(maxsize=64)
def _annotations_cached(path: str, mtime_ns: int) -> tuple[Any, ...]:
    d = load_pickle(path)
    if not isinstance(d, dict) or not isinstance(d.get("annotations"), (list, tuple)):
        raise ValueError(f"{path}: expected a dict with an 'annotations' list (Wild6D pkl_annotations)")
    return tuple(d["annotations"])


def read_annotations(path: str | os.PathLike[str]) -> tuple[Any, ...]:
    """The per-frame annotation list of a sequence (cached per process: frames share the file)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected Wild6D pkl_annotations for the sequence)")
    return _annotations_cached(str(path), path.stat().st_mtime_ns)


def parse_list_line(line: str, category_name: str) -> tuple[str, str, int]:
    """``(video, seq, index)`` of a test-list line ``.../<category>/<video>/<seq>/{rgbd,images}/<i>.jpg``.

    Only the trailing five components are used, so any prefix the list carries (the published
    lists start with the authors' own folders) is ignored.
    """
    parts = line.strip().replace("\\", "/").split("/")
    if len(parts) < 5 or parts[-2] not in ("rgbd", "images") or not parts[-1].endswith(".jpg"):
        raise ValueError(f"expected '.../{category_name}/<video>/<seq>/rgbd/<i>.jpg', got {line.strip()!r}")
    if parts[-5] != category_name:
        raise ValueError(f"expected a {category_name} image path, got {line.strip()!r}")
    try:
        index = int(parts[-1][: -len(".jpg")])
    except ValueError:
        raise ValueError(f"expected an integer frame index in {line.strip()!r}") from None
    return parts[-4], parts[-3], index


def wild6d_frames(
    root: str | os.PathLike[str] | None, category_name: str, *, sub: str = DEFAULT_TEST_DIR
) -> list[Wild6DFrameRef]:
    """The test frames of one Wild6D category, in list order.

    Raises:
        KeyError: unknown category.
        FileNotFoundError: no ``test_list_<category>.txt``.
        ValueError: a malformed list line (the message names the file and line).
    """
    category(category_name)
    base = wild6d_test_dir(root, sub)
    path = base / f"test_list_{category_name}.txt"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected the Wild6D test list of {category_name!r})")
    out = []
    for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            video, seq, index = parse_list_line(line, category_name)
        except ValueError as e:
            raise ValueError(f"{path}:{n}: {e}") from None
        out.append(Wild6DFrameRef(base, category_name, video, seq, index))
    return out
