"""Procedural CAD-like parts in the spirit of T-LESS, with exact surface labels and symmetries.

Every part is a watertight triangle mesh in metres, built from a few primitives (convex
prisms, boxes, cylinders, frusta) combined with exact booleans (manifold3d). Each primitive
face is tagged at construction with the analytic surface it lies on (a plane or a cylinder),
and manifold3d carries these tags (``face_id``) through the booleans, so every output
triangle knows its surface without any fitting: labels are exact by construction. Analytically
identical surfaces coming from different primitives (two coplanar box tops, a boss and a bore
on the same axis and radius) are merged into one ``Surface``.

Model frames are centred on the bounding-box centre. Cylinders use enough segments that the
faceted mesh stays within 0.05 mm of the analytic cylinder, and a segment count that is a
multiple of 12, so that 2-, 4- and 6-fold symmetries of a part map the facets exactly.

Symmetries follow BOP: ``symmetries_discrete`` lists the non-identity rigid transforms (4x4,
metres) that map the part onto itself; when the part also has a continuous symmetry, it lists
only the extra discrete ones (e.g. the end-over-end flip of a tube), because BOP composes the
two. ``models_info()`` writes the BOP ``models_info.json`` entry in millimetres.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import manifold3d
import numpy as np
import trimesh
from scipy.spatial.distance import pdist

from stablepose.geometry import make_transform, rotation_about_axis

__all__ = [
    "Surface",
    "PartBuilder",
    "placement",
    "exact_rotation",
    "regular_polygon",
    "FLIP_X",
    "FLIP_Y",
    "Z_AXIS",
    "Part",
    "PART_NAMES",
    "PART_DESCRIPTIONS",
    "part_library",
    "make_part",
]

CYLINDER_TOLERANCE = 5e-5  # metres: max distance between a facet and its analytic cylinder


# --------------------------------------------------------------------------------------------
# Analytic surfaces
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Surface:
    """The analytic surface a mesh face lies on.

    Attributes:
        kind: ``"plane"``, ``"cylinder"`` or ``"other"`` (e.g. the cone of a chamfer).
        normal: plane only, (3,) unit outward normal; points ``x`` on it satisfy
            ``normal . x = offset``.
        offset: plane only, metres.
        point: cylinder only, (3,) a point on the axis, metres.
        direction: cylinder only, (3,) unit axis direction.
        radius: cylinder only, metres.
    """

    kind: str
    normal: np.ndarray | None = None
    offset: float | None = None
    point: np.ndarray | None = None
    direction: np.ndarray | None = None
    radius: float | None = None

    def __post_init__(self):
        if self.kind == "plane":
            n = np.asarray(self.normal, dtype=np.float64)
            if n.shape != (3,) or not np.isclose(np.linalg.norm(n), 1.0, atol=1e-9):
                raise ValueError(f"Surface.normal: expected a unit (3,) vector, found {n!r}")
            object.__setattr__(self, "normal", n)
            object.__setattr__(self, "offset", float(self.offset))
        elif self.kind == "cylinder":
            p = np.asarray(self.point, dtype=np.float64)
            a = np.asarray(self.direction, dtype=np.float64)
            if p.shape != (3,) or a.shape != (3,) or not np.isclose(np.linalg.norm(a), 1.0,
                                                                    atol=1e-9):
                raise ValueError(f"Surface: cylinder needs point (3,) and unit direction (3,), "
                                 f"found {p!r} and {a!r}")
            if not self.radius or self.radius <= 0:
                raise ValueError(f"Surface.radius: expected > 0, found {self.radius}")
            object.__setattr__(self, "point", p)
            object.__setattr__(self, "direction", a)
            object.__setattr__(self, "radius", float(self.radius))
        elif self.kind != "other":
            raise ValueError(f"Surface.kind: expected 'plane', 'cylinder' or 'other', "
                             f"found {self.kind!r}")

    def distance(self, points) -> np.ndarray:
        """Signed distance of points ``(N, 3)`` (metres) to the surface, ``(N,)`` metres.

        Plane: ``normal . x - offset`` (positive outside). Cylinder: distance to the axis minus
        the radius. ``other`` has no equation and raises ValueError.
        """
        x = np.asarray(points, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"points: expected shape (N, 3), found {x.shape}")
        if self.kind == "plane":
            return x @ self.normal - self.offset
        if self.kind == "cylinder":
            v = x - self.point
            radial = v - np.outer(v @ self.direction, self.direction)
            return np.linalg.norm(radial, axis=1) - self.radius
        raise ValueError("Surface.distance: a surface of kind 'other' has no equation")

    def transformed(self, T) -> Surface:
        """The same surface after the rigid motion ``T (4, 4)`` (``x -> R x + t``)."""
        R, t = np.asarray(T, dtype=np.float64)[:3, :3], np.asarray(T, dtype=np.float64)[:3, 3]
        if self.kind == "plane":
            n = R @ self.normal
            return Surface("plane", normal=n, offset=self.offset + float(n @ t))
        if self.kind == "cylinder":
            return Surface("cylinder", point=R @ self.point + t, direction=R @ self.direction,
                           radius=self.radius)
        return self

    def same_as(self, other: Surface, tol: float = 1e-7) -> bool:
        """True if both describe the same oriented plane or the same cylinder (``tol`` metres)."""
        if self.kind != other.kind or self.kind == "other":
            return False
        if self.kind == "plane":
            return bool(np.allclose(self.normal, other.normal, atol=1e-9)
                        and abs(self.offset - other.offset) < tol)
        parallel = abs(abs(self.direction @ other.direction) - 1.0) < 1e-9
        on_axis = abs(self.distance(other.point[None])[0] + self.radius) < tol
        return bool(parallel and on_axis and abs(self.radius - other.radius) < tol)


# --------------------------------------------------------------------------------------------
# Parts
# --------------------------------------------------------------------------------------------

@dataclass
class Part:
    """A rigid object: mesh, per-face analytic surfaces and symmetries.

    Attributes:
        name: short identifier, e.g. ``"hex_nut"``.
        obj_id: BOP object id, 1-based.
        mesh: the surface in metres, model frame.
        surfaces: the analytic surfaces the faces lie on.
        face_surface: (F,) int, index into ``surfaces`` for each mesh face.
        symmetries_discrete: non-identity (4, 4) transforms mapping the part onto itself,
            metres (BOP meaning: only those not generated by the continuous symmetry).
        symmetries_continuous: list of ``dict(axis=(3,) unit, offset=(3,) metres)``, rotations
            by any angle about the axis through ``offset``.
    """

    name: str
    obj_id: int
    mesh: trimesh.Trimesh
    surfaces: list[Surface]
    face_surface: np.ndarray
    symmetries_discrete: list[np.ndarray] = field(default_factory=list)
    symmetries_continuous: list[dict] = field(default_factory=list)

    def __post_init__(self):
        fs = np.asarray(self.face_surface)
        n_faces = len(self.mesh.faces)
        if fs.shape != (n_faces,) or not np.issubdtype(fs.dtype, np.integer):
            raise ValueError(f"Part {self.name!r}: face_surface must be an integer array of "
                             f"shape ({n_faces},), found {fs.dtype} {fs.shape}")
        if n_faces and (fs.min() < 0 or fs.max() >= len(self.surfaces)):
            raise ValueError(f"Part {self.name!r}: face_surface values must index the "
                             f"{len(self.surfaces)} surfaces, found range "
                             f"[{fs.min()}, {fs.max()}]")
        self.face_surface = fs.astype(np.int64)
        self.obj_id = int(self.obj_id)
        if self.obj_id < 1:
            raise ValueError(f"Part {self.name!r}: obj_id must be >= 1, found {self.obj_id}")
        sym = []
        for i, S in enumerate(self.symmetries_discrete):
            S = np.asarray(S, dtype=np.float64)
            if S.shape != (4, 4):
                raise ValueError(f"Part {self.name!r}: symmetries_discrete[{i}] must be (4, 4), "
                                 f"found {S.shape}")
            sym.append(S)
        self.symmetries_discrete = sym
        cont = []
        for i, c in enumerate(self.symmetries_continuous):
            axis = np.asarray(c["axis"], dtype=np.float64)
            offset = np.asarray(c.get("offset", np.zeros(3)), dtype=np.float64)
            if axis.shape != (3,) or offset.shape != (3,) or np.linalg.norm(axis) < 1e-12:
                raise ValueError(f"Part {self.name!r}: symmetries_continuous[{i}] needs a "
                                 f"non-zero axis (3,) and offset (3,), found {c!r}")
            cont.append(dict(axis=axis / np.linalg.norm(axis), offset=offset))
        self.symmetries_continuous = cont

    @classmethod
    def from_mesh(cls, mesh: trimesh.Trimesh, obj_id: int, name: str,
                  symmetries_discrete=(), symmetries_continuous=()) -> Part:
        """Wrap any mesh (metres, its own model frame, e.g. a BOP model) as a Part.

        All faces get one surface of kind ``"other"``. The mesh is used as given: it is not
        re-centred, because poses refer to its model frame.
        """
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"mesh: expected a non-empty trimesh.Trimesh, found {mesh!r}")
        return cls(name=name, obj_id=obj_id, mesh=mesh, surfaces=[Surface("other")],
                   face_surface=np.zeros(len(mesh.faces), dtype=np.int64),
                   symmetries_discrete=list(symmetries_discrete),
                   symmetries_continuous=list(symmetries_continuous))

    @property
    def symmetry_class(self) -> str:
        """``"continuous"`` if any continuous symmetry, else ``"discrete"`` if any, else
        ``"none"``."""
        if self.symmetries_continuous:
            return "continuous"
        return "discrete" if self.symmetries_discrete else "none"

    @functools.cached_property
    def diameter(self) -> float:
        """Largest distance between two vertices, metres (BOP's definition)."""
        hull = self.mesh.convex_hull.vertices if len(self.mesh.vertices) > 3 else self.mesh.vertices
        return float(pdist(np.asarray(hull)).max())

    def models_info(self) -> dict:
        """The BOP ``models_info.json`` entry of this part, in millimetres."""
        lo, hi = self.mesh.bounds * 1000.0
        info = {"diameter": self.diameter * 1000.0,
                "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
                "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]),
                "size_z": float(hi[2] - lo[2])}
        if self.symmetries_discrete:
            mm = []
            for S in self.symmetries_discrete:
                S = S.copy()
                S[:3, 3] *= 1000.0
                mm.append([float(v) for v in S.ravel()])
            info["symmetries_discrete"] = mm
        if self.symmetries_continuous:
            info["symmetries_continuous"] = [
                {"axis": [float(v) for v in c["axis"]],
                 "offset": [float(v) * 1000.0 for v in c["offset"]]}
                for c in self.symmetries_continuous]
        return info


# --------------------------------------------------------------------------------------------
# Construction: primitives tagged with their surfaces, combined by exact booleans
# --------------------------------------------------------------------------------------------

def _segments(radius: float) -> int:
    """Segments for a cylinder: sagitta below CYLINDER_TOLERANCE, a multiple of 12, >= 72."""
    needed = math.pi / math.acos(1.0 - min(CYLINDER_TOLERANCE / radius, 1.0))
    return max(72, 12 * math.ceil(needed / 12))


def placement(axis: str = "z", t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Placement of a primitive whose local z axis becomes ``axis`` ('x', 'y' or 'z')."""
    R = {"z": np.eye(3),
         "x": rotation_about_axis([0, 1, 0], math.pi / 2),
         "y": rotation_about_axis([1, 0, 0], -math.pi / 2)}[axis]
    return make_transform(R, t)


class PartBuilder:
    """Makes primitives as manifold3d solids whose triangles carry global surface indices.

    The library parts and the procedural categories (:mod:`stablepose.data.categories`) are
    built with it: each primitive records its exact surfaces, so that the booleans of the
    solids keep every triangle's surface label.
    """

    def __init__(self):
        self.surfaces: list[Surface] = []

    def _solid(self, vertices, triangles, labels, surfaces, T) -> manifold3d.Manifold:
        T = np.asarray(T, dtype=np.float64)
        first = len(self.surfaces)
        self.surfaces += [s.transformed(T) for s in surfaces]
        v = np.asarray(vertices, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
        mesh = manifold3d.Mesh64(vert_properties=np.ascontiguousarray(v),
                                 tri_verts=np.ascontiguousarray(triangles, dtype=np.uint64),
                                 face_id=np.asarray(labels, dtype=np.uint64) + first)
        solid = manifold3d.Manifold(mesh)
        if solid.status() != manifold3d.Error.NoError:
            raise RuntimeError(f"primitive is not a valid solid: {solid.status()}")
        return solid

    def prism(self, polygon, z0: float, z1: float, T=None) -> manifold3d.Manifold:
        """Convex polygon ``(k, 2)`` (counter-clockwise, local xy) extruded from z0 to z1."""
        p = np.asarray(polygon, dtype=np.float64)
        k = len(p)
        edges = np.roll(p, -1, axis=0) - p
        if np.any(edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1]
                  - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0] <= 0):
            raise ValueError("prism: polygon must be convex and counter-clockwise")
        verts = np.concatenate([np.c_[p, np.full(k, z0)], np.c_[p, np.full(k, z1)]])
        i = np.arange(k)
        j = (i + 1) % k
        sides = np.concatenate([np.c_[i, j, k + j], np.c_[i, k + j, k + i]])
        fan = np.arange(1, k - 1)
        bottom = np.c_[np.zeros(k - 2, int), fan + 1, fan]
        top = np.c_[np.full(k - 2, k), k + fan, k + fan + 1]
        tris = np.concatenate([sides, bottom, top])
        labels = np.concatenate([i, i, np.full(k - 2, k), np.full(k - 2, k + 1)])
        normals = np.c_[edges[:, 1], -edges[:, 0], np.zeros(k)]
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        surfaces = [Surface("plane", normal=n, offset=float(n @ np.r_[q, 0.0]))
                    for n, q in zip(normals, p, strict=True)]
        surfaces += [Surface("plane", normal=np.array([0.0, 0.0, -1.0]), offset=-z0),
                     Surface("plane", normal=np.array([0.0, 0.0, 1.0]), offset=z1)]
        return self._solid(verts, tris, labels, surfaces, np.eye(4) if T is None else T)

    def box(self, size, center=(0.0, 0.0, 0.0)) -> manifold3d.Manifold:
        """Axis-aligned box of ``size (3,)`` metres centred at ``center``."""
        sx, sy, sz = np.asarray(size, dtype=np.float64) / 2.0
        rect = [(-sx, -sy), (sx, -sy), (sx, sy), (-sx, sy)]
        return self.prism(rect, -sz, sz, make_transform(np.eye(3), center))

    def cylinder(self, radius: float, z0: float, z1: float, T=None,
                 radius_top: float | None = None) -> manifold3d.Manifold:
        """Cylinder (or frustum if ``radius_top`` differs) about local z from z0 to z1."""
        r1 = radius if radius_top is None else radius_top
        n = _segments(max(radius, r1))
        theta = 2.0 * math.pi * np.arange(n) / n
        ring = np.c_[np.cos(theta), np.sin(theta)]
        verts = np.concatenate([np.c_[radius * ring, np.full(n, z0)],
                                np.c_[r1 * ring, np.full(n, z1)],
                                [[0.0, 0.0, z0], [0.0, 0.0, z1]]])
        i = np.arange(n)
        j = (i + 1) % n
        tris = np.concatenate([np.c_[i, j, n + j], np.c_[i, n + j, n + i],
                               np.c_[np.full(n, 2 * n), j, i],
                               np.c_[np.full(n, 2 * n + 1), n + i, n + j]])
        labels = np.repeat([0, 0, 1, 2], n)
        side = (Surface("cylinder", point=np.zeros(3), direction=np.array([0.0, 0.0, 1.0]),
                        radius=radius) if r1 == radius else Surface("other"))
        surfaces = [side, Surface("plane", normal=np.array([0.0, 0.0, -1.0]), offset=-z0),
                    Surface("plane", normal=np.array([0.0, 0.0, 1.0]), offset=z1)]
        return self._solid(verts, tris, labels, surfaces, np.eye(4) if T is None else T)

    def tube(self, r_out: float, r_in: float, z0: float, z1: float, T=None):
        """Hollow cylinder; the bore is extended past both ends so no faces coincide."""
        pad = 0.001
        return self.cylinder(r_out, z0, z1, T) - self.cylinder(r_in, z0 - pad, z1 + pad, T)

    def finish(self, solid: manifold3d.Manifold, name: str, obj_id: int, discrete=(),
               continuous_axis=None) -> Part:
        """Turn the solid into a Part: centre it, merge equal surfaces, attach symmetries.

        Args:
            discrete: rotation matrices (3, 3) about the bounding-box centre. Without a
                continuous symmetry they generate the group, whose non-identity elements are
                listed; with one they are listed as given (BOP composes them).
            continuous_axis: (3,) axis through the bounding-box centre, or None.
        """
        out = solid.to_mesh64()
        vertices = np.asarray(out.vert_properties, dtype=np.float64)[:, :3]
        faces = np.asarray(out.tri_verts, dtype=np.int64)
        labels = np.asarray(out.face_id, dtype=np.int64)
        center = vertices.min(axis=0) + (vertices.max(axis=0) - vertices.min(axis=0)) / 2.0
        shift = make_transform(np.eye(3), -center)
        mesh = trimesh.Trimesh(vertices - center, faces, process=False)
        if not mesh.is_watertight:
            raise RuntimeError(f"part {name!r}: boolean result is not watertight")

        surfaces: list[Surface] = []
        remap = np.full(len(self.surfaces), -1, dtype=np.int64)  # builder index -> part index
        for old in np.unique(labels):
            s = self.surfaces[old].transformed(shift)
            if s.kind == "plane" and mesh.face_normals[labels == old].sum(axis=0) @ s.normal < 0:
                # A face of a subtracted primitive: the solid lies on the other side.
                s = Surface("plane", normal=-s.normal, offset=-s.offset)
            match = next((k for k, u in enumerate(surfaces) if u.same_as(s)), None)
            if match is None:
                surfaces.append(s)
                match = len(surfaces) - 1
            remap[old] = match
        face_surface = remap[labels]

        rotations = [np.asarray(R, dtype=np.float64) for R in discrete]
        if continuous_axis is None:
            rotations = _group_closure(rotations)
        continuous = [] if continuous_axis is None else [
            dict(axis=np.asarray(continuous_axis, dtype=np.float64), offset=np.zeros(3))]
        return Part(name=name, obj_id=obj_id, mesh=mesh, surfaces=surfaces,
                    face_surface=face_surface,
                    symmetries_discrete=[make_transform(R, np.zeros(3)) for R in rotations],
                    symmetries_continuous=continuous)


def _group_closure(generators: list[np.ndarray]) -> list[np.ndarray]:
    """All non-identity products of the generator rotations (a finite group), in a stable order."""
    group = [np.eye(3)]
    frontier = list(group)
    while frontier:
        new = []
        for A in frontier:
            for G in generators:
                C = np.round(G @ A, 12)
                if not any(np.allclose(C, B, atol=1e-9) for B in group + new):
                    new.append(C)
        group += new
        frontier = new
    return group[1:]


def exact_rotation(axis, degrees: float) -> np.ndarray:
    """(3, 3) rotation by ``degrees`` about ``axis``, rounded to 1e-15 so that quarter and half
    turns are exact (a symmetry must map vertices onto vertices), with no ``-0.0``."""
    return np.round(rotation_about_axis(axis, math.radians(degrees)), 15) + 0.0  # no -0.0


FLIP_X = exact_rotation([1, 0, 0], 180)  # the half turns of parts symmetric end to end
FLIP_Y = exact_rotation([0, 1, 0], 180)
Z_AXIS = np.array([0.0, 0.0, 1.0])        # the axis of every turned part


def regular_polygon(k: int, circumradius: float) -> np.ndarray:
    """(k, 2) vertices of a regular k-gon, counter-clockwise, the first on the +x axis."""
    theta = 2.0 * math.pi * np.arange(k) / k
    return circumradius * np.c_[np.cos(theta), np.sin(theta)]


# Each builder returns (solid, discrete generators, continuous axis). Dimensions in metres.

def _flanged_cylinder(b: PartBuilder):
    return b.cylinder(0.02, 0.0, 0.07) + b.cylinder(0.04, 0.0, 0.012), [], Z_AXIS


def _stepped_cylinder(b: PartBuilder):
    solid = b.cylinder(0.03, -0.02, 0.02) + b.cylinder(0.018, -0.045, 0.045)
    return solid, [FLIP_X], Z_AXIS


def _tube(b: PartBuilder):
    return b.tube(0.025, 0.019, -0.05, 0.05), [FLIP_X], Z_AXIS


def _plug(b: PartBuilder):
    solid = (b.cylinder(0.028, 0.0, 0.015) + b.cylinder(0.016, 0.01, 0.06)
             + b.cylinder(0.016, 0.06, 0.066, radius_top=0.011))
    return solid, [], Z_AXIS


def _pulley(b: PartBuilder):
    groove = b.tube(0.06, 0.036, -0.005, 0.005)
    solid = b.cylinder(0.045, -0.015, 0.015) - groove - b.cylinder(0.008, -0.02, 0.02)
    return solid, [FLIP_X], Z_AXIS


def _hex_nut(b: PartBuilder):
    hexagon = regular_polygon(6, 0.025 / math.cos(math.pi / 6))
    solid = b.prism(hexagon, -0.011, 0.011) - b.cylinder(0.0125, -0.02, 0.02)
    return solid, [exact_rotation(Z_AXIS, 60), FLIP_X], None


def _hex_standoff(b: PartBuilder):
    hexagon = regular_polygon(6, 0.015 / math.cos(math.pi / 6))
    solid = (b.prism(hexagon, -0.025, 0.025) + b.cylinder(0.008, 0.02, 0.045)
             - b.cylinder(0.006, -0.03, -0.005))
    return solid, [exact_rotation(Z_AXIS, 60)], None


def _square_flange(b: PartBuilder):
    solid = b.box((0.09, 0.09, 0.012), (0, 0, 0.006)) + b.cylinder(0.022, 0.006, 0.047)
    solid -= b.cylinder(0.012, -0.01, 0.06)
    for x, y in [(0.032, 0.032), (-0.032, 0.032), (-0.032, -0.032), (0.032, -0.032)]:
        solid -= b.cylinder(0.0055, -0.01, 0.02, placement("z", (x, y, 0.0)))
    return solid, [exact_rotation(Z_AXIS, 90)], None


def _block_with_bore(b: PartBuilder):
    solid = (b.box((0.10, 0.06, 0.04)) - b.cylinder(0.012, -0.03, 0.03)
             - b.cylinder(0.006, -0.04, 0.04, placement("y")))
    return solid, [FLIP_X, FLIP_Y], None


def _t_connector(b: PartBuilder):
    outer = b.cylinder(0.016, -0.06, 0.06, placement("x")) + b.cylinder(0.014, 0.0, 0.05)
    bore = b.cylinder(0.010, -0.07, 0.07, placement("x")) + b.cylinder(0.009, 0.0, 0.06)
    return outer - bore, [exact_rotation(Z_AXIS, 180)], None


def _slotted_plate(b: PartBuilder):
    solid = b.box((0.12, 0.05, 0.008))
    for x in (-0.04, 0.04):
        solid += b.cylinder(0.008, 0.0, 0.019, placement("z", (x, 0.0, 0.0)))
    solid -= b.box((0.03, 0.01, 0.03))
    return solid, [exact_rotation(Z_AXIS, 180)], None


def _l_bracket(b: PartBuilder):
    solid = b.box((0.09, 0.05, 0.008), (0.045, 0.0, 0.004)) + b.box((0.008, 0.05, 0.06),
                                                                    (0.004, 0.0, 0.03))
    solid -= b.cylinder(0.005, -0.01, 0.02, placement("z", (0.06, 0.0, 0.0)))
    solid -= b.cylinder(0.007, -0.01, 0.02, placement("x", (0.0, 0.0, 0.038)))
    return solid, [], None


def _stepped_block(b: PartBuilder):
    solid = b.box((0.08, 0.05, 0.04)) - b.box((0.05, 0.07, 0.03), (0.025, 0.0, 0.02))
    solid -= b.cylinder(0.007, -0.03, 0.03, placement("z", (-0.02, 0.01, 0.0)))
    return solid, [], None


def _pillow_block(b: PartBuilder):
    solid = b.box((0.10, 0.04, 0.012), (0.0, 0.0, 0.006)) + b.box((0.05, 0.04, 0.045),
                                                                  (-0.015, 0.0, 0.0225))
    solid -= b.cylinder(0.012, -0.03, 0.03, placement("y", (-0.015, 0.0, 0.028)))
    solid -= b.cylinder(0.0045, -0.01, 0.02, placement("z", (0.037, 0.0, 0.0)))
    return solid, [], None


def _d_shaft(b: PartBuilder):
    solid = b.cylinder(0.012, 0.0, 0.062) + b.cylinder(0.018, 0.06, 0.08)
    solid -= b.box((0.02, 0.04, 0.05), (0.018, 0.0, 0.02))
    return solid, [], None


def _housing(b: PartBuilder):
    solid = b.box((0.08, 0.06, 0.04)) - b.box((0.066, 0.046, 0.04), (0.0, 0.0, 0.01))
    solid += b.cylinder(0.01, 0.035, 0.055, placement("x", (0.0, 0.0, 0.0)))
    solid -= b.cylinder(0.006, 0.02, 0.06, placement("x"))
    solid -= b.cylinder(0.005, -0.04, -0.02, placement("y", (0.02, 0.0, 0.005)))
    return solid, [], None


_BUILDERS = {
    "flanged_cylinder": _flanged_cylinder,
    "stepped_cylinder": _stepped_cylinder,
    "tube": _tube,
    "plug": _plug,
    "pulley": _pulley,
    "hex_nut": _hex_nut,
    "hex_standoff": _hex_standoff,
    "square_flange": _square_flange,
    "block_with_bore": _block_with_bore,
    "t_connector": _t_connector,
    "slotted_plate": _slotted_plate,
    "l_bracket": _l_bracket,
    "stepped_block": _stepped_block,
    "pillow_block": _pillow_block,
    "d_shaft": _d_shaft,
    "housing": _housing,
}

#: Names of the library parts, in ``obj_id`` order (obj_id = position + 1).
PART_NAMES: tuple[str, ...] = tuple(_BUILDERS)

#: One line per part: what it looks like (dimensions in mm) and its symmetry.
PART_DESCRIPTIONS = {
    "flanged_cylinder": "shaft r20 x 70 mm on a r40 x 12 mm flange; continuous about z",
    "stepped_cylinder": "r30 x 40 mm collar between two r18 mm ends, 90 mm long; continuous "
                        "about z plus the end-over-end flip",
    "tube": "pipe r25/r19 x 100 mm; continuous about z plus flip",
    "plug": "r28 x 15 mm head, r16 mm shaft, 6 mm conical chamfer ('other' surface); "
            "continuous about z",
    "pulley": "r45 x 30 mm disc with a 10 mm groove to r36 and an r8 bore; continuous plus flip",
    "hex_nut": "hex 50 mm across flats x 22 mm with an r12.5 bore; 6-fold plus flips (D6)",
    "hex_standoff": "hex 30 mm across flats x 50 mm, r8 stud on top, blind r6 bore below; "
                    "6-fold (C6)",
    "square_flange": "90 x 90 x 12 mm plate, r22 boss rising 35 mm, r12 bore, 4 corner "
                     "holes; 4-fold (C4)",
    "block_with_bore": "100 x 60 x 40 mm block, r12 bore along z, r6 cross hole along y; "
                       "three 2-fold axes (D2)",
    "t_connector": "pipe tee: r16/r10 run 120 mm, r14/r9 branch 50 mm; 2-fold about z",
    "slotted_plate": "120 x 50 x 8 mm plate with two r8 bosses and a 30 x 10 mm slot; "
                     "2-fold about z",
    "l_bracket": "L bracket 90 x 60 mm legs, 8 mm thick, one hole in each leg; asymmetric",
    "stepped_block": "80 x 50 x 40 mm block with a 40 x 15 mm step cut and an off-centre "
                     "hole; asymmetric",
    "pillow_block": "100 mm base with an offset 50 x 45 mm upright, r12 cross bore and one "
                    "mounting hole; asymmetric",
    "d_shaft": "r12 shaft with a D-flat and an r18 x 20 mm head; asymmetric",
    "housing": "open 80 x 60 x 40 mm box with a side boss with bore and a wall hole; asymmetric",
}


@functools.lru_cache(maxsize=1)
def _library() -> tuple[Part, ...]:
    parts = []
    for obj_id, (name, build) in enumerate(_BUILDERS.items(), start=1):
        builder = PartBuilder()
        solid, discrete, axis = build(builder)
        parts.append(builder.finish(solid, name, obj_id, discrete, axis))
    return tuple(parts)


def part_library() -> list[Part]:
    """The library parts, ``obj_id`` 1..N in ``PART_NAMES`` order (built once, then cached).

    The Parts are shared between calls: treat them as read-only.
    """
    return list(_library())


def make_part(name: str) -> Part:
    """The library part called ``name`` (one of ``PART_NAMES``)."""
    if name not in _BUILDERS:
        raise ValueError(f"make_part: unknown part {name!r}; expected one of {PART_NAMES}")
    return _library()[PART_NAMES.index(name)]
