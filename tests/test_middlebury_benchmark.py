"""benchmarks/middlebury_motorcycle.py: the hole filling and metrics on hand-made maps, and one run of the
script at half resolution with a small random-weight model (ours vs StereoSGBM, JSON, figure, errors)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

pytest.importorskip("skimage")

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "middlebury_motorcycle.py"


def _load_module():
    spec = importlib.util.spec_from_file_location("middlebury_motorcycle", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


mm = _load_module()


# ------------------------------------------------------------------------------ hand-made examples
def test_fill_invalid_takes_the_background_neighbour():
    disp = np.array([[9, 5, 0, 0, 7, 0, 2, 0],
                     [0, 0, 0, 0, 0, 0, 0, 0],
                     [0, 3, 0, 0, 0, 0, 0, 4]], np.float32)
    valid = disp > 0
    filled = mm.fill_invalid(disp, valid)
    # row 0: holes between 5|7 -> 5, between 7|2 -> 2, after the last valid (2) -> 2
    np.testing.assert_array_equal(filled[0], [9, 5, 5, 5, 7, 2, 2, 2])
    # row 2: before the first valid -> 3, between 3|4 -> 3
    np.testing.assert_array_equal(filled[2], [3, 3, 3, 3, 3, 3, 3, 4])
    # row 1 has no valid pixel: the median of all valid ones (9, 5, 7, 2, 3, 4 -> 4.5)
    np.testing.assert_array_equal(filled[1], np.full(8, 4.5, np.float32))
    assert filled.dtype == np.float32
    # valid pixels are kept, non-finite ones count as invalid, nothing valid at all -> 0
    d = np.array([[1.0, np.nan, 3.0]], np.float32)
    np.testing.assert_array_equal(mm.fill_invalid(d, np.ones_like(d, bool)), [[1.0, 1.0, 3.0]])
    np.testing.assert_array_equal(mm.fill_invalid(np.zeros((2, 3)), np.zeros((2, 3), bool)), np.zeros((2, 3)))
    with pytest.raises(ValueError):
        mm.fill_invalid(np.zeros((2, 3)), np.zeros((3, 2), bool))


def test_metrics_by_hand():
    gt = np.array([[10.0, 20.0, 100.0, np.nan],
                   [30.0, 40.0, 50.0, np.inf]], np.float32)
    pred = np.array([[10.5, 21.5, 104.0, 0.0],
                     [32.5, 43.5, 50.0, 7.0]], np.float32)
    # errors over the 6 finite pixels: 0.5, 1.5, 4, 2.5, 3.5, 0 (the non-finite ones are left out)
    m = mm.metrics(pred, gt)
    assert set(m) == set(mm.METRICS)
    assert m["epe"] == pytest.approx(12.0 / 6)
    assert m["bad1"] == pytest.approx(100 * 4 / 6)  # 1.5, 4, 2.5, 3.5
    assert m["bad2"] == pytest.approx(100 * 3 / 6)  # 4, 2.5, 3.5
    assert m["bad3"] == pytest.approx(100 * 2 / 6)  # 4, 3.5
    # D1: > 3 px and > 5 % of gt: 4 > 5.0 (5 % of 100)? no; 3.5 > 2.0 (5 % of 40)? yes
    assert m["d1"] == pytest.approx(100 * 1 / 6)


def test_sgbm_params_scale_and_penalties():
    p = mm.sgbm_params(1.0)
    bs = mm.SGBM_PARAMS["blockSize"]
    assert p["numDisparities"] == mm.SGBM_PARAMS["numDisparities"] and p["numDisparities"] % 16 == 0
    assert (p["P1"], p["P2"]) == (8 * 3 * bs * bs, 32 * 3 * bs * bs)
    assert p["mode"] == cv2.STEREO_SGBM_MODE_SGBM_3WAY
    assert mm.sgbm_params(0.5)["numDisparities"] == 32
    assert mm.sgbm_params(0.1)["numDisparities"] == 16


def test_markdown_table():
    row = {k: 1.0 for k in mm.METRICS} | {"time_s": 0.25}
    lines = mm.markdown_table({"ours": row, "sgbm": row}).splitlines()
    assert len(lines) == 4 and lines[0].startswith("| method | EPE (px)")
    assert lines[2].startswith("| ours | 1.00") and lines[2].endswith("0.250 |")


# ------------------------------------------------------------------------------ the script
@pytest.fixture(scope="module")
def random_model_dir(tmp_path_factory):
    from sg_stereo import SGConfig, SGStereoModel

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("random_model")
    SGStereoModel(SGConfig(backbone="msnet2d", max_disp=64)).save_pretrained(path)
    return path


def test_script_half_resolution(random_model_dir, tmp_path, capsys):
    out, png = tmp_path / "out" / "motorcycle.json", tmp_path / "fig" / "motorcycle.png"
    threads = torch.get_num_threads()
    rc = mm.main(["--model", str(random_model_dir), "--scale", "0.5", "--threads", "1", "--device", "cpu",
                  "--json", str(out), "--figure", str(png), "--untuned-sgbm"])
    assert rc == 0
    assert torch.get_num_threads() == threads  # restored

    text = capsys.readouterr().out
    assert "| ours |" in text and "| sgbm |" in text and "| method | EPE (px)" in text

    report = json.loads(out.read_text())
    assert report["size"] == [250, 370] and report["scale"] == 0.5 and report["threads"] == 1
    assert 0 < report["valid_pixels"] < 250 * 370
    assert set(report["methods"]) == {"ours", "sgbm", "sgbm-untuned"}
    for name, r in report["methods"].items():
        for k in (*mm.METRICS, "time_s"):
            assert math.isfinite(r[k]), (name, k)
        assert 0 <= r["bad3"] <= r["bad2"] <= r["bad1"] <= 100
        assert r["d1"] <= r["bad3"]
        assert r["time_s"] > 0
        near, interior = r["by_edge"]["edge"], r["by_edge"]["interior"]
        assert near["pixels"] + interior["pixels"] == report["valid_pixels"], name
        assert near["share"] + interior["share"] == pytest.approx(100.0)
        assert near["share_of_bad2"] + interior["share_of_bad2"] == pytest.approx(100.0)
        # the two regions' pixel-weighted EPE is the method's EPE
        pooled = (near["epe"] * near["pixels"] + interior["epe"] * interior["pixels"]) / report["valid_pixels"]
        assert pooled == pytest.approx(r["epe"], rel=1e-5), name
    assert "| method | near EPE |" in text and text.count("| sgbm |") == 2
    # the metric code and the SGBM setup work: a tuned SGBM is within ~1 px at half resolution
    assert report["methods"]["sgbm"]["epe"] < 5.0
    assert report["methods"]["sgbm"]["bad3"] < 25.0
    assert report["sgbm_params"]["numDisparities"] == 32 and report["sgbm_params"]["mode"] == "MODE_SGBM_3WAY"

    fig = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    assert fig is not None and fig.dtype == np.uint8 and fig.shape[2] == 3
    # five panels of half the full 741x500 pair under a title strip, with gaps between them
    assert fig.shape[0] == 250 + mm.TITLE_H
    assert fig.shape[1] == mm.N_PANELS * 370 + (mm.N_PANELS - 1) * mm.GAP
    assert png.stat().st_size < 600_000
    # the ground-truth panel is black where there is no ground truth, the error panel too (same pixels)
    top = mm.TITLE_H
    gt_panel = fig[top:, 370 + mm.GAP: 2 * 370 + mm.GAP]
    err_panel = fig[top:, 4 * (370 + mm.GAP):]
    assert (gt_panel.max(axis=2) == 0).mean() > 0.01
    np.testing.assert_array_equal(gt_panel.max(axis=2) == 0, err_panel.max(axis=2) == 0)


def test_missing_models_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SG_STEREO_DEFAULT_MODEL", str(tmp_path / "no_such_model"))
    assert mm.main(["--json", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "SG_STEREO_DEFAULT_MODEL" in err[0]
    assert not (tmp_path / "x.json").exists()

    assert mm.main(["--model", str(tmp_path / "missing_dir")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "missing_dir" in err[0]

    empty = tmp_path / "empty"
    empty.mkdir()
    assert mm.main(["--model", str(empty)]) == 2
    assert capsys.readouterr().err.startswith("error: ")


def test_usage_errors_exit_2(capsys):
    assert mm.main(["--threads", "0"]) == 2
    assert mm.main(["--scale", "-1"]) == 2
    assert mm.main(["--help"]) == 0
    assert "--figure" in capsys.readouterr().out


def test_figure_shrinks_to_fit_the_size_budget():
    rng = np.random.default_rng(0)
    gt = rng.uniform(5, 40, (60, 80)).astype(np.float32)
    gt[:5] = np.nan
    left = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    preds = {"ours": gt + rng.normal(0, 2, gt.shape).astype(np.float32), "sgbm": np.nan_to_num(gt)}
    results = {k: mm.metrics(v, gt) for k, v in preds.items()}
    png, used = mm.encode_figure(left, gt, preds, results, panel_scale=1.0)
    assert used == 1.0
    fig = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert fig.shape == (60 + mm.TITLE_H, 5 * 80 + 4 * mm.GAP, 3)
    small, used = mm.encode_figure(left, gt, preds, results, panel_scale=1.0, max_bytes=len(png) // 2)
    assert used < 1.0 and len(small) < len(png)


def test_mask_report_by_hand():
    """Four pixels with ground truth (one without): errors 0, 1, 5, 10; the mask keeps the first two."""
    gt = np.array([[10.0, 10.0, 10.0, 10.0, np.nan]])
    pred = np.array([[10.0, 11.0, 15.0, 20.0, 0.0]])
    unc = np.array([[0.1, 0.3, 0.2, 0.9, 5.0]])
    valid = np.array([[True, True, False, False, True]])
    r = mm.mask_report(pred, unc, valid, gt, fractions=4)
    assert r["share_kept"] == 0.5
    assert r["kept"] == {"epe": 0.5, "bad3": 0.0} and r["rejected"] == {"epe": 7.5, "bad3": 100.0}
    assert r["all"]["bad3"] == 50.0
    # keeping two by uncertainty keeps the errors 0 and 5 (uncertainties 0.1, 0.2): bad-3 50 %
    assert r["by_uncertainty"]["bad3"] == 50.0 and r["oracle"]["bad3"] == 0.0
    # rejected uncertainties {0.2, 0.9} against kept {0.1, 0.3}: 3 of the 4 pairs ranked right
    assert r["auroc"] == 0.75
    assert [c["removed"] for c in r["curve"]] == [0.0, 0.25, 0.5, 0.75]
    assert r["curve"][1]["uncertainty"] == pytest.approx(100 / 3)  # the 0.9 pixel removed: errors 0, 1, 5 left
