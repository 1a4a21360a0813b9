"""The left-right validity mask: :func:`left_right_check` on exact disparities, ``predict(lr_check=True)``, the
command line's ``--lr-check`` outputs and the point cloud without the rejected pixels."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sg_stereo.inference.consistency import left_right_check, right_view_input


@pytest.fixture(scope="module")
def pair():
    from sg_stereo.data.synthetic.render import render_pair

    return render_pair(192, 384, 48, seed=3, textures="natural", generator_version="2")


def test_exact_disparities_keep_the_visible_pixels_and_reject_the_occluded_ones(pair):
    valid = left_right_check(torch.from_numpy(pair.disparity), torch.from_numpy(pair.disparity_right)).numpy()
    visible, occluded = ~pair.occlusion, pair.occlusion
    assert occluded.mean() > 0.03  # the scene has occlusions to find
    assert valid[visible].mean() > 0.97
    assert valid[occluded].mean() < 0.1


def test_the_check_by_hand():
    dl = torch.tensor([[0.0, 1.0, 2.0, 2.0, 5.0]])
    dr = torch.tensor([[1.0, 2.0, 2.0, 4.0, 0.0]])
    # x=0 lands on x=0 (d_R 1: |0 - 1| = 1); x=1 on 0 (|1 - 1| = 0); x=2 on 0 (|2 - 1| = 1); x=3 on 1
    # (|2 - 2| = 0); x=4 on -1, outside the right image
    np.testing.assert_array_equal(left_right_check(dl, dr, 1.0).numpy(), [[True, True, True, True, False]])
    np.testing.assert_array_equal(left_right_check(dl, dr, 0.5).numpy(), [[False, True, False, True, False]])
    half = torch.tensor([[0.0, 0.5, 0.0, 0.0, 0.0]])  # x - 0.5 = 0.5: d_R interpolated between 1 and 2
    assert left_right_check(half, torch.tensor([[0.0, 1.0, 0.0, 0.0, 0.0]]), 0.01)[0, 1].item()
    assert not left_right_check(torch.tensor([[float("nan")] * 5]), dr)[0].any()


def test_errors():
    with pytest.raises(ValueError, match="differ in shape"):
        left_right_check(torch.zeros(2, 3), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="threshold must be a number > 0"):
        left_right_check(torch.zeros(2, 3), torch.zeros(2, 3), 0)
    l, r = torch.arange(6.0).view(1, 1, 1, 6), -torch.arange(6.0).view(1, 1, 1, 6)
    fl, fr = right_view_input(l, r)
    assert torch.equal(fl, r.flip(-1)) and torch.equal(fr, l.flip(-1))


@pytest.fixture(scope="module")
def predictor():
    from sg_stereo import StereoPredictor

    return StereoPredictor()


def test_predict_lr_check(pair, predictor):
    res = predictor.predict(pair.left, pair.right, lr_check=True, lr_threshold=1.0)
    plain = predictor.predict(pair.left, pair.right)
    np.testing.assert_array_equal(res.disparity, plain.disparity)
    flipped = predictor.predict(pair.right[:, ::-1].copy(), pair.left[:, ::-1].copy()).disparity[:, ::-1].copy()
    expected = left_right_check(torch.from_numpy(plain.disparity), torch.from_numpy(flipped), 1.0).numpy()
    np.testing.assert_array_equal(res.valid, expected)
    assert res.valid.dtype == bool and "valid" in res.to_dict() and "valid" not in plain.to_dict()
    err = np.abs(res.disparity - pair.disparity)
    visible = ~pair.occlusion
    kept, rejected = visible & res.valid, visible & ~res.valid
    assert 0.3 < res.valid.mean() < 0.99
    assert (err[kept] > 3).mean() < (err[rejected] > 3).mean()   # the mask removes the worse pixels
    assert res.valid[pair.occlusion].mean() < res.valid[visible].mean()
    cloud = res.point_cloud(300.0, 300.0, 192.0, 96.0, 0.1)
    assert len(cloud) == int((res.valid & (res.disparity > 0)).sum())
    loose = predictor.predict(pair.left, pair.right, lr_check=True, lr_threshold=3.0)
    assert loose.valid.sum() >= res.valid.sum() and np.all(loose.valid[res.valid])
    with pytest.raises(ValueError, match="lr_threshold must be a number > 0"):
        predictor.predict(pair.left, pair.right, lr_check=True, lr_threshold=-1)
    with pytest.raises(TypeError, match="lr_check must be True or False"):
        predictor.predict(pair.left, pair.right, lr_check="yes")


def test_cli_lr_check_outputs(pair, tmp_path, capsys):
    import cv2
    from helpers import run_main

    from sg_stereo.commands.predict import main
    from sg_stereo.data.formats import read_kitti_disparity, read_pfm

    cv2.imwrite(str(tmp_path / "l.png"), pair.left[..., ::-1])
    cv2.imwrite(str(tmp_path / "r.png"), pair.right[..., ::-1])
    out = tmp_path / "out"
    assert run_main(main, [str(tmp_path / "l.png"), str(tmp_path / "r.png"), "--lr-check", "-o", str(out)]) == 0
    mask = cv2.imread(str(out / "l_valid.png"), cv2.IMREAD_UNCHANGED) > 0
    pfm = read_pfm(out / "l_disp.pfm")
    pfm = pfm[0] if isinstance(pfm, tuple) else pfm
    assert np.all(np.isinf(pfm[~mask])) and np.all(np.isfinite(pfm[mask]))
    _, png_valid = read_kitti_disparity(out / "l_disp.png")
    assert not png_valid[~mask].any()
    assert run_main(main, [str(tmp_path / "l.png"), str(tmp_path / "r.png"), "--lr-check", "--lr-threshold", "0"]) == 2
    assert "--lr-threshold must be a positive number" in capsys.readouterr().err
