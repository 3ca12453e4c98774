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
    "extreme_eigenvalues",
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
    if not normalize:
        return _covariance_of(p, n)
    return _normalised_covariance(p, n)[0]


def _covariance_of(p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``A^T A`` with rows ``[p x n, n]`` of checked ``(N, 3)`` float64 arrays."""
    a = np.concatenate([np.cross(p, n), n], axis=1)
    return a.T @ a


def _normalised_covariance(p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """C of checked points about their centroid ``c`` scaled by their RMS distance ``s``:
    ``(C (6, 6), c (3,), s)``."""
    centroid = p.mean(axis=0)
    centred = p - centroid
    rms = float(np.sqrt(np.mean(np.sum(centred**2, axis=1))))
    if rms < 1e-12:
        raise ValueError("points: all points coincide; the shape has no extent")
    return _covariance_of(centred / rms, n), centroid, rms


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
    return _score(lam.min(axis=-1), lam.max(axis=-1))


def _score(l1: np.ndarray, l6: np.ndarray) -> np.ndarray:
    """The score from the smallest and the largest eigenvalue (see score_from_eigenvalues)."""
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
    C, centroid, scale = _normalised_covariance(*_check_points_normals(points, normals))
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
        return cls.from_patches([points], [normals])

    @classmethod
    def from_patches(cls, points, normals) -> PatchMoments:
        """Moments of P patches in one pass: ``points[k]``, ``normals[k]`` ``(N_k, 3)``, N_k >= 1.

        Equal to :meth:`stack` of each patch's :meth:`from_points`, several times faster for
        tens of patches (the sums run over all the patches' points at once).
        """
        if len(points) == 0 or len(normals) != len(points):
            raise ValueError(f"points/normals: expected two equally long non-empty lists of "
                             f"patches, found {len(points)} and {len(normals)}")
        p = [np.asarray(x, dtype=np.float64) for x in points]
        n = [np.asarray(x, dtype=np.float64) for x in normals]
        for pk, nk in zip(p, n, strict=True):
            if pk.ndim != 2 or pk.shape[1] != 3 or nk.shape != pk.shape or len(pk) == 0:
                raise ValueError(f"points/normals: expected two equal (N, 3) arrays with N >= 1, "
                                 f"found {pk.shape} and {nk.shape}")
        count = np.array([len(pk) for pk in p])
        start = np.concatenate([[0], np.cumsum(count)[:-1]])
        # Coordinates as rows (3, N): every operation below then runs on contiguous rows.
        p = np.concatenate([pk.T for pk in p], axis=1)         # faster than transposing after
        n = np.concatenate([nk.T for nk in n], axis=1)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n))):
            raise ValueError("points/normals: contain NaN or infinite values")
        length = np.sqrt(np.einsum("ij,ij->j", n, n))
        if np.any(length < 1e-9):
            raise ValueError(f"normals: {int(np.sum(length < 1e-9))} normals have zero length")
        n /= length
        c = np.add.reduceat(p, start, axis=1) / count           # (3, P)
        q = p - np.repeat(c, count, axis=1)
        a = np.empty((6, len(length)))                          # columns [u; n], u = (p - c_k) x n
        a[0] = q[1] * n[2] - q[2] * n[1]
        a[1] = q[2] * n[0] - q[0] * n[2]
        a[2] = q[0] * n[1] - q[1] * n[0]
        a[3:] = n
        m = np.stack([a[:, i:i + k] @ a[:, i:i + k].T for i, k in zip(start, count, strict=True)])
        return cls(count=count.astype(np.float64), centroid=c.T.copy(),
                   s2=np.add.reduceat(np.einsum("ij,ij->j", q, q), start),
                   suu=m[:, :3, :3], sun=m[:, :3, 3:], snn=m[:, 3:, 3:])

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


def _skew_times(c: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``skew(c) @ X`` for a batch laid out last: ``c (3, G)``, ``X (3, m, G)``."""
    return np.stack([c[1] * X[2] - c[2] * X[1], c[2] * X[0] - c[0] * X[2],
                     c[0] * X[1] - c[1] * X[0]])


def _covariances_last(moments: PatchMoments, groups) -> np.ndarray:
    """The group covariances of :func:`group_covariances` laid out ``(6, 6, G)`` (a fresh array).

    Batch-last, so that every step below is a few numpy operations on contiguous ``(G,)``
    rows, whatever the number of groups.
    """
    g = np.asarray(groups)
    if g.ndim != 2 or g.shape[1] == 0 or not np.issubdtype(g.dtype, np.integer):
        raise ValueError(f"groups: expected a (G, k) integer array, found {g.shape} {g.dtype}")
    if g.size and (g.min() < 0 or g.max() >= len(moments)):
        raise ValueError(f"groups: indices must lie in [0, {len(moments)}), found "
                         f"[{g.min()}, {g.max()}]")
    # Every patch's moments about one common centre o (their mean centroid), where they add.
    origin = moments.centroid.mean(axis=0)
    offsets = moments.centroid - origin                         # (P, 3)
    suu_o, sun_o = _recentre(moments.suu, moments.sun, moments.snn, -offsets)
    P = len(moments)
    packed = np.concatenate([
        moments.count[:, None],
        moments.count[:, None] * offsets,                       # sum of (p - o)
        (moments.s2 + moments.count * np.sum(offsets**2, axis=1))[:, None],
        np.concatenate([np.concatenate([suu_o, sun_o], axis=2),
                        np.concatenate([np.swapaxes(sun_o, 1, 2), moments.snn], axis=2)],
                       axis=1).reshape(P, 36)], axis=1)        # (P, 41)
    sums = np.take(packed, g[:, 0], axis=0)                     # (G, 41): the groups' sums
    for j in range(1, g.shape[1]):
        sums += np.take(packed, g[:, j], axis=0)
    sums = np.ascontiguousarray(sums.T)                         # (41, G)

    total = sums[0]
    if np.any(total < 6):
        raise ValueError("groups: every group needs at least 6 points in total")
    c = sums[1:4] / total                                       # group centroid - o, (3, G)
    s2 = (sums[4] - total * np.sum(c**2, axis=0)) / total
    if np.any(s2 < 1e-24):
        raise ValueError("groups: a group whose points all coincide has no extent")
    M = sums[5:].reshape(6, 6, -1)
    suu, sun, snn = M[:3, :3], M[:3, 3:], M[3:, 3:]
    # Moved to the group centroid (see _recentre), with D = skew(c), F = D Sun^T, E = D Snn:
    # Suu' = Suu - F - F^T + D E^T, Sun' = Sun - E.
    F = _skew_times(c, np.swapaxes(sun, 0, 1))
    E = _skew_times(c, snn)
    top_left = suu - F - np.swapaxes(F, 0, 1) + _skew_times(c, np.swapaxes(E, 0, 1))
    C = np.empty_like(M)
    C[:3, :3] = top_left / s2
    C[:3, 3:] = (sun - E) / np.sqrt(s2)
    C[3:, :3] = np.swapaxes(C[:3, 3:], 0, 1)
    C[3:, 3:] = snn
    return C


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
    return np.moveaxis(_covariances_last(moments, groups), -1, 0)


def _tridiagonalize(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Householder reduction of symmetric matrices ``A (n, n, G)`` (overwritten).

    Returns the diagonal ``(n, G)`` and the off-diagonal ``(n - 1, G)`` of tridiagonal
    matrices with the eigenvalues of ``A``. Step ``k`` reflects ``x = A[k+1:, k]`` onto
    ``alpha e_1`` with ``H = I - 2 v v^T``, ``v = (x - alpha e_1) / |x - alpha e_1|``, and
    updates the trailing block ``B <- H B H = B - v w^T - w v^T``, ``w = 2 (p - (v.p) v)``,
    ``p = B v`` (Golub & Van Loan, Sec. 8.3.1).
    """
    n = A.shape[0]
    off = np.empty((n - 1, A.shape[2]))
    buffer = np.empty((n - 1, n - 1, A.shape[2]))              # one allocation, not four
    for k in range(n - 2):
        x = A[k + 1:, k]                                        # (m, G)
        norm = np.sqrt(np.sum(x * x, axis=0))
        alpha = np.where(x[0] > 0, -norm, norm)                 # no cancellation in x0 - alpha
        v = x.copy()
        v[0] -= alpha
        length = np.sqrt(np.sum(v * v, axis=0))
        v /= np.where(length > 0, length, 1.0)                  # x = 0: H = I, nothing to do
        B = A[k + 1:, k + 1:]
        p = np.einsum("ijg,jg->ig", B, v)
        w = 2.0 * (p - np.sum(v * p, axis=0) * v)
        outer = np.multiply(v[:, None], w, out=buffer[:n - k - 1, :n - k - 1])
        B -= outer
        B -= np.swapaxes(outer, 0, 1)
        off[k] = alpha
    off[n - 2] = A[n - 1, n - 2]
    return np.diagonal(A).T, off


def _laguerre_step(d: np.ndarray, e2: np.ndarray, x: np.ndarray):
    """One Laguerre step towards an eigenvalue of tridiagonal matrices, from shifts ``x``.

    ``d (n, M)``, ``e2 (n - 1, M)`` (squared off-diagonal), ``x (M,)``. With the pivots of
    ``T - x I = L D L^T``, ``q_1 = d_1 - x``, ``q_k = d_k - x - e2_{k-1} / q_{k-1}``,
    ``det(T - x I) = prod q_k = prod (l_i - x)``, so ``G = sum 1 / (l_i - x) = -sum q_k' / q_k``
    and ``H = sum 1 / (l_i - x)^2 = sum ((q_k' / q_k)^2 - q_k'' / q_k)``, with
    ``q_k' = -1 + e2_{k-1} q_{k-1}' / q_{k-1}^2`` and
    ``q_k'' = e2_{k-1} (q_{k-1}'' / q_{k-1}^2 - 2 q_{k-1}'^2 / q_{k-1}^3)``. The step is
    ``n / (G +- sqrt((n - 1) (n H - G^2)))``, the sign that of ``G`` (Press et al., Numerical
    Recipes Sec. 9.5). From outside the spectrum Laguerre's method moves monotonically towards
    the nearest eigenvalue without passing it, cubically once near a simple one.

    Returns:
        ``step``, ``G`` and the number of negative pivots (eigenvalues below ``x``, by
        Sylvester's law of inertia), each (M,). Not finite where a pivot is 0.
    """
    n = len(d)
    # In place on a few (M,) buffers: for thousands of matrices, allocating a fresh array per
    # operation costs as much as the arithmetic.
    q = d[0] - x
    below = (q < 0).astype(np.int64)
    r = -1.0 / q                                                # q_k' / q_k
    s = np.zeros_like(x)                                        # q_k'' / q_k
    G, H = -r, r * r
    t, u, ds = np.empty_like(x), np.empty_like(x), np.empty_like(x)
    for k in range(1, n):
        np.divide(e2[k - 1], q, out=t)                          # t = e2_{k-1} / q_{k-1}
        np.multiply(r, r, out=u)
        u *= -2.0
        u += s
        np.multiply(t, u, out=ds)                               # q_k'' = t (s - 2 r^2)
        np.multiply(t, r, out=u)
        u -= 1.0                                                # q_k' = t r - 1
        np.subtract(d[k], x, out=q)
        q -= t                                                  # q_k
        below += q < 0
        np.divide(u, q, out=r)
        np.divide(ds, q, out=s)
        G -= r
        np.multiply(r, r, out=u)
        u -= s
        H += u
    root = np.sqrt(np.maximum((n - 1) * (n * H - G * G), 0.0))
    return n / (G + np.copysign(root, G)), G, below


def extreme_eigenvalues(C, tol: float = 1e-13, max_steps: int = 12) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """Smallest and largest eigenvalues of symmetric matrices ``C (G, n, n)``, batched.

    Householder tridiagonalisation, then Laguerre's method from below the spectrum (0; ``C``
    is meant to be positive semi-definite) and from above it (``(tr C^4)^(1/4)``), all
    matrices at once. Each end stops once it is proven within ``tol`` times the matrix's
    Frobenius norm: at a shift ``x`` below every eigenvalue (no negative pivot),
    ``1 / (l_1 - x) <= G <= n / (l_1 - x)``, so ``l_1`` lies in ``(x, x + n / G]``
    (likewise above the largest). The few that are not proven in ``max_steps`` (a negative
    eigenvalue, or an exactly repeated one that makes a pivot zero, say) go to
    ``numpy.linalg.eigvalsh``. Every operation runs over the whole batch, so thousands of
    small matrices cost a few hundred numpy calls, not one LAPACK call each.

    Args:
        C: (G, n, n) float, symmetric (both triangles are read), n >= 2.
        tol: accuracy, relative to each matrix's Frobenius norm.
        max_steps: most Laguerre steps.

    Returns:
        ``(smallest, largest)``, each (G,) float64, within ``tol`` norms of ``eigvalsh``'s.
    """
    C = np.asarray(C, dtype=np.float64)
    if C.ndim != 3 or C.shape[1] != C.shape[2] or C.shape[1] < 2:
        raise ValueError(f"C: expected a batch of square matrices (G, n, n) with n >= 2, "
                         f"found shape {C.shape}")
    return _extremes_last(np.moveaxis(C, 0, -1).copy(), tol, max_steps)


def _extremes_last(A: np.ndarray, tol: float, max_steps: int):
    """:func:`extreme_eigenvalues` of matrices laid out ``A (n, n, G)`` (overwritten)."""
    n, G = A.shape[0], A.shape[2]
    d, e = _tridiagonalize(A)
    e2 = e * e
    # (tr T^4)^(1/4) = |T^2|_F^(1/2) >= |l| bounds the spectrum from above (T^2: pentadiagonal).
    t2_diag = d * d
    t2_diag[:-1] += e2
    t2_diag[1:] += e2
    t2_sq = (np.sum(t2_diag**2, axis=0) + 2.0 * np.sum((e * (d[:-1] + d[1:]))**2, axis=0)
             + 2.0 * np.sum(e2[:-1] * e2[1:], axis=0))
    scale = np.sqrt(np.sum(d * d, axis=0) + 2.0 * np.sum(e2, axis=0))  # Frobenius norm
    # Both ends as one batch of 2G: the smallest from 0 upwards (side +1), the largest from
    # the bound downwards (side -1). A step stops a margin short of the eigenvalue, so that
    # the next shift stays on its side of it despite round-off and can prove where it is.
    x = np.concatenate([np.zeros(G), np.sqrt(np.sqrt(t2_sq))])
    side = np.repeat([1.0, -1.0], G)
    outside = np.repeat([0, n], G)                              # pivots < 0 when outside
    delta = tol * np.tile(scale, 2)
    failed = np.ones(2 * G, dtype=bool)
    # The working set, compacted once an eighth of it is done (a gather costs far less than
    # a step).
    rows, dw, ew, xw = np.arange(2 * G), np.tile(d, 2), np.tile(e2, 2), x.copy()
    done = np.zeros(2 * G, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(max_steps):
            step, Gx, below = _laguerre_step(dw, ew, xw)
            toward = side[rows] * step                          # >= 0 from outside
            bound = n / np.abs(Gx)                              # the eigenvalue's distance, at most
            finite = np.isfinite(step) & np.isfinite(bound)
            proven = ~done & finite & (below == outside[rows]) & (bound <= delta[rows])
            x[rows[proven]] = (xw + side[rows] * np.clip(toward, 0.0, bound))[proven]
            failed[rows[proven]] = False
            done |= proven | ~finite
            if done.all():
                break
            xw += np.where(done, 0.0, side[rows] * np.maximum(toward - delta[rows] / (4 * n), 0))
            if 8 * done.sum() > len(done):
                rows, dw, ew, xw = rows[~done], dw[:, ~done], ew[:, ~done], xw[~done]
                done = np.zeros(len(rows), dtype=bool)
    redo = np.flatnonzero(failed[:G] | failed[G:])
    lo, hi = x[:G], x[G:]
    if redo.size:                                               # LAPACK on their T
        T = np.zeros((redo.size, n, n))
        i = np.arange(n)
        T[:, i, i] = d[:, redo].T
        T[:, i[1:], i[:-1]] = e[:, redo].T
        vals = np.linalg.eigvalsh(T)                            # reads the lower triangle
        lo[redo], hi[redo] = vals[:, 0], vals[:, -1]
    return lo, hi


def group_scores(moments: PatchMoments, groups) -> np.ndarray:
    """Stability scores ``(G,)`` of patch groups ``(G, k)``.

    Equal to :func:`score` of each of :func:`group_covariances`, from its two extreme
    eigenvalues only (:func:`extreme_eigenvalues`, to 1e-13 of the covariance's norm).
    """
    lo, hi = _extremes_last(_covariances_last(moments, groups), 1e-13, 12)
    return _score(lo, hi)
