"""Evaluation during training: the held-out split, scored by :func:`sg_stereo.evaluation.evaluate` through
a :class:`~sg_stereo.StereoPredictor`, exactly as ``scripts/evaluate.py`` scores a saved model (same
loader, same padding, same masking rule), so ``eval_results.json`` and the card hold the numbers a user
gets from the saved model directory.
"""

from __future__ import annotations

import os
from typing import Any, Optional

from ..evaluation import DEFAULT_SPLITS, evaluate, evaluation_max_disp, load_eval_dataset
from ..inference import StereoPredictor
from .arguments import TrainingConfig
from .data import data_root, loader_options


def held_out_split(cfg: TrainingConfig) -> Optional[str]:
    """The held-out split of the run (``eval_split``, else the dataset's default); None: no evaluation."""
    split = cfg.eval_split if cfg.eval_split is not None else DEFAULT_SPLITS[cfg.dataset]
    return None if split in ("none", "") else split


def held_out_set(cfg: TrainingConfig, split: str, model_max_disp: float):
    """The held-out pairs (uint8 images, no augmentation), loaded as ``scripts/evaluate.py`` loads them."""
    max_disp = evaluation_max_disp(cfg.dataset, model_max_disp)
    return load_eval_dataset(cfg.dataset, data_root(cfg), split, max_disp=max_disp,
                             **loader_options(cfg, cfg.eval_list_file))


def recipe_held_out_set(recipe: str | os.PathLike, train_pairs: Optional[int] = None,
                        max_disp: Optional[float] = None, test_pairs: Optional[int] = None):
    """``(cfg, root, dataset)``: the synthetic held-out split of a training recipe (YAML), its finalpass pairs
    (uint8 images, no augmentation), generated into the recipe's cache folder first if it is not there.

    ``train_pairs`` generates the set with that many training pairs instead of the recipe's (the held-out
    pairs do not depend on it); ``test_pairs`` generates that many held-out pairs instead of the recipe's
    ``synthetic_test_pairs`` (held-out pair ``i`` is seeded by its index alone, so a larger set begins with the
    recipe's own pairs); ``max_disp`` is the evaluation mask's bound (``0 < gt < max_disp``).

    Raises:
        ValueError: the recipe does not train on a generated synthetic set, or ``test_pairs`` < 1.
    """
    from .data import ensure_synthetic

    overrides = {} if train_pairs is None else {"synthetic_pairs": train_pairs}
    if test_pairs is not None:
        if test_pairs < 1:
            raise ValueError(f"test_pairs must be at least 1, got {test_pairs}")
        overrides["synthetic_test_pairs"] = test_pairs
    cfg = TrainingConfig.from_yaml(recipe, **overrides)
    if not cfg.dataset_spec.generated:
        raise ValueError(f"{recipe} does not train on a generated synthetic set")
    root = ensure_synthetic(cfg)
    return cfg, root, load_eval_dataset("synthetic", root, "test", max_disp=max_disp, pass_="finalpass")


def evaluate_held_out(model, dataset, cfg: TrainingConfig, accelerator, progress: bool = False) -> dict[str, Any]:
    """``{"metrics": summary["all"], "summary": summary, "seconds": ...}`` of ``model`` (unwrapped) on
    ``dataset``.

    The main process evaluates (the same code path as ``scripts/evaluate.py``, hence the same numbers) while
    the others wait; every process returns the main process's result."""
    result = None
    if accelerator.is_main_process:
        scored = evaluate(StereoPredictor(model), dataset, dataset_name=cfg.dataset, max_images=cfg.eval_max_pairs,
                          progress=progress)
        summary = scored["summary"]
        result = {"metrics": summary.get("all"), "summary": summary, "seconds": scored["seconds"]}
    if accelerator.num_processes > 1:
        from accelerate.utils import broadcast_object_list

        box = [result]
        broadcast_object_list(box, from_process=0)
        result = box[0]
    return result
