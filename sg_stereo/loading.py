"""How :meth:`SGStereoModel.from_pretrained` loads: strictly, with one clear error per problem.

transformers warns about missing, unexpected or mis-shaped weights and loads anyway; sg_stereo refuses them,
naming the keys, and refuses a truncated or corrupt ``model.safetensors`` before transformers reads it:

* :func:`effective_config`: the config ``from_pretrained`` builds (the given one, or the saved one with the
  keyword overrides), ``ValueError`` for a directory that does not exist (a Hub id is let through);
* :func:`check_backbone`: a directory of one backbone cannot load as another;
* :func:`check_weight_shapes`: every saved weight has the shape the config's network needs, and the file is
  a readable, complete safetensors file (:func:`safetensors_payload_end`);
* :func:`check_loading_info`: transformers' own report has no missing, unexpected or mismatched keys.
"""

from __future__ import annotations

import json
import os
import struct
from typing import Any, Mapping, Optional

from .configuration_sg import SGConfig
from .pretrained import looks_like_hub_id

__all__ = ["check_backbone", "check_loading_info", "check_weight_shapes", "effective_config",
           "safetensors_payload_end", "weights_file"]


def weights_file(path) -> Optional[str]:
    """``path/model.safetensors`` of a local directory, if there is one."""
    weights = os.path.join(os.fspath(path), "model.safetensors") if os.path.isdir(os.fspath(path)) else None
    return weights if weights is not None and os.path.isfile(weights) else None


def safetensors_payload_end(path: str) -> int:
    """The file size a safetensors file's header promises: 8 + header length + end of the last tensor."""
    with open(path, "rb") as f:
        (length,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(length))
    ends = [v["data_offsets"][1] for k, v in header.items() if k != "__metadata__"]
    return 8 + length + max(ends, default=0)


def effective_config(path, kwargs: Mapping[str, Any]) -> SGConfig:
    """The config ``from_pretrained`` will build: ``kwargs["config"]`` or the saved one with overrides."""
    config = kwargs.get("config")
    if isinstance(config, SGConfig):
        return config
    if not os.path.isdir(os.fspath(path)) and not looks_like_hub_id(path):
        raise ValueError(f"model directory {os.fspath(path)} does not exist")
    fields = {k: v for k, v in kwargs.items() if k in SGConfig().to_dict() and k != "config"}
    return SGConfig.from_pretrained(path, **fields)


def check_backbone(path, wanted: str, config: SGConfig, kwargs: Mapping[str, Any]) -> None:
    """``ValueError`` when the directory (its saved config, or the config given) holds another backbone."""
    saved = None
    if isinstance(kwargs.get("config"), SGConfig):
        try:
            saved = SGConfig.from_pretrained(path)
        except (OSError, ValueError):
            saved = None
    for other in (saved.backbone if saved is not None else None, config.backbone):
        if other is not None and other != wanted:
            raise ValueError(f"checkpoint {path} holds a {other!r} model; it cannot be loaded as {wanted!r}")


def check_weight_shapes(path, config: SGConfig, expected: Mapping[str, tuple[int, ...]]) -> None:
    """Compare a local ``model.safetensors`` with ``expected`` (key -> shape of the network ``config``
    builds) and refuse a mismatch -- or a file that is not a readable, complete safetensors file -- with one
    clear message before transformers reports it table-wise."""
    weights = weights_file(path)
    if weights is None:
        return
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(weights, framework="pt") as f:
            saved = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
    except (SafetensorError, OSError) as exc:
        raise ValueError(f"{weights} is not a readable safetensors file (truncated or corrupt?): {exc}") from exc
    if os.path.getsize(weights) < safetensors_payload_end(weights):
        raise ValueError(f"{weights} is truncated: its header describes more data than the file holds")
    wrong = [f"{k} {saved[k]} vs {expected[k]}" for k in expected if k in saved and saved[k] != expected[k]]
    if wrong:
        raise ValueError(
            f"checkpoint {path} does not fit a {config.backbone!r} model with max_disp={config.max_disp}, "
            f"d_ext={config.d_ext} ({config.num_bins} bins): {len(wrong)} weights differ in shape, e.g. "
            + "; ".join(wrong[:3])
        )


def check_loading_info(path, config: SGConfig, info: Mapping[str, Any]) -> None:
    """``ValueError`` naming the keys when transformers' loading info has missing, unexpected or mismatched keys."""
    problems = []
    for field in ("missing_keys", "unexpected_keys", "mismatched_keys"):
        keys = list(info.get(field) or [])
        if keys:
            shown = ", ".join(str(k) for k in keys[:8]) + (" ..." if len(keys) > 8 else "")
            problems.append(f"{len(keys)} {field.replace('_', ' ')} ({shown})")
    if problems:
        raise ValueError(f"checkpoint {path} does not match a {config.backbone!r} model "
                         f"with {config.num_bins} bins: " + "; ".join(problems))
