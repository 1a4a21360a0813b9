"""The backbone registry and the contract every backbone follows.

A backbone is one file in this package holding two classes:

* the **network**, an ``nn.Module`` built from an :class:`~sg_stereo.SGConfig` whose submodules carry
  the official names (so ``"backbone." + official_key`` is its key in the model). Its
  ``forward(left, right)`` takes normalised images ``[B, 3, H, W]`` and returns a
  :class:`BackboneOutput`; its ``init_weights(module)`` applies the official initialisation to one
  module.
* the **model**, a subclass of :class:`~sg_stereo.SGStereoModel` decorated with
  :func:`register_backbone`, which declares the backbone's facts as class attributes
  (``backbone_name``, ``title``, ``official_head_weights``, ``input_multiple``, ``bin_multiple``,
  ``normalization``, ``min_input_size``, ``training_only_modules``, ``network_class``). The config
  validation, the predictor, the data pipeline and the model card read them from here.

Adding a backbone means adding such a file: the registry imports every module of this package the
first time a name is looked up.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from transformers.utils import ModelOutput

if TYPE_CHECKING:  # pragma: no cover
    from ..modeling_sg import SGStereoModel

__all__ = ["BackboneOutput", "backbone_names", "get_backbone_class", "register_backbone"]

_REGISTRY: dict[str, type] = {}
_DISCOVERED = False


@dataclass
class BackboneOutput(ModelOutput):
    """What every backbone network returns; the generic model turns it into a ``StereoOutput``.

    Args:
        logits: the distribution heads, quarter-resolution logits ``[B, N, H/4, W/4]`` over the
            ``N = config.num_bins`` bins, in the official head order (train mode: every training head;
            eval mode: the final one). The shared :func:`sg_stereo.ops.regress` turns each into a
            distribution and its soft-argmax disparity.
        own_disparities: optional, one entry per distribution head: ``[B, H, W]`` the disparity the
            network itself derives from that head where it is not the soft-argmax of the regressed
            distribution (IGEV's convex-upsampled initial disparity), else ``None``.
        refinements: ``[B, H, W]`` disparities the network computes after its distribution heads
            (IGEV's GRU iterates; eval mode: the final one), supervised with L1; the last one is the
            model's output when there are any.
        refinement_weights: the loss weight of each refinement.
    """

    logits: tuple[torch.Tensor, ...] | None = None
    own_disparities: tuple[torch.Tensor | None, ...] | None = None
    refinements: tuple[torch.Tensor, ...] | None = None
    refinement_weights: tuple[float, ...] | None = None


def register_backbone(model_class: type["SGStereoModel"]) -> type["SGStereoModel"]:
    """Class decorator: make ``model_class`` the model of ``SGConfig(backbone=model_class.backbone_name)``."""
    name = getattr(model_class, "backbone_name", "")
    if not name:
        raise ValueError(f"{model_class.__name__} must set backbone_name to be registered")
    if _REGISTRY.get(name, model_class) is not model_class:
        raise ValueError(f"backbone {name!r} is already registered by {_REGISTRY[name].__name__}")
    _REGISTRY[name] = model_class
    return model_class


def _discover() -> None:
    """Import every module of this package once, so that each backbone file registers itself."""
    global _DISCOVERED
    if _DISCOVERED:
        return
    _DISCOVERED = True
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        importlib.import_module(f"{__name__}.{info.name}")


def backbone_names() -> tuple[str, ...]:
    """The registered backbone names (``SGConfig.backbone`` values)."""
    _discover()
    return tuple(_REGISTRY)


def get_backbone_class(name: str) -> type["SGStereoModel"]:
    """The model class registered under ``name``; ``ValueError`` listing the choices otherwise."""
    _discover()
    if name not in _REGISTRY:
        raise ValueError(f"unknown backbone {name!r}; choose one of {list(_REGISTRY)}")
    return _REGISTRY[name]
