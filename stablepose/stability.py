"""Geometric stability of point sets with normals (Gelfand et al. 2003; StablePose Sec. 3).

Aligning a point set to a surface with the point-to-plane error, a small rigid motion
``x = (r, t)`` (rotation vector ``r``, translation ``t``) moves point ``p`` by ``r x p + t``
and changes its distance to the surface by ``n . (r x p + t) = [(p x n); n] . x``. Stacking
one such row per point gives the 6x6 covariance ``C = sum_i a_i a_i^T`` with
``a_i = [(p_i - c) x n_i / s; n_i]``. Motions ``x`` with ``x^T C x ~ 0`` change no distance:
they *slip*. The eigenvalues of ``C`` say how well each motion is pinned down; the score maps
the condition number ``l6 / l1`` to ``(0, 1)`` and a group of patches is *stable* if > 0.5.

Normalisation: points are centred on their centroid ``c`` and divided by the root-mean-square
distance ``s`` to it, so rotations (radians) and translations (metres) are comparable and the
score is the same in metres and millimetres. (Gelfand et al. and PCL scale by the *mean*
distance; the RMS distance is the one that can be computed exactly from the additive
per-patch moments in :class:`PatchMoments`, so every group score equals the score of its
concatenated points. Both make the score unit-free; they differ only in a constant factor
that depends on the shape.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import expit

from stablepose.geometry import skew

__all__ = [
    "covariance",
    "score",
    "score_from_eigenvalues",
    "analyze",
    "StabilityReport",
    "SlippableMotion",
    "PatchMoments",
    "group_scores",
    "STABLE_THRESHOLD",
    "CONDITION_LIMIT",
]

STABLE_THRESHOLD = 0.5
"""A group is stable if its score exceeds this (the paper's choice)."""

CONDITION_LIMIT = 200.0
"""Condition number ``l6 / l1`` at which the score is exactly 0.5."""

SCORE_SLOPE = 0.05
"""Steepness of the logistic score in the condition number (the paper's 0.05)."""


def _check_points_normals(points, normals) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), found {p.shape}")
    if n.shape != p.shape:
        raise ValueError(f"normals: expected the shape of points {p.shape}, found {n.shape}")
    if len(p) < 6:
        raise ValueError(f"points: at least 6 points are needed to constrain 6 DoFs, "
                         f"found {len(p)}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n))):
        raise ValueError("points/normals: contain NaN or infinite values; drop invalid pixels "
                         "first (e.g. points[valid])")
    length = np.linalg.norm(n, axis=1)
    if np.any(length < 1e-9):
        raise ValueError(f"normals: {int(np.sum(length < 1e-9))} normals have zero length")
    return p, n / length[:, None]


def covariance(points, normals, normalize: bool = True) -> np.ndarray:
    """The 6x6 stability covariance ``C = A^T A`` with rows ``[(p - c) x n / s, n]``.

    Args:
        points: (N, 3) float, any unit (metres in the kit), N >= 6.
        normals: (N, 3) float, non-zero (normalised to unit length here).
        normalize: centre on the centroid ``c`` and scale by the RMS distance ``s``
            (see module docstring). Without it, ``c = 0`` and ``s = 1``: raw coordinates.

    Returns:
        (6, 6) float64, symmetric positive semi-definite. Rows/columns 0-2 are rotation,
        3-5 translation.
    """
    p, n = _check_points_normals(points, normals)
    if normalize:
        centred = p - p.mean(axis=0)
        rms = np.sqrt(np.mean(np.sum(centred**2, axis=1)))
        if rms < 1e-12:
            raise ValueError("points: all points coincide; the shape has no extent")
        p = centred / rms
    a = np.concatenate([np.cross(p, n), n], axis=1)
    return a.T @ a


def score_from_eigenvalues(eigenvalues) -> np.ndarray:
    """Stability score from the eigenvalues ``(..., 6)`` of C (any order); batched.

    ``1 / (1 + exp(0.05 * (l6 / l1 - 200)))`` with ``l1`` the smallest and ``l6`` the largest,
    computed as ``expit`` so it never overflows. A non-positive or numerically zero ``l1`` (a
    singular C: some motion slips freely) gives exactly 0.0.
    """
    lam = np.asarray(eigenvalues, dtype=np.float64)
    if lam.ndim == 0 or lam.shape[-1] != 6 or not np.all(np.isfinite(lam)):
        raise ValueError(f"eigenvalues: expected finite values of shape (..., 6), found shape "
                         f"{lam.shape}")
    l1, l6 = lam.min(axis=-1), lam.max(axis=-1)
    singular = (l1 <= 1e-12 * np.abs(l6)) | (l6 <= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(singular, np.inf, l6 / np.where(singular, 1.0, l1))
    return np.where(singular, 0.0, expit(-SCORE_SLOPE * (ratio - CONDITION_LIMIT)))


def score(C) -> float:
    """Stability score in ``[0, 1)`` of one 6x6 covariance (see :func:`score_from_eigenvalues`)."""
    C = np.asarray(C, dtype=np.float64)
    if C.shape != (6, 6) or not np.all(np.isfinite(C)):
        raise ValueError(f"C: expected a finite (6, 6) matrix, found shape {C.shape}")
    return float(score_from_eigenvalues(np.linalg.eigvalsh(C)))


@dataclass(frozen=True)
class SlippableMotion:
    """One rigid motion that (almost) does not change point-to-plane distances.

    Attributes:
        kind: "translation", "rotation" or "screw".
        direction: (3,) unit; the translation direction or the rotation axis.
        point: (3,) a point on the rotation axis in the input's units (None for translations).
        pitch: translation per radian along the axis for a screw, input units (0 otherwise).
        eigenvalue: the eigenvalue of C this motion belongs to.
        description: the motion in words, e.g. "rotation about (0, 0, 1) through (0, 0, 0)".
    """

    kind: str
    direction: np.ndarray
    point: np.ndarray | None
    pitch: float
    eigenvalue: float
    description: str


@dataclass(frozen=True)
class StabilityReport:
    """What :func:`analyze` finds.

    Attributes:
        eigenvalues: (6,) ascending.
        eigenvectors: (6, 6), column ``i`` belongs to ``eigenvalues[i]``; entries 0-2 are the
            rotation part, 3-5 the translation part (normalised coordinates).
        condition_number: ``l6 / l1`` (inf when singular).
        score: stability score in [0, 1).
        slippable: the slippable motions, one per small eigenvalue.
        centroid: (3,) the centring point ``c``.
        scale: the RMS distance ``s`` used for normalisation.
    """

    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    condition_number: float
    score: float
    slippable: list[SlippableMotion]
    centroid: np.ndarray
    scale: float

    @property
    def n_slippable(self) -> int:
        return len(self.slippable)

    @property
    def is_stable(self) -> bool:
        return self.score > STABLE_THRESHOLD


def _fmt(v) -> str:
    return "(" + ", ".join(f"{x:.3g}" if abs(x) > 5e-4 else "0" for x in v) + ")"


def _canonical_sign(v: np.ndarray) -> float:
    """+1 or -1 so that the largest component of ``v`` is positive (a readable direction)."""
    return 1.0 if v[np.argmax(np.abs(v))] >= 0 else -1.0


def _axis_aligned_basis(span: np.ndarray) -> np.ndarray:
    """An orthonormal basis (3, k) of the column space of ``span`` (3, k) that reads well.

    Built from the coordinate axes projected onto the subspace, the axis the subspace holds
    most of first (ties in x, y, z order), so it depends only on the subspace and not on the
    basis given: eigen-solvers return any basis of a repeated eigenvalue's subspace, and a
    different one on another CPU or BLAS kernel.
    """
    q = np.linalg.qr(span)[0]
    projected = q @ q.T  # column i: axis i projected onto the subspace
    basis = np.zeros((3, 0))
    for _ in range(q.shape[1]):
        residual = projected - basis @ (basis.T @ projected)
        i = int(np.argmax(np.round(np.linalg.norm(residual, axis=0), 6)))
        basis = np.column_stack([basis, residual[:, i] / np.linalg.norm(residual[:, i])])
    return basis


def _describe_motions(vectors: np.ndarray, values: np.ndarray, centroid: np.ndarray,
                      scale: float, tol: float = 1e-6) -> list[SlippableMotion]:
    """Turn a basis of the slippable subspace into readable motions.

    Any basis of the subspace spanned by ``vectors`` (6, k, orthonormal columns) is equally
    valid, so it is re-chosen to read well and to be the same whichever basis came in: pure
    translations (no rotational part) first, along directions as aligned to x, y, z as the
    subspace allows, then rotations with axes chosen the same way, each axis moved as close to
    the centroid as the pure translations permit.
    """
    k = vectors.shape[1]
    if k == 0:
        return []
    # Coefficients M (k, k'): new basis = vectors @ M. Null space of the rotational block
    # gives pure translations; the rest, mapped so rotation parts become unit axes, rotations.
    _, sing, Wt = np.linalg.svd(vectors[:3], full_matrices=True)
    n_rot = int(np.sum(sing > tol))
    M_trans = Wt[n_rot:].T
    M_rot = Wt[:n_rot].T
    if n_rot:
        rot_parts = vectors[:3] @ M_rot                      # (3, n_rot)
        axes = _axis_aligned_basis(rot_parts)
        M_rot = M_rot @ np.linalg.lstsq(rot_parts, axes, rcond=None)[0]  # rotation parts = axes
    q_t = _axis_aligned_basis(vectors[3:] @ M_trans) if M_trans.size else np.zeros((3, 0))

    def quotient(m: np.ndarray) -> float:  # Rayleigh quotient x^T C x / x^T x in the subspace
        return float(m @ (values * m) / (m @ m))

    motions = []
    for d in q_t.T:
        d = d * _canonical_sign(d)
        m = vectors[3:].T @ d  # the coefficients of the 6-vector (0, d) in the subspace
        motions.append(SlippableMotion("translation", d, None, 0.0, quotient(m),
                                       f"translation along {_fmt(d)}"))
    for m in M_rot.T:
        r, t = vectors[:3] @ m, vectors[3:] @ m
        t = t - q_t @ (q_t.T @ t)  # drop what a pure translation already provides
        axis = r / np.linalg.norm(r)
        sign = _canonical_sign(axis)
        axis, r, t = sign * axis, sign * r, sign * t
        r2 = r @ r
        pitch = float(axis @ t / np.sqrt(r2)) * scale
        # The axis point nearest the centroid: displacement r x (p - q) + h r, so t_perp = q x r.
        point = centroid + scale * np.cross(r, t) / r2
        if abs(pitch) < 1e-3 * scale:
            kind, pitch = "rotation", 0.0
            text = f"rotation about {_fmt(axis)} through {_fmt(point)}"
        else:
            kind = "screw"
            text = f"screw about {_fmt(axis)} through {_fmt(point)}, pitch {pitch:.3g} per radian"
        motions.append(SlippableMotion(kind, axis, point, pitch, quotient(m), text))
    return motions


def analyze(points, normals, slippable_ratio: float = CONDITION_LIMIT) -> StabilityReport:
    """Eigen-analysis of the normalised covariance of a point set with normals.

    Args:
        points: (N, 3) float, N >= 6.
        normals: (N, 3) float, non-zero.
        slippable_ratio: an eigenvector is a slippable motion when ``l6 / l_i`` exceeds this.
            The default equals the score's 0.5 point, so a set is unstable exactly when it
            has at least one slippable motion.

    Returns:
        A :class:`StabilityReport`.
    """
    p, n = _check_points_normals(points, normals)
    centroid = p.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((p - centroid) ** 2, axis=1))))
    C = covariance(p, n, normalize=True)
    values, vectors = np.linalg.eigh(C)
    values = np.maximum(values, 0.0)  # round-off can make a zero eigenvalue slightly negative
    small = values * slippable_ratio < values[-1]
    cond = float(values[-1] / values[0]) if values[0] > 1e-12 * values[-1] else float("inf")
    motions = _describe_motions(vectors[:, small], values[small], centroid, scale)
    return StabilityReport(values, vectors, cond, float(score_from_eigenvalues(values)),
                           motions, centroid, scale)


@dataclass(frozen=True)
class PatchMoments:
    """Additive sufficient statistics of patches, for group covariances without the points.

    Each patch ``k`` stores, about its own centroid ``c_k`` (so that sums stay well
    conditioned far from the origin), with ``u = (p - c_k) x n``:
    count ``N_k``, centroid ``c_k``, ``S2_k = sum |p - c_k|^2``, ``Suu_k = sum u u^T``,
    ``Sun_k = sum u n^T`` and ``Snn_k = sum n n^T``. For a group with centroid ``c`` and
    ``d_k = c - c_k``, ``(p - c) x n = u - skew(d_k) n``, which expands into the blocks of
    ``C`` using only these moments (see :func:`_recentre` and :func:`group_covariances`).

    Attributes (batch of P patches):
        count: (P,) float. centroid: (P, 3). s2: (P,). suu, sun, snn: (P, 3, 3).
    """

    count: np.ndarray
    centroid: np.ndarray
    s2: np.ndarray
    suu: np.ndarray
    sun: np.ndarray
    snn: np.ndarray

    def __len__(self) -> int:
        return len(self.count)

    @classmethod
    def from_points(cls, points, normals) -> PatchMoments:
        """Moments of one patch from its points and normals ``(N, 3)`` (N >= 1)."""
        p = np.asarray(points, dtype=np.float64)
        n = np.asarray(normals, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape or len(p) == 0:
            raise ValueError(f"points/normals: expected two equal (N, 3) arrays with N >= 1, "
                             f"found {p.shape} and {n.shape}")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n))):
            raise ValueError("points/normals: contain NaN or infinite values")
        length = np.linalg.norm(n, axis=1)
        if np.any(length < 1e-9):
            raise ValueError(f"normals: {int(np.sum(length < 1e-9))} normals have zero length")
        n = n / length[:, None]
        c = p.mean(axis=0)
        u = np.cross(p - c, n)
        return cls(count=np.array([float(len(p))]), centroid=c[None],
                   s2=np.array([np.sum((p - c) ** 2)]), suu=(u.T @ u)[None],
                   sun=(u.T @ n)[None], snn=(n.T @ n)[None])

    @classmethod
    def stack(cls, moments: list[PatchMoments]) -> PatchMoments:
        """Concatenate patches' moments into one batch (patch order kept)."""
        if not moments:
            raise ValueError("moments: expected at least one PatchMoments")
        return cls(*(np.concatenate([getattr(m, f) for m in moments])
                     for f in ("count", "centroid", "s2", "suu", "sun", "snn")))


def _recentre(suu: np.ndarray, sun: np.ndarray, snn: np.ndarray, delta: np.ndarray):
    """Moments about a new centre ``a`` from moments about ``b``, with ``delta = a - b``.

    ``(p - a) x n = (p - b) x n - skew(delta) n``, so with ``D = skew(delta)``:
    ``Suu' = Suu - Sun D^T - D Sun^T + D Snn D^T`` and ``Sun' = Sun - D Snn``. Batched over
    leading axes.
    """
    D = skew(delta)
    Dt = np.swapaxes(D, -1, -2)
    D_snn = D @ snn
    suu_new = suu - sun @ Dt - D @ np.swapaxes(sun, -1, -2) + D_snn @ Dt
    return suu_new, sun - D_snn


def group_covariances(moments: PatchMoments, groups) -> np.ndarray:
    """Normalised 6x6 covariances of many patch groups at once.

    The patches' moments are first moved to one common centre ``o`` (their mean centroid),
    where they simply add up; each group's sums are then moved once to the group centroid.

    Args:
        moments: per-patch moments of P patches.
        groups: (G, k) int, indices into the patches; each row is one group.

    Returns:
        (G, 6, 6) float64, equal to :func:`covariance` of each group's concatenated points.
    """
    g = np.asarray(groups)
    if g.ndim != 2 or g.shape[1] == 0 or not np.issubdtype(g.dtype, np.integer):
        raise ValueError(f"groups: expected a (G, k) integer array, found {g.shape} {g.dtype}")
    if g.size and (g.min() < 0 or g.max() >= len(moments)):
        raise ValueError(f"groups: indices must lie in [0, {len(moments)}), found "
                         f"[{g.min()}, {g.max()}]")
    origin = moments.centroid.mean(axis=0)
    offsets = moments.centroid - origin                         # (P, 3)
    suu_o, sun_o = _recentre(moments.suu, moments.sun, moments.snn, -offsets)
    s2_o = moments.s2 + moments.count * np.sum(offsets**2, axis=1)
    first_o = moments.count[:, None] * offsets                  # sum of (p - o) per patch

    total = moments.count[g].sum(axis=1)                        # (G,)
    if np.any(total < 6):
        raise ValueError("groups: every group needs at least 6 points in total")
    c = first_o[g].sum(axis=1) / total[:, None]                 # group centroid - o, (G, 3)
    s2 = (s2_o[g].sum(axis=1) - total * np.sum(c**2, axis=1)) / total
    if np.any(s2 < 1e-24):
        raise ValueError("groups: a group whose points all coincide has no extent")
    snn = moments.snn[g].sum(axis=1)
    top_left, top_right = _recentre(suu_o[g].sum(axis=1), sun_o[g].sum(axis=1), snn, c)
    s = np.sqrt(s2)[:, None, None]
    C = np.empty((len(g), 6, 6))
    C[:, :3, :3] = top_left / s**2
    C[:, :3, 3:] = top_right / s
    C[:, 3:, :3] = np.swapaxes(C[:, :3, 3:], -1, -2)
    C[:, 3:, 3:] = snn
    return C


def group_scores(moments: PatchMoments, groups) -> np.ndarray:
    """Stability scores ``(G,)`` of patch groups ``(G, k)``, with one batched ``eigvalsh``."""
    C = group_covariances(moments, groups)
    return score_from_eigenvalues(np.linalg.eigvalsh(C))
