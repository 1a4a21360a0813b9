"""benchmarks/sg_ablation.py --quick: every run trains, and the table, results and curves are written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from helpers import load_module

REPO = Path(__file__).resolve().parents[1]


def load_benchmark():
    return load_module(REPO / "benchmarks" / "sg_ablation.py", "sg_ablation")


def test_plan_is_an_equal_budget():
    bench = load_benchmark()
    budget = bench.Budget()
    runs = bench.plan(["gwcnet-g", "msnet2d"], [1, 2, 3], [1], ["baseline", "sg", "sg+head-init"], None, "sg+head-init", budget,
                      ["sg+warmup", "sg+sigma-schedule"])
    assert len(runs) == 2 * 3 * 3 + 2 + len(bench.ABLATIONS)
    shared = {k: v for k, v in budget.flags().items()}
    for run in runs:  # only the loss settings, the backbone and the seed differ
        assert {k: run.flags[k] for k in shared} == shared
    sg = next(r for r in runs if r.variant == "sg")
    base = next(r for r in runs if r.variant == "baseline")
    assert (sg.flags["loss"], sg.flags["d_ext"], sg.flags["interpolation"]) == ("sg", 16, "bilinear")
    assert (base.flags["loss"], base.flags["d_ext"], base.flags["interpolation"]) == ("smooth_l1", 0, "trilinear")
    assert len({r.out_dir(Path("x")) for r in runs}) == len(runs)
    schedule = next(r for r in runs if r.variant == "sg+sigma-schedule")  # ends at the paper's sigma
    assert (schedule.flags["sigma"], schedule.flags["sigma_start"], schedule.flags["sigma_schedule_steps"]) == (0.5, 4.0, 160)
    with pytest.raises(ValueError, match="unknown variant"):
        bench.plan(["gwcnet-g"], [1], [1], ["nope"], None, "sg+head-init", budget)


@pytest.fixture(scope="module")
def quick_ablation(tmp_path_factory):
    """One ``--quick`` ablation (baseline, sg and the sigma-1.0 ablation of sg+head-init, two one-thread runs at
    a time), trained once for the module; tests that write into it work on a copy."""
    out = tmp_path_factory.mktemp("ablation") / "ablation"
    assert load_benchmark().main(["--out", str(out), "--quick", "--jobs", "2"]) == 0
    return out


def test_quick_run_writes_table_results_and_curves(quick_ablation):
    bench = load_benchmark()
    out = quick_ablation
    results = json.loads((out / "results.json").read_text())
    rows = results["table"]
    assert set(rows) == {"gwcnet-g | baseline", "gwcnet-g | sg", "gwcnet-g | sg+head-init, sigma 1.0"}
    for row in rows.values():
        assert row["epe"]["mean"] > 0
        assert len(row["runs"][0]["curve"]["steps"]) >= 2
    assert "gwcnet-g | sg / baseline" in results["ratios"]
    table = (out / "table.md").read_text()
    assert "| gwcnet-g | sg |" in table and "| gwcnet-g | sg / baseline |" in table
    # the final models' diagnostics: AUSE, multimodality and errors by range, per run and in the table
    diag = rows["gwcnet-g | sg"]["runs"][0]["diagnostics"]
    assert diag["ause"] >= 0 and 0 <= diag["multimodality"] <= 1
    assert set(diag["by_range"]) == {"low", "mid", "high"}
    assert sum(r["pixels"] for r in diag["by_range"].values()) > 0
    assert (out / "runs" / "gwcnet-g" / "sg" / "seed1" / "diagnostics.json").is_file()
    assert "| AUSE (px) |" in table and "mass off the mode" in table
    png = (out / "curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    # resumable: a second call reruns nothing
    mtime = (out / "runs" / "gwcnet-g" / "sg" / "seed1" / "eval_results.json").stat().st_mtime
    assert bench.main(["--out", str(out), "--quick"]) == 0
    assert (out / "runs" / "gwcnet-g" / "sg" / "seed1" / "eval_results.json").stat().st_mtime == mtime


def test_paired_ratio_and_its_interval():
    bench = load_benchmark()
    r = bench.paired_ratio({1: 5.0, 2: 10.0, 3: 7.0}, {1: 10.0, 2: 10.0})  # seed 3 has no partner
    assert r["seeds"] == [1, 2] and r["per_seed"] == [0.5, 1.0] and r["mean"] == pytest.approx(0.75)
    half = 12.706 * r["std"] / 2 ** 0.5  # t(0.975, 1 degree of freedom)
    assert r["ci95"] == pytest.approx([0.75 - half, 0.75 + half])
    assert bench.paired_ratio({1: 2.0}, {1: 4.0})["ci95"] is None and bench.paired_ratio({1: 2.0}, {2: 4.0}) is None
    # the equal-start comparisons come first
    assert bench.COMPARISONS[0][:2] == ("sg", "baseline") and bench.COMPARISONS[1][:2] == ("sg+head-init", "baseline+head-init")


def test_gradient_diagnostics_on_the_quick_ablation(quick_ablation, tmp_path, capsys):
    """benchmarks/sg_gradients.py --quick: the initial distributions and per-head gradients of the ablation's
    runs (same flags, same seed), and the final models' with --final."""
    bench = load_benchmark()
    out = tmp_path / "ablation"
    shutil.copytree(quick_ablation, out)
    # the baseline and sg runs of the shared quick ablation have the same flags: kept, nothing retrained
    assert bench.main(["--out", str(out), "--quick", "--variants", "baseline", "sg", "--ablations", "--no-diagnostics",
                       "--jobs", "2"]) == 0
    assert "done before, kept" in capsys.readouterr().out
    # --summary-only trains nothing: a variant without finished runs is left out of the table
    assert bench.main(["--out", str(out), "--quick", "--variants", "baseline", "sg", "sg+head-init", "--ablations",
                       "--no-diagnostics", "--summary-only"]) == 0
    assert set(json.loads((out / "results.json").read_text())["table"]) == {"gwcnet-g | baseline", "gwcnet-g | sg"}
    assert not (out / "runs" / "gwcnet-g" / "sg-head-init").exists()
    grads = load_module(REPO / "benchmarks" / "sg_gradients.py", "sg_gradients")
    json_path = tmp_path / "grads.json"
    assert grads.main(["--ablation-out", str(out), "--quick", "--variants", "baseline", "sg", "--final",
                       "--json", str(json_path)]) == 0
    rows = json.loads(json_path.read_text())
    assert [(r["variant"], r["weights"]) for r in rows] == [("baseline", "initial"), ("baseline", "step 4"),
                                                            ("sg", "initial"), ("sg", "step 4")]
    for r in rows:
        assert 0 <= r["entropy"] <= r["uniform_entropy"] + 1e-4 and 0 <= r["mass_at_gt"] <= 1 + 1e-6
        assert r["head_grad"] and all(v >= 0 for v in r["head_grad"].values()) and r["total_grad"] > 0
    # the official GwcNet-g has four classifier heads in training, every one receiving a gradient
    assert len(rows[0]["head_grad"]) == 4 and all(v > 0 for v in rows[0]["head_grad"].values())
    assert "|grad| all" in capsys.readouterr().out
    # no ablation output: a clear error, not a traceback
    assert grads.main(["--ablation-out", str(tmp_path / "none"), "--quick"]) == 2


def test_a_budget_too_small_for_a_backbone_stops_before_training(tmp_path, capsys):
    bench = load_benchmark()
    out = tmp_path / "psmnet"
    assert bench.main(["--out", str(out), "--backbones", "psmnet", "--variants", "baseline", "--seeds", "1",
                       "--remedies", "--ablations", "--dry-run"]) == 2
    assert "psmnet | baseline: TrainingConfig.crop_size (64, 128) is too small for psmnet" in capsys.readouterr().err
    assert not out.exists()
    # PSMNet's own budget: larger images, 256x256 crops, two per batch
    assert bench.main(["--out", str(out), "--backbones", "psmnet", "--variants", "baseline", "sg", "--seeds", "1",
                       "--remedies", "--ablations", "--size", "288", "384", "--crop", "256", "256", "--batch", "2",
                       "--dry-run"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("--crop-size 256 256 --batch-size 2") == 2 and "--synthetic-size 288 384" in printed
    with pytest.raises(SystemExit):
        bench.main(["--out", str(out), "--size", "96", "192", "--crop", "128", "128", "--dry-run"])
    assert "does not fit in the 96x192 images" in capsys.readouterr().err
