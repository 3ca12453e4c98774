"""Canonical shapes sampled with exact normals, for stability theory (numpy only).

Each sampler takes a point count and a ``np.random.Generator`` and returns
``(points (N, 3), normals (N, 3))`` in metres, normals pointing outwards. Sizes are a few
centimetres, like the patches of a T-LESS part.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from stablepose.checks import integer
from stablepose.geometry import perpendicular_basis

__all__ = [
    "sample_plane",
    "sample_cylinder",
    "sample_sphere",
    "sample_planes",
    "sample_box",
    "CANONICAL_SHAPES",
    "stability_table",
]


def sample_plane(n: int, rng: np.random.Generator, size: float = 0.05,
                 normal=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """A square of side ``size`` through the origin with unit ``normal``."""
    nrm = np.asarray(normal, dtype=np.float64)
    nrm = nrm / np.linalg.norm(nrm)
    e1, e2 = perpendicular_basis(nrm)
    uv = rng.uniform(-size / 2, size / 2, size=(n, 2))
    return uv[:, :1] * e1 + uv[:, 1:] * e2, np.tile(nrm, (n, 1))


def sample_cylinder(n: int, rng: np.random.Generator, radius: float = 0.02,
                    height: float = 0.06) -> tuple[np.ndarray, np.ndarray]:
    """The side of a cylinder about the z axis (no caps)."""
    theta = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(-height / 2, height / 2, n)
    normals = np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=1)
    return normals * radius + np.stack([np.zeros(n), np.zeros(n), z], axis=1), normals


def sample_sphere(n: int, rng: np.random.Generator,
                  radius: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """A sphere about the origin."""
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals * radius, normals


def sample_planes(n: int, rng: np.random.Generator, normals, size: float = 0.05,
                  offset: float = 0.025) -> tuple[np.ndarray, np.ndarray]:
    """Squares with the given normals, each at distance ``offset`` from the origin.

    With two non-parallel normals this is a wedge (one slippable translation, along the
    common edge); with three orthogonal ones a corner (none).
    """
    normals = np.asarray(normals, dtype=np.float64)
    counts = np.full(len(normals), n // len(normals))
    counts[: n % len(normals)] += 1
    pts, nrm = [], []
    for normal, count in zip(normals, counts, strict=True):
        p, q = sample_plane(int(count), rng, size=size, normal=normal)
        pts.append(p + offset * q[0])
        nrm.append(q)
    return np.concatenate(pts), np.concatenate(nrm)


def sample_box(n: int, rng: np.random.Generator,
               size=(0.08, 0.05, 0.03)) -> tuple[np.ndarray, np.ndarray]:
    """The surface of an axis-aligned box centred on the origin, points spread by area."""
    sx, sy, sz = size
    areas = np.array([sy * sz, sy * sz, sx * sz, sx * sz, sx * sy, sx * sy])
    face = rng.choice(6, size=n, p=areas / areas.sum())
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    half = np.array(size) / 2
    pts = rng.uniform(-half, half, size=(n, 3))
    pts[np.arange(n), axis] = sign * half[axis]
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = sign
    return pts, normals


_Sampler = Callable[[int, np.random.Generator], tuple[np.ndarray, np.ndarray]]

CANONICAL_SHAPES: dict[str, _Sampler] = {
    "plane": sample_plane,
    "cylinder": sample_cylinder,
    "sphere": sample_sphere,
    "two planes": lambda n, rng: sample_planes(n, rng, [[1, 0, 0], [0, 1, 0]]),
    "three orthogonal planes": lambda n, rng: sample_planes(n, rng, np.eye(3)),
    "box": sample_box,
}
"""Name -> sampler, in the order of the ``stablepose stability`` table."""


def stability_table(n_points: int = 2000, seed: int = 0) -> str:
    """The ``stablepose stability`` table: eigenvalues, slippable DoFs and score per shape."""
    from stablepose.stability import analyze

    integer(n_points, "n_points", 6)  # six DoFs need six points
    rng = np.random.default_rng(seed)
    header = (f"{'shape':<24} {'eigenvalues l1..l6 (normalised C)':<56} "
              f"{'slippable':>9} {'score':>7}")
    lines = [header, "-" * len(header)]
    for name, sampler in CANONICAL_SHAPES.items():
        report = analyze(*sampler(n_points, rng))
        eig = " ".join(f"{v:8.2e}" for v in report.eigenvalues)
        lines.append(f"{name:<24} {eig:<56} {report.n_slippable:>9d} {report.score:>7.3f}")
        for motion in report.slippable:
            lines.append(f"{'':<26}slips: {motion.description}")
    lines.append("")
    lines.append(f"Points per shape: {n_points}, seed {seed}. A motion slips when "
                 f"l6 / l_i > 200; stable means score > 0.5.")
    return "\n".join(lines)
