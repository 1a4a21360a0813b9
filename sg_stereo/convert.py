"""Load the official networks' checkpoints into :class:`~sg_stereo.SGStereoModel`.

The backbones keep the official module names, so an official key ``k`` is ``backbone.k`` here. The
official checkpoints come as DataParallel pickles (``module.`` prefixes), sometimes wrapped in a dict
(``{'state_dict': ...}`` for PSMNet, ``{'model': ...}`` for GwcNet/MSNet) and, for the SG authors'
early code, with ``model.`` prefixes. Files are read with ``torch.load(weights_only=True)`` only.
"""

from __future__ import annotations

import os
from typing import Any, Mapping

import torch

from .configuration_sg import SGConfig
from .modeling_sg import SGStereoModel

_WRAPPERS = ("state_dict", "model", "model_state_dict", "module")
_PREFIXES = ("module.", "model.")


def load_checkpoint_file(path: str | os.PathLike) -> Mapping[str, Any]:
    """Read a checkpoint: ``.safetensors`` with safetensors, anything else with ``torch.load(weights_only=True)``."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if path.endswith(".safetensors"):
        from safetensors.torch import load_file

        return load_file(path)
    try:
        with torch.serialization.safe_globals(_numpy_safe_globals()):
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # the unpickler's errors are many and cryptic: keep the first line only
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        reason = next((line for line in lines if "Unsupported" in line or "GLOBAL" in line),
                      lines[0] if lines and "weights_only" not in lines[0].lower() and "Weights only" not in lines[0] else type(exc).__name__)
        raise ValueError(
            f"could not read checkpoint {path} with torch.load(weights_only=True) ({reason}). "
            "Only tensors, containers, numbers and numpy scalars are accepted, never arbitrary pickled objects; "
            "re-save the state dict alone (torch.save(model.state_dict(), path)) if it carries other objects."
        ) from exc


def _numpy_safe_globals() -> list:
    """numpy scalars and dtypes that official training scripts store beside the weights (losses, epochs)."""
    import numpy as np

    allowed: list = [np.dtype]
    core = getattr(np, "_core", None) or getattr(np, "core", None)
    scalar = getattr(getattr(core, "multiarray", None), "scalar", None)
    if scalar is not None:
        allowed.append(scalar)
    dtypes = getattr(np, "dtypes", None)
    if dtypes is not None:
        allowed += [getattr(dtypes, n) for n in ("Float64DType", "Float32DType", "Int64DType", "Int32DType", "BoolDType")
                    if hasattr(dtypes, n)]
    return allowed


def official_state_dict(checkpoint: Mapping[str, Any]) -> dict[str, torch.Tensor]:
    """Unwrap a checkpoint dict and strip ``module.`` / ``model.`` prefixes: the bare official keys."""
    state: Any = checkpoint
    for _ in range(3):
        if isinstance(state, Mapping) and not any(isinstance(v, torch.Tensor) for v in state.values()):
            inner = next((state[k] for k in _WRAPPERS if k in state and isinstance(state[k], Mapping)), None)
            if inner is None:
                break
            state = inner
    if not isinstance(state, Mapping):
        raise ValueError(f"checkpoint is not a state dict (got {type(state).__name__})")
    out: dict[str, torch.Tensor] = {}
    for key, value in state.items():
        if not isinstance(value, torch.Tensor):
            continue  # epoch counters, optimiser entries that are not tensors, ...
        k = key
        stripped = True
        while stripped:
            stripped = False
            for prefix in _PREFIXES:
                if k.startswith(prefix):
                    k, stripped = k[len(prefix):], True
        out[k] = value
    if not out:
        raise ValueError("checkpoint holds no tensors (expected an official state dict)")
    return out


def from_official(backbone: str, state_dict: Mapping[str, Any] | str | os.PathLike, **config: Any) -> SGStereoModel:
    """Build an :class:`SGStereoModel` and load an official checkpoint into it, strictly.

    Args:
        backbone: ``"psmnet"``, ``"gwcnet-g"``, ``"msnet2d"``, ``"msnet3d"`` or ``"igev"``.
        state_dict: the official state dict (any prefix / wrapper), or a path to a checkpoint file.
        **config: further :class:`SGConfig` fields. Defaults to the **official** configuration
            (``d_ext=0``, ``interpolation="trilinear"``, ``loss="smooth_l1"``); pass SG settings to
            fine-tune an official model with SG (the convolution weights do not depend on the range,
            except MSNet2D's 2D aggregation whose channels are the bins).

    Raises:
        ValueError: naming the missing, unexpected or wrongly shaped keys.
    """
    if isinstance(state_dict, (str, os.PathLike)):
        state_dict = load_checkpoint_file(state_dict)
    official = official_state_dict(state_dict)
    kwargs = {"d_ext": 0, "interpolation": "trilinear", "loss": "smooth_l1"}
    kwargs.update(config)
    model = SGStereoModel(SGConfig(backbone=backbone, **kwargs))
    own = model.backbone.state_dict()
    missing = [k for k in own if k not in official]
    unexpected = [k for k in official if k not in own]
    wrong = [f"{k} {tuple(official[k].shape)} vs {tuple(own[k].shape)}" for k in own
             if k in official and tuple(official[k].shape) != tuple(own[k].shape)]
    problems = []
    for label, keys in (("missing keys", missing), ("unexpected keys", unexpected), ("shape mismatches", wrong)):
        if keys:
            shown = ", ".join(keys[:10]) + (f" ... ({len(keys)} in all)" if len(keys) > 10 else "")
            problems.append(f"{label}: {shown}")
    if problems:
        raise ValueError(f"official {backbone} checkpoint does not match the network: " + "; ".join(problems))
    model.backbone.load_state_dict({k: official[k] for k in own}, strict=True)
    return model
