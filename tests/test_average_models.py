"""scripts/average_models.py: the weighted mean of models' weights, and its refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from sg_stereo import SGConfig, SGStereoModel

from helpers import load_module

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def average():
    return load_module(REPO / "scripts" / "average_models.py", "average_models")


def _model(root: Path, name: str, seed: int, **overrides) -> Path:
    torch.manual_seed(seed)
    values = dict(backbone="gwcnet-g", max_disp=32)
    values.update(overrides)
    model = SGStereoModel(SGConfig(**values))
    with torch.no_grad():  # BatchNorm buffers that differ between the models, as after training
        for name_, buf in model.named_buffers():
            if name_.endswith("running_var"):
                buf.uniform_(0.5, 2.0)
            elif name_.endswith("num_batches_tracked"):
                buf.fill_(seed)
    model.save_pretrained(root / name)
    return root / name


def test_the_weighted_mean_of_every_weight_loads_and_runs(tmp_path, average):
    a, b = _model(tmp_path, "a", 1), _model(tmp_path, "b", 2)
    assert average.main([str(tmp_path / "avg"), str(a), str(b), "--weights", "3", "1"]) == 0
    sa, sb = SGStereoModel.from_pretrained(a).state_dict(), SGStereoModel.from_pretrained(b).state_dict()
    out = SGStereoModel.from_pretrained(tmp_path / "avg")
    for key, value in out.state_dict().items():
        if value.is_floating_point():
            assert torch.allclose(value, 0.75 * sa[key] + 0.25 * sb[key], atol=1e-6), key
        else:
            assert torch.equal(value, sa[key]), key  # integer buffers: the first model's
    key = next(k for k, v in sa.items() if v.is_floating_point() and v.numel() > 1)
    assert not torch.equal(sa[key], sb[key])  # two different models: the mean is not vacuous
    record = json.loads((tmp_path / "avg" / "average.json").read_text())
    assert record["weights"] == [0.75, 0.25] and record["left_out"] == []
    with torch.no_grad():
        assert torch.isfinite(out.eval()(torch.randn(1, 3, 32, 64), torch.randn(1, 3, 32, 64)).disparity).all()


def test_a_refinement_of_another_model_is_left_out_and_named(tmp_path, average, capsys):
    plain, refined = _model(tmp_path, "plain", 1), _model(tmp_path, "refined", 2, refinement="guided")
    assert average.main([str(tmp_path / "avg"), str(plain), str(refined)]) == 0
    assert "prefixes ['refinement']" in capsys.readouterr().out
    assert json.loads((tmp_path / "avg" / "average.json").read_text())["left_out"] == ["refinement"]
    SGStereoModel.from_pretrained(tmp_path / "avg")  # strict: exactly the plain network's keys


@pytest.mark.parametrize("case, words", [
    ("range", "max_disp 48, the first model's is 32"),
    ("weights", "--weights has 1 values for 2 models"),
    ("negative", "weights must be >= 0"),
    ("missing", "has no model.safetensors"),
    ("corrupt", "does not read as safetensors"),
    ("refinement first", "model 2 has no weight 'refinement."),
    ("not empty", "is not empty"),
])
def test_bad_input_is_refused_by_name(tmp_path, average, capsys, case, words):
    a = _model(tmp_path, "a", 1)
    b = {"range": lambda: _model(tmp_path, "b", 2, max_disp=48)}.get(case, lambda: _model(tmp_path, "b", 2))()
    args = [str(tmp_path / "avg"), str(a), str(b)]
    if case == "weights":
        args += ["--weights", "1"]
    if case == "negative":
        args += ["--weights", "1", "-1"]
    if case == "missing":
        (b / "model.safetensors").unlink()
    if case == "corrupt":
        (b / "model.safetensors").write_bytes(b"not a safetensors file")
    if case == "refinement first":
        args = [str(tmp_path / "avg"), str(_model(tmp_path, "r", 3, refinement="guided")), str(a)]
    if case == "not empty":
        (tmp_path / "avg").mkdir()
        (tmp_path / "avg" / "x").write_text("x")
    assert average.main(args) == 2
    assert words in capsys.readouterr().err
