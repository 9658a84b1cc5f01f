"""2D appearance encoder: a PSPNet-style ResNet with per-pixel output features.

The encoder follows the PSPNet recipe that FFB6D and the SO(3)-Pose paper use for ``F_rgb``:

1. a torchvision ResNet-18/34 trunk (ImageNet weights optional, off by default) whose feature
   map has output stride 8: with all four stages, layers 3 and 4 are dilated instead of strided
   (as PSPNet); with ``n_stages=2`` the trunk stops after layer 2, which is natively stride 8
   (the small CPU model, see ``so3pose.models``);
2. pyramid pooling over bins (1, 2, 3, 6): each bin size average-pools the map, projects it with
   a 1x1 convolution, and is upsampled back and concatenated to the map; a 3x3 convolution fuses
   the result;
3. three bilinear x2 upsampling blocks (3x3 conv + BN + ReLU) back to stride 1, a final resize
   to the exact input size (for sizes that are not multiples of 8), and a 1x1 projection to ``Cr``
   channels.

Images are given in [0, 1] and normalised inside with the ImageNet mean and standard deviation.
"""

from collections.abc import Sequence

import torch
import torch.nn.functional as F
import torchvision
from torch import Tensor, nn

from so3pose.errors import So3poseError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
RESNET_ARCHS = ("resnet18", "resnet34")
_STAGE_CHANNELS = (64, 128, 256, 512)  # output channels of layer1..layer4 of ResNet-18/34


def _conv_bn_relu(c_in: int, c_out: int, kernel: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, padding=kernel // 2, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


def _dilate_layer(layer: nn.Sequential, dilation: int) -> None:
    """Turn a strided ResNet stage into a dilated one of stride 1 (in place).

    The first block keeps dilation ``dilation // 2`` for its first conv (it sees the
    previous stage's resolution), as torchvision does for Bottleneck stages.
    """
    for i, block in enumerate(layer):
        for name in ("conv1", "conv2"):
            conv = getattr(block, name)
            d = dilation // 2 if (i == 0 and name == "conv1") else dilation
            conv.stride = (1, 1)
            conv.dilation = (d, d)
            conv.padding = (d, d)
        downsample = getattr(block, "downsample", None)
        if downsample is not None:
            downsample[0].stride = (1, 1)


class PyramidPooling(nn.Module):
    """PSPNet pyramid pooling: context pooled over several bin sizes, fused with the input.

    Args:
        c_in: channels of the input map.
        c_out: channels of the fused output map.
        bins: output sizes of the adaptive average pools.
    """

    def __init__(self, c_in: int, c_out: int, bins: Sequence[int] = (1, 2, 3, 6)) -> None:
        super().__init__()
        c_branch = max(c_in // len(bins), 8)
        self.bins = tuple(bins)
        # No batch norm on the pooled maps: a 1x1 bin with batch size 1 has a single value per
        # channel, which BatchNorm cannot normalise in training mode.
        self.branches = nn.ModuleList(
            nn.Sequential(
                nn.AdaptiveAvgPool2d(b), nn.Conv2d(c_in, c_branch, 1), nn.ReLU(inplace=True)
            )
            for b in bins
        )
        self.fuse = _conv_bn_relu(c_in + c_branch * len(bins), c_out, 3)

    def forward(self, x: Tensor) -> Tensor:
        """(B, c_in, h, w) -> (B, c_out, h, w)."""
        size = x.shape[-2:]
        pooled = [
            F.interpolate(branch(x), size=size, mode="bilinear", align_corners=False)
            for branch in self.branches
        ]
        return self.fuse(torch.cat([x, *pooled], dim=1))


class RGBEncoder(nn.Module):
    """PSPNet-style ResNet encoder producing ``Cr`` features for every pixel.

    Args:
        arch: ``"resnet18"`` or ``"resnet34"`` (torchvision definitions).
        out_channels: ``Cr``, channels per pixel of the output.
        pretrained: load torchvision's ImageNet weights for the trunk. This downloads them on
            first use (network access needed); never the default.
        n_stages: number of ResNet stages kept (2, 3 or 4); stages 3 and 4 are dilated so that
            the trunk output stride is always 8.
        psp_channels: channels after pyramid pooling (default: the trunk's output channels).
        up_channels: channels of the three x2 upsampling blocks (stride 8 -> 4 -> 2 -> 1).
    """

    def __init__(
        self,
        arch: str = "resnet18",
        out_channels: int = 64,
        pretrained: bool = False,
        n_stages: int = 4,
        psp_channels: int | None = None,
        up_channels: Sequence[int] = (256, 64, 64),
    ) -> None:
        super().__init__()
        if arch not in RESNET_ARCHS:
            raise So3poseError(f"RGBEncoder: arch must be one of {RESNET_ARCHS}, got {arch!r}")
        if n_stages not in (2, 3, 4):
            raise So3poseError(f"RGBEncoder: n_stages must be 2, 3 or 4, got {n_stages}")
        if len(up_channels) != 3:
            raise So3poseError(f"RGBEncoder: up_channels needs 3 entries, got {up_channels}")
        weights = "IMAGENET1K_V1" if pretrained else None
        resnet = getattr(torchvision.models, arch)(weights=weights)
        layers = [resnet.layer1, resnet.layer2, resnet.layer3, resnet.layer4][:n_stages]
        for i, layer in enumerate(layers[2:]):
            _dilate_layer(layer, dilation=2 ** (i + 1))
        self.trunk = nn.Sequential(
            resnet.conv1, resnet.bn1, resnet.relu, resnet.maxpool, *layers
        )  # output stride 8
        c_trunk = _STAGE_CHANNELS[n_stages - 1]
        c_psp = psp_channels or c_trunk
        self.psp = PyramidPooling(c_trunk, c_psp)
        ups, c = [], c_psp
        for c_up in up_channels:
            ups.append(_conv_bn_relu(c, c_up, 3))
            c = c_up
        self.up = nn.ModuleList(ups)
        self.head = nn.Conv2d(c, out_channels, 1)
        self.out_channels = out_channels
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def _last_block_input(self, rgb: Tensor) -> Tensor:
        """Everything before the last upsampling block's conv: (B, c, 2h, 2w) upsampled map."""
        if rgb.dim() != 4 or rgb.shape[1] != 3:
            raise So3poseError(f"RGBEncoder: rgb must be (B, 3, H, W), got {tuple(rgb.shape)}")
        mean, std = self.get_buffer("mean"), self.get_buffer("std")
        x = (rgb - mean.to(rgb.dtype)) / std.to(rgb.dtype)
        # channels-last runs the convolutions 1.3-1.4x faster on CPU (benchmarks/run.py pair)
        x = self.psp(self.trunk(x.contiguous(memory_format=torch.channels_last)))
        for block in self.up[:-1]:
            x = block(F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False))
        return F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)

    def forward(self, rgb: Tensor) -> Tensor:
        """Encode images.

        Args:
            rgb: (B, 3, H, W) float images in [0, 1] (RGB order).

        Returns:
            (B, Cr, H, W) per-pixel features at the full input resolution.
        """
        x = self.up[-1](self._last_block_input(rgb))
        if x.shape[-2:] != rgb.shape[-2:]:
            x = F.interpolate(x, size=rgb.shape[-2:], mode="bilinear", align_corners=False)
        return self.head(x).contiguous()

    def features_at(self, rgb: Tensor, pix_idx: Tensor, check: bool = True) -> Tensor:
        """``gather_pixels(self(rgb), pix_idx)``, computing the full-resolution layers only there.

        The last upsampling block (3x3 conv, batch norm, ReLU) and the 1x1 head are evaluated at
        the N requested pixels from their 3x3 input patches instead of at all H*W pixels: the
        same values (eval mode); the ``small`` encoder runs 1.4x faster (benchmarks/run.py pair). In
        training mode (batch statistics over all pixels) and for image sizes that are not a
        multiple of 8 it falls back to the full map.

        Args:
            rgb: (B, 3, H, W) float images in [0, 1].
            pix_idx: (B, N) int64 flat pixel indices ``v * W + u``.
            check: validate ``pix_idx`` (off when tracing for export).

        Returns:
            (B, Cr, N) features of the requested pixels.
        """
        H, W = rgb.shape[-2:]
        last = self.up[-1]
        assert isinstance(last, nn.Sequential)
        conv, bn = last[0], last[1]
        if self.training or H % 8 or W % 8 or not isinstance(bn, nn.BatchNorm2d):
            return gather_pixels(self(rgb), pix_idx)
        x = self._last_block_input(rgb)  # (B, c, H, W)
        B, c = x.shape[:2]
        if check:
            _check_pix_idx(pix_idx, B, H, W)
        padded = F.pad(x, (1, 1, 1, 1)).flatten(2)  # zero padding, as the conv: (B, c, (H+2)(W+2))
        v, u = pix_idx // W, pix_idx % W
        taps = [(v + dv) * (W + 2) + (u + du) for dv in range(3) for du in range(3)]
        idx = torch.stack(taps, dim=-1).flatten(1)  # (B, N*9), (kh, kw) order of the weight
        patches = padded.gather(2, idx.unsqueeze(1).expand(B, c, idx.shape[1]))
        patches = patches.view(B, c, -1, 9).permute(0, 2, 1, 3).flatten(2)  # (B, N, c*9)
        assert isinstance(conv, nn.Conv2d)
        y = patches @ conv.weight.flatten(1).t()  # (B, N, c_up)
        assert bn.running_mean is not None and bn.running_var is not None
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        y = torch.relu(y * scale + (bn.bias - bn.running_mean * scale))
        head_w = self.head.weight.flatten(1)  # (Cr, c_up)
        out = y @ head_w.t()
        if self.head.bias is not None:
            out = out + self.head.bias
        return out.transpose(1, 2).contiguous()


def gather_pixels(feat: Tensor, pix_idx: Tensor) -> Tensor:
    """Pick the feature vector of each point's pixel.

    Args:
        feat: (B, C, H, W) per-pixel features.
        pix_idx: (B, N) int64 flat pixel indices ``v * W + u`` into H*W.

    Returns:
        (B, C, N) features of the points' pixels.
    """
    B, C, H, W = feat.shape
    _check_pix_idx(pix_idx, B, H, W)
    idx = pix_idx.long().unsqueeze(1).expand(B, C, pix_idx.shape[1])
    return feat.flatten(2).gather(2, idx)


def _check_pix_idx(pix_idx: Tensor, B: int, H: int, W: int) -> None:
    if pix_idx.dim() != 2 or pix_idx.shape[0] != B:
        raise So3poseError(f"pix_idx must be (B={B}, N), got {tuple(pix_idx.shape)}")
    if pix_idx.numel() and (int(pix_idx.min()) < 0 or int(pix_idx.max()) >= H * W):
        raise So3poseError(
            f"pix_idx out of range [0, {H * W}) for {H}x{W} images "
            f"(min {int(pix_idx.min())}, max {int(pix_idx.max())})"
        )
