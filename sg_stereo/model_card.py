"""Model cards for sg_stereo models: ``huggingface_hub.ModelCard`` rendered from a Jinja template.

The template is ``model_cards/sg_stereo_template.md`` at the repository root, installed with the package
(:func:`template_text`). The card's YAML header carries the
metrics as a ``model-index`` (``ModelCardData.eval_results``), so the Hub shows them and
``ModelCard.load(path).data.eval_results`` reads them back.

* :func:`render_model_card` -- from an :class:`~sg_stereo.SGConfig` (or model) and optional training
  settings / metrics; usable by any script that writes a model directory.
* :func:`card_for_training_run` -- what :mod:`sg_stereo.training` writes after each evaluation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Optional

from huggingface_hub import EvalResult, ModelCard, ModelCardData

from .backbone_specs import get_spec
from .configuration_sg import SGConfig
from .data.registry import get_dataset_spec
from .pretrained import looks_like_hub_id

#: The card template: ``model_cards/sg_stereo_template.md`` in the repository, installed as the package
#: data ``sg_stereo.model_cards`` (see ``pyproject.toml``), so a wheel writes the same card as a checkout.
TEMPLATE_NAME = "sg_stereo_template.md"


def template_text() -> str:
    """The shipped card template (``importlib.resources``)."""
    from importlib import resources

    try:
        return resources.files("sg_stereo.model_cards").joinpath(TEMPLATE_NAME).read_text(encoding="utf-8")
    except (ModuleNotFoundError, FileNotFoundError) as exc:
        raise FileNotFoundError(
            f"the model-card template {TEMPLATE_NAME} is not installed with sg_stereo (package data "
            "sg_stereo.model_cards); reinstall the package"
        ) from exc


#: metric key -> (model-index metric type, label)
METRICS = {"epe": ("epe", "EPE (px)"), "d1": ("d1", "D1 (%)"),
           **{f"bad{k}": (f"bad-{k}", f"bad-{k} (%)") for k in (1, 2, 3)}}


def _card_dataset(dataset: Optional[str]) -> tuple[str, str]:
    """The model-index dataset type and name of ``dataset`` (its :class:`~sg_stereo.data.registry.DatasetSpec`)."""
    try:
        spec = get_dataset_spec(dataset) if dataset else None
    except ValueError:  # a dataset of the caller's own
        spec = None
    return (spec.card_type, spec.title) if spec else (dataset or "unknown", dataset or "unknown data")


def _metrics_table(metrics: Mapping[str, float], initial: Optional[Mapping[str, float]]) -> str:
    head = "| metric | this model |" + (" before training |" if initial else "")
    sep = "|---|---|" + ("---|" if initial else "")
    rows = [head, sep]
    for key, (_, label) in METRICS.items():
        if key not in metrics:
            continue
        row = f"| {label} | {metrics[key]:.3f} |"
        if initial:
            row += f" {initial[key]:.3f} |" if key in initial else " – |"
        rows.append(row)
    return "\n".join(rows)


def render_model_card(
    config: SGConfig | Any,
    *,
    model_name: str,
    repo_id: Optional[str] = None,
    training: Optional[Mapping[str, Any]] = None,
    metrics: Optional[Mapping[str, float]] = None,
    initial_metrics: Optional[Mapping[str, float]] = None,
    dataset: Optional[str] = None,
    eval_split: Optional[str] = None,
    num_parameters: Optional[int] = None,
    inference_parameters: Optional[int] = None,
    summary: Optional[str] = None,
    training_yaml: Optional[str] = None,
    template_path: Optional[str | Path] = None,
    average: bool = False,
) -> ModelCard:
    """Render the card of one model.

    Args:
        config: the model's :class:`SGConfig` (or a model, whose ``config`` is used).
        model_name: the card's title and the ``model-index`` name.
        repo_id: Hub id shown in the usage snippet (default: ``model_name``).
        training: training settings shown in the "Training" table (keys of
            :class:`~sg_stereo.training.TrainingConfig` plus ``steps``, ``epochs_done``,
            ``num_processes``, ``train_seconds``, ``train_split``).
        metrics: held-out metrics (keys ``epe``, ``d1``, ``bad1``, ``bad2``, ``bad3``, ``images``);
            they become the ``model-index``.
        initial_metrics: the same metrics of the model before training (shown next to them).
        dataset: dataset key of the metrics (``synthetic``, ``sceneflow``, ``kitti2015``...).
        eval_split: the held-out split.
        summary: an extra paragraph under the title.
        training_yaml: the full training configuration, shown folded.
        template_path: another Jinja template.
        average: the model is a weight average of trained models (``scripts/average_models.py``) rather than one
            run; its "Training" section then points to the averaged models' table.
    """
    if not isinstance(config, SGConfig):
        config = config.config
    dataset = dataset or (training or {}).get("dataset")
    ds_type, ds_pretty = _card_dataset(dataset)
    eval_results = []
    if metrics:
        for key, (metric_type, label) in METRICS.items():
            value = metrics.get(key)
            if value is None or value != value:  # skip NaN
                continue
            eval_results.append(EvalResult(
                task_type="depth-estimation", task_name="Stereo disparity estimation",
                dataset_type=ds_type, dataset_name=ds_pretty, dataset_split=eval_split,
                metric_type=metric_type, metric_name=label, metric_value=round(float(value), 4),
            ))
    tags = ["stereo-matching", "disparity-estimation", "sg-stereo", config.backbone]
    if config.loss == "sg":
        tags.append("sampling-gaussian")
    init_from = (training or {}).get("init_from")
    card_data = ModelCardData(
        model_name=model_name,
        library_name="transformers",
        license="apache-2.0",
        pipeline_tag="depth-estimation",
        tags=tags,
        base_model=init_from if looks_like_hub_id(init_from) else None,
        eval_results=eval_results or None,
    )
    sg = {
        "backbone": config.backbone, "max_disp": config.max_disp, "d_ext": config.d_ext, "sigma": config.sigma,
        "sg_lambda": config.sg_lambda, "interpolation": config.interpolation, "loss": config.loss,
        "head_weights": list(config.head_weights), "num_bins": config.num_bins,
        "input_multiple": config.input_multiple, "normalization": config.normalization,
        "refinement": getattr(config, "refinement", "none"), "refinement_channels": getattr(config, "refinement_channels", 32),
        "disparity_weight": getattr(config, "disparity_weight", 0.0), "edge_weight": getattr(config, "edge_weight", 1.0),
        "final_capped_weight": getattr(config, "final_capped_weight", 0.0),
        "final_capped_truncation": getattr(config, "final_capped_truncation", 8.0),
    }
    template_kwargs = dict(
        model_name=model_name, repo_id=repo_id or model_name, backbone_title=get_spec(config.backbone).title,
        sg=sg, training=dict(training) if training else None, dataset_pretty=ds_pretty, eval_split=eval_split,
        metrics=dict(metrics) if metrics else None, initial_metrics=dict(initial_metrics) if initial_metrics else None,
        metrics_images=int(metrics.get("images", 0)) if metrics else 0,
        metrics_table=_metrics_table(metrics, initial_metrics) if metrics else "",
        num_parameters=f"{num_parameters:,}" if num_parameters else "–",
        inference_parameters=f"{inference_parameters:,}" if inference_parameters else None,
        summary=summary, training_yaml=training_yaml, average=average,
    )
    template = Path(template_path).read_text(encoding="utf-8") if template_path else template_text()
    return ModelCard.from_template(card_data, template_str=template, **template_kwargs)


def card_for_training_run(model, training: Mapping[str, Any], metrics: Optional[Mapping[str, float]],
                          eval_split: Optional[str], *, step: int, initial_metrics: Optional[Mapping[str, float]] = None,
                          extra: Optional[Mapping[str, Any]] = None) -> ModelCard:
    """The card :mod:`sg_stereo.training` writes: model, SG settings, data, protocol and metrics.

    Args:
        model: the trained model.
        training: the run's settings as a plain dict (``TrainingConfig.to_dict()``; a ``train_split`` of
            None is the ``train`` split).
        metrics, eval_split: the held-out metrics and their split.
        step: optimiser steps done.
        initial_metrics: the metrics before training.
        extra: ``epochs_done``, ``num_processes``, ``train_seconds``, ``constant_prediction`` (the
            :func:`sg_stereo.evaluation.constant_prediction` summary, quoted beside the model's EPE).
    """
    import yaml

    from .modeling_sg import count_parameters

    extra = dict(extra or {})
    settings = dict(training)
    table = dict(settings)
    table.update(
        steps=step,
        epochs_done=extra.get("epochs_done"),
        num_processes=extra.get("num_processes", 1),
        train_seconds=extra.get("train_seconds"),
        train_split=training.get("train_split") or "train",
    )
    output_dir = str(training.get("output_dir") or model.config.backbone)
    name = training.get("model_name") or Path(output_dir).resolve().name
    summary = None
    if metrics and initial_metrics and "epe" in metrics and "epe" in initial_metrics:
        summary = (f"Held-out EPE {metrics['epe']:.3f} px after {step} steps, "
                   f"from {initial_metrics['epe']:.3f} px before training.")
        constant = (extra.get("constant_prediction") or {}).get("all") or {}
        if constant.get("epe") is not None:
            summary += (f" A constant prediction (the training ground truth's median, {constant['value']:.2f} px) "
                        f"scores {constant['epe']:.3f} px on the same pairs.")
    return render_model_card(
        model.config, model_name=name, repo_id=training.get("push_to_hub") or output_dir, training=table,
        metrics=metrics, initial_metrics=initial_metrics, dataset=training.get("dataset"), eval_split=eval_split,
        num_parameters=count_parameters(model), inference_parameters=count_parameters(model, inference_only=True),
        summary=summary, training_yaml=yaml.safe_dump(settings, sort_keys=False),
    )
