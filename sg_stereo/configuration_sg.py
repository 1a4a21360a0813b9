"""`SGConfig`: the one configuration object of every sg_stereo model.

The disparity-bin convention (``docs/bins.md``): with ``D = max_disp + 2 * d_ext`` full-resolution
bins, the cost volume has ``D / 4`` bins at 1/4 resolution; quarter bin ``i`` is the shift
``i - d_ext / 4`` and stands for the disparity ``4 * i - d_ext`` pixels.
"""

from __future__ import annotations

import inspect
import re
import typing
from dataclasses import dataclass
from typing import Any, Optional, Sequence

from transformers import AutoConfig, PretrainedConfig

from .backbone_specs import BackboneSpec, get_spec

LOSS_NAMES = ("sg", "smooth_l1", "l1", "ce", "laplacian_ce")
INTERPOLATION_MODES = ("bilinear", "trilinear")
SG_TARGET_MODES = ("sampled", "unbiased")
REFINEMENT_MODES = ("none", "guided")
REFINEMENT_LOSSES = ("l1", "smooth_l1")


def _spec(name: Any) -> BackboneSpec:
    """The facts of backbone ``name`` (head weights, multiples, ...), read without importing any network."""
    return get_spec(name)


def _choice(field: str, value: Any, allowed: Sequence[str]) -> str:
    if value not in allowed:
        raise ValueError(f"SGConfig.{field} must be one of {list(allowed)}, got {value!r}")
    return value


def _number(field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"SGConfig.{field} must be a number, got {value!r}")
    return float(value)


def _integer(field: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ValueError(f"SGConfig.{field} must be an integer, got {value!r}")
    return int(value)


#: The loss fields: what a training step may set for itself (:class:`sg_stereo.sampling_gaussian.LossSettings`).
LOSS_FIELDS = ("loss", "sigma", "sg_lambda", "laplace_b", "sg_target", "disparity_weight", "edge_weight",
               "final_capped_weight", "final_capped_truncation")

#: The numeric loss fields that may be 0 (the others must be > 0).
_NON_NEGATIVE_LOSS_FIELDS = ("sg_lambda", "disparity_weight", "final_capped_weight")


def check_loss_fields(**fields: Any) -> dict[str, Any]:
    """The given loss fields (any of :data:`LOSS_FIELDS`), checked and normalised; ``ValueError`` naming the
    field otherwise. The one statement of these rules: :meth:`SGConfig.validate` and a training step's
    :class:`~sg_stereo.sampling_gaussian.LossSettings` both use it."""
    unknown = sorted(set(fields) - set(LOSS_FIELDS))
    if unknown:
        raise ValueError(f"{unknown} are not loss fields; the loss fields are {list(LOSS_FIELDS)}")
    out: dict[str, Any] = {}
    for name, value in fields.items():
        if name == "loss":
            out[name] = _choice("loss", value, LOSS_NAMES)
        elif name == "sg_target":
            out[name] = _choice("sg_target", value, SG_TARGET_MODES)
        else:
            number = _number(name, value)
            if name in _NON_NEGATIVE_LOSS_FIELDS and number < 0:
                raise ValueError(f"SGConfig.{name} must be >= 0, got {value!r}")
            if name not in _NON_NEGATIVE_LOSS_FIELDS and not number > 0:
                raise ValueError(f"SGConfig.{name} must be > 0, got {value!r}")
            out[name] = number
    return out


class SGConfig(PretrainedConfig):
    r"""Configuration of an :class:`~sg_stereo.SGStereoModel`.

    Args:
        backbone (`str`, defaults to `"msnet2d"`):
            The stereo network: a backbone with a spec (`sg_stereo.backbone_specs.BACKBONE_SPECS`:
            `"psmnet"`, `"gwcnet-g"`, `"msnet2d"`, `"msnet3d"`, `"igev"`).
        max_disp (`int`, defaults to 192):
            The official disparity range `[0, max_disp)` in pixels. A positive multiple of 16.
        d_ext (`int`, defaults to 16):
            Range extension in pixels on both sides: the cost volume covers `[-d_ext, max_disp + d_ext)`.
            A non-negative multiple of 4 such that the bin count ``max_disp/4 + d_ext/2`` survives the
            backbone's strided 3D encoder-decoder (a multiple of 4 bins for PSMNet, GwcNet-g and MSNet3D,
            8 for IGEV; with ``max_disp = 192`` that is ``d_ext`` a multiple of 8, resp. 16). `0` with `interpolation="trilinear"` is
            the official network.
        sigma (`float`, defaults to 0.5):
            Width of the Sampling-Gaussian target, in bins of the supervised distribution (quarter bins
            in bilinear mode, where 0.5 is 2 px; full-resolution bins in trilinear mode). `> 0`.
        sg_target (`str`, defaults to `"sampled"`):
            The Sampling-Gaussian target of the losses that use it (`"sg"`, `"l1"`, `"ce"`). `"sampled"` is the
            paper's: the Gaussian centred at the ground truth `mu`, sampled at the bins and normalised; its mean
            is off `mu` by up to 2.26e-2 bins at `sigma = 0.5` (the sampling) and by much more within a few
            `sigma` of the range ends (the truncation). `"unbiased"` re-centres it, per pixel, so that its mean
            is exactly `mu` (`mu` clamped into `[bin 0, last bin]`; see
            :func:`sg_stereo.sampling_gaussian.unbiased_center`).
        sg_lambda (`float`, defaults to 0.5):
            Weight of the cosine term: `loss = L1(p, q) - sg_lambda * cos(p, q)`. `>= 0`.
        interpolation (`str`, defaults to `"bilinear"`):
            `"bilinear"` upsamples the logits in H and W only, keeping the `D/4` bins (SG); `"trilinear"`
            upsamples bins too, to `D` full-resolution bins (the official networks).
        loss (`str`, defaults to `"sg"`):
            `"sg"` (L1 + cosine to the sampled Gaussian), `"smooth_l1"` (official soft-argmax loss),
            `"l1"` (SG with `sg_lambda = 0`), `"ce"` (cross-entropy to the sampled Gaussian) or
            `"laplacian_ce"` (cross-entropy to a discrete Laplacian of scale `laplace_b`).
        laplace_b (`float`, defaults to 0.8):
            Scale of the Laplacian target of `loss="laplacian_ce"`, in bins. `> 0`.
        disparity_weight (`float`, defaults to 0.0):
            Weight of a smooth-L1 term on each head's disparity (the soft-argmax expectation), added to the
            distribution losses (`"sg"`, `"l1"`, `"ce"`, `"laplacian_ce"`): `loss = dist_loss + disparity_weight *
            smooth_l1(d, gt)`. It penalises what the distribution losses barely see: probability mass far from
            the ground truth, which pulls the expectation away from it. `>= 0`; `0` is the paper's loss; with
            `loss="smooth_l1"` it adds nothing (that loss is already the disparity term).
        edge_weight (`float`, defaults to 1.0):
            Loss weight of the training pixels near a ground-truth depth edge, against 1 for the others: within
            4 px (one quarter-resolution cell) of a jump of more than 2 px to a 4-neighbour or of a pixel without
            valid ground truth (:func:`sg_stereo.metrics.edge_regions` on the valid pixels). Every head's loss is
            then the weighted mean over the valid pixels. `> 0`; `1` is the paper's unweighted mean.
        final_capped_weight (`float`, defaults to 0.0):
            Weight of a smooth-L1 term (Huber at 1 px) on the network's final disparity only (the last head, or
            IGEV's last iteration; before any guided refinement), with each pixel's error capped at
            `final_capped_truncation`: `loss += final_capped_weight * mean(huber(min(|d - gt|, cap)))`. It charges
            the pixels a few px off (at depth edges, the sub-pixel interior) and gives no gradient to the gross
            mismatches beyond the cap, which `disparity_weight` keeps charging. `>= 0`; `0` is the paper's loss.
        final_capped_truncation (`float`, defaults to 8.0):
            The cap of `final_capped_weight`'s term, in px. `> 0`.
        refinement (`str`, defaults to `"none"`):
            `"none"`: the model's output is the network's own (the official architecture). `"guided"`: a small
            full-resolution network (:class:`sg_stereo.refinement.GuidedRefinement`) corrects that disparity with
            a residual, from the left image, the photometric error of the warped right image and the
            distribution's std; it is supervised on the valid pixels with `refinement_loss`, weighted by
            `refinement_weight`.
        refinement_channels (`int`, defaults to 32):
            The width of the guided refinement's layers. `>= 1`.
        refinement_weight (`float`, defaults to 1.0):
            Loss weight of the guided refinement's term. `>= 0`.
        refinement_loss (`str`, defaults to `"l1"`):
            The guided refinement's loss: `"l1"` or `"smooth_l1"` (Huber at 1 px: pixels that are already within a
            pixel pull little, so the gradient comes from the pixels a correction can improve).
        refinement_truncation (`float`, defaults to 0.0):
            Cap on each pixel's error in the guided refinement's loss, `min(|d - gt|, refinement_truncation)` px:
            pixels off by more (gross mismatches, which a local correction cannot fix) give it no gradient.
            `>= 0`; `0`: no cap.
        head_weights (`list[float]`, *optional*):
            Loss weight of every training head in the official order. Defaults to the backbone model's
            ``official_head_weights`` (e.g. PSMNet 0.5/0.7/1.0, GwcNet-g and MSNet 0.5/0.5/0.7/1.0).
        min_valid_disp (`float`, defaults to 0.0):
            Training pixels are valid when `min_valid_disp < gt < max_valid_disp`.
        max_valid_disp (`float`, *optional*):
            The upper end of the valid training disparities; defaults to `max_disp`.
        train_iters (`int`, defaults to 22):
            IGEV's GRU iterations in training.
        valid_iters (`int`, defaults to 32):
            IGEV's GRU iterations in evaluation and inference (the paper times 16).
        igev_gamma (`float`, defaults to 0.9):
            IGEV's sequence-loss decay.
        igev_freeze_bn (`bool`, defaults to `True`):
            Keep IGEV's BatchNorm2d layers in eval mode during training (the official recipe).
    """

    model_type = "sg-stereo"

    def __init__(
        self,
        backbone: str = "msnet2d",
        max_disp: int = 192,
        d_ext: int = 16,
        sigma: float = 0.5,
        sg_lambda: float = 0.5,
        interpolation: str = "bilinear",
        loss: str = "sg",
        laplace_b: float = 0.8,
        head_weights: Sequence[float] | None = None,
        min_valid_disp: float = 0.0,
        max_valid_disp: float | None = None,
        train_iters: int = 22,
        valid_iters: int = 32,
        igev_gamma: float = 0.9,
        igev_freeze_bn: bool = True,
        sg_target: str = "sampled",
        disparity_weight: float = 0.0,
        final_capped_weight: float = 0.0,
        final_capped_truncation: float = 8.0,
        edge_weight: float = 1.0,
        refinement: str = "none",
        refinement_channels: int = 32,
        refinement_weight: float = 1.0,
        refinement_loss: str = "l1",
        refinement_truncation: float = 0.0,
        **kwargs: Any,
    ) -> None:
        self.backbone = backbone
        self.max_disp = max_disp
        self.d_ext = d_ext
        self.sigma = sigma
        self.sg_lambda = sg_lambda
        self.interpolation = interpolation
        self.loss = loss
        self.laplace_b = laplace_b
        self.head_weights = head_weights
        self.min_valid_disp = min_valid_disp
        self.max_valid_disp = max_valid_disp
        self.train_iters = train_iters
        self.valid_iters = valid_iters
        self.igev_gamma = igev_gamma
        self.igev_freeze_bn = igev_freeze_bn
        self.sg_target = sg_target
        self.disparity_weight = disparity_weight
        self.final_capped_weight = final_capped_weight
        self.final_capped_truncation = final_capped_truncation
        self.edge_weight = edge_weight
        self.refinement = refinement
        self.refinement_channels = refinement_channels
        self.refinement_weight = refinement_weight
        self.refinement_loss = refinement_loss
        self.refinement_truncation = refinement_truncation
        self.validate()
        super().__init__(**kwargs)

    @classmethod
    def from_dict(cls, config_dict: dict[str, Any], **kwargs: Any):
        """As :meth:`PretrainedConfig.from_dict`, then re-validated: overrides passed to ``from_pretrained``
        are set as attributes after ``__init__`` and must obey the same rules."""
        out = super().from_dict(config_dict, **kwargs)
        config = out[0] if isinstance(out, tuple) else out
        config.validate()
        return out

    def validate(self) -> None:
        """Check and normalise every field; ``ValueError`` naming the field and the allowed values.

        Called by ``__init__``, after ``from_pretrained`` overrides, and by :class:`SGStereoModel` before
        it builds a network, so attributes changed by hand are checked too.
        """
        facts = _spec(self.backbone)
        self.max_disp = _integer("max_disp", self.max_disp)
        if self.max_disp <= 0 or self.max_disp % 16:
            raise ValueError(f"SGConfig.max_disp must be a positive multiple of 16, got {self.max_disp!r}")
        self.d_ext = _integer("d_ext", self.d_ext)
        if self.d_ext < 0 or self.d_ext % 4:
            raise ValueError(f"SGConfig.d_ext must be a non-negative multiple of 4, got {self.d_ext!r}")
        bins = (self.max_disp + 2 * self.d_ext) // 4
        multiple = facts.bin_multiple
        if bins % multiple:
            raise ValueError(
                f"SGConfig.max_disp={self.max_disp} and d_ext={self.d_ext} give max_disp/4 + d_ext/2 = {bins} "
                f"quarter-resolution bins; backbone {self.backbone!r} needs a multiple of {multiple} "
                f"(its encoder-decoder halves the bin axis {multiple.bit_length() - 1} times): change max_disp or d_ext"
            )
        self.interpolation = _choice("interpolation", self.interpolation, INTERPOLATION_MODES)
        checked = check_loss_fields(loss=self.loss, sigma=self.sigma, sg_lambda=self.sg_lambda,
                                    laplace_b=self.laplace_b, sg_target=getattr(self, "sg_target", "sampled"),
                                    disparity_weight=getattr(self, "disparity_weight", 0.0),
                                    edge_weight=getattr(self, "edge_weight", 1.0),
                                    final_capped_weight=getattr(self, "final_capped_weight", 0.0),
                                    final_capped_truncation=getattr(self, "final_capped_truncation", 8.0))
        for name, value in checked.items():
            setattr(self, name, value)
        weights = facts.official_head_weights if self.head_weights is None else self.head_weights
        if isinstance(weights, (str, bytes)) or not hasattr(weights, "__len__"):
            raise ValueError(f"SGConfig.head_weights must be a list of numbers, got {weights!r}")
        weights = [_number("head_weights", w) for w in weights]
        if not weights or any(w < 0 for w in weights):
            raise ValueError(f"SGConfig.head_weights must be a non-empty list of non-negative numbers, got {weights!r}")
        expected = len(facts.official_head_weights)
        if len(weights) != expected:
            raise ValueError(f"SGConfig.head_weights must have {expected} entries for backbone {self.backbone!r}, got {len(weights)}")
        self.head_weights = weights
        self.min_valid_disp = _number("min_valid_disp", self.min_valid_disp)
        self.max_valid_disp = float(self.max_disp) if self.max_valid_disp is None else _number("max_valid_disp", self.max_valid_disp)
        if self.max_valid_disp <= self.min_valid_disp:
            raise ValueError(
                f"SGConfig.max_valid_disp ({self.max_valid_disp}) must be greater than min_valid_disp ({self.min_valid_disp})"
            )
        if self.max_valid_disp > self.max_disp + self.d_ext or self.min_valid_disp < -self.d_ext:
            raise ValueError(
                f"SGConfig.min_valid_disp/max_valid_disp ({self.min_valid_disp}, {self.max_valid_disp}) must lie inside the "
                f"volume's range [{-self.d_ext}, {self.max_disp + self.d_ext}]"
            )
        self.train_iters = _integer("train_iters", self.train_iters)
        self.valid_iters = _integer("valid_iters", self.valid_iters)
        if self.train_iters < 1 or self.valid_iters < 1:
            raise ValueError(f"SGConfig.train_iters and valid_iters must be >= 1, got {self.train_iters!r}, {self.valid_iters!r}")
        self.igev_gamma = _number("igev_gamma", self.igev_gamma)
        if not 0 < self.igev_gamma <= 1:
            raise ValueError(f"SGConfig.igev_gamma must be in (0, 1], got {self.igev_gamma!r}")
        self.refinement = _choice("refinement", getattr(self, "refinement", "none"), REFINEMENT_MODES)
        self.refinement_channels = _integer("refinement_channels", getattr(self, "refinement_channels", 32))
        if self.refinement_channels < 1:
            raise ValueError(f"SGConfig.refinement_channels must be >= 1, got {self.refinement_channels!r}")
        self.refinement_weight = _number("refinement_weight", getattr(self, "refinement_weight", 1.0))
        if self.refinement_weight < 0:
            raise ValueError(f"SGConfig.refinement_weight must be >= 0, got {self.refinement_weight!r}")
        self.refinement_loss = _choice("refinement_loss", getattr(self, "refinement_loss", "l1"), REFINEMENT_LOSSES)
        self.refinement_truncation = _number("refinement_truncation", getattr(self, "refinement_truncation", 0.0))
        if self.refinement_truncation < 0:
            raise ValueError(f"SGConfig.refinement_truncation must be >= 0, got {self.refinement_truncation!r}")
        if not isinstance(self.igev_freeze_bn, bool):
            raise ValueError(f"SGConfig.igev_freeze_bn must be True or False, got {self.igev_freeze_bn!r}")

    # ----------------------------------------------------------------- derived quantities
    @property
    def num_bins(self) -> int:
        """Quarter-resolution bins of the cost volume: `D / 4 = (max_disp + 2 * d_ext) / 4`."""
        return (self.max_disp + 2 * self.d_ext) // 4

    @property
    def shift0(self) -> int:
        """The shift (at 1/4 resolution) of quarter bin 0: `-d_ext / 4`."""
        return -(self.d_ext // 4)

    @property
    def input_multiple(self) -> int:
        """Input height and width must be multiples of this (the backbone's own fact)."""
        return _spec(self.backbone).input_multiple

    @property
    def min_input_size(self) -> int:
        """Input height and width must be at least this (PSMNet's widest pooling branch: 256)."""
        return _spec(self.backbone).min_input_size

    @property
    def normalization(self) -> str:
        """`"imagenet"` (mean/std on [0, 1]) or `"0-255"` (raw pixel values, IGEV)."""
        return _spec(self.backbone).normalization

    @property
    def is_official(self) -> bool:
        """Whether this configuration is the official network (no range extension, trilinear, no refinement)."""
        return self.d_ext == 0 and self.interpolation == "trilinear" and getattr(self, "refinement", "none") == "none"


@dataclass(frozen=True)
class ConfigField:
    """One argument of :class:`SGConfig`: its name, type, default and help text."""

    name: str
    type: Any
    default: Any
    help: str


def config_fields() -> tuple[ConfigField, ...]:
    """Every argument of :class:`SGConfig`, in signature order: the default from ``__init__``'s signature, the
    type from its annotation (``Sequence[float]`` read as ``list[float]``) and the help from the class docstring's
    ``Args:`` entry. The one statement of each default and help text; the training command's model arguments
    (:class:`sg_stereo.training.arguments.ModelArguments`) are derived from it."""
    helps: dict[str, str] = {}
    name = None
    for line in (SGConfig.__doc__ or "").split("Args:", 1)[-1].splitlines():
        head = re.match(r"^ {8}(\w+) \(`", line)
        if head:
            name = head.group(1)
            helps[name] = ""
        elif name and line.startswith(" " * 12):
            helps[name] = f"{helps[name]} {line.strip()}".strip()
    hints = typing.get_type_hints(SGConfig.__init__)
    out = []
    for param in inspect.signature(SGConfig.__init__).parameters.values():
        if param.name in ("self", "kwargs"):
            continue
        if param.name not in helps:
            raise RuntimeError(f"SGConfig's docstring has no Args entry for {param.name!r}")
        kind = hints[param.name]
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        optional = len(args) < len(typing.get_args(kind))
        if optional:
            kind = args[0]
        if typing.get_origin(kind) in (list, Sequence, typing.get_origin(Sequence[float])):
            kind = list[typing.get_args(kind)[0]]
        out.append(ConfigField(param.name, Optional[kind] if optional else kind, param.default,
                               re.sub(r":\w+:", "", helps[param.name]).replace("`", "")))
    return tuple(out)


AutoConfig.register("sg-stereo", SGConfig, exist_ok=True)
