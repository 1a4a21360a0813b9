"""sg_stereo: deep stereo matching with Sampling-Gaussian supervision, as Hugging Face models.

The public names below load on first use (``import sg_stereo`` imports neither torch nor transformers, so
``sg-stereo --help`` answers at once). transformers learns about the package when it needs to: the
``"stereo-matching"`` pipeline task and ``AutoModel``/``AutoConfig`` are registered as soon as
``transformers.pipelines`` / ``AutoModel`` are imported (``sg_stereo/_transformers_hooks.py``).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types
from typing import TYPE_CHECKING, Any

from . import _transformers_hooks

__version__ = "0.1.0"

#: public name -> the module that defines it
_EXPORTS = {
    "SGConfig": "configuration_sg",
    "SGStereoModel": "modeling_sg",
    "StereoOutput": "modeling_sg",
    "count_parameters": "modeling_sg",
    "regress": "ops",
    "uncertainty": "ops",
    "head_loss": "sampling_gaussian",
    "laplacian_target": "sampling_gaussian",
    "sampling_gaussian": "sampling_gaussian",
    "sg_loss": "sampling_gaussian",
    "smooth_l1_loss": "sampling_gaussian",
    "PredictionResult": "inference",
    "StereoPredictor": "inference",
    "colorize": "inference",
    "disparity_to_depth": "inference",
    "predict": "inference",
    "evaluate": "evaluation",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs
    from .configuration_sg import SGConfig
    from .evaluation import evaluate
    from .inference import PredictionResult, StereoPredictor, colorize, disparity_to_depth, predict
    from .modeling_sg import SGStereoModel, StereoOutput, count_parameters
    from .ops import regress, uncertainty
    from .sampling_gaussian import head_loss, laplacian_target, sampling_gaussian, sg_loss, smooth_l1_loss


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:  # a submodule, e.g. sg_stereo.evaluation after a plain `import sg_stereo`
        if not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
            return importlib.import_module(f".{name}", __name__)
        raise AttributeError(f"module 'sg_stereo' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({"__version__", *_EXPORTS})


class _Package(types.ModuleType):
    """``sg_stereo.sampling_gaussian`` is the function (as a name of the package), not its submodule: the
    import system sets a submodule as an attribute of its package when it loads it; this keeps the function."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "sampling_gaussian" and isinstance(value, types.ModuleType):
            value = value.sampling_gaussian
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
_transformers_hooks.install()
