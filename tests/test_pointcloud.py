"""Point clouds: PredictionResult.point_cloud, PLY files (plyfile), Middlebury calib.txt and ``--ply``.

The acceptance test builds a result from the Motorcycle pair's ground truth (scikit-image ships it at
quarter resolution) and its Middlebury calibration, writes the PLY and reads it back.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("plyfile")

from sg_stereo.inference import (  # noqa: E402
    PointCloud,
    PredictionResult,
    StereoPredictor,
    read_middlebury_calib,
    read_ply,
    write_ply,
)
from sg_stereo.inference.pointcloud import disparity_to_point_cloud  # noqa: E402

# Middlebury 2014 Motorcycle (perfect), full resolution
MOTORCYCLE_CALIB = """cam0=[3979.911 0 1244.772; 0 3979.911 1019.507; 0 0 1]
cam1=[3979.911 0 1369.115; 0 3979.911 1019.507; 0 0 1]
doffs=124.343
baseline=193.001
width=2964
height=2000
ndisp=270
isint=0
vmin=23
vmax=245
dyavg=0
dymax=0
"""


def make_result(disparity: np.ndarray, image: np.ndarray | None = None) -> PredictionResult:
    d = disparity.astype(np.float32)
    return PredictionResult(d, np.zeros_like(d), np.zeros(d.shape + (3,), np.uint8), left_image=image)


def test_formula_and_filtering():
    d = np.array([[10.0, 0.0, -2.0, np.nan], [np.inf, 5.0, 1.0, 20.0]], np.float32)
    image = np.arange(2 * 4 * 3, dtype=np.uint8).reshape(2, 4, 3)
    fx, fy, cx, cy, b, doffs = 100.0, 90.0, 1.5, 0.5, 0.2, 1.0
    cloud = make_result(d, image).point_cloud(fx, fy, cx, cy, b, doffs=doffs)
    # kept: d + doffs > 0 and finite -> (0,0)=10, (0,1)=0 (+1), (1,1)=5, (1,2)=1, (1,3)=20; (0,2): -2 + 1 < 0
    keep = [(0, 0), (0, 1), (1, 1), (1, 2), (1, 3)]
    assert isinstance(cloud, PointCloud) and len(cloud) == len(keep)
    xyz, rgb = cloud
    assert xyz.dtype == np.float32 and rgb.dtype == np.uint8 and xyz.shape == rgb.shape == (5, 3)
    for k, (v, u) in enumerate(keep):
        z = fx * b / (d[v, u] + doffs)
        np.testing.assert_allclose(xyz[k], [(u - cx) * z / fx, (v - cy) * z / fy, z], rtol=1e-6)
        np.testing.assert_array_equal(rgb[k], image[v, u])
    near = make_result(d, image).point_cloud(fx, fy, cx, cy, b, doffs=doffs, max_depth=2.0)
    assert (near.xyz[:, 2] <= 2.0).all() and len(near) == 2  # z = 20/11, 20/1, 20/6, 20/2, 20/21
    assert make_result(d).point_cloud(fx, fy, cx, cy, b).rgb is None
    with pytest.raises(ValueError, match="baseline must be a positive"):
        disparity_to_point_cloud(d, fx, fy, cx, cy, 0.0)
    with pytest.raises(ValueError, match="image must be uint8"):
        disparity_to_point_cloud(d, fx, fy, cx, cy, b, image=image[:, :3])


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path, binary):
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(50, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (50, 3), dtype=np.uint8)
    back = read_ply(write_ply(tmp_path / "c.ply", xyz, rgb, binary=binary))
    np.testing.assert_array_equal(back.xyz, xyz)
    np.testing.assert_array_equal(back.rgb, rgb)
    plain = read_ply(write_ply(tmp_path / "p.ply", xyz))
    assert plain.rgb is None and np.array_equal(plain.xyz, xyz)
    (tmp_path / "bad.ply").write_text("not a ply")
    with pytest.raises(ValueError, match="cannot read a PLY"):
        read_ply(tmp_path / "bad.ply")


def test_middlebury_calib(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(MOTORCYCLE_CALIB)
    calib = read_middlebury_calib(path)
    assert (calib.fx, calib.fy, calib.cx, calib.cy) == (3979.911, 3979.911, 1244.772, 1019.507)
    assert calib.baseline == pytest.approx(0.193001) and calib.doffs == pytest.approx(124.343)
    assert (calib.width, calib.height, calib.ndisp) == (2964, 2000, 270)
    quarter = calib.scaled(0.25)
    assert quarter.fx == pytest.approx(994.97775) and quarter.doffs == pytest.approx(31.08575)
    assert quarter.baseline == calib.baseline
    (tmp_path / "bad.txt").write_text("cam0=[1 0 2; 0 1]\nbaseline=1\n")
    with pytest.raises(ValueError, match="3x3 matrix"):
        read_middlebury_calib(tmp_path / "bad.txt")
    with pytest.raises(ValueError, match="not a Middlebury calib.txt"):
        (tmp_path / "e.txt").write_text("x=1\n")
        read_middlebury_calib(tmp_path / "e.txt")


def test_motorcycle_ply_round_trip(tmp_path):
    """Acceptance: the Motorcycle pair's PLY loads back with the same points, coordinates and colours."""
    data = pytest.importorskip("skimage.data")
    left, _, gt = data.stereo_motorcycle()  # 500 x 741, quarter resolution; gt NaN/inf where unknown
    (tmp_path / "calib.txt").write_text(MOTORCYCLE_CALIB)
    calib = read_middlebury_calib(tmp_path / "calib.txt").scaled(0.25)
    result = make_result(gt, left)
    cloud = result.point_cloud(calib.fx, calib.fy, calib.cx, calib.cy, calib.baseline, doffs=calib.doffs, max_depth=10.0)
    valid = np.isfinite(gt) & (gt + calib.doffs > 0)
    assert 0 < len(cloud) <= valid.sum()
    z = calib.fx * calib.baseline / (gt[valid].astype(np.float64) + calib.doffs)
    assert len(cloud) == (z <= 10.0).sum()
    assert 1.0 < np.median(cloud.xyz[:, 2]) < 5.0  # metres: a motorcycle a few metres away
    back = read_ply(cloud.write_ply(tmp_path / "motorcycle.ply"))
    assert len(back) == len(cloud)
    assert np.allclose(back.xyz, cloud.xyz)
    np.testing.assert_array_equal(back.rgb, cloud.rgb)
    v, u = np.nonzero(valid & (calib.fx * calib.baseline / (gt + calib.doffs) <= 10.0))
    np.testing.assert_array_equal(back.rgb, left[v, u])


def test_predictor_results_carry_the_left_image_and_cli_writes_ply(tmp_path, capsys):
    import cv2

    from sg_stereo import SGConfig, SGStereoModel
    from sg_stereo.commands.predict import main

    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone="msnet2d", max_disp=16)).eval()
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (21, 37, 3), dtype=np.uint8)
    right = np.roll(left, -3, axis=1)
    result = StereoPredictor(model)(left, right)
    np.testing.assert_array_equal(result.left_image, left)
    lp, rp = tmp_path / "l.png", tmp_path / "r.png"
    cv2.imwrite(str(lp), left[:, :, ::-1])
    cv2.imwrite(str(rp), right[:, :, ::-1])
    model_dir = tmp_path / "model"
    model.save_pretrained(model_dir)
    (tmp_path / "calib.txt").write_text(MOTORCYCLE_CALIB)
    out = tmp_path / "out"
    assert main([str(lp), str(rp), "--model", str(model_dir), "-o", str(out), "--ply", "--calib", str(tmp_path / "calib.txt"),
                 "--cx", "18", "--cy", "10", "--doffs", "40", "--device", "cpu"]) == 0
    assert str(out / "l.ply") in capsys.readouterr().out
    calib = read_middlebury_calib(tmp_path / "calib.txt")
    expected = result.point_cloud(calib.fx, calib.fy, 18.0, 10.0, calib.baseline, doffs=40.0)
    back = read_ply(out / "l.ply")
    assert len(back) == len(expected)
    np.testing.assert_allclose(back.xyz, expected.xyz, rtol=1e-5)
    np.testing.assert_array_equal(back.rgb, expected.rgb)
    # --fx/--baseline without a file; cx, cy default to the image centre
    assert main([str(lp), str(rp), "--model", str(model_dir), "-o", str(out), "--ply", "--fx", "50", "--baseline", "0.1",
                 "--max-depth", "5", "--device", "cpu"]) == 0
    expected = result.point_cloud(50.0, 50.0, 18.0, 10.0, 0.1, max_depth=5.0)
    np.testing.assert_allclose(read_ply(out / "l.ply").xyz, expected.xyz, rtol=1e-5)
    capsys.readouterr()
    for argv, fragment in ((["--ply"], "--ply needs --calib"), (["--max-depth", "3"], "--max-depth needs --ply"),
                           (["--ply", "--calib", str(tmp_path / "none.txt")], "none.txt")):
        assert main([str(lp), str(rp), "--model", str(model_dir), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and fragment in err[0], err
