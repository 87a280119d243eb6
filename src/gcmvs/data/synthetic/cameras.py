"""Camera rigs for synthetic scenes: look-at extrinsics, pinhole intrinsics and the DTU raw/crop relation.

Conventions (docs/conventions.md): extrinsics are 4×4 world → camera with camera axes x right, y down,
z forward; intrinsics are in pixels of their own image, pixel centres at integer coordinates.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "cap_directions",
    "camera_centres",
    "look_at",
    "orbit_directions",
    "pinhole",
    "raw_from_crop",
    "scale_intrinsics",
]

_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


def _normalise(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def look_at(
    centres: np.ndarray, target: np.ndarray, up: np.ndarray, roll: np.ndarray | None = None
) -> np.ndarray:
    """World → camera extrinsics of cameras at ``centres`` looking at ``target``, image "up" along ``up``.

    Args:
        centres: [V, 3] camera centres.
        target: [3] or [V, 3] look-at points.
        up: [3] world up direction; must not be parallel to any viewing direction.
        roll: [V] optional rotation (radians) of each camera about its optical axis.

    Returns:
        [V, 4, 4] float64 extrinsics ``E`` with ``E @ [C; 1] = [0, 0, 0, 1]``.
    """
    centres = np.asarray(centres, np.float64)
    z = _normalise(np.broadcast_to(target, centres.shape) - centres)
    x = np.cross(z, np.broadcast_to(up, centres.shape))
    if np.any(np.linalg.norm(x, axis=-1) < 1e-9):
        raise ValueError("look_at: a viewing direction is parallel to the up vector")
    x = _normalise(x)
    y = np.cross(z, x)  # completes a right-handed frame with y pointing "down" in the image
    if roll is not None:
        c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
        x, y = c * x + s * y, -s * x + c * y
    rot = np.stack([x, y, z], axis=1)  # rows = camera axes in world coordinates
    ext = np.tile(np.eye(4), (len(centres), 1, 1))
    ext[:, :3, :3] = rot
    ext[:, :3, 3] = -np.einsum("vij,vj->vi", rot, centres)
    return ext


def cap_directions(num_views: int, axis: np.ndarray, half_angle: float) -> np.ndarray:
    """Unit directions spread evenly (Fibonacci spiral) over a spherical cap, starting at its centre.

    Args:
        num_views: V.
        axis: [3] unit axis of the cap.
        half_angle: opening half-angle of the cap in radians.

    Returns:
        [V, 3] unit vectors; consecutive indices are spatial neighbours along the spiral.
    """
    i = np.arange(num_views) + 0.5
    cos_t = 1.0 - (1.0 - np.cos(half_angle)) * i / num_views
    sin_t = np.sqrt(1.0 - cos_t**2)
    phi = i * _GOLDEN_ANGLE
    local = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=-1)
    axis = _normalise(np.asarray(axis, np.float64))
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _normalise(np.cross(axis, helper))
    e2 = np.cross(axis, e1)
    return local @ np.stack([e1, e2, axis])


def orbit_directions(
    num_views: int, elevation: np.ndarray, azimuth0: float = 0.0, arc: float = 2.0 * np.pi
) -> np.ndarray:
    """Unit directions on a ring around the z axis (an object-centred orbit, e.g. a hand-held capture).

    Args:
        num_views: V, evenly spaced in azimuth over ``arc``.
        elevation: [V] elevation above the xy plane, radians.
        azimuth0: azimuth of view 0, radians.
        arc: azimuth span, radians (2π: a full orbit; less: an arc of densely overlapping views).

    Returns:
        [V, 3] unit vectors in the frame whose z axis is "up".
    """
    az = azimuth0 + arc * np.arange(num_views) / num_views
    ce = np.cos(elevation)
    return np.stack([ce * np.cos(az), ce * np.sin(az), np.sin(elevation)], axis=-1)


def camera_centres(target: np.ndarray, directions: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """``target + radius · direction``; shapes [3], [V, 3], [V] → [V, 3]."""
    return np.asarray(target, np.float64) + np.asarray(radius)[:, None] * directions


def pinhole(fx: np.ndarray, fy: np.ndarray, cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    """[V, 3, 3] intrinsics from per-view focal lengths and principal points (pixels, zero skew)."""
    fx, fy, cx, cy = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (fx, fy, cx, cy)))
    k = np.zeros(fx.shape + (3, 3))
    k[..., 0, 0], k[..., 1, 1], k[..., 0, 2], k[..., 1, 2], k[..., 2, 2] = fx, fy, cx, cy, 1.0
    return k


def scale_intrinsics(intrinsics: np.ndarray, scale: float) -> np.ndarray:
    """K of an image resized by ``scale``: rows 0–1 multiplied, no half-pixel shift (conventions.md).

    Args:
        intrinsics: [..., 3, 3].
        scale: resize factor, e.g. 0.25 for the quarter-resolution stage.
    """
    k = np.array(intrinsics, np.float64, copy=True)
    k[..., :2, :] *= scale
    return k


def raw_from_crop(intrinsics: np.ndarray, offset_xy: tuple[int, int], factor: int = 2) -> np.ndarray:
    """K of the raw image that becomes the crop after nearest-resizing by 1/factor and cropping at an offset.

    ``cv2.resize(..., INTER_NEAREST)`` by an integer factor keeps raw pixel ``factor·x`` as resized pixel
    ``x`` (no centring), and the crop keeps resized pixel ``x + ox`` as crop pixel ``x``. So crop pixel
    ``(x, y)`` is raw pixel ``(factor·(x + ox), factor·(y + oy))``, and both must see the same ray:
    ``K_raw = A · K_crop`` with ``A = [[f, 0, f·ox], [0, f, f·oy], [0, 0, 1]]``.

    Args:
        intrinsics: [..., 3, 3] K of the crop.
        offset_xy: (ox, oy) crop offset (columns, rows) in the resized image.
        factor: integer downscale from raw to resized.

    Returns:
        [..., 3, 3] K of the raw image.
    """
    ox, oy = offset_xy
    a = np.array([[factor, 0.0, factor * ox], [0.0, factor, factor * oy], [0.0, 0.0, 1.0]])
    return a @ np.asarray(intrinsics, np.float64)
