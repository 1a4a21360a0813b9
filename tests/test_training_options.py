"""Training options of the CPU recipe: head_init_scale, a warm-up loss, channels-last training, and the
constant-prediction reference written beside the held-out metrics."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sg_stereo import SGConfig, SGStereoModel
from sg_stereo.evaluation import constant_prediction, median_disparity
from sg_stereo.training import train
from sg_stereo.training.models import logit_layers, scale_logit_layers
from sg_stereo.training.schedules import sigma_at

from helpers import tiny_training_config, write_small_synthetic_set

pytestmark = pytest.mark.usefixtures("single_thread")  # small runs: one thread, restored after the module


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    return write_small_synthetic_set(tmp_path_factory.mktemp("synthetic") / "small")


tiny = tiny_training_config


def step_losses(output_dir: Path) -> dict[int, float]:
    records = [json.loads(line) for line in (output_dir / "logs" / "train_log.jsonl").read_text().splitlines()]
    return {r["step"]: r["loss"] for r in records if "loss" in r}


@pytest.mark.parametrize("backbone, expected", [
    ("gwcnet-g", ["backbone.classif0.2", "backbone.classif1.2", "backbone.classif2.2", "backbone.classif3.2"]),
    ("psmnet", ["backbone.classif1.2", "backbone.classif2.2", "backbone.classif3.2"]),
    ("msnet3d", ["backbone.classif0.2", "backbone.classif1.2", "backbone.classif2.2", "backbone.classif3.2"]),
    ("msnet2d", ["backbone.classif0.2", "backbone.classif1.2", "backbone.classif2.2", "backbone.classif3.2"]),
    ("igev", ["backbone.classifier"]),
])
def test_logit_layers_are_the_classifiers_last_convolutions(backbone, expected):
    model = SGStereoModel(SGConfig(backbone=backbone, max_disp=32))
    layers = logit_layers(model)
    assert list(layers) == expected
    # each one outputs the logits: one channel over a depth axis (3D) or one channel per bin (MSNet2D)
    bins = model.config.num_bins
    assert all(m.out_channels == (bins if isinstance(m, torch.nn.Conv2d) else 1) for m in layers.values())


def test_head_rescale_zeroes_a_classifier_bias():
    """Every built-in classifier convolution has no bias; a network whose classifier has one gets it zeroed."""
    net = torch.nn.Module()
    net.classif0 = torch.nn.Sequential(torch.nn.Conv3d(4, 4, 3), torch.nn.ReLU(), torch.nn.Conv3d(4, 1, 3, bias=True))
    torch.nn.init.constant_(net.classif0[2].bias, 0.3)
    weight = net.classif0[2].weight.detach().clone()
    with torch.no_grad():
        assert scale_logit_layers(net, 0.1) == ["classif0.2"]  # the last convolution of the classifier
    assert torch.equal(net.classif0[2].bias, torch.zeros(1))
    torch.testing.assert_close(net.classif0[2].weight, weight * 0.1)


def test_head_init_scale_widens_the_initial_distributions():
    torch.manual_seed(0)
    x = torch.rand(2, 3, 32, 64) * 2 - 1
    entropies = {}
    for scale in (1.0, 0.1):
        torch.manual_seed(1)
        model = SGStereoModel(SGConfig(backbone="gwcnet-g", max_disp=32)).train()
        before = {n: m.weight.detach().clone() for n, m in logit_layers(model).items()}
        scale_logit_layers(model, scale)
        for name, layer in logit_layers(model).items():
            torch.testing.assert_close(layer.weight, before[name] * scale)
            assert layer.bias is None or not layer.bias.any()
        with torch.no_grad():
            p = model(x, x.roll(-3, 3)).probability
        entropies[scale] = float(-(p * p.clamp_min(1e-12).log()).sum(1).mean())
    uniform = float(np.log(SGConfig(backbone="gwcnet-g", max_disp=32).num_bins))
    assert entropies[0.1] > 0.8 * uniform  # nearly uniform at the start
    assert entropies[1.0] < entropies[0.1] - 0.3  # the official initialisation is peaked


def test_validation_of_the_new_options(tmp_path, small_set):
    for bad, match in ((dict(warmup_loss="nope", warmup_loss_steps=1), "warmup_loss must be one of"),
                       (dict(warmup_loss_steps=3), "warmup_loss_steps is set but warmup_loss is not"),
                       (dict(head_init_scale=-1.0), "head_init_scale must be a finite number"),
                       (dict(synthetic_textures="photos"), "synthetic_textures must be one of")):
        with pytest.raises(ValueError, match=match):
            tiny(tmp_path, small_set, **bad).validate()


def test_warmup_loss_trains_the_first_steps_with_it_and_saves_the_model_loss(tmp_path, small_set):
    warm = train(tiny(tmp_path / "warm", small_set, loss="sg", warmup_loss="smooth_l1", warmup_loss_steps=1,
                      max_steps=2, eval_split="none"))
    plain = train(tiny(tmp_path / "plain", small_set, loss="smooth_l1", max_steps=1, eval_split="none"))
    sg = train(tiny(tmp_path / "sg", small_set, loss="sg", max_steps=1, eval_split="none"))
    first = step_losses(tmp_path / "warm")[1]
    assert first == pytest.approx(step_losses(tmp_path / "plain")[1], rel=1e-6)  # step 1: the smooth-L1 loss
    assert first != pytest.approx(step_losses(tmp_path / "sg")[1], rel=1e-3)
    assert warm["step"] == 2 and plain["step"] == 1 and sg["step"] == 1
    saved = json.loads((tmp_path / "warm" / "config.json").read_text())
    assert saved["loss"] == "sg"  # the model keeps its own loss


def test_sigma_schedule_decays_geometrically_to_sigma():
    assert sigma_at(0, 0.5, 4.0, 10) == pytest.approx(4.0)
    assert sigma_at(5, 0.5, 4.0, 10) == pytest.approx(4.0 * (0.5 / 4.0) ** 0.5)
    assert sigma_at(10, 0.5, 4.0, 10) == sigma_at(99, 0.5, 4.0, 10) == 0.5
    assert sigma_at(3, 0.5, None, 0) == 0.5


def test_sigma_schedule_trains_wide_first_and_saves_the_model_sigma(tmp_path, small_set):
    sched = train(tiny(tmp_path / "sched", small_set, loss="sg", sigma_start=4.0, sigma_schedule_steps=2, max_steps=2,
                       eval_split="none"))
    wide = train(tiny(tmp_path / "wide", small_set, loss="sg", sigma=4.0, max_steps=1, eval_split="none"))
    narrow = train(tiny(tmp_path / "narrow", small_set, loss="sg", max_steps=1, eval_split="none"))
    first = step_losses(tmp_path / "sched")[1]
    assert first == pytest.approx(step_losses(tmp_path / "wide")[1], rel=1e-6)  # step 1: sigma_start
    assert first != pytest.approx(step_losses(tmp_path / "narrow")[1], rel=1e-3)
    assert sched["step"] == 2 and wide["step"] == 1 and narrow["step"] == 1
    saved = json.loads((tmp_path / "sched" / "config.json").read_text())
    assert saved["sigma"] == 0.5  # the model keeps the paper's sigma
    for bad in (dict(sigma_start=4.0), dict(sigma_schedule_steps=2), dict(sigma_start=0.0, sigma_schedule_steps=2)):
        with pytest.raises(ValueError, match="sigma_start"):
            tiny(tmp_path, small_set, **bad).validate()


def test_a_model_saved_mid_schedule_keeps_the_final_loss_and_sigma(tmp_path, small_set, monkeypatch):
    """A warm-up loss and a sigma schedule still running at a mid-run evaluation: the model directory written
    there has the run's own loss and sigma in config.json and in the card, and the step losses are still
    those of the schedule (the loss fields reach the forward as arguments, never through the config)."""
    from sg_stereo.training.loop import step_loss_settings
    from sg_stereo.training.run import Run

    saved = []
    real_write = Run.write_model

    def spy(self, metrics, extra=None):  # what each write leaves on disk, and the live config at that moment
        card = real_write(self, metrics, extra)
        config = json.loads((Path(self.cfg.output_dir) / "config.json").read_text())
        saved.append((self.state.step, config["loss"], config["sigma"], self.unwrapped.config.loss,
                      self.unwrapped.config.sigma, (Path(self.cfg.output_dir) / "README.md").read_text()))
        return card

    monkeypatch.setattr(Run, "write_model", spy)
    cfg = tiny(tmp_path / "mid", small_set, loss="sg", warmup_loss="smooth_l1", warmup_loss_steps=3, sigma_start=4.0,
               sigma_schedule_steps=4, max_steps=4, eval_every="1", eval_max_pairs=1)
    assert step_loss_settings(cfg, 0) == {"loss": "smooth_l1", "sigma": 4.0}
    import copy
    import pickle

    from sg_stereo.sampling_gaussian import LossSettings

    view = LossSettings(SGConfig(backbone="gwcnet-g"), **step_loss_settings(cfg, 0))
    for twin in (copy.copy(view), copy.deepcopy(view), pickle.loads(pickle.dumps(view))):
        assert (twin.loss, twin.sigma, twin.d_ext) == ("smooth_l1", 4.0, 16)
    with pytest.raises(ValueError, match="not loss fields"):
        LossSettings(SGConfig(), d_ext=0)
    assert step_loss_settings(cfg, 3) == {"sigma": pytest.approx(4.0 * (0.5 / 4.0) ** 0.75)}
    train(cfg)
    assert [row[0] for row in saved] == [1, 2, 3, 4]  # three mid-run writes, then the final one
    for step, loss, sigma, live_loss, live_sigma, card in saved:
        assert (loss, sigma, live_loss, live_sigma) == ("sg", 0.5, "sg", 0.5), step
        assert "| σ (bins of the supervised distribution) | 0.5 |" in card, step
        assert "| loss | `sg`" in card, step
    # step 1 trained with the warm-up loss (smooth L1 does not depend on sigma), the last with SG
    train(tiny(tmp_path / "plain", small_set, loss="smooth_l1", max_steps=1, eval_split="none"))
    assert step_losses(tmp_path / "mid")[1] == pytest.approx(step_losses(tmp_path / "plain")[1], rel=1e-6)


def test_channels_last_training_saves_a_loadable_model(tmp_path, small_set, monkeypatch):
    import sg_stereo.optimization as optimization

    real, layouts = optimization.use_channels_last, []

    def spy(model, *args, **kwargs):  # record the layout a convolution sees in the training forward passes
        switched = real(model, *args, **kwargs)
        conv = [m for m in model.modules() if isinstance(m, torch.nn.Conv2d)][1]
        conv.register_forward_pre_hook(lambda m, inputs: layouts.append(
            (inputs[0].is_contiguous(memory_format=torch.channels_last),
             m.weight.is_contiguous(memory_format=torch.channels_last))))
        return switched

    monkeypatch.setattr(optimization, "use_channels_last", spy)
    train(tiny(tmp_path / "cl", small_set, backbone="msnet2d", channels_last=True, eval_split="none"))
    assert len(layouts) >= 2 and all(x and w for x, w in layouts), layouts  # every step ran channels-last
    monkeypatch.undo()
    train(tiny(tmp_path / "plain", small_set, backbone="msnet2d", eval_split="none"))
    cl, plain = step_losses(tmp_path / "cl"), step_losses(tmp_path / "plain")
    # the same network and batch in another memory layout (random-init MSNet2D amplifies float32 rounding)
    assert cl[1] == pytest.approx(plain[1], rel=2e-3)
    loaded = SGStereoModel.from_pretrained(tmp_path / "cl").eval()
    assert all(p.is_contiguous() for p in loaded.parameters())  # saved and loaded in the plain layout
    with torch.no_grad():
        out = loaded(torch.rand(1, 3, 32, 64), torch.rand(1, 3, 32, 64))
    assert torch.isfinite(out.disparity).all()


def test_constant_prediction_by_hand():
    gt = np.array([[1.0, 2.0, 3.0, 0.0], [4.0, 5.0, np.inf, 6.0]], dtype=np.float32)  # 0 and inf: no ground truth
    dataset = [{"left": np.zeros((2, 4, 3), np.uint8), "right": np.zeros((2, 4, 3), np.uint8), "disparity": gt, "name": "a"}]
    assert median_disparity(dataset) == pytest.approx(3.5)  # the median of 1..6
    summary = constant_prediction(dataset, 3.5)["all"]
    assert summary["epe"] == pytest.approx((2.5 + 1.5 + 0.5 + 0.5 + 1.5 + 2.5) / 6)
    assert summary["bad1"] == pytest.approx(100 * 4 / 6)
    assert summary["bad3"] == 0.0
    assert summary["value"] == 3.5
    with pytest.raises(ValueError, match="no sample of the dataset has ground truth"):
        constant_prediction([{"left": dataset[0]["left"], "right": dataset[0]["right"]}], 1.0)


def test_a_run_reports_the_constant_prediction(tmp_path, small_set):
    result = train(tiny(tmp_path / "run", small_set, max_steps=1))
    constant = result["constant_prediction"]["all"]
    assert constant["epe"] > 0 and 0 < constant["value"] < 32
    saved = json.loads((tmp_path / "run" / "eval_results.json").read_text())
    assert saved["constant_prediction"]["all"]["epe"] == constant["epe"]
    assert "A constant prediction" in (tmp_path / "run" / "README.md").read_text()


def test_a_mixed_in_set_joins_the_training_split_only(tmp_path, small_set):
    """``synthetic_mix_*``: a second generated set (here generator 3 at another size and range) is generated
    into the cache and its training pairs follow the first set's; the held-out pairs stay the first set's,
    and a one-step run trains on the mixture."""
    from sg_stereo.training import ensure_synthetic
    from sg_stereo.training.data import mixed_in_config, training_set
    from sg_stereo.training.held_out import held_out_set

    cfg = tiny(tmp_path / "run", small_set, synthetic_mix_pairs=3, synthetic_mix_size=(48, 80), synthetic_mix_max_disp=20,
               synthetic_mix_generator="3", synthetic_test_pairs=2, synthetic_cache=str(tmp_path / "cache"),
               synthetic_workers=1, eval_split="test")
    cfg.validate()
    mix = mixed_in_config(cfg)
    assert mix.data_root is None and mix.synthetic_pairs == 3 and mix.synthetic_generator == "3"
    assert mixed_in_config(tiny(tmp_path, small_set)) is None
    root = ensure_synthetic(mix)
    meta = json.loads((root / "synthetic_sceneflow.json").read_text())
    assert meta["generator_version"] == "3" and meta["height"] == 48 and meta["width"] == 80
    first = training_set(tiny(tmp_path, small_set), "imagenet")
    mixed = training_set(cfg, "imagenet")
    assert len(mixed) == len(first) + 3
    samples = [mixed.base[i] for i in range(len(mixed))]  # decoded, before the crop
    assert [s["left"].shape[-1] for s in samples] == [96] * len(first) + [80] * 3
    assert max(float(s["disparity"].max()) for s in samples[len(first):]) <= 20.5
    assert len(held_out_set(cfg, "test", 32)) == 2  # the first set's held-out pairs
    result = train(cfg.__class__(**{**cfg.to_dict(), "max_steps": 1, "eval_split": "none"}))
    assert result["step"] == 1
    for bad, match in ((dict(synthetic_mix_pairs=-1), "synthetic_mix_pairs must be >= 0"),
                       (dict(synthetic_mix_generator="9"), "synthetic_mix_generator must be one of"),
                       (dict(synthetic_mix_size=(0, 64)), "synthetic_mix_size must be two positive integers")):
        with pytest.raises(ValueError, match=match):
            tiny(tmp_path, small_set, **bad).validate()


def test_bf16_autocast_on_a_cpu_that_emulates_it_is_warned_about(caplog):
    from sg_stereo.training.run import warn_emulated_bf16

    avx2, zen5 = frozenset({"avx2", "fma"}), frozenset({"avx2", "avx512f", "avx512_bf16"})
    with caplog.at_level("WARNING"):
        assert warn_emulated_bf16("bf16", torch.device("cpu"), flags=avx2)
    assert "without native bfloat16" in caplog.text and "--mixed_precision" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING"):
        assert not warn_emulated_bf16("bf16", torch.device("cpu"), flags=zen5)
        assert not warn_emulated_bf16("bf16", torch.device("cpu"), flags=frozenset({"amx_bf16"}))
        assert not warn_emulated_bf16("no", torch.device("cpu"), flags=avx2)
        assert not warn_emulated_bf16("bf16", torch.device("cuda"), flags=avx2)
    assert caplog.text == ""
