"""benchmarks/default_model_speed.py: the MODEL@S spec (a model run with StereoPredictor(input_scale=S))."""

from __future__ import annotations

from pathlib import Path

import pytest

from helpers import load_module

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    return load_module(REPO / "benchmarks" / "default_model_speed.py", "default_model_speed")


def test_specs_split_into_model_and_input_scale(bench):
    assert bench.split_spec("reference") == ("reference", 1.0)
    assert bench.split_spec("pretrained/sg-stereo-synthetic@1.5") == ("pretrained/sg-stereo-synthetic", 1.5)
    assert bench.split_spec("pretrained/sg-stereo-synthetic@auto") == ("pretrained/sg-stereo-synthetic", "auto")
    assert bench.split_spec("models/run@v2") == ("models/run@v2", 1.0)  # a folder name with '@' stays whole
    assert bench.split_spec("models/run@1_5") == ("models/run@1_5", 1.0)  # not a plain decimal: part of the name


def test_workers_get_absolute_model_folders(bench, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "m").mkdir()
    assert bench.worker_spec("reference") == "reference"
    assert bench.worker_spec("m") == str(tmp_path / "m")
    assert bench.worker_spec("m@1.5") == str(tmp_path / "m") + "@1.5"
    assert bench.worker_spec("m@auto") == str(tmp_path / "m") + "@auto"


@pytest.mark.parametrize("spec, message", [("reference@9", "input scale"), ("no/such/model@1.5", "neither")])
def test_bad_specs_are_refused(bench, spec, message, capsys):
    with pytest.raises(SystemExit) as e:
        bench.main(["--models", spec])
    assert e.value.code == 2 and message in capsys.readouterr().err
