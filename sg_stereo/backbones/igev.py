"""IGEV-Stereo, as the official ``IGEVStereo`` (``docs/architectures.md`` §5), with an extensible bin range.

Pipeline, with ``N = config.num_bins`` quarter-resolution bins (48 officially), ``h, w = H/4, W/4``:

1. The 0..255 images are normalised to ``2 x / 255 - 1``.
2. ``feature``: a MobileNetV2 trunk (written here, timm ``mobilenetv2_100`` key layout) plus an
   InstanceNorm decoder -> ``[x4 (48 ch, 1/4), x8 (64, 1/8), x16 (192, 1/16), x32 (160, 1/32)]``
   per image (left and right in separate calls); ``stem_2``/``stem_4`` add 48 ch at 1/4, so
   ``features[0]`` has 96 channels.
3. Matching features ``desc(conv(features[0]))`` ``[B, 96, h, w]``; group-wise correlation (8 groups)
   over the shifts ``shift0 .. shift0 + N - 1`` -> ``[B, 8, N, h, w]``; ``corr_stem``,
   ``corr_feature_att`` and the ``cost_agg`` hourglass give the geometry encoding volume (GEV)
   ``[B, 8, N, h, w]``.
4. ``classifier`` -> GEV logits ``[B, 1, N, h, w]``: the distribution head that SG supervises. Its
   expectation is the initial disparity ``init_disp = sum_i p_i (i + shift0)`` (quarter-res units).
5. ``cnet`` (context network, left image only) gives the GRU hidden states and context at 1/4, 1/8,
   1/16; each iteration looks up the combined geometry volume (GEV + all-pairs correlation pyramid)
   around the current disparity and the ConvGRUs update it.
6. Every disparity is upsampled x4 with learned 3x3 convex weights (``spx_gru`` for the iterates,
   the training-only ``spx`` path for the initial disparity).

``d_ext = 0`` is exactly the official network. With ``d_ext > 0`` the GEV covers the extended shifts:
bin ``i`` is the shift ``shift0 + i`` (``shift0 = -d_ext / 4``), the initial disparity is the
expectation in disparity units, and the GRU's GEV lookup reads bin position ``d - shift0`` (the
all-pairs correlation lookup stays at column ``x - d``).

Train mode returns the GEV logits, the upsampled initial disparity and all ``config.train_iters``
upsampled iterates; eval mode (the official ``test_mode=True``) returns the GEV logits and only the
last of ``config.valid_iters`` iterates, and skips the ``spx`` / ``spx_2`` / ``spx_4`` path.

Frozen BatchNorm2d: the official training calls ``model.train(); model.freeze_bn()``, which puts every
``BatchNorm2d`` (MobileNetV2, cnet, FeatureAtt, ``spx_2_gru``) in eval mode while the ``BatchNorm3d``
layers train. With ``config.igev_freeze_bn`` (default ``True``) :meth:`IGEVBackbone.train` does the
same every time the model is switched to train mode.

The official script runs under autocast (fp16); this module runs in the input dtype (float32) and
leaves mixed precision to the training loop.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval
from transformers import initialization as init

from ..configuration_sg import SGConfig
from ..ops import expectation, gwc_volume
from ..modeling_sg import SGStereoModel
from . import BackboneOutput, register_backbone

# --------------------------------------------------------------------------------------------------
# Generic IGEV blocks (§5.2)


class BasicConv(nn.Module):
    """Conv (2D/3D, optionally transposed, no bias) -> BatchNorm (if ``bn``) -> LeakyReLU(0.01) (if ``relu``).

    The BatchNorm module exists even with ``bn=False`` (official: ``cost_agg.conv1_up.bn`` is in the
    state dict but never applied). Keys: ``.conv.weight``, ``.bn.*``.
    """

    def __init__(self, cin: int, cout: int, kernel_size, stride=1, padding=0, deconv: bool = False,
                 is_3d: bool = False, bn: bool = True, relu: bool = True) -> None:
        super().__init__()
        if is_3d:
            conv = nn.ConvTranspose3d if deconv else nn.Conv3d
        else:
            conv = nn.ConvTranspose2d if deconv else nn.Conv2d
        self.use_bn = bn
        self.use_relu = relu
        self.conv = conv(cin, cout, kernel_size, stride=stride, padding=padding, bias=False)
        self.bn = (nn.BatchNorm3d if is_3d else nn.BatchNorm2d)(cout)

    def fold_batchnorm(self) -> bool:
        """Inference: fold the eval-mode BatchNorm into the convolution (``optimize_for_inference``)."""
        if not self.use_bn or self.bn.training or not self.bn.track_running_stats:
            return False
        transposed = isinstance(self.conv, (nn.ConvTranspose2d, nn.ConvTranspose3d))
        self.conv = fuse_conv_bn_eval(self.conv, self.bn, transpose=transposed)
        self.bn, self.use_bn = nn.Identity(), False
        return True

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        if self.use_bn:
            x = self.bn(x)
        if self.use_relu:
            x = F.leaky_relu(x, 0.01)
        return x


class BasicConvIN(nn.Module):
    """2D conv (no bias, optionally transposed) -> InstanceNorm2d (no affine, no stats) -> LeakyReLU(0.01).

    Official ``BasicConv_IN``; the only key is ``.conv.weight``.
    """

    def __init__(self, cin: int, cout: int, kernel_size, stride=1, padding=0, deconv: bool = False) -> None:
        super().__init__()
        conv = nn.ConvTranspose2d if deconv else nn.Conv2d
        self.conv = conv(cin, cout, kernel_size, stride=stride, padding=padding, bias=False)
        self.norm = nn.InstanceNorm2d(cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.leaky_relu(self.norm(self.conv(x)), 0.01)


class Conv2x(nn.Module):
    """Upsample x2 and merge with a skip: ``([B, cin, h, w], [B, cout, 2h, 2w]) -> [B, 2 cout, 2h, 2w]``.

    ``conv1``: ConvTranspose2d k4 s2 p1 ``cin -> cout`` (+ norm + LeakyReLU); if its output does not
    have the skip's size it is resized (nearest) to it; concat ``[up, skip]``; ``conv2``: 3x3
    ``2 cout -> 2 cout`` (+ norm + LeakyReLU). ``instance_norm=True`` is the official ``Conv2x_IN``
    (InstanceNorm, no BN state), ``False`` the official ``Conv2x`` (BatchNorm2d).
    """

    def __init__(self, cin: int, cout: int, instance_norm: bool) -> None:
        super().__init__()
        if instance_norm:
            self.conv1 = BasicConvIN(cin, cout, 4, stride=2, padding=1, deconv=True)
            self.conv2 = BasicConvIN(2 * cout, 2 * cout, 3, stride=1, padding=1)
        else:
            self.conv1 = BasicConv(cin, cout, 4, stride=2, padding=1, deconv=True)
            self.conv2 = BasicConv(2 * cout, 2 * cout, 3, stride=1, padding=1)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = self.conv1(x)
        if x.shape != skip.shape:
            x = F.interpolate(x, size=skip.shape[-2:], mode="nearest")
        return self.conv2(torch.cat((x, skip), dim=1))


class FeatureAtt(nn.Module):
    """Feature-guided excitation of a cost volume: ``cv [B, C, D, h, w] * sigmoid(att(feat))[:, :, None]``.

    ``feat_att`` = [BasicConv 1x1 ``F -> F/2`` (BN2d + LeakyReLU), Conv2d 1x1 ``F/2 -> C`` (bias)] on
    ``feat [B, F, h, w]``; the attention is broadcast over D.
    """

    def __init__(self, cv_channels: int, feat_channels: int) -> None:
        super().__init__()
        self.feat_att = nn.Sequential(
            BasicConv(feat_channels, feat_channels // 2, 1, stride=1, padding=0),
            nn.Conv2d(feat_channels // 2, cv_channels, 1),
        )

    def forward(self, cv: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.feat_att(feat).unsqueeze(2)) * cv


def context_upsample(disp: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Convex x4 upsampling: ``disp [B, 1, h, w]``, ``weights [B, 9, 4h, 4w]`` -> ``[B, 4h, 4w]``.

    The 3x3 neighbourhood of every low-resolution pixel (zero padded, row-major offsets (-1,-1) ..
    (1,1)) is nearest-upsampled x4 and averaged with the (softmaxed) weights.
    """
    b, c, h, w = disp.shape
    neighbours = F.unfold(disp, 3, 1, 1).reshape(b, -1, h, w)  # [B, 9, h, w]
    neighbours = F.interpolate(neighbours, (h * 4, w * 4), mode="nearest").reshape(b, 9, h * 4, w * 4)
    return (neighbours * weights).sum(1)


# --------------------------------------------------------------------------------------------------
# MobileNetV2 trunk with the timm ``mobilenetv2_100`` key layout and the IGEV decoder (§5.3)


def _conv_bn(cin: int, cout: int, kernel: int, stride: int = 1, groups: int = 1) -> tuple[nn.Conv2d, nn.BatchNorm2d]:
    """A bias-free ``kernel x kernel`` convolution (same padding) and its BatchNorm, registered by the caller
    under timm's names (``conv_*`` / ``bn*``)."""
    conv = nn.Conv2d(cin, cout, kernel, stride=stride, padding=kernel // 2, groups=groups, bias=False)
    return conv, nn.BatchNorm2d(cout)


class DepthwiseSeparable(nn.Module):
    """timm ``DepthwiseSeparableConv``: dw 3x3 + BN + ReLU6, pw 1x1 + BN (linear); skip iff s1 and cin == cout.

    ``[B, cin, h, w] -> [B, cout, h / stride, w / stride]``.
    """

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.has_skip = stride == 1 and cin == cout
        self.conv_dw, self.bn1 = _conv_bn(cin, cin, 3, stride, groups=cin)
        self.conv_pw, self.bn2 = _conv_bn(cin, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu6(self.bn1(self.conv_dw(x)))
        y = self.bn2(self.conv_pw(y))
        return y + x if self.has_skip else y


class InvertedResidual(nn.Module):
    """timm ``InvertedResidual`` (MobileNetV2 block): ``[B, cin, h, w] -> [B, cout, h / stride, w / stride]``.

    conv_pw 1x1 ``cin -> e cin`` + bn1 + ReLU6; conv_dw 3x3 depthwise (stride) + bn2 + ReLU6; conv_pwl
    1x1 ``-> cout`` + bn3 (linear); the input is added iff stride 1 and cin == cout.
    """

    def __init__(self, cin: int, cout: int, stride: int, expansion: int = 6) -> None:
        super().__init__()
        mid = cin * expansion
        self.has_skip = stride == 1 and cin == cout
        self.conv_pw, self.bn1 = _conv_bn(cin, mid, 1)
        self.conv_dw, self.bn2 = _conv_bn(mid, mid, 3, stride, groups=mid)
        self.conv_pwl, self.bn3 = _conv_bn(mid, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu6(self.bn1(self.conv_pw(x)))
        y = F.relu6(self.bn2(self.conv_dw(y)))
        y = self.bn3(self.conv_pwl(y))
        return y + x if self.has_skip else y


def mobilenet_stage(cin: int, cout: int, repeats: int, stride: int) -> nn.Sequential:
    """One MobileNetV2 stage: ``repeats`` inverted-residual blocks, the first with ``stride``."""
    return nn.Sequential(*[InvertedResidual(cin if m == 0 else cout, cout, stride if m == 0 else 1) for m in range(repeats)])


class IGEVFeature(nn.Module):
    """The official ``Feature``: ``[B, 3, H, W] -> [x4 [B, 48, H/4, W/4], x8 [B, 64, H/8, W/8],
    x16 [B, 192, H/16, W/16], x32 [B, 160, H/32, W/32]]``.

    Trunk (timm ``mobilenetv2_100`` stem and ``blocks[0:6]``, ReLU6, every conv without bias):
    stem 3x3 s2 ``3 -> 32`` (1/2); ``block0`` depthwise-separable ``32 -> 16`` (1/2); ``block1`` 2 IR
    ``-> 24`` (1/4); ``block2`` 3 IR ``-> 32`` (1/8); ``block3`` 4 IR ``-> 64`` then 3 IR ``-> 96``
    (1/16); ``block4`` 3 IR ``-> 160`` (1/32). Each ``block{k}`` is a Sequential of timm stages, hence
    the keys ``block{k}.{stage}.{block}.*``.

    Decoder (InstanceNorm): ``deconv32_16`` (160 -> 96, concat x16 -> 192), ``deconv16_8``
    (192 -> 32, concat x8 -> 64), ``deconv8_4`` (64 -> 24, concat x4 -> 48), ``conv4`` 3x3 48 -> 48.
    """

    def __init__(self) -> None:
        super().__init__()
        self.conv_stem = nn.Conv2d(3, 32, 3, stride=2, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(32)
        self.act1 = nn.ReLU6(inplace=True)
        self.block0 = nn.Sequential(nn.Sequential(DepthwiseSeparable(32, 16, stride=1)))
        self.block1 = nn.Sequential(mobilenet_stage(16, 24, 2, 2))
        self.block2 = nn.Sequential(mobilenet_stage(24, 32, 3, 2))
        self.block3 = nn.Sequential(mobilenet_stage(32, 64, 4, 2), mobilenet_stage(64, 96, 3, 1))
        self.block4 = nn.Sequential(mobilenet_stage(96, 160, 3, 2))

        self.deconv32_16 = Conv2x(160, 96, instance_norm=True)
        self.deconv16_8 = Conv2x(192, 32, instance_norm=True)
        self.deconv8_4 = Conv2x(64, 24, instance_norm=True)
        self.conv4 = BasicConvIN(48, 48, 3, stride=1, padding=1)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.act1(self.bn1(self.conv_stem(x)))  # [B, 32, H/2, W/2]
        x2 = self.block0(x)  # [B, 16, H/2, W/2]
        x4 = self.block1(x2)  # [B, 24, H/4, W/4]
        x8 = self.block2(x4)  # [B, 32, H/8, W/8]
        x16 = self.block3(x8)  # [B, 96, H/16, W/16]
        x32 = self.block4(x16)  # [B, 160, H/32, W/32]

        x16 = self.deconv32_16(x32, x16)  # [B, 192, H/16, W/16]
        x8 = self.deconv16_8(x16, x8)  # [B, 64, H/8, W/8]
        x4 = self.deconv8_4(x8, x4)  # [B, 48, H/4, W/4]
        x4 = self.conv4(x4)
        return [x4, x8, x16, x32]


# --------------------------------------------------------------------------------------------------
# Cost aggregation hourglass (§5.4)


class IGEVHourglass(nn.Module):
    """``cost_agg``: ``[B, C, N, h, w]`` (C = 8) and the left feature list -> GEV ``[B, 8, N, h, w]``.

    Down: conv1 (2C, N/2, 1/8) -> conv2 (4C, N/4, 1/16) -> conv3 (6C, N/8, 1/32), each followed by a
    FeatureAtt with the matching left feature. Up: ConvTranspose3d k4 s2 p1, concat with the skip,
    ``agg_*`` (1x1x1 then two 3x3x3), FeatureAtt; ``conv1_up`` has neither BN nor activation. All
    3D BasicConvs use BatchNorm3d + LeakyReLU(0.01).
    """

    def __init__(self, c: int) -> None:
        super().__init__()

        def conv3d(cin: int, cout: int, k: int = 3, s: int = 1, p: int = 1) -> BasicConv:
            return BasicConv(cin, cout, k, stride=s, padding=p, is_3d=True)

        def up3d(cin: int, cout: int, bn_relu: bool = True) -> BasicConv:
            return BasicConv(cin, cout, 4, stride=2, padding=1, deconv=True, is_3d=True, bn=bn_relu, relu=bn_relu)

        self.conv1 = nn.Sequential(conv3d(c, 2 * c, s=2), conv3d(2 * c, 2 * c))
        self.conv2 = nn.Sequential(conv3d(2 * c, 4 * c, s=2), conv3d(4 * c, 4 * c))
        self.conv3 = nn.Sequential(conv3d(4 * c, 6 * c, s=2), conv3d(6 * c, 6 * c))
        self.conv3_up = up3d(6 * c, 4 * c)
        self.conv2_up = up3d(4 * c, 2 * c)
        self.conv1_up = up3d(2 * c, 8, bn_relu=False)
        self.agg_0 = nn.Sequential(conv3d(8 * c, 4 * c, k=1, p=0), conv3d(4 * c, 4 * c), conv3d(4 * c, 4 * c))
        self.agg_1 = nn.Sequential(conv3d(4 * c, 2 * c, k=1, p=0), conv3d(2 * c, 2 * c), conv3d(2 * c, 2 * c))
        self.feature_att_8 = FeatureAtt(2 * c, 64)
        self.feature_att_16 = FeatureAtt(4 * c, 192)
        self.feature_att_32 = FeatureAtt(6 * c, 160)
        self.feature_att_up_16 = FeatureAtt(4 * c, 192)
        self.feature_att_up_8 = FeatureAtt(2 * c, 64)

    def forward(self, x: torch.Tensor, features: list[torch.Tensor]) -> torch.Tensor:
        conv1 = self.feature_att_8(self.conv1(x), features[1])  # [B, 2C, N/2, h/2, w/2]
        conv2 = self.feature_att_16(self.conv2(conv1), features[2])  # [B, 4C, N/4, h/4, w/4]
        conv3 = self.feature_att_32(self.conv3(conv2), features[3])  # [B, 6C, N/8, h/8, w/8]

        conv2 = self.agg_0(torch.cat((self.conv3_up(conv3), conv2), dim=1))
        conv2 = self.feature_att_up_16(conv2, features[2])  # [B, 4C, N/4, h/4, w/4]
        conv1 = self.agg_1(torch.cat((self.conv2_up(conv2), conv1), dim=1))
        conv1 = self.feature_att_up_8(conv1, features[1])  # [B, 2C, N/2, h/2, w/2]
        return self.conv1_up(conv1)  # [B, 8, N, h, w]


# --------------------------------------------------------------------------------------------------
# Context network (§5.6)


def _unalias_norm3(module: nn.Module, state_dict: dict, prefix: str, local_metadata: dict) -> None:
    """State-dict post-hook of :class:`ResidualBlock`: replace the ``norm3.*`` entries (which alias
    ``downsample.1.*``) by copies, unless the state dict holds the variables themselves (``keep_vars``)."""
    if isinstance(state_dict.get(prefix + "norm3.weight"), nn.Parameter):
        return
    for key in [k for k in state_dict if k.startswith(prefix + "norm3.")]:
        state_dict[key] = state_dict[key].clone()


class ResidualBlock(nn.Module):
    """``[B, cin, h, w] -> [B, cout, h / stride, w / stride]``: ReLU(shortcut(x) + y) with
    y = ReLU(norm2(conv2(ReLU(norm1(conv1(x)))))) (3x3 convs with bias, BatchNorm2d).

    When ``stride != 1`` or ``cin != cout`` the shortcut is ``downsample`` = [Conv2d 1x1 (bias), norm3]
    where ``norm3`` is **one** BatchNorm module registered under both names (official quirk): the state
    dict lists ``norm3.*`` and ``downsample.1.*``, the parameters count once. Loading a state dict
    writes ``norm3.*`` first and then ``downsample.1.*`` into that one module, as the official code.

    In ``state_dict()`` the ``norm3.*`` entries are copies (not views) of the shared tensors, so that
    the state dict holds no aliased storage and can be written with safetensors (``save_pretrained``);
    ``downsample.1.*`` are the usual views. With ``keep_vars=True`` nothing is copied.
    """

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, padding=1, stride=stride)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1)
        self.norm1 = nn.BatchNorm2d(cout)
        self.norm2 = nn.BatchNorm2d(cout)
        if stride == 1 and cin == cout:
            self.downsample = None
        else:
            self.norm3 = nn.BatchNorm2d(cout)
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride), self.norm3)
            self.register_state_dict_post_hook(_unalias_norm3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        y = F.relu(self.norm2(self.conv2(y)))
        if self.downsample is not None:
            x = self.downsample(x)
        return F.relu(x + y)


class MultiBasicEncoder(nn.Module):
    """``cnet``: left image ``[B, 3, H, W]`` -> ``[(hidden04, context04), (hidden08, context08),
    (hidden16, context16)]``, each ``[B, 128, H/s, W/s]`` for s = 4, 8, 16.

    Stem Conv2d 7x7 s1 (bias) + BN + ReLU; ``layer1`` 64 (s1), ``layer2`` 96 (s2), ``layer3`` 128 (s2)
    -> 1/4; ``layer4`` 128 (s2) -> 1/8; ``layer5`` 128 (s2) -> 1/16; each layer is two ResidualBlocks.
    Heads: ``outputs04[j]``/``outputs08[j]`` = [ResidualBlock, Conv2d 3x3], ``outputs16[j]`` = Conv2d
    3x3, for j = 0 (hidden) and 1 (context).
    """

    def __init__(self, dim: int = 128) -> None:
        super().__init__()
        self.norm1 = nn.BatchNorm2d(64)
        self.conv1 = nn.Conv2d(3, 64, 7, stride=1, padding=3)
        self.layer1 = nn.Sequential(ResidualBlock(64, 64, 1), ResidualBlock(64, 64, 1))
        self.layer2 = nn.Sequential(ResidualBlock(64, 96, 2), ResidualBlock(96, 96, 1))
        self.layer3 = nn.Sequential(ResidualBlock(96, 128, 2), ResidualBlock(128, 128, 1))
        self.layer4 = nn.Sequential(ResidualBlock(128, 128, 2), ResidualBlock(128, 128, 1))
        self.layer5 = nn.Sequential(ResidualBlock(128, 128, 2), ResidualBlock(128, 128, 1))
        self.outputs04 = nn.ModuleList(
            [nn.Sequential(ResidualBlock(128, 128, 1), nn.Conv2d(128, dim, 3, padding=1)) for _ in range(2)]
        )
        self.outputs08 = nn.ModuleList(
            [nn.Sequential(ResidualBlock(128, 128, 1), nn.Conv2d(128, dim, 3, padding=1)) for _ in range(2)]
        )
        self.outputs16 = nn.ModuleList([nn.Conv2d(128, dim, 3, padding=1) for _ in range(2)])

    def forward(self, x: torch.Tensor) -> list[list[torch.Tensor]]:
        x = F.relu(self.norm1(self.conv1(x)))  # [B, 64, H, W]
        x = self.layer3(self.layer2(self.layer1(x)))  # [B, 128, H/4, W/4]
        y = self.layer4(x)  # [B, 128, H/8, W/8]
        z = self.layer5(y)  # [B, 128, H/16, W/16]
        return [[f(x) for f in self.outputs04], [f(y) for f in self.outputs08], [f(z) for f in self.outputs16]]


# --------------------------------------------------------------------------------------------------
# Update block (§5.8)


class BasicMotionEncoder(nn.Module):
    """``(disp [B, 1, h, w], geo [B, 162, h, w]) -> [B, 128, h, w]`` (127 learned channels + disp)."""

    def __init__(self, geo_channels: int = 162) -> None:
        super().__init__()
        self.convc1 = nn.Conv2d(geo_channels, 64, 1, padding=0)
        self.convc2 = nn.Conv2d(64, 64, 3, padding=1)
        self.convd1 = nn.Conv2d(1, 64, 7, padding=3)
        self.convd2 = nn.Conv2d(64, 64, 3, padding=1)
        self.conv = nn.Conv2d(128, 127, 3, padding=1)

    def forward(self, disp: torch.Tensor, geo: torch.Tensor) -> torch.Tensor:
        cor = F.relu(self.convc2(F.relu(self.convc1(geo))))
        dsp = F.relu(self.convd2(F.relu(self.convd1(disp))))
        out = F.relu(self.conv(torch.cat([cor, dsp], dim=1)))
        return torch.cat([out, disp], dim=1)


class ConvGRU(nn.Module):
    """``h [B, 128, h, w]``, context ``cz, cr, cq`` and inputs ``x_list`` -> new ``h``.

    z = sigmoid(convz([h, x]) + cz), r = sigmoid(convr([h, x]) + cr), q = tanh(convq([r h, x]) + cq),
    h <- (1 - z) h + z q.
    """

    def __init__(self, hidden: int, inputs: int) -> None:
        super().__init__()
        self.convz = nn.Conv2d(hidden + inputs, hidden, 3, padding=1)
        self.convr = nn.Conv2d(hidden + inputs, hidden, 3, padding=1)
        self.convq = nn.Conv2d(hidden + inputs, hidden, 3, padding=1)

    def forward(self, h, cz, cr, cq, *x_list: torch.Tensor) -> torch.Tensor:
        x = torch.cat(x_list, dim=1)
        hx = torch.cat([h, x], dim=1)
        z = torch.sigmoid(self.convz(hx) + cz)
        r = torch.sigmoid(self.convr(hx) + cr)
        q = torch.tanh(self.convq(torch.cat([r * h, x], dim=1)) + cq)
        return (1 - z) * h + z * q


class DispHead(nn.Module):
    """``[B, 128, h, w] -> [B, 1, h, w]``: Conv 3x3 128 -> 256, ReLU, Conv 3x3 256 -> 1."""

    def __init__(self, cin: int = 128, hidden: int = 256) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, hidden, 3, padding=1)
        self.conv2 = nn.Conv2d(hidden, 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(F.relu(self.conv1(x)))


def pool2x(x: torch.Tensor) -> torch.Tensor:
    """``avg_pool2d(k3, s2, p1)``: ``[B, C, h, w] -> [B, C, ceil(h/2), ceil(w/2)]``."""
    return F.avg_pool2d(x, 3, stride=2, padding=1)


def interp(x: torch.Tensor, dest: torch.Tensor) -> torch.Tensor:
    """Bilinear resize of ``x`` to ``dest``'s H, W with ``align_corners=True``."""
    return F.interpolate(x, dest.shape[2:], mode="bilinear", align_corners=True)


class BasicMultiUpdateBlock(nn.Module):
    """``update_block``: one step of the three-level ConvGRU (1/16 -> 1/8 -> 1/4).

    ``forward(net, inp, geo, disp)`` with hidden states ``net = [1/4, 1/8, 1/16]`` (each
    ``[B, 128, ...]``), context ``inp[k] = (cz, cr, cq)``, geometry features ``geo [B, 162, h, w]`` and
    ``disp [B, 1, h, w]``; returns the new ``net``, ``mask_feat_4 [B, 32, h, w]`` and
    ``delta_disp [B, 1, h, w]``.
    """

    def __init__(self, hidden: int = 128, geo_channels: int = 162) -> None:
        super().__init__()
        self.encoder = BasicMotionEncoder(geo_channels)
        self.gru04 = ConvGRU(hidden, 128 + hidden)
        self.gru08 = ConvGRU(hidden, 2 * hidden)
        self.gru16 = ConvGRU(hidden, hidden)
        self.disp_head = DispHead(hidden, 256)
        self.mask_feat_4 = nn.Sequential(nn.Conv2d(hidden, 32, 3, padding=1), nn.ReLU(inplace=True))

    def forward(self, net: list[torch.Tensor], inp: list[list[torch.Tensor]], geo: torch.Tensor,
                disp: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        net = list(net)
        net[2] = self.gru16(net[2], *inp[2], pool2x(net[1]))
        net[1] = self.gru08(net[1], *inp[1], pool2x(net[0]), interp(net[2], net[1]))
        motion = self.encoder(disp, geo)
        net[0] = self.gru04(net[0], *inp[0], motion, interp(net[1], net[0]))
        return net, self.mask_feat_4(net[0]), self.disp_head(net[0])


# --------------------------------------------------------------------------------------------------
# Combined geometry encoding volume (§5.7)


def linear_lookup(volume: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    """1-D linear sampling along the last axis, zero outside ``[0, L-1]`` (official ``bilinear_sampler``).

    Args:
        volume: ``[M, C, 1, L]``.
        positions: ``[M, 1, K, 1]`` sample positions (in index units).

    Returns:
        ``[M, C, 1, K]``: grid_sample, bilinear, ``align_corners=True``, zero padding.
    """
    length = volume.shape[-1]
    xgrid = 2 * positions / (length - 1) - 1
    grid = torch.cat([xgrid, torch.zeros_like(xgrid)], dim=-1)
    return F.grid_sample(volume, grid, align_corners=True)


class CombinedGeoEncodingVolume:
    """GEV pyramid + all-pairs correlation pyramid, built once per forward, looked up per iteration.

    Args:
        match_left, match_right: ``[B, 96, h, w]`` matching features.
        gev: ``[B, 8, N, h, w]`` geometry encoding volume; bin ``i`` is the shift ``shift0 + i``.
        shift0: the shift of GEV bin 0 (``-d_ext / 4``; 0 officially).
        radius: lookup radius (4: 9 taps); ``num_levels``: pyramid levels (2).

    Calling it with ``disp [B, 1, h, w]`` (quarter-res units) returns ``[B, 162, h, w]``: for each level
    l, the GEV sampled at bin positions ``(disp - shift0) / 2^l + delta`` (8 channels x 9 taps,
    channel-major) and the unnormalised correlation sampled at ``(x - disp) / 2^l + delta`` (9 taps).
    Pyramids, positions and samples are float32 for a half-precision network (float64 stays float64).
    """

    def __init__(self, match_left: torch.Tensor, match_right: torch.Tensor, gev: torch.Tensor, shift0: int = 0,
                 radius: int = 4, num_levels: int = 2) -> None:
        self.radius = radius
        self.num_levels = num_levels
        self.shift0 = shift0
        b, c, d, h, w = gev.shape
        # The lookups run in float32 at least: in bfloat16 the sample grid (normalised to [-1, 1], 8-bit
        # mantissa) lands up to ~1 px off at w = 312, and the integer positions past 256 are inexact.
        self.dtype = torch.promote_types(gev.dtype, torch.float32)
        match_left, match_right, gev = match_left.to(self.dtype), match_right.to(self.dtype), gev.to(self.dtype)
        corr = torch.einsum("bchx,bchy->bhxy", match_left, match_right)  # [B, h, w, w]
        corr = corr.reshape(b * h * w, 1, 1, w)
        gev = gev.permute(0, 3, 4, 1, 2).reshape(b * h * w, c, 1, d)
        self.gev_pyramid = [gev]
        self.corr_pyramid = [corr]
        for _ in range(num_levels - 1):
            gev = F.avg_pool2d(gev, [1, 2], stride=[1, 2])
            corr = F.avg_pool2d(corr, [1, 2], stride=[1, 2])
            self.gev_pyramid.append(gev)
            self.corr_pyramid.append(corr)

    def __call__(self, disp: torch.Tensor) -> torch.Tensor:
        b, _, h, w = disp.shape
        r = self.radius
        disp = disp.to(self.dtype)
        delta = torch.linspace(-r, r, 2 * r + 1, device=disp.device, dtype=disp.dtype).view(1, 1, 2 * r + 1, 1)
        d = disp.reshape(b * h * w, 1, 1, 1)
        x = torch.arange(w, device=disp.device, dtype=disp.dtype).reshape(1, 1, w, 1).repeat(b, h, 1, 1)
        x = x.reshape(b * h * w, 1, 1, 1)
        out = []
        for level in range(self.num_levels):
            scale = 2**level
            geo = linear_lookup(self.gev_pyramid[level], delta + (d - self.shift0) / scale)
            corr = linear_lookup(self.corr_pyramid[level], x / scale - d / scale + delta)
            out.append(geo.view(b, h, w, -1))
            out.append(corr.view(b, h, w, -1))
        return torch.cat(out, dim=-1).permute(0, 3, 1, 2).contiguous()


# --------------------------------------------------------------------------------------------------
# The backbone (§5.1, §5.5, §5.8)


class IGEVBackbone(nn.Module):
    """IGEV-Stereo. ``forward(left, right)`` with **0..255** images ``[B, 3, H, W]`` (H, W multiples of 32).

    Returns a :class:`BackboneOutput` with ``logits = (GEV logits [B, N, H/4, W/4],)`` and as
    ``refinements`` the GRU iterates ``[B, H, W]`` (``config.train_iters`` of them in train mode, with
    their sequence-loss weights; only the final one after ``config.valid_iters`` iterations in eval
    mode). In train mode ``own_disparities`` holds the convex-upsampled initial disparity ``[B, H, W]``,
    which stands for the GEV head (the official code supervises it, not the trilinear soft-argmax).

    Submodules carry the official names, in the official registration order.
    """

    num_groups = 8
    hidden_dim = 128
    corr_radius = 4
    corr_levels = 2

    def __init__(self, config: SGConfig) -> None:
        super().__init__()
        self.config = config
        self.num_bins = config.num_bins
        self.shift0 = config.shift0
        hd = self.hidden_dim
        geo_channels = self.corr_levels * (2 * self.corr_radius + 1) * (self.num_groups + 1)  # 162

        self.cnet = MultiBasicEncoder(hd)
        self.update_block = BasicMultiUpdateBlock(hd, geo_channels)
        self.context_zqr_convs = nn.ModuleList([nn.Conv2d(hd, 3 * hd, 3, padding=1) for _ in range(3)])
        self.feature = IGEVFeature()
        self.stem_2 = nn.Sequential(
            BasicConvIN(3, 32, 3, stride=2, padding=1), nn.Conv2d(32, 32, 3, 1, 1, bias=False),
            nn.InstanceNorm2d(32), nn.ReLU(),
        )
        self.stem_4 = nn.Sequential(
            BasicConvIN(32, 48, 3, stride=2, padding=1), nn.Conv2d(48, 48, 3, 1, 1, bias=False),
            nn.InstanceNorm2d(48), nn.ReLU(),
        )
        self.spx = nn.Sequential(nn.ConvTranspose2d(64, 9, 4, stride=2, padding=1))
        self.spx_2 = Conv2x(24, 32, instance_norm=True)
        self.spx_4 = nn.Sequential(
            BasicConvIN(96, 24, 3, stride=1, padding=1), nn.Conv2d(24, 24, 3, 1, 1, bias=False),
            nn.InstanceNorm2d(24), nn.ReLU(),
        )
        self.spx_2_gru = Conv2x(32, 32, instance_norm=False)
        self.spx_gru = nn.Sequential(nn.ConvTranspose2d(64, 9, 4, stride=2, padding=1))
        self.conv = BasicConvIN(96, 96, 3, stride=1, padding=1)
        self.desc = nn.Conv2d(96, 96, 1, padding=0, stride=1)
        self.corr_stem = BasicConv(8, 8, 3, stride=1, padding=1, is_3d=True)
        self.corr_feature_att = FeatureAtt(8, 96)
        self.cost_agg = IGEVHourglass(8)
        self.classifier = nn.Conv3d(8, 1, 3, 1, 1, bias=False)

    # ------------------------------------------------------------------------------ init / modes
    def init_weights(self, module: nn.Module) -> None:
        """Official init: only the context encoder is re-initialised (Kaiming-normal fan-out/relu convs,
        BatchNorm weight 1 / bias 0); every other module keeps PyTorch's default initialisation."""
        if not any(module is m for m in self.cnet.modules()):
            return
        if isinstance(module, nn.Conv2d):
            init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(module, nn.BatchNorm2d):
            init.ones_(module.weight)
            init.zeros_(module.bias)

    def train(self, mode: bool = True) -> "IGEVBackbone":
        """Set train/eval mode; with ``config.igev_freeze_bn`` every ``BatchNorm2d`` stays in eval mode in
        training (running statistics used and not updated), as the official ``freeze_bn()``, while the
        ``BatchNorm3d`` layers train."""
        super().train(mode)
        if mode and self.config.igev_freeze_bn:
            for m in self.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.eval()
        return self

    # ------------------------------------------------------------------------------------ helpers
    def upsample_disp(self, disp: torch.Tensor, mask_feat_4: torch.Tensor, stem_2x: torch.Tensor) -> torch.Tensor:
        """GRU iterate ``[B, 1, h, w]`` (quarter-res units) -> ``[B, H, W]`` pixels via ``spx_2_gru``/``spx_gru``."""
        weights = F.softmax(self.spx_gru(self.spx_2_gru(mask_feat_4, stem_2x)).to(disp.dtype), 1)  # [B, 9, H, W]
        return context_upsample(disp * 4.0, weights)

    # ------------------------------------------------------------------------------------ forward
    def forward(self, left: torch.Tensor, right: torch.Tensor) -> BackboneOutput:
        test_mode = not self.training
        iters = self.config.valid_iters if test_mode else self.config.train_iters
        image1 = (2 * (left / 255.0) - 1.0).contiguous()
        image2 = (2 * (right / 255.0) - 1.0).contiguous()

        features_left = self.feature(image1)  # [x4, x8, x16, x32]
        features_right = self.feature(image2)
        stem_2x = self.stem_2(image1)  # [B, 32, H/2, W/2]
        stem_4x = self.stem_4(stem_2x)  # [B, 48, H/4, W/4]
        stem_2y = self.stem_2(image2)
        stem_4y = self.stem_4(stem_2y)
        features_left[0] = torch.cat((features_left[0], stem_4x), 1)  # [B, 96, H/4, W/4]
        features_right[0] = torch.cat((features_right[0], stem_4y), 1)

        match_left = self.desc(self.conv(features_left[0]))  # [B, 96, h, w]
        match_right = self.desc(self.conv(features_right[0]))
        volume = gwc_volume(match_left, match_right, self.num_bins, self.num_groups, self.shift0)  # [B, 8, N, h, w]
        volume = self.corr_stem(volume)
        volume = self.corr_feature_att(volume, features_left[0])
        gev = self.cost_agg(volume, features_left)  # [B, 8, N, h, w]

        logits = self.classifier(gev).squeeze(1)  # [B, N, h, w]
        # The disparity state (soft-argmax, GRU sum, upsampling) is float32 at least: in bfloat16 a
        # quarter-res disparity past 32 moves in steps of 0.25 (1 px), so small GRU updates would be lost.
        state_dtype = torch.promote_types(logits.dtype, torch.float32)
        # the soft-argmax at 1/4 in quarter-resolution units: bin i is the shift shift0 + i
        shifts = torch.arange(self.num_bins, device=logits.device, dtype=state_dtype) + self.shift0
        init_disp = expectation(F.softmax(logits.to(state_dtype), dim=1), shifts).unsqueeze(1)  # [B, 1, h, w]

        if not test_mode:
            xspx = self.spx_2(self.spx_4(features_left[0]), stem_2x)  # [B, 64, H/2, W/2]
            spx_pred = F.softmax(self.spx(xspx), 1)  # [B, 9, H, W]

        cnet_list = self.cnet(image1)
        net_list = [torch.tanh(x[0]) for x in cnet_list]
        inp_list = [torch.relu(x[1]) for x in cnet_list]
        inp_list = [list(conv(i).split(conv.out_channels // 3, dim=1)) for i, conv in zip(inp_list, self.context_zqr_convs)]

        geo_fn = CombinedGeoEncodingVolume(match_left, match_right, gev, self.shift0,
                                           radius=self.corr_radius, num_levels=self.corr_levels)
        disp = init_disp
        iterates = []
        for itr in range(iters):
            disp = disp.detach()
            geo_feat = geo_fn(disp).to(logits.dtype)  # [B, 162, h, w]
            net_list, mask_feat_4, delta_disp = self.update_block(net_list, inp_list, geo_feat, disp.to(logits.dtype))
            disp = disp + delta_disp.to(state_dtype)
            if test_mode and itr < iters - 1:
                continue
            iterates.append(self.upsample_disp(disp, mask_feat_4, stem_2x))  # [B, H, W]

        weights = tuple(sequence_weights(len(iterates), self.config.igev_gamma))
        if test_mode:
            return BackboneOutput(logits=(logits,), refinements=tuple(iterates), refinement_weights=weights)
        init_disp_up = context_upsample(init_disp * 4.0, spx_pred.to(state_dtype))  # [B, H, W]
        return BackboneOutput(logits=(logits,), own_disparities=(init_disp_up,), refinements=tuple(iterates),
                              refinement_weights=weights)


def sequence_weights(n: int, gamma: float) -> list[float]:
    """IGEV's sequence-loss weights ``(gamma ** (15 / (n - 1))) ** (n - 1 - i)``; ``[1.0]`` for ``n = 1``."""
    if n < 1:
        raise ValueError(f"need at least one iterate, got {n}")
    if n == 1:
        return [1.0]
    adjusted = gamma ** (15.0 / (n - 1))
    return [adjusted ** (n - 1 - i) for i in range(n)]


@register_backbone
class IGEVModel(SGStereoModel):
    """IGEV-Stereo with Sampling-Gaussian supervision of its geometry encoding volume.

    The GEV's distribution is the supervised head (loss weight 1.0; its reported disparity is the
    convex-upsampled initial disparity, as the official code); the GRU iterates are refinements with
    IGEV's gamma-decayed L1 sequence loss. Inputs are **0..255** images, H and W multiples of 32.
    """

    backbone_name = "igev"
    network_class = IGEVBackbone
