"""The ``"stereo-matching"`` transformers pipeline: a thin wrapper over :class:`~sg_stereo.StereoPredictor`.

Importing this module (``import sg_stereo`` does) registers the task, after which::

    from transformers import pipeline
    pipe = pipeline("stereo-matching", model="outputs/msnet2d-sg")   # a save_pretrained directory
    pipe = pipeline("stereo-matching")                                 # the shipped default model
    out = pipe("left.png", "right.png")                                # or PIL / numpy / tensors
    out["disparity"], out["uncertainty"], out["colored"], out["depth"]

Call forms (the base ``Pipeline.__call__`` takes one input and drops extra positional arguments, so
``__call__`` is overridden to keep the right image):

* ``pipe(left, right, **options)`` -> one dict;
* ``pipe([l1, l2], [r1, r2], batch_size=2, **options)`` -> a list of dicts (batched by the predictor);
* ``pipe({"left": l, "right": r})``, ``pipe([{"left": ..., "right": ...}, ...])`` or a generator of
  such dicts (streamed one pair at a time).

``options`` are those of :meth:`StereoPredictor.predict`: ``focal_length``, ``baseline``,
``value_range``, ``colormap``, ``color_range``. ``padding_mode`` is a construction argument
(``pipeline("stereo-matching", model=..., padding_mode="zeros")``). Every call form returns exactly
what :func:`sg_stereo.predict` returns for the same pair, as ``PredictionResult.to_dict()``.

The hooks: ``preprocess`` loads the pair and prepares it with the predictor's
:class:`~sg_stereo.image_processing.StereoImageProcessor` (normalised, padded, plus the padding);
``_forward`` runs the network and crops the padding; ``postprocess`` makes the colour map and depth
with the options checked once in ``_sanitize_parameters``.
"""

from __future__ import annotations

import types
from typing import Any

from transformers import Pipeline
from transformers.pipelines import PIPELINE_REGISTRY

from .inference.images import check_value_range, is_batch, load_pair
from .inference.predictor import StereoPredictor
from .inference.visualize import OutputOptions, make_prediction_result
from .modeling_sg import SGStereoModel

__all__ = ["StereoMatchingPipeline", "TASK"]

TASK = "stereo-matching"

_PREPROCESS_OPTIONS = ("value_range",)
_POSTPROCESS_OPTIONS = ("focal_length", "baseline", "colormap", "color_range")


def _pair(item: Any, where: str) -> tuple[Any, Any]:
    if isinstance(item, dict):
        missing = [k for k in ("left", "right") if k not in item]
        if missing:
            raise ValueError(f"{where}: a stereo pair dict needs 'left' and 'right' keys, missing {missing}")
        return item["left"], item["right"]
    raise TypeError(
        f"{where}: expected pipe(left, right) or a {{'left': ..., 'right': ...}} dict, got a single "
        f"{type(item).__name__} -- the right image is missing"
    )


def _split_options(kwargs: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The given (not ``None``) ``(preprocess, postprocess)`` options; unknown names raise."""
    unknown = set(kwargs) - set(_PREPROCESS_OPTIONS) - set(_POSTPROCESS_OPTIONS)
    if unknown:
        raise TypeError(f"unknown stereo-matching option(s) {sorted(unknown)}; expected {list(_PREPROCESS_OPTIONS + _POSTPROCESS_OPTIONS)}")
    pre = {k: kwargs[k] for k in _PREPROCESS_OPTIONS if kwargs.get(k) is not None}
    post = {k: kwargs[k] for k in _POSTPROCESS_OPTIONS if kwargs.get(k) is not None}
    return pre, post


class StereoMatchingPipeline(Pipeline):
    """Disparity estimation from a rectified stereo pair with an :class:`~sg_stereo.SGStereoModel`."""

    _load_tokenizer = False
    _load_feature_extractor = False
    _load_image_processor = False
    _load_video_processor = False
    _load_processor = False

    def __init__(self, model: SGStereoModel, *args: Any, padding_mode: str = "replicate", **kwargs: Any) -> None:
        if not isinstance(model, SGStereoModel):
            raise TypeError(f"the stereo-matching pipeline needs an SGStereoModel, got {type(model).__name__}")
        super().__init__(model, *args, **kwargs)
        self.model.eval()
        self.predictor = StereoPredictor(self.model, padding_mode=padding_mode)

    # ------------------------------------------------------------------------ Pipeline hooks
    def _sanitize_parameters(self, **kwargs: Any):
        """Every option is checked here, once per call (the hooks below take the checked values)."""
        pre, post = _split_options(kwargs)
        if "value_range" in pre:
            check_value_range(pre["value_range"])
        return pre, {}, {"options": OutputOptions.create(**post)}

    def preprocess(self, inputs: Any, value_range: str = "auto") -> dict[str, Any]:
        left, right = _pair(inputs, "stereo-matching")
        if is_batch(left) or is_batch(right):
            raise ValueError("stereo-matching: for several pairs call pipe([left, ...], [right, ...])")
        lt, rt = load_pair(left, right, value_range=value_range, checked=True)
        processor = self.predictor.processor
        lx, rx, padding = processor.preprocess(lt[None], rt[None], device=self.predictor.device, dtype=self.predictor.dtype)
        return {"left": lx, "right": rx, "padding": tuple(padding)}

    def _forward(self, model_inputs: dict[str, Any]) -> dict[str, Any]:
        disparity, uncertainty = self.predictor.forward(model_inputs["left"], model_inputs["right"], model_inputs["padding"])
        return {"disparity": disparity, "uncertainty": uncertainty}

    def postprocess(self, model_outputs: dict[str, Any], options: OutputOptions | None = None) -> dict[str, Any]:
        options = OutputOptions() if options is None else options
        return make_prediction_result(model_outputs["disparity"][0], model_outputs["uncertainty"][0], options).to_dict()

    # ------------------------------------------------------------------------------ calling
    def __call__(self, left: Any, right: Any = None, **kwargs: Any):
        """``pipe(left, right, **options)``; see the module docstring for all call forms."""
        batch_size = kwargs.pop("batch_size", None)
        kwargs.pop("num_workers", None)
        if right is None:
            if isinstance(left, dict):
                return super().__call__(left, **kwargs)
            if isinstance(left, types.GeneratorType):
                return super().__call__(left, batch_size=1, **kwargs)
            if isinstance(left, (list, tuple)) and left and all(isinstance(x, dict) for x in left):
                pairs = [_pair(x, f"stereo-matching[{i}]") for i, x in enumerate(left)]
                return self._predict_many([p[0] for p in pairs], [p[1] for p in pairs], batch_size, kwargs)
            _pair(left, "stereo-matching")  # raises: the right image is missing
        if is_batch(left) or is_batch(right):
            return self._predict_many(left, right, batch_size, kwargs)
        return super().__call__({"left": left, "right": right}, **kwargs)

    def _predict_many(self, left: Any, right: Any, batch_size: int | None, options: dict[str, Any]) -> list[dict[str, Any]]:
        pre, post = _split_options(options)
        results = self.predictor.predict(left, right, batch_size=batch_size or self._batch_size or 1, **pre, **post)
        return [r.to_dict() for r in results]

    def save_pretrained(self, save_directory, **kwargs: Any) -> None:
        """Save the model only: the task is registered by ``import sg_stereo``, so no custom pipeline
        code (which would require ``trust_remote_code``) is written."""
        self.model.save_pretrained(save_directory, **kwargs)


class _DefaultModel(dict):
    """The task's ``default`` entry, resolved when ``pipeline("stereo-matching")`` is called without a model:
    the shipped model (:func:`sg_stereo.pretrained.default_model_path`, whose ``FileNotFoundError`` says
    how to get it), so that a missing model is reported by name instead of as a failed Hub download."""

    def __init__(self) -> None:
        super().__init__(model=None)

    def __getitem__(self, key: str) -> Any:
        if key == "model":
            from .pretrained import default_model_path

            return default_model_path(), None
        return super().__getitem__(key)


if PIPELINE_REGISTRY.supported_tasks.get(TASK, {}).get("impl") is not StereoMatchingPipeline:
    PIPELINE_REGISTRY.register_pipeline(TASK, pipeline_class=StereoMatchingPipeline, pt_model=SGStereoModel,
                                        default=_DefaultModel(), type="image")
