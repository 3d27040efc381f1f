"""``monodiff9d predict IMAGE|DIR|GLOB ... --camera real275 [--checkpoint C] [--out DIR]``: 9D poses of objects in
images, with the release pose model, depth network and segmenter (``weights/``) unless told otherwise.

Per image it writes ``<name>.json`` (the poses: category, score, R, t and size in metres, camera frame, the NOCS sRT,
the box corners) and ``<name>_poses.png`` (each object's projected 3D box and axes in its category's colour, with its
label); with ``--ply`` a point cloud of the depth with the boxes (``<name>.ply``) and ``--side-view`` a picture of it
from the side (``<name>_side.png``). All work is :class:`monodiff9d.pipeline.MonoDiff9DPipeline`.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from monodiff9d.cli._help import command_help, explain_dash_values, key_value
from monodiff9d.release import RELEASE_BACKEND, release_weight, with_release_checkpoint

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".webp")
CAMERAS = ("real275", "camera25")

EXAMPLES = (
    "monodiff9d predict ../shared/data/real275-demo/0000_color.png --camera real275",
    "monodiff9d predict photo.png --camera real275 --checkpoint demo_output/pose/model.pt --out predictions",
    "monodiff9d predict photo.png --intrinsics 600,600,320,240 --checkpoint model.pt --depth-file photo_depth.png "
    "--masks photo_instances.png --categories photo_categories.json --out out",
    "monodiff9d predict 'scenes/*/*_color.png' --camera real275 --checkpoint model.pt --depth dinov2-dpt "
    "--depth-option size=large --depth-option model=/models/dpt-dinov2-large-nyu --out out",
)


def _intrinsics(text: str) -> tuple[float, float, float, float]:
    """``--intrinsics FX,FY,CX,CY``: four finite numbers with positive focal lengths (the checks that need no
    image; the rest, against each image's size, in :func:`camera_for`)."""
    from monodiff9d.geometry.camera import check_pinhole

    try:
        vals = tuple(float(p) for p in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 4:
        raise argparse.ArgumentTypeError(f"expected fx,fy,cx,cy (four numbers, pixels), got {text!r}")
    try:
        return check_pinhole(*vals, what="--intrinsics")[:4]
    except ValueError as e:  # argparse names the option itself
        raise argparse.ArgumentTypeError(str(e).removeprefix("--intrinsics: ")) from None


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "predict",
        help="9D poses (R, t, size) of every object in images",
        **command_help(
            "Estimate the 9D pose of every object of the six NOCS categories in each image: masks from a segmenter "
            "(or --masks), metric depth from a monocular estimator (or --depth-file), then the pose model. Writes a "
            "JSON of the poses and a PNG with the projected boxes per image.",
            *EXAMPLES,
        ),
    )
    p.add_argument("inputs", nargs="+", metavar="IMAGE", help="image files, folders of images, or glob patterns")
    cam = p.add_mutually_exclusive_group(required=True)
    cam.add_argument("--intrinsics", type=_intrinsics, metavar="FX,FY,CX,CY", help="pinhole intrinsics, pixels")
    cam.add_argument("--camera", choices=CAMERAS, help="a known camera (640x480): REAL275's RealSense or CAMERA25's")
    cam.add_argument(
        "--intrinsics-file", metavar="F", help="JSON with fx, fy, cx, cy (or 'K': 3x3), or a text file with a 3x3 K"
    )
    p.add_argument(
        "--resize-intrinsics",
        action="store_true",
        help="scale --camera / --intrinsics-file intrinsics to each image's size instead of refusing a mismatch",
    )
    p.add_argument(
        "--checkpoint",
        metavar="C",
        help="pose model: train's model.pt or a checkpoint (default: the release pose model, weights/pose_model.pt)",
    )
    depth = p.add_mutually_exclusive_group()
    depth.add_argument(
        "--depth",
        metavar="NAME",
        help="depth backend of the perception registry (default: synthetic-trained with the release depth network)",
    )
    depth.add_argument("--depth-file", metavar="F", help="a depth map for the (single) image: 16-bit mm PNG or .npy m")
    p.add_argument("--depth-option", type=key_value, action="append", default=[], metavar="KEY=VALUE")
    masks = p.add_mutually_exclusive_group()
    masks.add_argument(
        "--segmenter",
        metavar="NAME",
        help="mask backend (default: synthetic-trained, the release segmenter; mask-files: masks beside each image)",
    )
    masks.add_argument(
        "--masks",
        metavar="F",
        help="masks for the (single) image: an instance-id PNG (with --categories) or a NOCS Mask R-CNN results .pkl",
    )
    p.add_argument("--categories", metavar="F", help="JSON/TXT mapping the instance ids of --masks to categories")
    p.add_argument("--segmenter-option", type=key_value, action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--min-score", type=float, default=0.0, help="drop detections below this score")
    p.add_argument("--steps", type=int, default=None, help="DDIM steps (default: the model's, 2 in the paper)")
    p.add_argument("--hypotheses", type=int, default=None, help="pose samples per object, aggregated (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampling noise and the point draws")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 ... (default: CUDA when available)")
    p.add_argument("--ply", action="store_true", help="also write the depth point cloud with the boxes (.ply)")
    p.add_argument("--side-view", action="store_true", help="also draw the point cloud and boxes from the side")
    p.add_argument(
        "--out",
        default="predictions",
        metavar="DIR",
        help="output folder (new or empty, or --force; default %(default)s)",
    )
    p.add_argument("--force", action="store_true", help="replace an earlier predict output in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=run)
    explain_dash_values(p, {"--intrinsics": "focal lengths must be positive anyway"})


def find_images(inputs: list[str]) -> list[Path]:
    """Image files named by paths, folders (their images, sorted) or glob patterns, in order, without repeats."""
    out: list[Path] = []
    for item in inputs:
        path = Path(item)
        if path.is_dir():
            found = sorted(q for q in path.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES and q.is_file())
            if not found:
                raise FileNotFoundError(f"{path}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        elif path.is_file():
            found = [path]
        elif glob.has_magic(item):
            found = sorted(Path(q) for q in glob.glob(item, recursive=True) if Path(q).is_file())
            if not found:
                raise FileNotFoundError(f"{item}: the pattern matches no file")
        else:
            raise FileNotFoundError(f"{item}: no such image, folder or pattern")
        for q in found:
            if q not in out:
                out.append(q)
    return out


def output_names(images: list[Path]) -> list[str]:
    """A distinct file-name stem per image: its own stem, or parent_stem where stems repeat."""
    stems = [p.stem for p in images]
    if len(set(stems)) == len(stems):
        return stems
    names = [f"{p.parent.name}_{p.stem}" for p in images]
    if len(set(names)) != len(names):
        names = [f"{i:05d}_{p.stem}" for i, p in enumerate(images)]
    return names


def read_intrinsics_file(path: str, image_size: tuple[int, int]):
    """The camera of an ``--intrinsics-file``: a UTF-8 JSON object (``fx, fy, cx, cy`` or ``K``, optionally
    ``width``/``height``) or a text file holding the 3x3 row-major K, checked by the one validator of
    :mod:`monodiff9d.geometry.camera`. ``image_size`` ``(width, height)``, pixels, is taken when the file
    names none.

    Raises:
        FileNotFoundError, ValueError: naming the file and what was expected.
    """
    import io

    import numpy as np

    from monodiff9d.geometry.camera import Intrinsics

    p = Path(path)
    label = f"--intrinsics-file {p}"
    if not p.is_file():
        raise FileNotFoundError(f"{label}: no such file")
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(
            f"{label}: not UTF-8 text (byte {e.object[e.start]:#04x} at offset {e.start}); expected JSON with "
            "fx, fy, cx, cy (or K), or a text 3x3 K"
        ) from None
    try:
        d = json.loads(text)
    except ValueError:
        d = None
    size: tuple[Any, Any] = image_size
    if isinstance(d, dict):
        if "width" in d or "height" in d:
            size = (d.get("width"), d.get("height"))  # None for a missing one: refused by the validator
        if all(k in d for k in ("fx", "fy", "cx", "cy")):
            return Intrinsics.checked(*(d[k] for k in ("fx", "fy", "cx", "cy")), *size, what=label)
        if "K" in d:
            return Intrinsics.from_matrix(d["K"], *size, what=f"{label}: 'K'")
        raise ValueError(f"{label}: expected keys fx, fy, cx, cy (or K), got {sorted(d)}")
    if d is not None:
        raise ValueError(f"{label}: expected a JSON object with fx, fy, cx, cy (or K), got {type(d).__name__}")
    try:
        K = np.loadtxt(io.StringIO(text), dtype=float, ndmin=2)
    except ValueError as e:
        raise ValueError(f"{label}: neither JSON nor a 3x3 matrix of numbers ({e})") from e
    return Intrinsics.from_matrix(K, *size, what=label)


def camera_for(args: argparse.Namespace, image_hw: tuple[int, int], what: str):
    """The image's Intrinsics. ``--intrinsics`` numbers carry no image size: they are taken as the image's.
    ``--camera`` (640x480) and an ``--intrinsics-file`` with ``width``/``height`` must match the image, or are
    scaled to it with ``--resize-intrinsics`` (refused for another aspect ratio: a rotated or cropped image).
    Every camera goes through the validator of :mod:`monodiff9d.geometry.camera`."""
    from monodiff9d.geometry.camera import PRESETS, Intrinsics

    h, w = image_hw
    if args.intrinsics:
        return Intrinsics.checked(*args.intrinsics, w, h, what=f"{what}: --intrinsics")
    if args.camera:
        base, label = PRESETS[args.camera], f"--camera {args.camera}"
    else:
        base, label = read_intrinsics_file(args.intrinsics_file, (w, h)), f"--intrinsics-file {args.intrinsics_file}"
    if (base.height, base.width) == (h, w):
        return base
    if not args.resize_intrinsics:
        raise ValueError(
            f"{what}: the image is {w}x{h} but {label} is for {base.width}x{base.height} images "
            "(give this camera's intrinsics, or --resize-intrinsics to scale them to the image)"
        )
    return base.resized(w, h, what=f"{what}: --resize-intrinsics with {label}")


def read_masks(args: argparse.Namespace, image: Path, shape: tuple[int, int]):
    """--masks: the instances of the single image."""
    from monodiff9d.data.nocs import read_detections
    from monodiff9d.perception.base import Instance

    path = Path(args.masks)
    if not path.is_file():
        raise FileNotFoundError(f"--masks {path}: no such file")
    if path.suffix == ".pkl":
        dets = read_detections(path)
        if dets.masks.shape[1:] != tuple(shape):
            raise ValueError(f"--masks {path}: masks are {dets.masks.shape[1:]} but {image} is {tuple(shape)}")
        return [
            Instance(int(c), float(s), m, tuple(int(v) for v in b))
            for c, s, m, b in zip(dets.class_ids, dets.scores, dets.masks, dets.boxes, strict=True)
        ]
    if path.suffix.lower() != ".png":
        raise ValueError(f"--masks {path}: expected an instance-id .png or a results .pkl")
    from monodiff9d.perception.segment.files import read_instance_map

    if not args.categories:
        raise ValueError(f"--masks {path}: an instance-id PNG needs --categories (JSON/TXT: id -> category)")
    return [Instance(cid, score, mask) for cid, score, mask in read_instance_map(path, args.categories, shape)]


def read_depth_file(path: str, shape: tuple[int, int]):
    from monodiff9d.data.codecs import read_depth, read_depth_array

    p = Path(path)
    if p.suffix == ".npy":
        return read_depth_array(p, shape)
    if p.suffix.lower() != ".png":
        raise ValueError(f"--depth-file {p}: expected a 16-bit millimetre .png or a metres .npy")
    from monodiff9d.data.codecs import open_image

    with open_image(p, "--depth-file: a 16-bit single-channel PNG (millimetres)", load=False) as im:
        mode = im.mode
    if mode not in ("I;16", "I;16B", "I;16L", "I;16N", "I"):
        # An RGB-D camera's depth is one 16-bit channel; a colour PNG here is almost surely the wrong file.
        raise ValueError(f"--depth-file {p}: image mode {mode!r}; expected a 16-bit single-channel PNG (millimetres)")
    d = read_depth(p)
    if d.shape != tuple(shape):
        raise ValueError(f"--depth-file {p}: the depth is {d.shape[1]}x{d.shape[0]}, the image {shape[1]}x{shape[0]}")
    return d


def build_backends(args: argparse.Namespace, single: bool):
    """(depth estimator or None, segmenter or None, a description of each) from the arguments."""
    from monodiff9d.perception import registry

    depth_opts, seg_opts = dict(args.depth_option), dict(args.segmenter_option)
    if args.depth_file and not single:
        raise ValueError("--depth-file: one depth map for one image; for several, use --depth")
    if args.masks and not single:
        raise ValueError("--masks: the masks of one image; for several, use --segmenter mask-files")
    if args.depth_file:
        depth, depth_desc = None, f"file {args.depth_file}"
    else:
        name = args.depth or RELEASE_BACKEND
        depth_opts = with_release_checkpoint("depth", name, depth_opts)
        if name in ("sensor", "precomputed", "simulated-lvm"):
            raise ValueError(f"--depth {name}: reads a dataset's files; for an image use --depth-file")
        if args.device and "device" not in depth_opts and registry.backend("depth", name).takes("device"):
            depth_opts["device"] = args.device
        depth = registry.depth_estimator(name, **depth_opts)
        depth_desc = f"{name} {depth_opts}" if depth_opts else name
    if args.masks:
        seg, seg_desc = None, f"file {args.masks}"
    else:
        name = args.segmenter or RELEASE_BACKEND
        seg_opts = with_release_checkpoint("segmenter", name, seg_opts)
        if name == "mask-files":
            seg = registry.mask_source(name, **seg_opts)
        elif name in ("ground-truth", "nocs-results", "segmentation-results"):
            raise ValueError(f"--segmenter {name}: reads a dataset's files; for an image use --masks F")
        else:
            if args.device and "device" not in seg_opts and registry.backend("masks", name).takes("device"):
                seg_opts["device"] = args.device
            seg = registry.segmenter(name, **seg_opts)
        seg_desc = f"{name} {seg_opts}" if seg_opts else name
    return depth, seg, depth_desc, seg_desc


def _check_arguments(args: argparse.Namespace) -> None:
    """Refuse, before anything is loaded: ``--steps`` < 1, ``--hypotheses`` outside [1, MAX_HYPOTHESES],
    ``--min-score`` outside [0, 1], ``--seed`` outside [0, 2**64 - 1] (the pipeline's own checks, the option
    named), ``--categories`` alone, an unknown ``--device``. ``--steps`` is bounded by the model's diffusion,
    checked once it is loaded (:meth:`MonoDiff9DPipeline.check_sampling`)."""
    from monodiff9d.config_check import checked_int
    from monodiff9d.diffusion.config import check_num_hypotheses
    from monodiff9d.pipeline import check_min_score, check_seed

    if args.steps is not None:
        checked_int("--steps", args.steps, 1)
    if args.hypotheses is not None:
        check_num_hypotheses(args.hypotheses, "--hypotheses")
    check_min_score(args.min_score, "--min-score")
    check_seed(args.seed, "--seed")
    if args.categories and not args.masks:
        raise ValueError("--categories: only with --masks (an instance-id PNG)")
    from monodiff9d.devices import resolve_device

    resolve_device(args.device, "--device")  # before a model is built or the output claimed


@dataclass(frozen=True)
class _Posed:
    """One image of a run: its file, ``rgb`` (H, W, 3) uint8, ``camera`` (Intrinsics), ``depth`` (H, W) metres
    (zeros when no object was found and none was estimated) and ``out``, the pipeline's PoseOutput."""

    path: Path
    rgb: Any
    camera: Any
    depth: Any
    out: Any


def _image_masks(args: argparse.Namespace, seg, path: Path, rgb) -> list:
    """The instances of the ``(H, W, 3)`` image: ``--masks``, the mask files beside it, or the segmenter's."""
    if args.masks:
        return read_masks(args, path, rgb.shape[:2])
    if hasattr(seg, "read"):  # mask-files: the masks beside the image
        return seg.read(path, rgb.shape[:2])
    return seg(rgb)


def _pose_image(args: argparse.Namespace, pipe, gen, path: Path, depth, seg) -> _Posed:
    """Read image ``path``, its camera, masks and depth (``--depth-file`` or the estimator, run only when there
    are objects) and pose it, the sampling noise seeded with ``--seed`` for every image."""
    import numpy as np

    from monodiff9d.data.codecs import read_color

    rgb = read_color(path)
    cam = camera_for(args, rgb.shape[:2], str(path))
    masks = _image_masks(args, seg, path, rgb)
    if args.depth_file:
        d = read_depth_file(args.depth_file, rgb.shape[:2])
    else:
        d = depth(rgb, cam) if masks else np.zeros(rgb.shape[:2], np.float32)
    gen.manual_seed(args.seed)
    (out,) = pipe(
        rgb, cam, masks=masks, depth=d, num_inference_steps=args.steps, num_hypotheses=args.hypotheses, generator=gen
    ).poses
    return _Posed(path, rgb, cam, d, out)


def _write_image_files(args: argparse.Namespace, folder: Path, name: str, posed: _Posed, extra: dict[str, Any]) -> None:
    """Into ``folder``: ``<name>.json`` (the poses and ``extra``), ``<name>_poses.png``, and with ``--ply`` /
    ``--side-view`` the depth point cloud with the boxes (``<name>.ply``) / its side view (``<name>_side.png``)."""
    import numpy as np

    from monodiff9d.drawing import draw_poses, save_png, side_view, write_ply
    from monodiff9d.geometry.camera import backproject
    from monodiff9d.pipeline import save_pose_json

    rgb, d, cam, objects = posed.rgb, posed.depth, posed.camera, drawn(posed.out)
    save_pose_json(folder / f"{name}.json", posed.out, {"image": str(posed.path), **extra})
    save_png(folder / f"{name}_poses.png", draw_poses(rgb, objects, cam))
    if not (args.ply or args.side_view):
        return
    pts = backproject(d, cam)
    keep = np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0)
    pts = pts[keep]
    if args.ply:
        valid = (np.isfinite(d) & (d > 0)).reshape(-1)
        write_ply(folder / f"{name}.ply", pts, rgb.reshape(-1, 3)[valid][keep], objects)
    if args.side_view:
        save_png(folder / f"{name}_side.png", side_view(pts, objects))


def _image_line(path: Path, out) -> str:
    """What is printed of an image: its objects (and why detections were skipped), then one line per object."""
    skipped = [r for j, r in out.skipped if j >= 0]
    why = f" ({len(skipped)} of {out.num_detections} skipped: {skipped[0]})" if skipped else ""
    return f"{path}: {len(out.objects)} object(s){why}" + "".join(
        f"\n  {o.name:7s} score {o.score:.2f}  t = ({o.translation[0]:+.3f}, {o.translation[1]:+.3f}, "
        f"{o.translation[2]:+.3f}) m  size = ({o.size[0]:.3f}, {o.size[1]:.3f}, {o.size[2]:.3f}) m"
        for o in out.objects
    )


def _progress_bar(args: argparse.Namespace, n_images: int):
    """A tqdm bar over the images when there are several (and not ``--no-progress``), else None."""
    if args.no_progress or n_images <= 1:
        return None
    from tqdm import tqdm

    return tqdm(total=n_images, unit="image")


def run(args: argparse.Namespace) -> int:
    """Run ``predict``: the poses of each image with their drawings into ``--out``; returns 0."""
    import torch

    from monodiff9d.outputs import check_output_dir, paths_named, staged_output_dir
    from monodiff9d.pipeline import MonoDiff9DPipeline

    _check_arguments(args)
    if args.checkpoint is None:
        args.checkpoint = str(release_weight("pose"))  # missing: an error naming make weights, before any output
    images = find_images(args.inputs)
    # What the run reads (the images, the checkpoint, depth and mask files, options naming a file): --force never
    # replaces a folder that holds one of them.
    inputs = [*images, *paths_named(vars(args), exclude=("out",))]
    check_output_dir(args.out, force=args.force, command="predict", inputs=inputs)  # before loading anything
    depth, seg, depth_desc, seg_desc = build_backends(args, single=len(images) == 1)
    pipe = MonoDiff9DPipeline.from_pretrained(args.checkpoint, device=args.device, point_seed=args.seed)
    pipe.min_score = args.min_score
    pipe.check_sampling(args.steps, args.hypotheses, names=("--steps", "--hypotheses"))  # the model's bound on S
    out_dir = Path(args.out)
    gen = torch.Generator(device=pipe.device)
    extra = {"checkpoint": str(args.checkpoint), "depth": depth_desc, "segmenter": seg_desc, "seed": args.seed}
    total = 0
    # The folder holds exactly this run's files: filled beside --out, put in its place at the end (an
    # error or Ctrl-C leaves the earlier output as it was).
    with (
        staged_output_dir(out_dir, force=args.force, command="predict", inputs=inputs) as stage,
        _closing(_progress_bar(args, len(images))) as bar,
    ):
        for path, name in zip(images, output_names(images), strict=True):
            posed = _pose_image(args, pipe, gen, path, depth, seg)
            _write_image_files(args, stage, name, posed, extra)
            total += len(posed.out.objects)
            if bar is not None:
                bar.write(_image_line(path, posed.out))
                bar.update(1)
            else:
                print(_image_line(path, posed.out))
    print(f"{len(images)} image(s), {total} object(s); poses and drawings in {out_dir}{os.sep}")
    return 0


@contextlib.contextmanager
def _closing(bar):
    """Close a tqdm bar (or nothing) on the way out."""
    try:
        yield bar
    finally:
        if bar is not None:
            bar.close()


def drawn(out):
    """The pipeline's poses as the drawing module's records."""
    from monodiff9d.drawing import DrawnObject

    return [DrawnObject(o.category, o.rotation, o.translation, o.size, score=o.score) for o in out.objects]
