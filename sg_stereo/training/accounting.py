"""How many hours of training lie behind a model, across the runs that fine-tuned one another in turn.

Each model directory a run writes records its own optimiser time (``train_seconds`` in ``eval_results.json``); a
shipped model records the total behind it (``accumulated_train_seconds``). A run's start is named by
``training_config.json``'s ``init_from``, a path, and the folder at that path can change: the shipped model is
replaced by the very runs that started from it. So a run records its start when it begins, as
``init_model`` in its trainer state and its ``eval_results.json``:

    {"weights_sha256": "<SHA-256 of the start's model.safetensors>", "train_seconds": <the hours behind it, in s>}

:func:`training_contributions` reads that record where a model has one, and follows ``init_from`` only for models
written before runs recorded their start. Seconds are counted per training run (a run and its exported steps are
one run, named by the time its log starts) and per start (named by the digest of its weights), so that a start or a
run reached twice is counted once.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any, Optional, Union

logger = logging.getLogger("sg_stereo.training")

#: The weights file of a model directory (``save_pretrained``).
WEIGHTS_FILE = "model.safetensors"

Key = Union[tuple, Path]


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def weights_sha256(model: Path) -> Optional[str]:
    """SHA-256 of a model directory's ``model.safetensors`` (or of a checkpoint file), None without one."""
    model = Path(model)
    path = model / WEIGHTS_FILE if model.is_dir() else model
    return file_sha256(path) if path.is_file() else None


def run_key(model: Path) -> Key:
    """The training run that ``model``'s recorded seconds belong to. A run's folder and its exported steps carry the
    same log up to their step, so the first record of ``logs/train_log.jsonl`` (the run's start, with its time) names
    the run; a model without a log is its own run."""
    log = Path(model) / "logs" / "train_log.jsonl"
    if log.is_file():
        with log.open() as f:
            first = f.readline().strip()
        if first:
            record = json.loads(first)
            if record.get("event") == "start" and record.get("time") is not None:
                return ("run started at", float(record["time"]))
    return Path(model).resolve()


def merge(*parts: dict) -> dict:
    """Per-run seconds of several models: a run reached twice (a run and its exported step) counts its larger figure."""
    merged: dict = {}
    for part in parts:
        for key, seconds in part.items():
            merged[key] = max(merged.get(key, 0.0), seconds)
    return merged


def resolve_model_path(path: str, root: Optional[Path] = None) -> Path:
    """A model path as a tool recorded it: absolute as it is; relative to the working directory if it exists there,
    else to ``root`` (the folder that holds ``pretrained/``: the repository)."""
    p = Path(path)
    return p if p.is_absolute() or p.exists() or root is None else Path(root) / p


def _start_key(sha: Optional[str], model: Path) -> Key:
    return ("weights", sha) if sha else Path(model).resolve()


def training_contributions(model: Path, seen: frozenset = frozenset(), root: Optional[Path] = None) -> dict[Key, float]:
    """The training seconds behind ``model`` (a run folder, an exported checkpoint or a shipped model with an
    ``eval_results.json``), by run and start:

    * a model that records ``accumulated_train_seconds`` is one entry with that total, named by its weights;
    * any other adds its own ``train_seconds`` (under :func:`run_key`) to those of its start: the ``init_model``
      record it carries, or, for a model written before runs recorded their start, the model its ``init_from``
      names now.

    Empty where nothing is recorded; a cycle of starts stops where it closes. A relative ``init_from`` is read
    against the working directory, else ``root``."""
    model = Path(model)
    results = model / "eval_results.json"
    if not results.is_file() or model.resolve() in seen:
        return {}
    r = json.loads(results.read_text())
    if r.get("accumulated_train_seconds") is not None:
        return {_start_key(weights_sha256(model), model): float(r["accumulated_train_seconds"])}
    own = {run_key(model): float(r.get("train_seconds") or 0.0)}
    return merge(own, start_contributions(model, seen | {model.resolve()}, root))


def start_contributions(model: Path, seen: frozenset = frozenset(), root: Optional[Path] = None) -> dict[Key, float]:
    """The training seconds behind the model that ``model``'s run started from; empty for a run from random weights."""
    model = Path(model)
    results = model / "eval_results.json"
    record = json.loads(results.read_text()).get("init_model") if results.is_file() else None
    cfg = model / "training_config.json"
    init = json.loads(cfg.read_text()).get("init_from") if cfg.is_file() else None
    if record and record.get("train_seconds") is not None:
        if init:
            now = resolve_model_path(init, root)
            sha = weights_sha256(now) if now.exists() else None
            if sha is not None and sha != record.get("weights_sha256"):
                logger.info("%s: its start %s now holds other weights; the hours recorded when the run began are used",
                            model, init)
        return {_start_key(record.get("weights_sha256"), model / "init_model"): float(record["train_seconds"])}
    return training_contributions(resolve_model_path(init, root), seen, root) if init else {}


def start_record(init_from: Optional[str], root: Optional[Path] = None) -> Optional[dict[str, Any]]:
    """What a run records of its start when it begins: the digest of the start's weights and the training seconds
    behind it (:func:`training_contributions`, summed). None for a run from random weights or a Hub id (whose hours
    are not recorded here)."""
    if not init_from:
        return None
    path = resolve_model_path(init_from, root)
    if not path.exists():
        return None
    sha = weights_sha256(path)
    seconds = sum(training_contributions(path, root=root).values()) if path.is_dir() else 0.0
    return {"weights_sha256": sha, "train_seconds": round(seconds, 2)}
