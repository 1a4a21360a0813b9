"""The training loop (`sg_stereo.training`): every backbone trains, exact resume, model directory and card,
two-process data parallel on CPU, presets and the command line.

Everything runs on tiny synthetic SceneFlow-format sets generated into tmp folders (64x128 images,
disparities below 32 px, a 32-px model range), so the whole file takes a couple of minutes on 2 cores.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from huggingface_hub import ModelCard
from safetensors.torch import load_file

from sg_stereo import SGStereoModel
from sg_stereo.data import generate_synthetic_sceneflow
from helpers import assert_metrics_close, run_main
from sg_stereo.commands.train import config_from_args
from sg_stereo.training import (
    MAIN_JOB_PRESET,
    MAIN_JOB_STEPS,
    CorruptCheckpointError,
    TrainingConfig,
    latest_checkpoint,
    lr_lambda_factory,
    parse_interval,
    resumable_checkpoint,
    train,
    verify_checkpoint,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((REPO_ROOT / "configs").glob("*.yaml"))


def _synthetic(path: Path, train_pairs: int, test_pairs: int, height: int = 64, width: int = 128, seed: int = 0) -> Path:
    generate_synthetic_sceneflow(path, num_pairs=train_pairs + test_pairs, num_test=test_pairs, height=height, width=width,
                                 max_disp=32, seed=seed, passes=("finalpass",), progress=False)
    return path


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Synthetic sets: ``small`` (8 train + 2 test pairs), ``fixed`` (1 + 1, for a repeated batch) and
    ``large`` (2 + 1 pairs of 256x256 for PSMNet, whose spatial pyramid needs >= 256 px)."""
    base = tmp_path_factory.mktemp("synthetic")
    return {
        "small": _synthetic(base / "small", 8, 2),
        "fixed": _synthetic(base / "fixed", 1, 1, seed=3),
        "large": _synthetic(base / "large", 2, 1, 256, 256, seed=5),
    }


def tiny(output_dir: Path, data_root: Path, **overrides) -> TrainingConfig:
    values = dict(
        backbone="msnet2d", dataset="synthetic", data_root=str(data_root), max_disp=32, synthetic_max_disp=32,
        crop_size=(32, 64), batch_size=2, max_steps=2, lr=1e-3, output_dir=str(output_dir), checkpoint_every="0",
        logging_every=1, progress_bar=False, report_to="jsonl", num_workers=0, seed=7,
    )
    values.update(overrides)
    return TrainingConfig(**values)


def log_records(output_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (Path(output_dir) / "logs" / "train_log.jsonl").read_text().splitlines()]


def losses(output_dir: Path) -> dict[int, float]:
    return {r["step"]: r["loss"] for r in log_records(output_dir) if "loss" in r}


# ============================================================================================
# Every backbone trains: finite, decreasing loss on a repeated batch
# ============================================================================================
BACKBONE_RUNS = {
    # backbone: (data set, crop, batch, steps, training overrides)
    "msnet2d": ("fixed", (64, 128), 1, 3, {}),
    "gwcnet-g": ("fixed", (64, 128), 1, 3, {}),
    "msnet3d": ("fixed", (64, 128), 1, 3, {}),
    # IGEV: 2 GRU iterations; its official lr 2e-4 and gradient clipping (at 1e-3 the GRU loss oscillates)
    "igev": ("fixed", (64, 128), 1, 3, {"train_iters": 2, "valid_iters": 2, "lr": 2e-4, "max_grad_norm": 1.0}),
    # PSMNet's SPP branch pools 64x64 windows at 1/4 resolution: 256x256 inputs, batch 2 (BatchNorm needs
    # more than one value per channel), two steps only (it is the slowest network on a CPU).
    "psmnet": ("large", (256, 256), 2, 2, {}),
}


@pytest.mark.parametrize("backbone", [pytest.param(b, marks=pytest.mark.slow) if b == "psmnet" else b for b in BACKBONE_RUNS])
def test_every_backbone_trains(backbone, data, tmp_path):
    which, crop, batch, steps, overrides = BACKBONE_RUNS[backbone]
    # The crop is the whole image and the set holds one batch: every step sees the same batch.
    cfg = tiny(tmp_path / backbone, data[which], backbone=backbone, crop_size=crop, batch_size=batch, max_steps=steps,
               eval_split="none", resume="latest", **overrides)
    result = train(cfg)
    assert result["step"] == steps
    assert result["resumed_from"] is None  # resume=latest without checkpoints: fresh start
    loss = losses(tmp_path / backbone)
    assert sorted(loss) == list(range(1, steps + 1))
    values = [loss[s] for s in sorted(loss)]
    assert all(math.isfinite(v) for v in values), values
    assert values[-1] < values[0], f"{backbone} loss did not decrease: {values}"
    model = SGStereoModel.from_pretrained(tmp_path / backbone)
    assert model.config.backbone == backbone
    assert model.config.loss == "sg"
    assert model.config.d_ext == 16


# ============================================================================================
# Exact resume
# ============================================================================================
@pytest.fixture(scope="module")
def uninterrupted(data, tmp_path_factory):
    """6 steps of SG-MSNet2D with batch 1 x 2 accumulation, colour augmentation and a multistep schedule:
    4 steps per epoch, checkpoints after step 3 (mid-epoch) and 6 (in epoch 2)."""
    out = tmp_path_factory.mktemp("run") / "uninterrupted"
    cfg = tiny(out, data["small"], batch_size=1, grad_accum=2, max_steps=6, checkpoint_every="3",
               checkpoints_total_limit=3, augment="color", lr_schedule="multistep:4:5e-4", eval_max_pairs=2)
    result = train(cfg)
    return cfg, result, out


def test_resume_is_bit_identical(uninterrupted, tmp_path):
    cfg, result, out = uninterrupted
    ckpts = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert ckpts == ["checkpoint_0", "checkpoint_1"]
    state = json.loads((out / "checkpoints" / "checkpoint_0" / "trainer_state.json").read_text())
    assert (state["step"], state["epoch"], state["batch_in_epoch"]) == (3, 0, 6)

    # A run killed after its step-3 checkpoint: only that checkpoint survives. Resume it to step 6.
    killed = tmp_path / "killed"
    (killed / "checkpoints").mkdir(parents=True)
    shutil.copytree(out / "checkpoints" / "checkpoint_0", killed / "checkpoints" / "checkpoint_0")
    assert latest_checkpoint(killed).name == "checkpoint_0"
    resumed = train(TrainingConfig(**{**cfg.to_dict(), "output_dir": str(killed), "resume": "latest"}))
    assert resumed["resumed_step"] == 3
    assert resumed["step"] == 6
    assert resumed["initial_metrics"] == result["initial_metrics"]  # carried by the checkpoint

    a, b = load_file(str(out / "model.safetensors")), load_file(str(killed / "model.safetensors"))
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key  # parameters and BatchNorm statistics
    a_ckpt = load_file(str(out / "checkpoints" / "checkpoint_1" / "model.safetensors"))
    b_ckpt = load_file(str(killed / "checkpoints" / "checkpoint_1" / "model.safetensors"))
    assert all(torch.equal(a_ckpt[k], b_ckpt[k]) for k in a_ckpt)
    la, lb = losses(out), losses(killed)
    assert [lb[s] for s in (4, 5, 6)] == [la[s] for s in (4, 5, 6)]
    lr_a = {r["step"]: r["lr"] for r in log_records(out) if "lr" in r}
    lr_b = {r["step"]: r["lr"] for r in log_records(killed) if "lr" in r}
    assert [lr_b[s] for s in (4, 5, 6)] == [lr_a[s] for s in (4, 5, 6)]  # the resumed schedule (5e-4 from step 4)
    assert resumed["metrics"] == result["metrics"]
    start = [r for r in log_records(killed) if r.get("event") == "start"]
    assert start[-1]["step"] == 3
    assert start[-1]["resumed_from"].endswith("checkpoint_0")
    # the next checkpoint number continues after the existing one (rotation never overwrites)
    assert sorted(p.name for p in (killed / "checkpoints").iterdir()) == ["checkpoint_0", "checkpoint_1"]


def _truncate(path: Path) -> None:
    """What a full disk or an interrupted copy leaves: the first third of the file."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])


def test_resume_skips_a_corrupt_checkpoint(uninterrupted, tmp_path, caplog):
    """The newest checkpoint truncated: ``resume="latest"`` warns once, naming it, and resumes from the one
    before, reaching the uninterrupted run's weights."""
    cfg, result, out = uninterrupted
    run = tmp_path / "corrupt"
    shutil.copytree(out / "checkpoints", run / "checkpoints")
    assert all((p / "manifest.json").is_file() for p in (run / "checkpoints").iterdir())
    assert verify_checkpoint(run / "checkpoints" / "checkpoint_1") is None
    newest = run / "checkpoints" / "checkpoint_1"
    for name in ("model.safetensors", "optimizer.bin"):
        _truncate(newest / name)
    assert "model.safetensors" in verify_checkpoint(newest)
    with caplog.at_level("WARNING", logger="sg_stereo.training"):
        resumed = train(TrainingConfig(**{**cfg.to_dict(), "output_dir": str(run), "resume": "latest"}))
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING" and "does not verify" in r.getMessage()]
    assert len(warnings) == 1 and "checkpoint_1" in warnings[0], warnings
    assert resumed["resumed_step"] == 3 and resumed["step"] == 6
    a, b = load_file(str(out / "model.safetensors")), load_file(str(run / "model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)  # the same computation repeated: bit-identical


def test_resume_with_every_checkpoint_corrupt_is_one_error_line(uninterrupted, tmp_path, capsys):
    from sg_stereo.commands.train import main as train_main

    _, _, out = uninterrupted
    run = tmp_path / "all_corrupt"
    shutil.copytree(out / "checkpoints", run / "checkpoints")
    _truncate(run / "checkpoints" / "checkpoint_0" / "random_states_0.pkl")  # a file that is not weights
    (run / "checkpoints" / "checkpoint_1" / "optimizer.bin").write_bytes(b"\0" * 64)
    assert verify_checkpoint(run / "checkpoints" / "checkpoint_0") is not None
    with pytest.raises(CorruptCheckpointError):
        resumable_checkpoint(run, warn=False)
    argv = ["--backbone", "msnet2d", "--max-disp", "32", "--data-root", str(tmp_path / "unused"),
            "--output-dir", str(run), "--resume", "latest", "--no-progress-bar"]
    assert train_main(argv) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and "checkpoint_0" in err[0] and "checkpoint_1" in err[0], err
    # an explicit folder that does not verify is refused the same way
    assert train_main(argv[:-3] + ["--resume", str(run / "checkpoints" / "checkpoint_1"), "--no-progress-bar"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and "optimizer.bin" in err[0], err
    assert not (run / "model.safetensors").exists()


def test_checkpoint_without_manifest_is_checked_by_its_safetensors_headers(uninterrupted, tmp_path):
    """Checkpoints written before manifests existed: a truncated safetensors file is still caught."""
    _, _, out = uninterrupted
    legacy = tmp_path / "legacy"
    shutil.copytree(out / "checkpoints" / "checkpoint_0", legacy)
    (legacy / "manifest.json").unlink()
    assert verify_checkpoint(legacy) is None
    _truncate(legacy / "model.safetensors")
    assert "model.safetensors" in verify_checkpoint(legacy)
    (legacy / "trainer_state.json").unlink()
    assert "incomplete" in verify_checkpoint(legacy)


def test_resume_learning_rate_follows_schedule(uninterrupted):
    _, _, out = uninterrupted
    lrs = {r["step"]: r["lr"] for r in log_records(out) if "lr" in r}
    # lr logged after step s is the one of the next step (index s): 1e-3 for indices < 4, then 5e-4
    assert lrs[3] == pytest.approx(1e-3)
    assert lrs[4] == pytest.approx(5e-4)
    assert lrs[6] == pytest.approx(5e-4)


# ============================================================================================
# The model directory and its card
# ============================================================================================
def test_model_directory_and_card(uninterrupted):
    cfg, result, out = uninterrupted
    for name in ("model.safetensors", "config.json", "README.md", "training_config.json", "eval_results.json"):
        assert (out / name).is_file(), name
    model = SGStereoModel.from_pretrained(out)
    saved = load_file(str(out / "model.safetensors"))
    state = model.state_dict()
    assert all(torch.equal(state[k], v) for k, v in saved.items())
    assert model.config.backbone == "msnet2d"
    assert model.config.max_disp == 32

    results = json.loads((out / "eval_results.json").read_text())
    metrics, initial = results["metrics"], results["initial_metrics"]
    assert metrics == result["metrics"]
    assert initial == result["initial_metrics"]
    assert metrics["images"] == 2
    assert initial["images"] == 2

    card = ModelCard.load(out / "README.md")
    index = card.data.to_dict()["model-index"]
    assert index[0]["name"] == out.name
    by_type = {r.metric_type: r for r in card.data.eval_results}
    assert set(by_type) == {"epe", "d1", "bad-1", "bad-2", "bad-3"}
    assert by_type["epe"].metric_value == pytest.approx(metrics["epe"], abs=1e-4)
    assert by_type["d1"].metric_value == pytest.approx(metrics["d1"], abs=1e-4)
    assert by_type["epe"].dataset_type == "synthetic-sceneflow"
    assert by_type["epe"].dataset_split == "test"
    assert "sampling-gaussian" in card.data.tags
    assert card.data.library_name == "transformers"
    text = card.text
    assert "before training" in text
    assert f"{initial['epe']:.3f}" in text
    assert f"{metrics['epe']:.3f}" in text
    assert "multistep:4:5e-4" in text
    assert "msnet2d" in text


def test_init_from_saved_and_official_checkpoints_and_push(uninterrupted, data, tmp_path, monkeypatch):
    cfg, result, out = uninterrupted
    # (1) a save_pretrained directory: the untrained metrics of the new run are the old run's final ones
    calls = []
    monkeypatch.setattr(SGStereoModel, "push_to_hub", lambda self, repo, **kw: calls.append(("weights", repo)))
    monkeypatch.setattr(ModelCard, "push_to_hub", lambda self, repo, **kw: calls.append(("card", repo)))
    again = train(tiny(tmp_path / "from_dir", data["small"], init_from=str(out), max_steps=0, eval_max_pairs=2,
                       push_to_hub="someone/sg-msnet2d-test"))
    assert again["initial_metrics"] == result["metrics"] == again["metrics"]
    assert calls == [("weights", "someone/sg-msnet2d-test"), ("card", "someone/sg-msnet2d-test")]
    # (2) an official-format checkpoint file ({'model': {'module.' + official key: tensor}})
    saved = load_file(str(out / "model.safetensors"))
    official = {"model": {"module." + k[len("backbone."):]: v for k, v in saved.items()}}
    torch.save(official, tmp_path / "official.ckpt")
    conv = train(tiny(tmp_path / "from_file", data["small"], init_from=str(tmp_path / "official.ckpt"), max_steps=0,
                      eval_max_pairs=2))
    assert conv["initial_metrics"] == result["metrics"]
    with pytest.raises(FileNotFoundError, match="init_from"):
        train(tiny(tmp_path / "missing", data["small"], init_from=str(tmp_path / "nothing.ckpt"), max_steps=0))


def test_a_run_records_its_start_so_its_hours_survive_the_start_being_replaced(uninterrupted, data, tmp_path):
    """A run from a model records the start's weight digest and hours when it begins. The folder it started from is
    then replaced (as pretrained/<name> is by the shipped result of that very run); the resumed run, its exported
    step and the hours behind them still name the start as it was, instead of counting the run twice."""
    from sg_stereo.training import accounting
    from sg_stereo.training.checkpoints import export_checkpoint, latest_checkpoint

    cfg, result, out = uninterrupted
    start = tmp_path / "pretrained" / "m"
    shutil.copytree(out, start, ignore=shutil.ignore_patterns("checkpoints", "logs"))
    results = json.loads((start / "eval_results.json").read_text())
    (start / "eval_results.json").write_text(json.dumps(dict(results, accumulated_train_seconds=7200.0)))
    sha = accounting.weights_sha256(start)
    run = tmp_path / "fine_tune"
    train(tiny(run, data["small"], init_from=str(start), max_steps=2, checkpoint_every="1", resume="latest",
               eval_max_pairs=2))
    record = json.loads((run / "eval_results.json").read_text())["init_model"]
    assert record == {"weights_sha256": sha, "train_seconds": 7200.0}
    # the run is shipped into the folder it started from: other weights, a total that already holds the run
    first = json.loads((run / "eval_results.json").read_text())["train_seconds"]
    shutil.copy2(run / "model.safetensors", start / "model.safetensors")
    (start / "eval_results.json").write_text(json.dumps({"train_seconds": first, "accumulated_train_seconds": 7200.0 + first}))
    assert accounting.weights_sha256(start) != sha
    resumed = train(tiny(run, data["small"], init_from=str(start), max_steps=3, checkpoint_every="1", resume="latest",
                         eval_max_pairs=2))
    assert resumed["resumed_step"] == 2
    done = json.loads((run / "eval_results.json").read_text())
    assert done["init_model"] == record
    exported = export_checkpoint(latest_checkpoint(run), tmp_path / "step1", evaluate=False)
    assert exported["init_model"] == record
    for model, seconds in ((run, done["train_seconds"]), (tmp_path / "step1", exported["train_seconds"])):
        assert sum(accounting.training_contributions(model).values()) == pytest.approx(7200.0 + seconds)
    # a model written before runs recorded their start follows init_from to what the folder holds now
    legacy = json.loads((tmp_path / "step1" / "eval_results.json").read_text())
    del legacy["init_model"]
    (tmp_path / "step1" / "eval_results.json").write_text(json.dumps(legacy))
    assert sum(accounting.training_contributions(tmp_path / "step1").values()) == pytest.approx(
        7200.0 + first + exported["train_seconds"])
    # a run from random weights records no start
    assert "init_model" not in json.loads((out / "eval_results.json").read_text())


def _fake_kitti(root: Path, ids=(0, 1, 2), height: int = 60, width: int = 150) -> Path:
    """A KITTI 2015 layout of synthetic pairs with sparse ground truth (a third of the pixels), odd-sized
    like the real images (the predictor pads them)."""
    from sg_stereo.data import write_image, write_kitti_disparity
    from sg_stereo.data.synthetic import render_pair

    rng = torch.Generator().manual_seed(0)
    for i in ids:
        pair = render_pair(height, width, 32, seed=[9, i])
        sparse = pair.disparity * (torch.rand(height, width, generator=rng).numpy() < 0.33)
        name = f"{i:06d}_10.png"
        write_image(root / "training" / "image_2" / name, pair.left)
        write_image(root / "training" / "image_3" / name, pair.right)
        write_kitti_disparity(root / "training" / "disp_occ_0" / name, sparse)
    return root


def test_kitti_fine_tune_from_saved_model(uninterrupted, tmp_path):
    """KITTI 2015 (sparse ground truth): fine-tune the saved model, multistep schedule in epochs, evaluate on
    the validation id (000001) before and after."""
    _, _, out = uninterrupted
    root = _fake_kitti(tmp_path / "kitti2015")
    cfg = tiny(tmp_path / "kitti_run", root, dataset="kitti2015", init_from=str(out), batch_size=1, max_steps=None,
               epochs=2, lr_schedule="multistep:1ep:1e-4", crop_size=(48, 96), checkpoint_every="1ep")
    result = train(cfg)
    assert result["step"] == 4
    assert result["epoch"] == 2  # 2 training pairs (ids 0 and 2), batch 1
    assert result["initial_metrics"]["images"] == 1
    assert math.isfinite(result["metrics"]["epe"])
    lrs = {r["step"]: r["lr"] for r in log_records(tmp_path / "kitti_run") if "lr" in r}
    assert lrs[1] == pytest.approx(1e-3)
    assert lrs[2] == pytest.approx(1e-4)
    assert sorted(p.name for p in (tmp_path / "kitti_run" / "checkpoints").iterdir()) == ["checkpoint_0", "checkpoint_1"]
    card = ModelCard.load(tmp_path / "kitti_run" / "README.md")
    assert card.data.eval_results[0].dataset_type == "kitti-2015"
    assert card.data.eval_results[0].dataset_split == "val"


# ============================================================================================
# Two processes on CPU: real data parallel
# ============================================================================================
@pytest.mark.slow
def test_two_process_data_parallel(data, tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "ACCELERATE_USE_CPU": "1", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu", "--num_processes", "2",
           "--num_machines", "1", "--mixed_precision", "no", "--dynamo_backend", "no",
           str(REPO_ROOT / "scripts" / "train.py"),
           "--backbone", "msnet2d", "--dataset", "synthetic", "--data-root", str(data["small"]), "--max-disp", "32",
           "--crop-size", "32", "64", "--batch-size", "2", "--max-steps", "2", "--checkpoint-every", "2",
           "--eval-max-pairs", "2", "--logging-every", "1", "--no-progress-bar", "--report-to", "jsonl",
           "--output-dir", str(out)]
    proc = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ranks = json.loads((out / "logs" / "ranks.json").read_text())
    assert ranks["num_processes"] == 2
    assert ranks["in_sync"]
    digests = ranks["parameter_digests"]
    assert len(digests) == 2 and digests[0] == digests[1]  # identical parameters on both ranks
    first0, first1 = ranks["first_samples"]
    assert len(first0) == len(first1) == 4
    assert not set(first0) & set(first1)  # each rank its own half of the data
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["checkpoint_0"]  # exactly one checkpoint
    ckpt = sorted(p.name for p in (out / "checkpoints" / "checkpoint_0").iterdir())
    assert ckpt.count("model.safetensors") == 1
    assert {"random_states_0.pkl", "random_states_1.pkl"} <= set(ckpt)
    assert [p.name for p in out.glob("*.safetensors")] == ["model.safetensors"]
    start = [r for r in log_records(out) if r.get("event") == "start"]
    assert len(start) == 1
    assert start[0]["num_processes"] == 2  # one log, written by the main process
    assert proc.stdout.count("held-out EPE after training") == 1
    SGStereoModel.from_pretrained(out)


# ============================================================================================
# Schedules, intervals, presets, command line
# ============================================================================================
def test_intervals():
    assert parse_interval("500", 10) == 500
    assert parse_interval(500, 10) == 500
    assert parse_interval("2ep", 10) == 20
    assert parse_interval("0.5ep", 10) == 5
    assert parse_interval(None, 10) == parse_interval("0", 10) == 0
    with pytest.raises(ValueError, match="checkpoint_every"):
        parse_interval("often", 10, "checkpoint_every")


def test_lr_schedules():
    f = lr_lambda_factory("multistep:200ep:1e-4,500ep:1e-5", 1e-3, 8000, 10)  # the paper's KITTI protocol
    lr = lambda step: 1e-3 * f(step)  # noqa: E731
    assert lr(0) == lr(1999) == pytest.approx(1e-3)
    assert lr(2000) == lr(4999) == pytest.approx(1e-4)
    assert lr(5000) == lr(7999) == pytest.approx(1e-5)
    g = lr_lambda_factory("200:1e-4,500:1e-5", 1e-3, 800, 10)  # the prefix may be left out; plain = steps
    assert g(199) == 1.0
    assert g(200) == pytest.approx(0.1)
    assert g(500) == pytest.approx(0.01)
    assert lr_lambda_factory("constant", 1e-3, 10, 1)(9) == 1.0
    one = lr_lambda_factory("onecycle:0.1", 2e-4, 1000, 10)
    assert one(0) == pytest.approx(1 / 25)
    assert one(99) == pytest.approx(1.0, abs=1e-2)
    assert one(999) < 1e-4
    cos = lr_lambda_factory("cosine:10", 1e-3, 110, 10)
    assert cos(0) == pytest.approx(0.1)
    assert cos(9) == 1.0
    assert cos(60) == pytest.approx(0.5)
    assert cos(110) == 0.0
    for bad in ("linear", "multistep:", "multistep:5:1e-4,3:1e-5", "onecycle:2", "constant:3", "multistep:x:1"):
        with pytest.raises(ValueError):
            lr_lambda_factory(bad, 1e-3, 100, 10)


def test_main_job_defaults():
    cfg = config_from_args([])
    assert cfg == TrainingConfig()
    assert (cfg.backbone, cfg.dataset, cfg.loss, cfg.output_dir) == ("msnet2d", "synthetic", "sg", "outputs/sg-msnet2d-synthetic")
    assert cfg.max_steps is None
    assert cfg.epochs is None
    assert cfg.head_init_scale is None  # the official initialisation unless a preset asks otherwise
    preset = TrainingConfig.from_yaml(REPO_ROOT / "configs" / "synthetic_sg_msnet2d.yaml")
    assert preset.max_steps == MAIN_JOB_STEPS
    assert {**preset.to_dict(), "max_steps": None, "max_disp": None} == cfg.to_dict()  # the preset is the defaults
    assert preset.sg_config().to_dict() == cfg.sg_config().to_dict()
    # `make train` (the main job) runs the GwcNet-g preset: the same data protocol, a network that matches
    main_job = TrainingConfig.from_yaml(REPO_ROOT / MAIN_JOB_PRESET)
    assert f"--config {MAIN_JOB_PRESET}" in (REPO_ROOT / "Makefile").read_text()
    assert f"--config {MAIN_JOB_PRESET}" in (REPO_ROOT / "README.md").read_text()
    assert (main_job.backbone, main_job.loss, main_job.max_steps, main_job.head_init_scale) == ("gwcnet-g", "sg", MAIN_JOB_STEPS, 0.1)
    main_job.validate()


def test_flags_override_yaml(tmp_path):
    cfg = config_from_args(["--config", str(REPO_ROOT / "configs" / "kitti_sg_msnet2d.yaml"), "--lr", "5e-4",
                            "--crop-size", "128", "256", "--data-root", "/data/kitti", "--no-eval-before-training",
                            "--max-grad-norm", "none", "--model-kwargs", '{"head_weights": [1, 1, 1, 1]}'])
    assert cfg.lr == 5e-4
    assert cfg.crop_size == (128, 256)
    assert cfg.data_root == "/data/kitti"
    assert cfg.eval_before_training is False
    assert cfg.max_grad_norm is None
    assert cfg.lr_schedule == "multistep:200ep:1e-4,500ep:1e-5"
    assert cfg.epochs == 800
    assert cfg.dataset == "kitti-mix"
    assert cfg.sg_config().head_weights == [1.0, 1.0, 1.0, 1.0]
    cfg.validate()
    bad = tmp_path / "bad.yaml"
    bad.write_text("backbone: msnet2d\nlearning_rate: 0.1\n")
    with pytest.raises(ValueError, match="learning_rate"):
        config_from_args(["--config", str(bad)])
    from sg_stereo.commands.base import UsageError

    with pytest.raises(UsageError, match="unrecognized arguments: --no-such-flag"):
        config_from_args(["--no-such-flag", "1"])


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_presets_are_valid(path):
    cfg = TrainingConfig.from_yaml(path)
    if cfg.dataset != "synthetic":
        cfg.data_root = "/data"
    cfg.validate()
    sg = cfg.sg_config()
    assert cfg.optimizer == "adamw"
    assert (cfg.adam_beta1, cfg.adam_beta2) == (0.9, 0.999)
    assert cfg.weight_decay == 1e-2
    stem = path.stem
    assert cfg.backbone == stem.split("_", 2)[2]
    if "_baseline_" in stem:
        assert (sg.loss, sg.d_ext, sg.interpolation) == ("smooth_l1", 0, "trilinear")
        assert sg.is_official
    else:
        assert (sg.loss, sg.d_ext, sg.interpolation) == ("sg", 16, "bilinear")
    if stem.startswith("sceneflow_"):
        assert cfg.dataset == "sceneflow"
        assert cfg.epochs == 20
        assert cfg.lr == 1e-3
        assert cfg.lr_schedule == "constant"
    if stem.startswith("kitti_"):
        assert cfg.epochs == 800
        assert cfg.lr == 1e-3
        assert cfg.init_from
        f = lr_lambda_factory(cfg.lr_schedule, cfg.lr, 800, 1)
        assert [cfg.lr * f(e) for e in (0, 199, 200, 499, 500, 799)] == pytest.approx([1e-3, 1e-3, 1e-4, 1e-4, 1e-5, 1e-5])


def test_config_errors(tmp_path):
    with pytest.raises(ValueError, match="dataset"):
        TrainingConfig(dataset="imagenet").validate()
    with pytest.raises(ValueError, match="data_root"):
        TrainingConfig(dataset="sceneflow").validate()
    with pytest.raises(ValueError, match="crop_size"):
        TrainingConfig(crop_size=(60, 128)).validate()
    with pytest.raises(ValueError, match="d_ext"):
        TrainingConfig(backbone="igev", d_ext=4).validate()
    with pytest.raises(ValueError, match="resume"):
        TrainingConfig(resume=str(tmp_path / "nope")).validate()


# ============================================================================================
# One evaluation path: eval_results.json == scripts/evaluate.py on the saved model
# ============================================================================================
def _evaluate_script(model_dir: Path, dataset: str, root: Path, out_json: Path) -> dict:
    """``scripts/evaluate.py`` in its own process, with one torch thread (as the training side runs)."""
    cmd = [sys.executable, str(REPO_ROOT / "scripts" / "evaluate.py"), "--model", str(model_dir), "--dataset", dataset,
           "--data-root", str(root), "--device", "cpu", "--no-progress", "--output-json", str(out_json)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads(out_json.read_text())


#: Real differences the parity comparison must catch: another masking rule, another padding (the fake KITTI
#: images are 60x150, padded to the model's input multiple, so the padding mode changes the prediction).
PLANTED = {"synthetic": [["--max-disp", "8"]], "kitti2015": [["--max-disp", "8"], ["--padding", "zeros"]]}


@pytest.mark.parametrize("dataset", ["synthetic", "kitti2015"])
def test_eval_results_equal_evaluate_script(dataset, data, tmp_path):
    """The metrics training writes (eval_results.json, the card) are those of scripts/evaluate.py on the saved
    model and the same held-out data. KITTI: a model range (16 px) below part of the ground truth (up to
    32 px): both score every pixel with ground truth (the masking rule of sg_stereo.evaluation).

    Both sides run one torch thread, the same code path on the same machine; they are compared to a relative
    1e-6 (float32 sums in two processes need not agree to the last bit), far below what a planted
    difference in the masking rule or the padding moves (checked at the end)."""
    from sg_stereo.commands.evaluate import main as evaluate_main

    if dataset == "synthetic":
        root, overrides = data["small"], {}
    else:
        root = _fake_kitti(tmp_path / "kitti2015")
        overrides = {"dataset": "kitti2015", "max_disp": 16, "crop_size": (48, 96), "batch_size": 1}
    out = tmp_path / "run"
    result = train(tiny(out, root, max_steps=2, threads=1, **overrides))
    written = json.loads((out / "eval_results.json").read_text())
    script = _evaluate_script(out, dataset, root, tmp_path / "script.json")
    assert_metrics_close(written["metrics"], result["metrics"], rel=0)  # one process: the same numbers
    assert_metrics_close(written["metrics"], script["summary"]["all"])
    assert_metrics_close(written["summary"], script["summary"])  # every mask
    assert written["eval_split"] == script["split"]
    if dataset == "kitti2015":
        from sg_stereo.evaluation import load_eval_dataset

        gt = load_eval_dataset("kitti2015", root, "val")[0]["disparity"]
        assert (gt >= 16).any()
        assert script["per_image"][0]["all"]["valid_pixels"] == int((gt > 0).sum())
    for flags in PLANTED[dataset]:
        planted_json = tmp_path / "planted.json"
        assert evaluate_main(["--model", str(out), "--dataset", dataset, "--data-root", str(root), "--device", "cpu",
                              "--no-progress", "--output-json", str(planted_json), *flags]) == 0
        with pytest.raises(AssertionError):
            assert_metrics_close(written["summary"], json.loads(planted_json.read_text())["summary"])


def test_metrics_comparison_tolerates_rounding_only():
    a = {"all": {"epe": 11.051188766570704, "d1": 40.0, "images": 2}}
    assert_metrics_close(a, {"all": {"epe": 11.051188618781453, "d1": 40.0, "images": 2}})  # seen between CPUs
    for other in ({"all": {"epe": 11.0513, "d1": 40.0, "images": 2}}, {"all": {"epe": 11.051188766570704, "d1": 40.0,
                  "images": 3}}, {"all": {"epe": 11.051188766570704, "d1": 40.0}}, {"all": {"epe": float("nan"),
                  "d1": 40.0, "images": 2}}):
        with pytest.raises(AssertionError):
            assert_metrics_close(a, other)


# ============================================================================================
# The command line fails like a command line: one line "error: ...", exit status 2
# ============================================================================================
TRAIN_SCRIPT_ERRORS = {
    # case: (flags, a word of the message)
    "backbone": (["--backbone", "nosuch"], "backbone"),
    "sigma": (["--sigma", "-1"], "sigma"),
    "no-data-root": (["--dataset", "sceneflow"], "data_root"),
    "missing-data-root": (["--dataset", "kitti2015", "--data-root", "/nonexistent/kitti", "--max-steps", "1"], "/nonexistent/kitti"),
}


@pytest.mark.parametrize("case", list(TRAIN_SCRIPT_ERRORS))
def test_train_script_errors(case, tmp_path, capsys):
    """One case runs scripts/train.py in a subprocess; the others its ``main(argv)`` in this process (an
    escaping exception fails the test as a traceback would)."""
    from sg_stereo.commands.train import main as train_main

    flags, word = TRAIN_SCRIPT_ERRORS[case]
    argv = [*flags, "--output-dir", str(tmp_path / "o"), "--no-progress-bar"]
    if case == "missing-data-root":
        proc = subprocess.run([sys.executable, str(REPO_ROOT / "scripts" / "train.py"), *argv], cwd=REPO_ROOT,
                              capture_output=True, text=True, timeout=300)
        code, stderr = proc.returncode, proc.stderr
    else:
        code = run_main(train_main, argv)
        stderr = capsys.readouterr().err
    assert code == 2, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    assert len(errors) == 1, stderr
    assert "Traceback" not in stderr
    assert word in errors[0]
    assert not (tmp_path / "o" / "model.safetensors").exists()


def test_detect_anomaly_flag_and_transformers_schedules():
    assert config_from_args(["--detect-anomaly"]).detect_anomaly is True
    assert config_from_args([]).detect_anomaly is False
    # "cosine" without warm-up is transformers' own cosine: the same curve as the formula
    f = lr_lambda_factory("cosine", 1e-3, 100, 10)
    assert [f(s) for s in (0, 25, 50, 100)] == pytest.approx([1.0, 0.5 * (1 + math.cos(math.pi / 4)), 0.5, 0.0])


# ============================================================================================
# A checkpoint exported as a model directory
# ============================================================================================
def test_export_checkpoint_equals_the_run_at_its_step(uninterrupted, tmp_path, capsys):
    """The checkpoint of the last step (6) exported is the run's own model directory: same weights, same
    held-out metrics; the mid-run one (step 3) differs and carries its own step, seconds and log."""
    from sg_stereo.commands.export_checkpoint import main as export_main
    from sg_stereo.training.checkpoints import checkpoint_for_step, export_checkpoint

    cfg, result, out = uninterrupted
    assert checkpoint_for_step(out, 6).name == "checkpoint_1"
    with pytest.raises(FileNotFoundError, match=r"no checkpoint of step 4 \(steps there: 3, 6\)"):
        checkpoint_for_step(out, 4)

    final = export_checkpoint(out / "checkpoints" / "checkpoint_1", tmp_path / "step6")
    run_weights, exported = load_file(str(out / "model.safetensors")), load_file(str(tmp_path / "step6" / "model.safetensors"))
    assert set(run_weights) == set(exported)
    assert all(torch.equal(run_weights[k], exported[k]) for k in run_weights)
    assert_metrics_close(final["metrics"], result["metrics"])
    assert final["step"] == 6 and final["exported_from"] == "checkpoints/checkpoint_1"
    assert final["train_seconds"] == pytest.approx(result["train_seconds"], rel=0.05)
    assert json.loads((tmp_path / "step6" / "config.json").read_text()) == json.loads((out / "config.json").read_text())

    assert run_main(export_main, [str(out), str(tmp_path / "step3"), "--step", "3", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "step 3" in printed and "held-out" in printed
    mid = json.loads((tmp_path / "step3" / "eval_results.json").read_text())
    mid_weights = load_file(str(tmp_path / "step3" / "model.safetensors"))
    assert mid["step"] == 3 and 0 < mid["train_seconds"] < final["train_seconds"]
    assert any(not torch.equal(mid_weights[k], run_weights[k]) for k in run_weights)
    assert mid["metrics"]["epe"] != pytest.approx(final["metrics"]["epe"], abs=1e-6)
    steps = [r["step"] for r in log_records(tmp_path / "step3")]
    assert steps and max(steps) == 3 and not any(r.get("event") == "end" for r in log_records(tmp_path / "step3"))
    assert json.loads((tmp_path / "step3" / "training_config.json").read_text())["lr_schedule"] == "multistep:4:5e-4"

    # errors: a non-empty output, a checkpoint of another step, a corrupt checkpoint, a run without --step
    assert run_main(export_main, [str(out), str(tmp_path / "step3"), "--step", "3"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert run_main(export_main, [str(out / "checkpoints" / "checkpoint_0"), str(tmp_path / "x"), "--step", "6"]) == 2
    assert "step 3, not of --step 6" in capsys.readouterr().err
    assert run_main(export_main, [str(out), str(tmp_path / "y")]) == 2
    assert "--step" in capsys.readouterr().err
    broken = tmp_path / "run" / "checkpoints" / "checkpoint_0"
    shutil.copytree(out / "checkpoints" / "checkpoint_0", broken)
    with open(broken / "model.safetensors", "r+b") as f:
        f.seek(-4, os.SEEK_END)
        f.write(b"\0\0\0\1")
    assert run_main(export_main, [str(broken), str(tmp_path / "z"), "--no-eval"]) == 2
    assert "does not match its SHA-256" in capsys.readouterr().err


def test_trainer_state_is_json_and_a_legacy_pickle_resumes_without_free_unpickling(uninterrupted, tmp_path, capsys):
    """The trainer state is in ``trainer_state.json`` (no pickle in a new checkpoint). A checkpoint of the older
    format (the state in accelerate's ``custom_checkpoint_0.pkl``) still resumes to the uninterrupted weights,
    its pickle read with ``weights_only=True``: one that would run code is refused with one error line."""
    import pickle

    from sg_stereo.commands.train import main as train_main
    from sg_stereo.training.checkpoints import read_trainer_state, write_manifest

    cfg, result, out = uninterrupted
    ckpt = out / "checkpoints" / "checkpoint_0"
    assert not list(ckpt.glob("custom_checkpoint_*.pkl"))
    state = read_trainer_state(ckpt)
    assert state["step"] == 3 and state["initial_metrics"] == result["initial_metrics"]

    legacy = tmp_path / "legacy"
    shutil.copytree(ckpt, legacy / "checkpoints" / "checkpoint_0")
    old = legacy / "checkpoints" / "checkpoint_0"
    saved = json.loads((old / "trainer_state.json").read_text())
    torch.save(saved.pop("trainer_state"), old / "custom_checkpoint_0.pkl")
    (old / "trainer_state.json").write_text(json.dumps(saved))
    write_manifest(old)
    assert read_trainer_state(old) == state
    resumed = train(TrainingConfig(**{**cfg.to_dict(), "output_dir": str(legacy), "resume": "latest"}))
    assert resumed["resumed_step"] == 3 and resumed["initial_metrics"] == result["initial_metrics"]
    a, b = load_file(str(out / "model.safetensors")), load_file(str(legacy / "model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)

    class RunsCode:
        def __reduce__(self):
            return (os.system, ("echo unpickled > " + str(tmp_path / "ran"),))

    evil = tmp_path / "evil"
    shutil.copytree(old, evil / "checkpoints" / "checkpoint_0")
    with open(evil / "checkpoints" / "checkpoint_0" / "custom_checkpoint_0.pkl", "wb") as f:
        pickle.dump({"step": RunsCode()}, f)
    write_manifest(evil / "checkpoints" / "checkpoint_0")
    with pytest.raises(CorruptCheckpointError, match="plain values"):
        read_trainer_state(evil / "checkpoints" / "checkpoint_0")
    code = train_main(["--backbone", "msnet2d", "--max-disp", "32", "--dataset", "synthetic", "--data-root",
                       str(cfg.data_root), "--synthetic-max-disp", "32", "--crop-size", "32", "64",
                       "--output-dir", str(evil), "--resume", "latest", "--no-progress-bar", "--num-workers", "0"])
    assert code == 2 and not (tmp_path / "ran").exists()
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and "plain values" in err[0], err
