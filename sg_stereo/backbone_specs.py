"""Each backbone's facts, readable without importing any network: the registry of backbone specs.

A :class:`BackboneSpec` holds what the configuration, the predictor, the data pipeline and the model card
need to know about a backbone (its name, title, head weights, input multiple, normalisation, minimum size,
...). :class:`~sg_stereo.SGConfig` validates against it, so building a config imports no network and no
``PreTrainedModel``; the model class of a backbone (``sg_stereo/backbones/<file>.py``, decorated with
:func:`sg_stereo.backbones.register_backbone`) takes its facts from here and builds the network.

The five official backbones are declared below. A further backbone either adds its spec here (naming the
module that holds its model class, imported when a model is built), or declares the facts as class
attributes of its model class, from which :func:`~sg_stereo.backbones.register_backbone` makes and registers
the spec when the class is defined (``tests/test_registry.py`` does that with a sixth backbone). This module
imports neither the package nor torch at import time (a name without a spec makes :func:`get_spec` run the
backbone discovery of :mod:`sg_stereo.backbones`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

__all__ = ["BACKBONE_SPECS", "BackboneSpec", "get_spec", "known_backbone_names", "register_spec"]

NORMALIZATIONS = ("imagenet", "0-255")


@dataclass(frozen=True)
class BackboneSpec:
    """The facts of one backbone.

    Args:
        name: the ``SGConfig.backbone`` value.
        title: the name people know it by (model cards, tables).
        official_head_weights: the loss weight of every training head, in the official order.
        input_multiple: input height and width must be multiples of this.
        bin_multiple: the quarter-resolution bin count must be a multiple of this (its strided 3D
            encoder-decoder halves the bin axis ``log2(bin_multiple)`` times).
        normalization: ``"imagenet"`` (mean/std on [0, 1]) or ``"0-255"`` (raw pixel values).
        min_input_size: input height and width must be at least this (PSMNet's widest pooling branch: 256).
        training_only_modules: submodules that run in training only (excluded from the official
            parameter count).
        channels_last_dims: which convolutions run channels-last in the optimised inference path (2: 2D,
            3: 3D), measured per backbone in ``benchmarks/inference_speed.py``.
        module: the module whose import registers the model class (``None``: already registered).
    """

    name: str
    title: str
    official_head_weights: tuple[float, ...]
    input_multiple: int = 16
    bin_multiple: int = 1
    normalization: str = "imagenet"
    min_input_size: int = 0
    training_only_modules: tuple[str, ...] = ()
    channels_last_dims: tuple[int, ...] = (2, 3)
    module: Optional[str] = None

    def __post_init__(self) -> None:
        if not self.name or not isinstance(self.name, str):
            raise ValueError(f"a backbone spec needs a name, got {self.name!r}")
        if not self.official_head_weights:
            raise ValueError(f"backbone {self.name!r}: official_head_weights must name at least one head")
        if self.normalization not in NORMALIZATIONS:
            raise ValueError(f"backbone {self.name!r}: normalization must be one of {list(NORMALIZATIONS)}, "
                             f"got {self.normalization!r}")
        if self.input_multiple < 1 or self.bin_multiple < 1 or self.min_input_size < 0:
            raise ValueError(f"backbone {self.name!r}: input_multiple and bin_multiple must be >= 1, "
                             f"min_input_size >= 0")


#: GwcNet-g and the MobileStereoNets: four heads ``classif0..3``, of which ``classif0..2`` train only.
_INDEPENDENT_HEADS = dict(official_head_weights=(0.5, 0.5, 0.7, 1.0),
                          training_only_modules=("classif0", "classif1", "classif2"))

#: name -> spec; the official backbones first, in the order the package lists them.
BACKBONE_SPECS: dict[str, BackboneSpec] = {spec.name: spec for spec in (
    BackboneSpec("gwcnet-g", "GwcNet-g", bin_multiple=4, module="sg_stereo.backbones.gwcnet", **_INDEPENDENT_HEADS),
    BackboneSpec("igev", "IGEV-Stereo", official_head_weights=(1.0,), input_multiple=32, bin_multiple=8,
                 normalization="0-255", training_only_modules=("spx", "spx_2", "spx_4"),
                 channels_last_dims=(),  # its GRUs' small 2D convolutions gain nothing from it (measured)
                 module="sg_stereo.backbones.igev"),
    BackboneSpec("msnet2d", "MobileStereoNet-2D", module="sg_stereo.backbones.msnet2d", **_INDEPENDENT_HEADS),
    BackboneSpec("msnet3d", "MobileStereoNet-3D", bin_multiple=4, module="sg_stereo.backbones.msnet3d",
                 **_INDEPENDENT_HEADS),
    BackboneSpec("psmnet", "PSMNet (stacked hourglass)", official_head_weights=(0.5, 0.7, 1.0), bin_multiple=4,
                 min_input_size=256, module="sg_stereo.backbones.psmnet"),
)}


def register_spec(spec: BackboneSpec) -> BackboneSpec:
    """Add ``spec`` to the registry; the same name twice with other facts is an error."""
    known = BACKBONE_SPECS.get(spec.name)
    if known is not None and known != spec:
        raise ValueError(f"backbone {spec.name!r} is already registered with other facts: {known}")
    BACKBONE_SPECS[spec.name] = spec
    return spec


def known_backbone_names() -> tuple[str, ...]:
    """The names with a spec (the official five and any registered since)."""
    return tuple(BACKBONE_SPECS)


def get_spec(name: object) -> BackboneSpec:
    """The spec of backbone ``name``; ``ValueError`` listing the choices otherwise.

    A name without a spec may be a backbone file of ``sg_stereo/backbones/`` that declares its facts on its
    model class (the README's "Adding a backbone"): only then are the backbone modules imported, once, so
    that they register (for the official five nothing is imported)."""
    if isinstance(name, str) and name not in BACKBONE_SPECS:
        import importlib

        importlib.import_module("sg_stereo.backbones").backbone_names()  # runs the discovery, registering specs
    if isinstance(name, str) and name in BACKBONE_SPECS:
        return BACKBONE_SPECS[name]
    raise ValueError(f"SGConfig.backbone must be one of {list(BACKBONE_SPECS)}, got {name!r}")
