"""FMT with pathway: linear attention and position encoding against naive float64 references, the batched
source path against a per-view loop, parameter counts and reference keys, gradients and autocast.

Float comparisons (error model): float64 results against float64 references round ~10–10³ times at
eps ≈ 2.2e-16 relative to O(1)–O(10³) magnitudes, ≲ 1e-13 relative, below the 1e-12 … 1e-9 tolerances
used; float32 comparisons carry their own comment."""

import math
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from gcmvs.models.fmt import EncoderLayer, FMTWithPathway, SinePositionEncoding, linear_attention

STATE_DICT_FILE = Path(__file__).resolve().parents[2] / "shared" / "spec" / "official-state-dict.txt"
STAGES = ("stage1", "stage2", "stage3")


def phi(x):
    return F.elu(x) + 1


def loop_attention(q, k, v, eps=1e-6):
    """Σ_s φ(k_s) ⊗ v_s and Σ_s φ(k_s), accumulated token by token, then applied to each query."""
    n, length, heads, _ = q.shape
    out = torch.zeros(n, length, heads, v.shape[-1], dtype=torch.float64)
    for b in range(n):
        for h in range(heads):
            kv = sum(torch.outer(phi(k[b, s, h]), v[b, s, h]) for s in range(k.shape[1]))
            k_sum = sum(phi(k[b, s, h]) for s in range(k.shape[1]))
            for i in range(length):
                out[b, i, h] = phi(q[b, i, h]) @ kv / (phi(q[b, i, h]) @ k_sum + eps)
    return out


def dense_attention(q, k, v, eps=1e-6):
    """Explicit [L, S] similarity matrix φ(q)·φ(k)ᵀ, row-normalised without softmax."""
    sim = torch.einsum("nlhd,nshd->nhls", phi(q), phi(k))
    out = sim @ v.transpose(1, 2) / (sim.sum(-1, keepdim=True) + eps)  # [N, H, L, Dv]
    return out.transpose(1, 2)


def random_features(b, v, h, w, dtype=torch.float32, base=8):
    return [
        {
            "stage1": torch.randn(b, 4 * base, h, w, dtype=dtype),
            "stage2": torch.randn(b, 2 * base, 2 * h, 2 * w, dtype=dtype),
            "stage3": torch.randn(b, base, 4 * h, 4 * w, dtype=dtype),
        }
        for _ in range(v)
    ]


def test_linear_attention_matches_loop_and_dense():
    torch.manual_seed(0)
    q, k = torch.randn(2, 5, 3, 4, dtype=torch.float64), torch.randn(2, 7, 3, 4, dtype=torch.float64)
    v = torch.randn(2, 7, 3, 6, dtype=torch.float64)
    out = linear_attention(q, k, v)
    assert out.dtype == torch.float64 and out.shape == (2, 5, 3, 6)
    torch.testing.assert_close(out, loop_attention(q, k, v), atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(out, dense_attention(q, k, v), atol=1e-12, rtol=1e-12)


def test_linear_attention_eps():
    """Tiny φ values make the 1e-6 in the normaliser dominate."""
    torch.manual_seed(0)
    q = torch.full((1, 3, 1, 2), -12.0, dtype=torch.float64)
    k = torch.full((1, 4, 1, 2), -12.0, dtype=torch.float64)
    v = torch.randn(1, 4, 1, 2, dtype=torch.float64)
    out = linear_attention(q, k, v)
    torch.testing.assert_close(out, dense_attention(q, k, v, eps=1e-6), atol=1e-12, rtol=1e-12)
    assert not torch.allclose(out, dense_attention(q, k, v, eps=1e-8))


@pytest.mark.float_sensitive
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_linear_attention_runs_in_fp32_under_autocast(dtype):
    """62k tokens of O(1) values: the sums overflow fp16 and lose digits in bf16."""
    torch.manual_seed(0)
    q, k, v = (torch.randn(1, n, 2, 4).to(dtype) for n in (50, 62_208, 62_208))
    with torch.autocast("cpu", dtype=dtype):
        out = linear_attention(q, k, v)
    assert out.dtype == torch.float32
    expected = dense_attention(q.double(), k.double(), v.double())
    # Error model: float32 sums over 62k tokens, pairwise ~log2(62k) ≈ 16 roundings (~2e-6 relative) in the
    # numerator and the normaliser each, on O(1) values: ≲ 5e-6 ≤ 1e-5 + 1e-4·|y|. fp16 overflows (inf), bf16
    # keeps ~3 digits (~1e-2 relative).
    torch.testing.assert_close(out.double(), expected, atol=1e-5, rtol=1e-4)


def test_position_encoding_matches_loop():
    pe = SinePositionEncoding(8, max_shape=(5, 7))
    x = torch.randn(2, 8, 4, 6)
    out = pe(x) - x
    for c in range(8):
        div = math.exp(-(2 * (c // 4)) * math.log(10000.0) / 4)  # arange(0, C/2, 2) · (−ln 10⁴ / (C/2))
        for i in range(4):
            for j in range(6):
                arg = (j + 1 if c % 4 < 2 else i + 1) * div  # 1-based column (x) / row (y)
                expected = math.sin(arg) if c % 2 == 0 else math.cos(arg)
                # float32 arguments ≤ 6 rad (≤ 3.6e-7 off), sin / cos rounding (6e-8), x + pe − x at |x| ≲ 4
                # (≤ 2.4e-7): ≲ 6.6e-7 < 1e-6
                assert abs(out[1, c, i, j].item() - expected) < 1e-6, (c, i, j)


def test_position_encoding_default_table():
    pe = SinePositionEncoding(32)
    assert pe.pe.shape == (32, 600, 600) and "pe" not in pe.state_dict()
    div = torch.exp(torch.arange(0, 16, 2, dtype=torch.float64) * (-math.log(10000.0) / 16))
    for i, j in [(0, 0), (599, 599), (17, 423)]:
        expected = torch.stack(
            [
                torch.sin((j + 1) * div),
                torch.cos((j + 1) * div),
                torch.sin((i + 1) * div),
                torch.cos((i + 1) * div),
            ],
            1,
        ).flatten()
        # Error model: float32 arguments up to 600 rad (ulp 6.1e-5, and the float32 div adds eps/2 relative:
        # ≤ 600·6e-8 ≈ 3.6e-5) move sin / cos by as much: ≲ 7e-5 ≤ 1e-4.
        torch.testing.assert_close(pe.pe[:, i, j].double(), expected, atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="max_shape"):
        pe(torch.zeros(1, 32, 601, 8))


def naive_layer(layer: EncoderLayer, x, src):
    """Post-norm encoder layer written out with the functional ops and the dense attention."""
    n, length, c = x.shape
    lin = lambda m, t: F.linear(t, m.weight, m.bias)  # noqa: E731
    q = lin(layer.q_proj, x).view(n, length, 8, c // 8)
    k = lin(layer.k_proj, src).view(n, src.shape[1], 8, c // 8)
    v = lin(layer.v_proj, src).view(n, src.shape[1], 8, c // 8)
    x = x + lin(layer.out_proj, dense_attention(q, k, v).reshape(n, length, c))
    x = F.layer_norm(x, (c,), layer.norm1.weight, layer.norm1.bias)
    y = lin(layer.linear2, F.relu(lin(layer.linear1, x)))
    return F.layer_norm(x + y, (c,), layer.norm2.weight, layer.norm2.bias)


def naive_fmt_with_pathway(model: FMTWithPathway, features):
    """One view at a time, as the reference implementation's loop."""
    fmt = model.transformer
    b, c, h, w = features[0]["stage1"].shape
    tokens = lambda t: (t + fmt.pos_encoding.pe[:, :h, :w]).flatten(2).transpose(1, 2)  # noqa: E731
    x = tokens(features[0]["stage1"])
    ref_outputs = []
    for layer in fmt.self_layers:
        x = naive_layer(layer, x, x)
        ref_outputs.append(x)
    results = []
    for view, feats in enumerate(features):
        if view == 0:
            x = ref_outputs[-1]
        else:
            x = tokens(feats["stage1"])
            layers = zip(fmt.self_layers, fmt.cross_layers, ref_outputs, strict=True)
            for self_layer, cross_layer, ref in layers:
                x = naive_layer(cross_layer, naive_layer(self_layer, x, x), ref)
        s1 = x.transpose(1, 2).reshape(b, c, h, w)
        up = F.interpolate(F.conv2d(s1, model.reduce1.weight), size=(2 * h, 2 * w), mode="bilinear")
        s2 = F.conv2d(up + feats["stage2"], model.smooth1.weight, padding=1)
        up = F.interpolate(F.conv2d(s2, model.reduce2.weight), size=(4 * h, 4 * w), mode="bilinear")
        s3 = F.conv2d(up + feats["stage3"], model.smooth2.weight, padding=1)
        results.append({"stage1": s1, "stage2": s2, "stage3": s3})
    return results


def test_matches_naive_per_view_loop():
    """B = 2 samples, V = 4 views: the batched sources attend to their own sample's reference."""
    torch.manual_seed(0)
    model = FMTWithPathway(max_shape=(8, 8)).double()
    features = random_features(2, 4, 3, 5, dtype=torch.float64)
    copies = [{s: f[s].clone() for s in STAGES} for f in features]
    out = model(features)
    expected = naive_fmt_with_pathway(model, features)
    assert len(out) == 4
    for o, e in zip(out, expected, strict=True):
        for s in STAGES:
            torch.testing.assert_close(o[s], e[s], atol=1e-10, rtol=1e-10)
    for f, c in zip(features, copies, strict=True):  # inputs untouched
        assert all(torch.equal(f[s], c[s]) for s in STAGES)


@pytest.mark.float_sensitive
def test_batched_sources_equal_one_source_at_a_time():
    torch.manual_seed(0)
    model = FMTWithPathway(max_shape=(16, 16))
    features = random_features(2, 5, 4, 6)
    with torch.no_grad():
        batched = model(features)
        # Error model: batch 4 or 1 can pick other summation orders in the attention's float32 reductions and
        # the linear layers: ~√K·eps·|y| each (K ≤ 256: ≈ 2e-6), through the ~4 attention layers: ≲ 5e-6
        # ≤ 1e-5 + 1e-5·|y|.
        for v in range(1, 5):
            single = model([features[0], features[v]])
            for s in STAGES:
                torch.testing.assert_close(batched[v][s], single[1][s], atol=1e-5, rtol=1e-5)
                torch.testing.assert_close(batched[0][s], single[0][s], atol=1e-5, rtol=1e-5)
        only_ref = model(features[:1])
    assert len(only_ref) == 1
    torch.testing.assert_close(only_ref[0]["stage3"], batched[0]["stage3"], atol=1e-5, rtol=1e-5)


def test_parameter_counts_and_init():
    model = FMTWithPathway()
    n_transformer = sum(p.numel() for p in model.transformer.parameters())
    n_pathway = sum(p.numel() for n, p in model.named_parameters() if not n.startswith("transformer."))
    assert (n_transformer, n_pathway) == (68_352, 3_520)
    assert all(
        sum(p.numel() for p in layer.parameters()) == 8_544
        for layer in [*model.transformer.self_layers, *model.transformer.cross_layers]
    )
    for name, p in model.transformer.named_parameters():
        if p.dim() > 1:  # Xavier-uniform bound sqrt(6 / (fan_in + fan_out))
            bound = math.sqrt(6.0 / sum(p.shape))
            assert 0.9 * bound < p.abs().max() <= bound, name


def test_reference_keys_cover_state_dict():
    model = FMTWithPathway()
    keys = model.reference_keys()
    assert keys.keys() == model.state_dict().keys()
    assert len(set(keys.values())) == len(keys) == 132
    assert keys["transformer.self_layers.2.q_proj.weight"] == "FMT.layers.4.attention.query_projection.weight"
    assert keys["transformer.cross_layers.3.norm2.bias"] == "FMT.layers.7.norm2.bias"
    assert keys["reduce2.weight"] == "dim_reduction_2.weight"


def test_reference_keys_match_official_state_dict():
    if not STATE_DICT_FILE.is_file():
        pytest.skip(f"reference state-dict listing not found ({STATE_DICT_FILE.name} beside the repository)")
    prefix = "FMT_with_pathway."
    shapes = {}
    for line in STATE_DICT_FILE.read_text().splitlines():
        if line.startswith(prefix):
            key, shape = line.split(" ", 1)
            shapes[key[len(prefix) :]] = tuple(int(s) for s in shape.strip("() ").split(",") if s.strip())
    model = FMTWithPathway()
    keys = model.reference_keys()
    assert sorted(keys.values()) == sorted(shapes)
    state = model.state_dict()
    assert {k: tuple(state[k].shape) for k in keys} == {k: shapes[r] for k, r in keys.items()}


def test_gradients_reach_every_parameter():
    torch.manual_seed(0)
    model = FMTWithPathway(max_shape=(8, 8))
    features = random_features(1, 3, 4, 4)
    for f in features:
        for t in f.values():
            t.requires_grad_(True)
    out = model(features)
    sum((o[s] * torch.randn_like(o[s])).sum() for o in out for s in STAGES).backward()
    assert not [n for n, p in model.named_parameters() if p.grad is None or not p.grad.any()]
    assert all(f[s].grad.any() for f in features for s in STAGES)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_autocast_dtu_size_is_finite(dtype):
    """Stage 1 of a 512×640 image (20k tokens): a half-precision attention would overflow."""
    torch.manual_seed(0)
    model = FMTWithPathway()
    features = random_features(1, 2, 128, 160)
    with torch.no_grad(), torch.autocast("cpu", dtype=dtype):
        out = model(features)
    assert all(o[s].isfinite().all() for o in out for s in STAGES)


def test_bad_input():
    model = FMTWithPathway(max_shape=(8, 8))
    features = random_features(1, 2, 4, 4)
    with pytest.raises(ValueError, match="no views"):
        model([])
    with pytest.raises(ValueError, match="lacks"):
        model([features[0], {"stage1": features[1]["stage1"]}])
    with pytest.raises(ValueError, match="view 1 stage2"):
        model([features[0], {**features[1], "stage2": torch.zeros(1, 16, 6, 8)}])
    with pytest.raises(ValueError, match="max_shape"):
        model(random_features(1, 2, 12, 4))
    with pytest.raises(ValueError, match="nhead"):
        EncoderLayer(32, 6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    torch.manual_seed(0)
    model = FMTWithPathway()
    features = random_features(2, 3, 16, 20)
    with torch.no_grad():
        cpu = model(features)
        gpu = model.cuda()([{s: f[s].cuda() for s in STAGES} for f in features])
    for c, g in zip(cpu, gpu, strict=True):
        for s in STAGES:
            torch.testing.assert_close(g[s].cpu(), c[s], atol=1e-4, rtol=1e-4)
