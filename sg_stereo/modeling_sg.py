"""`SGStereoModel`: any of the five backbones with Sampling-Gaussian supervision, as a `PreTrainedModel`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from transformers import AutoModel, PreTrainedModel
from transformers import initialization as init
from transformers.utils import ModelOutput

from . import loading
from .backbones import BackboneOutput, get_backbone_class
from .configuration_sg import SGConfig
from .ops import moments, regress, regress_moments
from .refinement import GuidedRefinement
from .sampling_gaussian import LossSettings, capped_disparity_loss, head_loss, l1_loss, pixel_weights, valid_mask


@dataclass
class StereoOutput(ModelOutput):
    """Output of :class:`SGStereoModel`.

    Args:
        loss: scalar training loss (only when ``disparity`` was given to ``forward``).
        disparity: ``[B, H, W]`` final disparity in pixels.
        probability: ``[B, bins, H, W]`` the final distribution head's distribution (``N`` bins in
            bilinear mode, ``4 N`` in trilinear mode; IGEV: its GEV distribution).
        head_disparities: every head's ``[B, H, W]`` disparity in the official order (eval mode: the
            final one; IGEV: the initial disparity, then every GRU iterate).
        head_probabilities: the distributions the loss supervises, one per distribution head.
        bin_values: ``[bins]`` the disparity in pixels of every bin of ``probability``.
    """

    loss: torch.Tensor | None = None
    disparity: torch.Tensor | None = None
    probability: torch.Tensor | None = None
    head_disparities: tuple[torch.Tensor, ...] | None = None
    head_probabilities: tuple[torch.Tensor, ...] | None = None
    bin_values: torch.Tensor | None = None


def official_init(module: nn.Module) -> None:
    """The PSMNet / GwcNet / MSNet initialisation rule (``docs/architectures.md`` §1.6).

    Conv2d/Conv3d weights ~ N(0, sqrt(2 / (prod(kernel) * C_out))) (fan-out He); BatchNorm weight 1,
    bias 0; Linear bias 0. Transposed convolutions and conv biases keep PyTorch's default init, as in
    the official code (its type checks do not match them).
    """
    if type(module) in (nn.Conv2d, nn.Conv3d):
        n = math.prod(module.kernel_size) * module.out_channels
        init.normal_(module.weight, 0.0, math.sqrt(2.0 / n))
    elif isinstance(module, (nn.BatchNorm2d, nn.BatchNorm3d)):
        init.ones_(module.weight)
        init.zeros_(module.bias)
        if module.running_mean is not None:
            init.zeros_(module.running_mean)
            init.ones_(module.running_var)
            init.zeros_(module.num_batches_tracked)
    elif isinstance(module, nn.Linear) and module.bias is not None:
        init.zeros_(module.bias)


class SGPreTrainedModel(PreTrainedModel):
    """Weight initialisation and loading rules shared by the sg_stereo models."""

    config_class = SGConfig
    base_model_prefix = "sg_stereo"
    main_input_name = "left"
    input_modalities = "image"
    supports_gradient_checkpointing = False

    def _init_weights(self, module: nn.Module) -> None:
        """The official initialisation of one module: the network's own ``init_weights`` where it has one
        (IGEV), else the PSMNet / GwcNet / MSNet rule, :func:`official_init`. The guided refinement keeps its
        own rule, :meth:`~sg_stereo.refinement.GuidedRefinement.init_module` (PyTorch's default, its last
        convolution zero: a fresh refinement is the identity)."""
        refinement = getattr(self, "refinement", None)
        if refinement is not None and any(module is m for m in refinement.modules()):
            refinement.init_module(module)
            return
        backbone = getattr(self, "backbone", None)
        getattr(backbone, "init_weights", official_init)(module)

    @classmethod
    def from_pretrained(cls, pretrained_model_name_or_path, *args: Any, **kwargs: Any):
        """Load a ``save_pretrained`` directory, strictly, as the model class of its backbone.

        ``SGStereoModel.from_pretrained`` (and ``AutoModel``) give the registered class of the saved
        ``config.backbone``; a backbone class refuses a directory of another backbone. Unlike plain
        transformers (which only warns), a checkpoint whose weights do not match the model built from
        ``config`` -- another backbone, another bin count -- is refused with a ``ValueError`` naming the
        offending keys, and so is a truncated or corrupt weights file (the policy: :mod:`sg_stereo.loading`).
        """
        path = pretrained_model_name_or_path
        config = loading.effective_config(path, kwargs)
        loading.check_backbone(path, cls.backbone_name or config.backbone, config, kwargs)
        target = get_backbone_class(config.backbone)
        if cls is not target:
            return target.from_pretrained(path, *args, **kwargs)

        want_info = kwargs.pop("output_loading_info", False)
        with torch.device("meta"):  # the shapes the config gives, nothing allocated
            expected = {k: tuple(v.shape) for k, v in SGStereoModel(config).state_dict().items()}
        loading.check_weight_shapes(path, config, expected)
        model, info = super().from_pretrained(path, *args, output_loading_info=True, **kwargs)
        loading.check_loading_info(path, model.config, info)
        return (model, info) if want_info else model


class SGStereoModel(SGPreTrainedModel):
    """A stereo network ending in a cost volume over disparity bins: the common base of every backbone.

    ``SGStereoModel(config)`` builds the registered model class of ``config.backbone`` (e.g.
    :class:`~sg_stereo.backbones.gwcnet.GwcNetGModel`), so ``isinstance(model, SGStereoModel)`` holds
    for all of them. Each subclass carries its backbone's facts as class attributes, set from its spec
    (:mod:`sg_stereo.backbone_specs`) by :func:`~sg_stereo.backbones.register_backbone`, and its network as
    ``network_class``, built as ``self.backbone``.

    ``forward(left, right, disparity=None, valid=None, loss_settings=None)``: ``left``/``right``
    ``[B, 3, H, W]`` float images normalised as the backbone expects (``config.normalization``), H and W
    multiples of ``config.input_multiple``. With ``disparity`` ``[B, H, W]`` (pixels) the configured loss is
    computed over every training head with ``config.head_weights``; ``loss_settings`` (e.g.
    ``{"loss": "smooth_l1"}`` or ``{"sigma": 2.0}``, the fields of
    :data:`~sg_stereo.configuration_sg.LOSS_FIELDS`) replaces the config's loss fields for this call only,
    as the training loop's warm-up loss and sigma schedule do: the config is never changed.

    With ``config.refinement == "guided"`` the model also holds ``self.refinement``
    (:class:`~sg_stereo.refinement.GuidedRefinement`), which corrects the network's output at full resolution;
    :meth:`freeze_backbone` trains it alone on a trained network.
    """

    # the backbone's facts; every registered subclass sets them
    backbone_name: str = ""
    title: str = ""
    official_head_weights: tuple[float, ...] = ()
    input_multiple: int = 16
    bin_multiple: int = 1
    normalization: str = "imagenet"
    min_input_size: int = 0
    training_only_modules: tuple[str, ...] = ()
    network_class: type[nn.Module] | None = None
    #: which convolutions run channels-last in the optimised inference path (2: 2D, 3: 3D); measured
    #: per backbone in ``benchmarks/inference_speed.py``
    channels_last_dims: tuple[int, ...] = (2, 3)

    def __new__(cls, config: SGConfig | None = None, *args: Any, **kwargs: Any):
        if cls is SGStereoModel and isinstance(config, SGConfig):
            config.validate()
            cls = get_backbone_class(config.backbone)
        return super().__new__(cls)

    def __init__(self, config: SGConfig) -> None:
        config.validate()
        if config.backbone != self.backbone_name:
            raise ValueError(f"{type(self).__name__} is the {self.backbone_name!r} model; config.backbone is {config.backbone!r}")
        super().__init__(config)
        self.backbone = self.network_class(config)
        if config.refinement == "guided":
            self.refinement = GuidedRefinement(config.refinement_channels, config.max_disp)
        self.backbone_frozen = False
        self.post_init()

    # ------------------------------------------------------------------------------------ checks
    def _check_inputs(self, left: torch.Tensor, right: torch.Tensor) -> None:
        """Shapes and types only: values are not inspected here (that would sync the device every step);
        the predictor and the data loaders refuse NaN/inf images."""
        for name, t in (("left", left), ("right", right)):
            if not isinstance(t, torch.Tensor):
                raise TypeError(f"{name} must be a torch.Tensor [B, 3, H, W], got {type(t).__name__}")
            if t.dim() != 4 or t.shape[1] != 3:
                raise ValueError(f"{name} must be [B, 3, H, W], got shape {tuple(t.shape)}")
            if not t.is_floating_point():
                raise ValueError(f"{name} must be a float tensor normalised for {self.config.backbone}, got {t.dtype}")
        if left.shape != right.shape:
            raise ValueError(f"left and right images must have the same shape, got {tuple(left.shape)} and {tuple(right.shape)}")
        h, w = left.shape[-2:]
        m = self.input_multiple
        if h % m or w % m:
            raise ValueError(
                f"{self.config.backbone} needs H and W divisible by {m}, got {h}x{w} "
                f"(pad the images, e.g. with sg_stereo.StereoPredictor, which pads and unpads)"
            )
        if h < self.min_input_size or w < self.min_input_size:
            raise ValueError(f"{self.config.backbone} needs H and W >= {self.min_input_size}, got {h}x{w}")

    # ----------------------------------------------------------------------------------- forward
    def forward(
        self,
        left: torch.Tensor,
        right: torch.Tensor,
        disparity: torch.Tensor | None = None,
        valid: torch.Tensor | None = None,
        return_dict: bool | None = None,
        loss_settings: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> StereoOutput:
        """Run the network. See the class docstring for the inputs; returns a :class:`StereoOutput`."""
        self._check_inputs(left, right)
        cfg = self.config
        loss_cfg = LossSettings(cfg, **loss_settings) if loss_settings else cfg
        out: BackboneOutput = self.backbone(left, right)
        need_log = disparity is not None and loss_cfg.loss in ("ce", "laplacian_ce")
        heads = [regress(logits, tuple(left.shape[-2:]), cfg.interpolation, cfg.d_ext, need_log) for logits in out.logits]
        own = list(out.own_disparities or [None] * len(heads))
        refinements, refinement_weights = list(out.refinements or ()), list(out.refinement_weights or ())
        disparities = [d if d is not None else h.disparity for h, d in zip(heads, own)] + refinements
        final = network_final = out.final_disparity(heads[-1].disparity)
        guided = None
        if cfg.refinement == "guided":
            _, spread = moments(heads[-1].probability, heads[-1].bin_values)
            guided = self.refinement(left, right, final, spread)
            disparities.append(guided)
            final = guided

        loss = None
        if disparity is not None:
            disparity = disparity[:, 0] if disparity.dim() == 4 and disparity.shape[1] == 1 else disparity
            valid = valid[:, 0] if valid is not None and valid.dim() == 4 and valid.shape[1] == 1 else valid
            if disparity.shape != final.shape:
                raise ValueError(f"ground-truth disparity must be [B, H, W] = {tuple(final.shape)}, got {tuple(disparity.shape)}")
            mask = pixel_weights(loss_cfg, disparity, valid_mask(cfg, disparity.to(final.dtype), valid))
            loss = final.new_zeros(())
            if not self.backbone_frozen:  # a frozen network's heads have no gradient: only the refinement learns
                weights = cfg.head_weights if self.backbone.training else [1.0] * len(heads)
                if len(weights) != len(heads):
                    raise ValueError(f"config.head_weights has {len(weights)} entries for {len(heads)} heads")
                loss = sum(w * head_loss(loss_cfg, h, disparity, mask, d) for w, h, d in zip(weights, heads, own))
                loss = loss + sum(w * l1_loss(d, disparity, mask) for w, d in zip(refinement_weights, refinements))
                if loss_cfg.final_capped_weight:  # the network's own final disparity, before any guided refinement
                    loss = loss + loss_cfg.final_capped_weight * capped_disparity_loss(
                        network_final, disparity, mask, "smooth_l1", loss_cfg.final_capped_truncation)
            if guided is not None:
                loss = loss + cfg.refinement_weight * capped_disparity_loss(guided, disparity, mask, cfg.refinement_loss,
                                                                            cfg.refinement_truncation)

        return StereoOutput(
            loss=loss,
            disparity=final,
            probability=heads[-1].probability,
            head_disparities=tuple(disparities) if self.training else (final,),
            head_probabilities=tuple(h.probability for h in heads),
            bin_values=heads[-1].bin_values,
        )

    @torch.no_grad()
    def disparity_and_uncertainty(self, left: torch.Tensor, right: torch.Tensor,
                                  rows_per_chunk: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
        """Inference without the full-resolution distribution: ``(disparity, uncertainty)`` ``[B, H, W]``.

        The disparity equals ``forward(left, right).disparity`` in eval mode and the uncertainty is the std
        of ``forward(...).probability``; the final head is regressed in bands of ``rows_per_chunk`` rows
        (:func:`sg_stereo.ops.regress_moments`), so memory stays at the size of one band.
        """
        if self.training:
            raise RuntimeError("disparity_and_uncertainty is for eval mode: call model.eval() first")
        self._check_inputs(left, right)
        out: BackboneOutput = self.backbone(left, right)
        cfg = self.config
        disparity, std = regress_moments(out.logits[-1], tuple(left.shape[-2:]), cfg.interpolation, cfg.d_ext, rows_per_chunk)
        disparity = out.final_disparity(disparity)
        if cfg.refinement == "guided":
            disparity = self.refinement(left, right, disparity, std)
        return disparity, std

    def train(self, mode: bool = True):
        if mode and getattr(self, "is_inference_optimized", False):
            raise RuntimeError("this model was optimised for inference (BatchNorm folded): train the original model")
        super().train(mode)
        if getattr(self, "backbone_frozen", False):
            self.backbone.eval()
        return self

    def freeze_backbone(self) -> "SGStereoModel":
        """Train the guided refinement alone: the network's weights stop requiring gradients and the network
        stays in eval mode (its BatchNorm statistics fixed, only its final head computed) through ``train()``;
        the loss is then the refinement's L1 term alone. Needs ``config.refinement == "guided"``."""
        if self.config.refinement == "none":
            raise ValueError("freeze_backbone trains the guided refinement alone: this model has none "
                             "(config.refinement is 'none')")
        self.backbone.requires_grad_(False)
        self.backbone_frozen = True
        self.backbone.eval()
        return self

    # ------------------------------------------------------------------------------------ helpers
    def num_inference_parameters(self) -> int:
        """Parameters used at inference (the official count excludes training-only heads)."""
        return count_parameters(self, inference_only=True)


def count_parameters(model: nn.Module, inference_only: bool = False) -> int:
    """Number of (distinct) parameters of an :class:`SGStereoModel`.

    With ``inference_only`` the model's ``training_only_modules`` (GwcNet-g and MSNet ``classif0..2``,
    IGEV ``spx*``) are excluded, which is how the papers count.
    """
    skip: set[int] = set()
    if inference_only:
        for name in model.training_only_modules:
            skip.update(id(p) for p in model.backbone.get_submodule(name).parameters())
    seen: set[int] = set()
    total = 0
    for p in model.parameters():
        if id(p) in seen or id(p) in skip:
            continue
        seen.add(id(p))
        total += p.numel()
    return total


AutoModel.register(SGConfig, SGStereoModel, exist_ok=True)  # AutoConfig: sg_stereo/configuration_sg.py
