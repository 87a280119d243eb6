"""MVSNet view selection: pair scores from triangulation angles over shared visible surface points.

For views i, j and the 3-D points X seen by both, ``score(i, j) = Σ_X G(θ_ij(X))`` with θ the angle between
the rays X→C_i and X→C_j and ``G(θ) = exp(-(θ - θ0)² / (2σ²))``, σ = σ1 for θ ≤ θ0 and σ2 otherwise (degrees).
"""

from __future__ import annotations

import numpy as np

__all__ = ["pair_scores", "select_pairs", "visibility"]


def visibility(
    points: np.ndarray,
    extrinsics: np.ndarray,
    intrinsics: np.ndarray,
    depths: np.ndarray,
    rel_tol: float = 0.01,
) -> np.ndarray:
    """Which views see which points: projection inside the image and z-depth matching the view's depth map.

    Args:
        points: [P, 3] world points on the surface.
        extrinsics: [V, 4, 4] world → camera.
        intrinsics: [V, 3, 3] K of the depth maps.
        depths: [V, H, W] z-depth maps, 0 = nothing.
        rel_tol: relative depth tolerance of the test (the points lie on the rendered surface).

    Returns:
        [V, P] bool.
    """
    _, h, w = depths.shape
    proj = intrinsics @ extrinsics[:, :3, :]  # [V, 3, 4]; its last row gives the z-depth (K's is 0 0 1)
    seen = np.zeros((len(proj), len(points)), bool)
    for i in range(len(proj)):  # one [P, 3] projection per view keeps memory at O(P)
        uvw = np.einsum("ij,pj->pi", proj[i, :, :3], points) + proj[i, :, 3]  # einsum: see scene._affine
        z = uvw[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = uvw[:, 0] / z, uvw[:, 1] / z
        idx = np.flatnonzero((z > 0) & (u > -0.5) & (u < w - 0.5) & (v > -0.5) & (v < h - 0.5))
        d = depths[i, np.rint(v[idx]).astype(np.int64), np.rint(u[idx]).astype(np.int64)]
        seen[i, idx[(d > 0) & (np.abs(z[idx] - d) <= rel_tol * d)]] = True
    return seen


def pair_scores(
    points: np.ndarray,
    visible: np.ndarray,
    centres: np.ndarray,
    theta0: float = 5.0,
    sigma1: float = 1.0,
    sigma2: float = 10.0,
) -> np.ndarray:
    """[V, V] float64 symmetric view-selection scores (zero diagonal).

    Args:
        points: [P, 3] world points.
        visible: [V, P] bool visibility (:func:`visibility`).
        centres: [V, 3] camera centres.
        theta0, sigma1, sigma2: the Gaussian's peak angle and its widths below / above it, degrees.
    """
    rays = centres[:, None, :] - points[None]  # [V, P, 3]
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    scores = np.zeros((len(centres), len(centres)))
    for i in range(len(centres)):  # one [V, P] slab per view keeps memory at O(V·P)
        cos = np.clip(np.einsum("pd,vpd->vp", rays[i], rays), -1.0, 1.0)
        theta = np.degrees(np.arccos(cos))
        sigma = np.where(theta <= theta0, sigma1, sigma2)
        g = np.exp(-((theta - theta0) ** 2) / (2 * sigma**2))
        scores[i] = np.sum(g * (visible[i] & visible), axis=1)
    np.fill_diagonal(scores, 0.0)
    return scores


def select_pairs(scores: np.ndarray, num_neighbours: int = 10) -> dict[int, list[tuple[int, float]]]:
    """The best ``min(num_neighbours, V - 1)`` sources of each reference view, best first (ties: lower id).

    Args:
        scores: [V, V] pair scores (:func:`pair_scores`).

    Returns:
        ``{ref: [(src, score), ...]}`` in the form ``gcmvs.data.io.write_pair`` takes.
    """
    v = len(scores)
    k = min(num_neighbours, v - 1)
    pairs = {}
    for ref in range(v):
        s = scores[ref].copy()
        s[ref] = -np.inf
        order = np.argsort(-s, kind="stable")[:k]
        pairs[ref] = [(int(j), float(scores[ref, j])) for j in order]
    return pairs
