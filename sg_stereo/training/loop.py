"""The training loop, :func:`train`: set up (:func:`~sg_stereo.training.run.start_run`), then per
optimiser step: forward/backward, clip, step, schedule, log, checkpoint, evaluate; then :func:`finish`."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

from ..self_supervised import self_supervised_loss
from ..threads import torch_threads
from .arguments import TrainingConfig
from .checkpoints import push_model_to_hub
from .models import parameter_digest
from .run import Run, start_run
from .run_logging import LossWindow
from .schedules import sigma_at

logger = logging.getLogger("sg_stereo.training")


def train(cfg: TrainingConfig) -> dict[str, Any]:
    """Run training as configured. Returns a summary dict (final and initial metrics, steps, timings).

    Call it once per process as ``scripts/train.py`` does (under ``accelerate launch`` every process runs it).
    Accelerate keeps process-wide state: later calls in the same Python process must use the same
    ``mixed_precision`` and ``cpu`` settings. The torch thread count ``cfg.threads`` sets is restored on return.
    """
    with torch_threads(cfg.threads):  # ``cfg.threads`` holds for this run only
        return _train(cfg)


def _train(cfg: TrainingConfig) -> dict[str, Any]:
    run = start_run(cfg)
    acc, model, state = run.accelerator, run.model, run.state
    if run.resume_from is None and cfg.eval_before_training:
        state.initial_metrics = run.evaluate("initial")
    model.train()
    bar = _progress_bar(run)
    window = LossWindow(acc.device)
    try:
        while state.step < run.total_steps:
            for batch in run.batches():
                with acc.accumulate(model):
                    if run.self_supervised is not None:
                        loss, parts = self_supervised_loss(model, batch["left"], batch["right"], run.self_supervised,
                                                           run.teacher)
                        if state.step % cfg.logging_every == 0 and acc.sync_gradients:
                            run.run_log.log({"step": state.step, "event": "self_supervised", **parts})
                    else:
                        loss = model(batch["left"], batch["right"], disparity=batch["disparity"], valid=batch["valid"],
                                     loss_settings=step_loss_settings(cfg, state.step)).loss
                    if cfg.detect_anomaly and not loss.isfinite().item():  # a host sync per step: only on request
                        raise FloatingPointError(f"non-finite training loss {loss.item()} at step {state.step}")
                    acc.backward(loss)
                    if acc.sync_gradients and cfg.max_grad_norm:
                        acc.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
                    run.optimizer.step()
                    run.optimizer.zero_grad(set_to_none=True)
                window.add(loss, run.pairs_per_batch)
                state.batch_in_epoch += 1
                state.pairs_seen += run.pairs_per_batch
                if not acc.sync_gradients:
                    continue  # accumulating: not an optimiser step yet
                if not acc.optimizer_step_was_skipped:
                    run.scheduler.step()
                state.advance(run.batches_per_epoch)
                if state.step % cfg.logging_every == 0 or state.step == run.total_steps:
                    run.log_window(window, bar)
                paused = window.clock()
                if run.checkpoint_every and state.step % run.checkpoint_every == 0:
                    run.checkpoint()
                if run.eval_every and state.step % run.eval_every == 0 and state.step < run.total_steps:
                    state.last_metrics = run.evaluate(f"step{state.step}")
                    run.write_model(state.last_metrics)
                window.pause(window.clock() - paused)  # pairs/s counts training time only
                if bar is not None:
                    bar.update(1)
                if state.step >= run.total_steps:
                    break
        return finish(run, window, bar)
    finally:
        window.clock.close()  # also when the loop raises


def step_loss_settings(cfg: TrainingConfig, step: int) -> dict[str, Any] | None:
    """The loss fields of optimiser step ``step`` (0-based) where they differ from the model's own: the
    warm-up loss for the first ``warmup_loss_steps``, the scheduled sigma for the first
    ``sigma_schedule_steps``. Passed to the forward; the model's config keeps the run's final loss and sigma."""
    settings: dict[str, Any] = {}
    if cfg.warmup_loss_steps and step < cfg.warmup_loss_steps:
        settings["loss"] = cfg.warmup_loss
    if cfg.sigma_schedule_steps:
        settings["sigma"] = sigma_at(step, cfg.sigma, cfg.sigma_start, cfg.sigma_schedule_steps)
    return settings or None


def _progress_bar(run: Run):
    if not (run.is_main and run.cfg.progress_bar):
        return None
    from tqdm.auto import tqdm

    return tqdm(total=run.total_steps, initial=run.state.step, desc=f"train {run.cfg.backbone}", unit="step",
                dynamic_ncols=True)


def _rank_report(run: Run) -> dict[str, Any]:
    """Each process's parameter digest and first samples (identical digests: the ranks stayed in sync)."""
    digest = parameter_digest(run.unwrapped)
    if run.accelerator.num_processes > 1:
        from accelerate.utils import gather_object

        digests, names = gather_object([digest]), gather_object([run.seen_names])
    else:
        digests, names = [digest], [run.seen_names]
    ranks = {"num_processes": run.accelerator.num_processes, "parameter_digests": digests,
             "in_sync": len(set(digests)) == 1, "first_samples": names}
    if not ranks["in_sync"]:
        logger.warning("parameters differ across processes: %s", digests)
    return ranks


def finish(run: Run, window: LossWindow, bar) -> dict[str, Any]:
    """Last checkpoint, final evaluation, model directory (and Hub push); returns the run's summary."""
    cfg, acc, state = run.cfg, run.accelerator, run.state
    if bar is not None:
        bar.close()
    state.train_seconds += window.elapsed() if window.batches else 0.0
    stopped = window.clock.stopped_seconds
    window.clock.close()
    if run.checkpoint_every and state.step % run.checkpoint_every != 0 and state.step > (run.resumed_step or 0):
        run.checkpoint()
    final = state.last_metrics = run.evaluate("final")
    constant = run.constant_prediction() if run.is_main else None
    ranks = _rank_report(run)
    extra = {"train_seconds": round(state.train_seconds, 2), "num_processes": acc.num_processes,
             "total_steps": run.total_steps, "final_loss": run.last_loss,
             "epochs_done": round(state.epoch + state.batch_in_epoch / run.batches_per_epoch, 3)}
    if constant is not None:
        extra["constant_prediction"] = constant
    card = run.write_model(final, extra)
    output_dir = Path(cfg.output_dir)
    if run.is_main:
        (output_dir / "logs").mkdir(parents=True, exist_ok=True)
        (output_dir / "logs" / "ranks.json").write_text(json.dumps(ranks, indent=2) + "\n")
        wall = time.perf_counter() - run.t_start
        run.run_log.log({"step": state.step, "event": "end", "wall_seconds": round(wall, 2),
                         "stopped_seconds": round(stopped, 2)})
        if cfg.push_to_hub:
            logger.info("pushing %s to the Hub repo %s", output_dir, cfg.push_to_hub)
            push_model_to_hub(run.unwrapped, card, cfg.push_to_hub, private=cfg.hub_private)
    run.run_log.close()
    acc.wait_for_everyone()
    result = {
        "output_dir": str(output_dir), "step": state.step, "epoch": state.epoch, "total_steps": run.total_steps,
        "metrics": final, "initial_metrics": state.initial_metrics, "final_loss": run.last_loss,
        "constant_prediction": constant,
        "train_seconds": state.train_seconds, "wall_seconds": time.perf_counter() - run.t_start,
        "stopped_seconds": stopped,
        "resumed_from": str(run.resume_from) if run.resume_from else None, "resumed_step": run.resumed_step,
        "num_processes": acc.num_processes, "parameters_in_sync": ranks["in_sync"], "is_main_process": run.is_main,
    }
    acc.end_training()
    return result
