"""Synthetic scenes, version 2: exact geometry with natural and procedural textures, the exact occlusion
mask (random scenes and a hand-built one), the natural-texture allow-list, the disparity range,
per-view photometric effects and parallel generation with identical bytes."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from sg_stereo.data import load_sceneflow, synthetic
from sg_stereo.data.synthetic import (
    NATURAL_TEXTURE_FILES,
    _fronto_surface,
    _render_surfaces,
    generate_synthetic_sceneflow,
    natural_texture_paths,
    render_pair,
)

from helpers import warp_right_to_left

H, W, MAX_DISP = 96, 192, 64

# Mean / 99th percentile of |left - right warped by the ground truth| (grey levels 0..255, RGB mean) on
# visible pixels away from surface boundaries, clean renders. Measured over seeds 0-7 at 96x192:
# mean 0.3-1.3, p99 2.5-11 (natural textures have sharp edges: the right view samples them with
# linear interpolation at sub-pixel positions and the warp interpolates again), max <= 22.
MEAN_BOUND, P99_BOUND = 2.0, 15.0




def surface_edges(disp: np.ndarray, radius: int = 2) -> np.ndarray:
    """Pixels within ``radius`` of a surface boundary: a disparity jump (> 0.5 px between neighbours) or
    a change of plane (second difference > 1e-3, e.g. where two slanted planes intersect)."""
    d = disp.astype(np.float64)
    edge = np.zeros(d.shape, dtype=bool)
    jx, jy = np.abs(np.diff(d, axis=1)) > 0.5, np.abs(np.diff(d, axis=0)) > 0.5
    edge[:, 1:] |= jx
    edge[:, :-1] |= jx
    edge[1:] |= jy
    edge[:-1] |= jy
    edge[:, 1:-1] |= np.abs(d[:, 2:] - 2 * d[:, 1:-1] + d[:, :-2]) > 1e-3
    edge[1:-1] |= np.abs(d[2:] - 2 * d[1:-1] + d[:-2]) > 1e-3
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.dilate(edge.astype(np.uint8), k).astype(bool)


def erode(mask: np.ndarray, radius: int) -> np.ndarray:
    """``mask`` eroded by ``radius`` px; pixels within ``radius`` of the image border are dropped too (a
    surface may end just outside the left view and still show its edge in the right one)."""
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.erode(mask.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


# --------------------------------------------------------------------------------------------
# Geometry and occlusion
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("textures", ["procedural", "natural"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_warping_right_by_gt_reproduces_left_on_visible_pixels(textures, seed):
    p = render_pair(H, W, MAX_DISP, seed=seed, textures=textures, photometric=False)
    assert p.occlusion.shape == (H, W) and p.occlusion.dtype == bool
    d = p.disparity
    in_frame = np.arange(W)[None, :] - d >= 0
    assert p.occlusion[~in_frame].all()  # out of frame -> occluded
    visible = erode(~p.occlusion, 2) & ~surface_edges(d, 2)
    assert visible.mean() > 0.2  # measured 0.34-0.58
    err = np.abs(warp_right_to_left(p.right, d) - p.left.astype(np.float32)).mean(-1)
    assert err[visible].mean() < MEAN_BOUND, err[visible].mean()
    assert np.percentile(err[visible], 99) < P99_BOUND, np.percentile(err[visible], 99)
    # Occluded pixels (eroded by 1 px) really differ: the test is not vacuous, the mask not too large.
    occluded = erode(p.occlusion, 1)
    assert occluded.sum() > 100
    assert err[occluded].mean() > 25.0
    assert err[occluded].mean() > 10 * err[visible].mean()
    # The right-view ground truth agrees: visible pixels land on the same surface in the right view.
    xr = np.arange(W)[None, :] - d
    c0 = np.clip(np.floor(xr).astype(np.int64), 0, W - 2)
    rows = np.arange(H)[:, None]
    same = (np.abs(p.disparity_right[rows, c0] - d) < 0.5) & (np.abs(p.disparity_right[rows, c0 + 1] - d) < 0.5)
    assert same[visible].all()
    covered = occluded & in_frame  # occluded by a closer surface: the right view shows another one there
    assert covered.sum() > 50
    assert same[covered].mean() < 0.01  # measured 0.000


@pytest.mark.parametrize(("square", "d_b", "d_f"), [
    ((40.4, 10.5, 70.6, 25.5), 3.3, 12.55),   # square well inside the image
    ((5.5, 20.25, 30.75, 33.5), 2.6, 9.2),    # square cut on the left by the right view's border
])
def test_occlusion_of_a_hand_built_scene_is_exact(square, d_b, d_f):
    """Fronto-parallel background at ``d_b`` and a fronto-parallel square at ``d_f > d_b``.

    Pixel centres are at integers; the square covers left pixels with ``u0 < x < u1``, ``v0 < y < v1``.
    A left pixel at ``x`` with disparity ``d`` matches ``x_r = x - d`` (continuous). Occluded:
    ``x_r < 0`` (out of frame: background pixels ``x < d_b``, square pixels ``x < d_f``), and the
    background pixels whose match falls inside the square's right-view interval
    ``(u0 - d_f, u1 - d_f)``, i.e. ``u0 - (d_f - d_b) < x < u0`` on the square's rows (the strip of
    width ``d_f - d_b`` just left of the square)."""
    h, w = 48, 96
    u0, v0, u1, v1 = square
    scene = [_fronto_surface(d_b, h, w, seed=1), _fronto_surface(d_f, h, w, box=square, seed=2)]
    pair = _render_surfaces(scene, h, w)
    x = np.arange(w)[None, :].repeat(h, 0).astype(np.float64)
    y = np.arange(h)[:, None].repeat(w, 1).astype(np.float64)
    in_square = (x > u0) & (x < u1) & (y > v0) & (y < v1)
    np.testing.assert_array_equal(pair.disparity, np.where(in_square, d_f, d_b).astype(np.float32))
    strip = (~in_square) & (x > u0 - (d_f - d_b)) & (x < u0) & (y > v0) & (y < v1)
    expected = np.where(in_square, x < d_f, x < d_b) | strip
    np.testing.assert_array_equal(pair.occlusion, expected)
    # Spelled out for the first scene: columns 0-3 out of frame (x < 3.3); strip columns 32-40
    # (31.15 < x < 40.4) on rows 11-25; nothing else.
    if square[0] == 40.4:
        cols = {int(c) for c in np.nonzero(pair.occlusion[18])[0]}
        assert cols == set(range(4)) | set(range(32, 41))
        assert {int(c) for c in np.nonzero(pair.occlusion[5])[0]} == set(range(4))
        assert np.nonzero(pair.occlusion[:, 35])[0].tolist() == list(range(11, 26))
    else:  # square pixels 6-30: those at x < 9.2 (6-9) are out of the right view
        assert pair.occlusion[25, 6:10].all() and not pair.occlusion[25, 10:31].any()


# --------------------------------------------------------------------------------------------
# Natural textures
# --------------------------------------------------------------------------------------------
def test_allow_list_never_contains_the_evaluation_pair():
    assert not any("motorcycle" in n.lower() for n in NATURAL_TEXTURE_FILES)
    paths = natural_texture_paths()
    assert len(paths) >= 10
    assert {p.name for p in paths} <= set(NATURAL_TEXTURE_FILES)
    assert not any("motorcycle" in p.name.lower() for p in paths)
    images, weights = synthetic._photos()
    assert len(images) == len(paths) and weights.sum() == pytest.approx(1.0)


def test_natural_textures_are_textured_deterministic_and_differ_from_procedural():
    a = render_pair(64, 128, 32, seed=5, textures="natural")
    b = render_pair(64, 128, 32, seed=5, textures="natural")
    c = render_pair(64, 128, 32, seed=5, textures="procedural")
    for name in ("left", "right", "disparity", "disparity_right", "occlusion"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.left.std() > 10 and a.right.std() > 10
    assert np.abs(a.left.astype(np.int16) - c.left).mean() > 10
    m = render_pair(64, 128, 32, seed=5)  # default: mixed
    assert m.left.std() > 10


def test_natural_textures_without_scikit_image(monkeypatch):
    monkeypatch.setattr(synthetic.textures, "_PHOTOS", None)  # the cache lives in the textures module
    monkeypatch.setitem(sys.modules, "skimage", None)
    monkeypatch.setitem(sys.modules, "skimage.data", None)
    with pytest.raises(ImportError, match="pip install scikit-image"):
        render_pair(32, 64, 16, seed=0, textures="natural")
    assert render_pair(32, 64, 16, seed=0, textures="procedural").left.std() > 0


def _tree_digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_parallel_generation_writes_identical_bytes(tmp_path):
    kw = {"height": 32, "width": 64, "max_disp": 24, "seed": 7, "num_test": 2, "frames_per_sequence": 3,
          "write_occlusion": True}
    one = generate_synthetic_sceneflow(tmp_path / "one", 6, workers=1, **kw)
    two = generate_synthetic_sceneflow(tmp_path / "two", 6, workers=2, **kw)
    assert one["train"] == two["train"] == 4
    da, db = _tree_digest(tmp_path / "one"), _tree_digest(tmp_path / "two")
    assert da == db
    assert len(da) == 1 + 6 * (2 * 2 + 2)  # json + per pair: 2 passes x 2 views, disparity, occlusion
    meta = json.loads((tmp_path / "one" / "synthetic_sceneflow.json").read_text())
    assert meta["generator_version"] == "2"
    assert (meta["textures"], meta["photometric"], meta["num_objects"]) == ("mixed", True, [6, 16])
    # the same pair as render_pair's, and the occlusion mask as written
    expected = render_pair(32, 64, 24, seed=[7, 1, 1])
    sample = load_sceneflow(tmp_path / "two", "test")[1]
    np.testing.assert_array_equal(sample["left"].permute(1, 2, 0).numpy(), expected.left)
    occ = cv2.imread(str(tmp_path / "two/FlyingThings3D/disparity_occlusions/TEST/A/0000/left/0001.png"),
                     cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(occ > 0, expected.occlusion)
    old = generate_synthetic_sceneflow(tmp_path / "old", 2, height=32, width=64, max_disp=24, seed=7, workers=1,
                                       textures="procedural", photometric=False, generator_version="1")
    assert (old["generator_version"], old["textures"], old["photometric"]) == ("1", "procedural", False)


# --------------------------------------------------------------------------------------------
# Disparity range and photometric effects
# --------------------------------------------------------------------------------------------
def test_disparities_cover_the_whole_range():
    ds = np.stack([render_pair(128, 256, 128, seed=s, textures="procedural", photometric=False).disparity
                   for s in range(6)])
    assert ds.min() > 0
    assert ds.min() < 0.05 * 128
    assert ds.max() >= 0.8 * 128
    assert ds.max() <= 0.95 * 128 + 1e-3
    assert all(d.max() >= 0.7 * 128 for d in ds)  # every scene has a near object
    # spread over the range, not only near the top: every quarter holds >= 3 % of the pixels
    hist = np.histogram(ds, bins=4, range=(0, 128))[0] / ds.size
    assert (hist > 0.03).all(), hist


def test_photometric_changes_the_views_not_the_ground_truth():
    diffs_clean, diffs_photo = [], []
    for seed in range(6):
        clean = render_pair(64, 128, 32, seed=seed, photometric=False)
        photo = render_pair(64, 128, 32, seed=seed, photometric=True)
        for name in ("disparity", "disparity_right", "occlusion"):
            np.testing.assert_array_equal(getattr(clean, name), getattr(photo, name))
        assert not np.array_equal(clean.left, photo.left)
        assert not np.array_equal(clean.right, photo.right)
        diffs_clean.append(abs(clean.left.mean() - clean.right.mean()))
        diffs_photo.append(abs(photo.left.mean() - photo.right.mean()))
    assert np.mean(diffs_photo) > np.mean(diffs_clean) + 5.0, (diffs_photo, diffs_clean)  # measured 15.2 vs 2.5


def test_invalid_options():
    with pytest.raises(ValueError, match="textures"):
        render_pair(32, 64, 16, textures="photos")
    with pytest.raises(ValueError, match="generator_version"):
        render_pair(32, 64, 16, generator_version="4")
    with pytest.raises(ValueError, match="num_objects"):
        render_pair(32, 64, 16, num_objects=(5, 2))
    assert render_pair(32, 64, 16, num_objects=0, photometric=False).disparity.max() <= 0.2 * 16  # background only
