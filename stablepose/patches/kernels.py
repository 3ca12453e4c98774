"""Compiled (numba) kernels for the per-pixel stages of :mod:`stablepose.patches.organized`.

Each kernel does in one pass over the image what the numpy path does in several full-image array
operations: the screen of unusable pixels (non-finite, or ``z <= 0``) inside the per-pixel
kernels, the cell sums and depth-jump test (step 1), and the pixel assignment (step 6) together
with the grouping of the labelled pixels and their points by patch. They compute the same
quantities in the same way (the numpy path stays the reference, and the tests hold the two to
the same labels); only the order of floating-point summation differs. Compiled on first use
and cached on disk (``cache=True``), so a later process loads them in milliseconds.
Imported lazily by ``organized``: importing numba costs about half a second.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["cell_fits", "compatible_components", "any_usable", "label_pixels"]

_jit = numba.njit(cache=True, nogil=True)


@_jit
def cell_fits(p, valid, c, stride, depth_jump, min_count):
    """Step 1's statistics and plane fit of every ``c x c`` cell, on pixels ``stride`` apart.

    Args:
        p: (gh c, gw c, 3) float64 points; valid: (gh c, gw c) bool; a pixel is used where
            it is valid, finite and ``z > 0`` (the kernels screen the points themselves).
        c, stride: cell side and statistics stride, pixels; depth_jump: relative jump limit;
        min_count: usable strided pixels a usable cell needs.

    Returns:
        ``count`` (C,) float64 usable strided pixels; ``s1`` (C, 3) and ``s2`` (C, 3, 3) their
        sums of points and outer products; ``usable`` (C,) bool: ``count >= min_count``,
        finite sums and no jump ``|dz| > depth_jump z`` between neighbours along the cell's
        middle row or column (every pixel, valid or not); and for usable cells ``mean``
        (C, 3), ``normal`` (C, 3) towards the camera and ``mse`` (C,) (inf elsewhere), from the
        same closed form as ``organized._fit_scatters``.
    """
    gh, gw = p.shape[0] // c, p.shape[1] // c
    count = np.zeros(gh * gw)
    s1 = np.zeros((gh * gw, 3))
    s2 = np.zeros((gh * gw, 3, 3))
    usable = np.zeros(gh * gw, dtype=np.bool_)
    mean = np.zeros((gh * gw, 3))
    normal = np.zeros((gh * gw, 3))
    mse = np.full(gh * gw, np.inf)
    half = c // 2
    for gi in range(gh):
        for gj in range(gw):
            k = gi * gw + gj
            r0, c0 = gi * c, gj * c
            n = 0
            x0 = x1 = x2 = 0.0
            xx = xy = xz = yy = yz = zz = 0.0
            for r in range(r0, r0 + c, stride):
                for q in range(c0, c0 + c, stride):
                    if _usable(p, valid, r, q):
                        x, y, z = p[r, q, 0], p[r, q, 1], p[r, q, 2]
                        n += 1
                        x0 += x
                        x1 += y
                        x2 += z
                        xx += x * x
                        xy += x * y
                        xz += x * z
                        yy += y * y
                        yz += y * z
                        zz += z * z
            count[k] = n
            s1[k, 0], s1[k, 1], s1[k, 2] = x0, x1, x2
            s2[k, 0, 0], s2[k, 0, 1], s2[k, 0, 2] = xx, xy, xz
            s2[k, 1, 0], s2[k, 1, 1], s2[k, 1, 2] = xy, yy, yz
            s2[k, 2, 0], s2[k, 2, 1], s2[k, 2, 2] = xz, yz, zz
            ok = n >= min_count and np.isfinite(x0) and np.isfinite(x1) and np.isfinite(x2)
            rm, cm = r0 + half, c0 + half
            for q in range(c0, c0 + c - 1):     # NaN compares false, as in numpy
                if abs(p[rm, q + 1, 2] - p[rm, q, 2]) > depth_jump * p[rm, q + 1, 2]:
                    ok = False
            for r in range(r0, r0 + c - 1):
                if abs(p[r + 1, cm, 2] - p[r, cm, 2]) > depth_jump * p[r + 1, cm, 2]:
                    ok = False
            usable[k] = ok
            if ok:
                m0, m1, m2 = x0 / n, x1 / n, x2 / n
                low, nx, ny, nz = _smallest_eig(xx / n - m0 * m0, yy / n - m1 * m1,
                                                zz / n - m2 * m2, xy / n - m0 * m1,
                                                xz / n - m0 * m2, yz / n - m1 * m2)
                if nx * m0 + ny * m1 + nz * m2 > 0:
                    nx, ny, nz = -nx, -ny, -nz
                mean[k, 0], mean[k, 1], mean[k, 2] = m0, m1, m2
                normal[k, 0], normal[k, 1], normal[k, 2] = nx, ny, nz
                mse[k] = max(low, 0.0)
    return count, s1, s2, usable, mean, normal, mse


@_jit
def _smallest_eig(a00, a11, a22, a01, a02, a12):
    """``organized._fit_scatters`` for one symmetric 3x3 matrix: its smallest eigenvalue and
    a unit eigenvector of it (z where all three eigenvalues are equal)."""
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12))
                / 6.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
           + a02 * (a01 * a12 - b11 * a02))
    safe_p = p if p > 0 else 1.0
    phi = np.arccos(min(max(det / (2.0 * safe_p**3), -1.0), 1.0)) / 3.0
    low = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    c00, c11, c22 = a00 - low, a11 - low, a22 - low
    # The three cross products of the rows of A - low I; the longest is the eigenvector.
    best, vx, vy, vz = -1.0, 0.0, 0.0, 1.0
    for i in range(3):
        if i == 0:
            ux, uy, uz = a01 * a12 - a02 * c11, a02 * a01 - c00 * a12, c00 * c11 - a01 * a01
        elif i == 1:
            ux, uy, uz = a01 * c22 - a02 * a12, a02 * a02 - c00 * c22, c00 * a12 - a01 * a02
        else:
            ux, uy, uz = c11 * c22 - a12 * a12, a12 * a02 - a01 * c22, a01 * a12 - c11 * a02
        length = np.sqrt(ux * ux + uy * uy + uz * uz)
        if length > best:
            best, vx, vy, vz = length, ux, uy, uz
    if best > 0:
        return low, vx / best, vy / best, vz / best
    return low, 0.0, 0.0, 1.0


@_jit
def _usable(p, valid, r, q):
    """A pixel joins the statistics and the patches: ``valid``, finite and ``z > 0``."""
    # x 0 is 0 for a finite x and NaN for NaN or inf (a sum of finite metres stays finite).
    return (valid[r, q] and p[r, q, 2] > 0
            and (p[r, q, 0] + p[r, q, 1] + p[r, q, 2]) * 0.0 == 0.0)


@_jit
def any_usable(p, valid):
    """Whether any pixel is usable (:func:`_usable`: valid, finite, ``z > 0``); stops at the
    first one."""
    for r in range(valid.shape[0]):
        for q in range(valid.shape[1]):
            if _usable(p, valid, r, q):
                return True
    return False


@_jit
def _nearest_model(x, y, z, candidates, m, is_plane, normal, offset, axis_point, axis_dir,
                   radius, tolerance):
    """The first of ``candidates[:m]`` nearest to ``(x, y, z)`` within ``tolerance``, or -1."""
    best, label = tolerance, -1
    for i in range(m):
        k = candidates[i]
        if is_plane[k]:
            d = abs(x * normal[k, 0] + y * normal[k, 1] + z * normal[k, 2] - offset[k])
        else:
            vx, vy, vz = x - axis_point[k, 0], y - axis_point[k, 1], z - axis_point[k, 2]
            t = vx * axis_dir[k, 0] + vy * axis_dir[k, 1] + vz * axis_dir[k, 2]
            vx -= t * axis_dir[k, 0]
            vy -= t * axis_dir[k, 1]
            vz -= t * axis_dir[k, 2]
            d = abs(np.sqrt(vx * vx + vy * vy + vz * vz) - radius[k])
        if d < best:                                     # NaN never wins
            best, label = d, k
    return label


@_jit
def _near_models(cell_label, near):
    """Per cell, the models a border-band pixel may join: ``(C, K)`` int64 and their number
    ``(C,)`` (zero for interior cells and cells near no region)."""
    gh, gw = cell_label.shape
    K = near.shape[0]
    candidates = np.empty((gh * gw, K), dtype=np.int64)
    n_candidates = np.zeros(gh * gw, dtype=np.int64)
    for gi in range(gh):
        for gj in range(gw):
            if cell_label[gi, gj] >= 0:
                continue
            cell = gi * gw + gj
            for k in range(K):
                if near[k, gi, gj]:
                    candidates[cell, n_candidates[cell]] = k
                    n_candidates[cell] += 1
    return candidates, n_candidates


@_jit
def label_pixels(p, valid, c, height, width, cell_label, near, is_plane, normal, offset,
                 axis_point, axis_dir, radius, pixel_k, sigma_coeff, sigma_margin):
    """Step 6 and the grouping by patch in one pass: every model's pixels and their points.

    Args:
        p, valid, c: as for :func:`cell_fits`; height, width: the image before padding.
        cell_label: (gh, gw) int32, the model whose interior holds the cell, -1 if none.
        near: (K, gh, gw) bool, cells on or next to model ``k``'s region.
        is_plane: (K,) bool; normal (K, 3), offset (K,) for planes; axis_point (K, 3),
            axis_dir (K, 3), radius (K,) for cylinders (rows of the other kind unused).
        pixel_k, sigma_coeff, sigma_margin: the tolerance ``pixel_k (sigma_coeff z^2 +
            sigma_margin)``.

    An interior cell's usable pixels take its model. A border-band cell (near a region,
    held by none) gives each usable pixel the nearest near model within the tolerance (the
    first on ties), or none. No label image is written: each labelled pixel goes straight to
    its model's run, in raster order; a model's run is sized for every pixel of its interior
    and border-band cells (at most ten times the image's pixels in all: the regions are
    disjoint, and a region's ring of cells is at most nine times its size).

    Returns ``start`` (K,) int64, ``stop`` (K,) int64, ``pixels`` (N,) int64 flat indices
    ``row * width + col`` and ``points`` (N, 3) float64: model ``k`` owns
    ``pixels[start[k]:stop[k]]``, increasing.
    """
    gh, gw = cell_label.shape
    K = near.shape[0]
    candidates, n_candidates = _near_models(cell_label, near)
    capacity = np.zeros(K, dtype=np.int64)
    for cell in range(gh * gw):
        own = cell_label[cell // gw, cell % gw]
        if own >= 0:
            capacity[own] += c * c
        for i in range(n_candidates[cell]):
            capacity[candidates[cell, i]] += c * c
    start = np.zeros(K, dtype=np.int64)
    for k in range(1, K):
        start[k] = start[k - 1] + capacity[k - 1]
    stop = start.copy()
    total = start[K - 1] + capacity[K - 1] if K else 0
    pixels = np.empty(total, dtype=np.int64)
    points = np.empty((total, 3))
    for r in range(height):
        gi = r // c
        for gj in range(gw):
            own, cell = cell_label[gi, gj], gi * gw + gj
            m = n_candidates[cell]
            if own < 0 and m == 0:
                continue
            for q in range(gj * c, min(gj * c + c, width)):
                if not _usable(p, valid, r, q):
                    continue
                x, y, z = p[r, q, 0], p[r, q, 1], p[r, q, 2]
                k = own if own >= 0 else _nearest_model(
                    x, y, z, candidates[cell], m, is_plane, normal, offset, axis_point,
                    axis_dir, radius, pixel_k * (sigma_coeff * z * z + sigma_margin))
                if k >= 0:
                    i = stop[k]
                    pixels[i] = r * width + q
                    points[i, 0], points[i, 1], points[i, 2] = x, y, z
                    stop[k] = i + 1
    return start, stop, pixels, points


@_jit
def compatible_components(planar, normal, mean, gh, gw, grow_cos, grow_slope, sigma_coeff,
                          sigma_margin):
    """Step 3's components ``(gh * gw,)`` int64: planar cells joined by compatible
    4-neighbour links (the test of ``organized._compatible_components``), numbered by their
    first cell in raster order, then every other cell a singleton, in raster order."""
    n = gh * gw
    parent = np.arange(n)
    for a in range(n):
        if not planar[a]:
            continue
        for b in (a + 1, a + gw):
            if (b == a + 1 and (a + 1) % gw == 0) or b >= n or not planar[b]:
                continue
            d0, d1, d2 = mean[b, 0] - mean[a, 0], mean[b, 1] - mean[a, 1], mean[b, 2] - mean[a, 2]
            z = 0.5 * (mean[a, 2] + mean[b, 2])
            tol = grow_slope * np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) + (sigma_coeff * (z * z)
                                                                       + sigma_margin)
            cos = (normal[a, 0] * normal[b, 0] + normal[a, 1] * normal[b, 1]
                   + normal[a, 2] * normal[b, 2])
            da = abs(normal[a, 0] * d0 + normal[a, 1] * d1 + normal[a, 2] * d2)
            db = abs(normal[b, 0] * d0 + normal[b, 1] * d1 + normal[b, 2] * d2)
            if cos >= grow_cos and da <= tol and db <= tol:
                ra, rb = a, b
                while parent[ra] != ra:
                    ra = parent[ra]
                while parent[rb] != rb:
                    rb = parent[rb]
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)    # a root is its component's first cell
    comp = np.full(n, -1, dtype=np.int64)
    count = 0
    for a in range(n):
        if planar[a]:
            r = a
            while parent[r] != r:
                r = parent[r]
            if comp[r] < 0:
                comp[r] = count
                count += 1
            comp[a] = comp[r]
    for a in range(n):
        if not planar[a]:
            comp[a] = count
            count += 1
    return comp
