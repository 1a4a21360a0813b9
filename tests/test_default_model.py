"""The shipped default model (``pretrained/``): found without a model argument, small, and actually trained.

``predict(left, right)``, ``StereoPredictor()``, ``pipeline("stereo-matching")`` and ``sg-stereo predict``
without a model all use :func:`sg_stereo.pretrained.default_model_path`; when the model is missing (a wheel)
each says how to get it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import sg_stereo
from sg_stereo import SGStereoModel, StereoPredictor, predict
from sg_stereo import pretrained

from helpers import torch_threads

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "pretrained" / pretrained.DEFAULT_MODEL_NAME


@pytest.fixture(scope="module")
def held_out_pair():
    """A held-out pair of the newest synthetic generator (a seed the training sets never use)."""
    from sg_stereo.data.synthetic import render_pair

    return render_pair(96, 192, max_disp=64, seed=[987654, 2, 0])


def test_the_repository_ships_the_default_model():
    assert pretrained.shipped_model_dir() == SHIPPED
    assert (SHIPPED / "config.json").is_file()
    weights = SHIPPED / "model.safetensors"
    assert weights.is_file()
    assert not list(SHIPPED.glob("*.bin")) and not list(SHIPPED.glob("*.pt*"))  # safetensors only
    total = sum(p.stat().st_size for p in SHIPPED.rglob("*") if p.is_file())
    assert total <= 30 * 2**20, f"pretrained/ holds {total / 2**20:.1f} MB (limit 30 MB)"
    card = (SHIPPED / "README.md").read_text()
    for fragment in ("scripts/train.py", "EPE", "Motorcycle", "SGBM", "wall"):
        assert fragment in card, f"the model card does not mention {fragment!r}"
    assert pretrained.default_model_path() == str(SHIPPED)
    config = sg_stereo.SGConfig.from_pretrained(SHIPPED)
    assert config.max_disp >= 192, f"the shipped model's range is {config.max_disp} px; real pairs need >= 192"


def test_predict_without_a_model_uses_the_shipped_one(held_out_pair):
    left, right = held_out_pair.left, held_out_pair.right
    with torch_threads(2):  # the same thread count for both: one computation, repeated
        default = predict(left, right)
        explicit = StereoPredictor(SGStereoModel.from_pretrained(SHIPPED)).predict(left, right)
    np.testing.assert_array_equal(default.disparity, explicit.disparity)
    assert StereoPredictor().config.to_dict() == SGStereoModel.from_pretrained(SHIPPED).config.to_dict()


def test_pipeline_without_a_model_uses_the_shipped_one(held_out_pair):
    from transformers import pipeline

    pipe = pipeline("stereo-matching")
    out = pipe(held_out_pair.left, held_out_pair.right)
    np.testing.assert_allclose(out["disparity"], predict(held_out_pair.left, held_out_pair.right).disparity,
                               atol=1e-4)


def test_the_shipped_model_matches_far_better_than_a_constant(held_out_pair):
    """A trained model, not a prior: on a held-out synthetic pair its EPE is well below the best constant's."""
    gt = held_out_pair.disparity
    pred = predict(held_out_pair.left, held_out_pair.right).disparity
    valid = np.isfinite(gt) & (gt > 0)
    ours = float(np.abs(pred - gt)[valid].mean())
    constant = float(np.abs(np.median(gt[valid]) - gt[valid]).mean())  # the best constant in L1
    assert ours < 0.6 * constant, f"shipped model EPE {ours:.2f} px, best constant {constant:.2f} px"


def _without_shipped(monkeypatch, tmp_path):
    monkeypatch.delenv(pretrained.DEFAULT_MODEL_ENV, raising=False)
    monkeypatch.setattr(pretrained, "shipped_model_dir", lambda: tmp_path / "no-model")


def test_a_missing_default_model_says_how_to_get_it(monkeypatch, tmp_path, held_out_pair):
    _without_shipped(monkeypatch, tmp_path)
    expected = r"shipped default model is not installed.*pretrained/.*SG_STEREO_DEFAULT_MODEL"
    with pytest.raises(FileNotFoundError, match=expected):
        predict(held_out_pair.left, held_out_pair.right)
    with pytest.raises(FileNotFoundError, match=expected):
        StereoPredictor()
    from transformers import pipeline

    with pytest.raises(FileNotFoundError, match=expected):
        pipeline("stereo-matching")


def test_the_environment_variable_overrides_the_default(monkeypatch, tmp_path):
    torch.manual_seed(0)
    model = SGStereoModel(sg_stereo.SGConfig(backbone="gwcnet-g", max_disp=16))
    model.save_pretrained(tmp_path / "mine")
    monkeypatch.setenv(pretrained.DEFAULT_MODEL_ENV, str(tmp_path / "mine"))
    assert pretrained.default_model_path() == str(tmp_path / "mine")
    assert StereoPredictor().config.max_disp == 16
    monkeypatch.setenv(pretrained.DEFAULT_MODEL_ENV, str(tmp_path / "nothing-here"))
    with pytest.raises(FileNotFoundError, match="SG_STEREO_DEFAULT_MODEL=.*not a save_pretrained directory"):
        pretrained.default_model_path()


def test_the_command_line_without_model(tmp_path, held_out_pair, monkeypatch, capsys):
    """``sg-stereo predict L R`` as a real process finds the shipped model; with the model missing (the
    variable pointing nowhere), the same dispatcher in this process says how to get it in one line."""
    from helpers import run_main
    from sg_stereo.cli import main as cli_main
    from sg_stereo.data.formats import write_image

    write_image(tmp_path / "l.png", held_out_pair.left)
    write_image(tmp_path / "r.png", held_out_pair.right)
    env_free = {k: v for k, v in __import__("os").environ.items() if k != pretrained.DEFAULT_MODEL_ENV}
    proc = subprocess.run([sys.executable, "-m", "sg_stereo.cli", "predict", str(tmp_path / "l.png"),
                           str(tmp_path / "r.png"), "-o", str(tmp_path / "out")],
                          capture_output=True, text=True, env=env_free, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out" / "l_disp.pfm").is_file()
    monkeypatch.setenv(pretrained.DEFAULT_MODEL_ENV, str(tmp_path / "absent"))
    assert run_main(cli_main, ["predict", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "-o", str(tmp_path / "out2")]) == 2
    stderr = capsys.readouterr().err
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "SG_STEREO_DEFAULT_MODEL" in lines[0], stderr
    assert not (tmp_path / "out2").exists() or not any((tmp_path / "out2").iterdir())
