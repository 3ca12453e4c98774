"""Planes and cylinders in a point cloud without image structure: iterative RANSAC.

For clouds that are not an ``(H, W)`` grid (fused scans, model point clouds). Each round
draws many hypotheses at once and keeps the one with the most inliers:

- plane: three points -> their plane;
- cylinder: two points with normals -> axis ``n1 x n2``; the axis passes through the point
  where the two normal lines meet in the plane perpendicular to the axis; the radius is the
  distance of the first point from it.

A point is an inlier if it is within ``distance`` of the model and its normal agrees with
the model normal (``|cos| >= normal_cos``). The winner's inliers are reduced to their largest
connected piece (points closer than ``cluster_radius``), refit by least squares, and removed;
rounds go on until no model gathers ``min_points``. All hypotheses are drawn from one
seeded generator, so a seed fixes the result. Open3D's ``segment_plane`` does the plane half
of this (used by the benchmark as a peer); this version also finds cylinders and is
deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from stablepose.checks import integer, positive
from stablepose.geometry import perpendicular_basis
from stablepose.patches.types import Patch, cylinder_distance, cylinder_normals, plane_distance

__all__ = ["RansacParams", "extract_patches_unorganized"]


@dataclass(frozen=True)
class RansacParams:
    """Parameters of :func:`extract_patches_unorganized`. Lengths in metres.

    Attributes:
        distance: inlier distance to the model (2 mm suits Kinect-class depth at ~0.7 m).
        normal_cos: inlier normals must agree with the model's to this |cosine| (25 deg).
        min_points: a model needs this many inliers to become a patch.
        hypotheses: hypotheses per kind and round.
        max_patches: stop after this many patches.
        kinds: which models to try, a subset of ("plane", "cylinder").
        min_radius, max_radius: plausible cylinder radii.
        cluster_radius: inliers closer than this are connected; only the largest connected
            piece is kept (None: 3 x the median nearest-neighbour spacing).
        score_points: hypotheses are scored on a random subset of at most this many points
            (the winner's inliers are then found among all points).
        cylinder_margin: a cylinder replaces the round's best plane only with this many
            times its inliers.
    """

    distance: float = 0.002
    normal_cos: float = float(np.cos(np.deg2rad(25.0)))
    min_points: int = 100
    hypotheses: int = 256
    max_patches: int = 20
    kinds: tuple[str, ...] = ("plane", "cylinder")
    min_radius: float = 0.003
    max_radius: float = 0.5
    cluster_radius: float | None = None
    score_points: int = 2000
    cylinder_margin: float = 1.2

    def __post_init__(self):
        for name, least in (("min_points", 3), ("hypotheses", 1), ("max_patches", 1),
                            ("score_points", 3)):
            integer(getattr(self, name), f"RansacParams.{name}", least)
        for name in ("distance", "min_radius", "max_radius", "cylinder_margin"):
            positive(getattr(self, name), f"RansacParams.{name}")
        if self.cluster_radius is not None:
            positive(self.cluster_radius, "RansacParams.cluster_radius")
        if not 0 <= self.normal_cos <= 1:
            raise ValueError(f"RansacParams.normal_cos: expected a cosine in [0, 1] (0: no "
                             f"normal test), found {self.normal_cos}")
        if not self.kinds or not set(self.kinds) <= {"plane", "cylinder"}:
            raise ValueError(f"RansacParams.kinds: expected a non-empty subset of "
                             f"('plane', 'cylinder'), found {self.kinds!r}")


def _plane_hypotheses(p: np.ndarray, rng: np.random.Generator, h: int):
    idx = rng.integers(0, len(p), size=(h, 3))
    a, b, c = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1)
    ok = length > 1e-12
    n = n[ok] / length[ok, None]
    return n, np.sum(n * a[ok], axis=1)


def _cylinder_hypotheses(p: np.ndarray, nrm: np.ndarray, rng: np.random.Generator, h: int,
                         params: RansacParams):
    idx = rng.integers(0, len(p), size=(h, 2))
    p1, p2, n1, n2 = p[idx[:, 0]], p[idx[:, 1]], nrm[idx[:, 0]], nrm[idx[:, 1]]
    axis = np.cross(n1, n2)
    length = np.linalg.norm(axis, axis=1)
    ok = length > 0.05  # normals at least ~3 deg apart
    axis, p1, p2, n1, n2 = axis[ok] / length[ok, None], p1[ok], p2[ok], n1[ok], n2[ok]
    # Lines p1 + s n1 and p2 + t n2, projected onto the plane normal to the axis, meet at
    # the axis: solve [n1 -n2] [s t]^T = (p2 - p1) in least squares (2x2 normal equations).
    d = p2 - p1
    a11, a12, a22 = np.sum(n1 * n1, 1), -np.sum(n1 * n2, 1), np.sum(n2 * n2, 1)
    b1, b2 = np.sum(n1 * d, 1), -np.sum(n2 * d, 1)
    det = a11 * a22 - a12**2
    good = np.abs(det) > 1e-9
    s = (b1 * a22 - a12 * b2)[good] / det[good]
    centre = p1[good] + s[:, None] * n1[good]
    axis, p1 = axis[good], p1[good]
    radial = (p1 - centre) - np.sum((p1 - centre) * axis, 1)[:, None] * axis
    radius = np.linalg.norm(radial, axis=1)
    keep = (radius >= params.min_radius) & (radius <= params.max_radius)
    return centre[keep], axis[keep], radius[keep]


def _count(dist: np.ndarray, cos: np.ndarray, params: RansacParams) -> np.ndarray:
    return np.sum((dist <= params.distance) & (np.abs(cos) >= params.normal_cos), axis=1)


def _best_model(p: np.ndarray, nrm: np.ndarray, rng: np.random.Generator, params: RansacParams):
    """The hypothesis with the most inliers: (kind, model dict, inlier mask) or None."""
    best = (0, None, None)
    full_p, full_n = p, nrm
    if len(p) > params.score_points:
        sub = rng.choice(len(p), params.score_points, replace=False)
        p, nrm = p[sub], nrm[sub]
    if "plane" in params.kinds and len(p) >= 3:
        n, off = _plane_hypotheses(p, rng, params.hypotheses)
        if len(n):
            dist = np.abs(n @ p.T - off[:, None])
            cnt = _count(dist, n @ nrm.T, params)
            i = int(np.argmax(cnt))
            if cnt[i] > best[0]:
                best = (int(cnt[i]), "plane", dict(normal=n[i], offset=float(off[i])))
    if "cylinder" in params.kinds and len(p) >= 2:
        c, a, r = _cylinder_hypotheses(p, nrm, rng, params.hypotheses, params)
        if len(c):
            v = p[None] - c[:, None]                                   # (H, N, 3)
            radial = v - np.sum(v * a[:, None], axis=2)[..., None] * a[:, None]
            rn = np.linalg.norm(radial, axis=2)
            cos = np.sum(radial * nrm[None], axis=2) / np.maximum(rn, 1e-12)
            cnt = _count(np.abs(rn - r[:, None]), cos, params)
            i = int(np.argmax(cnt))
            # A huge-radius cylinder explains a plane as well: planes win unless clearly beaten.
            if cnt[i] > params.cylinder_margin * best[0]:
                best = (int(cnt[i]), "cylinder", dict(axis_point=c[i], axis_dir=a[i],
                                                      radius=float(r[i])))
    if best[1] is None:
        return None
    kind, model = best[1], best[2]
    return kind, model, _inliers(kind, model, full_p, full_n, params)


def _inliers(kind: str, model: dict, p: np.ndarray, nrm: np.ndarray,
             params: RansacParams) -> np.ndarray:
    if kind == "plane":
        dist = plane_distance(p, model["normal"], model["offset"])
        cos = nrm @ model["normal"]
    else:
        dist = cylinder_distance(p, model["axis_point"], model["axis_dir"], model["radius"])
        cos = np.sum(cylinder_normals(p, model["axis_point"], model["axis_dir"]) * nrm, axis=1)
    return (dist <= params.distance) & (np.abs(cos) >= params.normal_cos)


def _largest_piece(p: np.ndarray, radius: float) -> np.ndarray:
    pairs = cKDTree(p).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])),
                       shape=(len(p), len(p)))
    labels = connected_components(graph, directed=False)[1]
    return labels == np.argmax(np.bincount(labels))


def _refit(kind: str, model: dict, p: np.ndarray) -> dict:
    if kind == "plane":
        m = p.mean(axis=0)
        n = np.linalg.eigh((p - m).T @ (p - m))[1][:, 0]
        n = -n if n @ m > 0 else n
        return dict(normal=n, offset=float(n @ m))
    a, d = model["axis_point"], model["axis_dir"]
    e1, e2 = perpendicular_basis(d)
    uv = np.stack([(p - a) @ e1, (p - a) @ e2], axis=1)
    A = np.concatenate([2.0 * uv, np.ones((len(uv), 1))], axis=1)
    sol = np.linalg.lstsq(A, np.sum(uv**2, axis=1), rcond=None)[0]
    r = float(np.sqrt(max(sol[2] + sol[:2] @ sol[:2], 0.0)))
    h = float(np.mean((p - a) @ d))
    d = d if d[np.argmax(np.abs(d))] >= 0 else -d
    return dict(axis_point=a + sol[0] * e1 + sol[1] * e2 + h * d, axis_dir=d, radius=r)


def extract_patches_unorganized(points, normals=None, params: RansacParams | None = None,
                                seed=0) -> list[Patch]:
    """Planes and cylinders of an unorganized cloud by iterative RANSAC.

    Args:
        points: (N, 3) float, metres.
        normals: (N, 3) float normals of any length (they are normalised), or None to
            estimate them with Open3D (30 nearest neighbours, oriented towards the origin,
            i.e. the camera).
        params: :class:`RansacParams`; None for the defaults.
        seed: seed or ``np.random.Generator`` for the hypotheses.

    Returns:
        Patches, largest first; ``pixels`` are indices into ``points``. Points with a
        non-finite coordinate or a non-finite or zero normal are skipped. Empty when fewer than
        ``params.min_points`` usable points remain.
    """
    params = params or RansacParams()
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), found {p.shape}")
    if normals is None:
        import open3d as o3d  # only needed here

        ok = np.isfinite(p).all(axis=1)
        nrm = np.full(p.shape, np.nan)
        if ok.sum() >= 3:
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[ok]))
            pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
            pcd.orient_normals_towards_camera_location(np.zeros(3))
            nrm[ok] = np.asarray(pcd.normals)
    else:
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != p.shape:
            raise ValueError(f"normals: expected shape {p.shape} (as points), found {nrm.shape}")
        with np.errstate(invalid="ignore"):
            length = np.linalg.norm(nrm, axis=1, keepdims=True)
            # Unit normals: the angle tests compare dot products with cosines.
            nrm = np.where(length > 1e-12, nrm / np.where(length > 0, length, 1.0), np.nan)
    rng = np.random.default_rng(seed)
    remaining = np.flatnonzero(np.isfinite(p).all(axis=1) & np.isfinite(nrm).all(axis=1))
    if remaining.size < params.min_points:
        return []
    spacing = params.cluster_radius
    if spacing is None:
        d, _ = cKDTree(p[remaining]).query(p[remaining], k=2)
        spacing = 3.0 * float(np.median(d[:, 1]))
    patches = []
    while remaining.size >= params.min_points and len(patches) < params.max_patches:
        found = _best_model(p[remaining], nrm[remaining], rng, params)
        if found is None:
            break
        kind, model, inl = found
        if inl.sum() < params.min_points:
            break
        piece = np.flatnonzero(inl)[_largest_piece(p[remaining[inl]], spacing)]
        model = _refit(kind, model, p[remaining[piece]])
        # Inliers of the refit model within the piece's neighbourhood become the patch.
        inl = _inliers(kind, model, p[remaining], nrm[remaining], params)
        if inl.sum() >= params.min_points:
            inl[np.flatnonzero(inl)[~_largest_piece(p[remaining[inl]], spacing)]] = False
        if inl.sum() < params.min_points:
            remaining = np.delete(remaining, piece)  # a fragment: drop it and go on
            continue
        idx = remaining[inl]
        pts = p[idx]
        if kind == "plane":
            normals_out = np.broadcast_to(model["normal"], pts.shape)
            rms = float(np.sqrt(np.mean(plane_distance(pts, model["normal"], model["offset"])**2)))
        else:
            normals_out = cylinder_normals(pts, model["axis_point"], model["axis_dir"])
            rms = float(np.sqrt(np.mean(cylinder_distance(
                pts, model["axis_point"], model["axis_dir"], model["radius"])**2)))
        patches.append(Patch(kind=kind, pixels=idx, points=pts, normals=normals_out, rms=rms,
                             **model))
        remaining = remaining[~inl]
    patches.sort(key=lambda q: (-q.size, int(q.pixels[0])))
    return patches
