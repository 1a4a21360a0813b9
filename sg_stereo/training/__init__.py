"""The training loop: any backbone, any loss, one CPU, several processes or a GPU cluster (Accelerate).

``accelerate launch scripts/train.py [--config FILE.yaml] [--flag value ...]`` or, in Python::

    from sg_stereo.training import TrainingConfig, train
    result = train(TrainingConfig(backbone="msnet2d", dataset="synthetic", max_steps=200))

What one run does (:func:`train`):

1. Builds the data (:mod:`.data`): ``synthetic`` (generated once into a cache folder), ``sceneflow``,
   ``kitti2012``, ``kitti2015`` or ``kitti-mix``; training samples get a random crop (plus optional colour /
   IGEV augmentation) whose randomness is a pure function of ``(seed, epoch, sample index)``.
2. Builds :class:`~sg_stereo.SGStereoModel` from the SG settings (:mod:`.models`; ``--init-from`` loads a
   ``save_pretrained`` directory or an official checkpoint file into it, strictly).
3. Prepares model, AdamW, the data loader and the learning-rate schedule (:mod:`.schedules`) with
   Accelerate and, with ``--resume``, restores a ``save_state`` checkpoint (:mod:`.checkpoints`).
4. Evaluates the initial model on the held-out pairs (:mod:`.held_out`: through
   :func:`sg_stereo.evaluation.evaluate` and the predictor, exactly as ``scripts/evaluate.py``), trains
   (:mod:`.loop`), checkpoints every ``checkpoint_every`` steps, evaluates every ``eval_every`` steps and at
   the end.
5. After every evaluation the main process writes the model directory ``output_dir``: ``model.safetensors``
   + ``config.json``, ``README.md`` (model card with the metrics as a ``model-index``),
   ``training_config.json`` and ``eval_results.json``; with ``push_to_hub`` the weights are pushed first
   and the card after.

Settings and flags: :mod:`.arguments` (``ModelArguments``, derived from ``SGConfig``; ``DataArguments``;
``TrainingArguments``; ``TrainingConfig`` holds one of each); logs (``output_dir/logs/train_log.jsonl``, TensorBoard if installed):
:mod:`.run_logging`; the command line: :mod:`sg_stereo.commands.train`.
"""

from .arguments import (
    AUGMENTATIONS,
    DATASETS,
    MAIN_JOB_PRESET,
    MAIN_JOB_STEPS,
    MIXED_PRECISION,
    REPORT_TO,
    DataArguments,
    ModelArguments,
    TrainingArguments,
    TrainingConfig,
)
from .checkpoints import (
    CHECKPOINT_MANIFEST_FILE,
    CHECKPOINT_STATE_FILE,
    CorruptCheckpointError,
    TrainerState,
    checkpoint_dirs,
    latest_checkpoint,
    push_model_to_hub,
    resumable_checkpoint,
    save_model_directory,
    verify_checkpoint,
)
from .data import EpochShuffleSampler, StereoTrainingSet, ensure_synthetic, synthetic_root, training_transform
from .held_out import evaluate_held_out, held_out_set, held_out_split, recipe_held_out_set
from .loop import train
from .models import build_model, parameter_digest
from .run_logging import RunLogger
from .schedules import build_scheduler, lr_lambda_factory, parse_interval

__all__ = [
    "AUGMENTATIONS", "CHECKPOINT_MANIFEST_FILE", "CHECKPOINT_STATE_FILE", "DATASETS", "MAIN_JOB_PRESET", "MAIN_JOB_STEPS",
    "MIXED_PRECISION", "REPORT_TO", "CorruptCheckpointError", "DataArguments", "EpochShuffleSampler", "ModelArguments", "RunLogger",
    "StereoTrainingSet", "TrainerState", "TrainingArguments", "TrainingConfig", "build_model", "build_scheduler",
    "checkpoint_dirs", "ensure_synthetic", "evaluate_held_out", "held_out_set",
    "held_out_split", "latest_checkpoint", "recipe_held_out_set", "lr_lambda_factory", "parameter_digest", "parse_interval",
    "push_model_to_hub", "resumable_checkpoint", "save_model_directory", "synthetic_root", "train",
    "training_transform", "verify_checkpoint",
]
