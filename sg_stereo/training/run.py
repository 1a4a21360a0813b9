"""One training run's parts (:class:`Run`): Accelerate, data, model, optimiser, schedule, state, logs, and
the actions the loop takes on them (evaluate, checkpoint, write the model directory, log)."""

from __future__ import annotations

import logging
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import torch

from ..modeling_sg import count_parameters
from .accounting import start_record
from .arguments import MAIN_JOB_STEPS, TrainingConfig
from .checkpoints import (CorruptCheckpointError, TrainerState, accelerate_state_dir, next_checkpoint_number,
                          read_trainer_state, resumable_checkpoint, save_checkpoint, save_model_directory,
                          verify_checkpoint)
from .data import ensure_synthetic, mixed_in_config, training_loader, training_set
from .held_out import evaluate_held_out, held_out_set, held_out_split
from .models import build_model, build_optimizer
from .run_logging import LossWindow, RunLogger, setup_logging
from .schedules import build_scheduler, parse_interval

logger = logging.getLogger("sg_stereo.training")


@dataclass(kw_only=True)
class Run:
    """Everything one training run holds, built by :func:`start_run` (keywords only)."""

    cfg: TrainingConfig
    accelerator: Any
    model: Any
    optimizer: Any
    loader: Any
    scheduler: Any
    state: TrainerState
    run_log: RunLogger
    eval_set: Any
    eval_split: Optional[str]
    total_steps: int
    batches_per_epoch: int
    checkpoint_every: int
    eval_every: int
    resume_from: Optional[Path]
    t_start: float
    resumed_step: Optional[int] = None  # the checkpoint's step (None: a fresh start)
    self_supervised: Any = None  # SelfSupervisedSettings of a run without ground truth (None: supervised)
    teacher: Any = None  # the frozen starting model of a self-supervised run (its pseudo-labels)
    last_summary: Optional[dict] = None  # every mask of the latest evaluation
    last_loss: float = float("nan")
    seen_names: list = field(default_factory=list)  # the first samples of this process (ranks.json)

    @property
    def unwrapped(self):
        return self.accelerator.unwrap_model(self.model)

    @property
    def is_main(self) -> bool:
        return self.accelerator.is_main_process

    @property
    def pairs_per_batch(self) -> int:
        return self.cfg.batch_size * self.accelerator.num_processes

    def batches(self):
        """The batches of the current epoch from the current position (a resumed run skips those it saw)."""
        self.loader.set_epoch(self.state.epoch)
        skip = self.state.batch_in_epoch
        for batch in self.accelerator.skip_first_batches(self.loader, skip) if skip else self.loader:
            if len(self.seen_names) < 64:
                self.seen_names.extend(batch["name"])
            yield batch

    def evaluate(self, tag: str) -> Optional[dict]:
        if self.eval_set is None:
            return None
        result = evaluate_held_out(self.unwrapped, self.eval_set, self.cfg, self.accelerator,
                                   progress=self.is_main and self.cfg.progress_bar)
        m, self.last_summary = result["metrics"], result["summary"]
        logger.info("%s eval (%s, %d pairs, %.1fs): EPE %.3f px, D1 %.2f %%, bad-1 %.2f %%, bad-3 %.2f %%", tag,
                    self.eval_split, m["images"], result["seconds"], m["epe"], m["d1"], m["bad1"], m["bad3"])
        self.run_log.log({"step": self.state.step, "event": f"eval_{tag}", **{f"eval/{k}": v for k, v in m.items()}})
        return m

    def write_model(self, metrics: Optional[dict], extra: Optional[dict] = None):
        self.accelerator.wait_for_everyone()
        card = None
        if self.is_main:
            card = save_model_directory(self.unwrapped, self.cfg, self.state, metrics, self.eval_split, extra,
                                        self.last_summary)
        self.accelerator.wait_for_everyone()
        return card

    def constant_prediction(self) -> Optional[dict]:
        """The held-out scores of one constant disparity, the training ground truth's median (at most 100
        training pairs read): what the model must beat to have learnt matching, not only the prior."""
        if self.eval_set is None:
            return None
        from ..evaluation import constant_prediction, median_disparity

        value = median_disparity(self.loader.dataset.base, max_images=100)
        summary = constant_prediction(self.eval_set, value, max_images=self.cfg.eval_max_pairs)
        logger.info("constant prediction %.2f px (training median): held-out EPE %.3f px, D1 %.2f %%", value,
                    summary["all"]["epe"], summary["all"]["d1"])
        self.run_log.log({"step": self.state.step, "event": "constant_prediction", "value": value,
                          **{f"eval/{k}": v for k, v in summary["all"].items()}})
        return summary

    def checkpoint(self) -> None:
        path = save_checkpoint(self.accelerator, self.state, self.total_steps, self.cfg.to_dict())
        self.run_log.log({"step": self.state.step, "event": "checkpoint", "path": str(path)})

    def log_window(self, window: LossWindow, bar) -> None:
        """Log the loss of the last steps (the one host sync of a logging interval) and check it is finite."""
        loss, seconds, rate = window.close(self.accelerator)
        if not math.isfinite(loss):
            raise FloatingPointError(f"non-finite training loss {loss} in the steps up to {self.state.step}")
        self.state.train_seconds += seconds
        lr = self.scheduler.get_last_lr()[0]
        self.last_loss = loss
        self.run_log.log({"step": self.state.step, "epoch": self.state.epoch, "loss": loss, "lr": lr, "pairs_per_s": rate})
        if bar is not None:
            bar.set_postfix(loss=f"{loss:.4f}", lr=f"{lr:.2e}", pairs_s=f"{rate:.2f}", epoch=self.state.epoch)


def _accelerator(cfg: TrainingConfig):
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs, ProjectConfiguration

    output_dir = Path(cfg.output_dir)
    project = ProjectConfiguration(project_dir=str(output_dir), logging_dir=str(output_dir / "logs"),
                                   automatic_checkpoint_naming=True, total_limit=cfg.checkpoints_total_limit)
    return Accelerator(
        gradient_accumulation_steps=cfg.grad_accum, mixed_precision=cfg.mixed_precision, project_config=project,
        step_scheduler_with_optimizer=False,  # our schedule counts optimiser steps, whatever the process count
        cpu=cfg.cpu, kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=cfg.ddp_find_unused_parameters)],
    )


def _resume_target(cfg: TrainingConfig, accelerator) -> Optional[Path]:
    """The checkpoint to resume from (None: a fresh start, after clearing old runs with ``overwrite_output_dir``)."""
    output_dir = Path(cfg.output_dir)
    resume_from = None
    if cfg.resume == "latest":  # the newest checkpoint that verifies; a warning for each newer one that does not
        resume_from = resumable_checkpoint(output_dir, warn=accelerator.is_main_process)
        if resume_from is None:
            logger.info("resume=latest: no checkpoint in %s, starting from scratch", output_dir / "checkpoints")
    elif cfg.resume:
        resume_from = Path(cfg.resume)
        problem = verify_checkpoint(resume_from)
        if problem is not None:
            raise CorruptCheckpointError(f"resume={cfg.resume}: the checkpoint does not verify: {problem}")
    if resume_from is None and cfg.overwrite_output_dir and accelerator.is_main_process:
        for sub in ("checkpoints", "logs"):
            shutil.rmtree(output_dir / sub, ignore_errors=True)
    accelerator.wait_for_everyone()
    accelerator.project_configuration.iteration = next_checkpoint_number(output_dir)
    return resume_from


def resolve_self_supervision(cfg: TrainingConfig) -> bool:
    """Whether the run trains without ground truth (``self_supervised``; by default when a folder dataset has
    no ``disparity/``). Such a run fine-tunes: ``init_from`` defaults to the shipped model, and the SGConfig
    fields are set to the starting model's (a warning names any that the options had otherwise)."""
    from ..data.loaders.folder import folder_is_labelled

    labelled = not (cfg.dataset == "folder" and cfg.data_root and not folder_is_labelled(cfg.data_root))
    mode = (not labelled) if cfg.self_supervised is None else bool(cfg.self_supervised)
    if not labelled and not mode:
        from ..data.formats import StereoDataError

        raise StereoDataError(f"{cfg.data_root}: the folder has no disparity/ (no ground truth); train it with "
                         "self_supervised (the default for such a folder) or add disparity/")
    if not mode:
        return False
    if not cfg.init_from:
        from ..pretrained import default_model_path

        try:
            cfg.init_from = default_model_path()
        except FileNotFoundError as error:
            raise FileNotFoundError(f"self-supervised training fine-tunes a trained model: give init_from ({error})") from None
        logger.info("self-supervised: starting from the shipped model %s", cfg.init_from)
    start = Path(cfg.init_from)
    if start.is_dir() and (start / "config.json").is_file():
        from ..configuration_sg import SGConfig
        from .arguments import SG_CONFIG_FIELDS

        own = SGConfig.from_pretrained(start).to_dict()
        asked = cfg.sg_config().to_dict()
        from .arguments import ModelArguments

        defaults = ModelArguments()
        # warn about the options that were set (not at their default) and that the starting model overrides
        changed = [f"{name}={asked.get(name)!r} -> {own[name]!r}" for name in SG_CONFIG_FIELDS
                   if name in own and getattr(cfg, name) != getattr(defaults, name) and asked.get(name) != own[name]]
        for name in SG_CONFIG_FIELDS:
            if name in own:
                setattr(cfg, name, own[name])
        if changed:
            logger.warning("self-supervised: the model keeps the starting model's settings (%s)", ", ".join(changed))
    return True


def warn_emulated_bf16(mixed_precision: str, device: torch.device, flags: Optional[frozenset[str]] = None) -> bool:
    """Warn (and return True) when bf16 autocast is asked for on a CPU that only emulates bfloat16: there a
    training step takes many times longer than in float32 (about 20x on AVX2), while on a CPU with AVX512-BF16
    or AMX it takes about 0.6x (``benchmarks/training_speed.py``)."""
    from ..cpu import cpu_has_native_bf16

    if mixed_precision != "bf16" or torch.device(device).type != "cpu" or cpu_has_native_bf16(flags):
        return False
    logger.warning("mixed_precision=bf16 on a CPU without native bfloat16 (no avx512_bf16 or amx_bf16 flag): "
                   "bf16 is emulated there, many times slower than float32; leave --mixed_precision at 'no'")
    return True


def start_run(cfg: TrainingConfig) -> Run:
    """Validate ``cfg``, build every part of the run and restore the checkpoint to resume from."""
    from accelerate.utils import set_seed

    self_supervised = resolve_self_supervision(cfg)
    cfg.validate()
    t_start = time.perf_counter()
    torch.autograd.set_detect_anomaly(cfg.detect_anomaly)
    accelerator = _accelerator(cfg)
    setup_logging(accelerator.is_main_process)
    logger.info("training on %s (%d process%s, %s)", accelerator.device, accelerator.num_processes,
                "es" if accelerator.num_processes > 1 else "", accelerator.distributed_type)
    warn_emulated_bf16(cfg.mixed_precision, accelerator.device)
    resume_from = _resume_target(cfg, accelerator)

    set_seed(cfg.seed)
    if cfg.dataset_spec.generated:
        if accelerator.is_main_process:
            ensure_synthetic(cfg, is_main=True)
            mix = mixed_in_config(cfg)
            if mix is not None:
                ensure_synthetic(mix, is_main=True)
        accelerator.wait_for_everyone()
    model_config = cfg.sg_config()
    train_set = training_set(cfg, model_config.normalization)
    eval_split = held_out_split(cfg)
    if eval_split and "disparity" not in train_set.base.column_names:
        logger.info("the training set has no ground truth: no held-out evaluation (score the result with sg-stereo evaluate)")
        eval_split = None
    eval_set = held_out_set(cfg, eval_split, model_config.max_disp) if eval_split else None
    loader = training_loader(cfg, train_set, pin_memory=accelerator.device.type == "cuda")
    model = build_model(cfg)
    if cfg.freeze_backbone:
        model.freeze_backbone()
        logger.info("freeze_backbone: training the guided refinement alone (%d parameters)",
                    sum(p.numel() for p in model.parameters() if p.requires_grad))
    settings, teacher = None, None
    if self_supervised:
        from .arguments import self_supervised_settings

        settings = self_supervised_settings(cfg)
        if settings.pseudo_label_weight > 0:  # the starting model, frozen (a resumed run reloads it from init_from)
            teacher = build_model(cfg).to(accelerator.device).eval().requires_grad_(False)
        logger.info("self-supervised objective: %s", settings)
    if cfg.channels_last:
        from ..optimization import use_channels_last

        use_channels_last(model)
    optimizer = build_optimizer(cfg, model)
    model, optimizer, loader = accelerator.prepare(model, optimizer, loader)
    batches_per_epoch = len(loader)
    if batches_per_epoch == 0:
        raise ValueError(f"the training set ({len(train_set)} pairs) holds no full batch of {cfg.batch_size} x "
                         f"{accelerator.num_processes} process(es); lower batch_size")
    steps_per_epoch = math.ceil(batches_per_epoch / cfg.grad_accum)
    total_steps = (int(cfg.max_steps) if cfg.max_steps is not None else
                   int(math.ceil(cfg.epochs * steps_per_epoch)) if cfg.epochs is not None else MAIN_JOB_STEPS)
    scheduler = accelerator.prepare(build_scheduler(getattr(optimizer, "optimizer", optimizer), cfg.lr_schedule, cfg.lr,
                                                    total_steps, steps_per_epoch))
    state = TrainerState()  # saved in trainer_state.json (save_checkpoint), not as an accelerate pickle
    unwrapped = accelerator.unwrap_model(model)
    logger.info("%s: %d parameters (%d at inference), %d training pairs, %d batches/epoch/process, %d steps",
                cfg.backbone, count_parameters(unwrapped), count_parameters(unwrapped, inference_only=True),
                len(train_set), batches_per_epoch, total_steps)
    if resume_from is not None:
        logger.info("resuming from %s", resume_from)
        with accelerate_state_dir(resume_from) as state_dir:
            accelerator.load_state(str(state_dir))
        state.load_state_dict(read_trainer_state(resume_from))
        logger.info("resumed at step %d (epoch %d, batch %d of the epoch)", state.step, state.epoch, state.batch_in_epoch)
        if state.num_processes != accelerator.num_processes:
            logger.warning("the checkpoint was written by %d process(es), this run has %d: the position inside the "
                           "epoch and the data order differ from an uninterrupted run", state.num_processes,
                           accelerator.num_processes)
    else:
        state.init_model = start_record(cfg.init_from)  # its hours, before the folder at init_from can change
    state.num_processes = accelerator.num_processes
    resumed_step = state.step if resume_from is not None else None
    run_log = RunLogger(Path(cfg.output_dir) / "logs", accelerator.is_main_process, cfg.report_to, keep_until_step=resumed_step)
    run = Run(cfg=cfg, accelerator=accelerator, model=model, optimizer=optimizer, loader=loader, scheduler=scheduler,
              state=state, run_log=run_log, eval_set=eval_set, eval_split=eval_split, total_steps=total_steps,
              batches_per_epoch=batches_per_epoch,
              checkpoint_every=parse_interval(cfg.checkpoint_every, steps_per_epoch, "checkpoint_every"),
              eval_every=parse_interval(cfg.eval_every, steps_per_epoch, "eval_every"),
              resume_from=resume_from, t_start=t_start, resumed_step=resumed_step, self_supervised=settings,
              teacher=teacher)
    run_log.log({"event": "start", "step": state.step, "resumed_from": str(resume_from) if resume_from else None,
                 "num_processes": accelerator.num_processes, "total_steps": total_steps, "steps_per_epoch": steps_per_epoch})
    return run
