"""Deformable convolution layers of the GC-MVSNet feature network, and reference state-dict key mapping.

Two modulated (DCNv2-style) layers, as in the reference implementation:

- :class:`DeformConv2d` predicts offsets and the modulation mask with two separate convolutions and scales the
  mask as ``2 * sigmoid`` (1 at initialisation); no bias.
- :class:`ModulatedDeformConv` predicts both with one convolution (``[o1, o2, m]`` thirds), mask ``sigmoid``
  (0.5 at initialisation), with a bias; used in the FPN output heads.

Every module accepts any batch, so the network runs all views of a sample as one ``[B·V]`` batch.

Modules that hold parameters define ``reference_keys()``: a map from each of their state-dict keys to the key
of the same tensor in the reference implementation, relative to the module's own position there.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gcmvs.models.layers import GN_GROUPS, GroupNorm
from gcmvs.ops import deform_conv2d

__all__ = [
    "DeformConv2d",
    "DeformConvGNReLU",
    "ModulatedDeformConv",
    "reference_keys_of",
    "renamed_reference_keys",
]


def reference_keys_of(module: nn.Module) -> dict[str, str]:
    """``module.reference_keys()`` if it defines one, else its children's mappings under unchanged names."""
    keys = getattr(module, "reference_keys", None)
    return keys() if keys is not None else renamed_reference_keys(module)


def renamed_reference_keys(module: nn.Module, renames: Mapping[str, str] | None = None) -> dict[str, str]:
    """Reference keys of ``module`` built from its children's, renaming direct entries and children.

    Args:
        module: any module.
        renames: own name (a direct parameter/buffer or a child) -> name in the reference; others are kept.

    Returns:
        ``{state-dict key: reference key}`` for every entry of ``module.state_dict()``.
    """
    renames = renames or {}
    out = {}
    for name, child in module.named_children():
        ref = renames.get(name, name)
        out.update({f"{name}.{k}": f"{ref}.{v}" for k, v in reference_keys_of(child).items()})
    # direct parameters and persistent buffers are the state-dict keys without a dot
    out.update({k: renames.get(k, k) for k in module.state_dict(keep_vars=True) if "." not in k})
    return out


def _deform_conv(
    x: Tensor, offset: Tensor, mask: Tensor, weight: Tensor, bias: Tensor | None, stride: int, padding: int
) -> Tensor:
    """``deform_conv2d`` in the wider of the input's and the weight's dtypes.

    Under autocast the predictor convs return half precision while the input and weights stay fp32; the
    sampling then runs at full precision, as torchvision's autocast rule for this op does.
    """
    dtype = torch.promote_types(x.dtype, weight.dtype)
    bias = None if bias is None else bias.to(dtype)
    return deform_conv2d(
        x.to(dtype), offset.to(dtype), weight.to(dtype), bias, stride, padding, mask=mask.to(dtype)
    )


def _channels_last_for_cpu_inference(x: Tensor) -> Tensor:
    """``x`` in channels-last order on the CPU without gradients: oneDNN's channels-last predictor conv is
    ~1.4x faster there, and the sampler's table of channels-last rows is then a plain copy."""
    if x.device.type == "cpu" and not torch.is_grad_enabled():
        return x.contiguous(memory_format=torch.channels_last)
    return x


class DeformConv2d(nn.Module):
    """Modulated deformable conv whose offsets and mask come from two convs of the same geometry; no bias.

    ``offset = offset_conv(x)`` [B, 2·k², H', W'] (torchvision layout),
    ``mask = 2·sigmoid(modulator_conv(x))`` [B, k², H', W']. Both predictors start at zero, so at
    initialisation the layer is the plain convolution ``conv2d(x, weight, stride, padding)``.

    Args:
        in_channels, out_channels: channel counts.
        kernel_size, stride: square geometry, shared by the predictors and the deformable conv; ``padding``
            defaults to ``kernel_size // 2``.

    Shape: [B, in, H, W] -> [B, out, H', W'].
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        stride: int = 1,
        padding: int | None = None,
    ):
        super().__init__()
        self.kernel_size, self.stride = kernel_size, stride
        self.padding = kernel_size // 2 if padding is None else padding
        k2 = kernel_size * kernel_size
        self.offset_conv = nn.Conv2d(in_channels, 2 * k2, kernel_size, stride, self.padding)
        self.modulator_conv = nn.Conv2d(in_channels, k2, kernel_size, stride, self.padding)
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels, kernel_size, kernel_size))
        for conv in (self.offset_conv, self.modulator_conv):
            nn.init.zeros_(conv.weight)
            nn.init.zeros_(conv.bias)
        nn.init.kaiming_uniform_(self.weight, mode="fan_in", nonlinearity="relu")

    def forward(self, x: Tensor) -> Tensor:
        k2 = self.kernel_size * self.kernel_size
        x = _channels_last_for_cpu_inference(x)
        # One conv for both predictors (same input and geometry); the state dict keeps the two convs.
        weight = torch.cat([self.offset_conv.weight, self.modulator_conv.weight])
        bias = torch.cat([self.offset_conv.bias, self.modulator_conv.bias])
        offset, logits = F.conv2d(x, weight, bias, self.stride, self.padding).split([2 * k2, k2], dim=1)
        mask = 2 * torch.sigmoid(logits)
        return _deform_conv(x, offset, mask, self.weight, None, self.stride, self.padding)

    def reference_keys(self) -> dict[str, str]:
        return renamed_reference_keys(self, {"weight": "regular_conv.weight"})

    def extra_repr(self) -> str:
        out_channels, in_channels = self.weight.shape[:2]
        return (
            f"{in_channels}, {out_channels}, kernel_size={self.kernel_size}, stride={self.stride}, "
            f"padding={self.padding}"
        )


class DeformConvGNReLU(nn.Module):
    """:class:`DeformConv2d` → GroupNorm(4 groups) → ReLU; submodules ``conv`` and ``gn``.

    ``norm="bn"`` puts a BatchNorm2d in place of the GroupNorm, as submodule ``bn`` (baseline pipelines).

    Shape: [B, in, H, W] -> [B, out, H', W'].
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        stride: int = 1,
        padding: int | None = None,
        norm: Literal["gn", "bn"] = "gn",
    ):
        super().__init__()
        if norm not in ("gn", "bn"):
            raise ValueError(f"DeformConvGNReLU: norm must be 'gn' or 'bn', got {norm!r}")
        self.conv = DeformConv2d(in_channels, out_channels, kernel_size, stride, padding)
        # the child is named after the norm so that the default keeps the reference's ``gn`` keys
        self.norm_name = norm
        self.add_module(
            norm, GroupNorm(GN_GROUPS, out_channels) if norm == "gn" else nn.BatchNorm2d(out_channels)
        )

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(getattr(self, self.norm_name)(self.conv(x)), inplace=True)

    def reference_keys(self) -> dict[str, str]:
        return renamed_reference_keys(self)


class ModulatedDeformConv(nn.Module):
    """DCNv2 layer: one conv predicts offsets and mask logits, ``mask = sigmoid``, with a bias.

    ``offset_mask_conv(x)`` [B, 3·k², H', W'] splits into the offset (first 2·k² channels, torchvision layout)
    and the mask logits (last k²). The predictor and the bias start at zero and the weight is
    uniform(±1/√(in·k²)), so at initialisation the layer is ``0.5 · conv2d(x, weight) + bias``.

    Args:
        in_channels, out_channels: channel counts.
        kernel_size, stride: square geometry; ``padding`` defaults to ``kernel_size // 2``.

    Shape: [B, in, H, W] -> [B, out, H', W'].
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        stride: int = 1,
        padding: int | None = None,
    ):
        super().__init__()
        self.kernel_size, self.stride = kernel_size, stride
        self.padding = kernel_size // 2 if padding is None else padding
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels, kernel_size, kernel_size))
        self.bias = nn.Parameter(torch.zeros(out_channels))
        self.offset_mask_conv = nn.Conv2d(
            in_channels, 3 * kernel_size * kernel_size, kernel_size, stride, self.padding
        )
        bound = 1.0 / math.sqrt(in_channels * kernel_size * kernel_size)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.zeros_(self.offset_mask_conv.weight)
        nn.init.zeros_(self.offset_mask_conv.bias)

    def forward(self, x: Tensor) -> Tensor:
        k2 = self.kernel_size * self.kernel_size
        x = _channels_last_for_cpu_inference(x)
        offset, logits = self.offset_mask_conv(x).split([2 * k2, k2], dim=1)
        mask = torch.sigmoid(logits)
        return _deform_conv(x, offset, mask, self.weight, self.bias, self.stride, self.padding)

    def reference_keys(self) -> dict[str, str]:
        return renamed_reference_keys(self, {"offset_mask_conv": "conv_offset_mask"})

    def extra_repr(self) -> str:
        out_channels, in_channels = self.weight.shape[:2]
        return (
            f"{in_channels}, {out_channels}, kernel_size={self.kernel_size}, stride={self.stride}, "
            f"padding={self.padding}"
        )
