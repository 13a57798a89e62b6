"""Procedural indoor sites (rooms, corridors, halls, labs/warehouses) as triangle meshes for ray casting."""
from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import open3d as o3d
from scipy import ndimage
from scipy.spatial.transform import Rotation

log = logging.getLogger(__name__)

FAMILIES: tuple[str, ...] = ("rooms", "corridors", "halls", "warehouse")  # indoor: drawn from the seed
OUTDOOR_FAMILIES: tuple[str, ...] = ("street",)  # asked for by name only (seed -> family mapping unchanged)
GRID_RES = 0.1  # metres per free-space grid cell
ROBOT_BAND = (0.03, 1.3)  # z-range that blocks the robot

_CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
_CUBE_TRIS = np.array(
    [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
     [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.int32)


def _cylinder_template(resolution: int = 18) -> tuple[np.ndarray, np.ndarray]:
    """Unit cylinder (radius 1, height 1, centred) vertices and triangles."""
    m = o3d.geometry.TriangleMesh.create_cylinder(radius=1.0, height=1.0, resolution=resolution, split=1)
    return np.asarray(m.vertices), np.asarray(m.triangles, dtype=np.int32)


_CYL_V, _CYL_T = _cylinder_template()


@dataclass
class SceneConfig:
    """Size ranges and clutter density of generated sites."""

    max_size: float = 50.0
    min_size: float = 10.0
    clutter: float = 1.0
    textureless_wall_prob: float = 0.35
    # street family: the share of its drawn sidewalk trees that are planted, decided by a random stream of its own
    # (a tree not planted still draws its shape, so the rest of the layout stays as it was)
    sidewalk_tree_share: float = 0.0


@dataclass
class Scene:
    """A generated site: mesh, per-triangle flags/colours and a free-space grid for robot placement."""

    mesh: o3d.geometry.TriangleMesh
    family: str
    seed: int
    bounds: np.ndarray  # (2,3) min/max corner
    textureless: np.ndarray  # (T,) bool per triangle
    colors: np.ndarray  # (T,3) float 0-1 per triangle
    free_grid: np.ndarray  # (nx, ny) bool: robot centre may stand here
    clearance: np.ndarray  # (nx, ny) metres to the nearest obstacle
    grid_origin: np.ndarray  # (2,) xy of cell (0,0)
    ceiling: float = 3.0

    @cached_property
    def raycaster(self) -> o3d.t.geometry.RaycastingScene:
        """Open3D ray-casting scene of the mesh (built once)."""
        rc = o3d.t.geometry.RaycastingScene()
        rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(self.mesh))
        return rc

    @cached_property
    def look(self) -> np.ndarray:
        """(T,6) per-triangle appearance keys of the rendered camera images (fflogo_core.sim.texture)."""
        from .texture import triangle_table  # the texture module imports this one

        return triangle_table(self)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast rays; return hit distance (inf on miss), triangle id (-1 on miss) and unit normals."""
        rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
        ans = self.raycaster.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        tri = ans["primitive_ids"].numpy().astype(np.int64)
        tri[~np.isfinite(t)] = -1
        return t, tri, ans["primitive_normals"].numpy().astype(np.float64)

    def to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Grid indices of xy positions (clipped)."""
        ij = np.floor((np.asarray(xy)[..., :2] - self.grid_origin) / GRID_RES).astype(np.int64)
        return np.clip(ij, 0, np.array(self.free_grid.shape) - 1)

    def clearance_at(self, xy: np.ndarray) -> np.ndarray:
        """Distance to the nearest obstacle at xy positions (0 outside free space)."""
        ij = self.to_cell(xy)
        return self.clearance[ij[..., 0], ij[..., 1]]

    def free_space(self, rng: np.random.Generator, n: int = 1, clearance: float = 0.6) -> np.ndarray:
        """Sample n (x, y) positions in reachable free space with at least `clearance` metres to obstacles."""
        cells = np.argwhere(self.free_grid & (self.clearance >= clearance))
        if len(cells) == 0:
            cells = np.argwhere(self.free_grid)
        pick = cells[rng.integers(0, len(cells), size=n)]
        return self.grid_origin + (pick + rng.uniform(0.0, 1.0, size=(n, 2))) * GRID_RES


class _Builder:
    """Accumulates boxes and cylinders with colours, textureless flags and robot-blocking footprints."""

    def __init__(self, rng: np.random.Generator, cfg: SceneConfig, aux: np.random.Generator | None = None):
        self.rng, self.cfg = rng, cfg
        self.aux = aux if aux is not None else np.random.default_rng(0)  # draws that must not shift self.rng's stream
        self.verts: list[np.ndarray] = []
        self.tris: list[np.ndarray] = []
        self.colors: list[np.ndarray] = []
        self.flat: list[np.ndarray] = []
        self.nverts = 0
        self.footprints: list[tuple] = []  # ("box", cx, cy, hx, hy, yaw) or ("cyl", cx, cy, r)

    def color(self, base: tuple[float, float, float] | None = None, spread: float = 0.15) -> np.ndarray:
        """A random colour, optionally around a base colour."""
        c = self.rng.uniform(0.15, 0.9, 3) if base is None else np.array(base) + self.rng.uniform(-spread, spread, 3)
        return np.clip(c, 0.05, 0.95)

    def _add(self, v: np.ndarray, t: np.ndarray, color: np.ndarray | None, textureless: bool | None, p_flat: float) -> None:
        self.verts.append(v)
        self.tris.append(t + self.nverts)
        self.nverts += len(v)
        c = self.color() if color is None else np.asarray(color, dtype=np.float64)
        self.colors.append(np.repeat(c[None], len(t), axis=0))
        flat = bool(self.rng.random() < p_flat) if textureless is None else bool(textureless)
        self.flat.append(np.full(len(t), flat))

    def box(self, center, size, yaw: float = 0.0, R: np.ndarray | None = None, color=None,
            textureless: bool | None = None, p_flat: float = 0.1, obstacle: bool | None = None) -> None:
        """Add a box of full extents `size` centred at `center`, rotated by yaw (or a full rotation R)."""
        center, half = np.asarray(center, dtype=np.float64), np.asarray(size, dtype=np.float64) / 2
        rot = Rotation.from_euler("z", yaw).as_matrix() if R is None else R
        self._add(center + (_CUBE * half) @ rot.T, _CUBE_TRIS, color, textureless, p_flat)
        zlo, zhi = center[2] - half[2], center[2] + half[2]
        if R is not None:
            ext = np.abs(rot) @ half
            zlo, zhi = center[2] - ext[2], center[2] + ext[2]
            half = np.array([ext[0], ext[1], ext[2]])
            yaw = 0.0
        if obstacle if obstacle is not None else (zhi > ROBOT_BAND[0] and zlo < ROBOT_BAND[1]):
            self.footprints.append(("box", center[0], center[1], half[0], half[1], yaw))

    def cylinder(self, center, radius: float, height: float, axis: str = "z", color=None,
                 textureless: bool | None = None, p_flat: float = 0.1) -> None:
        """Add a cylinder along z (standing) or x/y (lying pipe) centred at `center`."""
        center = np.asarray(center, dtype=np.float64)
        v = _CYL_V * np.array([radius, radius, height])
        if axis == "x":
            v = v[:, [2, 1, 0]]
        elif axis == "y":
            v = v[:, [0, 2, 1]]
        self._add(center + v, _CYL_T, color, textureless, p_flat)
        if axis == "z":
            if center[2] + height / 2 > ROBOT_BAND[0] and center[2] - height / 2 < ROBOT_BAND[1]:
                self.footprints.append(("cyl", center[0], center[1], radius))
        elif center[2] - radius < ROBOT_BAND[1]:
            hx, hy = (height / 2, radius) if axis == "x" else (radius, height / 2)
            self.footprints.append(("box", center[0], center[1], hx, hy, 0.0))

    def mesh(self) -> tuple[o3d.geometry.TriangleMesh, np.ndarray, np.ndarray]:
        """Merged legacy mesh, per-triangle textureless flags and colours."""
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.concatenate(self.verts)),
                                      o3d.utility.Vector3iVector(np.concatenate(self.tris)))
        m.compute_triangle_normals()
        return m, np.concatenate(self.flat), np.concatenate(self.colors)


# ----------------------------------------------------------------------------------------------- furniture

def _table(b: _Builder, x: float, y: float, yaw: float) -> None:
    """Table with four legs and a few objects on top."""
    rng = b.rng
    L, W, H = rng.uniform(0.8, 2.0), rng.uniform(0.6, 1.0), rng.uniform(0.7, 0.8)
    col = b.color()
    b.box((x, y, H - 0.02), (L, W, 0.04), yaw, color=col, p_flat=0.3)
    c, s = np.cos(yaw), np.sin(yaw)
    for sx in (-1, 1):
        for sy in (-1, 1):
            lx, ly = sx * (L / 2 - 0.05), sy * (W / 2 - 0.05)
            b.box((x + c * lx - s * ly, y + s * lx + c * ly, (H - 0.04) / 2), (0.05, 0.05, H - 0.04), yaw, color=col,
                  obstacle=False)
    b.footprints.append(("box", x, y, L / 2, W / 2, yaw))
    for _ in range(rng.integers(0, 4)):
        ox, oy = rng.uniform(-L / 2 + 0.15, L / 2 - 0.15), rng.uniform(-W / 2 + 0.1, W / 2 - 0.1)
        px, py = x + c * ox - s * oy, y + s * ox + c * oy
        if rng.random() < 0.5:
            sz = rng.uniform(0.1, 0.4, 3)
            b.box((px, py, H + sz[2] / 2), sz, yaw + rng.uniform(-0.5, 0.5))
        else:
            r, h = rng.uniform(0.04, 0.12), rng.uniform(0.1, 0.4)
            b.cylinder((px, py, H + h / 2), r, h)


def _shelf(b: _Builder, x: float, y: float, yaw: float, length: float, depth: float, height: float) -> None:
    """Rack with uprights, shelf boards and random boxes/barrels on them."""
    rng = b.rng
    col = b.color((0.2, 0.3, 0.7), 0.2)
    c, s = np.cos(yaw), np.sin(yaw)
    n_up = max(2, int(length / 1.8) + 1)
    for k in range(n_up):
        lx = -length / 2 + k * length / (n_up - 1)
        for sy in (-1, 1):
            ly = sy * (depth / 2 - 0.04)
            b.box((x + c * lx - s * ly, y + s * lx + c * ly, height / 2), (0.08, 0.08, height), yaw, color=col,
                  obstacle=False)
    levels = np.sort(rng.uniform(0.1, height - 0.2, rng.integers(2, 5)))
    for z in levels:
        b.box((x, y, z), (length, depth, 0.04), yaw, color=col, p_flat=0.4, obstacle=False)
        t = -length / 2 + rng.uniform(0.0, 0.3)
        while t < length / 2 - 0.3:
            w = rng.uniform(0.2, 0.7)
            if rng.random() < 0.7:
                bh = rng.uniform(0.15, 0.5)
                d = rng.uniform(0.3, depth - 0.05)
                oy = rng.uniform(-(depth - d) / 2, (depth - d) / 2)
                ox = t + w / 2
                b.box((x + c * ox - s * oy, y + s * ox + c * oy, z + 0.02 + bh / 2), (w, d, bh), yaw,
                      color=b.color((0.6, 0.45, 0.25), 0.2), obstacle=False)
            t += w + rng.uniform(0.02, 0.4)
    b.footprints.append(("box", x, y, length / 2, depth / 2, yaw))


def _clutter_item(b: _Builder, x: float, y: float) -> None:
    """One random object: box stack, barrel, cabinet, machine, chair or table."""
    rng = b.rng
    kind = rng.choice(["stack", "barrel", "cabinet", "machine", "table", "chair", "cone"])
    yaw = rng.uniform(-np.pi, np.pi)
    if kind == "stack":
        z = 0.0
        for _ in range(rng.integers(1, 4)):
            sz = rng.uniform(0.3, 1.0, 3)
            b.box((x + rng.uniform(-0.1, 0.1), y + rng.uniform(-0.1, 0.1), z + sz[2] / 2), sz, yaw + rng.uniform(-0.3, 0.3))
            z += sz[2]
    elif kind == "barrel":
        for _ in range(rng.integers(1, 4)):
            r, h = rng.uniform(0.2, 0.45), rng.uniform(0.5, 1.3)
            b.cylinder((x + rng.uniform(-0.6, 0.6), y + rng.uniform(-0.6, 0.6), h / 2), r, h)
    elif kind == "cabinet":
        sz = (rng.uniform(0.5, 1.5), rng.uniform(0.4, 0.8), rng.uniform(1.0, 2.2))
        b.box((x, y, sz[2] / 2), sz, yaw, p_flat=0.3)
    elif kind == "machine":
        sz = rng.uniform([0.8, 0.6, 0.8], [2.0, 1.5, 1.8])
        b.box((x, y, sz[2] / 2), sz, yaw)
        b.box((x, y, sz[2] + 0.15), sz * np.array([0.5, 0.5, 0.0]) + np.array([0, 0, 0.3]), yaw + 0.3)
        b.cylinder((x, y, sz[2] + 0.5), 0.08, 0.7)
    elif kind == "table":
        _table(b, x, y, yaw)
    elif kind == "chair":
        b.box((x, y, 0.23), (0.45, 0.45, 0.46), yaw)
        c, s = np.cos(yaw), np.sin(yaw)
        b.box((x - c * 0.2, y - s * 0.2, 0.7), (0.05, 0.45, 0.5), yaw)
    else:
        b.cylinder((x, y, 0.35), rng.uniform(0.1, 0.25), 0.7, color=(0.9, 0.4, 0.1))


def _wall_details(b: _Builder, x0: float, y0: float, x1: float, y1: float, height: float, normal: np.ndarray) -> None:
    """Pilasters, cabinets, radiators, pipes and boxes along a wall segment (from x0,y0 to x1,y1)."""
    rng = b.rng
    d = np.array([x1 - x0, y1 - y0])
    length = float(np.linalg.norm(d))
    if length < 1.0:
        return
    d /= length
    yaw = float(np.arctan2(d[1], d[0]))
    t = rng.uniform(0.1, 1.0)
    kinds = ["pilaster", "cabinet", "radiator", "box", "shelf", "vpipe", "gap"]
    while t < length - 0.5:
        p = np.array([x0, y0]) + d * t
        kind = rng.choice(kinds, p=[0.2, 0.2, 0.1, 0.15, 0.15, 0.1, 0.1])
        w = min(rng.uniform(0.3, 1.5), length - 0.3 - t)
        if kind == "pilaster":
            dep = rng.uniform(0.1, 0.4)
            q = p + d * w / 2 + normal * dep / 2
            b.box((q[0], q[1], height / 2), (w, dep, height), yaw)
        elif kind == "cabinet":
            dep, h = rng.uniform(0.3, 0.6), rng.uniform(0.8, 2.0)
            q = p + d * w / 2 + normal * dep / 2
            b.box((q[0], q[1], h / 2), (w, dep, h), yaw, p_flat=0.2)
            if rng.random() < 0.5:  # something on top
                sz = rng.uniform(0.15, 0.5, 3)
                b.box((q[0], q[1], h + sz[2] / 2), sz, yaw + rng.uniform(-0.4, 0.4))
        elif kind == "radiator":
            dep, h = 0.1, rng.uniform(0.4, 0.7)
            q = p + d * w / 2 + normal * (dep / 2 + 0.05)
            b.box((q[0], q[1], 0.15 + h / 2), (w, dep, h), yaw)
        elif kind == "box":
            dep, h = rng.uniform(0.1, 0.4), rng.uniform(0.2, 0.6)
            q = p + d * w / 2 + normal * dep / 2
            b.box((q[0], q[1], rng.uniform(0.8, height - 0.5)), (w, dep, h), yaw)
        elif kind == "shelf":  # wall-mounted boards with boxes
            dep = rng.uniform(0.25, 0.4)
            q = p + d * w / 2 + normal * dep / 2
            for z in rng.uniform(0.9, min(2.2, height - 0.3), rng.integers(1, 3)):
                b.box((q[0], q[1], z), (w, dep, 0.03), yaw)
                sz = (rng.uniform(0.1, w * 0.6), dep * 0.8, rng.uniform(0.1, 0.35))
                b.box((q[0], q[1], z + 0.015 + sz[2] / 2), sz, yaw)
        elif kind == "vpipe":
            r = rng.uniform(0.04, 0.15)
            q = p + d * w / 2 + normal * (r + 0.02)
            b.cylinder((q[0], q[1], height / 2), r, height, textureless=False)
        t += w + rng.uniform(0.1, 1.2)
    if rng.random() < 0.5:  # a pipe along the wall near the ceiling
        r = rng.uniform(0.04, 0.12)
        c = (np.array([x0, y0]) + np.array([x1, y1])) / 2 + normal * (r + 0.05)
        axis = "x" if abs(d[0]) > abs(d[1]) else "y"
        b.cylinder((c[0], c[1], height - rng.uniform(0.2, 0.6)), r, length, axis=axis, textureless=False)


def _wall(b: _Builder, x0: float, y0: float, x1: float, y1: float, height: float, thick: float = 0.15,
          doors: int = 0, details: bool = True, color=None) -> None:
    """Axis-aligned wall segment with `doors` openings and random details on both sides."""
    rng = b.rng
    horiz = abs(y1 - y0) < 1e-9
    a0, a1 = (min(x0, x1), max(x0, x1)) if horiz else (min(y0, y1), max(y0, y1))
    length = a1 - a0
    gaps: list[tuple[float, float]] = []
    for _ in range(doors):
        w = rng.uniform(1.0, 1.8)
        if length > w + 1.0:
            s = rng.uniform(a0 + 0.4, a1 - w - 0.4)
            if all(s + w < g0 - 0.3 or s > g1 + 0.3 for g0, g1 in gaps):
                gaps.append((s, s + w))
    gaps.sort()
    cuts = [a0] + [v for g in gaps for v in g] + [a1]
    flat = bool(rng.random() < b.cfg.textureless_wall_prob)
    col = b.color((0.75, 0.75, 0.7), 0.15) if color is None else color
    for k in range(0, len(cuts), 2):
        s, e = cuts[k], cuts[k + 1]
        if e - s < 0.05:
            continue
        m = (s + e) / 2
        cx, cy = (m, y0) if horiz else (x0, m)
        size = (e - s, thick, height) if horiz else (thick, e - s, height)
        b.box((cx, cy, height / 2), size, color=col, textureless=flat)
        if details:
            for sign in (-1, 1):
                nrm = np.array([0.0, sign]) if horiz else np.array([sign, 0.0])
                off = nrm * thick / 2
                if horiz:
                    _wall_details(b, s + off[0], y0 + off[1], e + off[0], y0 + off[1], height, nrm)
                else:
                    _wall_details(b, x0 + off[0], s + off[1], x0 + off[0], e + off[1], height, nrm)
    for g0, g1 in gaps:  # door lintel above the opening
        m = (g0 + g1) / 2
        cx, cy = (m, y0) if horiz else (x0, m)
        size = (g1 - g0, thick, height - 2.1) if horiz else (thick, g1 - g0, height - 2.1)
        if height > 2.2:
            b.box((cx, cy, 2.1 + (height - 2.1) / 2), size, color=col, textureless=flat)


def _shell(b: _Builder, W: float, D: float, H: float) -> None:
    """Floor, ceiling and the outer walls (with details on the inside)."""
    b.box((W / 2, D / 2, -0.05), (W + 0.4, D + 0.4, 0.1), color=b.color((0.5, 0.5, 0.5), 0.2), p_flat=0.15)
    b.box((W / 2, D / 2, H + 0.05), (W + 0.4, D + 0.4, 0.1), color=b.color((0.85, 0.85, 0.85), 0.1), p_flat=0.6)
    for (x0, y0, x1, y1, n) in ((0, 0, W, 0, (0, 1)), (0, D, W, D, (0, -1)), (0, 0, 0, D, (1, 0)), (W, 0, W, D, (-1, 0))):
        _wall(b, x0, y0, x1, y1, H, thick=0.2, details=False)
        nrm = np.array(n, dtype=np.float64)
        _wall_details(b, x0 + nrm[0] * 0.1, y0 + nrm[1] * 0.1, x1 + nrm[0] * 0.1, y1 + nrm[1] * 0.1, H, nrm)
    for _ in range(int(W * D / 40)):  # ceiling lamps and beams
        x, y = b.rng.uniform(1, W - 1), b.rng.uniform(1, D - 1)
        b.box((x, y, H - 0.05), (b.rng.uniform(0.3, 1.2), b.rng.uniform(0.2, 0.6), 0.1), color=(0.95, 0.95, 0.9))


def _scatter(b: _Builder, x0: float, y0: float, x1: float, y1: float, n: int) -> None:
    """Scatter n clutter items in a rectangle (keeping 0.5 m from its border)."""
    for _ in range(n):
        if x1 - x0 < 1.2 or y1 - y0 < 1.2:
            return
        _clutter_item(b, b.rng.uniform(x0 + 0.6, x1 - 0.6), b.rng.uniform(y0 + 0.6, y1 - 0.6))


# ----------------------------------------------------------------------------------------------- families

def _split(rng: np.random.Generator, lo: float, hi: float, min_len: float, max_len: float) -> list[float]:
    """Random cut positions from lo to hi with segment lengths in [min_len, max_len]."""
    cuts = [lo]
    while hi - cuts[-1] > max_len:
        cuts.append(cuts[-1] + rng.uniform(min_len, max_len))
    if hi - cuts[-1] < min_len and len(cuts) > 1:
        cuts.pop()
    cuts.append(hi)
    return cuts


def _rooms(b: _Builder, W: float, D: float) -> float:
    """Grid of rooms of different sizes connected by doors, furnished."""
    rng = b.rng
    H = rng.uniform(2.6, 3.5)
    _shell(b, W, D, H)
    xs, ys = _split(rng, 0, W, 3.5, 8.0), _split(rng, 0, D, 3.5, 8.0)
    for x in xs[1:-1]:
        for j in range(len(ys) - 1):
            if rng.random() < 0.85:
                _wall(b, x, ys[j], x, ys[j + 1], H, doors=int(rng.integers(1, 3)))
    for y in ys[1:-1]:
        for i in range(len(xs) - 1):
            if rng.random() < 0.85:
                _wall(b, xs[i], y, xs[i + 1], y, H, doors=int(rng.integers(1, 3)))
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            area = (xs[i + 1] - xs[i]) * (ys[j + 1] - ys[j])
            _scatter(b, xs[i], ys[j], xs[i + 1], ys[j + 1], int(rng.poisson(area / 6 * b.cfg.clutter)))
    return H


def _corridors(b: _Builder, W: float, D: float) -> float:
    """Corridor network with junctions between irregular wall blocks (offices behind)."""
    rng = b.rng
    H = rng.uniform(2.5, 3.2)
    _shell(b, W, D, H)
    xs, ys = _split(rng, 0, W, 5.0, 11.0), _split(rng, 0, D, 5.0, 11.0)
    wx = [rng.uniform(1.8, 3.2) for _ in xs]
    wy = [rng.uniform(1.8, 3.2) for _ in ys]
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            bx0, bx1 = xs[i] + (wx[i] / 2 if i else wx[0]), xs[i + 1] - (wx[i + 1] / 2 if i + 1 < len(xs) - 1 else wx[-1])
            by0, by1 = ys[j] + (wy[j] / 2 if j else wy[0]), ys[j + 1] - (wy[j + 1] / 2 if j + 1 < len(ys) - 1 else wy[-1])
            if bx1 - bx0 < 0.6 or by1 - by0 < 0.6:
                continue
            if rng.random() < 0.15:  # an open area instead of a block: scatter clutter
                _scatter(b, bx0, by0, bx1, by1, int(rng.poisson((bx1 - bx0) * (by1 - by0) / 6)))
                continue
            col = b.color((0.7, 0.7, 0.65), 0.2)
            flat = bool(rng.random() < b.cfg.textureless_wall_prob)
            b.box(((bx0 + bx1) / 2, (by0 + by1) / 2, H / 2), (bx1 - bx0, by1 - by0, H), color=col, textureless=flat)
            for (x0, y0, x1, y1, n) in ((bx0, by0, bx1, by0, (0, -1)), (bx0, by1, bx1, by1, (0, 1)),
                                        (bx0, by0, bx0, by1, (-1, 0)), (bx1, by0, bx1, by1, (1, 0))):
                _wall_details(b, x0, y0, x1, y1, H, np.array(n, dtype=np.float64))
                for _ in range(rng.integers(0, 3)):  # door recess frames
                    t = rng.uniform(0.1, 0.9)
                    px, py = x0 + (x1 - x0) * t, y0 + (y1 - y0) * t
                    horiz = y0 == y1
                    size = (1.1, 0.12, 2.2) if horiz else (0.12, 1.1, 2.2)
                    b.box((px + n[0] * 0.03, py + n[1] * 0.03, 1.1), size, color=b.color(), textureless=False)
    for j in range(len(ys)):  # dead ends: block some corridor segments
        for i in range(len(xs) - 1):
            if rng.random() < 0.12:
                x = rng.uniform(xs[i] + 1, xs[i + 1] - 1)
                b.box((x, ys[j], H / 2), (0.2, wy[j] + 0.4, H))
    for _ in range(int(W * D / 30 * b.cfg.clutter)):  # benches, bins, plants in corridors
        x, y = rng.uniform(0.5, W - 0.5), rng.uniform(0.5, D - 0.5)
        r = rng.uniform(0.15, 0.3)
        b.cylinder((x, y, 0.4), r, 0.8) if rng.random() < 0.5 else b.box((x, y, 0.25), (rng.uniform(0.4, 1.4), 0.4, 0.5), rng.uniform(0, np.pi))
    return H


def _halls(b: _Builder, W: float, D: float) -> float:
    """Open hall with a (partly irregular) pillar grid, machines, tanks, stairs and ramps."""
    rng = b.rng
    H = rng.uniform(4.5, 8.0)
    _shell(b, W, D, H)
    sx, sy = rng.uniform(3.5, 6.0), rng.uniform(3.5, 6.0)
    round_p = rng.random() < 0.5
    for x in np.arange(sx * rng.uniform(0.5, 1.0), W - 1.0, sx):
        for y in np.arange(sy * rng.uniform(0.5, 1.0), D - 1.0, sy):
            if rng.random() < 0.2:
                continue
            px, py = x + rng.normal(0, 0.15), y + rng.normal(0, 0.15)
            w = rng.uniform(0.3, 0.7)
            if round_p:
                b.cylinder((px, py, H / 2), w / 2, H)
            else:
                b.box((px, py, H / 2), (w, w, H), rng.normal(0, 0.02))
            if rng.random() < 0.4:  # something leaning on the pillar
                _clutter_item(b, px + rng.uniform(-1, 1), py + rng.uniform(-1, 1))
    for _ in range(int(rng.integers(1, 4))):  # tanks
        x, y = rng.uniform(2, W - 2), rng.uniform(2, D - 2)
        b.cylinder((x, y, 1.2), rng.uniform(0.5, 1.2), 2.4)
    _stairs_and_ramps(b, W, D, int(rng.integers(1, 3)))
    for _ in range(int(rng.integers(2, 6))):  # overhead beams
        y = rng.uniform(1, D - 1)
        b.box((W / 2, y, H - 0.3), (W, 0.3, 0.5), color=(0.4, 0.4, 0.45))
    for _ in range(int(rng.poisson(W * D / 60))):  # low partitions and counters
        x, y, yaw = rng.uniform(2, W - 2), rng.uniform(2, D - 2), rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.1)
        b.box((x, y, 0.6), (rng.uniform(1.5, 4.0), rng.uniform(0.1, 0.8), rng.uniform(0.9, 1.6)), yaw)
    _scatter(b, 0, 0, W, D, int(rng.poisson(W * D / 6 * b.cfg.clutter)))
    return H


def _stairs_and_ramps(b: _Builder, W: float, D: float, n: int) -> None:
    """A few staircases (stacked steps) and ramps (tilted slabs)."""
    rng = b.rng
    for _ in range(n):
        x, y, yaw = rng.uniform(3, W - 3), rng.uniform(3, D - 3), rng.choice([0, np.pi / 2, np.pi, -np.pi / 2])
        c, s = np.cos(yaw), np.sin(yaw)
        width = rng.uniform(0.9, 1.6)
        if rng.random() < 0.5:
            steps, rise, run = int(rng.integers(4, 10)), rng.uniform(0.15, 0.2), rng.uniform(0.25, 0.32)
            col = b.color()
            for k in range(steps):
                lx = k * run
                h = (k + 1) * rise
                b.box((x + c * lx, y + s * lx, h / 2), (run, width, h), yaw, color=col)
        else:
            length, angle = rng.uniform(2.0, 4.0), np.radians(rng.uniform(6, 15))
            R = Rotation.from_euler("zy", [yaw, -angle]).as_matrix()
            cx, cy = x + c * length / 2, y + s * length / 2
            b.box((cx, cy, np.sin(angle) * length / 2), (length, width, 0.08), R=R)
            b.box((x + c * length, y + s * length, np.sin(angle) * length / 2), (0.3, width, np.sin(angle) * length), yaw)


def _warehouse(b: _Builder, W: float, D: float) -> float:
    """Warehouse or lab: rows of shelves of different lengths, tables, boxes, barrels, stairs."""
    rng = b.rng
    H = rng.uniform(3.5, 7.0)
    _shell(b, W, D, H)
    along_x = rng.random() < 0.5
    Lm, Dm = (W, D) if along_x else (D, W)
    aisle = rng.uniform(1.8, 3.0)
    depth = rng.uniform(0.5, 1.1)
    v = rng.uniform(1.5, 3.0)
    while v < Dm - 1.5:
        u = rng.uniform(1.2, 3.0)
        while u < Lm - 2.5:
            length = min(rng.uniform(2.0, 8.0), Lm - 1.2 - u)
            if length > 1.0 and rng.random() < 0.85:
                cu, cv = u + length / 2, v + depth / 2
                x, y, yaw = (cu, cv, 0.0) if along_x else (cv, cu, np.pi / 2)
                _shelf(b, x, y, yaw, length, depth, rng.uniform(1.5, min(H - 0.3, 4.0)))
            u += length + rng.uniform(1.2, 3.0)
        v += depth + aisle
        if rng.random() < 0.3:  # an open working area with tables
            v0 = v
            v += rng.uniform(2.5, 4.0)
            for _ in range(int(rng.integers(1, 4))):
                cu, cv = rng.uniform(2, Lm - 2), rng.uniform(v0 + 0.8, max(v0 + 0.9, v - 0.8))
                x, y = (cu, cv) if along_x else (cv, cu)
                _table(b, x, y, rng.uniform(-0.3, 0.3) + (0 if along_x else np.pi / 2))
    _stairs_and_ramps(b, W, D, int(rng.integers(0, 3)))
    _scatter(b, 0, 0, W, D, int(rng.poisson(W * D / 9 * b.cfg.clutter)))
    return H


# ----------------------------------------------------------------------------------------------- outdoor

def _car(b: _Builder, x: float, y: float, yaw: float) -> None:
    """A parked car: body, cabin with dark texture-less windows, four wheels."""
    rng = b.rng
    L, Wd = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9)
    col = b.color()
    c, s = np.cos(yaw), np.sin(yaw)
    b.box((x, y, 0.65), (L, Wd, 0.7), yaw, color=col, p_flat=0.6)
    dx = rng.uniform(-0.3, 0.1) * L
    b.box((x + c * dx, y + s * dx, 1.25), (L * 0.5, Wd * 0.9, 0.5), yaw, color=(0.12, 0.13, 0.15), textureless=True)
    for sx in (-0.32, 0.32):
        for sy in (-0.5, 0.5):
            wx, wy = x + c * sx * L - s * sy * Wd, y + s * sx * L + c * sy * Wd
            b.cylinder((wx, wy, 0.32), 0.32, 0.22, axis="y" if abs(c) > 0.7 else "x", color=(0.08, 0.08, 0.08))


def _tree(b: _Builder, x: float, y: float, planted: bool = True) -> None:
    """A tree: trunk and a canopy of randomly rotated leaf clumps (strongly textured); not planted: its random
    draws are made and its geometry dropped."""
    rng = b.rng
    if not planted:
        b = _Builder(rng, b.cfg)
    h = rng.uniform(2.0, 3.5)
    b.cylinder((x, y, h / 2), rng.uniform(0.12, 0.3), h, color=b.color((0.35, 0.25, 0.15), 0.08), textureless=False)
    for _ in range(int(rng.integers(3, 7))):
        sz = rng.uniform(1.0, 2.6, 3)
        R = Rotation.from_euler("xyz", rng.uniform(-0.6, 0.6, 3)).as_matrix()
        q = (x + rng.normal(0, 0.6), y + rng.normal(0, 0.6), h + rng.uniform(0.3, 2.0))
        b.box(q, sz, R=R, color=b.color((0.25, 0.45, 0.2), 0.12), textureless=False, obstacle=False)


def _facade(b: _Builder, x0: float, x1: float, y: float, side: int, depth: float) -> float:
    """Buildings along one side of the street between x0 and x1 with their front at y; returns the tallest height."""
    rng = b.rng
    tallest, x = 0.0, x0
    while x < x1 - 2.0:
        w = min(rng.uniform(6.0, 20.0), x1 - x)
        if rng.random() < 0.15:  # an alley or a yard
            x += rng.uniform(3.0, 8.0)
            continue
        h, setback = rng.uniform(5.0, 18.0), rng.uniform(0.0, 1.5) if rng.random() < 0.1 else rng.uniform(6.0, 16.0)
        front = y + side * setback  # side: the direction away from the road
        if setback > 2.0:  # a front yard: hedge, bushes
            if rng.random() < 0.6:
                b.box((x + w / 2, y + side * 0.5, 0.5), (w, 0.6, rng.uniform(0.6, 1.4)),
                      color=b.color((0.2, 0.4, 0.15), 0.1), textureless=False)
            for _ in range(int(rng.integers(0, 4))):
                _tree(b, x + rng.uniform(1.0, max(w - 1.0, 1.5)), y + side * rng.uniform(1.5, setback - 0.5))
        b.box((x + w / 2, front + side * depth / 2, h / 2), (w, depth, h), color=b.color(), p_flat=0.25)
        tallest = max(tallest, h)
        floors = int(h // 3.0)
        cols = max(1, int(w // rng.uniform(2.0, 3.5)))
        ww, wh = rng.uniform(0.8, 1.6), rng.uniform(1.0, 1.8)
        for f in range(floors):
            for k in range(cols):
                if rng.random() < 0.85:
                    cx = x + (k + 0.5) * w / cols
                    b.box((cx, front - side * 0.02, 1.0 + f * 3.0 + wh / 2), (ww, 0.06, wh),
                          color=(0.1, 0.12, 0.15), textureless=True, obstacle=False)
        x += w + rng.uniform(0.0, 1.0)
    return tallest


def _street(b: _Builder, W: float, D: float) -> float:
    """A street (KITTI-like): road with markings, curbs, sidewalks, facades, parked cars, poles, trees."""
    rng = b.rng
    L = W
    road = rng.uniform(6.0, 10.0)
    walk = rng.uniform(2.0, 4.0)
    cy = D / 2
    b.box((L / 2, cy, -0.05), (L + 0.4, road, 0.1), color=b.color((0.32, 0.32, 0.33), 0.05), textureless=False)
    for x in np.arange(rng.uniform(0, 3), L - 3, 9.0):  # dashed centre line
        b.box((x + 1.5, cy, 0.002), (3.0, 0.15, 0.01), color=(0.9, 0.9, 0.88), textureless=True, obstacle=False)
    tallest = 0.0
    for side in (-1, 1):
        edge = cy + side * road / 2
        b.box((L / 2, edge + side * walk / 2, 0.06), (L + 0.4, walk, 0.12), color=b.color((0.55, 0.55, 0.52), 0.08),
              textureless=False, obstacle=False)
        b.box((L / 2, edge + side * 0.08, 0.07), (L + 0.4, 0.16, 0.14), color=(0.7, 0.7, 0.68), obstacle=False)
        depth = float(np.clip(D / 2 - road / 2 - walk, 3.0, 12.0))
        tallest = max(tallest, _facade(b, 0.0, L, edge + side * walk, side, depth))
        x = rng.uniform(1.0, 6.0)
        while x < L - 3.0:  # parked cars
            if rng.random() < 0.6:
                _car(b, x, edge - side * rng.uniform(1.0, 1.3), rng.normal(0.0, 0.05))
            x += rng.uniform(5.0, 9.0)
        for x in np.arange(rng.uniform(2, 10), L - 2, rng.uniform(10.0, 25.0)):  # poles and signs
            px, py = x, edge + side * rng.uniform(0.4, 0.8)
            h = rng.uniform(3.0, 8.0)
            b.cylinder((px, py, h / 2), rng.uniform(0.05, 0.14), h, color=b.color((0.4, 0.4, 0.42), 0.1),
                       textureless=False)
            if rng.random() < 0.4:
                sign = (0.05, rng.uniform(0.5, 1.0), rng.uniform(0.5, 1.0))
                b.box((px, py, h - 0.5), sign, color=b.color(), obstacle=False)
        for x in np.arange(rng.uniform(3, 12), L - 3, rng.uniform(7.0, 16.0)):  # trees on the sidewalk
            if rng.random() < 0.7:
                _tree(b, x, edge + side * (walk - rng.uniform(0.6, 1.2)), b.aux.random() < b.cfg.sidewalk_tree_share)
    ys = np.concatenate(b.verts)[:, 1]  # buildings set back 6-16 m can stand beyond D: the ground reaches them all
    for side, far in ((-1, float(ys.min()) - 0.5), (1, float(ys.max()) + 0.5)):
        near = cy + side * (road / 2 + walk)  # the ground beyond the sidewalks (lawns, driveways), under every building
        if side * (far - near) > 0.1:
            b.box((L / 2, (near + far) / 2, 0.0), (L + 0.4, abs(far - near), 0.06),
                  color=b.color((0.33, 0.38, 0.22), 0.08), textureless=False, obstacle=False)
    return max(tallest, 6.0) + 4.0


_FAMILY_FN = {"street": _street, "rooms": _rooms, "corridors": _corridors, "halls": _halls, "warehouse": _warehouse}
_ASPECT = {"street": 2.0}  # length / width: a street is long (a KITTI view reaches 40 m)
_SIZE_RANGE = {"street": (25.0, 50.0), "rooms": (10.0, 30.0), "corridors": (15.0, 50.0), "halls": (12.0, 50.0),
               "warehouse": (12.0, 40.0)}


# ----------------------------------------------------------------------------------------------- free space

def _free_grid(b: _Builder, W: float, D: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rasterise obstacle footprints; return reachable free mask, clearance (m) and the grid origin."""
    origin = np.array([0.0, 0.0])
    nx, ny = int(np.ceil(W / GRID_RES)), int(np.ceil(D / GRID_RES))
    occ = np.zeros((nx, ny), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    gx = origin[0] + (np.arange(nx) + 0.5) * GRID_RES
    gy = origin[1] + (np.arange(ny) + 0.5) * GRID_RES
    for fp in b.footprints:
        if fp[0] == "cyl":
            _, cx, cy, r = fp
            ext = r
        else:
            _, cx, cy, hx, hy, yaw = fp
            ext = np.hypot(hx, hy)
        i0, i1 = np.searchsorted(gx, [cx - ext, cx + ext])
        j0, j1 = np.searchsorted(gy, [cy - ext, cy + ext])
        if i1 <= i0 or j1 <= j0:
            continue
        X, Y = np.meshgrid(gx[i0:i1] - cx, gy[j0:j1] - cy, indexing="ij")
        if fp[0] == "cyl":
            inside = X ** 2 + Y ** 2 <= r ** 2
        else:
            c, s = np.cos(yaw), np.sin(yaw)
            inside = (np.abs(c * X + s * Y) <= hx) & (np.abs(-s * X + c * Y) <= hy)
        occ[i0:i1, j0:j1] |= inside
    clearance = ndimage.distance_transform_edt(~occ) * GRID_RES
    free = clearance >= 0.45
    labels, n = ndimage.label(free)
    if n > 1:
        sizes = ndimage.sum(free, labels, index=np.arange(1, n + 1))
        free = labels == (1 + int(np.argmax(sizes)))
    return free, clearance, origin


def generate_scene(seed: int, family: str | None = None, cfg: SceneConfig | None = None) -> Scene:
    """Generate a deterministic indoor site from a seed (family chosen by the seed unless given)."""
    cfg = cfg or SceneConfig()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7]))
    family = family or FAMILIES[int(rng.integers(len(FAMILIES)))]
    if family not in _FAMILY_FN:
        raise ValueError(f"unknown scene family {family!r}; choose from {FAMILIES + OUTDOOR_FAMILIES}")
    lo, hi = _SIZE_RANGE[family]
    hi = min(hi, cfg.max_size)
    lo = min(max(lo, cfg.min_size), hi)
    W, D = rng.uniform(lo, hi), rng.uniform(lo, hi)
    W *= _ASPECT.get(family, 1.0)
    b = _Builder(rng, cfg, np.random.default_rng(np.random.SeedSequence([int(seed), 8])))
    H = _FAMILY_FN[family](b, W, D)
    mesh, flat, colors = b.mesh()
    free, clearance, origin = _free_grid(b, W, D)
    bounds = np.array([[-0.2, -0.2, -0.1], [W + 0.2, D + 0.2, H + 0.1]])
    log.debug("scene %d (%s): %.1f x %.1f x %.1f m, %d triangles, %.0f m2 free", seed, family, W, D, H,
              len(flat), free.sum() * GRID_RES ** 2)
    return Scene(mesh=mesh, family=family, seed=int(seed), bounds=bounds, textureless=flat, colors=colors,
                 free_grid=free, clearance=clearance, grid_origin=origin, ceiling=H)


def scene_from_mesh(mesh: o3d.geometry.TriangleMesh, textureless: np.ndarray | None = None, family: str = "custom",
                    seed: int = -1) -> Scene:
    """Wrap any legacy mesh as a Scene (free space: the whole footprint), e.g. for sensor tests."""
    n = len(mesh.triangles)
    flat = np.zeros(n, dtype=bool) if textureless is None else np.asarray(textureless, dtype=bool)
    bb = mesh.get_axis_aligned_bounding_box()
    lo, hi = np.asarray(bb.min_bound), np.asarray(bb.max_bound)
    shape = tuple(np.maximum(np.ceil((hi[:2] - lo[:2]) / GRID_RES).astype(int), 1))
    return Scene(mesh=mesh, family=family, seed=seed, bounds=np.stack([lo, hi]), textureless=flat,
                 colors=np.full((n, 3), 0.6), free_grid=np.ones(shape, dtype=bool), clearance=np.full(shape, 10.0),
                 grid_origin=lo[:2].copy())
