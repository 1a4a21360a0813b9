"""What a run writes: ``save_state`` checkpoints (with :class:`TrainerState`) and the model directory.

* ``output_dir/checkpoints/checkpoint_N``: ``accelerator.save_state`` (model, optimiser, scheduler, RNG
  states, :class:`TrainerState`) plus ``trainer_state.json``, written last: a folder without it is an
  interrupted save and is never resumed from.
* ``output_dir``: ``save_pretrained`` of the model, ``README.md`` (model card), ``training_config.json``
  and ``eval_results.json``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

CHECKPOINT_STATE_FILE = "trainer_state.json"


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
    """The newest complete checkpoint (one whose ``trainer_state.json`` was written), or None."""
    complete = [p for p in checkpoint_dirs(output_dir) if (p / CHECKPOINT_STATE_FILE).is_file()]
    return complete[-1] if complete else None


def next_checkpoint_number(output_dir: str | os.PathLike) -> int:
    """Automatic naming continues after the newest folder so that no checkpoint is ever overwritten."""
    existing = checkpoint_dirs(output_dir)
    return _checkpoint_number(existing[-1]) + 1 if existing else 0


def save_checkpoint(accelerator, state: TrainerState, total_steps: int, config: dict[str, Any]) -> Optional[Path]:
    """``save_state`` into the next ``checkpoint_N`` (every process), then ``trainer_state.json`` (main)."""
    path = Path(accelerator.project_dir) / "checkpoints" / f"checkpoint_{accelerator.save_iteration}"
    accelerator.save_state()
    if accelerator.is_main_process:
        (path / CHECKPOINT_STATE_FILE).write_text(json.dumps(
            {"step": state.step, "epoch": state.epoch, "batch_in_epoch": state.batch_in_epoch,
             "total_steps": total_steps, "config": config}, indent=2) + "\n")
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
    results.update(extra or {})
    (out / "eval_results.json").write_text(json.dumps(results, indent=2) + "\n")
    card = card_for_training_run(model, settings, metrics, eval_split, step=state.step,
                                 initial_metrics=state.initial_metrics, extra=extra)
    card.save(str(out / "README.md"))
    return card


def push_model_to_hub(model, card, repo_id: str, private: bool = False) -> None:
    """Weights and config first (transformers' push writes its own README), then our card over it."""
    model.push_to_hub(repo_id, private=private, commit_message="Upload SG stereo model")
    card.push_to_hub(repo_id, commit_message="Upload model card")
