"""Synthetic SceneFlow generator: photometric consistency of the ground truth, disparity coverage,
exact planar sub-pixel disparity, determinism, and the SceneFlow layout read back by the loader."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from sg_stereo.data import build_dataset, load_sceneflow, read_pfm
from sg_stereo.data.synthetic import generate_synthetic_sceneflow, render_pair
from helpers import warp_right_to_left

H, W, MAX_DISP = 64, 128, 48

# Mean absolute error (grey levels, 0..255, averaged over RGB) between the left image and the
# right image warped by the left ground truth, over non-occluded pixels. Measured 0.3-0.9 on these
# seeds; the residual comes from linear interpolation of the (smooth) textures and 8-bit rounding.
MAE_BOUND = 1.5




def lr_consistent(disp: np.ndarray, disp_right: np.ndarray, tol: float = 0.5) -> np.ndarray:
    """Left pixels whose match lies inside the right image and whose two neighbouring right pixels
    show the same surface (right-view ground truth within ``tol`` of the left one)."""
    h, w = disp.shape
    xr = np.arange(w)[None, :] - disp
    c0 = np.clip(np.floor(xr).astype(np.int64), 0, w - 2)
    rows = np.arange(h)[:, None]
    return ((xr >= 0) & (xr <= w - 1) & (np.abs(disp_right[rows, c0] - disp) < tol)
            & (np.abs(disp_right[rows, c0 + 1] - disp) < tol))


def splat_occluded(disp: np.ndarray) -> np.ndarray:
    """Left pixels occluded in the right view according to the left ground truth alone: a closer
    left pixel (z-buffer by disparity) lands within one pixel of the same right position."""
    xr = np.arange(disp.shape[1])[None, :] - disp
    closer = disp[:, None, :] > disp[:, :, None] + 1.0
    near = np.abs(xr[:, None, :] - xr[:, :, None]) < 1.0
    return (closer & near).any(-1)


@pytest.mark.parametrize("seed", range(6))
def test_warping_right_by_gt_reproduces_left(seed):
    p = render_pair(H, W, MAX_DISP, seed=seed, textures="procedural", photometric=False)
    assert p.left.shape == (H, W, 3)
    assert p.left.dtype == np.uint8
    assert p.disparity.dtype == np.float32
    vis = lr_consistent(p.disparity, p.disparity_right)
    # The left ground truth's own z-buffer agrees: what it finds occluded is (up to pixels on the
    # occluding edge itself, ~1-3 %) occluded according to the right-view ground truth too.
    occ = splat_occluded(p.disparity)
    assert occ.sum() > 100
    assert (occ & vis).sum() <= 0.05 * occ.sum()
    assert vis.mean() > 0.6
    err = np.abs(warp_right_to_left(p.right, p.disparity) - p.left.astype(np.float32)).mean(-1)
    assert err[vis].mean() < MAE_BOUND, err[vis].mean()
    assert np.percentile(err[vis], 99) < 15
    # ... and the occluded pixels really differ (the test is not vacuous).
    assert err[~vis].mean() > 10 * err[vis].mean()


def test_disparity_is_exact_and_planar():
    p = render_pair(H, W, MAX_DISP, seed=11)
    d = p.disparity.astype(np.float64)
    same = (np.abs(d[:, 1:-1] - d[:, :-2]) < 0.5) & (np.abs(d[:, 2:] - d[:, 1:-1]) < 0.5)
    second = np.abs(d[:, 2:] - 2 * d[:, 1:-1] + d[:, :-2])
    assert same.mean() > 0.8
    assert second[same].max() < 1e-3  # a plane evaluated at each pixel: no rasterised steps
    frac = np.abs(d - np.round(d))
    assert frac.mean() > 0.1  # sub-pixel values, not integers


def test_disparities_cover_the_range():
    ds = [render_pair(H, W, MAX_DISP, seed=s).disparity for s in range(3)]
    lo, hi = min(d.min() for d in ds), max(d.max() for d in ds)
    assert lo >= 0
    assert lo < 0.1 * MAX_DISP
    assert hi > 0.8 * MAX_DISP
    assert hi < MAX_DISP


def _tree_digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_generator_layout_determinism_and_loader(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    meta = generate_synthetic_sceneflow(a, 5, height=H, width=W, max_disp=MAX_DISP, seed=3, test_fraction=0.4,
                                        frames_per_sequence=2)
    generate_synthetic_sceneflow(b, 5, height=H, width=W, max_disp=MAX_DISP, seed=3, test_fraction=0.4,
                                 frames_per_sequence=2)
    generate_synthetic_sceneflow(c, 5, height=H, width=W, max_disp=MAX_DISP, seed=4, test_fraction=0.4,
                                 frames_per_sequence=2)
    assert meta["train"] == 3
    assert meta["test"] == 2
    da, db, dc = _tree_digest(a), _tree_digest(b), _tree_digest(c)
    assert da == db  # same seed -> identical bytes
    assert da.keys() == dc.keys()
    assert da != dc
    ft = a / "FlyingThings3D"
    assert (ft / "frames_finalpass/TRAIN/A/0000/left/0000.png").is_file()
    assert (ft / "frames_finalpass/TRAIN/A/0001/right/0000.png").is_file()  # frame 2 -> sequence 0001
    assert (ft / "frames_cleanpass/TEST/A/0000/right/0001.png").is_file()
    assert (ft / "disparity/TRAIN/A/0000/left/0001.pfm").is_file()

    train, test = load_sceneflow(a, "train"), load_sceneflow(a, "test")
    assert len(train) == 3
    assert len(test) == 2
    clean = load_sceneflow(a, "test", pass_="cleanpass")
    s, sc = test[1], clean[1]
    assert (s["left"] == sc["left"]).all()
    expected = render_pair(H, W, MAX_DISP, seed=[3, 1, 1])  # TEST pair 1
    np.testing.assert_array_equal(s["left"].permute(1, 2, 0).numpy(), expected.left)
    np.testing.assert_array_equal(s["disparity"].numpy(), expected.disparity)
    np.testing.assert_array_equal(read_pfm(ft / "disparity/TEST/A/0000/left/0001.pfm"), expected.disparity)
    assert s["valid"].all()  # the generator keeps 0 < d < max_disp everywhere
    assert len(build_dataset("synthetic", a, "train", max_disp=MAX_DISP)) == 3

    with pytest.raises(FileExistsError):
        generate_synthetic_sceneflow(a, 2, height=H, width=W)


def test_cli(tmp_path):
    import importlib.util

    script = Path(__file__).resolve().parents[1] / "scripts" / "make_synthetic.py"
    spec = importlib.util.spec_from_file_location("make_synthetic", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "cli"
    assert mod.main([str(out), "--num", "3", "--height", "32", "--width", "64", "--max-disp", "24",
                     "--test-fraction", "0.34", "--no-progress"]) == 0
    assert len(load_sceneflow(out, "train")) == 2
    assert len(load_sceneflow(out, "test")) == 1
