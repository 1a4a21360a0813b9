"""Loaders on tiny trees written in the real formats and layouts: SceneFlow (three subsets and list
files), KITTI 2012/2015 and Middlebury read back exactly; bad trees raise errors naming the path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sg_stereo.data import (
    KITTI2015_VAL_IDS,
    StereoDataError,
    StereoTransform,
    build_dataset,
    collate,
    load_kitti,
    load_middlebury,
    load_sceneflow,
    with_sample_transform,
    write_image,
    write_kitti_disparity,
    write_pfm,
)

H, W = 12, 20


def names(ds) -> list[str]:
    """The ``name`` column without decoding any pixels (``ds["name"]`` would decode every row)."""
    return list(ds.with_format(None)["name"])


def _img(rng: np.random.Generator, h: int = H, w: int = W) -> np.ndarray:
    return rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)


# ============================================================================================
# SceneFlow
# ============================================================================================
SF_FOLDERS = {
    # subset -> list of (frames-relative dir holding left/right, frame names)
    "FlyingThings3D": [("TRAIN/A/0000", ["0006", "0007"]), ("TRAIN/B/0001", ["0006"]),
                       ("TEST/A/0000", ["0006", "0007"]), ("TEST/C/0134", ["0008"])],
    "Monkaa": [("a_rain_of_stones_x2", ["0000", "0001"])],
    "Driving": [("15mm_focallength/scene_backwards/fast", ["0001"]),
                ("35mm_focallength/scene_forwards/slow", ["0001", "0002"])],
}


def write_sceneflow(root: Path, seed: int = 0, passes=("finalpass", "cleanpass")) -> dict[str, dict]:
    """Write a tiny SceneFlow tree; returns ``{name: {"left", "right", "disparity"}}``."""
    rng = np.random.default_rng(seed)
    truth = {}
    for sub, dirs in SF_FOLDERS.items():
        for rel, frames in dirs:
            for fr in frames:
                left, right = _img(rng), _img(rng)
                disp = rng.uniform(0.5, 250.0, size=(H, W)).astype(np.float32)
                disp[0, 0] = 0.0  # not valid (not > 0)
                disp[0, 1] = 191.9  # valid
                disp[0, 2] = 192.0  # not valid (not < max_disp)
                for p in passes:
                    write_image(root / sub / f"frames_{p}" / rel / "left" / f"{fr}.png", left)
                    write_image(root / sub / f"frames_{p}" / rel / "right" / f"{fr}.png", right)
                # alternate the byte order so both are exercised
                write_pfm(root / sub / "disparity" / rel / "left" / f"{fr}.pfm", disp, little_endian=fr != "0007")
                truth[f"{sub}/{rel}/{fr}"] = {"left": left, "right": right, "disparity": disp}
    return truth


@pytest.fixture(scope="module")
def sceneflow_tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("sceneflow")
    return root, write_sceneflow(root)


def test_sceneflow_train_test_read_back(sceneflow_tree):
    root, truth = sceneflow_tree
    train = load_sceneflow(root, "train")
    test = load_sceneflow(root, "test")
    assert len(train) == 3 + 2 + 3
    assert len(test) == 3
    assert names(train) == [  # FlyingThings3D TRAIN, Monkaa, Driving; sorted within each
        "FlyingThings3D/TRAIN/A/0000/0006", "FlyingThings3D/TRAIN/A/0000/0007", "FlyingThings3D/TRAIN/B/0001/0006",
        "Monkaa/a_rain_of_stones_x2/0000", "Monkaa/a_rain_of_stones_x2/0001",
        "Driving/15mm_focallength/scene_backwards/fast/0001", "Driving/35mm_focallength/scene_forwards/slow/0001",
        "Driving/35mm_focallength/scene_forwards/slow/0002",
    ]
    assert names(test) == ["FlyingThings3D/TEST/A/0000/0006", "FlyingThings3D/TEST/A/0000/0007",
                            "FlyingThings3D/TEST/C/0134/0008"]
    assert set(names(train)) | set(names(test)) == set(truth)
    for ds in (train, test):
        for i in range(len(ds)):
            s = ds[i]
            t = truth[s["name"]]
            assert s["left"].dtype == torch.uint8
            assert s["left"].shape == (3, H, W)
            np.testing.assert_array_equal(s["left"].permute(1, 2, 0).numpy(), t["left"])
            np.testing.assert_array_equal(s["right"].permute(1, 2, 0).numpy(), t["right"])
            assert s["disparity"].dtype == torch.float32
            assert s["disparity"].shape == (H, W)
            np.testing.assert_array_equal(s["disparity"].numpy(), t["disparity"])  # raw values kept
            d = t["disparity"]
            np.testing.assert_array_equal(s["valid"].numpy(), (d > 0) & (d < 192))
            assert s["valid"][0, 1]
            assert not s["valid"][0, 2]
            assert not s["valid"][0, 0]


def test_sceneflow_arrow_holds_paths_only(sceneflow_tree):
    root, _ = sceneflow_tree
    ds = load_sceneflow(root, "train")
    raw = ds.with_format(None)
    assert raw.column_names == ["name", "left", "right", "disparity"]
    row = raw[0]
    assert all(isinstance(row[k], str) for k in raw.column_names)
    assert row["left"].endswith("FlyingThings3D/frames_finalpass/TRAIN/A/0000/left/0006.png")
    assert row["disparity"].endswith("FlyingThings3D/disparity/TRAIN/A/0000/left/0006.pfm")


def test_sceneflow_subsets_pass_and_max_disp(sceneflow_tree):
    root, truth = sceneflow_tree
    ds = load_sceneflow(root, "train", pass_="cleanpass", subsets=("monkaa", "driving"), max_disp=None)
    assert len(ds) == 5
    assert all(n.startswith(("Monkaa/", "Driving/")) for n in names(ds))
    assert "cleanpass" in ds.with_format(None)[0]["left"]
    s = ds[0]
    np.testing.assert_array_equal(s["valid"].numpy(), truth[s["name"]]["disparity"] > 0)


def test_sceneflow_missing_default_subset_is_skipped(tmp_path):
    write_sceneflow(tmp_path)
    import shutil

    shutil.rmtree(tmp_path / "Monkaa")
    assert len(load_sceneflow(tmp_path, "train")) == 6
    with pytest.raises(StereoDataError, match="missing folder") as e:
        load_sceneflow(tmp_path, "train", subsets=("flyingthings3d", "monkaa"))
    assert str(tmp_path / "Monkaa") in str(e.value)


def test_sceneflow_list_file(sceneflow_tree, tmp_path):
    root, truth = sceneflow_tree
    lines = [
        "FlyingThings3D/frames_finalpass/TEST/C/0134/left/0008.png FlyingThings3D/frames_finalpass/TEST/C/0134/right/0008.png "
        "FlyingThings3D/disparity/TEST/C/0134/left/0008.pfm",
        "",
        "Monkaa/frames_finalpass/a_rain_of_stones_x2/left/0001.png Monkaa/frames_finalpass/a_rain_of_stones_x2/right/0001.png "
        "Monkaa/disparity/a_rain_of_stones_x2/left/0001.pfm",
    ]
    lf = tmp_path / "list.txt"
    lf.write_text("\n".join(lines) + "\n")
    ds = load_sceneflow(root, list_file=lf)
    assert len(ds) == 2
    s = ds[1]
    np.testing.assert_array_equal(s["disparity"].numpy(), truth["Monkaa/a_rain_of_stones_x2/0001"]["disparity"])
    bad = tmp_path / "bad.txt"
    bad.write_text(lines[0].replace("0008.pfm", "9999.pfm") + "\n")
    with pytest.raises(StereoDataError, match="missing file") as e:
        load_sceneflow(root, list_file=bad)
    assert "9999.pfm" in str(e.value)
    assert str(bad) in str(e.value)


# ------------------------------------------------------------------------------ bad SceneFlow
def _small_sceneflow(root: Path) -> Path:
    rng = np.random.default_rng(3)
    seq = root / "FlyingThings3D" / "frames_finalpass" / "TRAIN" / "A" / "0000"
    for fr in ("0000", "0001"):
        write_image(seq / "left" / f"{fr}.png", _img(rng))
        write_image(seq / "right" / f"{fr}.png", _img(rng))
        write_pfm(root / "FlyingThings3D" / "disparity" / "TRAIN" / "A" / "0000" / "left" / f"{fr}.pfm",
                  np.ones((H, W), np.float32))
    return seq


def test_sceneflow_missing_right_image(tmp_path):
    seq = _small_sceneflow(tmp_path)
    (seq / "right" / "0001.png").unlink()
    with pytest.raises(StereoDataError, match="missing right image") as e:
        load_sceneflow(tmp_path, "train")
    assert str(seq / "right" / "0001.png") in str(e.value)


def test_sceneflow_missing_disparity(tmp_path):
    _small_sceneflow(tmp_path)
    pfm = tmp_path / "FlyingThings3D" / "disparity" / "TRAIN" / "A" / "0000" / "left" / "0000.pfm"
    pfm.unlink()
    with pytest.raises(StereoDataError, match="missing disparity") as e:
        load_sceneflow(tmp_path, "train")
    assert str(pfm) in str(e.value)


def test_sceneflow_disparity_of_another_size(tmp_path):
    _small_sceneflow(tmp_path)
    pfm = tmp_path / "FlyingThings3D" / "disparity" / "TRAIN" / "A" / "0000" / "left" / "0001.pfm"
    write_pfm(pfm, np.ones((H + 1, W), np.float32))
    ds = load_sceneflow(tmp_path, "train")  # lazily: the error comes when the pair is decoded
    ds[0]
    with pytest.raises(StereoDataError, match="expected 20x12") as e:
        ds[1]
    assert str(pfm) in str(e.value)
    with pytest.raises(StereoDataError, match="expected 20x12") as e:  # eagerly with verify=True
        load_sceneflow(tmp_path, "train", verify=True)
    assert str(pfm) in str(e.value)


def test_sceneflow_truncated_pfm(tmp_path):
    _small_sceneflow(tmp_path)
    pfm = tmp_path / "FlyingThings3D" / "disparity" / "TRAIN" / "A" / "0000" / "left" / "0000.pfm"
    pfm.write_bytes(pfm.read_bytes()[:100])
    ds = load_sceneflow(tmp_path, "train")
    with pytest.raises(StereoDataError, match="truncated") as e:
        ds[0]
    assert str(pfm) in str(e.value)


def test_sceneflow_empty_folders(tmp_path):
    seq = _small_sceneflow(tmp_path)
    for f in (seq / "left").iterdir():
        f.unlink()
    with pytest.raises(StereoDataError, match="empty folder") as e:
        load_sceneflow(tmp_path, "train")
    assert str(seq / "left") in str(e.value)
    empty = tmp_path / "empty"
    (empty / "FlyingThings3D" / "frames_finalpass" / "TRAIN").mkdir(parents=True)
    (empty / "FlyingThings3D" / "disparity").mkdir(parents=True)
    with pytest.raises(StereoDataError, match="empty folder") as e:
        load_sceneflow(empty, "train")
    assert str(empty / "FlyingThings3D" / "frames_finalpass" / "TRAIN") in str(e.value)
    with pytest.raises(StereoDataError, match="none of the SceneFlow subsets") as e:
        load_sceneflow(seq, "train")  # a folder that holds none of the subsets
    assert str(seq) in str(e.value)


# ============================================================================================
# KITTI
# ============================================================================================
def write_kitti(root: Path, year: int, ids, test_ids=(0, 1), seed: int = 0) -> dict[int, dict]:
    """Write a tiny KITTI tree (with ``_11`` distractor frames); returns the truth per id."""
    rng = np.random.default_rng(seed)
    if year == 2015:
        l, r, occ, noc = "image_2", "image_3", "disp_occ_0", "disp_noc_0"
    else:
        l, r, occ, noc = "colored_0", "colored_1", "disp_occ", "disp_noc"
    truth = {}
    tr = root / "training"
    for i in ids:
        left, right = _img(rng), _img(rng)
        raw = rng.integers(0, 256 * 100, size=(H, W))
        raw[rng.random((H, W)) < 0.5] = 0  # sparse
        d_occ = raw / 256.0
        d_noc = np.where(rng.random((H, W)) < 0.3, 0.0, d_occ)
        obj = (rng.random((H, W)) < 0.2).astype(np.uint8) * 255
        write_image(tr / l / f"{i:06d}_10.png", left)
        write_image(tr / r / f"{i:06d}_10.png", right)
        write_image(tr / l / f"{i:06d}_11.png", _img(rng))  # other frame: must be ignored
        write_image(tr / r / f"{i:06d}_11.png", _img(rng))
        write_kitti_disparity(tr / occ / f"{i:06d}_10.png", d_occ)
        write_kitti_disparity(tr / noc / f"{i:06d}_10.png", d_noc)
        if year == 2015:
            write_image(tr / "obj_map" / f"{i:06d}_10.png", obj)
        truth[i] = {"left": left, "right": right, "occ": d_occ.astype(np.float32), "noc": d_noc.astype(np.float32), "obj": obj}
    for i in test_ids:
        write_image(root / "testing" / l / f"{i:06d}_10.png", _img(rng))
        write_image(root / "testing" / r / f"{i:06d}_10.png", _img(rng))
    return truth


def test_kitti2015_splits_and_values(tmp_path):
    ids = list(range(0, 12)) + [187, 199]
    truth = write_kitti(tmp_path, 2015, ids)
    train = load_kitti(tmp_path, 2015, "train")
    val = load_kitti(tmp_path, 2015, "val")
    both = load_kitti(tmp_path, 2015, "trainval")
    test = load_kitti(tmp_path, 2015, "test")
    assert names(val) == ["000001_10", "000006_10", "000187_10"]
    assert len(train) == len(ids) - 3
    assert len(both) == len(ids)
    assert len(test) == 2
    assert set(names(train)).isdisjoint(names(val))
    assert {1, 6, 187} <= set(KITTI2015_VAL_IDS)
    for i in range(len(both)):
        s = both[i]
        t = truth[int(s["name"][:6])]
        np.testing.assert_array_equal(s["left"].permute(1, 2, 0).numpy(), t["left"])  # _10, never _11
        np.testing.assert_array_equal(s["right"].permute(1, 2, 0).numpy(), t["right"])
        np.testing.assert_array_equal(s["disparity"].numpy(), t["occ"])
        np.testing.assert_array_equal(s["valid"].numpy(), t["occ"] > 0)
        np.testing.assert_array_equal(s["valid_noc"].numpy(), t["noc"] > 0)
        np.testing.assert_array_equal(s["obj_map"].numpy(), t["obj"])
    noc = load_kitti(tmp_path, 2015, "val", mask="noc")
    np.testing.assert_array_equal(noc[0]["disparity"].numpy(), truth[1]["noc"])
    custom = load_kitti(tmp_path, 2015, "val", val_ids=[0, 2, 150])
    assert names(custom) == ["000000_10", "000002_10"]
    s = test[0]
    assert set(s) == {"name", "left", "right"}


def test_kitti2012_default_val_ids(tmp_path):
    write_kitti(tmp_path, 2012, range(176, 194))
    val = load_kitti(tmp_path, 2012, "val")
    train = load_kitti(tmp_path, 2012, "train")
    assert names(val) == [f"{i:06d}_10" for i in range(180, 194)]
    assert names(train) == [f"{i:06d}_10" for i in range(176, 180)]
    assert "obj_map" not in val[0]


def test_kitti_bad_trees(tmp_path):
    write_kitti(tmp_path, 2015, range(3))
    right = tmp_path / "training" / "image_3" / "000002_10.png"
    right.unlink()
    with pytest.raises(StereoDataError, match="missing right image") as e:
        load_kitti(tmp_path, 2015, "trainval")
    assert str(right) in str(e.value)
    write_image(right, np.zeros((H, W, 3), np.uint8))
    with pytest.raises(StereoDataError, match="split is empty") as e:  # none of the val ids present
        load_kitti(tmp_path, 2015, "val", val_ids=[100])
    assert str(tmp_path / "training") in str(e.value)
    with pytest.raises(StereoDataError, match="missing folder") as e:
        load_kitti(tmp_path, 2012, "train")
    assert str(tmp_path / "training" / "colored_0") in str(e.value)

    root2 = tmp_path / "k2"
    write_kitti(root2, 2015, range(2))
    big = root2 / "training" / "disp_occ_0" / "000001_10.png"
    write_kitti_disparity(big, np.ones((H, W + 3)))
    ds = load_kitti(root2, 2015, "trainval")
    with pytest.raises(StereoDataError, match="expected 20x12") as e:
        ds[1]
    assert str(big) in str(e.value)
    for f in (root2 / "training" / "image_2").iterdir():
        f.unlink()
    with pytest.raises(StereoDataError, match="empty folder") as e:
        load_kitti(root2, 2015, "train")
    assert str(root2 / "training" / "image_2") in str(e.value)


def test_kitti_mix(tmp_path):
    write_kitti(tmp_path / "kitti2012", 2012, [0, 180])
    write_kitti(tmp_path / "kitti2015", 2015, [0, 1])
    ds = build_dataset("kitti-mix", tmp_path, "trainval")
    assert len(ds) == 4
    batch = collate([ds[i] for i in range(4)])
    assert batch["disparity"].shape == (4, H, W)
    assert "obj_map" not in batch
    assert len(build_dataset("kitti-mix", (tmp_path / "kitti2012", tmp_path / "kitti2015"), "val")) == 2


# ============================================================================================
# Middlebury
# ============================================================================================
def test_middlebury_2014_and_midd_eval3(tmp_path):
    rng = np.random.default_rng(5)
    truth = {}
    for scene, gt_name in (("Adirondack", "disp0GT.pfm"), ("Jadeplant", "disp0GT.pfm"), ("Motorcycle-perfect", "disp0.pfm")):
        d = rng.uniform(1, 300, size=(H, W)).astype(np.float32)
        d[rng.random((H, W)) < 0.1] = np.inf
        left, right = _img(rng), _img(rng)
        write_image(tmp_path / "trainingQ" / scene / "im0.png", left)
        write_image(tmp_path / "trainingQ" / scene / "im1.png", right)
        write_pfm(tmp_path / "trainingQ" / scene / gt_name, d, little_endian=scene != "Jadeplant")
        truth[scene] = (left, right, d)
    (tmp_path / "trainingQ" / "not_a_scene").mkdir()
    ds = load_middlebury(tmp_path, resolution="Q")
    assert names(ds) == ["Adirondack", "Jadeplant", "Motorcycle-perfect"]
    for i in range(3):
        s = ds[i]
        left, right, d = truth[s["name"]]
        np.testing.assert_array_equal(s["left"].permute(1, 2, 0).numpy(), left)
        np.testing.assert_array_equal(s["valid"].numpy(), np.isfinite(d))
        np.testing.assert_array_equal(s["disparity"].numpy(), np.where(np.isfinite(d), d, 0))
    assert len(build_dataset("middlebury", tmp_path / "trainingQ")) == 3  # a folder of scenes

    (tmp_path / "trainingQ" / "Jadeplant" / "im1.png").unlink()
    with pytest.raises(StereoDataError, match="missing right image") as e:
        load_middlebury(tmp_path, resolution="Q")
    assert str(tmp_path / "trainingQ" / "Jadeplant" / "im1.png") in str(e.value)
    (tmp_path / "trainingQ" / "Adirondack" / "disp0GT.pfm").unlink()
    with pytest.raises(StereoDataError, match="missing ground truth") as e:
        load_middlebury(tmp_path / "trainingQ")
    assert str(tmp_path / "trainingQ" / "Adirondack") in str(e.value)
    with pytest.raises(StereoDataError, match="empty folder") as e:
        load_middlebury(tmp_path / "trainingQ" / "not_a_scene")
    assert str(tmp_path / "trainingQ" / "not_a_scene") in str(e.value)


# ============================================================================================
# Transforms through the loaders, DataLoader
# ============================================================================================
def test_train_transform_through_loader_and_dataloader(sceneflow_tree):
    root, _ = sceneflow_tree
    ds = load_sceneflow(root, "test", transform=StereoTransform(crop_size=(8, 16), seed=1))
    s = ds[0]
    assert s["left"].dtype == torch.float32
    assert s["left"].shape == (3, 8, 16)
    assert s["disparity"].shape == (8, 16)
    assert s["valid"].dtype == torch.bool
    plain = with_sample_transform(ds, None)
    assert plain[0]["left"].dtype == torch.uint8
    loader = torch.utils.data.DataLoader(ds, batch_size=3, collate_fn=collate)
    batch = next(iter(loader))
    assert batch["left"].shape == (3, 3, 8, 16)
    assert len(batch["name"]) == 3
    # the decoder + transform survive pickling into worker processes
    loader = torch.utils.data.DataLoader(ds, batch_size=1, num_workers=2, collate_fn=collate)
    got = [b["name"][0] for b in loader]
    assert got == names(ds)


def test_build_dataset_names(sceneflow_tree):
    root, _ = sceneflow_tree
    assert len(build_dataset("sceneflow", root, "val")) == 3
    with pytest.raises(ValueError, match="unknown dataset"):
        build_dataset("sintel", root)
