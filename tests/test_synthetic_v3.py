"""Synthetic scenes, version 3: thin structures visible in both views, curved surfaces with exact geometry,
textureless and repeated textures, and camera effects (JPEG, vignetting, defocus, a vertical misalignment)
that leave the ground truth unchanged."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sg_stereo.data.synthetic import render_pair, structures
from sg_stereo.data.synthetic.render import _render, _render_surfaces
from sg_stereo.data.synthetic.scenes import _fronto_surface, _make_scene_v3, _Surface

from helpers import warp_right_to_left

H, W, MAX_DISP = 96, 192, 64


def depth_edges(disp: np.ndarray, radius: int = 2) -> np.ndarray:
    """Pixels within ``radius`` of a disparity jump (> 0.5 px between neighbours); curved surfaces are not
    edges, so their interiors are checked."""
    jx, jy = np.abs(np.diff(disp, axis=1)) > 0.5, np.abs(np.diff(disp, axis=0)) > 0.5
    edge = np.zeros(disp.shape, dtype=bool)
    edge[:, 1:] |= jx
    edge[:, :-1] |= jx
    edge[1:] |= jy
    edge[:-1] |= jy
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.dilate(edge.astype(np.uint8), k).astype(bool)


def visible_interior(p) -> np.ndarray:
    k = np.ones((5, 5), np.uint8)
    visible = cv2.erode((~p.occlusion).astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    return visible & ~depth_edges(p.disparity)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_v3_right_view_reprojects_onto_the_left_through_the_ground_truth(seed):
    p = render_pair(H, W, MAX_DISP, seed=seed, generator_version="3", photometric=False)
    assert p.camera is None
    visible = visible_interior(p)
    assert visible.mean() > 0.15
    err = np.abs(warp_right_to_left(p.right, p.disparity) - p.left.astype(np.float32)).mean(-1)
    # the bound of version 2's test; periodic textures at 4 px periods and thin bars add interpolation error
    assert err[visible].mean() < 2.5, err[visible].mean()
    assert np.percentile(err[visible], 99) < 20.0, np.percentile(err[visible], 99)
    occluded = cv2.erode(p.occlusion.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert err[occluded].mean() > 5 * err[visible].mean()  # the occlusion mask is not vacuous


@pytest.mark.parametrize("seed", range(6))
def test_right_disparity_inverts_the_curved_left_disparity(seed):
    rng = np.random.default_rng(seed)
    a, b, c = rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(10, 50)
    curve = structures.random_curve(rng, a, 50.0, 40.0, 40.0, 0.08 * c)
    k = curve[0]
    assert abs(a) + 2 * abs(k) * 40.0 <= 0.6 + 1e-12  # x - d(x) increases over the surface
    x = rng.uniform(10, 90, size=200)
    y = rng.uniform(0, 80, size=200)
    d = structures.curved_disparity(x, y, (a, b, c), curve)
    back = structures.right_disparity(x - d, y, (a, b, c), curve)
    np.testing.assert_allclose(back, d, rtol=0, atol=1e-9)
    # a plane is the limit k, m -> 0
    flat = structures.right_disparity(x - (a * x + b * y + c), y, (a, b, c), (0.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(flat, a * x + b * y + c, atol=1e-9)


def test_a_hand_built_curved_surface_renders_with_exact_geometry():
    """A bowl-shaped rectangle (disparity 20 at its centre, up to ~2.5 px more at its corners) in front of a
    plane at 4 px: the right view, warped by the ground truth, reproduces the left inside the bowl."""
    h, w = 64, 128
    back = _fronto_surface(4.0, h, w, seed=1)
    box = _fronto_surface(20.0, h, w, box=(30.5, 10.5, 90.5, 50.5), seed=2)
    bowl = _Surface(0.0, 0.0, 20.0, box.shape, box.texture, box.tx0 - 2, box.ty0, (20.0, 23.0),
                    (0.001, 0.0015, 60.0, 30.0))
    bowl.texture = np.pad(box.texture, ((0, 0), (2, 8), (0, 0)), mode="edge")
    p = _render_surfaces([back, bowl], h, w)
    inside = (np.arange(w)[None, :] > 33) & (np.arange(w)[None, :] < 88) & (np.arange(h)[:, None] > 13) & (np.arange(h)[:, None] < 48)
    d = p.disparity[inside]
    assert d.min() >= 20.0 and d.max() > 21.0  # curved, not a plane
    yy, xx = np.nonzero(inside)
    np.testing.assert_allclose(d, 20.0 + 0.001 * (xx - 60.0) ** 2 + 0.0015 * (yy - 30.0) ** 2, atol=1e-5)
    err = np.abs(warp_right_to_left(p.right, p.disparity) - p.left.astype(np.float32)).mean(-1)
    assert err[inside].mean() < 1.5, err[inside].mean()


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_thin_structures_are_present_thin_and_visible_in_both_views(seed):
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    h, w = 128, 256
    surfaces = _make_scene_v3(rng, h, w, 64.0, "procedural", (6, 16))
    _, left_disp, left_ids = _render(surfaces, h, w, "left")
    in_frame = np.arange(w)[None, :] - left_disp >= 0  # the match lies inside the right image
    _, _, right_ids = _render(surfaces, h, w, "right")
    thin = [k for k, s in enumerate(surfaces) if s.shape is not None and s.shape.kind in structures.THIN_KINDS]
    assert any(surfaces[k].shape.kind == "lattice" for k in thin)  # 1-3 fences or grilles per scene
    seen = 0
    for k in thin:
        left, right = left_ids == k, right_ids == k
        if (left & in_frame).sum() < 30:
            continue  # cut off by the borders or hidden behind closer surfaces
        seen += 1
        assert right.sum() > 0.3 * (left & in_frame).sum()  # visible in the right view too
        # thin: no pixel is farther from the structure's outside than the middle of a crossing of two 5 px
        # bars (2.5 * sqrt(2) px; bars are 1.5-5 px wide) plus a pixel
        depth = cv2.distanceTransform(np.pad(left, 1).astype(np.uint8), cv2.DIST_L2, 5)
        assert depth.max() <= 2.5 * 2 ** 0.5 + 1, (surfaces[k].shape.kind, depth.max())
    assert seen >= 1


def test_textureless_and_repeated_textures():
    rng = np.random.default_rng(0)
    flat = structures.flat_texture(rng, 40, 60)
    assert flat.shape == (40, 60, 3) and flat.dtype == np.float32
    assert np.abs(np.diff(flat, axis=1)).max() < 1.0  # no detail to match
    periodic = structures.periodic_texture(rng, 64, 64)
    assert periodic.std() > 20  # strong contrast, but ...
    grey = periodic.mean(-1)
    spectrum = np.abs(np.fft.fft2(grey - grey.mean()))
    assert spectrum.max() > 0.1 * np.abs(spectrum).sum() / 64  # ... concentrated in few frequencies


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 5, 8])
def test_camera_effects_leave_the_ground_truth_unchanged(seed):
    clean = render_pair(H, W, MAX_DISP, seed=seed, generator_version="3", photometric=False)
    cam = render_pair(H, W, MAX_DISP, seed=seed, generator_version="3", photometric=True)
    np.testing.assert_array_equal(cam.disparity, clean.disparity)
    np.testing.assert_array_equal(cam.disparity_right, clean.disparity_right)
    np.testing.assert_array_equal(cam.occlusion, clean.occlusion)
    assert abs(cam.camera["vertical_shift"]) <= structures.MAX_VERTICAL_SHIFT
    assert cam.camera["jpeg_quality"] is None or 55 <= cam.camera["jpeg_quality"] <= 95
    assert not np.array_equal(cam.left, clean.left)


def test_the_vertical_shift_moves_the_right_view_by_the_recorded_amount():
    """Phase correlation between the clean right view and the camera's finds the recorded sub-pixel shift."""
    p = render_pair(128, 256, 64, seed=4, generator_version="3", textures="procedural", photometric=False)
    found = []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        left, right, applied = structures.camera_effects(rng, p.left.astype(np.float32), p.right.astype(np.float32))
        if abs(applied["vertical_shift"]) < 0.2:
            continue
        a = cv2.cvtColor(p.right, cv2.COLOR_RGB2GRAY).astype(np.float64)
        b = cv2.cvtColor(np.clip(right, 0, 255).astype(np.uint8), cv2.COLOR_RGB2GRAY).astype(np.float64)
        (dx, dy), _ = cv2.phaseCorrelate(a, b)
        found.append((applied["vertical_shift"], dy, dx))
        if len(found) == 3:
            break
    assert len(found) == 3
    for shift, dy, dx in found:
        assert abs(dy - shift) < 0.12 and abs(dx) < 0.12, (shift, dy, dx)


def test_jpeg_compression_is_applied_at_the_recorded_quality():
    img = np.random.default_rng(0).uniform(0, 255, size=(64, 64, 3)).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    low, high = structures._jpeg(img, 55), structures._jpeg(img, 95)
    assert np.abs(low - img).mean() > np.abs(high - img).mean() > 0
    qualities = {render_pair(32, 64, 16, seed=s, generator_version="3").camera["jpeg_quality"] for s in range(12)}
    assert None in qualities and len(qualities - {None}) >= 2  # some pairs compressed, at several qualities


def test_a_version_3_set_is_written_read_and_cached_apart(tmp_path):
    from sg_stereo.data import load_sceneflow
    from sg_stereo.data.synthetic import generate_synthetic_sceneflow
    from sg_stereo.training import TrainingConfig, synthetic_root

    meta = generate_synthetic_sceneflow(tmp_path / "v3", num_pairs=3, num_test=1, height=32, width=64, max_disp=16,
                                        seed=2, generator_version="3", workers=1)
    assert meta["generator_version"] == "3"
    sample = load_sceneflow(tmp_path / "v3", "train")[0]
    expected = render_pair(32, 64, 16, seed=[2, 0, 0], generator_version="3")
    np.testing.assert_array_equal(np.asarray(sample["left"]).transpose(1, 2, 0), expected.left)  # CHW as read
    # the training cache keeps version 2 and version 3 sets apart; version 2 stays the default
    assert synthetic_root(TrainingConfig()).name.endswith("-v2")
    assert synthetic_root(TrainingConfig(synthetic_generator="3")).name.endswith("-v3")
    with pytest.raises(ValueError, match="synthetic_generator must be one of"):
        TrainingConfig(synthetic_generator="9").validate()
