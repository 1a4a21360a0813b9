"""``--dataset folder``: your own left/, right/, disparity/ folders (every disparity format, masks, splits,
strict pairing errors), a tiny training run through the loop and ``sg-stereo evaluate`` on the folder."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from sg_stereo.data import StereoDataError, build_dataset, get_decoder, load_folder, write_pfm
from sg_stereo.data.synthetic import render_pair
from sg_stereo.training import TrainingConfig, train

H, W = 64, 128
FORMATS = ("pfm", "png", "tiff", "npy")


def write_disparity(path: Path, disp: np.ndarray) -> Path:
    """Write ``disp`` in the format of ``path``'s suffix (PNG: 16-bit ``round(d * 256)``)."""
    suffix = path.suffix.lower()
    if suffix == ".pfm":
        write_pfm(path, disp)
    elif suffix == ".png":
        cv2.imwrite(str(path), np.clip(np.round(disp * 256), 0, 65535).astype(np.uint16))
    elif suffix in (".tif", ".tiff"):
        assert cv2.imwrite(str(path), disp.astype(np.float32))
    else:
        np.save(path, disp.astype(np.float32))
    return path


def make_folder(root: Path, n: int = 4, formats=FORMATS, masks: bool = False, seed: int = 0) -> dict[str, np.ndarray]:
    """``n`` rendered pairs in ``root`` with disparities cycling through ``formats``; returns the truth."""
    for sub in ("left", "right", "disparity") + (("valid",) if masks else ()):
        (root / sub).mkdir(parents=True, exist_ok=True)
    truth = {}
    for i in range(n):
        pair = render_pair(H, W, 24, seed=[seed, i])
        stem = f"pair_{i:02d}"
        cv2.imwrite(str(root / "left" / f"{stem}.png"), pair.left[:, :, ::-1])
        cv2.imwrite(str(root / "right" / f"{stem}.jpg" if i == 1 else root / "right" / f"{stem}.png"), pair.right[:, :, ::-1])
        fmt = formats[i % len(formats)]
        write_disparity(root / "disparity" / f"{stem}.{fmt}", pair.disparity)
        if masks:
            mask = np.zeros((H, W), np.uint8)
            mask[:, : W // 2] = 255
            cv2.imwrite(str(root / "valid" / f"{stem}.png"), mask)
        truth[stem] = pair.disparity.astype(np.float32)
    return truth


def test_every_disparity_format_decodes(tmp_path):
    truth = make_folder(tmp_path, n=4)
    ds = load_folder(tmp_path)
    assert len(ds) == 4
    assert ds.with_format(None)["name"] == sorted(truth)
    for i, stem in enumerate(sorted(truth)):
        sample = ds[i]
        assert set(sample) == {"name", "left", "right", "disparity", "valid"}
        assert sample["name"] == stem
        assert sample["left"].dtype == torch.uint8 and tuple(sample["left"].shape) == (3, H, W)
        assert sample["right"].shape == sample["left"].shape
        assert sample["disparity"].dtype == torch.float32 and tuple(sample["disparity"].shape) == (H, W)
        gt = truth[stem]
        tol = 1 / 512 + 1e-6 if i % 4 == 1 else 1e-6  # the 16-bit PNG keeps 1/256 px
        np.testing.assert_allclose(sample["disparity"].numpy(), gt, atol=tol)
        assert torch.equal(sample["valid"], torch.from_numpy(gt > 0))
    assert get_decoder(ds).sparse  # a PNG disparity: sparse ground truth
    assert build_dataset("folder", tmp_path, "train").with_format(None)["name"] == sorted(truth)


def test_masks_invalid_pixels_and_max_disp(tmp_path):
    make_folder(tmp_path, n=2, formats=("npy", "tiff"), masks=True)
    disp = np.full((H, W), 5.0, np.float32)
    disp[0, 0], disp[0, 1], disp[0, 2] = np.nan, np.inf, 0.0
    disp[1, 0] = 40.0
    write_disparity(tmp_path / "disparity" / "pair_00.npy", disp)
    sample = load_folder(tmp_path)[0]
    valid = sample["valid"].numpy()
    assert not valid[:, W // 2 :].any()  # the mask's right half
    assert not valid[0, :3].any()  # NaN, inf, 0
    assert valid[1, 0] and valid[2, 0]
    assert np.isfinite(sample["disparity"].numpy()).all()
    assert not load_folder(tmp_path, max_disp=32)[0]["valid"][1, 0]


def test_splits(tmp_path):
    truth = make_folder(tmp_path, n=4, formats=("pfm",))
    stems = sorted(truth)
    assert load_folder(tmp_path, "all").num_rows == 4
    with pytest.raises(StereoDataError, match=r"splits/val\.txt: missing"):
        load_folder(tmp_path, "val")
    (tmp_path / "splits").mkdir()
    (tmp_path / "splits" / "val.txt").write_text(f"# held out\n{stems[3]}\n")
    assert load_folder(tmp_path, "val").with_format(None)["name"] == [stems[3]]
    assert load_folder(tmp_path, "train").with_format(None)["name"] == stems[:3]  # everything but val
    (tmp_path / "splits" / "train.txt").write_text(f"{stems[0]}.png\n{stems[1]}\n")
    assert load_folder(tmp_path, "train").with_format(None)["name"] == stems[:2]
    (tmp_path / "splits" / "train.txt").write_text("nope\n")
    with pytest.raises(StereoDataError, match="'nope' is not a stem"):
        load_folder(tmp_path, "train")
    with pytest.raises(ValueError, match="split must be one of"):
        load_folder(tmp_path, "test")


def _break(root: Path, how: str) -> str:
    """Damage a good folder in one way; returns a fragment the error must contain."""
    if how == "right missing":
        (root / "right" / "pair_02.png").unlink()
        return "left/pair_02.png: no right image with the stem 'pair_02'"
    if how == "left missing":
        (root / "left" / "pair_00.png").unlink()
        return "right/pair_00.png: no left image"
    if how == "disparity missing":
        (root / "disparity" / "pair_03.npy").unlink()
        return "left/pair_03.png: no disparity with the stem 'pair_03'"
    if how == "two disparities":
        write_disparity(root / "disparity" / "pair_00.npy", np.ones((H, W), np.float32))
        return "two disparity files for the stem 'pair_00'"
    if how == "orphan disparity":
        write_disparity(root / "disparity" / "extra.pfm", np.ones((H, W), np.float32))
        return "disparity/extra.pfm: no left image"
    if how == "right size":
        cv2.imwrite(str(root / "right" / "pair_02.png"), np.zeros((H, W - 8, 3), np.uint8))
        return "right is 120x64, expected 128x64"
    if how == "disparity size":
        write_disparity(root / "disparity" / "pair_03.npy", np.ones((H + 1, W), np.float32))
        return "disparity is 128x65, expected 128x64"
    if how == "mask missing":
        (root / "valid").mkdir()
        cv2.imwrite(str(root / "valid" / "pair_00.png"), np.full((H, W), 255, np.uint8))
        return "left/pair_01.png: no validity mask"
    if how == "no right folder":
        for p in (root / "right").iterdir():
            p.unlink()
        (root / "right").rmdir()
        return "right: missing folder"
    raise AssertionError(how)


BREAKAGES = ("right missing", "left missing", "disparity missing", "two disparities", "orphan disparity",
             "right size", "disparity size", "mask missing", "no right folder")


@pytest.mark.parametrize("how", BREAKAGES)
def test_strict_pairing_errors_name_the_file(tmp_path, how):
    make_folder(tmp_path, n=4)
    fragment = _break(tmp_path, how)
    with pytest.raises(StereoDataError) as info:
        load_folder(tmp_path)
    assert fragment in str(info.value), str(info.value)


def test_a_folder_without_disparities_is_unlabeled(tmp_path):
    """No disparity/ folder: the images only (fine-tuning without ground truth); masks are then ignored."""
    from sg_stereo.data.loaders.folder import folder_is_labelled

    make_folder(tmp_path, n=3)
    assert folder_is_labelled(tmp_path)
    shutil.rmtree(tmp_path / "disparity")
    assert not folder_is_labelled(tmp_path)
    ds = load_folder(tmp_path, "all")
    sample = ds[0]
    assert "disparity" not in sample and "valid" not in sample
    assert sample["left"].shape == sample["right"].shape
    (tmp_path / "right" / "pair_02.png").unlink()
    with pytest.raises(StereoDataError, match="left/pair_02.png: no right image"):
        load_folder(tmp_path, "all")


# ============================================================================================
# Training and evaluating on a folder
# ============================================================================================
@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("folder")
    stems = sorted(make_folder(root, n=6, seed=3))
    (root / "splits").mkdir()
    (root / "splits" / "val.txt").write_text("\n".join(stems[-2:]) + "\n")
    return root


def test_train_on_a_folder(folder, tmp_path):
    out = tmp_path / "run"
    cfg = TrainingConfig(backbone="msnet2d", dataset="folder", data_root=str(folder), max_disp=32, crop_size=(32, 64),
                         batch_size=2, max_steps=2, lr=1e-3, output_dir=str(out), checkpoint_every="0", logging_every=1,
                         progress_bar=False, report_to="jsonl", num_workers=0, seed=7)
    result = train(cfg)
    assert result["step"] == 2
    assert result["metrics"]["images"] == 2  # the two stems of splits/val.txt
    records = [json.loads(line) for line in (out / "logs" / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "loss" in r] == [1, 2]
    results = json.loads((out / "eval_results.json").read_text())
    assert results["dataset"] == "folder" and results["eval_split"] == "val"


def test_evaluate_a_folder(folder, tmp_path, capsys):
    from sg_stereo import SGConfig, SGStereoModel
    from sg_stereo.commands.evaluate import main as evaluate_main

    SGStereoModel(SGConfig(backbone="msnet2d", max_disp=32)).save_pretrained(tmp_path / "model")
    rc = evaluate_main(["--model", str(tmp_path / "model"), "--dataset", "folder", "--data-root", str(folder),
                        "--split", "all", "--output-json", str(tmp_path / "eval.json"), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    result = json.loads((tmp_path / "eval.json").read_text())
    assert result["images"] == 6 and result["split"] == "all"
    assert np.isfinite(result["summary"]["all"]["epe"])
    # a broken folder: one error line, status 2
    capsys.readouterr()
    (folder / "disparity" / "pair_00.pfm").rename(tmp_path / "moved.pfm")
    try:
        rc = evaluate_main(["--model", str(tmp_path / "model"), "--dataset", "folder", "--data-root", str(folder)])
    finally:
        (tmp_path / "moved.pfm").rename(folder / "disparity" / "pair_00.pfm")
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: ") and "pair_00" in err[0]
