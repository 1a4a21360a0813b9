"""benchmarks/training_speed.py: its cases follow the recipes' files (the 192 px recipe with its loss weights),
the bf16-autocast variant really runs the forward pass in bfloat16 while the weights stay float32, and a
case name it does not know is an error that lists the known ones."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from helpers import load_module

REPO = Path(__file__).resolve().parents[1]


def load():
    return load_module(REPO / "benchmarks" / "training_speed.py", "training_speed")


def test_the_192_px_recipe_case_is_read_from_its_config():
    ts = load()
    cfg = yaml.safe_load((REPO / "configs" / "cpu_recipe-192_gwcnet-g.yaml").read_text())
    spec = ts.cases()["192 px recipe (gwcnet-g)"]
    assert spec["backbone"] == cfg["backbone"] and spec["max_disp"] == cfg["max_disp"] == 192
    assert spec["crop"] == tuple(cfg["crop_size"]) and spec["batch"] == cfg["batch_size"]
    assert spec["model"]["disparity_weight"] == cfg["disparity_weight"]


def test_bf16_autocast_variant_computes_in_bfloat16_and_keeps_float32_weights():
    ts = load()
    conv = torch.nn.Conv2d(3, 4, 3)
    x = torch.randn(1, 3, 8, 8)
    with ts.step_context("bf16-autocast"):
        y = conv(x)
    assert y.dtype == torch.bfloat16 and conv.weight.dtype == torch.float32
    for variant in ("default", "channels-last"):
        with ts.step_context(variant):
            assert conv(x).dtype == torch.float32
    with pytest.raises(ValueError, match="unknown variant"):
        ts.step_context("fp8")


def test_a_small_bf16_training_step_runs_with_a_finite_loss_and_is_timed_by_stage():
    ts = load()
    spec = {"backbone": "msnet2d", "max_disp": 16, "crop": (32, 64), "batch": 1, "model": {}}
    r = ts.run_case(spec, "bf16-autocast", steps=1, warmup=0, threads=torch.get_num_threads())
    assert r["pairs"] == 1 and set(r["stages"]) == {"forward", "backward", "optimizer"}
    assert r["step"] == pytest.approx(sum(r["stages"].values())) and torch.isfinite(torch.tensor(r["loss"]))


def test_an_unknown_case_is_an_error_naming_the_known_ones(capsys):
    ts = load()
    with pytest.raises(SystemExit) as e:
        ts.main(["--cases", "no such case"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "no such case" in err and "192 px recipe (gwcnet-g)" in err
