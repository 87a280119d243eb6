"""Feature Matching Transformer (FMT, from TransMVSNet) at stage 1, with the pathway to stages 2 and 3.

The reference view runs the self-attention layers only and keeps each layer's output; every source view
runs self- and cross-attention layers alternately, the i-th cross layer attending to the reference output of
the i-th self layer. Attention is linear (φ(x) = elu(x) + 1) and always computed in at least fp32, also
under autocast, because its sums over tens of thousands of tokens overflow fp16.

All source views of a batch run together. Linear attention treats queries independently once the key/value
summary is built, so the cross layers fold the V−1 source views into the token axis, ``[B, (V−1)·L, C]``, and
attend to the reference tokens ``[B, S, C]`` once per sample instead of repeating them per view.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gcmvs.geometry import STAGES
from gcmvs.models.dcn import renamed_reference_keys

__all__ = [
    "EncoderLayer",
    "FMTWithPathway",
    "FeatureMatchingTransformer",
    "SinePositionEncoding",
    "linear_attention",
]


def linear_attention(query: Tensor, key: Tensor, value: Tensor, eps: float = 1e-6) -> Tensor:
    """Linear attention with the feature map φ(x) = elu(x) + 1 (no 1/S scaling of the values).

    ``out_l = φ(q_l) · Σ_s φ(k_s) ⊗ v_s / (φ(q_l) · Σ_s φ(k_s) + eps)``, per head. Computed in the wider of
    the input dtype and fp32, with autocast disabled.

    Args:
        query: [N, L, H, D].
        key: [N, S, H, D].
        value: [N, S, H, Dv].
        eps: added to the normaliser.

    Returns:
        [N, L, H, Dv] in the computation dtype (fp32 for half/bfloat16 inputs).
    """
    dtype = torch.promote_types(query.dtype, torch.float32)
    with torch.autocast(device_type=query.device.type, enabled=False):
        q = F.elu(query.to(dtype)) + 1
        k = F.elu(key.to(dtype)) + 1
        v = value.to(dtype)
        kv = torch.einsum("nshd,nshv->nhdv", k, v)
        normaliser = torch.einsum("nlhd,nhd->nlh", q, k.sum(dim=1)) + eps
        return torch.einsum("nlhd,nhdv->nlhv", q, kv) / normaliser.unsqueeze(-1)


class SinePositionEncoding(nn.Module):
    """2-D sine position encoding (LoFTR style), added to the input.

    With 1-based pixel coordinates x (column) and y (row) and ``div_j = 10000^(-4j / C)``, j = 0 … C/4 − 1,
    channel 4j + (0, 1, 2, 3) holds (sin(x·div_j), cos(x·div_j), sin(y·div_j), cos(y·div_j)). The table covers
    ``max_shape`` and is a non-persistent buffer (not in the state dict).

    Args:
        channels: C, divisible by 4.
        max_shape: (H_max, W_max) of the largest input.

    Shape: [N, C, H, W] -> [N, C, H, W], H ≤ H_max, W ≤ W_max.
    """

    def __init__(self, channels: int, max_shape: tuple[int, int] = (600, 600)):
        super().__init__()
        if channels % 4:
            raise ValueError(f"SinePositionEncoding: channels must be divisible by 4, got {channels}")
        rows, cols = max_shape
        y = torch.arange(1, rows + 1, dtype=torch.float32)[None, :, None].expand(1, rows, cols)
        x = torch.arange(1, cols + 1, dtype=torch.float32)[None, None, :].expand(1, rows, cols)
        half = channels // 2
        div = torch.exp(torch.arange(0, half, 2, dtype=torch.float32) * (-math.log(10000.0) / half))
        div = div[:, None, None]
        pe = torch.empty(channels, rows, cols)
        pe[0::4] = torch.sin(x * div)
        pe[1::4] = torch.cos(x * div)
        pe[2::4] = torch.sin(y * div)
        pe[3::4] = torch.cos(y * div)
        self.register_buffer("pe", pe, persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        c, rows, cols = self.pe.shape
        if x.dim() != 4 or x.shape[1] != c or x.shape[2] > rows or x.shape[3] > cols:
            raise ValueError(
                f"SinePositionEncoding: expected [N, {c}, H ≤ {rows}, W ≤ {cols}], "
                f"got shape {tuple(x.shape)}; raise max_shape for larger inputs"
            )
        return x + self.pe[:, : x.shape[2], : x.shape[3]]


class EncoderLayer(nn.Module):
    """Post-norm transformer layer with multi-head linear attention, no dropout.

    ``x = LN1(x + W_o·Attn(W_q·x, W_k·src, W_v·src))``; ``out = LN2(x + W_2·relu(W_1·x))``, feed-forward width
    2·d_model.

    Args:
        d_model: token width C.
        nhead: number of heads (dividing C).

    Shape: x [N, L, C], source [N, S, C] -> [N, L, C].
    """

    def __init__(self, d_model: int = 32, nhead: int = 8):
        super().__init__()
        if d_model % nhead:
            raise ValueError(f"EncoderLayer: nhead={nhead} must divide d_model={d_model}")
        self.nhead = nhead
        self.q_proj = nn.Linear(d_model, d_model)
        self.k_proj = nn.Linear(d_model, d_model)
        self.v_proj = nn.Linear(d_model, d_model)
        self.out_proj = nn.Linear(d_model, d_model)
        self.linear1 = nn.Linear(d_model, 2 * d_model)
        self.linear2 = nn.Linear(2 * d_model, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)

    def forward(self, x: Tensor, source: Tensor) -> Tensor:
        n, length, c = x.shape
        heads = (self.nhead, c // self.nhead)
        q = self.q_proj(x).view(n, length, *heads)
        k = self.k_proj(source).view(n, source.shape[1], *heads)
        v = self.v_proj(source).view(n, source.shape[1], *heads)
        x = self.norm1(x + self.out_proj(linear_attention(q, k, v).reshape(n, length, c)))
        return self.norm2(x + self.linear2(F.relu(self.linear1(x))))

    def reference_keys(self) -> dict[str, str]:
        return renamed_reference_keys(
            self,
            {
                "q_proj": "attention.query_projection",
                "k_proj": "attention.key_projection",
                "v_proj": "attention.value_projection",
                "out_proj": "attention.out_projection",
            },
        )


def _to_tokens(x: Tensor) -> Tensor:
    """[N, C, H, W] -> [N, H·W, C] (row-major tokens)."""
    return x.flatten(2).transpose(1, 2)


def _to_map(tokens: Tensor, height: int, width: int) -> Tensor:
    """[N, H·W, C] -> [N, C, H, W]."""
    return tokens.transpose(1, 2).reshape(tokens.shape[0], -1, height, width)


class FeatureMatchingTransformer(nn.Module):
    """Self/cross linear-attention transformer over stage-1 features; weights shared by all views.

    ``num_layers`` self layers and as many cross layers, used as self, cross, self, cross, …; the reference
    implementation's ``layers.{2i}`` is ``self_layers.i`` and ``layers.{2i+1}`` is ``cross_layers.i``. Every
    parameter with more than one dimension is Xavier-uniform initialised.

    Args:
        d_model: channels C of the stage-1 features.
        nhead: attention heads.
        num_layers: number of (self, cross) pairs.
        max_shape: largest stage-1 map (H, W) for the position encoding.
    """

    def __init__(
        self, d_model: int = 32, nhead: int = 8, num_layers: int = 4, max_shape: tuple[int, int] = (600, 600)
    ):
        super().__init__()
        self.pos_encoding = SinePositionEncoding(d_model, max_shape)
        self.self_layers = nn.ModuleList(EncoderLayer(d_model, nhead) for _ in range(num_layers))
        self.cross_layers = nn.ModuleList(EncoderLayer(d_model, nhead) for _ in range(num_layers))
        for p in self.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)

    def encode_reference(self, ref: Tensor) -> list[Tensor]:
        """Reference path: position encoding, then the self layers.

        Args:
            ref: [B, C, h, w] reference stage-1 features.

        Returns:
            ``num_layers`` tensors [B, h·w, C], the output of each self layer (the last is the result).
        """
        x = _to_tokens(self.pos_encoding(ref))
        outputs = []
        for layer in self.self_layers:
            x = layer(x, x)
            outputs.append(x)
        return outputs

    def encode_sources(self, src: Tensor, ref_tokens: list[Tensor]) -> Tensor:
        """Source path: position encoding, then self and cross layers alternately.

        Args:
            src: [B, V', C, h, w] stage-1 features of V' source views.
            ref_tokens: :meth:`encode_reference` of the matching reference, ``num_layers`` × [B, h·w, C].

        Returns:
            [B, V', C, h, w].
        """
        b, v, c, h, w = src.shape
        x = _to_tokens(self.pos_encoding(src.flatten(0, 1)))
        for self_layer, cross_layer, ref in zip(self.self_layers, self.cross_layers, ref_tokens, strict=True):
            x = self_layer(x, x)
            # fold the views into the token axis: [B·V', hw, C] -> [B, V'·hw, C], attending to ref [B, hw, C]
            x = cross_layer(x.reshape(b, v * h * w, c), ref).view(b * v, h * w, c)
        return _to_map(x, h, w).view(b, v, c, h, w)

    def reference_keys(self) -> dict[str, str]:
        keys = {}
        for parity, name in enumerate(("self_layers", "cross_layers")):  # interleaved in the reference
            for i, layer in enumerate(getattr(self, name)):
                keys.update(
                    {
                        f"{name}.{i}.{k}": f"layers.{2 * i + parity}.{r}"
                        for k, r in layer.reference_keys().items()
                    }
                )
        return keys


def _upsample_add(x: Tensor, lateral: Tensor) -> Tensor:
    """Bilinear (align_corners=False) resize of ``x`` to ``lateral``'s size, plus ``lateral``."""
    return F.interpolate(x, size=lateral.shape[-2:], mode="bilinear", align_corners=False) + lateral


class FMTWithPathway(nn.Module):
    """FMT at stage 1 and a top-down pathway that feeds the transformed features into stages 2 and 3.

    ``stage2 = smooth1(up(reduce1(stage1)) + stage2)``, ``stage3 = smooth2(up(reduce2(stage2)) + stage3)``:
    1×1 reductions 4b→2b and 2b→b, 3×3 smoothing convs, no bias, norm or activation; bilinear upsampling.
    With the defaults, 68,352 transformer and 3,520 pathway parameters, in the reference's state-dict layout
    (see :meth:`reference_keys`).

    Args:
        base_channels: b; stage channels are 4b, 2b, b (the feature pyramid's).
        nhead, num_layers, max_shape: as :class:`FeatureMatchingTransformer`.
    """

    def __init__(
        self,
        base_channels: int = 8,
        nhead: int = 8,
        num_layers: int = 4,
        max_shape: tuple[int, int] = (600, 600),
    ):
        super().__init__()
        b = base_channels
        self.channels = (4 * b, 2 * b, b)
        self.transformer = FeatureMatchingTransformer(4 * b, nhead, num_layers, max_shape)
        self.reduce1 = nn.Conv2d(4 * b, 2 * b, 1, bias=False)
        self.smooth1 = nn.Conv2d(2 * b, 2 * b, 3, padding=1, bias=False)
        self.reduce2 = nn.Conv2d(2 * b, b, 1, bias=False)
        self.smooth2 = nn.Conv2d(b, b, 3, padding=1, bias=False)

    def forward(self, features: list[dict[str, Tensor]]) -> list[dict[str, Tensor]]:
        """Transform the stage-1 features of every view and update stages 2 and 3.

        Args:
            features: V ≥ 1 dicts (view 0 = reference), each ``{"stage1": [B, 4b, h, w],
                "stage2": [B, 2b, 2h, 2w], "stage3": [B, b, 4h, 4w]}`` (the feature pyramid's output);
                not modified.

        Returns:
            V dicts of the same keys and shapes.
        """
        self._check(features)
        num_views = len(features)
        stacked = {s: torch.stack([f[s] for f in features], dim=1) for s in STAGES}  # [B, V, C, H, W]
        ref_tokens = self.transformer.encode_reference(stacked["stage1"][:, 0])
        b, _, c, h, w = stacked["stage1"].shape
        stage1 = _to_map(ref_tokens[-1], h, w).unsqueeze(1)
        if num_views > 1:
            sources = self.transformer.encode_sources(stacked["stage1"][:, 1:], ref_tokens)
            stage1 = torch.cat([stage1, sources], dim=1)
        stage1 = stage1.flatten(0, 1)  # the pathway runs on all views as one [B·V] batch
        stage2 = self.smooth1(_upsample_add(self.reduce1(stage1), stacked["stage2"].flatten(0, 1)))
        stage3 = self.smooth2(_upsample_add(self.reduce2(stage2), stacked["stage3"].flatten(0, 1)))
        out = {
            s: x.unflatten(0, (b, num_views)).unbind(1)
            for s, x in zip(STAGES, (stage1, stage2, stage3), strict=True)
        }
        return [{s: out[s][i] for s in STAGES} for i in range(num_views)]

    def _check(self, features: list[dict[str, Tensor]]) -> None:
        if not features:
            raise ValueError("FMTWithPathway: got no views")
        for i, f in enumerate(features):
            missing = [s for s in STAGES if s not in f]
            if missing:
                raise ValueError(f"FMTWithPathway: view {i} lacks {missing}")
            for s, c in zip(STAGES, self.channels, strict=True):
                if f[s].dim() != 4 or f[s].shape[1] != c or f[s].shape != features[0][s].shape:
                    raise ValueError(
                        f"FMTWithPathway: view {i} {s} has shape {tuple(f[s].shape)}; expected "
                        f"[B, {c}, H, W], equal across views (view 0: "
                        f"{tuple(features[0][s].shape)})"
                    )

    def reference_keys(self) -> dict[str, str]:
        """``{own state-dict key: reference key}``, the latter relative to ``FMT_with_pathway.``."""
        return renamed_reference_keys(
            self,
            {
                "transformer": "FMT",
                "reduce1": "dim_reduction_1",
                "smooth1": "smooth_1",
                "reduce2": "dim_reduction_2",
                "smooth2": "smooth_2",
            },
        )
