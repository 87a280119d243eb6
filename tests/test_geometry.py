"""gcmvs.geometry against naive float64 loops, known geometry and round trips.

Float comparisons (error model): float64 results against float64 references round ~10–10³ times at
eps ≈ 2.2e-16 relative to O(1)–O(10³) magnitudes, ≲ 1e-13 relative, below the 1e-12 … 1e-9 tolerances
used; float32 comparisons carry their own comment."""

import math

import cv2
import numpy as np
import pytest
import torch

from gcmvs.geometry import (
    OUTSIDE,
    backproject,
    homography_warp,
    normalize_pixel_coords,
    pixel_grid,
    project,
    projection_matrix,
    relative_pose,
    sample_bilinear,
    scale_intrinsics,
    transform_points,
)

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def rotation(rx, ry, rz):
    cx, cy, cz = (math.cos(a) for a in (rx, ry, rz))
    sx, sy, sz = (math.sin(a) for a in (rx, ry, rz))
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def random_extrinsics(rng, b, angle=0.1, trans=1.0):
    E = np.tile(np.eye(4), (b, 1, 1))
    for i in range(b):
        E[i, :3, :3] = rotation(*rng.uniform(-angle, angle, 3))
        E[i, :3, 3] = rng.uniform(-trans, trans, 3)
    return torch.from_numpy(E)


def intrinsics(b, h, w, f=None):
    f = f or 1.2 * w
    K = torch.tensor([[f, 0.0, (w - 1) / 2 + 0.3], [0.0, 1.05 * f, (h - 1) / 2 - 0.2], [0.0, 0.0, 1.0]])
    return K.double().expand(b, 3, 3).clone()


def bilinear_naive(img, u, v):
    """cv2.remap(INTER_LINEAR, BORDER_CONSTANT=0) in float64 for one channel: img [H, W], u, v same shape."""
    h, w = img.shape
    out = np.zeros(np.shape(u))
    for idx in np.ndindex(*np.shape(u)):
        x, y = u[idx], v[idx]
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        x0, y0 = math.floor(x), math.floor(y)
        for xi, yi, wt in (
            (x0, y0, (x0 + 1 - x) * (y0 + 1 - y)),
            (x0 + 1, y0, (x - x0) * (y0 + 1 - y)),
            (x0, y0 + 1, (x0 + 1 - x) * (y - y0)),
            (x0 + 1, y0 + 1, (x - x0) * (y - y0)),
        ):
            if 0 <= xi < w and 0 <= yi < h:
                out[idx] += wt * img[yi, xi]
    return out


# ------------------------------------------------------------------------------------------------------------
# small primitives


def test_pixel_grid_layout_and_dtype():
    g = pixel_grid(3, 4, dtype=torch.float64)
    assert g.shape == (3, 12) and g.dtype == torch.float64
    idx = torch.arange(12, dtype=torch.float64)
    torch.testing.assert_close(g[0], idx % 4)
    torch.testing.assert_close(g[1], idx.div(4, rounding_mode="floor"))
    assert (g[2] == 1).all()


def test_backproject_matches_loop_and_keeps_depth():
    rng = np.random.default_rng(0)
    depth = torch.from_numpy(rng.uniform(1, 5, (2, 5, 7)))
    K = intrinsics(2, 5, 7)
    X = backproject(depth, K)
    assert X.shape == (2, 3, 5, 7)
    for b, y, x in [(0, 0, 0), (1, 4, 6), (0, 2, 3)]:
        want = np.linalg.inv(K[b].numpy()) @ (np.array([x, y, 1.0]) * depth[b, y, x].item())
        np.testing.assert_allclose(X[b, :, y, x].numpy(), want, rtol=1e-12)
    torch.testing.assert_close(X[:, 2], depth, rtol=1e-12, atol=0)


def test_transform_points_and_relative_pose_match_world_round_trip():
    rng = np.random.default_rng(1)
    E_ref, E_src = random_extrinsics(rng, 3), random_extrinsics(rng, 3)
    Xw = torch.from_numpy(rng.normal(size=(3, 3, 4, 5)))
    X_ref, X_src = transform_points(E_ref, Xw), transform_points(E_src, Xw)
    for b in range(3):
        want = E_ref[b, :3, :3].numpy() @ Xw[b].reshape(3, -1).numpy() + E_ref[b, :3, 3:].numpy()
        np.testing.assert_allclose(X_ref[b].reshape(3, -1).numpy(), want, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(transform_points(relative_pose(E_src, E_ref), X_ref), X_src)


@pytest.mark.float_sensitive
def test_project_known_values_and_round_trip():
    K = intrinsics(2, 6, 8)
    X = torch.tensor([[[0.5], [-0.25], [2.0]], [[0.0], [0.0], [4.0]]], dtype=torch.float64)
    uv, z = project(X, K)
    for b in range(2):
        q = K[b].numpy() @ X[b, :, 0].numpy()
        np.testing.assert_allclose(uv[b, :, 0].numpy(), q[:2] / q[2], rtol=1e-12)
    torch.testing.assert_close(z, X[:, 2])
    # backproject → project returns the integer pixel grid
    depth = torch.from_numpy(np.random.default_rng(2).uniform(0.5, 9, (2, 6, 8)))
    uv, z = project(backproject(depth, K), K)
    grid = pixel_grid(6, 8, dtype=torch.float64)[:2].reshape(2, 6, 8)
    torch.testing.assert_close(uv, grid.expand(2, 2, 6, 8), rtol=0, atol=1e-12)
    torch.testing.assert_close(z, depth)
    uv32, _ = project(backproject(depth.float(), K.float()), K.float())
    # Error model: K⁻¹ (float32 inverse), two 3-term products and a division, ~12 roundings of eps/2 at the
    # camera-frame magnitudes scaled by K (|u| ≤ 7 px, up to ~f/|z|·|X| ≈ 100 px before the division): ~1e-5
    # px
    # ≤ 1e-4 (float64 above: ~1e-13 ≤ 1e-12).
    torch.testing.assert_close(uv32, grid.float().expand(2, 2, 6, 8), rtol=0, atol=1e-4)


def test_project_behind_camera_goes_outside_without_nan():
    K = intrinsics(1, 4, 4)
    X = torch.tensor(
        [[[1.0, 1.0, 0.0, 0.0], [2.0, 0.0, 0.0, 1.0], [-1.0, 0.0, 1e-9, 1.0]]], dtype=torch.float64
    )
    uv, z = project(X, K)
    assert torch.isfinite(uv).all()
    assert (uv[0, :, :3] == OUTSIDE).all() and (uv[0, :, 3] != OUTSIDE).all()
    img = torch.ones(1, 1, 4, 4, dtype=torch.float64)
    assert (sample_bilinear(img, uv.permute(0, 2, 1)[:, None, :3]) == 0).all()


def test_scale_intrinsics_rows_and_strided_stage_maps():
    K = intrinsics(2, 8, 12)
    K[:, 0, 1] = 0.7  # skew is scaled too
    S = scale_intrinsics(K, 0.25, 0.5)
    torch.testing.assert_close(S[:, 0], K[:, 0] * 0.25)
    torch.testing.assert_close(S[:, 1], K[:, 1] * 0.5)
    torch.testing.assert_close(S[:, 2], K[:, 2])
    torch.testing.assert_close(scale_intrinsics(K, 0.5), scale_intrinsics(K, 0.5, 0.5))
    # conventions: a ×0.25 stage map is the strided sample of the full-resolution grid at integer centres
    h, w = 16, 24
    Kf = intrinsics(1, h, w)
    plane = torch.tensor([0.1, -0.2, 1.0], dtype=torch.float64)  # n·X = 5 in the camera frame

    def render(K, h, w):
        rays = torch.linalg.inv(K) @ pixel_grid(h, w, dtype=torch.float64)
        return (5 / (plane @ rays)).reshape(1, h, w)

    torch.testing.assert_close(
        render(scale_intrinsics(Kf, 0.25), h // 4, w // 4), render(Kf, h, w)[:, ::4, ::4]
    )


def test_projection_matrix_layout():
    rng = np.random.default_rng(3)
    K, E = intrinsics(2, 6, 8), random_extrinsics(rng, 2)
    P = projection_matrix(K, E)
    assert P.shape == (2, 4, 4)
    torch.testing.assert_close(P[:, :3], K @ E[:, :3])
    torch.testing.assert_close(P[:, 3], torch.tensor([0, 0, 0, 1.0], dtype=torch.float64).expand(2, 4))
    P5 = projection_matrix(K[:, None].expand(2, 5, 3, 3), E[:, None].expand(2, 5, 4, 4))  # [B, V, 4, 4]
    torch.testing.assert_close(P5, P[:, None].expand(2, 5, 4, 4))


def test_sample_bilinear_matches_naive_and_cv2_remap():
    rng = np.random.default_rng(4)
    img = rng.uniform(0, 1, (2, 3, 7, 9))
    uv = rng.uniform(-1.5, 10.5, (2, 5, 6, 2))
    uv[0, 0, :4] = [[-0.5, 3.0], [8.0, 6.0], [8.5, 2.0], [0.0, 0.0]]  # half outside, corners
    got = sample_bilinear(torch.from_numpy(img), torch.from_numpy(uv))
    assert got.shape == (2, 3, 5, 6)
    for b in range(2):
        for c in range(3):
            want = bilinear_naive(img[b, c], uv[b, ..., 0], uv[b, ..., 1])
            np.testing.assert_allclose(got[b, c].numpy(), want, rtol=0, atol=1e-12)
            remap = cv2.remap(
                img[b, c].astype(np.float32),
                uv[b, ..., 0].astype(np.float32),
                uv[b, ..., 1].astype(np.float32),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            # OpenCV interpolates at 1/32 pixel: the error is bounded by the local slope / 32
            np.testing.assert_allclose(got[b, c].numpy(), remap, rtol=0, atol=1 / 32)
    assert got[0, 0, 0, 0].item() == pytest.approx(0.5 * img[0, 0, 3, 0])  # x = -0.5 is half the border tap
    torch.testing.assert_close(
        sample_bilinear(torch.from_numpy(img).float(), torch.from_numpy(uv).float()),
        got.float(),
        rtol=0,
        atol=1e-5,
    )


def test_sampling_needs_two_pixels():
    with pytest.raises(ValueError, match="2×2"):
        normalize_pixel_coords(torch.zeros(1, 2), 1, 5)


# ------------------------------------------------------------------------------------------------------------
# homography warp


def warp_naive(src, P_src, P_ref, hypos, points):
    """Reference semantics for a few (b, d, y, x) in float64: M = P_src·P_ref⁻¹, rot·[x,y,1]·d + t, /z."""
    out = {}
    for b, d, y, x in points:
        M = P_src[b].numpy() @ np.linalg.inv(P_ref[b].numpy())
        p = M[:3, :3] @ np.array([x, y, 1.0]) * hypos[b, d, y, x].item() + M[:3, 3]
        vals = np.zeros(src.shape[1])
        if p[2] >= 1e-6:
            for c in range(src.shape[1]):
                vals[c] = bilinear_naive(src[b, c].numpy(), np.array(p[0] / p[2]), np.array(p[1] / p[2]))
        out[(b, d, y, x)] = vals
    return out


def warp_case(dtype, seed=5):
    rng = np.random.default_rng(seed)
    b, c, d, h, w = 2, 3, 4, 10, 12
    K = intrinsics(b, h, w)
    E_ref, E_src = random_extrinsics(rng, b, 0.05, 0.3), random_extrinsics(rng, b, 0.05, 0.3)
    E_ref[:, 2, 3] += 0.5
    P_ref, P_src = projection_matrix(K, E_ref), projection_matrix(K, E_src)
    hypos = torch.from_numpy(rng.uniform(3, 8, (b, d, h, w)))
    src = torch.from_numpy(rng.normal(size=(b, c, h, w)))
    return [t.to(dtype) for t in (src, P_src, P_ref, hypos)]


@pytest.mark.float_sensitive
def test_homography_warp_matches_naive_loop_in_float64_and_float32():
    src, P_src, P_ref, hypos = warp_case(torch.float64)
    got = homography_warp(src, P_src, P_ref, hypos)
    assert got.shape == (2, 3, 4, 10, 12) and got.dtype == torch.float64
    rng = np.random.default_rng(6)
    points = [
        (int(rng.integers(2)), int(rng.integers(4)), int(rng.integers(10)), int(rng.integers(12)))
        for _ in range(40)
    ]
    want = warp_naive(src, P_src, P_ref, hypos, points)
    inside = 0
    for (b, d, y, x), vals in want.items():
        np.testing.assert_allclose(got[b, :, d, y, x].numpy(), vals, rtol=0, atol=1e-10)
        inside += bool(np.any(vals))
    assert inside > 20  # the cameras overlap: most samples land in the source image
    got32 = homography_warp(*warp_case(torch.float32))
    # Error model: float64 vs the naive loop ~1e-13 (≤ 1e-10). Float32: the grid position rounds to
    # ~10·eps·|u|
    # ≈ 1.5e-5 px (|u| ≤ 12), times the source's slope (≤ ~10 per px for these features) ≈ 1.5e-4 ≤ 2e-4.
    torch.testing.assert_close(got32, got.float(), rtol=0, atol=2e-4)


@pytest.mark.float_sensitive
def test_homography_warp_keeps_fp32_coordinates_under_autocast():
    """bf16 matmuls would put the grid pixels off: the warp must equal the fp32 one (features aside)."""
    src, P_src, P_ref, hypos = warp_case(torch.float32)
    want = homography_warp(src, P_src, P_ref, hypos)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = homography_warp(src, P_src, P_ref, hypos)
    assert got.dtype == torch.float32
    # Error model: both warps run in float32 (autocast must not reach the coordinates); a kernel choosing
    # another
    # order for the 4x4 products moves the grid by ~eps·|u| ≈ 1.4e-6 px x slope ≤ ~1 here: 1e-6 ≈ 1 float32
    # ulp of
    # the O(1) features. bf16 coordinates would be off by ~2^-8·12 px ≈ 0.05 px.
    torch.testing.assert_close(got, want, rtol=0, atol=1e-6)
    got_half = homography_warp(src.to(torch.bfloat16), P_src, P_ref, hypos)
    assert got_half.dtype == torch.float32
    torch.testing.assert_close(got_half, homography_warp(src.to(torch.bfloat16).float(), P_src, P_ref, hypos))


def test_homography_warp_identity_pose_returns_input():
    src, _, P_ref, hypos = warp_case(torch.float64)
    for dtype in (torch.float64, torch.float32):
        got = homography_warp(src.to(dtype), P_ref.to(dtype), P_ref.to(dtype), hypos.to(dtype))
        want = src.to(dtype)[:, :, None].expand_as(got)
        # Error model: identity homography K·K⁻¹ in the working dtype moves the grid by ~10·eps·|u| (float32:
        # ~1.4e-5 px at |u| ≤ 12, float64: ~3e-14) times the features' slope (≲ 1 per px here): 1e-5 / 1e-10.
        torch.testing.assert_close(got, want, rtol=0, atol=1e-5 if dtype == torch.float32 else 1e-10)


def test_homography_warp_fronto_parallel_shift():
    """Source camera moved by t along x: a plane at depth d appears shifted by f·t/d pixels."""
    b, c, h, w = 1, 2, 6, 10
    f = 8.0
    K = torch.tensor([[[f, 0, 4.5], [0, f, 2.5], [0, 0, 1]]], dtype=torch.float64)
    E_src = torch.eye(4, dtype=torch.float64)[None].clone()
    E_src[0, 0, 3] = 1.0  # X_src = X_ref + (1, 0, 0)
    P_ref, P_src = projection_matrix(K, torch.eye(4, dtype=torch.float64)[None]), projection_matrix(K, E_src)
    depths = torch.tensor([8.0, 4.0, 2.0], dtype=torch.float64)  # shifts of 1, 2, 4 pixels
    hypos = depths.view(1, 3, 1, 1).expand(b, 3, h, w)
    src = torch.randn(b, c, h, w, dtype=torch.float64)
    got = homography_warp(src, P_src, P_ref, hypos)
    for i, shift in enumerate((1, 2, 4)):
        torch.testing.assert_close(got[:, :, i, :, : w - shift], src[..., shift:], rtol=0, atol=1e-12)
        assert (got[:, :, i, :, w - shift :] == 0).all()  # beyond the source border: zeros


def test_homography_warp_behind_camera_is_zero_and_finite():
    src, P_src, P_ref, hypos = warp_case(torch.float64)
    hypos = hypos.clone()
    hypos[:, 1] = -hypos[:, 1]
    hypos[:, 2] = 0
    got = homography_warp(src, P_src, P_ref, hypos)
    assert torch.isfinite(got).all()
    assert (got[:, :, 1] == 0).all()


def test_homography_warp_gradient_reaches_src_feat_only():
    src, P_src, P_ref, hypos = warp_case(torch.float64)
    src = src[:, :, :5, :6].clone().requires_grad_(True)
    hypos = hypos[:, :2, :5, :6].clone().requires_grad_(True)
    out = homography_warp(src, P_src, P_ref, hypos)
    (g_src,) = torch.autograd.grad(out.square().sum(), src)
    assert g_src.abs().sum() > 0
    assert torch.autograd.grad(out.sum(), hypos, allow_unused=True)[0] is None
    assert torch.autograd.gradcheck(lambda s: homography_warp(s, P_src, P_ref, hypos.detach()), (src,))


def test_homography_warp_rejects_mismatched_shapes():
    src, P_src, P_ref, hypos = warp_case(torch.float64)
    with pytest.raises(ValueError, match="depth_hypos"):
        homography_warp(src, P_src, P_ref, hypos[..., :-1])
    with pytest.raises(ValueError, match="src_proj"):
        homography_warp(src, P_src[:, :3], P_ref, hypos)


@cuda
def test_geometry_cuda_matches_cpu():
    src, P_src, P_ref, hypos = warp_case(torch.float32)
    cpu = homography_warp(src, P_src, P_ref, hypos)
    gpu = homography_warp(*(t.cuda() for t in (src, P_src, P_ref, hypos)))
    torch.testing.assert_close(gpu.cpu(), cpu, rtol=0, atol=1e-4)
    depth = hypos[:, 0]
    K = intrinsics(2, 10, 12).float()
    torch.testing.assert_close(
        project(backproject(depth.cuda(), K.cuda()), K.cuda())[0].cpu(),
        project(backproject(depth, K), K)[0],
        rtol=0,
        atol=1e-4,
    )
