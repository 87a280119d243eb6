"""Feature pyramids: GC-MVSNet's deformable FPN and a plain (CasMVSNet / TransMVSNet) FPN for baselines.

Both share one layout (``b = base_channels``):

- bottom-up ``conv0`` (full resolution, b), ``conv1`` (1/2, 2b), ``conv2`` (1/4, 4b);
- ``stage1 = out1(conv2)``; ``x = up2(conv2) + inner1(conv1)``, ``stage2 = out2(x)``;
  ``x = up2(x) + inner2(conv0)``, ``stage3 = out3(x)``, with nearest ×2 upsampling and 1×1 laterals.

Views share weights and GroupNorm is per sample, so a network runs all V views of B samples as one [B·V] batch
(flatten ``imgs [B, V, 3, H, W]`` to ``[B·V, 3, H, W]``).
"""

from __future__ import annotations

from typing import Literal

import torch.nn.functional as F
from torch import Tensor, nn

from gcmvs.models.dcn import DeformConvGNReLU, ModulatedDeformConv, renamed_reference_keys
from gcmvs.models.layers import GN_GROUPS, GroupNorm, WSConv2d, conv2d_gn_relu

__all__ = ["DeformableFPN", "PlainFPN"]


class _FPN(nn.Module):
    """Forward pass shared by the pyramids; subclasses build conv0..2, inner1..2 and out1..3."""

    conv0: nn.Module
    conv1: nn.Module
    conv2: nn.Module
    inner1: nn.Module
    inner2: nn.Module
    out1: nn.Module
    out2: nn.Module
    out3: nn.Module

    def forward(self, img: Tensor) -> dict[str, Tensor]:
        """Feature maps of each stage.

        Args:
            img: [N, 3, H, W] images (N = B·V for multi-view batches), H and W divisible by 4 (the cascade
                needs 32).

        Returns:
            ``{"stage1": [N, 4b, H/4, W/4], "stage2": [N, 2b, H/2, W/2], "stage3": [N, b, H, W]}``.
        """
        if img.dim() != 4 or img.shape[1] != 3 or img.shape[2] % 4 or img.shape[3] % 4:
            raise ValueError(
                f"{type(self).__name__} expects images [N, 3, H, W] with H and W divisible "
                f"by 4, got shape {tuple(img.shape)}"
            )
        c0 = self.conv0(img)
        c1 = self.conv1(c0)
        c2 = self.conv2(c1)
        stage1 = self.out1(c2)
        x = F.interpolate(c2, scale_factor=2.0, mode="nearest") + self.inner1(c1)
        stage2 = self.out2(x)
        x = F.interpolate(x, scale_factor=2.0, mode="nearest") + self.inner2(c0)
        stage3 = self.out3(x)
        return {"stage1": stage1, "stage2": stage2, "stage3": stage3}


def _norm2d(norm: Literal["gn", "bn"], channels: int) -> nn.Module:
    return nn.BatchNorm2d(channels) if norm == "bn" else GroupNorm(GN_GROUPS, channels)


def _deformable_head(
    first: nn.Module, channels: int, out_channels: int, norm: Literal["gn", "bn"] = "gn"
) -> nn.Sequential:
    """``first`` → 2 × (DCN, norm, ReLU) → DCN to ``out_channels``; indices as in the reference (0..7).

    This is TransMVSNet's adaptive receptive field (ARF) module, which GC-MVSNet keeps.
    """
    return nn.Sequential(
        first,
        ModulatedDeformConv(channels, channels),
        _norm2d(norm, channels),
        nn.ReLU(inplace=True),
        ModulatedDeformConv(channels, channels),
        _norm2d(norm, channels),
        nn.ReLU(inplace=True),
        ModulatedDeformConv(channels, out_channels),
    )


class DeformableFPN(_FPN):
    """GC-MVSNet's feature extractor: every conv deformable, GroupNorm(4 groups), shared across views.

    ``b = base_channels``; layers are (in→out, kernel, stride), each a :class:`DeformConvGNReLU`:

    - ``conv0``: 3→b (3, 1); b→b (3, 1).
    - ``conv1``: b→2b (5, 2); 2b→2b (3, 1) ×2.
    - ``conv2``: 2b→4b (5, 2); 4b→4b (3, 1) ×2.
    - ``out1``: weight-standardised 1×1 conv + GN + ReLU, then (DCN, GN, ReLU) ×2, DCN 4b→4b.
    - ``out2``, ``out3``: :class:`DeformConvGNReLU` 4b→4b, then (DCN, GN, ReLU) ×2, DCN to 2b / b.
    - ``inner1`` (2b→4b), ``inner2`` (b→4b): plain 1×1 convs with bias.

    ``base_channels=8`` gives 289,834 parameters and the reference's state-dict layout (see
    :meth:`reference_keys`). Input/output as :meth:`_FPN.forward`.

    Args:
        base_channels: b.
        norm: ``"gn_ws"`` (the reference: GroupNorm, weight standardisation on the 1×1 conv of ``out1``) or
            ``"bn"`` (BatchNorm2d everywhere and a plain 1×1 conv; an ablation, no reference keys).
    """

    def __init__(self, base_channels: int = 8, norm: Literal["gn_ws", "bn"] = "gn_ws"):
        super().__init__()
        if norm not in ("gn_ws", "bn"):
            raise ValueError(f"DeformableFPN: norm must be 'gn_ws' or 'bn', got {norm!r}")
        b = base_channels
        n = "bn" if norm == "bn" else "gn"

        def dcn(cin: int, cout: int, k: int = 3, stride: int = 1) -> DeformConvGNReLU:
            return DeformConvGNReLU(cin, cout, k, stride, norm=n)

        self.conv0 = nn.Sequential(dcn(3, b), dcn(b, b))
        self.conv1 = nn.Sequential(dcn(b, 2 * b, 5, 2), dcn(2 * b, 2 * b), dcn(2 * b, 2 * b))
        self.conv2 = nn.Sequential(dcn(2 * b, 4 * b, 5, 2), dcn(4 * b, 4 * b), dcn(4 * b, 4 * b))
        head1 = conv2d_gn_relu(4 * b, 4 * b, 1) if norm == "gn_ws" else _ConvNormReLU(4 * b, 4 * b, 1, 1, n)
        self.out1 = _deformable_head(head1, 4 * b, 4 * b, n)
        self.inner1 = nn.Conv2d(2 * b, 4 * b, 1)
        self.inner2 = nn.Conv2d(b, 4 * b, 1)
        self.out2 = _deformable_head(dcn(4 * b, 4 * b), 4 * b, 2 * b, n)
        self.out3 = _deformable_head(dcn(4 * b, 4 * b), 4 * b, b, n)

    def reference_keys(self) -> dict[str, str]:
        """``{own state-dict key: reference key}``, the latter relative to the reference's ``feature.``."""
        return renamed_reference_keys(self)


class _ConvNormReLU(nn.Module):
    """conv (no bias, padding ``kernel_size // 2``) → norm → ReLU with PyTorch's default initialisation.

    Children ``conv`` and ``bn`` (or ``gn``), the names of CasMVSNet's / TransMVSNet's ``Conv2d`` wrapper, so
    that with BatchNorm the plain FPN's state-dict keys are theirs.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int,
        stride: int,
        norm: Literal["bn", "gn", "gn_ws"],
    ):
        super().__init__()
        conv_cls = WSConv2d if norm == "gn_ws" else nn.Conv2d
        self.conv = conv_cls(in_channels, out_channels, kernel_size, stride, kernel_size // 2, bias=False)
        self.norm_name = "bn" if norm == "bn" else "gn"
        self.add_module(self.norm_name, _norm2d(self.norm_name, out_channels))

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(getattr(self, self.norm_name)(self.conv(x)), inplace=True)


class PlainFPN(_FPN):
    """Non-deformable FPN for baselines: CasMVSNet's ``FeatureNet`` (3 stages, ``arch_mode="fpn"``), or with
    ``arf=True`` TransMVSNet's (the same bottom-up path with deformable output heads).

    ``b = base_channels``; each bottom-up layer is conv (no bias) → norm → ReLU, (in→out, kernel, stride):

    - ``conv0``: 3→b (3, 1); b→b (3, 1).
    - ``conv1``: b→2b (5, 2); 2b→2b (3, 1) ×2.
    - ``conv2``: 2b→4b (5, 2); 4b→4b (3, 1) ×2.
    - heads (``arf=False``): ``out1`` 1×1 4b→4b, ``out2`` 3×3 4b→2b, ``out3`` 3×3 4b→b, plain convs without
      bias, norm or ReLU;
    - heads (``arf=True``, TransMVSNet's adaptive receptive field modules): ``out1`` = 1×1 conv + norm + ReLU,
      ``out2``/``out3`` = 3×3 conv 4b→4b + norm + ReLU, each followed by (DCN, norm, ReLU) ×2 and a DCN to
      4b / 2b / b (the DCNv2 layer of :class:`ModulatedDeformConv`);
    - laterals ``inner1`` (2b→4b), ``inner2`` (b→4b): 1×1 convs with bias.

    Layer order, kernels, paddings, biases, nearest ×2 upsampling of the pre-head sums and the DCN heads
    follow ``FeatureNet`` of CasMVSNet (``arch_mode="fpn"``) and of TransMVSNet. 48,920 parameters for
    ``base_channels=8`` (202,915 with ``arf=True``). With ``norm="bn"`` the state-dict keys are theirs, except
    ``offset_mask_conv`` for their ``conv_offset_mask`` (see :meth:`ModulatedDeformConv.reference_keys`).
    PyTorch's default initialisation for the plain convs and BatchNorms, as both originals (their conv
    wrappers never call their ``init_weights``).

    Args:
        base_channels: b.
        norm: ``"bn"`` (BatchNorm2d, as CasMVSNet and TransMVSNet), ``"gn"`` (GroupNorm with 4 groups) or
            ``"gn_ws"`` (GroupNorm and weight-standardised convs, GC-MVSNet's normalisation).
        arf: deformable output heads (TransMVSNet) instead of plain convs (CasMVSNet).
    """

    def __init__(self, base_channels: int = 8, norm: Literal["bn", "gn", "gn_ws"] = "bn", arf: bool = False):
        super().__init__()
        if norm not in ("bn", "gn", "gn_ws"):
            raise ValueError(f"PlainFPN: norm must be 'bn', 'gn' or 'gn_ws', got {norm!r}")
        b = base_channels
        self.conv0 = nn.Sequential(_ConvNormReLU(3, b, 3, 1, norm), _ConvNormReLU(b, b, 3, 1, norm))
        self.conv1 = nn.Sequential(
            _ConvNormReLU(b, 2 * b, 5, 2, norm),
            _ConvNormReLU(2 * b, 2 * b, 3, 1, norm),
            _ConvNormReLU(2 * b, 2 * b, 3, 1, norm),
        )
        self.conv2 = nn.Sequential(
            _ConvNormReLU(2 * b, 4 * b, 5, 2, norm),
            _ConvNormReLU(4 * b, 4 * b, 3, 1, norm),
            _ConvNormReLU(4 * b, 4 * b, 3, 1, norm),
        )
        if arf:
            head_norm = "bn" if norm == "bn" else "gn"

            def head(kernel_size: int, out_channels: int) -> nn.Sequential:
                first = _ConvNormReLU(4 * b, 4 * b, kernel_size, 1, norm)
                return _deformable_head(first, 4 * b, out_channels, head_norm)

            out1, out2, out3 = head(1, 4 * b), head(3, 2 * b), head(3, b)
        else:
            out1 = nn.Conv2d(4 * b, 4 * b, 1, bias=False)
            out2 = nn.Conv2d(4 * b, 2 * b, 3, padding=1, bias=False)
            out3 = nn.Conv2d(4 * b, b, 3, padding=1, bias=False)
        self.out1 = out1
        self.inner1 = nn.Conv2d(2 * b, 4 * b, 1)
        self.inner2 = nn.Conv2d(b, 4 * b, 1)
        self.out2, self.out3 = out2, out3
