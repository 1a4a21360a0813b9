"""scripts/ship_model.py: the shipped directory, its card sections and the training hours it accumulates."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from helpers import load_module

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ship():
    return load_module(REPO / "scripts" / "ship_model.py", "ship_model")


def _metrics(epe: float) -> dict:
    return {"epe": epe, "d1": 10.0, "bad1": 30.0, "bad2": 20.0, "bad3": 12.0}


def _fake_run(root: Path, init_from: str | None, train_seconds: float) -> Path:
    run = root / "run"
    (run / "logs").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"backbone": "gwcnet-g", "max_disp": 192}))
    (run / "model.safetensors").write_bytes(b"\0" * 64)
    (run / "README.md").write_text("# a card\n")
    (run / "training_config.json").write_text(json.dumps({"init_from": init_from}))
    (run / "eval_results.json").write_text(json.dumps({"step": 600, "metrics": _metrics(3.0), "initial_metrics": _metrics(20.0),
                                                       "train_seconds": train_seconds}))
    (run / "logs" / "train_log.jsonl").write_text(json.dumps({"event": "end", "wall_seconds": train_seconds + 60}) + "\n")
    return run


def _reports(root: Path) -> dict[str, Path]:
    row = dict(_metrics(1.5), time_s=10.0)
    motorcycle = {"size": [500, 741], "valid_pixels": 300000, "threads": 2, "device": "cpu",
                  "methods": {"ours": row, "sgbm": row, "sgbm-untuned": row}}
    bins = {k: {"pixels": 10, "epe": 1.0 + i, "bad2": 5.0 * (i + 1)} for i, k in enumerate(("low", "mid", "high"))}
    held_out = {"recipe": "configs/cpu_recipe-192_gwcnet-g.yaml", "pairs": 16, "mask_max": 192.0, "high_from": 171.0,
                "rows": [{"model": "new", "max_disp": 192, "all": _metrics(3.0), "by_range": bins}]}
    speed = {"cpu": "AMD EPYC", "threads": 2, "results": {"reference": {"max_disp": 96, "median_s": 10.0, "ratio": 1.0, "peak_gb": 1.5},
                                                          "new": {"max_disp": 192, "median_s": 15.0, "ratio": 1.5, "peak_gb": 2.0}}}
    paths = {}
    for name, report in (("motorcycle", motorcycle), ("held_out", held_out), ("speed", speed)):
        paths[name] = root / f"{name}.json"
        paths[name].write_text(json.dumps(report))
    return paths


def test_ship_adds_the_sections_and_accumulates_the_hours_of_the_starting_model(ship, tmp_path):
    dest = tmp_path / "pretrained"
    (dest / "m").mkdir(parents=True)  # the starting model is the one being replaced
    (dest / "m" / "eval_results.json").write_text(json.dumps({"train_seconds": 3600.0, "accumulated_train_seconds": 7200.0}))
    run = _fake_run(tmp_path, str(dest / "m"), 1800.0)
    reports = _reports(tmp_path)
    rc = ship.main([str(run), "--motorcycle-json", str(reports["motorcycle"]), "--held-out-json", str(reports["held_out"]),
                    "--speed-json", str(reports["speed"]), "--dest", str(dest), "--name", "m"])
    assert rc == 0
    results = json.loads((dest / "m" / "eval_results.json").read_text())
    assert results["accumulated_train_seconds"] == pytest.approx(7200.0 + 1800.0)
    card = (dest / "m" / "README.md").read_text()
    assert "Training accumulated: 2.50 h" in card and "0.50 h in this run" in card
    # shipping the same run again (a corrected card) keeps the total instead of counting the run twice
    assert ship.main([str(run), "--motorcycle-json", str(reports["motorcycle"]), "--dest", str(dest), "--name", "m"]) == 0
    assert json.loads((dest / "m" / "eval_results.json").read_text())["accumulated_train_seconds"] == pytest.approx(9000.0)
    assert "Training accumulated: 2.50 h" in (dest / "m" / "README.md").read_text()
    assert "## Held-out synthetic pairs by range" in card and "| new | 192 | 3.00 | 20.00 | 12.00 | 1.00 / 5.0 | 2.00 / 10.0 | 3.00 / 15.0 |" in card
    assert "one setting for all pairs" in card and "tuned on this pair" in card
    assert "## Inference time and memory" in card and "| new | 192 | 15.00 | 1.50 | 2.00 |" in card


def test_hours_follow_init_from_through_an_exported_checkpoint_to_the_shipped_total(ship, tmp_path):
    # shipped model (records its total) -> an exported checkpoint of a later run (own time only) -> this run
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    (shipped / "eval_results.json").write_text(json.dumps({"train_seconds": 1000.0, "accumulated_train_seconds": 5000.0}))
    exported = tmp_path / "exported"
    exported.mkdir()
    (exported / "eval_results.json").write_text(json.dumps({"train_seconds": 700.0}))
    (exported / "training_config.json").write_text(json.dumps({"init_from": str(shipped)}))
    run = _fake_run(tmp_path, str(exported), 300.0)
    assert ship.accumulated_seconds(run) == (300.0, pytest.approx(300.0 + 700.0 + 5000.0))
    # an exported checkpoint whose start is gone counts its own time only; a cycle does not loop
    (exported / "training_config.json").write_text(json.dumps({"init_from": str(tmp_path / "gone")}))
    assert ship.accumulated_seconds(run)[1] == pytest.approx(1000.0)
    (exported / "training_config.json").write_text(json.dumps({"init_from": str(run)}))
    assert ship.accumulated_seconds(run)[1] == pytest.approx(1000.0)


def test_ship_without_an_ancestor_counts_only_the_run_and_rejects_missing_reports(ship, tmp_path, capsys):
    run = _fake_run(tmp_path, None, 900.0)
    reports = _reports(tmp_path)
    assert ship.accumulated_seconds(run) == (900.0, 900.0)
    rc = ship.main([str(run), "--motorcycle-json", str(reports["motorcycle"]), "--speed-json", str(tmp_path / "none.json"),
                    "--dest", str(tmp_path / "pretrained")])
    assert rc == 2 and "no file" in capsys.readouterr().err


def test_ship_writes_every_held_out_set_labels_selection_and_the_motorcycle_options(ship, tmp_path, capsys):
    run = _fake_run(tmp_path, None, 600.0)
    reports = _reports(tmp_path)
    second = json.loads(reports["held_out"].read_text())
    second.update(recipe="configs/cpu_recipe_gwcnet-g.yaml", train_pairs=1000, mask_max=96.0, high_from=86.4)
    second["rows"] = [dict(second["rows"][0], model="outputs/run/")]
    (tmp_path / "held_out_96.json").write_text(json.dumps(second))
    motorcycle = json.loads(reports["motorcycle"].read_text())
    motorcycle.update(repeats=2, scale=1.0, threads=2)
    reports["motorcycle"].write_text(json.dumps(motorcycle))
    (tmp_path / "selection.md").write_text("Chosen on both held-out sets: it wins five of the six overall numbers.\n")
    dest = tmp_path / "pretrained"
    rc = ship.main([str(run), "--motorcycle-json", str(reports["motorcycle"]), "--held-out-json", str(reports["held_out"]),
                    "--held-out-json", str(tmp_path / "held_out_96.json"), "--label", "outputs/run=this model",
                    "--label", "new=the candidate", "--speed-json", str(reports["speed"]),
                    "--provenance", "Started from the model shipped before.", "--selection", str(tmp_path / "selection.md"),
                    "--motorcycle-candidates", "3", "--dest", str(dest), "--name", "m"])
    assert rc == 0, capsys.readouterr().err
    card = (dest / "m" / "README.md").read_text()
    assert card.count("## Held-out synthetic pairs by range") == 1
    assert "`python benchmarks/held_out_by_range.py --recipe configs/cpu_recipe-192_gwcnet-g.yaml --mask-max 192`" in card
    assert "`python benchmarks/held_out_by_range.py --recipe configs/cpu_recipe_gwcnet-g.yaml --train-pairs 1000 --mask-max 96`" in card
    assert "| this model | 192 | 3.00 |" in card and "| the candidate | 192 | 3.00 |" in card  # both sets, relabelled
    assert "| the candidate | 192 | 15.00 | 1.50 | 2.00 |" in card  # the speed table too
    assert "Started from the model shipped before." in card
    assert "it wins five of the six overall numbers" in card
    assert "`python benchmarks/middlebury_motorcycle.py --repeats 2 --untuned-sgbm`" in card and "--bf16" not in card
    assert "3 candidate models of this recipe's line (this one included) have been scored on it" in card
    # the sections come in the reading order: training, held-out sets, selection, Motorcycle, speed
    order = [card.index(t) for t in ("## How this model was made", "--mask-max 192", "--mask-max 96", "five of the six",
                                     "## Middlebury Motorcycle", "## Inference time")]
    assert order == sorted(order)


@pytest.mark.parametrize("extra, message", [(["--label", "no-equals-sign"], "--label takes MODEL=TEXT"),
                                            (["--motorcycle-candidates", "0"], "--motorcycle-candidates must be >= 1"),
                                            (["--held-out-json", "missing.json"], "no file")])
def test_ship_rejects_bad_options_with_one_error_line(ship, tmp_path, capsys, extra, message):
    run = _fake_run(tmp_path, None, 600.0)
    reports = _reports(tmp_path)
    dest = tmp_path / "pretrained"
    rc = ship.main([str(run), "--motorcycle-json", str(reports["motorcycle"]), "--dest", str(dest), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not dest.exists()  # nothing written before the options are checked


def test_the_motorcycle_header_quotes_only_options_that_differ_from_the_benchmarks_defaults(ship):
    defaults = ship.motorcycle_defaults()
    base = {"scale": defaults["scale"], "threads": defaults["threads"], "repeats": defaults["repeats"], "methods": {"ours": {}}}
    assert ship.motorcycle_options(base) == "python benchmarks/middlebury_motorcycle.py"
    changed = dict(base, scale=0.5, threads=defaults["threads"] + 1, repeats=3,
                   methods={"ours": {}, "ours-bf16": {}, "sgbm-untuned": {}})
    assert ship.motorcycle_options(changed) == (f"python benchmarks/middlebury_motorcycle.py --scale 0.5 --threads "
                                                f"{defaults['threads'] + 1} --repeats 3 --bf16 --untuned-sgbm")
    # a report made with the predictor's input_scale says so (older reports have no such key: the default)
    assert ship.motorcycle_options(dict(base, input_scale=1.5)) == "python benchmarks/middlebury_motorcycle.py --input-scale 1.5"
    assert ship.motorcycle_options(dict(base, input_scale="auto")) == "python benchmarks/middlebury_motorcycle.py --input-scale auto"


def test_held_out_section_quotes_a_larger_held_out_set(ship):
    bins = {k: {"pixels": 10, "epe": 1.0, "bad2": 5.0} for k in ("low", "mid", "high")}
    report = {"recipe": "configs/cpu_recipe-192_gwcnet-g.yaml", "train_pairs": None, "test_pairs": 64, "pairs": 64,
              "mask_max": 192.0, "high_from": 171.0,
              "rows": [{"model": "m", "max_disp": 192, "all": _metrics(3.0), "by_range": bins}]}
    text = ship.held_out_section(report)
    assert "held_out_by_range.py --recipe configs/cpu_recipe-192_gwcnet-g.yaml --test-pairs 64 --mask-max 192`: 64 held-out" in text


def test_the_shipped_copy_names_its_start_without_a_machine_path(ship, tmp_path, capsys):
    outside = tmp_path / "elsewhere" / "run7_step600"  # an exported checkpoint kept outside the repository
    outside.mkdir(parents=True)
    (outside / "eval_results.json").write_text(json.dumps({"train_seconds": 100.0}))
    run = _fake_run(tmp_path / "a", str(outside), 600.0)
    (run / "README.md").write_text(f"# a card\n\n| initialisation | {outside} |\n\n    init_from: {outside}\n")
    reports = _reports(tmp_path)
    dest = tmp_path / "repo" / "pretrained"
    args = [str(run), "--motorcycle-json", str(reports["motorcycle"]), "--dest", str(dest), "--name", "m"]
    assert ship.main(args) == 2
    err = capsys.readouterr().err
    assert "--init-label" in err and str(outside) in err and len(err.strip().splitlines()) == 1
    assert not dest.exists()  # nothing shipped
    assert ship.main(args + ["--init-label", "the seventh run, step 600"]) == 0
    shipped = dest / "m"
    assert json.loads((shipped / "training_config.json").read_text())["init_from"] == "the seventh run, step 600"
    card = (shipped / "README.md").read_text()
    assert str(outside) not in card and card.count("the seventh run, step 600") == 2
    assert json.loads((shipped / "eval_results.json").read_text())["accumulated_train_seconds"] == pytest.approx(700.0)
    motorcycle = json.loads(reports["motorcycle"].read_text())
    reports["motorcycle"].write_text(json.dumps(dict(motorcycle, model=str(run))))
    assert ship.main(args + ["--init-label", "the seventh run, step 600"]) == 0
    assert json.loads((shipped / "motorcycle.json").read_text())["model"] == "pretrained/m"  # not the run folder
    # a start under the folder above --dest (the repository) is written relative to it, without a label
    inside = tmp_path / "repo" / "pretrained" / "m"
    run_b = _fake_run(tmp_path / "b", str(inside), 50.0)
    assert ship.main([str(run_b), "--motorcycle-json", str(reports["motorcycle"]), "--dest", str(dest), "--name", "m"]) == 0
    assert json.loads((shipped / "training_config.json").read_text())["init_from"] == "pretrained/m"
    assert ship.portable_init("pretrained/sg-stereo-synthetic", dest) == "pretrained/sg-stereo-synthetic"
    assert ship.portable_init(None, dest) is None


def _trained(root: Path, name: str, seed: int, *, init_from: str | None = None, started: float | None = None,
             wall: float | None = None, step: int = 600, seconds: float = 0.0, accumulated: float | None = None,
             **config) -> Path:
    """A small saved model with the records a run's folder (or an exported step, or a shipped model) leaves: a log
    that starts at time ``started`` (a run and its exported steps share it) and ends after ``wall`` seconds."""
    import torch

    from sg_stereo import SGConfig, SGStereoModel

    torch.manual_seed(seed)
    model = SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=32, **config))
    model.save_pretrained(root / name)
    results = {"step": step, "train_seconds": seconds}
    if accumulated is not None:
        results["accumulated_train_seconds"] = accumulated
    (root / name / "eval_results.json").write_text(json.dumps(results))
    training = {"init_from": init_from, "seed": seed, "lr": 5e-5, "output_dir": str(root / name)}
    (root / name / "training_config.json").write_text(json.dumps(training))
    if started is not None:
        records = [{"time": started, "event": "start", "step": 0}, {"time": started + 1.0, "event": "loss", "step": 1}]
        if wall is not None:
            records.append({"time": started + wall, "event": "end", "wall_seconds": wall})
        (root / name / "logs").mkdir()
        (root / name / "logs" / "train_log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return root / name


def _averaged_setup(ship, tmp_path, capsys):
    """The model shipped before (2 h accumulated) and three fine-tunes of it kept outside the repository: two steps of
    one run (its step 300 exported: 600 s of its 1200 s) and a second run of 900 s, averaged 2:1:1:0."""
    average = load_module(REPO / "scripts" / "average_models.py", "average_models")
    dest = tmp_path / "repo" / "pretrained"
    shipped = _trained(dest, "m", 0, accumulated=7200.0, seconds=3600.0)
    scratch = tmp_path / "scratch"
    run_a = _trained(scratch, "run_a", 1, init_from="pretrained/m", started=1e9, wall=1300.0, seconds=1200.0,
                     final_capped_weight=1.0)
    # an exported step of run A (scripts/export_checkpoint.py): its own folder, the run's log up to that step
    step_a = _trained(scratch, "run_a_step300", 2, init_from="pretrained/m", started=1e9, step=300, seconds=600.0,
                      final_capped_weight=1.0)
    run_b = _trained(scratch, "run_b", 3, init_from="pretrained/m", started=2e9, wall=1000.0, seconds=900.0,
                     disparity_weight=0.1)
    avg = scratch / "avg"
    assert average.main([str(avg), str(shipped), str(step_a), str(run_a), str(run_b), "--weights", "2", "1", "1", "0"]) == 0
    # average.json names the shipped model as average_models.py was given it: relative to the repository
    record = json.loads((avg / "average.json").read_text())
    record["models"][0] = "pretrained/m"
    (avg / "average.json").write_text(json.dumps(record))
    reports = _reports(tmp_path)
    held_out = json.loads(reports["held_out"].read_text())
    held_out["rows"] = [dict(held_out["rows"][0], model=str(dest / "m"), all=_metrics(4.0)),
                        dict(held_out["rows"][0], model=str(avg), all=_metrics(3.5))]
    reports["held_out"].write_text(json.dumps(held_out))
    labels = ["--label", f"{step_a}=run A, step 300", "--label", f"{run_a}=run A, step 600", "--label", f"{run_b}=run B"]
    capsys.readouterr()  # the saves' progress bars
    return dest, avg, reports, labels, (run_a, step_a, run_b)


def test_shipping_an_average_names_its_models_and_counts_each_run_once(ship, tmp_path, capsys):
    dest, avg, reports, labels, (run_a, step_a, run_b) = _averaged_setup(ship, tmp_path, capsys)
    motorcycle = json.loads(reports["motorcycle"].read_text())
    reports["motorcycle"].write_text(json.dumps(dict(motorcycle, model=str(avg))))  # the benchmark scored the average
    args = [str(avg), "--motorcycle-json", str(reports["motorcycle"]), "--held-out-json", str(reports["held_out"]),
            "--dest", str(dest), "--name", "m", "--label", f"{dest / 'm'}=the model shipped before", "--label",
            f"{avg}=this model", "--motorcycle-candidates", "4", "--provenance", "Declared before scoring.",
            "--command", "python scripts/train.py --init-from pretrained/m --seed S"]
    assert ship.main(args) == 2  # the fine-tunes lie outside the repository and have no name yet
    err = capsys.readouterr().err
    assert "--label" in err and len(err.strip().splitlines()) == 1 and not (dest / "m" / "average.json").exists()
    assert ship.main(args + labels) == 0, capsys.readouterr().err
    shipped = dest / "m"
    assert sorted(p.name for p in shipped.iterdir()) == ["README.md", "average.json", "config.json", "eval_results.json",
                                                         "model.safetensors", "motorcycle.json"]
    assert filecmp_equal(shipped / "model.safetensors", avg / "model.safetensors")
    record = json.loads((shipped / "average.json").read_text())
    assert record["models"] == ["the model shipped before", "run A, step 300", "run A, step 600", "run B"]
    assert record["weights"] == pytest.approx([0.5, 0.25, 0.25, 0.0])
    results = json.loads((shipped / "eval_results.json").read_text())
    # 2 h before + run A once (1200 s: its step 300 is part of it) + run B (900 s, weight 0 but averaged all the same)
    assert results["accumulated_train_seconds"] == pytest.approx(7200.0 + 1200.0 + 900.0)
    assert results["train_seconds"] == pytest.approx(2100.0) and results["metrics"]["epe"] == pytest.approx(3.5)
    card = (shipped / "README.md").read_text()
    for path in (str(tmp_path), "scratch"):
        assert path not in card and path not in (shipped / "average.json").read_text()
    assert "Training accumulated: 2.58 h" in card and "0.58 h in the runs averaged here" in card
    assert "| the model shipped before | 0.500 | - | 2.00 h accumulated | - | - | 0 | off | none |" in card
    assert "| run A, step 300 | 0.250 | 300 | 10.0 | 2 | 5e-05 | 0 | 1 (cap 8 px) | none |" in card
    assert "| run B | 0.000 | 600 | 15.0 | 3 | 5e-05 | 0.1 | off | none |" in card
    assert "The 3 fine-tuned models come from 2 training runs: 35.0 min of optimiser steps, 38.3 min wall time" in card
    assert "Declared before scoring." in card and "4 candidate models" in card
    assert "trained with\n\n    python scripts/train.py --init-from pretrained/m --seed S\n" in card
    assert "| this model | 192 | 3.00 |" not in card and "| this model | 192 |" in card
    assert "| EPE (px) | 3.500 |" in card  # the Evaluation section: the first held-out set's row of this model
    assert "the weights are an average of trained models" in card and "No training run is recorded" not in card
    assert json.loads((shipped / "motorcycle.json").read_text())["model"] == "pretrained/m"  # the shipped copy, not the folder scored
    # the shipped folder is a model the package loads, and its card passes the repository's own check
    from sg_stereo import SGStereoModel

    SGStereoModel.from_pretrained(shipped)
    for fragment in ("scripts/average_models.py", "EPE", "Motorcycle", "SGBM", "wall"):
        assert fragment in card
    # shipping again from the same average.json would list the average as its own ingredient: refused
    assert ship.main(args + labels) == 2
    assert "its own ingredient" in capsys.readouterr().err
    # a run later fine-tuned from the shipped average starts from its total
    run = _fake_run(tmp_path / "later", str(shipped), 100.0)
    assert ship.accumulated_seconds(run) == (100.0, pytest.approx(9300.0 + 100.0))


def filecmp_equal(a: Path, b: Path) -> bool:
    return a.read_bytes() == b.read_bytes()


def test_an_average_whose_models_are_gone_or_unrecorded_is_refused(ship, tmp_path, capsys):
    dest, avg, reports, labels, (run_a, step_a, run_b) = _averaged_setup(ship, tmp_path, capsys)
    args = [str(avg), "--motorcycle-json", str(reports["motorcycle"]), "--dest", str(dest), "--name", "m", *labels]
    (run_b / "eval_results.json").unlink()
    assert ship.main(args) == 2
    err = capsys.readouterr().err
    assert f"{run_b} has no eval_results.json" in err and len(err.strip().splitlines()) == 1
    (avg / "average.json").write_text(json.dumps({"models": [str(run_a)], "weights": [0.5, 0.5]}))
    assert ship.main(args) == 2 and "names 1 models and 2 weights" in capsys.readouterr().err
    (avg / "model.safetensors").unlink()
    assert ship.main(args) == 2 and "not a scripts/average_models.py output" in capsys.readouterr().err
    assert (dest / "m" / "eval_results.json").is_file() and not (dest / "m" / "average.json").exists()  # nothing shipped


def test_an_average_card_quotes_a_training_command_only_when_given(ship, tmp_path, capsys):
    dest, avg, reports, labels, _ = _averaged_setup(ship, tmp_path, capsys)
    assert ship.main([str(avg), "--motorcycle-json", str(reports["motorcycle"]), "--dest", str(dest), "--name", "n",
                      *labels]) == 0, capsys.readouterr().err
    card = (dest / "n" / "README.md").read_text()
    assert "trained with" not in card and ship.RUN_COMMAND not in card
    assert "No evaluation results." in card  # no held-out set given: no metrics claimed


def test_an_average_of_a_run_that_has_not_ended_says_its_wall_time_is_not_recorded(ship, tmp_path, capsys):
    """Checkpoints exported from a run still going (run 19's form): no ``end`` record, so no wall time to sum."""
    dest, _, reports, labels, (run_a, step_a, run_b) = _averaged_setup(ship, tmp_path, capsys)
    average = load_module(REPO / "scripts" / "average_models.py", "average_models")
    avg = tmp_path / "scratch" / "avg_unfinished"
    assert average.main([str(avg), str(step_a), str(run_b)]) == 0
    capsys.readouterr()
    assert ship.main([str(avg), "--motorcycle-json", str(reports["motorcycle"]), "--dest", str(dest), "--name", "u",
                      *labels]) == 0, capsys.readouterr().err
    card = (dest / "u" / "README.md").read_text()
    assert "2 training runs: 25.0 min of optimiser steps (wall time not recorded" in card
    assert "min wall time in all" not in card


def test_a_further_motorcycle_report_of_the_same_model_adds_a_row_named_by_its_option(ship, tmp_path, capsys):
    dest, avg, reports, labels, _ = _averaged_setup(ship, tmp_path, capsys)
    main = json.loads(reports["motorcycle"].read_text())
    main["model"] = str(avg)
    reports["motorcycle"].write_text(json.dumps(main))
    scaled = tmp_path / "motorcycle_s15.json"
    row = dict(_metrics(1.25), time_s=20.0)
    scaled.write_text(json.dumps(dict(main, input_scale=1.5, methods=dict(main["methods"], ours=row))))
    base = [str(avg), "--motorcycle-json", str(reports["motorcycle"]), "--dest", str(dest), "--name", "s",
            "--motorcycle-candidates", "2", *labels]
    assert ship.main(base + ["--motorcycle-also-json", str(scaled)]) == 0, capsys.readouterr().err
    card = (dest / "s" / "README.md").read_text()
    lines = card.splitlines()
    i = lines.index("| this model (float32) | 1.50 | 30.00 | 20.00 | 12.00 | 10.00 | 10.00 |")
    assert lines[i + 1] == "| this model (float32), input_scale 1.5 | 1.25 | 30.00 | 20.00 | 12.00 | 10.00 | 20.00 |"
    assert "The rows with an option are the same model run with that predictor option" in card
    # another model's report, or one with the same options, is refused with one line
    other = tmp_path / "other.json"
    other.write_text(json.dumps(dict(main, model="elsewhere", input_scale=1.5)))
    same = tmp_path / "same.json"
    same.write_text(json.dumps(main))
    capsys.readouterr()
    assert ship.main(base + ["--motorcycle-also-json", str(other)]) == 2
    assert "not " + str(avg) in capsys.readouterr().err
    assert ship.main(base + ["--motorcycle-also-json", str(same)]) == 2
    assert "not another option" in capsys.readouterr().err


def test_hours_come_from_the_start_each_run_recorded_not_from_what_its_start_holds_now(ship, tmp_path, capsys):
    """Run 19's form: fine-tunes of pretrained/m, one of whose averages was shipped into pretrained/m itself. A later
    average of the same runs' checkpoints must count the start as it was when they began (their init_model records),
    not the folder's new total, which already holds those runs."""
    from sg_stereo.training import accounting

    dest, _, reports, labels, runs = _averaged_setup(ship, tmp_path, capsys)
    start = {"weights_sha256": accounting.weights_sha256(dest / "m"), "train_seconds": 7200.0}
    for run in runs:
        results = json.loads((run / "eval_results.json").read_text())
        (run / "eval_results.json").write_text(json.dumps(dict(results, init_model=start)))
    average = load_module(REPO / "scripts" / "average_models.py", "average_models")
    first, later = tmp_path / "scratch" / "first", tmp_path / "scratch" / "later"
    assert average.main([str(first), str(runs[0]), str(runs[2])]) == 0
    assert average.main([str(later), *map(str, runs)]) == 0
    capsys.readouterr()
    args = ["--motorcycle-json", str(reports["motorcycle"]), "--dest", str(dest), "--name", "m", *labels]
    assert ship.main([str(first), *args]) == 0, capsys.readouterr().err  # replaces pretrained/m
    shipped = json.loads((dest / "m" / "eval_results.json").read_text())["accumulated_train_seconds"]
    assert shipped == pytest.approx(7200.0 + 1200.0 + 900.0)  # run A once (its step 300 is part of it), run B
    assert accounting.weights_sha256(dest / "m") != start["weights_sha256"]
    assert ship.main([str(later), *args]) == 0, capsys.readouterr().err
    assert json.loads((dest / "m" / "eval_results.json").read_text())["accumulated_train_seconds"] == pytest.approx(shipped)
    # a run written before runs recorded their start follows init_from to the folder's new total
    legacy = _fake_run(tmp_path / "legacy", str(dest / "m"), 100.0)
    assert ship.accumulated_seconds(legacy) == (100.0, pytest.approx(shipped + 100.0))
    results = json.loads((legacy / "eval_results.json").read_text())
    (legacy / "eval_results.json").write_text(json.dumps(dict(results, init_model=start)))
    assert ship.accumulated_seconds(legacy) == (100.0, pytest.approx(7200.0 + 100.0))
