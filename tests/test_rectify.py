"""Rectification (sg_stereo.rectify): every calibration format and ``auto`` on pairs unrectified in the test,
bad calibration files, too few matches, and ``predict(rectify=...)`` / ``sg-stereo predict --rectify``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sg_stereo.rectify import (StereoRig, load_calibration, map_disparity, read_kitti_calibration, rectify,
                               rectify_pair, rectify_uncalibrated, vertical_offset, write_opencv_calibration)

H, W, FOCAL, BASELINE = 192, 384, 300.0, 0.12
K = np.array([[FOCAL, 0, W / 2], [0, FOCAL, H / 2], [0, 0, 1.0]])


@pytest.fixture(scope="module")
def case():
    """A rendered rectified pair whose right camera is then turned by a known rotation (the right view warped by
    ``K R K^-1``): the rig is ``R``, ``T = R @ (-B, 0, 0)``."""
    from sg_stereo.data.synthetic.render import render_pair

    pair = render_pair(H, W, 48, seed=3, textures="natural", generator_version="2")  # a well-textured draw
    rotation = cv2.Rodrigues(np.deg2rad([0.8, -1.0, 1.2]))[0]
    h_right = K @ rotation @ np.linalg.inv(K)
    right = cv2.warpPerspective(pair.right, h_right, (W, H), flags=cv2.INTER_LINEAR)
    rig = StereoRig(K, np.zeros(5), K, np.zeros(5), rotation, rotation @ np.array([-BASELINE, 0, 0]), (W, H))
    return pair, right, h_right, rig


def gt_row_offset(pair, rectified, h_right) -> float:
    """The median row difference of the ground-truth correspondences after rectification (no features)."""
    _, rows = map_disparity(pair.disparity, rectified.H1, rectified.H2 @ h_right, ~pair.occlusion)
    return float(np.nanmedian(np.abs(rows)))


def test_the_test_pair_is_unrectified(case):
    pair, right, h_right, _ = case
    before, matches = vertical_offset(pair.left, right)
    assert matches >= 50 and before > 1.5
    assert vertical_offset(pair.left, pair.right)[0] < 0.3
    _, rows = map_disparity(pair.disparity, np.eye(3), h_right, ~pair.occlusion)
    assert np.nanmedian(np.abs(rows)) > 1.5


def write_kitti(path, rig: StereoRig, left_pose=(np.eye(3), np.zeros(3))):
    """A calib_cam_to_cam.txt with camera 02 at ``left_pose`` (from camera 00) and 03 the rig's right camera."""
    r2, t2 = left_pose
    r3 = rig.R @ r2
    t3 = rig.R @ t2 + rig.T
    fmt = lambda a: " ".join(f"{v:.12e}" for v in np.ravel(a))  # noqa: E731
    lines = ["calib_time: 09-Jan-2012 13:57:47", "corner_dist: 9.950000e-02"]
    for cam, k, d, r, t in (("02", rig.K1, rig.D1, r2, t2), ("03", rig.K2, rig.D2, r3, t3)):
        lines += [f"S_{cam}: {W:.6e} {H:.6e}", f"K_{cam}: {fmt(k)}", f"D_{cam}: {fmt(d)}", f"R_{cam}: {fmt(r)}",
                  f"T_{cam}: {fmt(t)}", f"S_rect_{cam}: {W:.6e} {H:.6e}"]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("fmt", ["yaml", "xml", "kitti"])
def test_rectify_from_a_calibration_file(case, tmp_path, fmt):
    pair, right, h_right, rig = case
    if fmt == "kitti":
        left_pose = (cv2.Rodrigues(np.array([0.01, 0.02, -0.01]))[0], np.array([0.06, 0.0, 0.0]))
        path = write_kitti(tmp_path / "calib_cam_to_cam.txt", rig, left_pose)
        read = read_kitti_calibration(path)
        np.testing.assert_allclose(read.R, rig.R, atol=1e-9)  # the relative pose of 03 from 02
        np.testing.assert_allclose(read.T, rig.T, atol=1e-9)
    else:
        path = write_opencv_calibration(tmp_path / f"stereo.{fmt}", rig)
    loaded = load_calibration(path)
    np.testing.assert_allclose(loaded.K1, rig.K1)
    np.testing.assert_allclose(loaded.T, rig.T, atol=1e-9)
    out = rectify(pair.left, right, path)
    assert out.method == "calibration" and out.left.shape == pair.left.shape and out.left.dtype == np.uint8
    offset, matches = vertical_offset(out.left, out.right)
    assert offset < 0.5 and matches >= 50
    assert gt_row_offset(pair, out, h_right) < 1e-3          # exact: no distortion in this rig
    calib = out.calibration
    assert calib.baseline == pytest.approx(BASELINE, rel=1e-6) and calib.doffs == pytest.approx(0, abs=1e-6)
    assert calib.fx == pytest.approx(calib.fy) and 0.8 * FOCAL < calib.fx < 1.3 * FOCAL


def test_rectify_with_lens_distortion(case):
    """A distorted right lens: the distortion model of the calibration is undone with the rotation."""
    pair, _, _, rig = case
    d2 = np.array([-0.08, 0.02, 0.0, 0.0, 0.0])
    # distort the (rotated) right view: each distorted pixel takes the undistorted pixel it comes from
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    pts = cv2.undistortPoints(np.stack([xs.ravel(), ys.ravel()], 1)[:, None], K, d2, P=K).reshape(H, W, 2)
    h_right = K @ rig.R @ np.linalg.inv(K)
    rotated = cv2.warpPerspective(pair.right, h_right, (W, H), flags=cv2.INTER_LINEAR)
    distorted = cv2.remap(rotated, pts[..., 0], pts[..., 1], cv2.INTER_LINEAR)
    distorted_rig = StereoRig(K, np.zeros(5), K, d2, rig.R, rig.T, (W, H))
    before = vertical_offset(pair.left, distorted)[0]
    out = rectify_pair(pair.left, distorted, distorted_rig)
    assert vertical_offset(out.left, out.right)[0] < min(0.5, before / 3)


def test_middlebury_calibration_is_already_rectified(case, tmp_path):
    pair, *_ = case
    path = tmp_path / "calib.txt"
    path.write_text(f"cam0=[{FOCAL} 0 {W / 2}; 0 {FOCAL} {H / 2}; 0 0 1]\ncam1=[{FOCAL} 0 {W / 2 + 7.5}; 0 {FOCAL} {H / 2}; "
                    f"0 0 1]\ndoffs=7.5\nbaseline=120.0\nwidth={W}\nheight={H}\nndisp=64\n")
    out = rectify(pair.left, pair.right, path)
    assert out.method == "identity"
    np.testing.assert_array_equal(out.left, pair.left)
    np.testing.assert_array_equal(out.right, pair.right)
    assert out.calibration.doffs == 7.5 and out.calibration.baseline == pytest.approx(0.12)


def test_calibration_of_another_resolution_is_scaled(case, tmp_path):
    pair, right, h_right, rig = case
    big = rig.scaled(2.0)
    assert big.image_size == (2 * W, 2 * H)
    path = write_opencv_calibration(tmp_path / "big.yaml", big)
    out = rectify(pair.left, right, path)
    assert gt_row_offset(pair, out, h_right) < 1e-3
    wrong = write_opencv_calibration(tmp_path / "wrong.yaml", StereoRig(K, np.zeros(5), K, np.zeros(5), rig.R, rig.T, (W, W)))
    with pytest.raises(ValueError, match="calibrated for 384x384 images, but the images are 384x192"):
        rectify(pair.left, right, wrong)


def test_auto_rectification(case):
    pair, right, h_right, _ = case
    out = rectify_uncalibrated(pair.left, right)
    assert out.method == "auto" and out.calibration is None and out.matches >= 50
    assert vertical_offset(out.left, out.right)[0] < 0.5
    assert gt_row_offset(pair, out, h_right) < 0.5
    # the disparities stay close to the rendered ones (quasi-Euclidean, not Hartley's sheared projective frame)
    gt, _ = map_disparity(pair.disparity, out.H1, out.H2 @ h_right, ~pair.occlusion)
    both = np.isfinite(gt)
    slope = np.polyfit(pair.disparity[both], gt[both], 1)[0]
    assert 0.85 < slope < 1.15


def test_too_few_matches(case):
    flat = np.full((H, W, 3), 128, np.uint8)
    with pytest.raises(ValueError, match=r"too few feature matches \(0 consistent matches"):
        rectify(flat, flat, "auto")
    pair, *_ = case
    noise = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match="too few feature matches"):
        rectify(pair.left, noise, "auto")


@pytest.mark.parametrize("text, message", [
    ("%YAML:1.0\n---\nK1: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n",
     "needs K1, K2, R and T; missing K2, R, T"),
    ("hello world\n", "not a calibration this package reads"),
    ("K_02: 1 2 3\n", "not a KITTI calib_cam_to_cam.txt for cameras 02/03"),
    ("cam0=[1 0 0; 0 1 0]\nbaseline=100\n", "cam0 must be a 3x3 matrix"),
])
def test_bad_calibration_files(tmp_path, text, message):
    path = tmp_path / ("calib.yaml" if text.startswith("%YAML") else "calib.txt")
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as info:
        load_calibration(path)
    assert str(path) in str(info.value)


def test_bad_rigs(tmp_path):
    good = dict(K1=K, D1=np.zeros(5), K2=K, D2=np.zeros(5), R=np.eye(3), T=np.array([-0.1, 0, 0]), source="x.yaml")
    with pytest.raises(ValueError, match="x.yaml: T\\[0\\] = 0.1 > 0.*swap the two images"):
        StereoRig(**{**good, "T": np.array([0.1, 0, 0])})
    with pytest.raises(ValueError, match="not mostly horizontal"):
        StereoRig(**{**good, "T": np.array([-0.01, 0.1, 0])})
    with pytest.raises(ValueError, match="R is not a rotation matrix"):
        StereoRig(**{**good, "R": 2 * np.eye(3)})
    with pytest.raises(ValueError, match="K2 is not an intrinsic matrix"):
        StereoRig(**{**good, "K2": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="D1 must hold 4, 5, 8, 12 or 14"):
        StereoRig(**{**good, "D1": np.zeros(3)})
    with pytest.raises(ValueError, match="holds NaN"):
        StereoRig(**{**good, "K1": np.array([[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]])})
    with pytest.raises(ValueError, match="does not exist"):
        load_calibration(tmp_path / "missing.yaml")


def test_predict_with_rectify(case, tmp_path):
    """``predict(rectify=file)`` equals predicting the rectified pair, carries the rectification, and takes depth
    from the rectified calibration; the predictions are close to the rectified ground truth."""
    from sg_stereo import StereoPredictor

    pair, right, h_right, rig = case
    path = write_opencv_calibration(tmp_path / "rig.yaml", rig)
    predictor = StereoPredictor()
    res = predictor.predict(pair.left, right, rectify=str(path))
    manual = rectify(pair.left, right, path)
    np.testing.assert_array_equal(res.left_image, manual.left)
    np.testing.assert_allclose(res.disparity, predictor.predict(manual.left, manual.right).disparity, atol=1e-5)
    assert res.rectification.calibration.baseline == pytest.approx(BASELINE)
    calib = res.rectification.calibration
    finite = res.disparity > 1
    np.testing.assert_allclose(res.depth[finite], calib.fx * calib.baseline / res.disparity[finite], rtol=1e-5)
    gt, _ = map_disparity(pair.disparity, manual.H1, manual.H2 @ h_right, ~pair.occlusion)
    unrectified = predictor.predict(pair.left, right).disparity
    both = np.isfinite(gt)
    raw_gt, _ = map_disparity(pair.disparity, np.eye(3), h_right, ~pair.occlusion)
    raw = np.isfinite(raw_gt)
    epe_rectified = np.abs(res.disparity - gt)[both].mean()
    epe_raw = np.abs(unrectified - raw_gt)[raw].mean()
    assert epe_rectified < 0.5 * epe_raw
    cloud = res.point_cloud()  # the rectified intrinsics
    assert len(cloud) > 0.5 * finite.sum()
    with pytest.raises(TypeError, match="rectify must be None, 'auto', a calibration file or a StereoRig"):
        predictor.predict(pair.left, right, rectify=3)
    with pytest.raises(ValueError, match="calibration file does not exist"):
        predictor.predict(pair.left, right, rectify=str(tmp_path / "nope.yaml"))


def test_cli_rectify(case, tmp_path, capsys):
    from helpers import run_main

    from sg_stereo.commands.predict import main
    from sg_stereo.data.formats import read_image

    pair, right, _, rig = case
    cv2.imwrite(str(tmp_path / "l.png"), pair.left[..., ::-1])
    cv2.imwrite(str(tmp_path / "r.png"), right[..., ::-1])
    path = write_opencv_calibration(tmp_path / "rig.yaml", rig)
    out = tmp_path / "out"
    assert main([str(tmp_path / "l.png"), str(tmp_path / "r.png"), "--rectify", str(path), "--ply", "-o", str(out)]) == 0
    np.testing.assert_array_equal(read_image(out / "l_rect_left.png"), rectify(pair.left, right, path).left)
    assert (out / "l.ply").is_file() and (out / "l_depth.pfm").is_file()
    bad = tmp_path / "bad.yaml"
    bad.write_text("%YAML:1.0\n---\nR: 1\n")
    capsys.readouterr()
    assert run_main(main, [str(tmp_path / "l.png"), str(tmp_path / "r.png"), "--rectify", str(bad)]) == 2
    assert capsys.readouterr().err.strip() == f"error: --rectify {bad}: R is not a matrix (an !!opencv-matrix or a list of numbers)"
    assert not (tmp_path / "predictions").exists()


def test_opencv_matrix_that_is_not_a_matrix(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("%YAML:1.0\n---\nK1: 3\nK2: [1, 2]\nR: 1\nT: [0, 0, 0]\n")
    with pytest.raises(ValueError, match="bad.yaml: K1 is not a matrix"):
        load_calibration(path)
