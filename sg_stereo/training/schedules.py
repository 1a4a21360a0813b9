"""Intervals (``500`` steps or ``2ep`` epochs) and learning-rate schedules.

``lr_schedule`` syntax:

* ``constant``: :func:`transformers.get_scheduler`'s ``constant``.
* ``multistep:M1:LR1,M2:LR2,...`` (the ``multistep:`` prefix may be left out): ``lr`` until milestone
  ``M1``, then ``LR1`` until ``M2``... (absolute learning rates; the official recipes' step decays). The
  paper's KITTI protocol is ``lr=1e-3`` with ``multistep:200ep:1e-4,500ep:1e-5`` for 800 epochs.
* ``onecycle`` or ``onecycle:PCT``: IGEV-Stereo's OneCycle (linear warm-up from ``lr/25`` to ``lr`` over
  ``PCT`` of the steps, default 0.01, then linear decay to ``lr/25/1e4``).
* ``cosine``: transformers' ``cosine`` (decay to 0 over the run); ``cosine:WARMUP`` (steps or ``Nep``):
  a linear warm-up reaching ``lr`` at step ``WARMUP - 1`` (transformers' warm-up starts at 0 and reaches
  ``lr`` one step later, hence our own), then the same cosine decay.

Every schedule is a ``LambdaLR`` of plain functions: its ``state_dict`` holds only the step counter, so a
resumed run follows the configuration exactly.
"""

from __future__ import annotations

import math
import re
from typing import Any, Callable

import torch

SCHEDULES = ("constant", "multistep", "onecycle", "cosine")


def sigma_at(step: int, sigma: float, sigma_start: float | None, schedule_steps: int) -> float:
    """The SG target width at optimiser step ``step``: ``sigma_start`` at step 0, decayed geometrically to
    ``sigma`` at ``schedule_steps``, then ``sigma`` (just ``sigma`` without a schedule)."""
    if sigma_start is None or schedule_steps <= 0 or step >= schedule_steps:
        return float(sigma)
    return float(sigma_start) * (float(sigma) / float(sigma_start)) ** (max(step, 0) / schedule_steps)


def parse_interval(spec: Any, steps_per_epoch: int, what: str = "interval") -> int:
    """``"500"`` -> 500 optimiser steps, ``"2ep"`` -> 2 epochs of steps, ``None``/``0`` -> 0 (never)."""
    if spec is None:
        return 0
    text = str(spec).strip().lower()
    if text in ("", "0", "none", "no", "off"):
        return 0
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*(ep|epoch|epochs|s|steps?)?", text)
    if not m:
        raise ValueError(f"{what}: expected a number of steps (e.g. 500) or epochs (e.g. 2ep), got {spec!r}")
    value = float(m.group(1))
    unit = m.group(2) or "s"
    if unit.startswith("ep"):
        return int(round(value * steps_per_epoch))
    if not value.is_integer():
        raise ValueError(f"{what}: a number of steps must be an integer, got {spec!r}")
    return int(value)


def _split(spec: str) -> tuple[str, str]:
    text = (spec or "constant").strip()
    kind, _, arg = text.partition(":")
    kind = kind.lower()
    if kind not in SCHEDULES and ":" in text:
        return "multistep", text  # "200:1e-4,500:1e-5"
    return kind, arg


def _multistep(spec: str, arg: str, base_lr: float, steps_per_epoch: int) -> Callable[[int], float]:
    stages = []
    for item in filter(None, (s.strip() for s in arg.split(","))):
        parts = item.split(":")
        if len(parts) != 2:
            raise ValueError(f"lr_schedule multistep: expected MILESTONE:LR items, got {item!r} in {spec!r}")
        try:
            lr = float(parts[1])
        except ValueError:
            raise ValueError(f"lr_schedule multistep: bad learning rate {parts[1]!r} in {spec!r}") from None
        stages.append((parse_interval(parts[0], steps_per_epoch, "lr_schedule milestone"), lr))
    if not stages:
        raise ValueError(f"lr_schedule multistep needs at least one MILESTONE:LR, got {spec!r}")
    if any(b[0] <= a[0] for a, b in zip(stages, stages[1:])):
        raise ValueError(f"lr_schedule multistep: milestones must increase, got {spec!r}")
    stages_t = tuple(stages)

    def multistep(step: int) -> float:
        lr = base_lr
        for milestone, value in stages_t:
            if step >= milestone:
                lr = value
        return lr / base_lr
    return multistep


def _onecycle(spec: str, arg: str, total: int) -> Callable[[int], float]:
    pct = float(arg) if arg else 0.01
    if not 0 < pct < 1:
        raise ValueError(f"lr_schedule onecycle: PCT must be in (0, 1), got {spec!r}")
    up = max(1.0, pct * total - 1.0)
    end = max(up + 1.0, total - 1.0)
    start, final = 1.0 / 25.0, 1.0 / 25.0 / 1e4

    def onecycle(step: int) -> float:
        if step <= up:
            return start + (1.0 - start) * step / up
        return max(final, 1.0 + (final - 1.0) * min(1.0, (step - up) / (end - up)))
    return onecycle


def _cosine(arg: str, total: int, steps_per_epoch: int) -> Callable[[int], float]:
    warmup = parse_interval(arg, steps_per_epoch, "lr_schedule cosine warm-up")

    def cosine(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        t = min(1.0, (step - warmup) / max(1, total - warmup))
        return 0.5 * (1.0 + math.cos(math.pi * t))
    return cosine


def build_scheduler(optimizer: torch.optim.Optimizer, spec: str, base_lr: float, total_steps: int,
                    steps_per_epoch: int) -> torch.optim.lr_scheduler.LambdaLR:
    """The learning-rate scheduler of ``spec`` (see the module docstring) over ``total_steps`` optimiser steps."""
    kind, arg = _split(spec)
    total = max(1, int(total_steps))
    if kind == "constant" and arg:
        raise ValueError(f"lr_schedule 'constant' takes no argument, got {spec!r}")
    if kind == "constant" or (kind == "cosine" and not arg):  # transformers' own schedules
        from transformers import get_scheduler

        return get_scheduler(kind, optimizer, num_warmup_steps=0, num_training_steps=total)
    if kind == "multistep":
        factor = _multistep(spec, arg, base_lr, steps_per_epoch)
    elif kind == "onecycle":
        factor = _onecycle(spec, arg, total)
    elif kind == "cosine":
        factor = _cosine(arg, total, steps_per_epoch)
    else:
        raise ValueError(f"unknown lr_schedule {spec!r}: use constant, multistep:M:LR,..., onecycle[:PCT] or cosine[:WARMUP]")
    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def lr_lambda_factory(spec: str, base_lr: float, total_steps: int, steps_per_epoch: int) -> Callable[[int], float]:
    """The multiplicative factor of ``base_lr`` for optimiser step ``i`` (0-based) under ``spec``: the
    function the scheduler of :func:`build_scheduler` applies (raises ``ValueError`` on a bad ``spec``)."""
    probe = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=base_lr)
    return build_scheduler(probe, spec, base_lr, total_steps, steps_per_epoch).lr_lambdas[0]
