"""Synthetic scenes: textured primitives (boxes, spheres, tori, L-shapes) on a textured ground plane.

A scene is built in a *table frame* (millimetres, ground plane ``z = 0``, objects above it) and stored in the
world frame of the files: ``x_world = world_from_table · [x_table · unit; 1]`` with a random tilt, yaw and
shift, so that nothing downstream can rely on an axis-aligned ground or an identity world frame. ``unit``
converts millimetres to the dataset's scene units (DTU: 1, i.e. mm; Tanks and Temples: 1e-3, i.e. metres).

Colour is a procedural function of the table-frame surface point (a bank of oriented sinusoids squashed by
tanh and mixed between two colours per object), so every view sees the same albedo at the same 3-D point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

__all__ = [
    "EASY",
    "Scene",
    "SceneStyle",
    "Texture",
    "light_directions",
    "make_scene",
    "random_world_from_table",
    "sample_surface",
]

GROUND = 0  # object index of the ground plane
_SAMPLE_CHUNK = 1 << 20  # surface samples drawn at once by sample_surface(spacing_mm=...)
_PLANE_LIFT_MM = 2.0  # the evaluation plane sits this far above the ground: ground points are strictly below


@dataclass(frozen=True)
class Texture:
    """Band-limited procedural texture ``t(q) ∈ (0, 1)`` of a table-frame point ``q`` (mm).

    Attributes:
        frequencies: [K, 3] spatial frequency vectors, cycles per mm.
        phases: [K] radians.
        amplitudes: [K], normalised so that the sum of sinusoids has unit standard deviation.
    """

    frequencies: np.ndarray
    phases: np.ndarray
    amplitudes: np.ndarray
    gain: float = 1.5  # of the tanh squashing: larger = more binary, higher-contrast patterns

    @classmethod
    def random(
        cls, rng: np.random.Generator, wavelength_mm: tuple[float, float], num: int = 24, gain: float = 1.5
    ) -> Texture:
        """Sinusoids with log-uniform wavelengths in ``wavelength_mm`` and uniformly random orientations."""
        lam = np.exp(rng.uniform(np.log(wavelength_mm[0]), np.log(wavelength_mm[1]), num))
        d = rng.normal(size=(num, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        amp = lam**0.25  # coarse structure a little stronger; fine detail keeps every patch textured
        amp /= np.sqrt(0.5 * np.sum(amp**2))
        return cls(d / lam[:, None], rng.uniform(0, 2 * np.pi, num), amp, gain)

    def __call__(self, points: np.ndarray, table_from_world: np.ndarray | None = None) -> np.ndarray:
        """Texture values [N] float32 in (0, 1) at [N, 3] points.

        Args:
            points: table-frame mm, or any frame mapped to it by the affine ``table_from_world`` [4, 4].
        """
        a, b = (
            (np.eye(3), np.zeros(3))
            if table_from_world is None
            else (table_from_world[:3, :3], table_from_world[:3, 3])
        )
        w = 2 * np.pi * self.frequencies @ a  # the affine map folded into the frequencies: no [N, 3] pass
        phase = 2 * np.pi * self.frequencies @ b + self.phases
        # float32 is ample for phases of a few hundred cycles and halves the cost of the sines
        arg = np.einsum("nd,kd->nk", points.astype(np.float32), w.astype(np.float32))
        arg += phase.astype(np.float32)
        f = np.einsum("nk,k->n", np.sin(arg), self.amplitudes.astype(np.float32))
        return 0.5 + 0.5 * np.tanh(self.gain * f)


@dataclass(frozen=True)
class Scene:
    """Triangle soup of a scene in world coordinates (scene units).

    Attributes:
        vertices: [Nv, 3] float64 world coordinates.
        triangles: [Nt, 3] int64 vertex indices (counter-clockwise seen from outside).
        vertex_normals: [Nv, 3] unit normals, used on smooth objects only.
        triangle_normals: [Nt, 3] unit face normals.
        triangle_object: [Nt] int64 object index; 0 is the ground plane.
        object_smooth: [No] bool, interpolate vertex normals (curved objects) or use face normals (flat ones).
        object_kinds: [No] names ("ground", "box", "sphere", "torus", "lshape").
        colours: [No, 2, 3] float32 albedo at texture values 0 and 1.
        texture: the shared procedural texture.
        world_from_table: [4, 4] rigid transform, table frame (scene units) → world.
        unit: scene units per millimetre.
        plane: [4] evaluation ground plane; a point x is above it iff ``plane · [x; 1] > 0``.
        ground_half_size: half side of the square ground plane, mm.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    vertex_normals: np.ndarray
    triangle_normals: np.ndarray
    triangle_object: np.ndarray
    object_smooth: np.ndarray
    object_kinds: tuple[str, ...]
    colours: np.ndarray
    texture: Texture
    world_from_table: np.ndarray
    unit: float
    plane: np.ndarray
    ground_half_size: float

    @property
    def table_mm_from_world(self) -> np.ndarray:
        """[4, 4] affine map world → table-frame millimetres."""
        m = np.linalg.inv(self.world_from_table)
        m[:3] /= self.unit
        return m

    def to_table_mm(self, points: np.ndarray) -> np.ndarray:
        """[N, 3] world points → [N, 3] table-frame millimetres."""
        m = self.table_mm_from_world
        return _affine(m, points)

    def from_table_mm(self, q: np.ndarray) -> np.ndarray:
        """[N, 3] table-frame millimetres → [N, 3] world points."""
        return _affine(self.world_from_table, q * self.unit)

    def albedo(self, points: np.ndarray, triangle_ids: np.ndarray) -> np.ndarray:
        """[N, 3] world points on triangles [N] → [N, 3] float32 albedo in (0, 1)."""
        t = self.texture(points, self.table_mm_from_world)[:, None]
        c = self.colours[self.triangle_object[triangle_ids]]
        return c[:, 0] * (1 - t) + c[:, 1] * t

    def normals(self, triangle_ids: np.ndarray, uvs: np.ndarray) -> np.ndarray:
        """Shading normals [N, 3] at barycentric ``uvs`` [N, 2] (point = (1-u-v)·v0 + u·v1 + v·v2)."""
        n = self.triangle_normals[triangle_ids]
        smooth = self.object_smooth[self.triangle_object[triangle_ids]]
        vn = self.vertex_normals[self.triangles[triangle_ids[smooth]]]  # [S, 3 corners, 3]
        uv = uvs[smooth]
        w = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        ns = np.einsum("sk,skd->sd", w, vn)
        n[smooth] = ns / np.maximum(np.linalg.norm(ns, axis=1, keepdims=True), 1e-12)
        return n


@dataclass(frozen=True)
class SceneStyle:
    """How hard a scene is to match: which objects, how many, and how strong the texture.

    Attributes:
        concave: one torus or L-shape always among the objects (concavities and self-occlusion).
        kinds: the kinds the other objects are drawn from.
        extra: [low, high) number of other objects.
        texture_gain: :attr:`Texture.gain`.
        dark, bright: ranges of the objects' albedo at texture values 0 and 1.
        ground: [2, 3] ground albedo at texture values 0 and 1 (scaled by a random 0.85–1.15).
    """

    concave: bool = True
    kinds: tuple[str, ...] = ("box", "sphere", "torus", "lshape")
    extra: tuple[int, int] = (2, 5)
    texture_gain: float = 1.5
    dark: tuple[float, float] = (0.10, 0.45)
    bright: tuple[float, float] = (0.55, 0.95)
    ground: tuple[tuple[float, ...], ...] = ((0.22, 0.2, 0.18), (0.75, 0.72, 0.66))


#: Easier to match than the default: one or two convex objects (fewer occlusion edges) and a near-binary,
#: high-contrast texture everywhere.
EASY = SceneStyle(
    concave=False,
    kinds=("box", "sphere"),
    extra=(1, 3),
    texture_gain=4.0,
    dark=(0.03, 0.15),
    bright=(0.8, 0.98),
    ground=((0.06, 0.05, 0.05), (0.92, 0.9, 0.85)),
)


def _affine(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``m[:3, :3] · p + m[:3, 3]`` for [N, 3] points.

    ``einsum`` rather than ``@``: with an inner dimension of 3 a multithreaded BLAS gains nothing and, on a
    busy machine, its thread hand-off made these products >10x slower than einsum's single-threaded loop.
    """
    return np.einsum("ij,nj->ni", m[:3, :3], points) + m[:3, 3]


def random_world_from_table(
    rng: np.random.Generator, unit: float, max_tilt_deg: float = 15.0, max_shift_mm: float = 300.0
) -> np.ndarray:
    """Random rigid table → world transform [4, 4]: a tilt, any yaw and a shift (in scene units)."""
    yaw = rng.uniform(0, 2 * np.pi)
    tilt = np.deg2rad(rng.uniform(0, max_tilt_deg))
    tilt_axis = rng.uniform(0, 2 * np.pi)
    a = np.array([np.cos(tilt_axis), np.sin(tilt_axis), 0.0])
    rot = _axis_angle(a, tilt) @ _axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = rng.uniform(-max_shift_mm, max_shift_mm, 3) * unit
    return m


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def _o3d_arrays(mesh: o3d.geometry.TriangleMesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.triangles, np.int64)


def _box(size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box of ``size`` centred on the z axis, resting on z = 0."""
    v, t = _o3d_arrays(o3d.geometry.TriangleMesh.create_box(*size))
    return v - np.array([size[0] / 2, size[1] / 2, 0.0]), t


def _make_object(kind: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of one primitive in its own frame, resting on z = 0, centred on the z axis."""
    if kind == "box":
        return _box(rng.uniform([30, 30, 25], [80, 80, 110]))
    if kind == "sphere":
        r = rng.uniform(25, 50)
        v, t = _o3d_arrays(o3d.geometry.TriangleMesh.create_sphere(r, resolution=32))
        return v + np.array([0.0, 0.0, r]), t
    if kind == "torus":  # lying flat: its hole is a concavity seen from above
        big, small = rng.uniform(32, 52), rng.uniform(10, 17)
        v, t = _o3d_arrays(o3d.geometry.TriangleMesh.create_torus(big, small, 48, 16))
        return v + np.array([0.0, 0.0, small]), t
    if kind == "lshape":  # a slab with an upright block on one end: a concave inner corner
        length, depth = rng.uniform(70, 110), rng.uniform(30, 55)
        base_h, top_h, top_w = rng.uniform(15, 30), rng.uniform(60, 110), rng.uniform(18, 32)
        v0, t0 = _box(np.array([length, depth, base_h]))
        v1, t1 = _box(np.array([top_w, depth, top_h]))
        v1 = v1 + np.array([(length - top_w) / 2, 0.0, 0.0])
        return np.concatenate([v0, v1]), np.concatenate([t0, t1 + len(v0)])
    raise ValueError(f"unknown object kind {kind!r}")


def _vertex_normals(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t.astype(np.int32))
    )
    mesh.compute_vertex_normals()
    return np.asarray(mesh.vertex_normals, np.float64)


def make_scene(
    rng: np.random.Generator,
    world_from_table: np.ndarray,
    unit: float,
    texture_wavelength_mm: float,
    ground_half_size: float = 200.0,
    object_radius: float = 80.0,
    style: SceneStyle = SceneStyle(),
) -> Scene:
    """A random scene: 3–5 objects (at least one concave; :class:`SceneStyle` changes this) on a square
    textured ground plane.

    Args:
        rng: source of all randomness (per-seed deterministic).
        world_from_table: [4, 4] rigid table → world transform, translation in scene units.
        unit: scene units per mm.
        texture_wavelength_mm: shortest texture wavelength; choose a few pixel footprints to avoid aliasing.
        ground_half_size: half side of the ground square, mm.
        object_radius: objects are placed within this distance of the table origin, mm.
        style: objects and texture; the default draws exactly what it drew before styles existed.
    """
    kinds = ["ground", str(rng.choice(["torus", "lshape"]))] if style.concave else ["ground"]
    kinds += [str(k) for k in rng.choice(list(style.kinds), size=rng.integers(*style.extra))]
    verts, tris, vnorms, objs = [], [], [], []
    placed: list[tuple[np.ndarray, float]] = []
    g = ground_half_size
    for i, kind in enumerate(kinds):
        if kind == "ground":
            v = np.array([[-g, -g, 0.0], [g, -g, 0.0], [g, g, 0.0], [-g, g, 0.0]])
            t = np.array([[0, 1, 2], [0, 2, 3]])
        else:
            v, t = _make_object(kind, rng)
            radius = 0.6 * np.max(np.linalg.norm(v[:, :2], axis=1))
            for _ in range(50):  # rejection sampling keeps objects mostly apart; overlaps do rays no harm
                xy = rng.uniform(-object_radius, object_radius, 2)
                if np.linalg.norm(xy) <= object_radius and all(
                    np.linalg.norm(xy - p) > radius + r for p, r in placed
                ):
                    break
            placed.append((xy, radius))
            v = v @ _axis_angle(np.array([0.0, 0.0, 1.0]), rng.uniform(0, 2 * np.pi)).T + np.array([*xy, 0.0])
        vnorms.append(_vertex_normals(v, t) if kind in ("sphere", "torus") else np.zeros_like(v))
        tris.append(t + sum(len(x) for x in verts))
        verts.append(v)
        objs.append(np.full(len(t), i))
    v_table = np.concatenate(verts)
    t_all = np.concatenate(tris)
    rot, shift = world_from_table[:3, :3], world_from_table[:3, 3]
    vertices = v_table * unit @ rot.T + shift
    e1 = vertices[t_all[:, 1]] - vertices[t_all[:, 0]]
    e2 = vertices[t_all[:, 2]] - vertices[t_all[:, 0]]
    fn = np.cross(e1, e2)
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)

    colours = np.empty((len(kinds), 2, 3), np.float32)
    colours[:, 0] = rng.uniform(*style.dark, (len(kinds), 3))
    colours[:, 1] = rng.uniform(*style.bright, (len(kinds), 3))
    colours[GROUND] = np.array(style.ground) * rng.uniform(0.85, 1.15)

    up = rot[:, 2]
    plane = np.append(up, -up @ shift - _PLANE_LIFT_MM * unit)
    return Scene(
        vertices=vertices,
        triangles=t_all,
        vertex_normals=np.concatenate(vnorms) @ rot.T,
        triangle_normals=fn,
        triangle_object=np.concatenate(objs),
        object_smooth=np.array([k in ("sphere", "torus") for k in kinds]),
        object_kinds=tuple(kinds),
        colours=colours,
        texture=Texture.random(
            rng, (texture_wavelength_mm, 10 * texture_wavelength_mm), gain=style.texture_gain
        ),
        world_from_table=world_from_table,
        unit=unit,
        plane=plane,
        ground_half_size=ground_half_size,
    )


def light_directions(scene: Scene, azimuth_deg: np.ndarray, elevation_deg: np.ndarray) -> np.ndarray:
    """Unit directions towards distant lights given in the table frame → [L, 3] world directions."""
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    return d @ scene.world_from_table[:3, :3].T


def sample_surface(
    scene: Scene,
    rng: np.random.Generator,
    *,
    count: int | None = None,
    spacing_mm: float | None = None,
    ground_radius_mm: float | None = None,
) -> np.ndarray:
    """Area-uniform random points on the scene's surface.

    Give ``count`` for a fixed number of independent samples, or ``spacing_mm`` for an even cover: samples
    are drawn at four per ``spacing²`` and thinned to one per ``spacing``-sized table-frame voxel, in chunks
    so that memory stays bounded at DTU's full 0.2 mm spacing (millions of points).

    Args:
        scene: the scene.
        rng: randomness.
        count: number of points (exclusive with ``spacing_mm``).
        spacing_mm: approximate point spacing in millimetres.
        ground_radius_mm: sample the ground only within this table-frame distance of the table origin
            (default: the whole ground square).

    Returns:
        [N, 3] float64 world points.
    """
    if (count is None) == (spacing_mm is None):
        raise ValueError("sample_surface: give exactly one of count and spacing_mm")
    objects = np.flatnonzero(scene.triangle_object != GROUND)
    v = scene.vertices[scene.triangles[objects]]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1) / scene.unit**2
    g = scene.ground_half_size
    radius = g if ground_radius_mm is None else min(ground_radius_mm, g)
    ground_area = 4 * g**2 if ground_radius_mm is None else np.pi * radius**2

    def draw(n: int) -> np.ndarray:
        n_ground = rng.binomial(n, ground_area / (area.sum() + ground_area))
        tri = rng.choice(len(area), size=n - n_ground, p=area / area.sum())
        r1, r2 = np.sqrt(rng.random(len(tri))), rng.random(len(tri))
        w = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
        vt = v[tri]
        on_objects = w[:, :1] * vt[:, 0] + w[:, 1:2] * vt[:, 1] + w[:, 2:] * vt[:, 2]
        if ground_radius_mm is None:
            xy = rng.uniform(-g, g, (n_ground, 2))
        else:  # uniform in the disc, clipped to the ground square
            r, a = radius * np.sqrt(rng.random(n_ground)), rng.uniform(0, 2 * np.pi, n_ground)
            xy = np.clip(np.stack([r * np.cos(a), r * np.sin(a)], axis=1), -g, g)
        on_ground = scene.from_table_mm(np.concatenate([xy, np.zeros((n_ground, 1))], axis=1))
        return np.concatenate([on_objects, on_ground])

    if spacing_mm is None:
        return draw(count)
    # voxel keys on a grid that covers the whole scene, so that chunks can be merged
    q = scene.to_table_mm(scene.vertices)
    lo = q.min(axis=0)
    dims = np.floor((q.max(axis=0) - lo) / spacing_mm).astype(np.int64) + 1
    total = int(np.ceil(4 * (area.sum() + ground_area) / spacing_mm**2))
    keys, pts = [], []
    for start in range(0, total, _SAMPLE_CHUNK):
        p = draw(min(_SAMPLE_CHUNK, total - start))
        cell = np.clip(np.floor((scene.to_table_mm(p) - lo) / spacing_mm).astype(np.int64), 0, dims - 1)
        key, first = np.unique((cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2], return_index=True)
        keys.append(key)
        pts.append(p[first])
    _, first = np.unique(np.concatenate(keys), return_index=True)
    return np.concatenate(pts)[np.sort(first)]
