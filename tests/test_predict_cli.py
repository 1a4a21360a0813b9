"""scripts/predict.py as a command line: argument errors are one ``error:`` line with exit status 2, a folder
with broken pairs writes the good pairs and names the broken ones (status 1).

The argument errors run ``main(argv)`` in this process (what the script runs; stdout and stderr captured, an
escaping exception is a traceback and fails the test); the folder case runs the script itself in a
subprocess, as does ``tests/test_cli.py`` for every sub-command."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from helpers import run_main
from sg_stereo import SGConfig, SGStereoModel

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "predict.py"


def run_script(*args: str | Path) -> subprocess.CompletedProcess:
    """``python scripts/predict.py ARGS`` in a subprocess."""
    pythonpath = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)  # this checkout's sg_stereo
    env = dict(os.environ, PYTHONPATH=pythonpath, HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], check=False, capture_output=True, text=True,
                          env=env, timeout=300)


def run_predict(*args: str | Path) -> subprocess.CompletedProcess:
    """``main(ARGS)`` of scripts/predict.py in this process: its exit status, stdout and stderr."""
    from sg_stereo.commands.predict import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = run_main(main, argv)
    return subprocess.CompletedProcess([str(SCRIPT), *argv], code, out.getvalue(), err.getvalue())


def assert_one_error_line(proc: subprocess.CompletedProcess, *fragments: str) -> str:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ")
    for fragment in fragments:
        assert fragment in lines[0]
    return lines[0]


def write_rgb(path: Path, image: np.ndarray) -> Path:
    cv2.imwrite(str(path), image[:, :, ::-1])
    return path


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("pair")
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (21, 37, 3), dtype=np.uint8)
    return write_rgb(d / "l.png", left), write_rgb(d / "r.png", np.roll(left, -3, axis=1))


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    d = tmp_path_factory.mktemp("model")
    SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=16)).save_pretrained(d)
    return d


def test_missing_model_directory(images, tmp_path):
    proc = run_predict(*images, "--model", tmp_path / "missing_dir", "-o", tmp_path / "out")
    assert_one_error_line(proc, "missing_dir", "does not exist")
    assert not (tmp_path / "out").exists()


def test_model_directory_without_config(images, tmp_path):
    (tmp_path / "empty").mkdir()
    assert_one_error_line(run_predict(*images, "--model", tmp_path / "empty"), "no config.json")


@pytest.mark.parametrize(
    "extra, fragments",
    [
        (["--model", "{model}", "--focal", "700"], ["--focal and --baseline must be given together"]),
        (["--model", "{model}", "--focal", "-1", "--baseline", "0.5"], ["--focal must be a positive number"]),
        (["--model", "{model}", "--batch-size", "0"], ["--batch-size must be at least 1"]),
        (["--model", "{model}", "--batch-size", "two"], ["invalid int value"]),
        (["--model", "{model}", "--dtype", "int8"], ["--dtype", "invalid choice"]),
        (["--model", "{model}", "--colormap", "rainbow"], ["--colormap must be one of", "turbo"]),
        (["--model", "{model}", "--device", "nonsense"], ["--device nonsense"]),
        (["--model", "{model}", "--max-megapixels", "0"], ["--max-megapixels must be > 0"]),
        (["--model", "{model}", "--input-scale", "0"], ["--input-scale: input_scale must be a number between 0.25 and 4"]),
        (["--model", "{model}", "--input-scale", "big"], ["--input-scale: input_scale must be a number", "or 'auto'"]),
    ],
)
def test_argument_errors_are_one_line(images, model_dir, extra, fragments):
    extra = [str(model_dir) if a == "{model}" else a for a in extra]
    assert_one_error_line(run_predict(*images, *extra), *fragments)


def test_input_scale_reaches_the_predictor(images, model_dir, tmp_path):
    from sg_stereo import StereoPredictor
    from sg_stereo.data.formats import read_pfm

    out = tmp_path / "out"
    proc = run_predict(*images, "--model", model_dir, "--input-scale", "1.5", "-o", out)
    assert proc.returncode == 0, proc.stderr
    pfm = read_pfm(out / "l_disp.pfm")
    pfm = pfm[0] if isinstance(pfm, tuple) else pfm
    left, right = (cv2.imread(str(p))[:, :, ::-1].copy() for p in images)
    scaled = StereoPredictor(str(model_dir), input_scale=1.5).predict(left, right).disparity
    plain = StereoPredictor(str(model_dir)).predict(left, right).disparity
    np.testing.assert_allclose(pfm, scaled, atol=1e-4)
    assert np.abs(scaled - plain).max() > 1e-3  # the option changed the network's input

    proc = run_predict(*images, "--model", model_dir, "--input-scale", "auto", "-o", tmp_path / "auto")
    assert proc.returncode == 0, proc.stderr
    pfm = read_pfm(tmp_path / "auto" / "l_disp.pfm")
    pfm = pfm[0] if isinstance(pfm, tuple) else pfm
    np.testing.assert_allclose(pfm, StereoPredictor(str(model_dir), input_scale="auto").predict(left, right).disparity,
                               atol=1e-4)


def test_missing_and_mismatched_inputs(images, model_dir, tmp_path):
    assert_one_error_line(run_predict(tmp_path / "nope.png", images[1], "--model", model_dir), "nope.png", "does not exist")
    assert_one_error_line(run_predict(images[0], tmp_path, "--model", model_dir), "both be files or both be folders")
    assert_one_error_line(run_predict(*images, "--model", model_dir, "-o", images[0]), "--output", "not a folder")


def test_help_documents_the_exit_status():
    proc = run_predict("--help")
    assert proc.returncode == 0
    assert "Exit status" in proc.stdout and "2 an argument error" in proc.stdout


def test_folder_with_broken_pairs(model_dir, tmp_path):
    rng = np.random.default_rng(1)
    ld, rd, out = tmp_path / "L", tmp_path / "R", tmp_path / "out"
    ld.mkdir()
    rd.mkdir()
    for name in ("a.png", "b.png", "c.png", "d.png"):
        left = rng.integers(0, 256, (21, 37, 3), dtype=np.uint8)
        write_rgb(ld / name, left)
        write_rgb(rd / name, np.roll(left, -2, axis=1))
    (ld / "b.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")  # unreadable left image
    write_rgb(rd / "d.png", np.zeros((21, 40, 3), np.uint8))  # right partner of another size
    proc = run_script(ld, rd, "--model", model_dir, "-o", out, "--batch-size", "2", "--device", "cpu")
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    written = sorted(p.name for p in out.iterdir())
    assert written == ["a_disp.pfm", "a_disp.png", "a_disp_color.png", "c_disp.pfm", "c_disp.png", "c_disp_color.png"]
    summary = proc.stderr[proc.stderr.index("error: 2 of 4 pairs could not be predicted"):]
    assert str(ld / "b.png") in summary and "could not decode" in summary
    assert str(rd / "d.png") in summary and "differ in size" in summary
    assert "a.png" not in summary and "c.png" not in summary
    assert "wrote predictions of 2 pairs" in proc.stdout
