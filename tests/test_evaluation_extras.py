"""Evaluation extras: errors by disparity range, sparsification / AUSE, multimodality, scorers of one's own.

Hand-worked examples pin the numbers; a planted predictor checks the integration into ``evaluate``
exactly, and a tiny random MSNet2D (32 x 64 images, max_disp 32) runs ``evaluate`` and the CLI end to end.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from helpers import planted_predictor

from sg_stereo import SGConfig, SGStereoModel
from sg_stereo.commands.evaluate import main, parse_args
from sg_stereo.evaluation import (
    evaluate,
    format_by_range,
    format_confidence,
    multimodality_of,
    sample_masks,
)
from sg_stereo.inference import StereoPredictor
from sg_stereo.scorers import Prediction, Scorer
from sg_stereo.metrics import (
    RangeAccumulator,
    multimodality,
    range_breakdown,
    range_edges,
    sparsification,
)

pytestmark = pytest.mark.usefixtures("single_thread")


# ------------------------------------------------------------------------------ errors by range
# max_disp 32: low = gt < 10, mid = [10, 22), high = gt >= 22 (the last 10 px and beyond)
GT = np.array([[2, 5, 12, 20], [22, 30, 40, 0]], np.float32)
ERR = np.array([[0.5, -4.0, 1.5, 0.0], [2.5, -1.0, 6.0, 9.0]], np.float32)
VALID = GT > 0  # the pixel without ground truth (gt 0) never counts

EXPECTED = {
    "low": {"pixels": 2, "epe": 2.25, "bad1": 50.0, "bad2": 50.0, "bad3": 50.0, "d1": 50.0},
    "mid": {"pixels": 2, "epe": 0.75, "bad1": 50.0, "bad2": 0.0, "bad3": 0.0, "d1": 0.0},
    "high": {"pixels": 3, "epe": 9.5 / 3, "bad1": 200 / 3, "bad2": 200 / 3, "bad3": 100 / 3, "d1": 100 / 3},
}


def _check(record, expected):
    for k, v in expected.items():
        assert record[k] == pytest.approx(v, abs=1e-9), k


def test_range_breakdown_hand_computed():
    out = range_breakdown(GT + ERR, GT, VALID, max_disp=32)
    assert list(out) == ["low", "mid", "high"]
    for name in out:
        _check(out[name], EXPECTED[name])
    assert out["low"]["range"] == [None, 10.0] and out["mid"]["range"] == [10.0, 22.0] and out["high"]["range"] == [22.0, None]
    # torch inputs give the same numbers
    t = range_breakdown(torch.from_numpy(GT + ERR), torch.from_numpy(GT), torch.from_numpy(VALID), max_disp=32)
    assert t == out


def test_range_accumulator_pools_pixels_and_edges():
    acc = RangeAccumulator(max_disp=32)
    acc.update((GT + ERR)[:1], GT[:1], VALID[:1])
    acc.update((GT + ERR)[1:], GT[1:], VALID[1:])
    pooled = acc.summary()
    for name in pooled:
        _check(pooled[name], EXPECTED[name])
    # a range too small for a middle bin: high starts at `low`, mid is empty (NaN, 0 pixels)
    assert range_edges(16) == {"low": (-math.inf, 10.0), "mid": (10.0, 10.0), "high": (10.0, math.inf)}
    small = range_breakdown(GT + ERR, GT, VALID, max_disp=16)
    assert small["mid"]["pixels"] == 0 and math.isnan(small["mid"]["epe"])
    assert small["high"]["pixels"] == 5
    assert RangeAccumulator(32).summary()["low"]["pixels"] == 0


def Planted(planted: dict[int, tuple[np.ndarray, np.ndarray]], max_disp: int = 32):
    """Fixed predictions and uncertainties, picked by the left image's first value."""
    return planted_predictor(planted, SGConfig(backbone="msnet2d", max_disp=max_disp, d_ext=8))


def _sample(i: int, gt: np.ndarray) -> dict:
    left = torch.zeros(3, *gt.shape, dtype=torch.uint8)
    left[0, 0, 0] = i
    return {"name": f"s{i}", "left": left, "right": left.clone(), "disparity": torch.from_numpy(gt), "valid": torch.from_numpy(gt > 0)}


def test_evaluate_by_range_and_confidence_with_planted_predictions():
    err = np.abs(ERR)
    planted = {0: ((GT + ERR)[:1], err[:1]), 1: ((GT + ERR)[1:], err[1:])}  # uncertainty = |error|: perfect
    dataset = [_sample(0, GT[:1].copy()), _sample(1, GT[1:].copy())]
    result = evaluate(Planted(planted), dataset, by_range=True, confidence=True)
    for name in ("low", "mid", "high"):  # no upper bound (not a SceneFlow-format set): 40 px is in `high`
        _check(result["by_range"]["all"][name], EXPECTED[name])
    assert result["by_range_model_max_disp"] == 32
    conf = result["confidence"]
    assert conf["pixels"] == 7 and conf["ause"] == 0.0
    assert conf["epe"] == pytest.approx(err[VALID].mean())
    json.dumps(result)  # JSON-serialisable (NaN -> None)
    # the SceneFlow-format rule (gt < max_disp) drops the 40 px pixel: `high` is then [22, 32) only
    sf = evaluate(Planted(planted), dataset, dataset_name="synthetic", by_range=True)
    _check(sf["by_range"]["all"]["high"], {"pixels": 2, "epe": 1.75, "bad1": 50.0, "bad3": 0.0})
    assert "confidence" not in sf and "by_range" not in evaluate(Planted(planted), dataset)
    text = format_by_range(result)
    assert "all high" in text and "[22, inf)" in text
    assert "AUSE 0.0000" in format_confidence(result)


def test_confidence_subsampling_is_deterministic():
    rng = np.random.default_rng(3)
    gt = rng.uniform(1, 30, (6, 8)).astype(np.float32)
    planted = {0: (gt + rng.normal(0, 2, gt.shape), rng.uniform(0, 1, gt.shape))}
    a = evaluate(Planted(planted), [_sample(0, gt)], confidence=True, confidence_pixels=20)
    b = evaluate(Planted(planted), [_sample(0, gt)], confidence=True, confidence_pixels=20)
    assert a["confidence"]["pixels"] == 20 and a["confidence"] == b["confidence"]
    with pytest.raises(ValueError, match="confidence_pixels"):
        evaluate(Planted(planted), [_sample(0, gt)], confidence=True, confidence_pixels=0)


# ------------------------------------------------------------------------------ a scorer of one's own
class BadPixels(Scorer):
    """``result["bad1_pixels"]``: how many ``all`` pixels are more than 1 px off (a new extra: one class)."""

    key = "bad1_pixels"

    def __init__(self) -> None:
        self.count = 0

    def update(self, sample: dict, prediction: Prediction) -> None:
        if "all" in prediction.masks:
            errors = np.abs(prediction.disparity - prediction.ground_truth)[prediction.masks["all"]]
            self.count += int((errors > 1.0).sum())

    def result(self) -> int:
        return self.count


class SeenBatches(Scorer):
    """Two keys from ``write`` and the batches as ``update_batch`` gets them (dataset indices)."""

    def __init__(self) -> None:
        self.batches: list[list[int]] = []
        self.sum, self.pixels = 0.0, 0

    def update_batch(self, samples, predictions) -> None:
        self.batches.append([p.index for p in predictions])
        for p in predictions:
            self.sum += float(p.disparity.sum(dtype=np.float64))
            self.pixels += p.disparity.size

    def write(self, result: dict) -> None:
        result["batches"] = self.batches
        result["mean_prediction"] = self.sum / self.pixels


def test_an_extra_is_one_scorer_class():
    planted = {0: (GT + ERR)[:1], 1: (GT + ERR)[1:]}
    dataset = [_sample(0, GT[:1].copy()), _sample(1, GT[1:].copy())]
    plain = evaluate(Planted(planted), dataset, by_range=True)
    result = evaluate(Planted(planted), dataset, by_range=True, scorers=[BadPixels(), SeenBatches()])
    # |error| on the 7 pixels with ground truth: .5 4 1.5 0 | 2.5 1 6 (1.0 is not > 1)
    assert result["bad1_pixels"] == 4
    assert result["mean_prediction"] == pytest.approx(float((GT + ERR).astype(np.float64).mean()))
    assert list(result)[-3:] == ["bad1_pixels", "batches", "mean_prediction"]  # after the built-in keys
    for key in ("summary", "per_image", "by_range", "masks"):
        assert result[key] == plain[key]
    # update_batch sees the batches the predictor ran: consecutive pairs of one size, at most batch_size
    wide = np.full((2, 4), 5.0, np.float32)
    sizes = [_sample(0, GT[:1].copy()), _sample(1, GT[1:].copy()), _sample(2, wide), _sample(0, GT[:1].copy())]
    predictor = Planted({**planted, 2: wide + 0.5})
    predictor.batch_size = 2
    mixed = evaluate(predictor, sizes, scorers=[SeenBatches()])
    assert mixed["batches"] == [[0, 1], [2], [3]] and mixed["images"] == 4


# ------------------------------------------------------------------------------ sparsification
def test_sparsification_hand_computed():
    errors = np.array([1.0, 2.0, 3.0, 4.0])
    unc = np.array([0.1, 0.4, 0.3, 0.2])
    f = [0.0, 0.25, 0.5, 0.75]
    sp = sparsification(errors, unc, f)
    # removing the most uncertain first: 2 (u .4), then 3 (u .3), then 4 (u .2)
    assert np.allclose(sp["curve"], [2.5, 8 / 3, 2.5, 1.0])
    assert np.allclose(sp["oracle"], [2.5, 2.0, 1.5, 1.0])
    # trapezoid of the gap [0, 2/3, 1, 0] with step 0.25
    assert sp["ause"] == pytest.approx(0.25 * (2 / 3 + 1))
    assert sp["epe"] == 2.5 and sp["pixels"] == 4 and not sp["normalized"]
    norm = sparsification(errors, unc, f, normalize=True)
    assert norm["ause"] == pytest.approx(sp["ause"] / 2.5) == norm["ause_normalized"]
    assert np.allclose(norm["curve"], sp["curve"] / 2.5) and norm["curve"][0] == 1.0


def test_sparsification_orderings():
    rng = np.random.default_rng(0)
    errors = rng.exponential(1.0, 5000)
    perfect = sparsification(errors, errors)
    assert abs(perfect["ause"]) < 1e-12
    assert np.array_equal(perfect["curve"], perfect["oracle"])
    assert abs(sparsification(errors, 3 * errors + 1)["ause"]) < 1e-12  # only the order matters
    rand = sparsification(errors, rng.uniform(size=errors.size))["ause"]
    rev = sparsification(errors, -errors)["ause"]
    assert rand > 0.1 and rev > rand
    sp = sparsification(errors, errors)
    assert sp["fractions"].size == 100 and sp["fractions"][-1] == 0.99
    assert np.all(np.diff(sp["oracle"]) <= 1e-12)  # removing the largest errors only lowers the mean


def test_sparsification_rejects_bad_input():
    with pytest.raises(ValueError, match="differ"):
        sparsification([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="fractions"):
        sparsification([1.0, 2.0], [1.0, 2.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        sparsification([1.0, np.inf], [1.0, 2.0])


# ------------------------------------------------------------------------------ multimodality
def _dist(*columns: dict[int, float], d: int = 20) -> torch.Tensor:
    """``[1, d, 1, n]`` with the given ``{bin: mass}`` per pixel."""
    p = torch.zeros(1, d, 1, len(columns), dtype=torch.float64)
    for j, col in enumerate(columns):
        for k, v in col.items():
            p[0, k, 0, j] = v
    return p


def test_multimodality_one_hot_and_two_peaks():
    p = _dist({0: 1.0}, {7: 1.0}, {19: 1.0}, {5: 0.7, 12: 0.3},
              {5: 0.5, 4: 0.1, 6: 0.1, 7: 0.05, 15: 0.25}, {3: 0.3, 4: 0.5, 5: 0.2},
              {3: 0.4, 4: 0.4, 5: 0.2})  # a tie: the first maximum (bin 3) is the mode, bin 5 is outside
    share, mean = multimodality(p)
    assert share.shape == (1, 1, 7)
    assert torch.allclose(share[0, 0], torch.tensor([0.0, 0.0, 0.0, 0.3, 0.3, 0.0, 0.2], dtype=torch.float64), atol=1e-12)
    assert mean == pytest.approx(0.8 / 7)
    valid = torch.tensor([[[False, False, False, True, True, False, False]]])
    assert multimodality(p, valid=valid)[1] == pytest.approx(0.3)
    assert math.isnan(multimodality(p, valid=torch.zeros_like(valid))[1])


def test_multimodality_window_at_the_range_ends():
    # mode in bin 0: the window is bins 0 and 1 only (no wrap to the last bin); mode in the last bin alike
    p = _dist({0: 0.6, 1: 0.2, 2: 0.2}, {0: 0.5, 19: 0.3, 1: 0.2}, {19: 0.5, 18: 0.3, 0: 0.2}, {19: 0.5, 18: 0.2, 17: 0.3})
    share, _ = multimodality(p)
    assert torch.allclose(share[0, 0], torch.tensor([0.2, 0.3, 0.2, 0.3], dtype=torch.float64), atol=1e-12)
    # bin values in pixels (4 i - 8): the default window is one bin width (4 px), the same bins
    values = torch.arange(20, dtype=torch.float64) * 4 - 8
    assert torch.allclose(multimodality(p, values)[0], share)
    # a wider window (two bins each side) takes in bin 2 and bin 17
    assert torch.allclose(multimodality(p, values, radius=8.0)[0][0, 0], torch.tensor([0.0, 0.3, 0.2, 0.0], dtype=torch.float64))
    # the share is relative to the pixel's own mass
    assert torch.allclose(multimodality(2 * p)[0], share)
    with pytest.raises(ValueError, match="evenly"):
        multimodality(p, torch.tensor([0.0, 1.0] + [float(3 + k) for k in range(18)]))


# ------------------------------------------------------------------------------ a real (tiny) model
@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone="msnet2d", max_disp=32, d_ext=8)).eval()
    rng = np.random.default_rng(1)
    dataset = []
    for i in range(2):
        img = rng.integers(0, 255, (3, 32, 64), dtype=np.uint8)
        right = np.roll(img, -4, axis=2)
        gt = rng.uniform(0.5, 40, (32, 64)).astype(np.float32)
        dataset.append({"name": f"p{i}", "left": torch.from_numpy(img), "right": torch.from_numpy(right),
                        "disparity": torch.from_numpy(gt), "valid": torch.ones(32, 64, dtype=torch.bool)})
    return model, dataset


def test_evaluate_extras_with_a_tiny_model(tiny):
    model, dataset = tiny
    predictor = StereoPredictor(model, device="cpu")
    result = evaluate(predictor, dataset, by_range=True, confidence=True, multimodality=True, confidence_pixels=10**6)
    preds = [predictor.predict(s["left"], s["right"]) for s in dataset]
    acc = RangeAccumulator(32)
    errors, unc, shares = [], [], []
    for s, p in zip(dataset, preds):
        gt, mask = s["disparity"].numpy(), sample_masks(s)["all"]
        acc.update(p.disparity, gt, mask)
        errors.append(np.abs(p.disparity.astype(np.float64) - gt)[mask])
        unc.append(p.uncertainty[mask])
        share, _ = multimodality_of(predictor, s["left"], s["right"])
        shares.append(share[0].numpy()[mask])
    for name, r in acc.summary().items():
        assert result["by_range"]["all"][name]["pixels"] == r["pixels"]
        assert result["by_range"]["all"][name]["epe"] == pytest.approx(r["epe"], rel=1e-6)
    sp = sparsification(np.concatenate(errors), np.concatenate(unc))
    assert result["confidence"]["ause"] == pytest.approx(sp["ause"], rel=1e-6, abs=1e-9)
    mm = np.concatenate(shares)
    assert result["multimodality"]["pixels"] == mm.size
    assert result["multimodality"]["mean"] == pytest.approx(float(mm.mean()), rel=1e-5)
    # a window in pixels: wider than the whole range, nothing is outside it; the bin width itself, the default
    wide = evaluate(predictor, dataset, multimodality=True, multimodality_radius=1000.0)["multimodality"]
    assert wide["mean"] == 0.0 and wide["radius_px"] == 1000.0
    assert model.config.interpolation == "bilinear"  # D/4 bins: 4 px wide
    same = evaluate(predictor, dataset, multimodality=True, multimodality_radius=4.0)["multimodality"]
    assert same["mean"] == pytest.approx(result["multimodality"]["mean"], rel=1e-6)
    # multimodality_of is metrics.multimodality of the model's own distribution
    left = torch.stack([s["left"] for s in dataset]).float()
    right = torch.stack([s["right"] for s in dataset]).float()
    share, mean = multimodality_of(model, left, right)
    with torch.no_grad():
        out = model(*StereoPredictor(model).processor.preprocess(left, right)[:2])
    expected, _ = multimodality(out.probability.float(), out.bin_values.float())
    assert share.shape == (2, 32, 64) and torch.allclose(share, expected, atol=1e-6)
    assert 0.0 <= mean <= 1.0


def test_cli_flags(tiny, tmp_path, monkeypatch, capsys):
    args = parse_args(["--model", "m", "--dataset", "kitti2015", "--data-root", "r"])
    assert not (args.by_range or args.confidence or args.multimodality)
    args = parse_args(["--model", "m", "--dataset", "kitti2015", "--data-root", "r", "--by-range", "--confidence", "--multimodality"])
    assert args.by_range and args.confidence and args.multimodality
    model, dataset = tiny
    model.save_pretrained(tmp_path / "model")
    monkeypatch.setattr("sg_stereo.evaluation.load_eval_dataset", lambda *a, **k: dataset)
    out_json = tmp_path / "r.json"
    rc = main(["--model", str(tmp_path / "model"), "--dataset", "synthetic", "--data-root", "unused", "--no-progress",
               "--by-range", "--confidence", "--output-json", str(out_json)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "errors by ground-truth range" in text and "AUSE" in text
    saved = json.loads(out_json.read_text())
    # synthetic is SceneFlow-format: the masks stop at the model's max_disp, so `high` is [22, 32)
    assert saved["by_range"]["all"]["high"]["range"] == [22.0, None]
    assert saved["confidence"]["ause"] > 0 and "multimodality" not in saved  # a random model is no oracle
