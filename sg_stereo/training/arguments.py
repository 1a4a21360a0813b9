"""The settings of a training run (:class:`TrainingConfig`); their command line (``HfArgumentParser``) is
:mod:`sg_stereo.commands.train`.

Every field is a ``--flag`` of ``scripts/train.py`` (``--d-ext`` and ``--d_ext`` both work) and a key of
the ``--config`` YAML preset; flags given on the command line override the preset's values.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

from ..backbone_specs import known_backbone_names
from ..configuration_sg import INTERPOLATION_MODES, LOSS_NAMES, SGConfig
from ..data.registry import DatasetSpec, dataset_names, get_dataset_spec
from .schedules import lr_lambda_factory, parse_interval

#: Datasets a run can train on: every evaluation dataset but Middlebury (an evaluation set only); ``folder`` is
#: your own left/, right/, disparity/ folders (:func:`sg_stereo.data.load_folder`).
DATASETS = dataset_names(trainable=True)
AUGMENTATIONS = ("crop", "color", "igev")
MIXED_PRECISION = ("no", "fp16", "bf16")
REPORT_TO = ("auto", "jsonl", "tensorboard")
#: The main job (``make train``, the README's measured run): SG-GwcNet-g on a generated synthetic set, this
#: preset. With no arguments ``scripts/train.py`` runs the package defaults instead (SG-MSNet2D on the same
#: data, ``configs/synthetic_sg_msnet2d.yaml``).
MAIN_JOB_PRESET = "configs/synthetic_sg_gwcnet-g.yaml"
#: Optimiser steps when neither ``max_steps`` nor ``epochs`` is set: the main job's budget, and the defaults'.
MAIN_JOB_STEPS = 400


def _help(text: str) -> dict:
    return {"help": text}


@dataclass
class TrainingConfig:
    """Everything a training run needs. Every field is a ``--flag`` of ``scripts/train.py``
    (underscores or dashes) and a key of the ``--config`` YAML file."""

    # ---------------------------------------------------------------- model
    backbone: str = field(default="msnet2d", metadata=_help(f"stereo network: {', '.join(known_backbone_names())}"))
    max_disp: Optional[int] = field(default=None, metadata=_help(
        "disparity range [0, max_disp) of the model (multiple of 16); default 192, or synthetic_max_disp for --dataset synthetic"))
    d_ext: int = field(default=16, metadata=_help("SG range extension in pixels on both sides (0 with trilinear = official network)"))
    interpolation: str = field(default="bilinear", metadata=_help(f"cost-volume upsampling: {', '.join(INTERPOLATION_MODES)}"))
    loss: str = field(default="sg", metadata=_help(f"training loss: {', '.join(LOSS_NAMES)}"))
    sigma: float = field(default=0.5, metadata=_help("Sampling-Gaussian width in bins of the supervised distribution"))
    sg_lambda: float = field(default=0.5, metadata=_help("weight of the cosine term of the SG loss"))
    model_kwargs: dict = field(default_factory=dict, metadata=_help(
        "further SGConfig fields as JSON, e.g. '{\"train_iters\": 8}'"))
    head_init_scale: Optional[float] = field(default=None, metadata=_help(
        "fresh models only: multiply the initial weights of the layers that produce the logits (the one-channel "
        "classifier convolutions) by this factor and zero their biases, so that training starts from wide, "
        "unsaturated distributions (e.g. 0.1); default: the official initialisation"))
    warmup_loss: Optional[str] = field(default=None, metadata=_help(
        f"loss of the first warmup_loss_steps steps ({', '.join(LOSS_NAMES)}), e.g. smooth_l1 before SG; the "
        "saved model keeps --loss"))
    warmup_loss_steps: int = field(default=0, metadata=_help("optimiser steps trained with warmup_loss"))
    sigma_start: Optional[float] = field(default=None, metadata=_help(
        "SG target width (bins) at step 0, decayed geometrically to --sigma over sigma_schedule_steps (a wide "
        "target first, the paper's sigma at the end); the saved model keeps --sigma"))
    sigma_schedule_steps: int = field(default=0, metadata=_help("optimiser steps of the sigma_start -> sigma decay"))
    init_from: Optional[str] = field(default=None, metadata=_help(
        "initial weights: a save_pretrained directory (or Hub id) or an official checkpoint file (.tar/.pth/.ckpt/.safetensors)"))

    # ---------------------------------------------------------------- data
    dataset: str = field(default="synthetic", metadata=_help(f"training data: {', '.join(DATASETS)}"))
    data_root: Optional[str] = field(default=None, metadata=_help(
        "dataset root (kitti-mix: a folder holding kitti2012/ and kitti2015/, or 'ROOT2012,ROOT2015'; "
        "folder: a folder holding left/, right/, disparity/ and optionally valid/ and splits/{train,val}.txt); "
        "synthetic: where the generated set lives (default: a folder under synthetic_cache)"))
    train_split: Optional[str] = field(default=None, metadata=_help("training split (default: train)"))
    eval_split: Optional[str] = field(default=None, metadata=_help("held-out split (default: test for SceneFlow/synthetic, val for KITTI and folder); 'none' disables evaluation"))
    sceneflow_pass: str = field(default="finalpass", metadata=_help("SceneFlow pass: finalpass or cleanpass"))
    list_file: Optional[str] = field(default=None, metadata=_help("SceneFlow: GwcNet-style training list (relative to data_root)"))
    eval_list_file: Optional[str] = field(default=None, metadata=_help("SceneFlow: GwcNet-style evaluation list"))
    synthetic_cache: str = field(default=".cache/synthetic", metadata=_help("cache folder of generated synthetic sets"))
    synthetic_pairs: int = field(default=400, metadata=_help("synthetic: training pairs to generate"))
    synthetic_test_pairs: int = field(default=16, metadata=_help("synthetic: held-out pairs to generate"))
    synthetic_size: list[int] = field(default_factory=lambda: [96, 192], metadata=_help("synthetic: image size H W"))
    synthetic_max_disp: int = field(default=64, metadata=_help("synthetic: largest disparity of the generated scenes"))
    synthetic_seed: int = field(default=0, metadata=_help("synthetic: generator seed"))
    synthetic_textures: str = field(default="mixed", metadata=_help(
        "synthetic: textures of the scenes: mixed (photographs shipped by scikit-image and procedural ones), "
        "natural or procedural"))
    synthetic_photometric: bool = field(default=True, metadata=_help(
        "synthetic: lighting/colour differences between the views, noise and blur"))
    synthetic_workers: Optional[int] = field(default=None, metadata=_help(
        "synthetic: processes rendering the set (default: one per CPU core); the set does not depend on it"))
    crop_size: list[int] = field(default_factory=lambda: [64, 128], metadata=_help("random training crop H W"))
    augment: str = field(default="crop", metadata=_help(
        "augmentation: crop (random crop only: PSMNet/GwcNet/MSNet protocol), color (+ colour jitter), igev (IGEV-Stereo's)"))
    batch_size: int = field(default=4, metadata=_help("pairs per process and step"))
    num_workers: int = field(default=0, metadata=_help("DataLoader worker processes"))
    eval_max_pairs: Optional[int] = field(default=None, metadata=_help("evaluate on at most this many held-out pairs"))

    # ---------------------------------------------------------------- optimisation
    optimizer: str = field(default="adamw", metadata=_help("adamw or adam"))
    lr: float = field(default=1e-3, metadata=_help("base learning rate"))
    weight_decay: float = field(default=1e-2, metadata=_help("weight decay (AdamW: decoupled)"))
    adam_beta1: float = field(default=0.9, metadata=_help("Adam beta1"))
    adam_beta2: float = field(default=0.999, metadata=_help("Adam beta2"))
    adam_eps: float = field(default=1e-8, metadata=_help("Adam epsilon"))
    lr_schedule: str = field(default="constant", metadata=_help(
        "constant | multistep:M:LR,... | onecycle[:PCT] | cosine[:WARMUP]; milestones in steps or Nep (epochs)"))
    max_grad_norm: Optional[float] = field(default=None, metadata=_help("clip the gradient norm (IGEV: 1.0)"))
    max_steps: Optional[int] = field(default=None, metadata=_help(
        f"optimiser steps to train (overrides epochs; neither set: {MAIN_JOB_STEPS}, the main job's budget)"))
    epochs: Optional[float] = field(default=None, metadata=_help("epochs to train when max_steps is not set"))
    grad_accum: int = field(default=1, metadata=_help("gradient accumulation steps"))
    mixed_precision: str = field(default="no", metadata=_help("no, fp16 or bf16"))
    seed: int = field(default=1, metadata=_help("seed of the initialisation, shuffling and augmentation"))
    ddp_find_unused_parameters: bool = field(default=False, metadata=_help("DDP find_unused_parameters"))
    cpu: bool = field(default=False, metadata=_help("force the CPU even when an accelerator is present"))
    channels_last: bool = field(default=False, metadata=_help(
        "store the convolutions channels-last during training: same results up to float rounding; "
        "benchmarks/training_speed.py measures 0.84x the step time for MSNet2D at 64x128, batch 4, but 1.07x for "
        "GwcNet-g at 256x512, so it is off by default"))
    threads: Optional[int] = field(default=None, metadata=_help("torch intra-op threads for this run (the previous count is restored when it ends)"))
    detect_anomaly: bool = field(default=False, metadata=_help(
        "torch.autograd.set_detect_anomaly and a finite-loss check on every step (slow: one host sync per step)"))

    # ---------------------------------------------------------------- output
    output_dir: str = field(default="outputs/sg-msnet2d-synthetic", metadata=_help("model directory (checkpoints/ and logs/ inside)"))
    overwrite_output_dir: bool = field(default=False, metadata=_help("delete old checkpoints and logs of output_dir first"))
    resume: Optional[str] = field(default=None, metadata=_help("resume from a checkpoint folder, or 'latest' (newest in output_dir; fresh start if none)"))
    checkpoint_every: Optional[str] = field(default="100", metadata=_help("save_state every N steps (or Nep); 0 disables"))
    checkpoints_total_limit: Optional[int] = field(default=2, metadata=_help("keep at most this many checkpoints"))
    eval_every: Optional[str] = field(default="0", metadata=_help("evaluate (and write the model directory) every N steps (or Nep); 0: only at the end"))
    eval_before_training: bool = field(default=True, metadata=_help("evaluate the initial model first (the card reports it)"))
    logging_every: int = field(default=10, metadata=_help("log the training loss (and check that it is finite) every N steps"))
    report_to: str = field(default="auto", metadata=_help("auto (JSON lines + TensorBoard if installed), jsonl, tensorboard"))
    progress_bar: bool = field(default=True, metadata=_help("show a tqdm progress bar"))
    model_name: Optional[str] = field(default=None, metadata=_help("name in the model card (default: the output folder's name)"))
    push_to_hub: Optional[str] = field(default=None, metadata=_help("push the final model to this Hub repo (weights, then the card)"))
    hub_private: bool = field(default=False, metadata=_help("create the Hub repo private"))

    def __post_init__(self) -> None:
        for name in ("crop_size", "synthetic_size"):
            value = getattr(self, name)
            if isinstance(value, (list, tuple)):
                setattr(self, name, tuple(int(v) for v in value))
        for name in ("checkpoint_every", "eval_every"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, str):
                setattr(self, name, str(value))
        if isinstance(self.model_kwargs, str):
            self.model_kwargs = json.loads(self.model_kwargs) if self.model_kwargs.strip() else {}

    @property
    def dataset_spec(self) -> DatasetSpec:
        """The facts of ``dataset`` (:mod:`sg_stereo.data.registry`)."""
        return get_dataset_spec(self.dataset)

    @property
    def resolved_max_disp(self) -> int:
        if self.max_disp is not None:
            return int(self.max_disp)
        return int(self.synthetic_max_disp) if self.dataset_spec.generated else 192

    def sg_config(self) -> SGConfig:
        """The model configuration these settings describe (raises ``ValueError`` naming a bad field)."""
        kwargs = dict(self.model_kwargs)
        kwargs.update(max_disp=self.resolved_max_disp, d_ext=self.d_ext, interpolation=self.interpolation,
                      loss=self.loss, sigma=self.sigma, sg_lambda=self.sg_lambda)
        return SGConfig(backbone=self.backbone, **kwargs)

    def validate(self) -> None:
        """Check the fields; raises ``ValueError`` naming the offending one."""
        def choice(name: str, allowed: Sequence[str]) -> None:
            if getattr(self, name) not in allowed:
                raise ValueError(f"TrainingConfig.{name} must be one of {list(allowed)}, got {getattr(self, name)!r}")

        for name, allowed in (("dataset", DATASETS), ("augment", AUGMENTATIONS), ("mixed_precision", MIXED_PRECISION),
                              ("report_to", REPORT_TO), ("optimizer", ("adamw", "adam")),
                              ("sceneflow_pass", ("finalpass", "cleanpass"))):
            choice(name, allowed)
        for name in ("batch_size", "grad_accum", "logging_every", "synthetic_pairs"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"TrainingConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.synthetic_textures not in ("mixed", "natural", "procedural"):
            raise ValueError(f"TrainingConfig.synthetic_textures must be one of ['mixed', 'natural', 'procedural'], "
                             f"got {self.synthetic_textures!r}")
        if self.warmup_loss is not None and self.warmup_loss not in LOSS_NAMES:
            raise ValueError(f"TrainingConfig.warmup_loss must be one of {list(LOSS_NAMES)}, got {self.warmup_loss!r}")
        if self.warmup_loss_steps < 0:
            raise ValueError(f"TrainingConfig.warmup_loss_steps must be >= 0, got {self.warmup_loss_steps!r}")
        if self.warmup_loss_steps and self.warmup_loss is None:
            raise ValueError("TrainingConfig.warmup_loss_steps is set but warmup_loss is not")
        if self.sigma_start is not None and not (self.sigma_start > 0 and math.isfinite(self.sigma_start)):
            raise ValueError(f"TrainingConfig.sigma_start must be a finite number > 0, got {self.sigma_start!r}")
        if self.sigma_schedule_steps < 0:
            raise ValueError(f"TrainingConfig.sigma_schedule_steps must be >= 0, got {self.sigma_schedule_steps!r}")
        if (self.sigma_start is None) != (self.sigma_schedule_steps == 0):
            raise ValueError("TrainingConfig.sigma_start and sigma_schedule_steps must be set together")
        if self.head_init_scale is not None and not (self.head_init_scale >= 0 and math.isfinite(self.head_init_scale)):
            raise ValueError(f"TrainingConfig.head_init_scale must be a finite number >= 0, got {self.head_init_scale!r}")
        if self.num_workers < 0:
            raise ValueError(f"TrainingConfig.num_workers must be >= 0, got {self.num_workers!r}")
        for name in ("crop_size", "synthetic_size"):
            v = getattr(self, name)
            if len(v) != 2 or min(v) <= 0:
                raise ValueError(f"TrainingConfig.{name} must be two positive integers H W, got {v!r}")
        for name in ("max_steps", "epochs"):
            if getattr(self, name) is not None and getattr(self, name) < 0:
                raise ValueError(f"TrainingConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.lr > 0:
            raise ValueError(f"TrainingConfig.lr must be > 0, got {self.lr!r}")
        if not self.dataset_spec.generated and not self.data_root:
            raise ValueError(f"TrainingConfig.data_root is required for dataset {self.dataset!r}")
        m = self.sg_config().input_multiple
        if self.crop_size[0] % m or self.crop_size[1] % m:
            raise ValueError(f"TrainingConfig.crop_size {self.crop_size} must be multiples of {m} for {self.backbone}")
        for name in ("checkpoint_every", "eval_every"):
            parse_interval(getattr(self, name), 1, name)  # syntax check
        lr_lambda_factory(self.lr_schedule, self.lr, 1, 1)  # syntax check
        if self.resume is not None and self.resume != "latest" and not Path(self.resume).is_dir():
            raise ValueError(f"TrainingConfig.resume: no checkpoint folder {self.resume}")

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}

    @classmethod
    def from_dict(cls, values: dict[str, Any], source: str = "config") -> "TrainingConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        clean = {}
        for key, value in values.items():
            k = key.replace("-", "_")
            if k not in names:
                raise ValueError(f"{source}: unknown training option {key!r}")
            clean[k] = value
        return cls(**clean)

    @classmethod
    def from_yaml(cls, path: str | os.PathLike, **overrides: Any) -> "TrainingConfig":
        """Read a YAML preset; ``overrides`` (e.g. parsed flags) win over its values."""
        import yaml

        with open(path) as f:
            values = yaml.safe_load(f) or {}
        if not isinstance(values, dict):
            raise ValueError(f"{path}: expected a mapping of training options, got {type(values).__name__}")
        values.update(overrides)
        return cls.from_dict(values, source=str(path))
