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
