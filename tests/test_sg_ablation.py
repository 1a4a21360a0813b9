"""benchmarks/sg_ablation.py --quick: every run trains, and the table, results and curves are written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import load_module

REPO = Path(__file__).resolve().parents[1]


def load_benchmark():
    return load_module(REPO / "benchmarks" / "sg_ablation.py", "sg_ablation")


def test_plan_is_an_equal_budget():
    bench = load_benchmark()
    budget = bench.Budget()
    runs = bench.plan(["gwcnet-g", "msnet2d"], [1, 2, 3], [1], ["baseline", "sg", "sg+head-init"], None, "sg+head-init", budget)
    assert len(runs) == 2 * 3 * 3 + len(bench.ABLATIONS)
    shared = {k: v for k, v in budget.flags().items()}
    for run in runs:  # only the loss settings, the backbone and the seed differ
        assert {k: run.flags[k] for k in shared} == shared
    sg = next(r for r in runs if r.variant == "sg")
    base = next(r for r in runs if r.variant == "baseline")
    assert (sg.flags["loss"], sg.flags["d_ext"], sg.flags["interpolation"]) == ("sg", 16, "bilinear")
    assert (base.flags["loss"], base.flags["d_ext"], base.flags["interpolation"]) == ("smooth_l1", 0, "trilinear")
    assert len({r.out_dir(Path("x")) for r in runs}) == len(runs)
    with pytest.raises(ValueError, match="unknown variant"):
        bench.plan(["gwcnet-g"], [1], [1], ["nope"], None, "sg+head-init", budget)


def test_quick_run_writes_table_results_and_curves(tmp_path):
    bench = load_benchmark()
    out = tmp_path / "ablation"
    assert bench.main(["--out", str(out), "--quick"]) == 0
    results = json.loads((out / "results.json").read_text())
    rows = results["table"]
    assert set(rows) == {"gwcnet-g | baseline", "gwcnet-g | sg", "gwcnet-g | sg+head-init, sigma 1.0"}
    for row in rows.values():
        assert row["epe"]["mean"] > 0
        assert len(row["runs"][0]["curve"]["steps"]) >= 2
    assert "gwcnet-g | sg / baseline" in results["ratios"]
    table = (out / "table.md").read_text()
    assert "| gwcnet-g | sg |" in table and "EPE ratio" in table
    png = (out / "curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    # resumable: a second call reruns nothing
    mtime = (out / "runs" / "gwcnet-g" / "sg" / "seed1" / "eval_results.json").stat().st_mtime
    assert bench.main(["--out", str(out), "--quick"]) == 0
    assert (out / "runs" / "gwcnet-g" / "sg" / "seed1" / "eval_results.json").stat().st_mtime == mtime
