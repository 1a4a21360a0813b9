"""Every backbone is the official network: float64 outputs equal the official float64 outputs.

The official implementations were run in float64 on fixed inputs with deterministic weights
(``tests/reference/README.md``). float64 rounding is ~1e-16 relative, so even these random-weight,
numerically chaotic networks (a 1e-7 relative input change moves MSNet's output by ~1e-2 px) reproduce
the official outputs to ~1e-10 px on any CPU and thread count (the eval check shows it at one and two threads); the tolerances below sit four orders of
magnitude above what is measured and far below what any change of the architecture or of one weight
does (``test_one_weight_change_is_detected``). float32 is checked loosely against the same numbers.
"""

from __future__ import annotations

import importlib.util
import json

import pytest
import torch
from safetensors.torch import load_file

from helpers import (
    REFERENCE_DIR,
    REFERENCE_NAMES,
    SHARED_REFERENCE_DIR,
    max_abs_diff,
    reference_fixture64,
    reference_keys,
    reference_state_dict,
    select_rows,
    torch_threads,
)
from sg_stereo import SGStereoModel
from sg_stereo.convert import from_official

#: float64 tolerances: measured maxima are 1.4e-10 px (MSNet3D train head 3) and 3.4e-11 on logits.
DISP_TOL64 = 1e-6  # px
LOGIT_TOL64 = 1e-7
IGEV_ITERS = 4  # the fixtures' train_iters / valid_iters

#: float32 against the float64 outputs: a smoke check of the float32 path that no CPU's rounding can fail.
#: Measured maxima: PSMNet 4.9e-4, GwcNet-g 3.9e-4, IGEV 5.5e-4, MSNet2D 2.2e-2, MSNet3D 4.5e-2 px (the
#: MSNet nets amplify float32 rounding most); a wrong network is off by pixels.
DISP_TOL32 = {"psmnet": 5e-3, "gwcnet-g": 5e-3, "igev": 5e-3, "msnet2d": 0.2, "msnet3d": 0.3}

CLASSIFIER = {"psmnet": "classif3", "gwcnet-g": "classif3", "msnet2d": "classif3", "msnet3d": "classif3", "igev": "classifier"}


#: Float64 results do not depend on the thread count (rounding ~1e-16 relative, where reduction order is all
#: that threads change): the eval check runs at one and two threads for the three backbones whose float64
#: forward is cheap, to show it; everything else runs at two threads only. PSMNet (256x512 float64 3D volumes,
#: ~40 s a pass on 2 cores) and MSNet3D (~8 s) are the two expensive ones.
THREAD_COUNTS_SHOWN = ("gwcnet-g", "msnet2d", "igev")


def backbone_params(*threads: int):
    """Every backbone (x each thread count where it is cheap, see ``THREAD_COUNTS_SHOWN``), PSMNet marked
    slow."""
    if not threads:
        combos = [(name,) for name in REFERENCE_NAMES]
    else:
        combos = [(name, n) for name in REFERENCE_NAMES for n in (threads if name in THREAD_COUNTS_SHOWN else threads[-1:])]
    return [pytest.param(*c, marks=pytest.mark.slow) if c[0] == "psmnet" else pytest.param(*c) for c in combos]


def official_model(name: str, dtype: torch.dtype = torch.float64, **config) -> SGStereoModel:
    """The official-configured network with the reference weights, in ``dtype``."""
    if name == "igev":
        config = {"train_iters": IGEV_ITERS, "valid_iters": IGEV_ITERS, **config}
    return from_official(name, reference_state_dict(name), **config).to(dtype)


def run(model: SGStereoModel, fixture: dict, name: str):
    """Forward under no grad; returns the output and the final classifier's raw output."""
    captured = {}
    module = model.backbone.get_submodule(CLASSIFIER[name])
    hook = module.register_forward_hook(lambda _m, _i, out: captured.__setitem__("logits", out.detach()))
    try:
        with torch.no_grad():
            out = model(fixture["left"].to(model.dtype), fixture["right"].to(model.dtype))
    finally:
        hook.remove()
    return out, captured["logits"]


def head_diffs(heads, fixture: dict, prefix: str) -> list[float]:
    return [max_abs_diff(select_rows(d, fixture, f"{prefix}_out_{k}"), fixture[f"{prefix}_out_{k}"]) for k, d in enumerate(heads)]


def logit_diff(logits: torch.Tensor, fixture: dict, key: str) -> float:
    return max_abs_diff(select_rows(logits, fixture, key), fixture[key])


@pytest.fixture(scope="module")
def fixtures():
    cache: dict = {}

    def get(name: str) -> dict:
        if name not in cache:
            cache[name] = reference_fixture64(name)
        return cache[name]

    return get


# ------------------------------------------------------------------------------ float64: exact


@pytest.mark.parametrize("name, threads", backbone_params(1, 2))
def test_float64_eval_matches_official(name, threads, fixtures):
    fixture = fixtures(name)
    model = official_model(name).eval()
    with torch_threads(threads):
        out, logits = run(model, fixture, name)
    assert len(out.head_disparities) == 1
    disparity_diff = max_abs_diff(out.disparity, fixture["eval_out_0"])
    assert disparity_diff < DISP_TOL64, f"{name}: eval disparity off by {disparity_diff:.3g} px"
    key = f"eval_logits_{CLASSIFIER[name]}"
    assert logit_diff(logits, fixture, key) < LOGIT_TOL64, key


@pytest.mark.parametrize("name, threads", backbone_params(2))
def test_float64_train_heads_match_official(name, threads, fixtures):
    """Train mode (BatchNorm on batch statistics): every head, in the official order."""
    fixture = fixtures(name)
    model = official_model(name, **({"igev_freeze_bn": False} if name == "igev" else {})).train()
    with torch_threads(threads):
        out, logits = run(model, fixture, name)
    expected_heads = sum(1 for k in fixture if k.startswith("train_out_") and not k.endswith(".rows"))
    assert len(out.head_disparities) == expected_heads
    diffs = head_diffs(out.head_disparities, fixture, "train")
    assert max(diffs) < DISP_TOL64, f"{name}: train heads off by {diffs} px"
    key = f"train_logits_{CLASSIFIER[name]}"
    assert logit_diff(logits, fixture, key) < LOGIT_TOL64, key


@pytest.mark.parametrize("threads", [2])
def test_float64_igev_frozen_bn_training_matches_official(threads, fixtures):
    """IGEV's own recipe: BatchNorm2d frozen, BatchNorm3d on batch statistics.

    The official run that made ``trainfrozenbn_out_*`` came right after the plain train-mode run, whose
    BatchNorm layers had updated their running statistics once (momentum 0.1): the frozen BatchNorm2d
    layers use those. The test replays the same sequence.
    """
    fixture = fixtures("igev")
    model = official_model("igev", igev_freeze_bn=False).train()
    with torch_threads(threads):
        run(model, fixture, "igev")  # updates every running statistic once, as the official sequence did
        model.config.igev_freeze_bn = True
        model.train()
        out, _ = run(model, fixture, "igev")
    diffs = head_diffs(out.head_disparities, fixture, "trainfrozenbn")
    assert len(diffs) == 1 + IGEV_ITERS
    assert max(diffs) < DISP_TOL64, diffs


@pytest.mark.parametrize("name", backbone_params())
def test_float64_optimized_inference_matches_official(name, fixtures):
    """The optimised inference path (BatchNorm folded, channels-last, banded regression) is the same network."""
    from sg_stereo.optimization import optimize_for_inference

    fixture = fixtures(name)
    model = optimize_for_inference(official_model(name))
    with torch.no_grad():
        disparity, uncertainty = model.disparity_and_uncertainty(fixture["left"], fixture["right"])
    assert torch.isfinite(uncertainty).all()
    diff = max_abs_diff(disparity, fixture["eval_out_0"])
    assert diff < DISP_TOL64, f"{name}: optimised eval disparity off by {diff:.3g} px"
    with pytest.raises(RuntimeError, match="optimised for inference"):
        model.train()


@pytest.mark.parametrize("name", backbone_params())
def test_one_weight_change_is_detected(name, fixtures):
    """The float64 check is sharp: 1e-4 added to one BatchNorm bias channel fails it."""
    fixture = fixtures(name)
    model = official_model(name).eval()
    bn_name, bn = next((n, m) for n, m in model.backbone.named_modules() if isinstance(m, torch.nn.BatchNorm2d))
    with torch.no_grad():
        bn.bias[0] += 1e-4
    out, _ = run(model, fixture, name)
    diff = max_abs_diff(out.disparity, fixture["eval_out_0"])
    assert diff > 100 * DISP_TOL64, f"{name}: changing {bn_name}.bias[0] moved the output by only {diff:.3g} px"


# ------------------------------------------------------------------------------ float32: loose


@pytest.mark.parametrize("name", backbone_params())
def test_float32_is_close_to_the_float64_official_output(name, fixtures):
    fixture = fixtures(name)
    model = official_model(name, dtype=torch.float32).eval()
    out, _ = run(model, fixture, name)
    assert out.disparity.dtype == torch.float32
    diff = max_abs_diff(out.disparity, fixture["eval_out_0"])
    assert diff < DISP_TOL32[name], f"{name}: float32 output {diff:.3g} px from the float64 official output"


# ------------------------------------------------------------------------------ the data itself


def test_reference_folder_is_complete():
    for stem in REFERENCE_NAMES.values():
        for suffix in (".keys.json", ".bnstats.safetensors", ".fixture64.safetensors"):
            assert (REFERENCE_DIR / f"{stem}{suffix}").is_file(), f"tests/reference/{stem}{suffix} is missing"


@pytest.mark.skipif(not (SHARED_REFERENCE_DIR / "weights.py").is_file(),
                    reason="the original reference folder (../shared/reference) is not beside this checkout")
@pytest.mark.parametrize("name", list(REFERENCE_NAMES))
def test_copies_and_recipe_equal_the_original_reference(name):
    """``tests/reference`` is a faithful copy and ``helpers.reference_tensor`` draws the original weights."""
    stem = REFERENCE_NAMES[name]
    spec = importlib.util.spec_from_file_location("shared_reference_weights", SHARED_REFERENCE_DIR / "weights.py")
    original = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(original)
    theirs = original.reference_state_dict(str(SHARED_REFERENCE_DIR / f"{stem}.keys.json"),
                                           str(SHARED_REFERENCE_DIR / f"{stem}.bnstats.safetensors"))
    ours = reference_state_dict(name)
    assert list(ours) == list(theirs)
    different = [k for k in theirs if ours[k].dtype != theirs[k].dtype or not torch.equal(ours[k], theirs[k])]
    assert not different, f"{len(different)} tensors differ, e.g. {different[:3]}"
    with open(SHARED_REFERENCE_DIR / f"{stem}.keys.json") as f:
        assert reference_keys(name) == json.load(f)
    full = load_file(str(SHARED_REFERENCE_DIR / f"{stem}.fixture64.safetensors"))
    kept = reference_fixture64(name)
    for key in ("left", "right"):
        assert torch.equal(kept[key], full[key]), f"re-drawn {key} input differs from the original"
    for key, value in kept.items():
        if key in ("left", "right") or key.endswith(".rows"):
            continue
        rows = kept.get(f"{key}.rows")
        expected = full[key] if rows is None else full[key].index_select(-2, rows)
        assert torch.equal(value, expected), key
