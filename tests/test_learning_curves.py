"""benchmarks/learning_curves.py: the held-out curve is read from a run's log, tabulated and plotted."""

from __future__ import annotations

import json
from pathlib import Path
from helpers import load_module

REPO = Path(__file__).resolve().parents[1]


def load():
    return load_module(REPO / "benchmarks" / "learning_curves.py", "learning_curves")


def fake_run(path: Path, epes: list[float]) -> Path:
    (path / "logs").mkdir(parents=True)
    records = [{"time": 100.0, "event": "start", "step": 0}]
    for k, e in enumerate(epes):
        records.append({"time": 100.0 + 60 * k, "step": 10 * k, "event": f"eval_step{10 * k}", "eval/epe": e,
                        "eval/d1": 2 * e, "eval/bad3": 3 * e})
        records.append({"time": 101.0 + 60 * k, "step": 10 * k, "loss": 0.5})
    records.append({"time": 500.0, "step": 30, "event": "constant_prediction", "value": 4.0, "eval/epe": 9.5})
    (path / "logs" / "train_log.jsonl").write_text("\n".join(json.dumps(r) for r in records) + "\n")
    return path


def test_curve_table_and_plot(tmp_path, capsys):
    lc = load()
    run = fake_run(tmp_path / "run", [20.0, 10.0, 5.0])
    curve = lc.read_curve(run)
    assert curve["steps"] == [0, 10, 20]
    assert curve["wall_s"] == [0.0, 60.0, 120.0]
    assert curve["epe"] == [20.0, 10.0, 5.0]
    assert curve["constant_epe"] == 9.5
    png, js = tmp_path / "c.png", tmp_path / "c.json"
    assert lc.main([f"{run}:my run", "--png", str(png), "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "**my run**" in out and "| 20 | 2.0 | 5.000 |" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(js.read_text())["constant_epe"] == 9.5  # taken from the run's own log
    assert lc.main([str(tmp_path / "missing")]) == 2
