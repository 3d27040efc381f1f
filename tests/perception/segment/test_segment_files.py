"""Backend ``mask-files``: masks a user writes beside each image, checked against the real REAL275 frame's
ground-truth masks, and the errors a user sees."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from monodiff9d import perception
from monodiff9d.data.categories import category
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.sources import GroundTruthMasks
from monodiff9d.perception import Instance
from monodiff9d.perception.segment.files import MaskFiles, image_stem, read_categories, write_mask_files


@pytest.fixture
def frame(real275_dir, tmp_path):
    shutil.copytree(real275_dir / "Real", tmp_path / "Real")
    ref = nocs_frames(tmp_path, "Real", "test", discover=True)[0]
    return ref, ref.read_color()


def side(ref, suffix):
    return ref.side_file(suffix)


def write_instance_map(ref, names=True, background=255):
    gt = ref.read_ground_truth()
    imap = ref.read_instance_map()
    out = np.where(imap == 255, background, imap).astype(np.uint8)
    Image.fromarray(out).save(side(ref, "instances.png"))
    cats = {
        str(int(i)): category(int(c)).name if names else int(c)
        for i, c in zip(gt.instance_ids, gt.class_ids, strict=True)
    }
    side(ref, "categories.json").write_text(json.dumps(cats))
    return gt


def assert_same_as_ground_truth(dets, ref, rgb):
    gt_dets = GroundTruthMasks()(ref, rgb)
    assert len(dets) == len(gt_dets) == 7
    for d, g in zip(dets, gt_dets, strict=True):
        assert d.class_id == g.class_id and d.score == 1.0 and d.gt_index == -1
        np.testing.assert_array_equal(d.mask, g.mask)
        assert d.box == g.box  # the labels' boxes are the masks' extents on this frame


def test_instance_map_reads_back_the_ground_truth(frame):
    ref, rgb = frame
    write_instance_map(ref)
    src = perception.mask_source("mask-files")
    assert isinstance(src, MaskFiles) and src.name == "mask-files"
    assert_same_as_ground_truth(src(ref, rgb), ref, rgb)
    # 0 as background and numeric categories in a text file give the same
    side(ref, "categories.json").unlink()
    gt = write_instance_map(ref, names=False, background=0)
    side(ref, "categories.json").unlink()
    lines = ["# id category", *(f"{i} {c} extra fields" for i, c in zip(gt.instance_ids, gt.class_ids, strict=True))]
    side(ref, "categories.txt").write_text("\n".join(lines) + "\n")
    assert_same_as_ground_truth(MaskFiles(layout="instance-map")(ref, rgb), ref, rgb)


def test_a_nocs_frame_reads_as_is_with_its_meta_file(frame):
    """``_mask.png`` + ``_meta.txt`` (instance id, class id, model) are this backend's instance-map layout."""
    ref, rgb = frame
    assert_same_as_ground_truth(MaskFiles(instances="mask.png", categories="meta.txt")(ref, rgb), ref, rgb)


def test_per_object_masks_read_back_the_ground_truth(frame):
    ref, rgb = frame
    gt = ref.read_ground_truth()
    imap = ref.read_instance_map()
    cats = []
    for k, (i, c) in enumerate(zip(gt.instance_ids, gt.class_ids, strict=True)):
        m = imap == i
        # 0/255 grey, 0/1 grey and 1-bit files all work
        arr = [m.astype(np.uint8) * 255, m.astype(np.uint8), m][k % 3]
        Image.fromarray(arr).save(side(ref, f"mask_{k}.png"))
        cats.append(int(c))
    side(ref, "categories.json").write_text(json.dumps(cats))  # a list: index = k
    assert_same_as_ground_truth(MaskFiles()(ref, rgb), ref, rgb)
    # an object can be ignored, scores from the JSON, min_score through the registry
    entries = {str(k): {"category": c, "score": 0.5 + 0.05 * k} for k, c in enumerate(cats)}
    entries["6"] = "background"
    side(ref, "categories.json").write_text(json.dumps(entries))
    dets = perception.mask_source("mask-files", min_score=0.6)(ref, rgb)
    assert [d.score for d in dets] == pytest.approx([0.6, 0.65, 0.7, 0.75])
    assert [d.class_id for d in dets] == cats[2:6]


def test_bare_image_path_and_the_writer_round_trip(tmp_path, frame):
    ref, rgb = frame
    gt_dets = GroundTruthMasks()(ref, rgb)
    insts = [Instance(d.class_id, 0.9 - 0.1 * j, d.mask, d.box) for j, d in enumerate(gt_dets)]
    image = tmp_path / "photo_color.png"
    Image.fromarray(rgb).save(image)
    assert image_stem(image) == tmp_path / "photo" and image_stem(tmp_path / "a.jpg") == tmp_path / "a"
    for layout in ("instance-map", "per-object"):
        for p in tmp_path.glob("photo_*"):
            if p != image:
                p.unlink()
        written = write_mask_files(image_stem(image), insts, layout=layout)
        assert all(p.is_file() for p in written)
        back = MaskFiles().read(image)
        assert len(back) == len(insts)
        for a, b in zip(back, insts, strict=True):
            assert a.category == b.category and a.score == pytest.approx(b.score) and a.box == b.box
            np.testing.assert_array_equal(a.mask, b.mask)


def test_errors_name_the_file(frame):
    ref, rgb = frame
    stem = ref.stem
    with pytest.raises(FileNotFoundError, match=r"0004: no masks: expected .*0004_instances\.png .*0004_mask_<k>\.png"):
        MaskFiles()(ref, rgb)
    gt = write_instance_map(ref)
    # the categories file
    side(ref, "categories.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"0004_categories\.json: no such categories file"):
        MaskFiles()(ref, rgb)
    side(ref, "categories.json").write_text(json.dumps({"1": "mug", "2": "bottle"}))
    with pytest.raises(ValueError, match=r"0004_instances\.png: instance ids \[3, 4, 5, 6, 7\] have no category"):
        MaskFiles()(ref, rgb)
    bad = {str(int(i)): "mug" for i in gt.instance_ids} | {"3": "teapot"}
    side(ref, "categories.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"categories\.json: entry '3': unknown category 'teapot'; expected one of"):
        MaskFiles()(ref, rgb)
    side(ref, "categories.json").write_text(json.dumps({str(int(i)): "mug" for i in gt.instance_ids} | {"9": "bowl"}))
    with pytest.raises(ValueError, match=r"0004_instances\.png: instance id 9 .* has no pixels \(empty mask\)"):
        MaskFiles()(ref, rgb)
    side(ref, "categories.json").write_text(json.dumps(["mug"] * 7))
    with pytest.raises(ValueError, match=r"categories\.json: expected an object \{id: category\}, got list"):
        MaskFiles()(ref, rgb)
    side(ref, "categories.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"categories\.json: not valid JSON"):
        MaskFiles()(ref, rgb)
    side(ref, "categories.json").write_text(json.dumps({str(int(i)): "mug" for i in gt.instance_ids}))
    # mask of another size than the image
    with pytest.raises(ValueError, match=r"0004_instances\.png: the mask is 640x480 but the image is 320x240"):
        MaskFiles()(ref, rgb[::2, ::2])
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(side(ref, "mask_0.png"))
    with pytest.raises(ValueError, match=r"0004: both an instance map .* choose with layout="):
        MaskFiles()(ref, rgb)
    side(ref, "instances.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"0004_instances\.png: not a readable image"):
        MaskFiles(layout="instance-map")(ref, rgb)
    # per-object: empty mask, missing file, unlisted file, wrong size
    side(ref, "instances.png").unlink()
    side(ref, "categories.json").write_text(json.dumps({"0": "mug"}))
    with pytest.raises(ValueError, match=r"0004_mask_0\.png: the mask is 10x10 but the image is 640x480"):
        MaskFiles()(ref, rgb)
    Image.fromarray(np.zeros(rgb.shape[:2], np.uint8)).save(side(ref, "mask_0.png"))
    with pytest.raises(ValueError, match=r"0004_mask_0\.png: the mask is empty"):
        MaskFiles()(ref, rgb)
    Image.fromarray(np.ones(rgb.shape[:2], np.uint8)).save(side(ref, "mask_0.png"))
    side(ref, "categories.json").write_text(json.dumps({"0": "mug", "1": "bowl"}))
    with pytest.raises(FileNotFoundError, match=r"0004_mask_1\.png: no such mask file \(object 1 is listed"):
        MaskFiles(layout="per-object")(ref, rgb)
    Image.fromarray(np.ones(rgb.shape[:2], np.uint8)).save(side(ref, "mask_2.png"))
    with pytest.raises(ValueError, match=r"categories\.json: no category for the masks \['0004_mask_2\.png'\]"):
        MaskFiles()(ref, rgb)
    side(ref, "categories.txt").write_text("0 mug\n0 bowl\n")
    with pytest.raises(ValueError, match=r"categories\.txt:2: id 0 is listed twice"):
        read_categories(side(ref, "categories.txt"))
    side(ref, "categories.txt").write_text("0\n")
    with pytest.raises(ValueError, match=r"categories\.txt:1: expected '<id> <category>'"):
        read_categories(side(ref, "categories.txt"))
    with pytest.raises(ValueError, match=r"objects: expected a file-name suffix with one '\{k\}'"):
        MaskFiles(objects="mask.png")
    with pytest.raises(ValueError, match="layout: expected"):
        MaskFiles(layout="stacked")
    with pytest.raises(FileNotFoundError, match=r"nothing\.png: no such image"):
        MaskFiles().read(stem.parent / "nothing.png")


def test_mask_files_and_images_share_the_pixel_limit(frame, tmp_path):
    import struct
    import zlib

    ref, rgb = frame
    write_instance_map(ref)
    png = side(ref, "instances.png").read_bytes()  # the real frame's mask, its header claiming 20000x20000
    ihdr = b"IHDR" + struct.pack(">II", 20_000, 20_000) + png[24:29]
    side(ref, "instances.png").write_bytes(png[:12] + ihdr + struct.pack(">I", zlib.crc32(ihdr)) + png[33:])
    with pytest.raises(ValueError, match=r"0004_instances\.png: 400000000 pixels, more than the 89478485"):
        MaskFiles()(ref, rgb)
    # read(image) takes the image's size from its header: a bomb there is named too
    shutil.copy(side(ref, "instances.png"), tmp_path / "photo.png")
    with pytest.raises(ValueError, match=r"photo\.png: 400000000 pixels"):
        MaskFiles().read(tmp_path / "photo.png")
