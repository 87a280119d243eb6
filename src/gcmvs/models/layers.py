"""Shared layers: weight-standardised convolutions, conv → GroupNorm → ReLU blocks and (for the baseline
pipelines) conv → BatchNorm → ReLU blocks.

Weight standardisation (WS) recomputes, at every forward pass, ``(w - mean) / (std + eps)`` with the unbiased
std taken over every axis but one. ``eps`` is added to the std (not under the square root) to match the
reference implementation bit for bit, which the released checkpoint needs.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = [
    "Conv3d",
    "ConvBNReLU",
    "ConvGNReLU",
    "ConvTranspose3d",
    "GroupNorm",
    "WSConv2d",
    "WSConv3d",
    "WSConvTranspose3d",
    "channels_last_3d",
    "conv2d_gn_relu",
    "conv3d_bn_relu",
    "conv3d_gn_relu",
    "deconv3d_bn_relu",
    "deconv3d_gn_relu",
    "is_channels_last",
    "standardize_weight",
]

GN_GROUPS = 4  # a number of groups (group size = C/4), as in the reference
WS_EPS = 1e-5


def standardize_weight(weight: Tensor, dim: int = 0, eps: float = WS_EPS) -> Tensor:
    """Standardise ``weight`` per index of ``dim``: ``(w - mean) / (std_unbiased + eps)`` over all other axes.

    Args:
        weight: [C0, C1, *k] convolution weight.
        dim: the axis whose slices are standardised independently (0 = per output filter of a Conv weight).
        eps: added to the std.

    Returns:
        Tensor of the same shape and dtype.
    """
    axes = [a for a in range(weight.dim()) if a != dim % weight.dim()]
    centred = weight - weight.mean(dim=axes, keepdim=True)
    return centred / (centred.std(dim=axes, keepdim=True) + eps)


class WSConv2d(nn.Conv2d):
    """``nn.Conv2d`` whose weight [out, in, kh, kw] is standardised per output filter at every call."""

    def forward(self, x: Tensor) -> Tensor:
        return self._conv_forward(x, standardize_weight(self.weight, 0), self.bias)


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` that sends float32 CPU convolutions with a kernel larger than 1×1×1 to oneDNN.

    For a single-sample volume with few channels · planes · rows (the cascade's B = 1 cost volumes) PyTorch
    picks its im2col kernel, forward and backward, 3-7× slower here than oneDNN's. When a backward pass
    follows, a single sample whose output has an even number of planes is therefore run as a batch of two:
    the two halves of the output planes, each from the slab of (zero-padded) input planes it reads, which
    also gives the backward pass to oneDNN (see :func:`_conv3d_depth_halves`; without gradients the slab
    copies would only cost memory). Both compute the same convolution (float32 results agree
    to rounding). Everything else (CUDA, other dtypes, autocast, 1×1×1 kernels) takes the ``nn.Conv3d``
    path.
    """

    def _conv_forward(self, x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
        if not (
            x.device.type == "cpu"
            and x.dtype == weight.dtype == torch.float32
            and max(self.kernel_size) > 1
            and self.padding_mode == "zeros"
            and not isinstance(self.padding, str)
            and torch.backends.mkldnn.is_available()
            and torch.backends.mkldnn.enabled
            and not torch.is_autocast_enabled("cpu")
        ):
            return super()._conv_forward(x, weight, bias)
        geometry = (self.padding, self.stride, self.dilation, self.groups)
        planes = (
            x.shape[2] + 2 * self.padding[0] - self.dilation[0] * (self.kernel_size[0] - 1) - 1
        ) // self.stride[0] + 1
        backward = torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad)
        if backward and x.shape[0] == 1 and planes >= 2 and planes % 2 == 0:
            return _conv3d_depth_halves(x, weight, bias, *geometry)
        return torch.mkldnn_convolution(x, weight, bias, *geometry)


def _conv3d_depth_halves(
    x: Tensor, weight: Tensor, bias: Tensor | None, padding, stride, dilation, groups: int
) -> Tensor:
    """oneDNN conv3d of one sample ``[1, C, D, H, W]`` as a batch of two halves of its output planes.

    Output plane ``o`` reads the depth-padded input planes ``o·s … o·s + dil·(k − 1)``; each half of the
    ``Do`` output planes (``Do`` even) reads a slab of ``(Do/2 − 1)·s + dil·(k − 1) + 1`` of them, starting
    at plane 0 and at plane ``(Do/2)·s``. The slabs are convolved without depth padding as one batch of two
    and their outputs concatenated along depth: the same sums as the one-sample convolution.
    """
    k, s, p, dil = weight.shape[2], stride[0], padding[0], dilation[0]
    half = ((x.shape[2] + 2 * p - dil * (k - 1) - 1) // s + 1) // 2
    slab = (half - 1) * s + dil * (k - 1) + 1
    padded = F.pad(x, (0, 0, 0, 0, p, p)) if p else x
    both = torch.cat((padded[:, :, :slab], padded[:, :, half * s : half * s + slab]))
    y = torch.mkldnn_convolution(both, weight, bias, (0, *padding[1:]), stride, dilation, groups)
    return torch.cat((y[:1], y[1:]), dim=2)


class WSConv3d(Conv3d):
    """``nn.Conv3d`` whose weight [out, in, kd, kh, kw] is standardised per output filter at every call."""

    def forward(self, x: Tensor) -> Tensor:
        return self._conv_forward(x, standardize_weight(self.weight, 0), self.bias)


_ONEDNN_CONV_TRANSPOSE = getattr(torch.ops.mkldnn, "_convolution_transpose_pointwise", None)


def _onednn_transposed_inference(x: Tensor, weight: Tensor) -> bool:
    """Whether a transposed conv of ``x`` goes to oneDNN's op: float32 CPU channels-last inference."""
    return (
        _ONEDNN_CONV_TRANSPOSE is not None
        and not torch.is_grad_enabled()
        and x.device.type == "cpu"
        and x.dtype == weight.dtype == torch.float32
        and torch.backends.mkldnn.is_available()
        and torch.backends.mkldnn.enabled
        and not torch.is_autocast_enabled("cpu")
        and is_channels_last(x)
    )


class ConvTranspose3d(nn.ConvTranspose3d):
    """``nn.ConvTranspose3d`` that sends float32 channels-last CPU inference to oneDNN's transposed conv.

    PyTorch sends volumes of 1-2 input planes to its im2col kernel (~5x slower here) and returns them in the
    plain layout; oneDNN's op (forward only, no autograd) takes every size and keeps the input's
    channels-last layout. Everything else (gradients, CUDA, other dtypes, autocast) takes the
    ``nn.ConvTranspose3d`` path; both compute the same convolution (float32 results agree to rounding).
    """

    def forward(self, x: Tensor) -> Tensor:
        return self._transposed(x, self.weight)

    def _transposed(self, x: Tensor, weight: Tensor) -> Tensor:
        if _onednn_transposed_inference(x, weight):
            return _ONEDNN_CONV_TRANSPOSE(
                x, weight, self.bias, self.padding, self.output_padding, self.stride, self.dilation,
                self.groups, "none", [], None,
            )  # fmt: skip
        return F.conv_transpose3d(
            x, weight, self.bias, self.stride, self.padding, self.output_padding, self.groups, self.dilation
        )


class WSConvTranspose3d(ConvTranspose3d):
    """``ConvTranspose3d`` with a standardised weight [in, out, kd, kh, kw].

    Args:
        ws_per_output: ``False`` (default; the reference's behaviour, required by its checkpoint) standardises
            over dim 0, i.e. per *input* channel; ``True`` standardises per output filter (dim 1), like the
            forward convolutions. The two are not interchangeable for a trained model.
        Other arguments as ``nn.ConvTranspose3d``.
    """

    def __init__(self, *args, ws_per_output: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        self.ws_per_output = ws_per_output

    def forward(self, x: Tensor) -> Tensor:
        return self._transposed(x, standardize_weight(self.weight, 1 if self.ws_per_output else 0))

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, ws_per_output={self.ws_per_output}"


class ConvGNReLU(nn.Module):
    """``conv`` → GroupNorm(4 groups) → ReLU; submodules are named ``conv`` and ``gn`` (as in the reference).

    The conv weight gets Kaiming-uniform (fan_in, ReLU) initialisation; GroupNorm keeps γ = 1, β = 0.
    """

    def __init__(self, conv: nn.Module, out_channels: int):
        super().__init__()
        self.conv = conv
        self.gn = GroupNorm(GN_GROUPS, out_channels)
        nn.init.kaiming_uniform_(self.conv.weight, mode="fan_in", nonlinearity="relu")

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(self.gn(self.conv(x), inplace=True), inplace=True)


def channels_last_3d(x: Tensor) -> Tensor:
    """``x`` [B, C, D, H, W] in channels-last-3d memory order; for C = 1 a view with channels-last strides
    (``Tensor.contiguous`` leaves such a tensor as it is, and oneDNN then stays in the plain layout)."""
    if x.shape[1] != 1:
        return x.contiguous(memory_format=torch.channels_last_3d)
    x = x.contiguous()
    d, h, w = x.shape[2:]
    return x.as_strided(x.shape, (d * h * w, 1, h * w, w, 1))


def is_channels_last(x: Tensor) -> bool:
    """Whether ``x`` [B, C, (D,) H, W] (C > 1) is laid out channels-last (and not also contiguous)."""
    formats = {4: torch.channels_last, 5: torch.channels_last_3d}
    return x.dim() in formats and x.is_contiguous(memory_format=formats[x.dim()]) and not x.is_contiguous()


class GroupNorm(nn.GroupNorm):
    """``nn.GroupNorm`` whose channels-last inference takes accurate statistics.

    PyTorch's channels-last CPU GroupNorm accumulates its statistics in float32 along the image or volume
    (here |Δ| up to 1e-2 after normalising 8 M voxels, against 6e-7 for the contiguous kernel). Without
    gradients a channels-last input therefore gets its statistics from per-channel means and variances (the
    numerically stable ``var_mean``, along the contiguous channel rows), pooled per group: the group variance
    is the mean of the channel variances plus the variance of the channel means. The output keeps the
    input's layout. Everything else (gradients, autocast, half precision) takes ``nn.GroupNorm``'s path.
    """

    def forward(self, x: Tensor, inplace: bool = False) -> Tensor:
        """``inplace``: the channels-last path may write the result over ``x`` (a caller's temporary)."""
        accurate = x.dtype in (torch.float32, torch.float64) and not torch.is_autocast_enabled(x.device.type)
        if torch.is_grad_enabled() or not (self.affine and accurate and is_channels_last(x)):
            return super().forward(x)
        b, c = x.shape[:2]
        g = self.num_groups
        var, mean = torch.var_mean(x.movedim(1, -1).reshape(b, -1, c), dim=1, unbiased=False)
        mean, var = mean.view(b, g, -1), var.view(b, g, -1)
        group_mean = mean.mean(2, keepdim=True)
        group_var = (var + (mean - group_mean) ** 2).mean(2, keepdim=True)
        scale = (group_var + self.eps).rsqrt().expand_as(var).reshape(b, c) * self.weight
        shift = self.bias - group_mean.expand_as(mean).reshape(b, c) * scale
        view = (b, c) + (1,) * (x.dim() - 2)
        return torch.addcmul(shift.view(view), x, scale.view(view), out=x if inplace else None)


class ConvBNReLU(nn.Module):
    """``conv`` → BatchNorm → ReLU (CasMVSNet, TransMVSNet); submodules ``conv`` and ``bn``.

    PyTorch's default initialisation, as in CasMVSNet and TransMVSNet (their conv wrappers' re-initialisation
    call is commented out). The BatchNorm is 3-D for a 3-D conv weight, else 2-D.
    """

    def __init__(self, conv: nn.Module, out_channels: int):
        super().__init__()
        self.conv = conv
        self.bn = nn.BatchNorm3d(out_channels) if conv.weight.dim() == 5 else nn.BatchNorm2d(out_channels)

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(self.bn(self.conv(x)), inplace=True)


def conv2d_gn_relu(
    in_channels: int,
    out_channels: int,
    kernel_size: int = 3,
    stride: int = 1,
    padding: int | None = None,
    weight_std: bool = True,
) -> ConvGNReLU:
    """2-D conv (no bias; weight-standardised unless ``weight_std=False``) → GN(4) → ReLU.

    ``padding`` defaults to ``kernel_size // 2`` (same size at stride 1).  [B, in, H, W] -> [B, out, H', W'].
    """
    conv_cls = WSConv2d if weight_std else nn.Conv2d
    padding = kernel_size // 2 if padding is None else padding
    conv = conv_cls(in_channels, out_channels, kernel_size, stride, padding, bias=False)
    return ConvGNReLU(conv, out_channels)


def conv3d_gn_relu(
    in_channels: int,
    out_channels: int,
    kernel_size: int = 3,
    stride: int = 1,
    padding: int | None = None,
    weight_std: bool = True,
) -> ConvGNReLU:
    """3-D conv (no bias; weight-standardised unless ``weight_std=False``) → GN(4) → ReLU.

    ``padding`` defaults to ``kernel_size // 2``.  [B, in, D, H, W] -> [B, out, D', H', W'].
    """
    conv_cls = WSConv3d if weight_std else nn.Conv3d
    padding = kernel_size // 2 if padding is None else padding
    conv = conv_cls(in_channels, out_channels, kernel_size, stride, padding, bias=False)
    return ConvGNReLU(conv, out_channels)


def deconv3d_gn_relu(
    in_channels: int,
    out_channels: int,
    kernel_size: int = 3,
    stride: int = 2,
    padding: int = 1,
    output_padding: int = 1,
    ws_per_output: bool = False,
) -> ConvGNReLU:
    """Weight-standardised 3-D transposed conv (no bias) → GN(4) → ReLU; doubles D, H, W with the defaults.

    [B, in, D, H, W] -> [B, out, 2D, 2H, 2W]. See :class:`WSConvTranspose3d` for ``ws_per_output``.
    """
    conv = WSConvTranspose3d(
        in_channels,
        out_channels,
        kernel_size,
        stride,
        padding,
        output_padding,
        bias=False,
        ws_per_output=ws_per_output,
    )
    return ConvGNReLU(conv, out_channels)


def conv3d_bn_relu(
    in_channels: int, out_channels: int, kernel_size: int = 3, stride: int = 1, padding: int | None = None
) -> ConvBNReLU:
    """Plain 3-D conv (no bias) → BatchNorm3d → ReLU.

    ``padding`` defaults to ``kernel_size // 2``.  [B, in, D, H, W] -> [B, out, D', H', W'].
    """
    padding = kernel_size // 2 if padding is None else padding
    return ConvBNReLU(
        Conv3d(in_channels, out_channels, kernel_size, stride, padding, bias=False), out_channels
    )


def deconv3d_bn_relu(
    in_channels: int,
    out_channels: int,
    kernel_size: int = 3,
    stride: int = 2,
    padding: int = 1,
    output_padding: int = 1,
) -> ConvBNReLU:
    """Plain 3-D transposed conv (no bias) → BatchNorm3d → ReLU; doubles D, H, W with the defaults.

    [B, in, D, H, W] -> [B, out, 2D, 2H, 2W].
    """
    conv = ConvTranspose3d(
        in_channels, out_channels, kernel_size, stride, padding, output_padding, bias=False
    )
    return ConvBNReLU(conv, out_channels)
