"""What a run writes: ``save_state`` checkpoints (with :class:`TrainerState`) and the model directory.

* ``output_dir/checkpoints/checkpoint_N``: ``accelerator.save_state`` (model, optimiser, scheduler, RNG
  states), ``trainer_state.json`` (the :class:`TrainerState` and the run's settings: JSON, not a pickle that
  ``accelerate`` would read back with ``weights_only=False``; :func:`read_trainer_state`), then
  ``manifest.json`` (every file's size and SHA-256), written last: a folder without it is an interrupted save. Before resuming, the checkpoint is
  verified against its manifest (:func:`verify_checkpoint`); ``resume="latest"`` falls back to the newest
  checkpoint that verifies (:func:`resumable_checkpoint`), with a warning naming each one it skips.
* ``output_dir``: ``save_pretrained`` of the model, ``README.md`` (model card), ``training_config.json``
  and ``eval_results.json``.
* :func:`export_checkpoint` turns one ``checkpoint_N`` back into such a model directory (scored on the run's
  held-out split), so that any checkpoint, not only the last, can be evaluated, compared and shipped.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import re
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Optional

from .accounting import file_sha256

CHECKPOINT_STATE_FILE = "trainer_state.json"
CHECKPOINT_MANIFEST_FILE = "manifest.json"
CHECKPOINT_MODEL_FILE = "model.safetensors"  # what ``save_state`` writes for the one prepared model
# Where checkpoints written before the trainer state moved into trainer_state.json held it (accelerate's
# register_for_checkpointing pickle); read with torch.load(weights_only=True), a dict of plain values.
LEGACY_TRAINER_STATE_FILE = "custom_checkpoint_0.pkl"

logger = logging.getLogger("sg_stereo.training")


class CorruptCheckpointError(RuntimeError):
    """No checkpoint to resume from verifies (truncated, altered or missing files)."""


@dataclass
class TrainerState:
    """What a checkpoint needs besides model/optimiser/scheduler/RNG (saved by ``save_state``)."""

    step: int = 0
    epoch: int = 0
    batch_in_epoch: int = 0
    pairs_seen: int = 0
    train_seconds: float = 0.0
    num_processes: int = 1
    initial_metrics: Optional[dict] = None
    last_metrics: Optional[dict] = None
    #: The run's start as it was when the run began (:func:`sg_stereo.training.accounting.start_record`): the
    #: digest of its weights and the training seconds behind it. None for a run from random weights.
    init_model: Optional[dict] = None

    def state_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for k, v in state.items():
            if hasattr(self, k):
                setattr(self, k, v)

    def advance(self, batches_per_epoch: int) -> None:
        """One optimiser step done (the position inside the epoch was counted per batch)."""
        self.step += 1
        if self.batch_in_epoch >= batches_per_epoch:
            self.epoch += 1
            self.batch_in_epoch = 0


def _checkpoint_number(path: Path) -> int:
    m = re.fullmatch(r"checkpoint_(\d+)", Path(path).name)
    return int(m.group(1)) if m else -1


def checkpoint_dirs(output_dir: str | os.PathLike) -> list[Path]:
    """``output_dir/checkpoints/checkpoint_N`` folders, oldest first."""
    base = Path(output_dir) / "checkpoints"
    if not base.is_dir():
        return []
    found = [(_checkpoint_number(p), p) for p in base.iterdir() if p.is_dir()]
    return [p for n, p in sorted(found) if n >= 0]


def latest_checkpoint(output_dir: str | os.PathLike) -> Optional[Path]:
    """The newest complete checkpoint (one whose ``trainer_state.json`` was written), or None. Its files are
    not read: :func:`resumable_checkpoint` is the one that verifies them."""
    complete = [p for p in checkpoint_dirs(output_dir) if (p / CHECKPOINT_STATE_FILE).is_file()]
    return complete[-1] if complete else None


def _checkpoint_files(path: Path) -> list[Path]:
    return sorted(p for p in path.rglob("*") if p.is_file() and p.name != CHECKPOINT_MANIFEST_FILE)


def write_manifest(path: str | os.PathLike) -> Path:
    """Write ``path/manifest.json``: the size and SHA-256 of every other file of the checkpoint (atomically,
    through a temporary file, so that a manifest on disk is always whole)."""
    path = Path(path)
    files = {p.relative_to(path).as_posix(): {"size": p.stat().st_size, "sha256": file_sha256(p)}
             for p in _checkpoint_files(path)}
    tmp = path / (CHECKPOINT_MANIFEST_FILE + ".tmp")
    tmp.write_text(json.dumps({"format": 1, "files": files}, indent=1) + "\n")
    os.replace(tmp, path / CHECKPOINT_MANIFEST_FILE)
    return path / CHECKPOINT_MANIFEST_FILE


def _safetensors_problem(path: Path) -> Optional[str]:
    """Why ``path`` is not a whole safetensors file (its header and the data size it declares), or None."""
    size = path.stat().st_size
    try:
        with open(path, "rb") as f:
            (n,) = struct.unpack("<Q", f.read(8))
            if n > size - 8:
                return f"{path.name}: {size} bytes, shorter than its own header"
            header = json.loads(f.read(n))
    except (struct.error, ValueError, UnicodeDecodeError):
        return f"{path.name}: not a safetensors file (unreadable header)"
    end = max((int(v["data_offsets"][1]) for k, v in header.items() if k != "__metadata__"), default=0)
    if 8 + n + end != size:
        return f"{path.name}: {size} bytes, its header declares {8 + n + end}"
    return None


def verify_checkpoint(path: str | os.PathLike) -> Optional[str]:
    """Why the checkpoint folder ``path`` cannot be resumed from, or None when it verifies.

    A checkpoint with a manifest must have every listed file at its size and SHA-256. One written before
    manifests existed (it has ``trainer_state.json`` but no manifest) is checked structurally: every
    safetensors file must be as long as its header declares.
    """
    path = Path(path)
    if not path.is_dir():
        return "no such folder"
    if not (path / CHECKPOINT_STATE_FILE).is_file():
        return f"incomplete save (no {CHECKPOINT_STATE_FILE})"
    manifest = path / CHECKPOINT_MANIFEST_FILE
    if not manifest.is_file():
        for p in _checkpoint_files(path):
            if p.suffix == ".safetensors" and (problem := _safetensors_problem(p)):
                return problem
        return None
    try:
        files = json.loads(manifest.read_text())["files"]
    except (ValueError, KeyError, TypeError):
        return f"{CHECKPOINT_MANIFEST_FILE} is unreadable"
    for name, entry in files.items():
        f = path / name
        if not f.is_file():
            return f"{name} is missing"
        if f.stat().st_size != entry["size"]:
            return f"{name} has {f.stat().st_size} bytes, the manifest says {entry['size']}"
        if file_sha256(f) != entry["sha256"]:
            return f"{name} does not match its SHA-256 in the manifest"
    return None


def resumable_checkpoint(output_dir: str | os.PathLike, warn: bool = True) -> Optional[Path]:
    """The newest checkpoint under ``output_dir`` that verifies (:func:`verify_checkpoint`); None when there
    is none at all. Each newer one that fails is named in one warning line (``warn``).

    Raises:
        CorruptCheckpointError: there are complete checkpoints, and none of them verifies.
    """
    complete = [p for p in checkpoint_dirs(output_dir) if (p / CHECKPOINT_STATE_FILE).is_file()]
    skipped = []
    for path in reversed(complete):
        problem = verify_checkpoint(path)
        if problem is None:
            return path
        skipped.append(f"{path.name} ({problem})")
        if warn:
            logger.warning("checkpoint %s does not verify, skipping it: %s", path, problem)
    if skipped:
        raise CorruptCheckpointError(f"no checkpoint in {Path(output_dir) / 'checkpoints'} verifies: "
                                     + "; ".join(skipped))
    return None


def next_checkpoint_number(output_dir: str | os.PathLike) -> int:
    """Automatic naming continues after the newest folder so that no checkpoint is ever overwritten."""
    existing = checkpoint_dirs(output_dir)
    return _checkpoint_number(existing[-1]) + 1 if existing else 0


def read_trainer_state(path: str | os.PathLike) -> dict[str, Any]:
    """The :class:`TrainerState` values of the checkpoint folder ``path``: ``trainer_state.json``'s
    ``trainer_state``, or, in a checkpoint written before it held them, the legacy pickle read with
    ``torch.load(weights_only=True)`` (plain values only; nothing in a checkpoint is unpickled freely).

    Raises:
        CorruptCheckpointError: neither is there or readable.
    """
    path = Path(path)
    try:
        saved = json.loads((path / CHECKPOINT_STATE_FILE).read_text())
    except (OSError, ValueError) as error:
        raise CorruptCheckpointError(f"{path}: {CHECKPOINT_STATE_FILE} is unreadable ({error})") from None
    if isinstance(saved.get("trainer_state"), dict):
        return saved["trainer_state"]
    legacy = path / LEGACY_TRAINER_STATE_FILE
    if legacy.is_file():
        import pickle

        import torch

        try:
            state = torch.load(legacy, map_location="cpu", weights_only=True)
        except (pickle.UnpicklingError, RuntimeError, EOFError) as error:
            raise CorruptCheckpointError(f"{legacy}: not a trainer state of plain values ({error})") from None
        if isinstance(state, dict):
            return state
    raise CorruptCheckpointError(f"{path}: no trainer state (neither in {CHECKPOINT_STATE_FILE} nor {legacy.name})")


@contextlib.contextmanager
def accelerate_state_dir(path: str | os.PathLike) -> Iterator[Path]:
    """The folder to hand ``accelerator.load_state``: ``path`` itself, or, for a checkpoint that still holds
    the legacy trainer-state pickle, a temporary folder of links to its files without it. ``load_state``
    unpickles such files with ``weights_only=False`` and refuses a folder whose count of them differs from
    the registered objects; :func:`read_trainer_state` reads the state safely instead."""
    path = Path(path)
    legacy = [p for p in path.iterdir() if re.fullmatch(r"custom_checkpoint_\d+\.pkl", p.name)]
    if not legacy:
        yield path
        return
    with tempfile.TemporaryDirectory(prefix="sg_stereo_resume_") as tmp:
        for p in path.iterdir():
            if p not in legacy:
                os.symlink(p.resolve(), Path(tmp) / p.name)
        yield Path(tmp)


def save_checkpoint(accelerator, state: TrainerState, total_steps: int, config: dict[str, Any]) -> Optional[Path]:
    """``save_state`` into the next ``checkpoint_N`` (every process), then ``trainer_state.json`` and the
    manifest (main process, once every process has written its files)."""
    path = Path(accelerator.project_dir) / "checkpoints" / f"checkpoint_{accelerator.save_iteration}"
    accelerator.save_state()
    accelerator.wait_for_everyone()
    if accelerator.is_main_process:
        (path / CHECKPOINT_STATE_FILE).write_text(json.dumps(
            {"step": state.step, "epoch": state.epoch, "batch_in_epoch": state.batch_in_epoch,
             "total_steps": total_steps, "trainer_state": state.state_dict(), "config": config}, indent=2) + "\n")
        write_manifest(path)
    accelerator.wait_for_everyone()
    return path


def save_model_directory(model, cfg, state: TrainerState, metrics: Optional[dict], eval_split: Optional[str],
                         extra: Optional[dict] = None, summary: Optional[dict] = None):
    """``save_pretrained`` + ``README.md`` card + ``training_config.json`` + ``eval_results.json`` into
    ``cfg.output_dir`` (call from the main process with the unwrapped model). Returns the card.

    ``metrics`` is the ``all`` mask of :func:`sg_stereo.evaluation.evaluate`'s summary, ``summary`` the
    whole summary (every mask)."""
    from ..model_card import card_for_training_run

    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(out)
    settings = cfg.to_dict()
    (out / "training_config.json").write_text(json.dumps(settings, indent=2) + "\n")
    results = {"step": state.step, "epoch": state.epoch, "dataset": cfg.dataset, "eval_split": eval_split,
               "metrics": metrics, "initial_metrics": state.initial_metrics, "summary": summary}
    if state.init_model is not None:
        results["init_model"] = state.init_model
    results.update(extra or {})
    (out / "eval_results.json").write_text(json.dumps(results, indent=2) + "\n")
    card = card_for_training_run(model, settings, metrics, eval_split, step=state.step,
                                 initial_metrics=state.initial_metrics, extra=extra)
    card.save(str(out / "README.md"))
    return card


def checkpoint_for_step(output_dir: str | os.PathLike, step: int) -> Path:
    """The ``checkpoint_N`` folder of ``output_dir`` written at optimiser step ``step`` (the folders are
    numbered in save order, not by step: their ``trainer_state.json`` says the step).

    Raises:
        FileNotFoundError: no complete checkpoint of that step, naming the steps there are.
    """
    steps = {}
    for path in checkpoint_dirs(output_dir):
        if (path / CHECKPOINT_STATE_FILE).is_file():
            steps[int(json.loads((path / CHECKPOINT_STATE_FILE).read_text())["step"])] = path
    if step not in steps:
        have = ", ".join(str(s) for s in sorted(steps)) or "none"
        raise FileNotFoundError(f"{Path(output_dir) / 'checkpoints'}: no checkpoint of step {step} (steps there: {have})")
    return steps[step]


def export_checkpoint(checkpoint: str | os.PathLike, output_dir: str | os.PathLike, evaluate: bool = True,
                      progress: bool = False) -> dict[str, Any]:
    """Write the model of the checkpoint folder ``checkpoint`` as a model directory ``output_dir``, the one a
    run writes (:func:`save_model_directory`: weights, config, card, ``training_config.json``,
    ``eval_results.json``), scored on the run's held-out split unless ``evaluate`` is False.

    The checkpoint is verified first (:func:`verify_checkpoint`). The model is rebuilt from the run's own
    settings (``trainer_state.json``) and its weights are loaded strictly; the trainer state (step, training
    seconds, initial metrics) comes from :func:`read_trainer_state`. ``eval_results.json`` gains
    ``exported_from`` (the checkpoint's folder name) and ``train_seconds`` up to that step, and
    ``logs/train_log.jsonl`` is the run's log up to that step (when the run's log is beside the checkpoints),
    so the directory can be shipped like a run's final model (``scripts/ship_model.py``). Returns
    ``eval_results.json``'s content.

    Raises:
        CorruptCheckpointError: the checkpoint does not verify, or its weights do not fit the model.
        FileNotFoundError: no such checkpoint folder.
    """
    from safetensors.torch import load_file

    from ..modeling_sg import SGStereoModel
    from .arguments import TrainingConfig
    from .held_out import held_out_set, held_out_split

    path = Path(checkpoint)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such checkpoint folder")
    problem = verify_checkpoint(path)
    if problem is not None:
        raise CorruptCheckpointError(f"{path}: {problem}")
    saved = json.loads((path / CHECKPOINT_STATE_FILE).read_text())
    out = Path(output_dir)
    if out.resolve() == path.resolve() or path.resolve() in out.resolve().parents:
        raise ValueError(f"{out}: the export must not be written into the checkpoint it reads")
    cfg = TrainingConfig.from_dict({**saved["config"], "output_dir": str(out)})
    model = SGStereoModel(cfg.sg_config())
    weights = path / CHECKPOINT_MODEL_FILE
    if not weights.is_file():
        raise CorruptCheckpointError(f"{path}: no {CHECKPOINT_MODEL_FILE} (not a checkpoint of one sg_stereo model)")
    result = model.load_state_dict(load_file(str(weights)), strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise CorruptCheckpointError(
            f"{weights}: the weights do not fit the run's {cfg.backbone} model ({len(result.missing_keys)} missing, "
            f"{len(result.unexpected_keys)} unexpected keys, e.g. "
            f"{(result.missing_keys + result.unexpected_keys)[0]})")
    model.eval()
    state = TrainerState()
    state.load_state_dict(read_trainer_state(path))
    state.step, state.epoch = int(saved["step"]), int(saved["epoch"])

    metrics = summary = None
    split = held_out_split(cfg) if evaluate else None
    if split is not None:
        from ..evaluation import evaluate as score
        from ..inference import StereoPredictor

        dataset = held_out_set(cfg, split, model.config.max_disp)
        scored = score(StereoPredictor(model), dataset, dataset_name=cfg.dataset, max_images=cfg.eval_max_pairs,
                       progress=progress)
        summary = scored["summary"]
        metrics = summary.get("all")
        logger.info("%s (step %d) on %s: EPE %.3f px, D1 %.2f %%, bad-3 %.2f %%", path.name, state.step, split,
                    metrics["epe"], metrics["d1"], metrics["bad3"])
    extra = {"train_seconds": round(state.train_seconds, 2), "total_steps": saved.get("total_steps"),
             "exported_from": f"checkpoints/{path.name}"}
    save_model_directory(model, cfg, state, metrics, split, extra, summary)
    log = path.parent.parent / "logs" / "train_log.jsonl"
    if log.is_file():
        records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
        kept = [r for r in records if r.get("step", 0) <= state.step and r.get("event") != "end"]  # "end": the run's
        (out / "logs").mkdir(parents=True, exist_ok=True)
        (out / "logs" / "train_log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in kept))
    return json.loads((out / "eval_results.json").read_text())


def push_model_to_hub(model, card, repo_id: str, private: bool = False) -> None:
    """Weights and config first (transformers' push writes its own README), then our card over it."""
    model.push_to_hub(repo_id, private=private, commit_message="Upload SG stereo model")
    card.push_to_hub(repo_id, commit_message="Upload model card")
