"""Tiled inference: the tile plan covers the image within the budget, blending is exact for a pixel-wise
network, and the shipped model's tiled result stays close to its one-pass result."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sg_stereo import StereoPredictor
from sg_stereo.data.synthetic import render_pair
from sg_stereo.inference.tiling import plan_tiles, predict_tiled, tile_pixels


@pytest.mark.parametrize(("h", "w", "budget", "reach"), [(100, 300, 12_000, 40), (257, 911, 60_000, 112), (64, 64, 10**6, 200)])
def test_tiles_cover_the_image_once_within_the_budget(h, w, budget, reach):
    count = tile_pixels(16, 0)
    tiles = plan_tiles(h, w, budget, reach, overlap=8, context=8, pixels=count)
    owned = np.zeros((h, w), dtype=int)
    for t in tiles:
        y0, y1, x0, x1 = t.core
        owned[y0:y1, x0:x1] += 1
        wy0, wy1, wx0, wx1 = t.window
        assert 0 <= wy0 <= t.band[0] <= y0 < y1 <= t.band[1] <= wy1 <= h
        assert 0 <= wx0 <= t.band[2] <= x0 < x1 <= t.band[3] <= wx1 <= w
        assert wx0 == max(0, t.band[2] - 8 - reach)  # the right crop reaches max_disp + d_ext left of the band
        assert count(wy1 - wy0, wx1 - wx0) <= budget
    assert (owned == 1).all()  # the cores partition the image
    assert (len(tiles) == 1) == (count(h, w) <= budget)


def test_a_budget_below_the_disparity_reach_is_a_clear_error():
    with pytest.raises(ValueError, match=r"max_megapixels=0.001 is too small for a 400x1200 image with a disparity reach of 224 px"):
        plan_tiles(400, 1200, 1000, 224)


def test_blending_is_exact_for_a_pixelwise_network():
    """A 'network' whose output at a pixel depends on that pixel only: tiles and one pass agree to rounding,
    so the blending weights sum to one everywhere and no seam is left."""
    torch.manual_seed(0)
    left, right = torch.rand(2, 3, 90, 260) * 255, torch.rand(2, 3, 90, 260) * 255

    def run(lt, rt):
        return lt[:, 0] * 0.1 + rt[:, 1] * 0.01, lt[:, 2] * 0.001

    tiles = plan_tiles(90, 260, 4000, 30, overlap=6, context=5)
    assert len(tiles) > 4
    disparity, uncertainty = predict_tiled(left, right, run, tiles, overlap=6)
    one_d, one_u = run(left, right)
    torch.testing.assert_close(disparity, one_d, rtol=0, atol=1e-4)
    torch.testing.assert_close(uncertainty, one_u, rtol=0, atol=1e-6)


def test_the_shipped_model_tiled_stays_close_to_one_pass():
    """Measured on three pairs with the shipped model, on their visible pixels: one pass EPE 3.92 / 3.74 / 2.57 px,
    tiles 3.59 / 3.70 / 2.45 px; mean |difference| 0.49 / 0.10 / 0.29 px. Occluded pixels have no match in the right
    view, so what a network guesses there depends on the context a tile gives it (0.88 / 0.19 / 0.33 px over all
    pixels): the comparison is on the visible ones. Tiles may do better than one pass (their context differs); they
    must not do worse."""
    differences = []
    for seed in (3, 4, 5):
        pair = render_pair(192, 576, 90, seed=seed)
        whole = StereoPredictor().predict(pair.left, pair.right)
        tiled_predictor = StereoPredictor(max_megapixels=0.06, tile_overlap=32)
        assert len(tiled_predictor.tiles(192, 576)) > 1
        tiled = tiled_predictor.predict(pair.left, pair.right)
        visible = ~pair.occlusion
        epe_whole = np.abs(whole.disparity - pair.disparity)[visible].mean()
        epe_tiled = np.abs(tiled.disparity - pair.disparity)[visible].mean()
        assert epe_tiled < epe_whole + 0.3, (seed, epe_whole, epe_tiled)
        differences.append(np.abs(tiled.disparity - whole.disparity)[visible].mean())
        assert np.isfinite(tiled.uncertainty).all() and tiled.disparity.shape == (192, 576)
    assert np.mean(differences) < 0.4, differences


def test_bad_tiling_options():
    with pytest.raises(ValueError, match="max_megapixels must be a number > 0"):
        StereoPredictor(max_megapixels=0)
    with pytest.raises(ValueError, match="tile_overlap must be an integer >= 0"):
        StereoPredictor(tile_overlap=-1)
    with pytest.raises(ValueError, match="needs backend='torch'"):
        StereoPredictor("model.onnx", backend="onnxruntime", max_megapixels=1)
