"""The model and optimiser of a run, and a digest of its parameters (to check data-parallel ranks)."""

from __future__ import annotations

import copy
import hashlib
import logging
import re
from pathlib import Path

import torch

from ..configuration_sg import SGConfig
from ..modeling_sg import SGStereoModel
from ..pretrained import looks_like_hub_id
from .arguments import SG_CONFIG_FIELDS, TrainingConfig

logger = logging.getLogger("sg_stereo.training")


def build_model(cfg: TrainingConfig) -> SGStereoModel:
    """A fresh model from the SG settings, or ``init_from``'s weights loaded strictly into it."""
    config = cfg.sg_config()
    src = cfg.init_from
    if not src:
        model = SGStereoModel(config)
        if cfg.head_init_scale is not None:
            names = scale_logit_layers(model, cfg.head_init_scale)
            logger.info("head_init_scale %g: rescaled %s", cfg.head_init_scale, ", ".join(names))
        return model
    path = Path(src)
    if path.is_dir() or looks_like_hub_id(src):
        logger.info("initialising from the save_pretrained model %s", src)
        if config.refinement != "none" and SGConfig.from_pretrained(src).refinement == "none":
            return with_fresh_refinement(src, config)
        return SGStereoModel.from_pretrained(src, config=config)
    if path.is_file():
        from ..convert import from_official, load_checkpoint_file

        logger.info("initialising from the official checkpoint %s", src)
        sg = {k: v for k, v in config.to_dict().items() if k in SG_CONFIG_FIELDS and k != "backbone"}
        return from_official(cfg.backbone, load_checkpoint_file(path), **sg)
    raise FileNotFoundError(f"init_from: {src} is neither a model directory nor a checkpoint file")


def with_fresh_refinement(src: str, config: SGConfig) -> SGStereoModel:
    """The model of ``config`` with the network's weights of ``src``, a model directory saved without a guided
    refinement, and a fresh refinement (the identity: it starts from ``src``'s own output)."""
    plain = copy.deepcopy(config)
    plain.refinement = "none"
    source = SGStereoModel.from_pretrained(src, config=plain)
    model = SGStereoModel(config)
    missing, unexpected = model.load_state_dict(source.state_dict(), strict=False)
    stray = [k for k in missing if not k.startswith("refinement.")] + list(unexpected)
    if stray:
        raise ValueError(f"init_from {src}: its weights do not match the network of the config: {stray[:8]}")
    logger.info("init_from %s has no guided refinement: a fresh one starts as the identity", src)
    return model


def logit_layers(model: torch.nn.Module) -> dict[str, torch.nn.Module]:
    """The layers that produce a backbone's logits: the last convolution of each distribution head's
    classifier (the modules named ``classif0..3`` / ``classifier``; MSNet2D's ends in an ``N``-channel 2D
    convolution, the 3D networks' in a one-channel ``Conv3d``). IGEV's GRU disparity head, which predicts
    disparity updates, not logits, is not a classifier and is left out."""
    layers = {}
    for name, module in model.named_modules():
        if not re.fullmatch(r"classif(?:ier|\d+)", name.rsplit(".", 1)[-1]):
            continue
        if isinstance(module, (torch.nn.Conv2d, torch.nn.Conv3d)):
            layers[name] = module
            continue
        convs = [(n, m) for n, m in module.named_modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Conv3d))]
        if convs:
            layers[f"{name}.{convs[-1][0]}"] = convs[-1][1]
    return layers


@torch.no_grad()
def scale_logit_layers(model: torch.nn.Module, scale: float) -> list[str]:
    """Multiply the weights of :func:`logit_layers` by ``scale`` and zero their biases (a scale below 1 makes
    the initial distributions wide instead of saturated one-hots). Returns the layers' names."""
    layers = logit_layers(model)
    if not layers:
        raise ValueError(f"{type(model).__name__} has no one-channel classifier convolution to rescale")
    for m in layers.values():
        m.weight.mul_(scale)
        if m.bias is not None:
            m.bias.zero_()
    return list(layers)


def build_optimizer(cfg: TrainingConfig, model: torch.nn.Module) -> torch.optim.Optimizer:
    opt_cls = torch.optim.AdamW if cfg.optimizer == "adamw" else torch.optim.Adam
    trainable = [p for p in model.parameters() if p.requires_grad]  # freeze_backbone: the refinement's only
    refinement = getattr(model, "refinement", None)
    if cfg.refinement_lr is not None and refinement is not None:  # its own group; the schedule scales both
        own = {id(p) for p in refinement.parameters()}
        trainable = [{"params": [p for p in trainable if id(p) not in own]},
                     {"params": [p for p in trainable if id(p) in own], "lr": cfg.refinement_lr}]
        trainable = [g for g in trainable if g["params"]]
    return opt_cls(trainable, lr=cfg.lr, betas=(cfg.adam_beta1, cfg.adam_beta2), eps=cfg.adam_eps,
                   weight_decay=cfg.weight_decay)


def parameter_digest(model: torch.nn.Module, buffers: bool = False) -> str:
    """SHA-256 of every parameter (and with ``buffers`` every buffer): names and bytes.

    Data-parallel ranks hold identical parameters; their BatchNorm running statistics differ after the
    last step (each rank updated them with its own batch), hence ``buffers=False`` by default."""
    h = hashlib.sha256()
    tensors = dict(model.named_parameters())
    if buffers:
        tensors.update(dict(model.named_buffers()))
    for name, t in sorted(tensors.items()):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()
