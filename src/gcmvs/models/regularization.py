"""Cost-volume regularisation: the 3-level 3-D U-Net of the reference (``CostRegNet``, one per stage)."""

from __future__ import annotations

from functools import partial

import torch
from torch import Tensor, nn

from gcmvs.models.layers import (
    Conv3d,
    channels_last_3d,
    conv3d_bn_relu,
    conv3d_gn_relu,
    deconv3d_bn_relu,
    deconv3d_gn_relu,
)

__all__ = ["CostRegNet"]


class CostRegNet(nn.Module):
    """3-D U-Net: WS Conv3d+GN+ReLU encoder (3 stride-2 levels), WS transposed-conv decoder, additive skips.

    The same U-Net, with BatchNorm, regularises CasMVSNet's (C-channel variance) and TransMVSNet's volumes.

    Channels c, 2c, 4c, 8c with c = ``base_channels``; the last layer ``prob`` is a plain 3×3×3 conv to one
    channel (no bias, no norm). With ``in_channels=1, base_channels=8`` it has 291,312 parameters.

    Args:
        in_channels: channels of the cost volume (1 for the channel-averaged correlation).
        base_channels: c.
        ws_per_output: how the transposed convs standardise their weight (see ``WSConvTranspose3d``);
            ``False`` reproduces the reference and is required to load its checkpoint.
        norm: ``"gn_ws"`` (the reference) or ``"bn"``: plain convs with BatchNorm3d, as CasMVSNet's and
            TransMVSNet's U-Nets (same parameter count).
    """

    def __init__(
        self, in_channels: int = 1, base_channels: int = 8, ws_per_output: bool = False, norm: str = "gn_ws"
    ):
        super().__init__()
        if norm not in ("gn_ws", "bn"):
            raise ValueError(f"CostRegNet: norm must be 'gn_ws' or 'bn', got {norm!r}")
        if norm == "bn" and ws_per_output:
            raise ValueError(
                "CostRegNet: ws_per_output needs norm='gn_ws' (BatchNorm blocks are not weight-standardised)"
            )
        if norm == "gn_ws":
            conv, deconv = conv3d_gn_relu, partial(deconv3d_gn_relu, ws_per_output=ws_per_output)
        else:
            conv, deconv = conv3d_bn_relu, deconv3d_bn_relu
        c = base_channels
        self.conv0 = conv(in_channels, c)
        self.conv1 = conv(c, 2 * c, stride=2)
        self.conv2 = conv(2 * c, 2 * c)
        self.conv3 = conv(2 * c, 4 * c, stride=2)
        self.conv4 = conv(4 * c, 4 * c)
        self.conv5 = conv(4 * c, 8 * c, stride=2)
        self.conv6 = conv(8 * c, 8 * c)
        self.conv7 = deconv(8 * c, 4 * c)
        self.conv9 = deconv(4 * c, 2 * c)
        self.conv11 = deconv(2 * c, c)
        self.prob = Conv3d(c, 1, 3, padding=1, bias=False)

    def forward(self, x: Tensor) -> Tensor:
        """[B, in, D, h, w] -> [B, 1, D, h, w] (matching cost, before softmax); D, h, w divisible by 8."""
        if x.dim() != 5 or any(s % 8 for s in x.shape[2:]):
            raise ValueError(
                f"CostRegNet needs a [B, C, D, h, w] volume with D, h, w divisible by 8, "
                f"got shape {tuple(x.shape)}"
            )
        inference = not torch.is_grad_enabled()
        if x.device.type == "cpu" and inference and not torch.is_autocast_enabled("cpu"):
            # oneDNN's channels-last 3-D convolutions (and transposed ones) are ~2x faster here for these
            # 1-64-channel volumes than its plain-layout ones; the GroupNorms follow the layout (see
            # layers.GroupNorm). With gradients or autocast the plain layout stays: PyTorch's own
            # channels-last GroupNorm is not accurate enough.
            x = channels_last_3d(x)
        conv0 = self.conv0(x)
        conv2 = self.conv2(self.conv1(conv0))
        conv4 = self.conv4(self.conv3(conv2))
        # without autograd the skips are added into the decoder's output (the same sums), one volume fewer
        x = _add_skip(self.conv7(self.conv6(self.conv5(conv4))), conv4, inference)
        x = _add_skip(self.conv9(x), conv2, inference)
        x = _add_skip(self.conv11(x), conv0, inference)
        return self.prob(x).contiguous()

    def reference_keys(self) -> dict[str, str]:
        """Own state-dict key -> reference key relative to ``cost_regularization.{stage}.`` (same layout)."""
        return {k: k for k in self.state_dict()}


def _add_skip(x: Tensor, skip: Tensor, inplace: bool) -> Tensor:
    return x.add_(skip) if inplace else x + skip
