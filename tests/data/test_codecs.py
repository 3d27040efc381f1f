"""Image, depth and text codecs of data.codecs: the real REAL275 files, and each bad input's error."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest
from PIL import Image

from monodiff9d.data.codecs import (
    MAX_DEPTH_M,
    MAX_IMAGE_PIXELS,
    check_depth,
    open_image,
    read_color,
    read_coord,
    read_depth,
    read_depth_array,
    read_mask,
    read_meta,
    read_npy,
    read_npy_header,
)
from monodiff9d.io import read_json

FRAME = "Real/test/scene_4/0004"


def test_real_frame_codecs(real275_dir):
    p = real275_dir / FRAME
    rgb = read_color(f"{p}_color.png")
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    # Pillow gives file (RGB) order: the same array as OpenCV's imread(...)[:, :, ::-1].
    np.testing.assert_array_equal(rgb, np.asarray(Image.open(f"{p}_color.png").convert("RGB")))
    depth = read_depth(f"{p}_depth.png")
    assert depth.shape == (480, 640) and depth.dtype == np.float32
    raw = np.asarray(Image.open(f"{p}_depth.png"))
    np.testing.assert_allclose(depth, raw / 1000.0, rtol=1e-6)
    mask = read_mask(f"{p}_mask.png")
    assert sorted(np.unique(mask).tolist()) == [1, 2, 3, 4, 5, 6, 7, 255]
    coord = read_coord(f"{p}_coord.png")
    on = mask != 255
    assert coord.shape == (480, 640, 3) and np.all(np.abs(coord[on]) <= 0.5 + 1e-6)
    meta = read_meta(f"{p}_meta.txt")
    assert meta[0] == (1, 6, "mug_anastasia_norm") and len(meta) == 7


def test_coord_matches_the_generators_encoding(real275_dir):
    from monodiff9d.data.synthetic import coord_png_to_nocs

    p = real275_dir / f"{FRAME}_coord.png"
    np.testing.assert_allclose(read_coord(p), coord_png_to_nocs(np.asarray(Image.open(p))), atol=1e-6)


def test_camera_encoded_depth(tmp_path):
    # CAMERA25's 3-channel encoding: value = G * 256 + R (OpenCV's channels 1 and 2), 32001 = none.
    a = np.zeros((2, 3, 3), np.uint8)
    a[0, 0] = (0xE8, 0x03, 0)  # 1000 mm
    a[0, 1] = (32001 % 256, 32001 // 256, 0)
    Image.fromarray(a).save(tmp_path / "d.png")
    d = read_depth(tmp_path / "d.png")
    assert d[0, 0] == pytest.approx(1.0) and d[0, 1] == 0 and d[1, 2] == 0


def test_colour_mask_gives_the_red_channel(tmp_path):
    a = np.zeros((4, 4, 3), np.uint8)
    a[..., 0], a[..., 1], a[..., 2] = 7, 200, 100
    Image.fromarray(a).save(tmp_path / "m.png")
    assert np.all(read_mask(tmp_path / "m.png") == 7)


def test_depth_array_squeezes_and_checks(tmp_path):
    np.save(tmp_path / "a.npy", np.full((1, 1, 4, 5), 0.7, np.float32))
    d = read_depth_array(tmp_path / "a.npy", shape=(4, 5))
    assert d.shape == (4, 5) and np.allclose(d, 0.7)
    np.save(tmp_path / "n.npy", np.array([[np.nan, -1.0, 2.0]]))
    assert read_depth_array(tmp_path / "n.npy").tolist() == [[0.0, 0.0, 2.0]]
    with pytest.raises(
        ValueError, match=r"a\.npy: expected an \(4, 6\) depth map .* shape \(4, 5\) \(the image is 6x4\)"
    ):
        read_depth_array(tmp_path / "a.npy", shape=(4, 6))
    np.save(tmp_path / "o.npy", np.array([{"x": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match=r"o\.npy: not a readable \.npy \(object arrays are pickles: refused"):
        read_depth_array(tmp_path / "o.npy")
    np.save(tmp_path / "v.npy", np.zeros(5))
    with pytest.raises(ValueError, match=r"v\.npy: expected an \(H, W\) depth map in metres, got float64 shape \(5,\)"):
        read_depth_array(tmp_path / "v.npy")


@pytest.mark.parametrize(
    "reader", [read_color, read_depth, read_mask, read_coord, read_meta, read_depth_array, read_json]
)
def test_missing_files_are_named(tmp_path, reader):
    with pytest.raises(FileNotFoundError, match=r"nope\.x: no such file \(expected "):
        reader(tmp_path / "nope.x")


@pytest.mark.parametrize("reader", [read_color, read_depth, read_mask, read_coord])
def test_corrupt_images_are_named(tmp_path, reader):
    f = tmp_path / "bad.png"
    good = tmp_path / "good.png"
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(good)
    f.write_bytes(good.read_bytes()[:40])
    with pytest.raises(ValueError, match=r"bad\.png: not a readable image"):
        reader(f)


def test_wrong_image_kinds(tmp_path):
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(tmp_path / "grey8.png")
    with pytest.raises(ValueError, match=r"grey8\.png: image mode 'L' is not a depth encoding"):
        read_depth(tmp_path / "grey8.png")
    Image.fromarray(np.zeros((4, 4), np.uint16)).save(tmp_path / "d16.png")
    with pytest.raises(ValueError, match=r"d16\.png: a 16-bit single-channel image \(mode 'I;16'\): a depth map\?"):
        read_color(tmp_path / "d16.png")
    with pytest.raises(ValueError, match=r"d16\.png: image mode .* is not an 8-bit instance mask"):
        read_mask(tmp_path / "d16.png")


def test_bad_meta_and_json(tmp_path):
    (tmp_path / "m.txt").write_text("1 6\n")
    with pytest.raises(ValueError, match=r"m\.txt:1: expected 'instance_id class_id model'"):
        read_meta(tmp_path / "m.txt")
    (tmp_path / "c.txt").write_text("3 1 02876657 abc\n\nx 1 m\n")
    with pytest.raises(ValueError, match=r"c\.txt:3: instance and class ids must be integers"):
        read_meta(tmp_path / "c.txt")
    (tmp_path / "c.txt").write_text("3 1 02876657 abc\n")
    assert read_meta(tmp_path / "c.txt") == [(3, 1, "02876657/abc")]
    (tmp_path / "j").write_bytes(pickle.dumps(1))
    with pytest.raises(ValueError, match=r"j: not valid JSON"):
        read_json(tmp_path / "j")


# -- the one depth check -------------------------------------------------------------------------------------------


def _real_depth_mm(real275_dir) -> np.ndarray:
    return np.asarray(Image.open(real275_dir / f"{FRAME}_depth.png"))  # uint16 millimetres, 0 = none


def test_check_depth_keeps_metres_and_zeroes_unknowns():
    raw = np.array([[0.5, np.nan, np.inf], [-np.inf, -2.0, 100.0]], np.float64)
    before = raw.copy()
    d = check_depth(raw, "x")
    assert d.dtype == np.float32 and d.tolist() == [[0.5, 0.0, 0.0], [0.0, 0.0, 100.0]]
    np.testing.assert_array_equal(raw, before)  # the caller's array is not modified
    assert check_depth(np.full((1, 1, 2, 3), 1.25, np.float16), "x", (2, 3, 3)).tolist() == [[1.25] * 3] * 2
    assert MAX_DEPTH_M == 100.0


def test_integer_depth_is_refused_with_the_millimetre_hint(real275_dir, tmp_path):
    mm = _real_depth_mm(real275_dir)  # the real frame: median 1274 mm, up to 1868
    for dtype in (np.int64, np.uint16):
        np.save(tmp_path / "mm.npy", mm.astype(dtype))
        with pytest.raises(
            ValueError,
            match=rf"mm\.npy: integer depth \({np.dtype(dtype)}\); expected a float .*"
            r"median 1274, up to 1868\) look like millimetres",
        ):
            read_depth_array(tmp_path / "mm.npy", shape=(480, 640))
    with pytest.raises(ValueError, match=r"est: integer depth \(int32\); .*\(convert it to float32 metres\)"):
        check_depth(np.ones((2, 2), np.int32), "est")
    # in float millimetres, the range check names the unit instead
    np.save(tmp_path / "mmf.npy", mm.astype(np.float32))
    with pytest.raises(
        ValueError,
        match=r"mmf\.npy: depths up to 1868 m \(\d+ pixels beyond 100 m.*median 1274\); "
        r"expected metres: millimetres \(divide by 1000\)",
    ):
        read_depth_array(tmp_path / "mmf.npy")


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (np.full((2, 2), 1e30, np.float32), r"depths up to 1e\+30 m \(4 pixels beyond 100 m"),
        (np.full((2, 2), 1e300), r"depths up to 1e\+300 m"),  # not cast to float32 inf and zeroed
        (np.full((2, 2), 100.001), r"depths up to 100\.001 m"),
        (np.full((2, 2), 1 + 2j), r"complex depth; expected a real float array of metres"),
        (np.ones((2, 2), bool), r"a boolean array \(a mask\?\)"),
        (np.array([["a", "b"]]), r"a <U1 array"),
        ([[1.0], [2.0, 3.0]], r"expected a depth map \(a float array of metres\), got list"),
    ],
)
def test_check_depth_refuses(value, message):
    with pytest.raises(ValueError, match=r"^depth of image_0: " + message):
        check_depth(value, "depth of image_0")


def test_depth_pngs_go_through_the_range_check(real275_dir):
    path = real275_dir / f"{FRAME}_depth.png"
    assert read_depth(path).max() == pytest.approx(1.868)
    with pytest.raises(ValueError, match=r"0004_depth\.png: depths up to 1868 m"):
        read_depth(path, units_per_metre=1.0)  # millimetres read as metres


# -- bounded .npy reads ----------------------------------------------------------------------------------------------


def _npy_claiming(path, data: np.ndarray, shape) -> None:
    """``data``'s .npy whose header claims ``shape``: a real array under a damaged header."""
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": data.dtype.str, "fortran_order": False, "shape": shape})
        f.write(data.tobytes())


def test_npy_header_is_checked_against_the_file_size(real275_dir, tmp_path):
    metres = (_real_depth_mm(real275_dir) / 1000).astype(np.float32)
    _npy_claiming(tmp_path / "big.npy", metres, (200_000, 200_000))  # 160 GB claimed, 1.2 MB held
    with pytest.raises(
        ValueError,
        match=r"big\.npy: not a readable \.npy \(the header promises a float32 array of "
        r"shape \(200000, 200000\), 160000000000 bytes, but the file holds 1228800;",
    ):
        read_depth_array(tmp_path / "big.npy")
    np.save(tmp_path / "ok.npy", metres)
    good = (tmp_path / "ok.npy").read_bytes()
    (tmp_path / "cut.npy").write_bytes(good[:-1])
    with pytest.raises(
        ValueError, match=r"cut\.npy: not a readable \.npy .* 1228800 bytes, but the file holds 1228799"
    ):
        read_npy(tmp_path / "cut.npy")
    (tmp_path / "long.npy").write_bytes(good + b"\0" * 4)
    with pytest.raises(ValueError, match=r"long\.npy: not a readable \.npy .* the file holds 1228804"):
        read_npy(tmp_path / "long.npy")
    (tmp_path / "head.npy").write_bytes(good[:5])
    with pytest.raises(ValueError, match=r"head\.npy: not a readable \.npy header"):
        read_npy(tmp_path / "head.npy")
    np.testing.assert_array_equal(read_depth_array(tmp_path / "ok.npy", (480, 640)), metres)
    assert read_npy_header(tmp_path / "ok.npy")[:3] == ((480, 640), np.dtype(np.float32), False)


# -- images: decompression bombs, photos and depth maps -------------------------------------------------------------


def _png_claiming(png: bytes, width: int, height: int) -> bytes:
    """A real PNG whose IHDR (CRC fixed) claims ``width`` x ``height``."""
    import struct
    import zlib

    ihdr = b"IHDR" + struct.pack(">II", width, height) + png[24:29]
    return png[:12] + ihdr + struct.pack(">I", zlib.crc32(ihdr)) + png[33:]


@pytest.mark.parametrize("reader", [read_color, read_depth, read_mask, read_coord])
@pytest.mark.parametrize(("w", "h", "shown"), [(20_000, 20_000, "400000000"), (10_000, 10_000, "10000x10000")])
def test_decompression_bombs_are_one_error(real275_dir, tmp_path, reader, w, h, shown):
    # 4e8 pixels: beyond twice Pillow's limit (Pillow raises); 1e8: between its limit and twice it (Pillow only
    # warns): both are one ValueError naming the file, and no warning.
    raw = (real275_dir / f"{FRAME}_color.png").read_bytes()
    (tmp_path / "bomb.png").write_bytes(_png_claiming(raw, w, h))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=rf"bomb\.png: {shown} pixels, more than the 89478485 an image may have"):
            reader(tmp_path / "bomb.png")


def test_the_pixel_limit_is_monodiff9ds_not_pillows_global(real275_dir, tmp_path, monkeypatch):
    from PIL import Image as PILImage

    raw = (real275_dir / f"{FRAME}_color.png").read_bytes()
    (tmp_path / "bomb.png").write_bytes(_png_claiming(raw, 10_000, 10_000))
    monkeypatch.setattr(PILImage, "MAX_IMAGE_PIXELS", None)  # a caller that turned Pillow's check off
    with pytest.raises(ValueError, match=r"bomb\.png: 10000x10000 pixels"):
        read_color(tmp_path / "bomb.png")
    monkeypatch.setattr(PILImage, "MAX_IMAGE_PIXELS", 1000)  # ... or lowered it: the message still names the file
    with pytest.raises(ValueError, match=r"bomb\.png: 100000000 pixels, more than the 2000 Pillow is set to allow"):
        read_color(tmp_path / "bomb.png")
    monkeypatch.undo()
    assert MAX_IMAGE_PIXELS == 89_478_485
    with open_image(real275_dir / f"{FRAME}_color.png", "x", load=False) as im:
        assert im.size == (640, 480)


def test_read_color_takes_photos_and_refuses_depth_maps(real275_dir, tmp_path):
    path = real275_dir / f"{FRAME}_color.png"
    rgb = read_color(path)
    photo = Image.open(path)
    for mode in ("L", "P", "RGBA", "LA"):  # 8-bit grey, palette and RGBA photos work as before
        photo.convert(mode).save(tmp_path / f"{mode}.png")
        np.testing.assert_array_equal(
            read_color(tmp_path / f"{mode}.png"), np.asarray(photo.convert(mode).convert("RGB"))
        )
    photo.convert("RGBA").save(tmp_path / "RGBA.png")
    np.testing.assert_array_equal(read_color(tmp_path / "RGBA.png"), rgb)
    with pytest.raises(
        ValueError,
        match=r"0004_depth\.png: a 16-bit single-channel image \(mode 'I;16'\): a depth "
        r"map\? expected an 8-bit RGB colour photo",
    ):
        read_color(real275_dir / f"{FRAME}_depth.png")
    mm = _real_depth_mm(real275_dir)
    Image.fromarray(mm.astype(np.int32)).save(tmp_path / "d32.tif")
    with pytest.raises(ValueError, match=r"d32\.tif: a 32-bit integer single-channel image \(mode 'I'\): a depth map"):
        read_color(tmp_path / "d32.tif")
    Image.fromarray(mm.astype(np.float32) / 1000).save(tmp_path / "df.tif")
    with pytest.raises(ValueError, match=r"df\.tif: a 32-bit float single-channel image \(mode 'F'\): a depth map"):
        read_color(tmp_path / "df.tif")
    photo.convert("1").save(tmp_path / "bw.png")
    with pytest.raises(ValueError, match=r"bw\.png: a 1-bit image \(mode '1'\): a mask\?"):
        read_color(tmp_path / "bw.png")
