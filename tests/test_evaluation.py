"""Tests of sg_stereo.evaluation and scripts/evaluate.py on tiny KITTI-format trees written by the tests.

* A *planted* predictor (a StereoPredictor whose predictions are fixed arrays) checks the metrics
  against values worked out by hand, mask by mask (all / noc, bg / fg from obj_map).
* A real, randomly initialised GwcNet-g runs the script end to end: its JSON metrics equal numpy
  metrics of ``predict`` on the same images, and the submission PNGs decode to its predictions.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from helpers import planted_predictor

from sg_stereo import SGConfig, SGStereoModel
from sg_stereo.evaluation import (
    evaluate,
    format_summary,
    load_eval_dataset,
    sample_masks,
)
from sg_stereo.inference import predict

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("single_thread")


# ------------------------------------------------------------------------------------ helpers
def write_kitti2015(root: Path, images: list[dict], testing: bool = False) -> None:
    """KITTI 2015 layout: training/{image_2, image_3, disp_occ_0, disp_noc_0, obj_map}/NNNNNN_10.png."""
    base = root / ("testing" if testing else "training")
    for sub in ("image_2", "image_3") + (() if testing else ("disp_occ_0", "disp_noc_0", "obj_map")):
        (base / sub).mkdir(parents=True, exist_ok=True)
    for i, im in enumerate(images):
        name = f"{i:06d}_10.png"
        cv2.imwrite(str(base / "image_2" / name), im["left"][:, :, ::-1])
        cv2.imwrite(str(base / "image_3" / name), im["right"][:, :, ::-1])
        if testing:
            continue
        for key, sub in (("occ", "disp_occ_0"), ("noc", "disp_noc_0")):
            raw = np.round(im[key] * 256).astype(np.uint16)  # 0 = no ground truth
            cv2.imwrite(str(base / sub / name), raw)
        cv2.imwrite(str(base / "obj_map" / name), im["obj"].astype(np.uint8))


def PlantedPredictor(predictions: dict[int, np.ndarray], max_disp: int = 192):
    """Returns fixed disparities: the left image's top-left red value picks the prediction."""
    return planted_predictor(predictions, SGConfig(backbone="gwcnet-g", max_disp=max_disp))


def planted_kitti(tmp_path: Path):
    """Two 4x6 KITTI 2015 pairs with hand-picked ground truth and predictions."""
    h, w = 4, 6
    occ0 = np.zeros((h, w), np.float32)
    occ0[0] = [10, 20, 30, 40, 50, 60]
    occ0[1] = [100, 0, 0, 12, 8, 16]
    err0 = np.zeros((h, w), np.float32)
    err0[0] = [0.5, -1.5, 2.5, -3.5, 4.0, 0.0]
    err0[1] = [4.0, 0, 0, 0.25, -6.0, 1.0]
    noc0 = occ0.copy()
    noc0[1] = 0  # row 1 is occluded
    obj0 = np.zeros((h, w), np.uint8)
    obj0[1] = 1  # row 1 is a car (foreground)
    rng = np.random.default_rng(0)
    pred0 = np.where(occ0 > 0, occ0 + err0, 5.0 + rng.uniform(0, 1, (h, w))).astype(np.float32)
    occ1 = np.full((h, w), 20.0, np.float32)
    pred1 = occ1 + 0.1
    images = []
    for i, (occ, noc, obj) in enumerate([(occ0, noc0, obj0), (occ1, occ1, np.zeros((h, w), np.uint8))]):
        left = np.full((h, w, 3), 50, np.uint8)
        left[0, 0, 0] = i  # picks the planted prediction
        images.append({"left": left, "right": left.copy(), "occ": occ, "noc": noc, "obj": obj})
    root = tmp_path / "kitti2015"
    write_kitti2015(root, images)
    return root, {0: pred0, 1: pred1}


# ------------------------------------------------------------------------------ hand-computed
def test_kitti2015_metrics_match_hand_computation(tmp_path):
    root, preds = planted_kitti(tmp_path)
    ds = load_eval_dataset("kitti2015", root, "trainval")
    assert len(ds) == 2
    sub = tmp_path / "submission"
    result = evaluate(PlantedPredictor(preds), ds, dataset_name="kitti2015", save_kitti_submission=sub)
    assert result["masks"] == ["all", "noc", "all_bg", "all_fg", "noc_bg", "noc_fg"]
    img0, img1 = result["per_image"]
    assert img0["name"] == "000000_10"
    assert (img0["height"], img0["width"]) == (4, 6)

    # image 0, all 10 pixels with ground truth: |err| = .5 1.5 2.5 3.5 4 0 | 4 .25 6 1  (sum 23.25)
    # > 1 px: 1.5 2.5 3.5 4 4 6; > 2 px: 2.5 3.5 4 4 6; > 3 px: 3.5 4 4 6;
    # D1 (> 3 px and > 5 % of gt): 3.5 of 40, 4 of 50, 6 of 8 (4 of 100 is only 4 %)
    a = img0["all"]
    assert a["valid_pixels"] == 10
    assert a["epe"] == pytest.approx(2.325)
    assert (a["bad1"], a["bad2"], a["bad3"], a["d1"]) == pytest.approx((60.0, 50.0, 40.0, 30.0))
    # noc = row 0 only: |err| = .5 1.5 2.5 3.5 4 0 (sum 12); D1: 3.5 of 40, 4 of 50
    n = img0["noc"]
    assert n["valid_pixels"] == 6
    assert n["epe"] == pytest.approx(2.0)
    assert (n["bad1"], n["bad3"], n["d1"]) == pytest.approx((400 / 6, 200 / 6, 200 / 6))
    # foreground = row 1: |err| = 4 .25 6 1; D1: only 6 of 8
    fg = img0["all_fg"]
    assert fg["valid_pixels"] == 4
    assert fg["epe"] == pytest.approx(11.25 / 4)
    assert fg["d1"] == pytest.approx(25.0)
    assert img0["all_bg"]["d1"] == pytest.approx(200 / 6)
    assert img0["noc_fg"]["valid_pixels"] == 0
    assert img0["noc_fg"]["epe"] is None  # no pixel: NaN -> null
    # image 1: error 0.1 everywhere
    assert img1["all"]["valid_pixels"] == 24
    assert img1["all"]["epe"] == pytest.approx(0.1, abs=1e-6)
    assert img1["all"]["d1"] == 0.0

    s = result["summary"]
    assert s["all"]["images"] == 2
    assert s["all"]["epe"] == pytest.approx((2.325 + 0.1) / 2)
    assert s["all"]["d1"] == pytest.approx(15.0)
    assert s["all"]["epe_pooled"] == pytest.approx((23.25 + 24 * 0.1) / 34, abs=1e-6)
    assert s["all"]["d1_pooled"] == pytest.approx(300 / 34)
    assert s["all_fg"]["images"] == 1
    assert s["all_fg"]["d1"] == pytest.approx(25.0)  # image 1 has no foreground
    json.dumps(result)  # JSON-serialisable

    # the submission PNGs: 16-bit, named like the left images, round(d * 256)
    assert sorted(p.name for p in sub.iterdir()) == ["000000_10.png", "000001_10.png"]
    for i in (0, 1):
        raw = cv2.imread(str(sub / f"{i:06d}_10.png"), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16
        assert raw.shape == (4, 6)
        assert np.abs(raw / 256.0 - preds[i]).max() <= 1 / 256

    table = format_summary(result)
    assert "noc_fg" in table
    assert "all (pooled)" in table
    assert "15.00" in table


def test_masks_sceneflow_max_disp_and_middlebury_noc():
    gt = torch.tensor([[10.0, 150.0, 200.0, 0.0]])
    sample = {"name": "x", "disparity": gt, "valid": gt > 0}
    m = sample_masks(sample, max_disp=192)
    assert m["all"].tolist() == [[True, True, False, False]]
    assert list(m) == ["all"]
    sample["valid_noc"] = torch.tensor([[False, True, True, True]])
    m = sample_masks(sample)
    assert m["noc"].tolist() == [[False, True, True, False]]
    assert sample_masks({"name": "test pair"}) == {}

    # SceneFlow: by default pixels with gt >= the model's max_disp are not scored
    left = np.zeros((1, 4, 3), np.uint8)
    pred = np.array([[11.0, 150.0, 0.0, 7.0]], np.float32)
    result = evaluate(PlantedPredictor({0: pred}, max_disp=192), [dict(sample, left=left, right=left)], dataset_name="sceneflow")
    assert result["max_disp"] == 192
    assert result["per_image"][0]["all"]["valid_pixels"] == 2
    assert result["summary"]["all"]["epe"] == pytest.approx(0.5)
    assert result["summary"]["noc"]["epe"] == pytest.approx(0.0)  # only the 150 px pixel


def test_test_split_without_ground_truth_writes_submission(tmp_path):
    left = np.full((4, 6, 3), 9, np.uint8)
    left[0, 0, 0] = 3
    root = tmp_path / "k15"
    write_kitti2015(root, [{"left": left, "right": left}], testing=True)
    ds = load_eval_dataset("kitti2015", root, "test")
    pred = np.full((4, 6), 12.34, np.float32)
    pred[0, 0] = -1.0  # negative disparities are written as 0 (invalid)
    result = evaluate(PlantedPredictor({3: pred}), ds, save_kitti_submission=tmp_path / "sub")
    assert result["summary"] == {}
    assert result["per_image"][0]["name"] == "000000_10"
    raw = cv2.imread(str(tmp_path / "sub" / "000000_10.png"), cv2.IMREAD_UNCHANGED)
    assert raw[0, 0] == 0
    assert raw[1, 1] == round(12.34 * 256)
    assert "nothing scored" in format_summary(result)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="unknown evaluation dataset"):
        load_eval_dataset("eth3d", tmp_path)
    with pytest.raises(ValueError, match="the dataset is empty"):
        evaluate(PlantedPredictor({}), [])
    with pytest.raises(ValueError, match="max_images must be >= 1"):
        evaluate(PlantedPredictor({}), [{}], max_images=0)


# --------------------------------------------------------------------------- script, real model
def _load_script(name: str):
    spec = importlib.util.spec_from_file_location(f"script_{name}", REPO / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_evaluate_script_end_to_end(tmp_path, capsys):
    torch.manual_seed(0)
    model = SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=16)).eval()
    model_dir = tmp_path / "model"
    model.save_pretrained(model_dir)

    rng = np.random.default_rng(5)
    h, w = 21, 37
    images = []
    for _ in range(2):
        left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        occ = np.where(rng.uniform(size=(h, w)) < 0.6, rng.uniform(1, 15, (h, w)), 0).astype(np.float32)
        occ = np.round(occ * 256) / 256
        noc = np.where(rng.uniform(size=(h, w)) < 0.7, occ, 0).astype(np.float32)
        obj = (rng.uniform(size=(h, w)) < 0.3).astype(np.uint8) * 2
        images.append({"left": left, "right": np.roll(left, -2, axis=1), "occ": occ, "noc": noc, "obj": obj})
    root = tmp_path / "kitti"
    write_kitti2015(root, images)

    out_json, sub = tmp_path / "res" / "metrics.json", tmp_path / "sub"
    script = _load_script("evaluate")
    rc = script.main(["--model", str(model_dir), "--dataset", "kitti2015", "--data-root", str(root), "--split", "trainval",
                      "--output-json", str(out_json), "--save-kitti-submission", str(sub), "--max-images", "1",
                      "--device", "cpu", "--no-progress"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "all_fg" in printed
    assert "EPE" in printed
    assert "D1" in printed

    result = json.loads(out_json.read_text())
    assert result["images"] == 1
    assert result["split"] == "trainval"
    assert len(result["per_image"]) == 1
    im = images[0]
    pred = predict(im["left"], im["right"], model=model).disparity
    # metrics by hand with numpy
    fg = im["obj"] > 0
    for key, mask in {"all": im["occ"] > 0, "noc": im["noc"] > 0, "all_fg": (im["occ"] > 0) & fg, "noc_bg": (im["noc"] > 0) & ~fg}.items():
        err = np.abs(pred[mask] - im["occ"][mask])
        got = result["per_image"][0][key]
        assert got["valid_pixels"] == int(mask.sum())
        assert got["epe"] == pytest.approx(err.mean(), abs=1e-5)
        assert got["d1"] == pytest.approx(100 * np.mean((err > 3) & (err > 0.05 * im["occ"][mask])), abs=1e-4)
        assert got["bad2"] == pytest.approx(100 * np.mean(err > 2), abs=1e-4)
        assert result["summary"][key]["epe"] == pytest.approx(err.mean(), abs=1e-5)
    # the submission decodes back to the prediction within 1/256 px (non-positive values -> 0 = invalid)
    assert [p.name for p in sub.iterdir()] == ["000000_10.png"]
    raw = cv2.imread(str(sub / "000000_10.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    pos = pred > 0
    assert np.abs(raw[pos] / 256.0 - pred[pos]).max() <= 1 / 256
    assert (raw[~pos] == 0).all()


# ----------------------------------------------------------------------- command-line errors
@pytest.mark.parametrize("missing", ["model", "data"])
def test_evaluate_script_missing_folder_is_one_error_line(missing, tmp_path, capsys):
    import subprocess
    import sys

    model_dir = tmp_path / "model"
    if missing == "data":
        SGStereoModel(SGConfig(backbone="msnet2d", max_disp=16)).save_pretrained(model_dir)
    argv = ["--model", str(model_dir), "--dataset", "kitti2015", "--data-root", str(tmp_path / "no_such_kitti"),
            "--device", "cpu", "--no-progress"]
    if missing == "data":  # the script as a real process
        proc = subprocess.run([sys.executable, str(REPO / "scripts" / "evaluate.py"), *argv], cwd=REPO,
                              capture_output=True, text=True, timeout=300)
        code, stderr = proc.returncode, proc.stderr
    else:  # its main(argv) in this process
        from helpers import run_main
        from sg_stereo.commands.evaluate import main

        code = run_main(main, argv)
        stderr = capsys.readouterr().err
    assert code == 2, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), stderr
    assert "Traceback" not in stderr
    assert str(tmp_path / ("model" if missing == "model" else "no_such_kitti")) in lines[0]
