"""benchmarks/far_tail.py: the far-tail mass and its pull on the soft-argmax, on hand-made distributions,
and the benchmark end to end on a tiny generated set with a seeded model; the recipe held-out set that it and
benchmarks/held_out_by_range.py read (``sg_stereo.training.recipe_held_out_set``)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from helpers import load_module

REPO = Path(__file__).resolve().parents[1]


def load():
    return load_module(REPO / "benchmarks" / "far_tail.py", "far_tail")


def test_tail_statistics_on_hand_made_distributions():
    ft = load()
    bins = torch.tensor([0.0, 5.0, 50.0, 60.0])
    prob = torch.zeros(4, 1, 3)
    prob[:, 0, 0] = torch.tensor([0.0, 0.9, 0.0, 0.1])  # 10 % at 60 px: mean 10.5, near mean 5
    prob[:, 0, 1] = torch.tensor([0.5, 0.5, 0.0, 0.0])  # no far mass: no pull
    prob[:, 0, 2] = torch.tensor([0.0, 0.0, 0.5, 0.5])  # all far: the near mean is undefined, masked out below
    gt = torch.tensor([[4.0, 2.0, 3.0]])
    disparity = (prob * bins.view(-1, 1, 1)).sum(0)
    mask = torch.tensor([[True, True, False]])
    mass, pull, err = ft.tail_statistics(prob, bins, disparity, gt, mask, far_from=48.0)
    assert mass.tolist() == pytest.approx([0.1, 0.0])
    assert pull.tolist() == pytest.approx([5.5, 0.0])
    assert err.tolist() == pytest.approx([6.5, 0.5])
    # the threshold is inclusive and moves the split
    mass, pull, _ = ft.tail_statistics(prob, bins, disparity, gt, mask, far_from=5.0)
    assert mass.tolist() == pytest.approx([1.0, 0.5])


def test_far_tail_of_a_seeded_model_agrees_with_the_predictor(tmp_path):
    """The EPE the benchmark reports is the predictor's on the same pixels, and the masses are shares."""
    import numpy as np

    from sg_stereo import SGConfig, SGStereoModel, StereoPredictor
    from sg_stereo.data import generate_synthetic_sceneflow
    from sg_stereo.evaluation import load_eval_dataset, sample_masks

    ft = load()
    root = tmp_path / "set"
    generate_synthetic_sceneflow(root, num_pairs=3, num_test=2, height=64, width=128, max_disp=24,
                                 seed=2, passes=("finalpass",), progress=False)
    torch.manual_seed(0)
    SGStereoModel(SGConfig(backbone="msnet2d", max_disp=48)).save_pretrained(tmp_path / "model")
    dataset = load_eval_dataset("synthetic", root, "test", pass_="finalpass")
    samples = [dataset[i] for i in range(len(dataset))]
    row = ft.far_tail(str(tmp_path / "model"), samples, low_max=10.0, far_from=20.0,
                     threads=torch.get_num_threads())  # the benchmark sets the count: keep the suite's
    predictor = StereoPredictor(SGStereoModel.from_pretrained(tmp_path / "model"), dtype=torch.float32, optimize=False)
    errors = []
    for s in samples:
        gt = np.asarray(s["disparity"], dtype=np.float32)
        mask = sample_masks(s)["all"] & (gt < 10)
        errors.append(np.abs(predictor(s["left"], s["right"]).disparity - gt)[mask])
    errors = np.concatenate(errors)
    assert row["pixels"] == errors.size > 0
    assert row["epe"] == pytest.approx(float(errors.mean()), rel=1e-4)
    assert 0.0 <= row["far_mass_median"] <= 1.0 and 0.0 <= row["far_mass_mean"] <= 1.0
    assert row["pull_mean"] >= 0.0
    assert "| " + str(tmp_path / "model") in ft.format_rows([row])


def test_recipe_held_out_set_is_the_recipes_test_split(tmp_path, monkeypatch):
    """What benchmarks/far_tail.py and benchmarks/held_out_by_range.py read: the recipe's generated held-out
    pairs (the count its YAML asks for, generated into the cache once), masked at ``max_disp``; a recipe on
    another dataset is a ValueError naming it."""
    import numpy as np

    from sg_stereo.training import recipe_held_out_set

    monkeypatch.chdir(tmp_path)
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text("backbone: msnet2d\nmax_disp: 32\ndataset: synthetic\nsynthetic_pairs: 4\nsynthetic_test_pairs: 2\n"
                      "synthetic_size: [64, 128]\nsynthetic_max_disp: 24\nsynthetic_seed: 3\n")
    cfg, root, dataset = recipe_held_out_set(recipe, max_disp=12.0)
    assert len(dataset) == 2 and cfg.synthetic_test_pairs == 2
    assert Path(root).is_dir() and Path(root).resolve().is_relative_to(tmp_path.resolve())
    gt = np.asarray(dataset[0]["disparity"])
    assert gt.shape == (64, 128) and gt.max() > 12.0  # the set reaches past the mask ...
    valid = np.asarray(dataset[0]["valid"])
    assert valid.any() and not (valid & (gt >= 12.0)).any()  # ... which the max_disp bound leaves out of `valid`
    _, _, unbounded = recipe_held_out_set(recipe)  # the loader's default bound, 192 px: every pixel with gt
    assert np.asarray(unbounded[0]["valid"])[gt >= 12.0].all()
    _, root_more, more = recipe_held_out_set(recipe, train_pairs=6)
    assert root_more != root and len(more) == 2  # another training count, the same held-out pairs
    assert all(torch.equal(torch.as_tensor(a["left"]), torch.as_tensor(b["left"])) for a, b in zip(dataset, more))
    _, root_wide, wide = recipe_held_out_set(recipe, test_pairs=3)  # a larger held-out set starts with the recipe's
    assert root_wide != root and len(wide) == 3
    assert all(torch.equal(torch.as_tensor(a["left"]), torch.as_tensor(wide[i]["left"])) for i, a in enumerate(dataset))
    with pytest.raises(ValueError, match="test_pairs must be at least 1"):
        recipe_held_out_set(recipe, test_pairs=0)

    other = tmp_path / "kitti.yaml"
    other.write_text("backbone: msnet2d\ndataset: kitti2015\ndata_root: nowhere\n")
    with pytest.raises(ValueError, match="does not train on a generated synthetic set"):
        recipe_held_out_set(other)
