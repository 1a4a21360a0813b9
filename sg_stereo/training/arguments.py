"""The settings of a training run, in three groups as transformers' example scripts keep theirs, parsed by
``HfArgumentParser((ModelArguments, DataArguments, TrainingArguments))`` (:mod:`sg_stereo.commands.train`):

* :class:`ModelArguments`: every :class:`~sg_stereo.SGConfig` argument, *derived* from it
  (:func:`sg_stereo.configuration_sg.config_fields`: one default and one help text, stated once, in the
  config), then the run's model-side options (initial weights, classifier rescaling, warm-up loss, sigma
  schedule);
* :class:`DataArguments`: the dataset, its generation when synthetic, crops, augmentation and batching;
* :class:`TrainingArguments`: the optimiser, the schedule, the budget and the output folder.

:class:`TrainingConfig` holds one of each and reads and writes their fields flat (``cfg.lr``,
``TrainingConfig(backbone="gwcnet-g", lr=1e-3)``), the way a ``--config`` YAML preset and a run's
``training_config.json`` spell them. Every field is a ``--flag`` of ``scripts/train.py`` (``--d-ext`` and
``--d_ext`` both work); flags given on the command line override the preset's values.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

from ..configuration_sg import LOSS_NAMES, SGConfig, config_fields
from ..data.registry import DatasetSpec, dataset_names, get_dataset_spec
from ..data.synthetic.scenes import GENERATOR_VERSION, GENERATOR_VERSIONS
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
#: The one model argument whose training default differs from :class:`SGConfig`'s: the range follows the data.
MAX_DISP_NOTE = "Training default: 192, or synthetic_max_disp for a generated synthetic set."


def _help(text: str) -> dict:
    return {"help": text}


def _fail(group: str, name: str, rule: str, value: Any) -> None:
    raise ValueError(f"{group}.{name} {rule}, got {value!r}")


def _choice(group: str, obj: Any, name: str, allowed: Sequence[str]) -> None:
    if getattr(obj, name) not in allowed:
        _fail(group, name, f"must be one of {list(allowed)}", getattr(obj, name))


# ==================================================================================================== model
#: The model-side options of a run that are not :class:`SGConfig` fields (they act during training only).
RUN_MODEL_FIELDS = [
    ("init_from", Optional[str], field(default=None, metadata=_help(
        "initial weights: a save_pretrained directory (or Hub id) or an official checkpoint file (.tar/.pth/.ckpt/.safetensors)"))),
    ("freeze_backbone", bool, field(default=False, metadata=_help(
        "train the guided refinement alone (needs refinement guided): the network's weights stay as init_from "
        "gave them, in eval mode, and the loss is the refinement's L1 term"))),
    ("refinement_lr", Optional[float], field(default=None, metadata=_help(
        "peak learning rate of the guided refinement's parameters, on the same schedule (default: lr); a fresh "
        "refinement trained with an already trained network wants more than the network's small fine-tuning lr"))),
    ("head_init_scale", Optional[float], field(default=None, metadata=_help(
        "fresh models only: multiply the initial weights of the layers that produce the logits (the one-channel "
        "classifier convolutions) by this factor and zero their biases, so that training starts from wide, "
        "unsaturated distributions (e.g. 0.1); default: the official initialisation"))),
    ("warmup_loss", Optional[str], field(default=None, metadata=_help(
        f"loss of the first warmup_loss_steps steps ({', '.join(LOSS_NAMES)}), e.g. smooth_l1 before SG; the "
        "saved model keeps --loss"))),
    ("warmup_loss_steps", int, field(default=0, metadata=_help("optimiser steps trained with warmup_loss"))),
    ("sigma_start", Optional[float], field(default=None, metadata=_help(
        "SG target width (bins) at step 0, decayed geometrically to --sigma over sigma_schedule_steps (a wide "
        "target first, the paper's sigma at the end); the saved model keeps --sigma"))),
    ("sigma_schedule_steps", int, field(default=0, metadata=_help("optimiser steps of the sigma_start -> sigma decay"))),
    ("self_supervised", Optional[bool], field(default=None, metadata=_help(
        "train without ground truth (sg_stereo.self_supervised: photometric reconstruction, occlusion masks, "
        "edge-aware smoothness, SG on the starting model's confident pixels); default: on for a folder dataset "
        "without disparity/. It fine-tunes a trained model: init_from (default: the shipped model), whose "
        "SGConfig settings the run takes"))),
    ("ssim_alpha", float, field(default=0.85, metadata=_help("self-supervised: SSIM share of the photometric error"))),
    ("smoothness_weight", float, field(default=0.5, metadata=_help(
        "self-supervised: weight of the edge-aware smoothness (0.5 and pseudo_label_weight 4 did best of the four "
        "settings docs/own_camera.md compares)"))),
    ("pseudo_label_weight", float, field(default=4.0, metadata=_help(
        "self-supervised: weight of the SG loss on the starting model's confident pixels (0: off)"))),
    ("pseudo_label_max_std", float, field(default=3.0, metadata=_help(
        "self-supervised: pixels where the starting model's distribution has a smaller std (px) are pseudo-labelled "
        "(the shipped model's std is 2 px at its sharpest: its bins are 4 px apart; 3 keeps about a fifth of a new "
        "domain's pixels)"))),
    ("lr_consistency_weight", float, field(default=0.0, metadata=_help(
        "self-supervised: weight of the left-right consistency term (the mirrored pair in the same batch: twice "
        "the compute; 0: off)"))),
    ("automask", bool, field(default=True, metadata=_help(
        "self-supervised: leave out pixels where the unwarped right image matches the left one better than the "
        "warped one (textureless regions, far background)"))),
]


def _sg_config_fields() -> list[tuple[str, Any, Any]]:
    """:class:`SGConfig`'s arguments as dataclass fields: its defaults, types and help texts."""
    out = []
    for f in config_fields():
        kind, default, text = f.type, f.default, f.help
        if f.name == "max_disp":
            kind, default, text = Optional[int], None, f"{text} {MAX_DISP_NOTE}"
        out.append((f.name, kind, field(default=default, metadata=_help(text))))
    return out


#: The names of the model arguments that are :class:`SGConfig` fields.
SG_CONFIG_FIELDS = tuple(f.name for f in config_fields())


def _validate_model(self) -> None:
    """Check the run's model-side options (the SGConfig fields are checked by :meth:`TrainingConfig.sg_config`)."""
    g = "TrainingConfig"
    if self.warmup_loss is not None and self.warmup_loss not in LOSS_NAMES:
        _fail(g, "warmup_loss", f"must be one of {list(LOSS_NAMES)}", self.warmup_loss)
    if self.warmup_loss_steps < 0:
        _fail(g, "warmup_loss_steps", "must be >= 0", self.warmup_loss_steps)
    if self.warmup_loss_steps and self.warmup_loss is None:
        raise ValueError(f"{g}.warmup_loss_steps is set but warmup_loss is not")
    if self.sigma_start is not None and not (self.sigma_start > 0 and math.isfinite(self.sigma_start)):
        _fail(g, "sigma_start", "must be a finite number > 0", self.sigma_start)
    if self.sigma_schedule_steps < 0:
        _fail(g, "sigma_schedule_steps", "must be >= 0", self.sigma_schedule_steps)
    if (self.sigma_start is None) != (self.sigma_schedule_steps == 0):
        raise ValueError(f"{g}.sigma_start and sigma_schedule_steps must be set together")
    if self.head_init_scale is not None and not (self.head_init_scale >= 0 and math.isfinite(self.head_init_scale)):
        _fail(g, "head_init_scale", "must be a finite number >= 0", self.head_init_scale)
    if self.refinement_lr is not None and not (self.refinement_lr > 0 and math.isfinite(self.refinement_lr)):
        _fail(g, "refinement_lr", "must be a finite number > 0", self.refinement_lr)
    if self.refinement_lr is not None and getattr(self, "refinement", "none") == "none":
        raise ValueError(f"{g}.refinement_lr is set but the model has no refinement: set refinement to 'guided'")
    if self.freeze_backbone and getattr(self, "refinement", "none") == "none":
        raise ValueError(f"{g}.freeze_backbone trains the guided refinement alone: set refinement to 'guided'")
    self_supervised_settings(self)  # raises on a bad weight


def self_supervised_settings(options: Any):
    """The :class:`~sg_stereo.self_supervised.SelfSupervisedSettings` of a run's options."""
    from ..self_supervised import SelfSupervisedSettings

    try:
        return SelfSupervisedSettings(float(options.ssim_alpha), float(options.smoothness_weight),
                                      float(options.pseudo_label_weight), float(options.pseudo_label_max_std),
                                      bool(options.automask), float(options.lr_consistency_weight))
    except ValueError as error:
        raise ValueError(f"TrainingConfig.{error}") from None


ModelArguments = dataclasses.make_dataclass(
    "ModelArguments", [*_sg_config_fields(), *RUN_MODEL_FIELDS],
    namespace={"_argument_group_name": "model (SGConfig fields, then training-only options)", "validate": _validate_model,
               "__module__": __name__,
               "__doc__": "The model: every SGConfig argument (its default and help), then the run's model-side options."})


# ==================================================================================================== data
@dataclass
class DataArguments:
    """The training and held-out data: which dataset, how a synthetic set is generated, crops and batches."""

    _argument_group_name = "data"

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
    synthetic_generator: str = field(default=GENERATOR_VERSION, metadata=_help(
        f"synthetic: scene generator version ({', '.join(GENERATOR_VERSIONS)}); 3 adds thin structures, curved, "
        "textureless and repeated-pattern surfaces and, with synthetic_photometric, camera effects (JPEG, "
        "vignetting, defocus, a vertical misalignment of up to 0.5 px)"))
    synthetic_textures: str = field(default="mixed", metadata=_help(
        "synthetic: textures of the scenes: mixed (photographs shipped by scikit-image and procedural ones), "
        "natural or procedural"))
    synthetic_photometric: bool = field(default=True, metadata=_help(
        "synthetic: lighting/colour differences between the views, noise and blur"))
    synthetic_mix_pairs: int = field(default=0, metadata=_help(
        "synthetic: training pairs of a second generated set mixed into the training split (0: none), e.g. the "
        "scenes a model was trained on before, kept while it learns a wider range; it shares seed, textures "
        "and photometric settings, and the held-out pairs stay those of the first set"))
    synthetic_mix_size: list[int] = field(default_factory=lambda: [256, 512], metadata=_help(
        "synthetic: image size H W of the mixed-in set"))
    synthetic_mix_max_disp: int = field(default=96, metadata=_help("synthetic: largest disparity of the mixed-in set"))
    synthetic_mix_generator: str = field(default=GENERATOR_VERSION, metadata=_help(
        "synthetic: scene generator version of the mixed-in set"))
    synthetic_workers: Optional[int] = field(default=None, metadata=_help(
        "synthetic: processes rendering the set (default: one per CPU core); the set does not depend on it"))
    crop_size: list[int] = field(default_factory=lambda: [64, 128], metadata=_help("random training crop H W"))
    augment: str = field(default="crop", metadata=_help(
        "augmentation: crop (random crop only: PSMNet/GwcNet/MSNet protocol), color (+ colour jitter), igev (IGEV-Stereo's)"))
    batch_size: int = field(default=4, metadata=_help("pairs per process and step"))
    num_workers: int = field(default=0, metadata=_help("DataLoader worker processes"))
    eval_max_pairs: Optional[int] = field(default=None, metadata=_help("evaluate on at most this many held-out pairs"))


    def __post_init__(self) -> None:
        for name in ("crop_size", "synthetic_size", "synthetic_mix_size"):
            value = getattr(self, name)
            if isinstance(value, (list, tuple)):
                setattr(self, name, tuple(int(v) for v in value))

    @property
    def dataset_spec(self) -> DatasetSpec:
        """The facts of ``dataset`` (:mod:`sg_stereo.data.registry`)."""
        return get_dataset_spec(self.dataset)

    def validate(self) -> None:
        g = "TrainingConfig"
        for name, allowed in (("dataset", DATASETS), ("augment", AUGMENTATIONS), ("sceneflow_pass", ("finalpass", "cleanpass")),
                              ("synthetic_textures", ("mixed", "natural", "procedural")),
                              ("synthetic_generator", GENERATOR_VERSIONS),
                              ("synthetic_mix_generator", GENERATOR_VERSIONS)):
            _choice(g, self, name, allowed)
        if int(self.synthetic_mix_pairs) < 0:
            _fail(g, "synthetic_mix_pairs", "must be >= 0", self.synthetic_mix_pairs)
        if self.synthetic_mix_pairs and not self.dataset_spec.generated:
            _fail(g, "synthetic_mix_pairs", f"mixes in a generated set, which needs a generated dataset, not {self.dataset!r}",
                  self.synthetic_mix_pairs)
        if self.synthetic_mix_pairs and int(self.synthetic_mix_max_disp) < 1:
            _fail(g, "synthetic_mix_max_disp", "must be >= 1", self.synthetic_mix_max_disp)
        for name in ("batch_size", "synthetic_pairs"):
            if int(getattr(self, name)) < 1:
                _fail(g, name, "must be >= 1", getattr(self, name))
        if self.num_workers < 0:
            _fail(g, "num_workers", "must be >= 0", self.num_workers)
        for name in ("crop_size", "synthetic_size", "synthetic_mix_size"):
            v = getattr(self, name)
            if len(v) != 2 or min(v) <= 0:
                _fail(g, name, "must be two positive integers H W", v)
        if not self.dataset_spec.generated and not self.data_root:
            raise ValueError(f"{g}.data_root is required for dataset {self.dataset!r}")


# ==================================================================================================== training
@dataclass
class TrainingArguments:
    """The optimisation (optimiser, schedule, budget, precision) and the output (folder, checkpoints, logs, Hub)."""

    _argument_group_name = "training"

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
        "GwcNet-g at 256x512, so it is off by default; on a 2-core AMD EPYC with only AVX2 it makes "
        "GwcNet-g's step 1.2-1.47x faster (docs/performance.md), so name it there"))
    threads: Optional[int] = field(default=None, metadata=_help("torch intra-op threads for this run (the previous count is restored when it ends)"))
    detect_anomaly: bool = field(default=False, metadata=_help(
        "torch.autograd.set_detect_anomaly and a finite-loss check on every step (slow: one host sync per step)"))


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
        for name in ("checkpoint_every", "eval_every"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, str):
                setattr(self, name, str(value))

    def validate(self) -> None:
        g = "TrainingConfig"
        for name, allowed in (("mixed_precision", MIXED_PRECISION), ("report_to", REPORT_TO), ("optimizer", ("adamw", "adam"))):
            _choice(g, self, name, allowed)
        for name in ("grad_accum", "logging_every"):
            if int(getattr(self, name)) < 1:
                _fail(g, name, "must be >= 1", getattr(self, name))
        for name in ("max_steps", "epochs"):
            if getattr(self, name) is not None and getattr(self, name) < 0:
                _fail(g, name, "must be >= 0", getattr(self, name))
        if not self.lr > 0:
            _fail(g, "lr", "must be > 0", self.lr)
        for name in ("checkpoint_every", "eval_every"):
            parse_interval(getattr(self, name), 1, name)  # syntax check
        lr_lambda_factory(self.lr_schedule, self.lr, 1, 1)  # syntax check
        if self.resume is not None and self.resume != "latest" and not Path(self.resume).is_dir():
            raise ValueError(f"{g}.resume: no checkpoint folder {self.resume}")


# ==================================================================================================== the run
#: The three groups, as ``TrainingConfig`` attributes.
GROUPS = (("model", ModelArguments), ("data", DataArguments), ("training", TrainingArguments))
#: Which group each option belongs to (the names are unique across groups).
OPTION_GROUP = {f.name: attr for attr, cls in GROUPS for f in dataclasses.fields(cls)}


class TrainingConfig:
    """Everything a training run needs: ``model`` (:class:`ModelArguments`), ``data`` (:class:`DataArguments`)
    and ``training`` (:class:`TrainingArguments`). Built from the three groups or from the options flat
    (``TrainingConfig(backbone="msnet2d", max_steps=200)``); every option reads and writes flat too
    (``cfg.lr``), and :meth:`to_dict` / :meth:`from_dict` / :meth:`from_yaml` use the flat names of the presets."""

    def __init__(self, model: Optional[Any] = None, data: Optional[DataArguments] = None,
                 training: Optional[TrainingArguments] = None, **options: Any) -> None:
        unknown = sorted(set(options) - set(OPTION_GROUP))
        if unknown:
            raise TypeError(f"TrainingConfig got unknown option(s) {unknown}")
        given = {"model": model, "data": data, "training": training}
        for attr, cls in GROUPS:
            mine = {k: v for k, v in options.items() if OPTION_GROUP[k] == attr}
            group = given[attr]
            if group is None:
                group = cls(**mine)
            elif not isinstance(group, cls):
                raise TypeError(f"TrainingConfig.{attr} must be a {cls.__name__}, got {type(group).__name__}")
            elif mine:
                group = dataclasses.replace(group, **mine)
            object.__setattr__(self, attr, group)

    def __getattr__(self, name: str) -> Any:  # only for names that are not attributes: the options
        attr = OPTION_GROUP.get(name)
        if attr is None:
            raise AttributeError(f"TrainingConfig has no option {name!r}")
        return getattr(object.__getattribute__(self, attr), name)

    def __setattr__(self, name: str, value: Any) -> None:
        attr = OPTION_GROUP.get(name)
        if attr is not None:
            setattr(getattr(self, attr), name, value)
        elif name in dict(GROUPS):
            object.__setattr__(self, name, value)
        else:
            raise AttributeError(f"TrainingConfig has no option {name!r}")

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TrainingConfig) and self.to_dict() == other.to_dict()

    def __repr__(self) -> str:
        return f"TrainingConfig(model={self.model!r}, data={self.data!r}, training={self.training!r})"

    @property
    def dataset_spec(self) -> DatasetSpec:
        """The facts of ``dataset`` (:mod:`sg_stereo.data.registry`)."""
        return self.data.dataset_spec

    @property
    def resolved_max_disp(self) -> int:
        if self.max_disp is not None:
            return int(self.max_disp)
        return int(self.synthetic_max_disp) if self.dataset_spec.generated else 192

    def sg_config(self) -> SGConfig:
        """The model configuration these settings describe (raises ``ValueError`` naming a bad field)."""
        kwargs = {name: getattr(self.model, name) for name in SG_CONFIG_FIELDS}
        kwargs["max_disp"] = self.resolved_max_disp
        return SGConfig(**kwargs)

    def validate(self) -> None:
        """Check every group, then what joins them; raises ``ValueError`` naming the offending field."""
        self.model.validate()
        self.data.validate()
        self.training.validate()
        config = self.sg_config()
        m, least = config.input_multiple, config.min_input_size
        if self.crop_size[0] % m or self.crop_size[1] % m:
            raise ValueError(f"TrainingConfig.crop_size {self.crop_size} must be multiples of {m} for {self.backbone}")
        if min(self.crop_size) < least:
            raise ValueError(f"TrainingConfig.crop_size {self.crop_size} is too small for {self.backbone}: its height and "
                             f"width must be at least {least}")
        if least and self.batch_size * (self.crop_size[0] // least) * (self.crop_size[1] // least) < 2:
            # PSMNet: its widest pooling branch (64x64 windows at 1/4 resolution) gives one value per channel
            # at a 256x256 crop, and batch norm cannot train on a single value
            raise ValueError(f"TrainingConfig.batch_size 1 with crop_size {self.crop_size} leaves {self.backbone}'s widest "
                             f"pooling branch one value per channel, which batch norm cannot train on: use batch_size "
                             f">= 2 or a crop of at least {2 * least} on one side")

    def to_dict(self) -> dict[str, Any]:
        """Every option, flat (a preset's keys), in group order."""
        out = {}
        for attr, _ in GROUPS:
            out.update(dataclasses.asdict(getattr(self, attr)))
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}

    @classmethod
    def from_dict(cls, values: dict[str, Any], source: str = "config") -> "TrainingConfig":
        """From flat options (dashes or underscores). ``model_kwargs`` (a mapping of SGConfig fields, as older
        presets and ``training_config.json`` files wrote them) is read as those fields."""
        clean: dict[str, Any] = {}
        for key, value in values.items():
            k = key.replace("-", "_")
            if k == "model_kwargs":
                extra = json.loads(value) if isinstance(value, str) else (value or {})
                if not isinstance(extra, dict):
                    raise ValueError(f"{source}: model_kwargs must be a mapping of SGConfig fields, got {value!r}")
                for name, v in extra.items():
                    if name not in SG_CONFIG_FIELDS:
                        raise ValueError(f"{source}: model_kwargs names {name!r}, which is not an SGConfig field")
                    clean.setdefault(name, v)
                continue
            if k not in OPTION_GROUP:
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
