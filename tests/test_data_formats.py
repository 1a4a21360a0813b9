"""File formats: PFM (both endiannesses, Pf/PF, bottom-up rows), KITTI 16-bit PNG, Middlebury PFM,
RGB images, and clear errors that name the file."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

from sg_stereo.data.formats import (
    StereoDataError,
    image_size,
    read_image,
    read_kitti_disparity,
    read_middlebury_disparity,
    read_pfm,
    read_pfm_header,
    write_kitti_disparity,
    write_pfm,
)


# ------------------------------------------------------------------------------------------ PFM
@pytest.mark.parametrize("little_endian", [True, False])
@pytest.mark.parametrize("channels", [1, 3])
def test_pfm_roundtrip_exact(tmp_path, little_endian, channels):
    rng = np.random.default_rng(0)
    shape = (5, 7) if channels == 1 else (5, 7, 3)
    arr = (rng.standard_normal(shape) * 100).astype(np.float32)
    arr.flat[0] = np.inf  # non-finite values survive too
    path = tmp_path / "a.pfm"
    write_pfm(path, arr, little_endian=little_endian)
    head = path.read_bytes()[:2]
    assert head == (b"Pf" if channels == 1 else b"PF")
    out = read_pfm(path)
    assert out.dtype == np.float32
    assert out.shape == shape
    assert out.dtype.byteorder in ("=", "|", "<" if np.little_endian else ">")
    np.testing.assert_array_equal(out, arr)
    assert read_pfm_header(path) == (5, 7, channels)


@pytest.mark.parametrize("endian,scale", [("<", "-1.0"), (">", "1.0")])
def test_pfm_hand_written_bottom_up(tmp_path, endian, scale):
    """A file written byte by byte: the first stored row is the *bottom* image row."""
    rows_bottom_up = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]  # stored order
    body = b"".join(struct.pack(f"{endian}3f", *r) for r in rows_bottom_up)
    path = tmp_path / "hand.pfm"
    path.write_bytes(b"Pf\n3 2\n" + scale.encode() + b"\n" + body)
    out = read_pfm(path)
    np.testing.assert_array_equal(out, np.array([[4.0, 5.0, 6.0], [1.0, 2.0, 3.0]], dtype=np.float32))


def test_pfm_colour_hand_written(tmp_path):
    body = struct.pack("<6f", 1, 2, 3, 4, 5, 6)  # one row, two RGB pixels
    path = tmp_path / "c.pfm"
    path.write_bytes(b"PF\n2 1\n-1\n" + body)
    np.testing.assert_array_equal(read_pfm(path), np.array([[[1, 2, 3], [4, 5, 6]]], dtype=np.float32))


def test_pfm_truncated_names_file(tmp_path):
    path = tmp_path / "trunc.pfm"
    write_pfm(path, np.ones((8, 8), np.float32))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 10])
    with pytest.raises(StereoDataError, match="truncated") as e:
        read_pfm(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize(
    "content,what",
    [(b"P6\n2 2\n255\n" + b"\0" * 12, "not a PFM"), (b"Pf\n2 x\n-1\n", "corrupt"), (b"Pf\n2", "truncated"),
     (b"Pf\n2 2\n0\n" + b"\0" * 16, "scale")],
)
def test_pfm_bad_header_names_file(tmp_path, content, what):
    path = tmp_path / "bad.pfm"
    path.write_bytes(content)
    with pytest.raises(StereoDataError, match=what) as e:
        read_pfm(path)
    assert str(path) in str(e.value)


def test_missing_file_names_path(tmp_path):
    for fn in (read_pfm, read_image, read_kitti_disparity):
        with pytest.raises(StereoDataError, match="does not exist") as e:
            fn(tmp_path / "nope.xyz")
        assert str(tmp_path / "nope.xyz") in str(e.value)


# ---------------------------------------------------------------------------------------- KITTI
def test_kitti_disparity_roundtrip(tmp_path):
    rng = np.random.default_rng(1)
    raw = rng.integers(1, 65536, size=(6, 9)).astype(np.float64)
    disp = raw / 256.0  # exactly representable
    disp[0, 0] = 0.0  # invalid
    disp[1, 1] = np.nan  # invalid
    disp[2, 2] = -3.0  # invalid
    path = tmp_path / "000000_10.png"
    write_kitti_disparity(path, disp)
    stored = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert stored.dtype == np.uint16
    d, v = read_kitti_disparity(path)
    assert d.dtype == np.float32
    assert v.dtype == bool
    expect_valid = np.ones((6, 9), bool)
    expect_valid[0, 0] = expect_valid[1, 1] = expect_valid[2, 2] = False
    np.testing.assert_array_equal(v, expect_valid)
    np.testing.assert_array_equal(d[v], disp[v].astype(np.float32))
    assert (d[~v] == 0).all()


def test_kitti_disparity_rounding_and_clipping(tmp_path):
    disp = np.array([[1.0 / 256 * 10.4, 1.0 / 256 * 10.6, 300.0, 1e-4]])
    path = tmp_path / "r.png"
    write_kitti_disparity(path, disp)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(raw, [[10, 11, 65535, 0]])  # round, clip, too small -> invalid


def test_kitti_disparity_8bit_is_an_error(tmp_path):
    path = tmp_path / "eight.png"
    cv2.imwrite(str(path), np.full((4, 4), 7, np.uint8))
    with pytest.raises(StereoDataError, match="16-bit") as e:
        read_kitti_disparity(path)
    assert str(path) in str(e.value)


# ----------------------------------------------------------------------------------- Middlebury
def test_middlebury_inf_is_invalid(tmp_path):
    d = np.array([[10.5, np.inf], [0.0, 3.25]], dtype=np.float32)
    path = tmp_path / "disp0GT.pfm"
    write_pfm(path, d, little_endian=True)
    disp, valid = read_middlebury_disparity(path)
    np.testing.assert_array_equal(valid, [[True, False], [False, True]])
    np.testing.assert_array_equal(disp, [[10.5, 0.0], [0.0, 3.25]])


# --------------------------------------------------------------------------------------- images
def test_read_image_rgb_order_and_gray(tmp_path):
    bgr = np.zeros((3, 4, 3), np.uint8)
    bgr[..., 0] = 10  # blue
    bgr[..., 2] = 200  # red
    p = tmp_path / "c.png"
    cv2.imwrite(str(p), bgr)
    img = read_image(p)
    assert img.shape == (3, 4, 3)
    assert img.dtype == np.uint8
    assert (img[..., 0] == 200).all()
    assert (img[..., 2] == 10).all()
    g = tmp_path / "g.png"
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4)
    cv2.imwrite(str(g), gray)
    img = read_image(g)
    assert img.shape == (3, 4, 3)
    for c in range(3):
        np.testing.assert_array_equal(img[..., c], gray)
    assert image_size(g) == (3, 4)


def test_corrupt_png_names_file(tmp_path):
    p = tmp_path / "broken.png"
    cv2.imwrite(str(p), np.zeros((20, 20, 3), np.uint8))
    p.write_bytes(p.read_bytes()[:40])
    with pytest.raises(StereoDataError, match="could not decode") as e:
        read_image(p)
    assert str(p) in str(e.value)
