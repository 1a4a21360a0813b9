"""benchmarks/held_out_by_range.py end to end on a tiny generated recipe with two seeded models: the rows by
range, the per-pair EPE in the JSON (their mean is the overall EPE), ``--test-pairs`` and the per-pair count of
wins it prints."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from helpers import load_module

REPO = Path(__file__).resolve().parents[1]


def load():
    return load_module(REPO / "benchmarks" / "held_out_by_range.py", "held_out_by_range")


def tiny_recipe_and_models(tmp_path: Path, seeds=(0, 1), train_pairs: int = 2, max_disp: int = 24) -> tuple[Path, list[str]]:
    """A tiny generated-set recipe (64x128 msnet2d, 2 held-out pairs) and one seeded random model per seed."""
    from sg_stereo import SGConfig, SGStereoModel

    recipe = tmp_path / "recipe.yaml"
    recipe.write_text(f"backbone: msnet2d\nmax_disp: 32\ndataset: synthetic\nsynthetic_pairs: {train_pairs}\n"
                      f"synthetic_test_pairs: 2\nsynthetic_size: [64, 128]\nsynthetic_max_disp: {max_disp}\nsynthetic_seed: 4\n")
    models = []
    for seed in seeds:
        torch.manual_seed(seed)
        models.append(str(tmp_path / f"model{seed}"))
        SGStereoModel(SGConfig(backbone="msnet2d", max_disp=32)).save_pretrained(models[-1])
    return recipe, models


def test_held_out_by_range_scores_a_larger_held_out_set_and_counts_pair_wins(tmp_path, monkeypatch, capsys):
    ho = load()
    monkeypatch.chdir(tmp_path)
    recipe, models = tiny_recipe_and_models(tmp_path)
    out = tmp_path / "ho.json"
    ho.main(["--recipe", str(recipe), "--models", *models, "--mask-max", "32", "--test-pairs", "3",
             "--threads", str(torch.get_num_threads()), "--json", str(out)])  # keep the suite's thread count
    report = json.loads(out.read_text())
    assert report["pairs"] == 3 and report["test_pairs"] == 3
    assert report["train_pairs"] == 1  # --test-pairs alone does not generate the recipe's training split
    for row in report["rows"]:
        assert len(row["per_pair_epe"]) == 3
        assert sum(row["per_pair_epe"]) / 3 == pytest.approx(row["all"]["epe"], rel=1e-6)
        near, interior = row["by_edge"]["edge"], row["by_edge"]["interior"]
        assert near["pixels"] > 0 and interior["pixels"] > 0  # generated scenes have depth edges and surfaces
        assert near["share"] + interior["share"] == pytest.approx(100.0)
        pooled = (near["epe"] * near["pixels"] + interior["epe"] * interior["pixels"]) / (near["pixels"] + interior["pixels"])
        assert pooled == pytest.approx(row["all"]["epe_pooled"], rel=1e-5)
    a, b = (r["per_pair_epe"] for r in report["rows"])
    wins = sum(y < x for x, y in zip(a, b))
    printed = capsys.readouterr().out
    assert "3 held-out pairs" in printed
    assert "| model | edge share % | edge EPE / bad-2 / bad-3 |" in printed
    assert f"{models[1]}: lower on {wins} of 3 pairs" in printed
    assert f"largest loss {max(y - x for x, y in zip(a, b)):.2f}" in printed


def test_pair_wins_skip_pairs_without_ground_truth():
    ho = load()
    rows = [{"model": "a", "per_pair_epe": [1.0, None, 3.0]}, {"model": "b", "per_pair_epe": [0.5, 2.0, 4.0]},
            {"model": "c", "per_pair_epe": [None, None, None]}]
    text = ho.format_pair_wins(rows)
    assert "b: lower on 1 of 2 pairs; largest gain 0.50, largest loss 1.00" in text
    assert "c: no pair with ground truth in both" in text


def test_input_scale_is_passed_to_the_predictor_and_recorded(tmp_path, monkeypatch, capsys):
    ho = load()
    monkeypatch.chdir(tmp_path)
    recipe, (model,) = tiny_recipe_and_models(tmp_path, seeds=(0,), train_pairs=1, max_disp=12)
    rows = {}
    for scale in ("1", "2", "auto"):
        out = tmp_path / f"ho{scale}.json"
        ho.main(["--recipe", str(recipe), "--models", model, "--mask-max", "32", "--input-scale", scale,
                 "--threads", str(torch.get_num_threads()), "--json", str(out)])
        rows[scale] = json.loads(out.read_text())["rows"][0]
    assert rows["1"]["input_scale"] == 1.0 and rows["2"]["input_scale"] == 2.0 and rows["auto"]["input_scale"] == "auto"
    assert rows["1"]["per_pair_epe"] != rows["2"]["per_pair_epe"]
    out = capsys.readouterr().out
    assert "input scale 2" in out and "input scale auto" in out
    with pytest.raises(SystemExit) as e:
        ho.main(["--recipe", str(recipe), "--models", model, "--input-scale", "8"])
    assert e.value.code == 2 and "--input-scale" in capsys.readouterr().err
