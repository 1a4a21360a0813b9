"""Fine-tuning without ground truth (sg_stereo.self_supervised): the warp, SSIM, the occlusion mask and the
smoothness on exact synthetic disparities, the loss's pull towards the truth, and ``sg-stereo train`` on a folder
without ``disparity/``."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest
import torch

from sg_stereo.self_supervised import (SelfSupervisedSettings, photometric_error, self_supervised_loss, smoothness,
                                       ssim, visible_mask, warp_right_to_left)

pytestmark = pytest.mark.usefixtures("single_thread")


@pytest.fixture(scope="module")
def pair():
    from sg_stereo.data.synthetic.render import render_pair

    return render_pair(96, 192, 32, seed=4, textures="natural", generator_version="2", photometric=False)


def images(pair):
    to = lambda a: torch.from_numpy(a).permute(2, 0, 1)[None].float() / 255.0  # noqa: E731
    return to(pair.left), to(pair.right), torch.from_numpy(pair.disparity)[None]


def test_warping_with_the_true_disparity_rebuilds_the_left_view(pair):
    left, right, d = images(pair)
    warped, inside = warp_right_to_left(right, d)
    visible = torch.from_numpy(~pair.occlusion)[None] & inside
    exact = photometric_error(left, warped)[visible].mean()
    shifted = photometric_error(left, warp_right_to_left(right, d + 2)[0])[visible].mean()
    assert exact < 0.05 and shifted > 2 * exact
    assert float((left - warped).abs().mean(dim=1)[visible].mean()) < 0.03


def test_ssim_and_smoothness_by_construction():
    x = torch.rand(1, 3, 16, 16)
    assert torch.allclose(ssim(x, x), torch.ones_like(x), atol=1e-4)
    assert float(ssim(x, 1 - x).mean()) < 0.2
    flat = torch.full((1, 16, 16), 5.0)
    assert float(smoothness(flat, x)) == 0.0
    step = flat.clone()
    step[:, :, 8:] = 10.0
    edge = torch.zeros(1, 3, 16, 16)
    edge[:, :, :, 8:] = 1.0
    # a disparity step where the image has an edge costs less than one where it has none
    assert float(smoothness(step, edge)) < float(smoothness(step, torch.zeros_like(edge)))


def test_visible_mask_finds_the_occlusions(pair):
    visible = visible_mask(torch.from_numpy(pair.disparity)[None])[0].numpy()
    occluded = pair.occlusion
    assert occluded.mean() > 0.02
    assert visible[~occluded].mean() > 0.97
    assert (~visible[occluded]).mean() > 0.9


def test_the_loss_pulls_a_disparity_towards_the_truth(pair):
    """Gradient descent on the disparity map itself, from the truth + 1.5 px, under the photometric and smoothness
    terms: the error to the truth falls."""
    left, right, d_true = images(pair)
    d = (d_true + 1.5).clone().requires_grad_(True)
    opt = torch.optim.Adam([d], lr=0.05)
    visible = torch.from_numpy(~pair.occlusion)[None]
    start = float((d.detach() - d_true).abs()[visible].mean())
    for _ in range(60):
        warped, _ = warp_right_to_left(right, d)
        loss = photometric_error(left, warped)[visible & visible_mask(d)].mean() + 0.01 * smoothness(d, left)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float((d.detach() - d_true).abs()[visible].mean()) < 0.6 * start


def test_settings_are_checked():
    with pytest.raises(ValueError, match="ssim_alpha must be in"):
        SelfSupervisedSettings(ssim_alpha=2)
    with pytest.raises(ValueError, match="smoothness_weight must be >= 0"):
        SelfSupervisedSettings(smoothness_weight=-1)
    from sg_stereo.training import TrainingConfig

    with pytest.raises(ValueError, match="TrainingConfig.pseudo_label_max_std must be > 0"):
        TrainingConfig(pseudo_label_max_std=0).validate()


@pytest.fixture(scope="module")
def unlabeled(tmp_path_factory):
    """Four rendered pairs as a folder without disparity/, and a small starting model."""
    from sg_stereo import SGConfig, SGStereoModel
    from sg_stereo.data.synthetic.render import render_pair

    root = tmp_path_factory.mktemp("unlabeled")
    for sub in ("left", "right"):
        (root / "data" / sub).mkdir(parents=True)
    for i in range(4):
        p = render_pair(64, 128, 24, seed=[9, i], textures="natural")
        cv2.imwrite(str(root / "data" / "left" / f"p{i}.png"), p.left[..., ::-1])
        cv2.imwrite(str(root / "data" / "right" / f"p{i}.png"), p.right[..., ::-1])
    torch.manual_seed(0)
    SGStereoModel(SGConfig(backbone="msnet2d", max_disp=32)).save_pretrained(root / "start")
    return root


def test_loss_with_a_teacher(unlabeled):
    from sg_stereo import SGStereoModel

    student = SGStereoModel.from_pretrained(unlabeled / "start").train()
    teacher = SGStereoModel.from_pretrained(unlabeled / "start").eval()
    left, right = torch.randn(1, 3, 64, 128), torch.randn(1, 3, 64, 128)
    loss, parts = self_supervised_loss(student, left, right, SelfSupervisedSettings(pseudo_label_max_std=1e6), teacher)
    assert loss.requires_grad and torch.isfinite(loss)
    assert {"photometric", "smoothness", "visible", "pseudo_label", "pseudo_labelled"} <= set(parts)
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in student.parameters())
    _, alone = self_supervised_loss(student, left, right, SelfSupervisedSettings(pseudo_label_weight=0), teacher)
    assert "pseudo_label" not in alone


def test_train_on_a_folder_without_ground_truth(unlabeled, tmp_path, capsys, caplog):
    from helpers import run_main

    from sg_stereo import SGStereoModel
    from sg_stereo.commands.train import main

    out = tmp_path / "run"
    argv = ["--dataset", "folder", "--data-root", str(unlabeled / "data"), "--init-from", str(unlabeled / "start"),
            "--crop-size", "64", "128", "--batch-size", "2", "--max-steps", "2", "--output-dir", str(out),
            "--logging-every", "1", "--progress-bar", "false", "--threads", "1", "--sigma", "1.0"]
    assert run_main(main, argv) == 0
    assert "keeps the starting model's settings (sigma=1.0 -> 0.5)" in caplog.text
    events = [json.loads(line) for line in (out / "logs" / "train_log.jsonl").read_text().splitlines()]
    parts = [e for e in events if e.get("event") == "self_supervised"]
    assert parts and all(0 < e["visible"] <= 1 and e["photometric"] > 0 for e in parts)
    model = SGStereoModel.from_pretrained(out)
    assert model.config.backbone == "msnet2d" and model.config.sigma == 0.5
    start = SGStereoModel.from_pretrained(unlabeled / "start")
    moved = [n for (n, a), b in zip(model.state_dict().items(), start.state_dict().values())
             if a.is_floating_point() and not torch.equal(a, b)]
    assert moved  # it trained
    assert json.loads((out / "training_config.json").read_text())["init_from"] == str(unlabeled / "start")

    capsys.readouterr()
    assert run_main(main, [*argv[:4], "--self-supervised", "false", "--output-dir", str(tmp_path / "x")]) == 2
    assert "has no disparity/ (no ground truth)" in capsys.readouterr().err


def test_the_shipped_model_is_the_default_start(unlabeled):
    from sg_stereo.pretrained import default_model_path
    from sg_stereo.training import TrainingConfig
    from sg_stereo.training.run import resolve_self_supervision

    cfg = TrainingConfig(dataset="folder", data_root=str(unlabeled / "data"))
    assert resolve_self_supervision(cfg)
    assert Path(cfg.init_from) == Path(default_model_path())
    from sg_stereo import SGConfig

    shipped = SGConfig.from_pretrained(default_model_path())
    assert (cfg.backbone, cfg.max_disp, cfg.d_ext) == (shipped.backbone, shipped.max_disp, shipped.d_ext)
    labelled = TrainingConfig(dataset="synthetic")
    assert not resolve_self_supervision(labelled) and labelled.init_from is None


def test_the_left_right_consistency_term(unlabeled):
    """Both views in one batch: the term is reported and has a gradient."""
    from sg_stereo import SGStereoModel

    student = SGStereoModel.from_pretrained(unlabeled / "start").train()
    left, right = torch.randn(2, 3, 64, 128), torch.randn(2, 3, 64, 128)
    loss, parts = self_supervised_loss(student, left, right, SelfSupervisedSettings(lr_consistency_weight=1.0))
    assert parts["lr_consistency"] > 0 and 0 < parts["visible"] <= 1
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in student.parameters())
    with pytest.raises(ValueError, match="lr_consistency_weight must be >= 0"):
        SelfSupervisedSettings(lr_consistency_weight=-1)
