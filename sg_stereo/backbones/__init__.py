"""The backbone registry and the contract every backbone follows.

A backbone is one file in this package holding two classes:

* the **network**, an ``nn.Module`` built from an :class:`~sg_stereo.SGConfig` whose submodules carry
  the official names (so ``"backbone." + official_key`` is its key in the model). Its
  ``forward(left, right)`` takes normalised images ``[B, 3, H, W]`` and returns a
  :class:`BackboneOutput`; its ``init_weights(module)`` applies the official initialisation to one
  module.
* the **model**, a subclass of :class:`~sg_stereo.SGStereoModel` decorated with
  :func:`register_backbone`, naming its ``backbone_name`` and ``network_class``. Its facts (``title``,
  ``official_head_weights``, ``input_multiple``, ``bin_multiple``, ``normalization``, ``min_input_size``,
  ``training_only_modules``, ``channels_last_dims``) live in its :class:`~sg_stereo.backbone_specs.BackboneSpec`
  (``sg_stereo/backbone_specs.py``), which the config reads without importing any network; the decorator
  sets them on the class. A model class whose name has no spec declares the facts as class attributes
  instead, and the decorator registers the spec made from them.

Adding a backbone means adding such a file (and its spec, or the class attributes): a name without a
spec makes the registry import every module of this package the first time it is looked up.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, fields

import torch
from transformers.utils import ModelOutput

from ..backbone_specs import BACKBONE_SPECS, BackboneSpec, register_spec

__all__ = ["BackboneOutput", "FACT_FIELDS", "backbone_names", "get_backbone_class", "register_backbone"]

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

    def final_disparity(self, regressed: torch.Tensor) -> torch.Tensor:
        """The model's output ``[B, H, W]``, given ``regressed``, the soft-argmax of the last distribution head:
        the last refinement where there are any, else the network's own disparity of the last head where it
        has one, else ``regressed``. The one statement of this rule (training, evaluation and the banded
        inference path all use it)."""
        if self.refinements:
            return self.refinements[-1]
        own = (self.own_disparities or [None])[-1]
        return regressed if own is None else own


#: The :class:`BackboneSpec` fields a model class carries as class attributes.
FACT_FIELDS = tuple(f.name for f in fields(BackboneSpec) if f.name not in ("name", "module"))


def register_backbone(model_class: type) -> type:
    """Class decorator: make ``model_class`` the model of ``SGConfig(backbone=model_class.backbone_name)``.

    With a spec of that name in :data:`~sg_stereo.backbone_specs.BACKBONE_SPECS`, its facts become the
    class's attributes; without one, the class's attributes become a new registered spec."""
    name = getattr(model_class, "backbone_name", "")
    if not name:
        raise ValueError(f"{model_class.__name__} must set backbone_name to be registered")
    if _REGISTRY.get(name, model_class) is not model_class:
        raise ValueError(f"backbone {name!r} is already registered by {_REGISTRY[name].__name__}")
    spec = BACKBONE_SPECS.get(name)
    if spec is None:
        facts = {f: getattr(model_class, f) for f in FACT_FIELDS}
        facts["official_head_weights"] = tuple(facts["official_head_weights"])
        register_spec(BackboneSpec(name, **facts))
    else:
        for f in FACT_FIELDS:
            setattr(model_class, f, getattr(spec, f))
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


def get_backbone_class(name: str) -> type:
    """The model class registered under ``name`` (importing only its module when its spec names one);
    ``ValueError`` listing the choices otherwise."""
    if name not in _REGISTRY:
        spec = BACKBONE_SPECS.get(name)
        if spec is not None and spec.module:
            importlib.import_module(spec.module)
        else:
            _discover()
    if name not in _REGISTRY:
        raise ValueError(f"unknown backbone {name!r}; choose one of {list(_REGISTRY)}")
    return _REGISTRY[name]
