"""Metrics against a hand-computed example."""

import math

import numpy as np
import pytest

from sg_stereo.metrics import MetricAccumulator, image_metrics


def test_hand_computed_image():
    gt = np.array([[10.0, 100.0, 50.0, 0.0], [20.0, 4.0, 80.0, 30.0]], dtype=np.float32)
    pred = np.array([[10.5, 104.0, 53.5, 7.0], [21.5, 7.5, 80.0, 30.0]], dtype=np.float32)
    valid = gt > 0
    # errors on the 7 valid pixels: 0.5, 4, 3.5, 1.5, 3.5, 0, 0
    m = image_metrics(pred, gt, valid)
    assert m["epe"] == pytest.approx(13.0 / 7)
    # D1: |e| > 3 and |e| > 5 % gt: 4 on 100 px is not (5 % = 5 px); 3.5 on 50 (2.5) and 3.5 on 4 are -> 2 of 7
    assert m["d1"] == pytest.approx(100 * 2 / 7)
    assert m["bad1"] == pytest.approx(100 * 4 / 7)
    assert m["bad2"] == pytest.approx(100 * 3 / 7)
    assert m["bad3"] == pytest.approx(100 * 3 / 7)
    # ... and the 5 % rule matters: a 4 px error on a 100 px gt is not a D1 outlier
    assert image_metrics(np.array([104.0]), np.array([100.0]))["d1"] == 0.0
    assert image_metrics(np.array([104.0]), np.array([100.0]))["bad3"] == 100.0


def test_accumulator_mean_and_pooled():
    acc = MetricAccumulator()
    acc.update(np.array([[1.0, 2.0]]), np.array([[1.0, 1.0]]), name="a")  # epe 0.5 over 2 px
    acc.update(np.array([[5.0, 5.0, 5.0, 5.0]]), np.array([[1.0, 5.0, 5.0, 5.0]]), name="b")  # epe 1 over 4 px
    acc.update(np.array([[1.0]]), np.array([[1.0]]), np.array([[False]]), name="empty")
    s = acc.summary()
    assert s["images"] == 2
    assert s["epe"] == pytest.approx(0.75)
    assert s["epe_pooled"] == pytest.approx(5.0 / 6)
    assert [r["name"] for r in acc.per_image] == ["a", "b", "empty"]
    assert math.isnan(acc.per_image[2]["epe"])


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="shape"):
        image_metrics(np.zeros((2, 2)), np.zeros((2, 3)))


def test_non_finite_predictions_are_errors_not_ignored():
    gt = np.full((1, 4), 10.0)
    pred = np.array([[10.0, np.nan, np.inf, 10.0]])
    m = image_metrics(pred, gt)
    assert m["epe"] == float("inf")
    assert m["d1"] == pytest.approx(50.0)
    assert m["bad1"] == pytest.approx(50.0)
    # non-finite ground truth is simply not scored
    assert image_metrics(np.array([[1.0, 5.0]]), np.array([[1.0, np.nan]]))["epe"] == 0.0


# ---- errors near ground-truth depth edges


def _step_gt(h: int = 12, w: int = 20, col: int = 10) -> np.ndarray:
    """A fronto-parallel step: 5 px left of column ``col``, 25 px from it on (an edge between col-1 and col)."""
    gt = np.full((h, w), 5.0, np.float32)
    gt[:, col:] = 25.0
    return gt


def test_discontinuities_mark_both_sides_of_a_jump_and_not_a_slant():
    from sg_stereo.metrics import discontinuities

    edge = discontinuities(_step_gt()).numpy()
    assert edge[:, 9].all() and edge[:, 10].all() and edge.sum() == 2 * 12
    slant = np.tile(np.arange(20, dtype=np.float32) * 1.9, (12, 1))  # 1.9 px per pixel: under the 2 px jump
    assert not discontinuities(slant).any()
    assert discontinuities(slant, jump=1.5).all()


def test_holes_are_edges_only_when_asked():
    from sg_stereo.metrics import discontinuities

    gt = np.full((9, 9), 10.0, np.float32)
    gt[4, 4] = np.nan  # an occluded pixel in a dense map
    edge = discontinuities(gt).numpy()
    assert edge.sum() == 4 and edge[3, 4] and edge[5, 4] and edge[4, 3] and edge[4, 5]
    assert not edge[4, 4]  # a pixel without ground truth is never scored
    assert not discontinuities(gt, holes_are_edges=False).any()  # a sparse map: a hole is not an edge


def test_edge_breakdown_splits_pixels_by_distance_to_the_edge():
    from sg_stereo.metrics import EdgeAccumulator, edge_breakdown, edge_regions

    gt = _step_gt()
    regions = edge_regions(gt, radius=2)
    # columns 7..12 lie within 2 px of the edge pixels in columns 9 and 10
    assert regions["edge"].numpy().sum(axis=0).tolist() == [0] * 7 + [12] * 6 + [0] * 7
    assert (regions["edge"] ^ regions["interior"]).all()
    pred = gt + np.where(regions["edge"].numpy(), 4.0, 0.5).astype(np.float32)  # bad near the edge only
    split = edge_breakdown(pred, gt, radius=2)
    assert split["edge"]["pixels"] == 72 and split["interior"]["pixels"] == 168
    assert split["edge"]["share"] == pytest.approx(30.0)
    assert split["edge"]["epe"] == pytest.approx(4.0) and split["edge"]["bad3"] == 100.0
    assert split["interior"]["epe"] == pytest.approx(0.5) and split["interior"]["bad1"] == 0.0
    # a valid mask removes pixels from both regions but does not move the edge
    valid = np.ones_like(gt, dtype=bool)
    valid[:, 10:] = False
    masked = edge_breakdown(pred, gt, valid, radius=2)
    assert masked["edge"]["pixels"] == 36 and masked["interior"]["pixels"] == 84
    # pooled over images: the same as one image twice
    acc = EdgeAccumulator(radius=2)
    acc.update(pred, gt)
    acc.update(pred, gt)
    pooled = acc.summary()
    assert pooled["edge"]["pixels"] == 144 and pooled["edge"]["epe"] == pytest.approx(4.0)
    assert pooled["interior"]["share"] == pytest.approx(70.0)


def test_edge_scorer_ignores_zero_as_missing_and_writes_its_settings():
    from sg_stereo.scorers import EdgeScorer, Prediction

    gt = _step_gt()
    gt_sparse = gt.copy()
    gt_sparse[:, 15:] = 0.0  # no ground truth there (the 0 convention): not a jump from 25 to 0
    pred = gt_sparse + 1.5
    masks = {"all": gt_sparse > 0}
    scorer = EdgeScorer(radius=1, holes_are_edges=False)
    scorer.update({}, Prediction(0, "p", pred, None, gt_sparse, masks))
    result: dict = {}
    scorer.write(result)
    assert result["by_edge_settings"] == {"radius": 1, "jump": 2.0, "holes_are_edges": False}
    # only the step at columns 9/10 is an edge: columns 8..11, 12 rows
    assert result["by_edge"]["all"]["edge"]["pixels"] == 48
    assert result["by_edge"]["all"]["interior"]["pixels"] == 12 * 15 - 48


def test_edge_regions_of_a_batch_are_each_maps_regions():
    import torch

    from sg_stereo.metrics import discontinuities, edge_regions

    torch.manual_seed(0)
    gt = torch.randint(0, 4, (3, 2, 10, 14)).double() * 3.0
    gt[0, 1, 4, 5] = float("nan")
    batch = edge_regions(gt, radius=2)
    assert discontinuities(gt).shape == gt.shape
    for i in range(3):
        for j in range(2):
            one = edge_regions(gt[i, j], radius=2)
            assert torch.equal(batch["edge"][i, j], one["edge"]) and torch.equal(batch["interior"][i, j], one["interior"])
    with pytest.raises(ValueError, match=r"\[H, W\]"):
        discontinuities(torch.zeros(5))
