"""Compiled (numba) kernels of the geometric core around patch extraction: the normals of an
organized cloud, for :mod:`stablepose.camera`, and ICP for :mod:`stablepose.refine` (its
searches, its step, and each stage as one loop over both: :func:`icp_stage`); patch
extraction's own are in :mod:`stablepose.patches.kernels`.

**Organized normals.** :func:`organized_normals` is ``camera.organized_normals``' numpy path
(the reference, ``compiled=False``) in one pass over the pixels, with the same arithmetic in
the same order: the tests hold the two to the same bits. The numpy path makes a dozen
full-image arrays (padding, differences, masks, cross products); on an object crop it was most
of the time of cropping.

**The search within a short distance.** :func:`build_grid` sorts the scene points into a
uniform grid of cubic cells at least as wide as the distance (a counting sort, one pass), and
:func:`grid_nearest` finds each query's nearest scene point within the distance among the 27
cells around its own: exact, like a k-d tree, and cheaper when the distance is short (the
fine ICP stages and the fit scores: a few points a cell). For a wide distance the cells hold
hundreds of points each and a k-d tree is faster (:func:`build_tree`, :func:`tree_nearest`:
median splits of the widest axis, depth-first search that skips a far side beyond the best
distance found); smaller cells searched shell by shell, nearest first, were tried for the
wide stages and were slower than a tree (on 80 test crops, ICP 65 against 61 ms an object
with cells a quarter of the distance, 80 with half, against Open3D's tree then).

**The step.** Given the model points at the current pose and each one's nearest scene
point, one pass over the pairs within the correspondence distance sums what the closed-form
step needs, then solves it: the point-to-point motion (Horn 1987 / Umeyama 1991 without
scale: the SVD of the pairs' cross-covariance) or the linearised point-to-plane one (Chen and
Medioni 1992; Low 2004: the 6x6 normal equations, the rotation rebuilt from its three angles),
the same steps as Open3D's ``TransformationEstimationPointToPoint`` / ``...PointToPlane``
(the tests hold them to 1e-12), without the point cloud and pair list those need built at
every iteration.

Compiled on first use and cached
on disk (``cache=True``); imported by ``refine`` on the first ICP run (importing numba costs
about half a second).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["organized_normals", "facing_points", "even_stride", "moved_points", "build_grid",
           "grid_nearest", "build_tree", "tree_nearest", "align_step", "icp_stage"]

_jit = numba.njit(cache=True, nogil=True)


@_jit
def organized_normals(p, valid, max_depth_jump):
    """``camera.organized_normals`` of ``p`` (H, W, 3) float64 and ``valid`` (H, W) bool:
    ``(normals (H, W, 3) float64 unit or NaN, ok (H, W) bool)``."""
    H, W = valid.shape
    normals = np.full((H, W, 3), np.nan)
    ok = np.zeros((H, W), dtype=np.bool_)
    t = np.empty((2, 3))          # the tangents across rows (0) and across columns (1)
    for r in range(H):
        for c in range(W):
            if not valid[r, c]:
                continue
            z = p[r, c, 2]
            tol = max_depth_jump * z
            found = True
            for axis in range(2):
                ra, ca, rb, cb = (r + 1, c, r - 1, c) if axis == 0 else (r, c + 1, r, c - 1)
                after = (ra < H and ca < W and valid[ra, ca]
                         and abs(p[ra, ca, 2] - z) < tol)
                before = rb >= 0 and cb >= 0 and valid[rb, cb] and abs(p[rb, cb, 2] - z) < tol
                for a in range(3):
                    if after and before:
                        t[axis, a] = (p[ra, ca, a] - p[rb, cb, a]) / 2.0
                    elif after:
                        t[axis, a] = p[ra, ca, a] - p[r, c, a]
                    elif before:
                        t[axis, a] = -p[rb, cb, a] + p[r, c, a]
                found = found and (after or before)
            if not found:
                continue
            n0 = t[1, 1] * t[0, 2] - t[1, 2] * t[0, 1]
            n1 = t[1, 2] * t[0, 0] - t[1, 0] * t[0, 2]
            n2 = t[1, 0] * t[0, 1] - t[1, 1] * t[0, 0]
            norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            if not (np.isfinite(norm) and norm > 1e-12):
                continue
            n0, n1, n2 = n0 / norm, n1 / norm, n2 / norm
            if n0 * p[r, c, 0] + n1 * p[r, c, 1] + n2 * p[r, c, 2] > 0:
                n0, n1, n2 = -n0, -n1, -n2
            normals[r, c, 0], normals[r, c, 1], normals[r, c, 2] = n0, n1, n2
            ok[r, c] = True
    return normals, ok


@_jit
def facing_points(T, points, normals):
    """The model ``points`` (M, 3) whose outward ``normals`` (M, 3) face the camera at pose
    ``T`` (4, 4) model-to-camera, ``(R n) . (R p + t) < 0``, in their order; all of them
    when fewer than three do (a pose that shows almost nothing, e.g. behind the camera)."""
    mask = np.empty(len(points), dtype=np.bool_)
    for i in range(len(points)):
        dot = 0.0
        for a in range(3):
            rn = T[a, 0] * normals[i, 0] + T[a, 1] * normals[i, 1] + T[a, 2] * normals[i, 2]
            x = T[a, 0] * points[i, 0] + T[a, 1] * points[i, 1] + T[a, 2] * points[i, 2]
            dot += rn * (x + T[a, 3])
        mask[i] = dot < 0
    return points[mask] if np.count_nonzero(mask) >= 3 else points.copy()


@_jit
def even_stride(count, at_most):
    """Indices of at most ``at_most`` of ``count`` items, evenly spread, all when fewer:
    ``np.linspace(0, count - 1, at_most).round()``, the same numbers (none for
    ``at_most <= 0``, the first for 1)."""
    if count <= at_most:
        return np.arange(count)
    if at_most <= 1:
        return np.zeros(max(at_most, 0), dtype=np.int64)
    step = (count - 1) / (at_most - 1)
    index = np.empty(at_most, dtype=np.int64)
    for i in range(at_most):
        index[i] = np.int64(np.rint(i * step))
    index[at_most - 1] = count - 1
    return index


@_jit
def moved_points(T, points):
    """``points`` (N, 3) moved by the pose ``T`` (4, 4): ``R p + t``, (N, 3)."""
    out = np.empty_like(points)
    for i in range(len(points)):
        for a in range(3):
            out[i, a] = (T[a, 0] * points[i, 0] + T[a, 1] * points[i, 1]
                         + T[a, 2] * points[i, 2] + T[a, 3])
    return out


@_jit
def build_grid(points, cell):
    """The cells of ``points`` (N, 3) float64 in a grid of cubes of side ``cell`` (metres).

    Returns:
        ``(origin (3,), dims (3,) int64, starts (C + 1,) int64, order (N,) int64, sorted
        (N, 3))``: cell ``(i, j, k)`` (linear index ``(i dims[1] + j) dims[2] + k``) holds
        the points ``order[starts[c]:starts[c + 1]]``, which are ``sorted[starts[c]:...]``.
    """
    origin = np.empty(3)
    dims = np.empty(3, dtype=np.int64)
    for a in range(3):
        low, high = points[:, a].min(), points[:, a].max()
        origin[a] = low
        dims[a] = int((high - low) / cell) + 1
    keys = np.empty(len(points), dtype=np.int64)
    for i in range(len(points)):
        key = 0
        for a in range(3):
            key = key * dims[a] + min(int((points[i, a] - origin[a]) / cell), dims[a] - 1)
        keys[i] = key
    starts = np.zeros(dims[0] * dims[1] * dims[2] + 1, dtype=np.int64)
    for key in keys:
        starts[key + 1] += 1
    for c in range(1, len(starts)):
        starts[c] += starts[c - 1]
    filled = starts[:-1].copy()
    order = np.empty(len(points), dtype=np.int64)
    for i in range(len(points)):
        order[filled[keys[i]]] = i
        filled[keys[i]] += 1
    return origin, dims, starts, order, points[order]


@_jit
def grid_nearest(queries, origin, dims, starts, order, sorted_points, cell, distance):
    """Each query's nearest grid point within ``distance`` (metres, at most ``cell``).

    Args:
        queries: (Q, 3) float64, metres; origin ... sorted_points: :func:`build_grid`'s
            arrays for cells of side ``cell``.

    Returns:
        ``(squared (Q,) float64, index (Q,) int64)``: the squared distance (m^2) to and index
        of the nearest point; ``inf`` and -1 where no point lies within ``distance``.
    """
    squared = np.full(len(queries), np.inf)
    index = np.full(len(queries), -1, dtype=np.int64)
    home = np.empty(3, dtype=np.int64)
    for q in range(len(queries)):
        for a in range(3):
            # Clamped so that a far-away query cannot overflow; it then finds no cell.
            position = (queries[q, a] - origin[a]) / cell
            home[a] = int(np.floor(min(max(position, -2.0), dims[a] + 1.0)))
        best = distance * distance
        for i in range(max(home[0] - 1, 0), min(home[0] + 1, dims[0] - 1) + 1):
            for j in range(max(home[1] - 1, 0), min(home[1] + 1, dims[1] - 1) + 1):
                row = (i * dims[1] + j) * dims[2]
                for k in range(max(home[2] - 1, 0), min(home[2] + 1, dims[2] - 1) + 1):
                    for s in range(starts[row + k], starts[row + k + 1]):
                        d = 0.0
                        for a in range(3):
                            g = sorted_points[s, a] - queries[q, a]
                            d += g * g
                        if d < best or (d == best and index[q] < 0):
                            best, index[q] = d, order[s]
        if index[q] >= 0:
            squared[q] = best
    return squared, index


@_jit
def build_tree(points, leaf_size):
    """A k-d tree of ``points`` (N, 3) float64: each node splits its points at the median of
    its widest axis (a selection, not a sort), down to leaves of at most ``leaf_size`` points.

    Returns:
        ``(split_axis, split_value, children, ranges, order, sorted)``: per node its split
        axis (-1 for a leaf) and value (metres), its two children (``(nodes, 2)`` int64, the
        lower side first) and its points ``sorted[ranges[n, 0]:ranges[n, 1]]``, which are
        ``points[order[...]]``.
    """
    n = len(points)
    order = np.arange(n)
    most = 2 * (n // max(leaf_size // 2, 1)) + 3
    split_axis = np.full(most, -1, dtype=np.int64)
    split_value = np.zeros(most)
    children = np.zeros((most, 2), dtype=np.int64)
    ranges = np.zeros((most, 2), dtype=np.int64)
    ranges[0, 1] = n
    pending = np.empty(most, dtype=np.int64)
    pending[0], n_pending, n_nodes = 0, 1, 1
    while n_pending > 0:
        n_pending -= 1
        node = pending[n_pending]
        lo, hi = ranges[node, 0], ranges[node, 1]
        if hi - lo <= leaf_size:
            continue
        axis, widest = 0, -1.0
        for a in range(3):
            low, high = np.inf, -np.inf
            for i in range(lo, hi):
                low = min(low, points[order[i], a])
                high = max(high, points[order[i], a])
            if high - low > widest:
                axis, widest = a, high - low
        if not widest > 0:                       # coincident points: a leaf, however many
            continue
        middle = (lo + hi) // 2
        _select(order, points, axis, lo, hi, middle)
        split_axis[node] = axis
        split_value[node] = points[order[middle], axis]
        for side in range(2):
            child = n_nodes + side
            children[node, side] = child
            ranges[child, 0], ranges[child, 1] = (lo, middle) if side == 0 else (middle, hi)
            pending[n_pending] = child
            n_pending += 1
        n_nodes += 2
    return (split_axis[:n_nodes].copy(), split_value[:n_nodes].copy(),
            children[:n_nodes].copy(), ranges[:n_nodes].copy(), order, points[order])


@_jit
def _select(order, points, axis, lo, hi, k):
    """Reorder ``order[lo:hi]`` so that ``order[k]`` is the point of rank ``k - lo`` along
    ``axis``, none before it greater and none after it smaller (Hoare's selection, the
    median of three as pivot)."""
    left, right = lo, hi - 1
    while right > left:
        a = points[order[left], axis]
        b = points[order[(left + right) // 2], axis]
        c = points[order[right], axis]
        pivot = max(min(a, b), min(max(a, b), c))
        i, j = left, right
        while i <= j:
            while points[order[i], axis] < pivot:
                i += 1
            while points[order[j], axis] > pivot:
                j -= 1
            if i <= j:
                order[i], order[j] = order[j], order[i]
                i += 1
                j -= 1
        if k <= j:
            right = j
        elif k >= i:
            left = i
        else:
            return


@_jit
def tree_nearest(queries, split_axis, split_value, children, ranges, order, sorted_points,
                 distance):
    """Each query's nearest point within ``distance`` (metres), from :func:`build_tree`'s arrays.

    Depth first, the query's side of each split first; a far side is visited only while its
    split plane lies within the best distance found so far.

    Returns:
        ``(squared (Q,) float64, index (Q,) int64)`` as :func:`grid_nearest`: ``inf`` and -1
        where no point lies within ``distance``; of equally near points, the first reached.
    """
    squared = np.full(len(queries), np.inf)
    index = np.full(len(queries), -1, dtype=np.int64)
    stack = np.empty(128, dtype=np.int64)       # depth ~ log2(N / leaf): far below 128
    plane_gap = np.empty(128)
    for q in range(len(queries)):
        best, found = distance * distance, -1
        stack[0], plane_gap[0], top = 0, 0.0, 1
        while top > 0:
            top -= 1
            node = stack[top]
            if plane_gap[top] > best:
                continue
            while split_axis[node] >= 0:
                offset = queries[q, split_axis[node]] - split_value[node]
                near, far = ((children[node, 0], children[node, 1]) if offset < 0
                             else (children[node, 1], children[node, 0]))
                if offset * offset <= best:
                    stack[top], plane_gap[top] = far, offset * offset
                    top += 1
                node = near
            for s in range(ranges[node, 0], ranges[node, 1]):
                d = 0.0
                for a in range(3):
                    g = sorted_points[s, a] - queries[q, a]
                    d += g * g
                if d < best or (d == best and found < 0):
                    best, found = d, order[s]
        if found >= 0:
            squared[q], index[q] = best, found
    return squared, index


@_jit
def _point_to_point(moved, target, found, partners):
    """The rigid motion (4, 4) taking the found points closest to their partners."""
    n = 0
    mine = np.zeros(3)
    yours = np.zeros(3)
    cross = np.zeros((3, 3))
    for i in range(len(moved)):
        if found[i]:
            j = partners[i]
            n += 1
            for a in range(3):
                mine[a] += moved[i, a]
                yours[a] += target[j, a]
                for b in range(3):
                    cross[a, b] += moved[i, a] * target[j, b]
    mine /= n
    yours /= n
    for a in range(3):
        for b in range(3):
            cross[a, b] -= n * mine[a] * yours[b]
    U, _, Vt = np.linalg.svd(cross)
    flip = np.eye(3)
    flip[2, 2] = np.sign(np.linalg.det(U @ Vt))  # a rotation, not a mirror
    R = Vt.T @ flip @ U.T
    delta = np.eye(4)
    delta[:3, :3] = R
    delta[:3, 3] = yours - R @ mine
    return delta


@_jit
def _point_to_plane(moved, target, normals, found, partners):
    """The motion (4, 4) minimising the found pairs' point-to-plane distances to first order
    in the rotation, and False when the normal equations are singular (then the identity)."""
    JTJ = np.zeros((6, 6))
    JTr = np.zeros(6)
    J = np.zeros(6)
    for i in range(len(moved)):
        if found[i]:
            j = partners[i]
            p0, p1, p2 = moved[i, 0], moved[i, 1], moved[i, 2]
            n0, n1, n2 = normals[j, 0], normals[j, 1], normals[j, 2]
            J[0], J[1], J[2] = p1 * n2 - p2 * n1, p2 * n0 - p0 * n2, p0 * n1 - p1 * n0
            J[3], J[4], J[5] = n0, n1, n2
            r = (p0 - target[j, 0]) * n0 + (p1 - target[j, 1]) * n1 + (p2 - target[j, 2]) * n2
            for a in range(6):
                JTr[a] += J[a] * r
                for b in range(6):
                    JTJ[a, b] += J[a] * J[b]
    delta = np.eye(4)
    try:
        x = np.linalg.solve(JTJ, -JTr)
    except Exception:  # numba raises LinAlgError on an exactly singular system
        return delta, False
    if not np.all(np.isfinite(x)):
        return delta, False
    ca, cb, cg = np.cos(x[0]), np.cos(x[1]), np.cos(x[2])
    sa, sb, sg = np.sin(x[0]), np.sin(x[1]), np.sin(x[2])
    delta[0, 0], delta[0, 1], delta[0, 2] = cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa
    delta[1, 0], delta[1, 1], delta[1, 2] = sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa
    delta[2, 0], delta[2, 1], delta[2, 2] = -sb, cb * sa, cb * ca          # Rz(g) Ry(b) Rx(a)
    delta[0, 3], delta[1, 3], delta[2, 3] = x[3], x[4], x[5]
    return delta, True


@_jit
def _largest_motion(delta, points):
    """How far (metres) ``delta`` (4, 4) moves any of ``points`` (N, 3)."""
    largest = 0.0
    for i in range(len(points)):
        s = 0.0
        for a in range(3):
            moved = delta[a, 3] - points[i, a]
            for b in range(3):
                moved += delta[a, b] * points[i, b]
            s += moved * moved
        largest = max(largest, s)
    return np.sqrt(largest)


@_jit
def align_step(moved, squared, partners, target, normals, distance, plane):
    """One ICP iteration's motion.

    Args:
        moved: (K, 3) float64 model points at the current pose, camera frame, metres.
        squared, partners: (K,) float64 squared distance (m^2) to and (K,) int index of each
            one's nearest point in ``target``.
        target: (N, 3) float64 scene points; normals: (N, 3) their unit normals (read only
            when ``plane``; any (N, 3) array otherwise).
        distance: the correspondence distance, metres: pairs farther apart are left out.
        plane: point-to-plane (True) or point-to-point (False). A point-to-plane motion that
            moves any point of ``moved`` farther than ``distance``, or whose equations are
            singular, is replaced by the point-to-point one (a sliding direction; see
            :mod:`stablepose.refine`).

    Returns:
        ``(delta (4, 4), motion, pairs)``: the motion to apply on the left of the pose, how
        far (metres) it moves the farthest-moved point of ``moved``, and the number of pairs
        used; with fewer than 3 pairs, the identity and motion 0.
    """
    found = squared <= distance * distance
    pairs = int(np.count_nonzero(found))
    if pairs < 3:
        return np.eye(4), 0.0, pairs
    if plane:
        delta, solved = _point_to_plane(moved, target, normals, found, partners)
        if solved:
            motion = _largest_motion(delta, moved)
            if motion <= distance:
                return delta, motion, pairs
    delta = _point_to_point(moved, target, found, partners)
    return delta, _largest_motion(delta, moved), pairs


@_jit
def icp_stage(T, model, model_normals, cull, at_most, use_grid, grid, tree, target, normals,
              plane, distance, iterations, cull_every, converged):
    """One ICP stage of ``refine.IcpScene``: at most ``iterations`` steps from pose ``T``.

    Args:
        T: (4, 4) starting pose, model to camera; model, model_normals: (M, 3) the model's
            points and outward normals (read only with ``cull``).
        cull: align the camera-facing model points only (:func:`facing_points`), chosen
            again every ``cull_every`` steps; at_most: align at most this many of them,
            evenly spread (:func:`even_stride`; 0 for all).
        use_grid, grid, tree: the scene's search: :func:`grid_nearest` with ``grid`` (the
            arrays of :func:`build_grid` and the cell side), or else :func:`tree_nearest`
            with ``tree`` (those of :func:`build_tree`); the other is never read.
        target, normals, plane, distance: as for :func:`align_step`.
        converged: the stage ends once a step moves no aligned point farther (metres), or
            when fewer than three pairs are found.

    Returns:
        The pose (4, 4) after the stage.
    """
    source = model
    for step in range(iterations):
        if step % cull_every == 0:
            source = facing_points(T, model, model_normals) if cull else model
            if at_most > 0:
                source = source[even_stride(len(source), at_most)]
        moved = moved_points(T, source)
        if use_grid:
            squared, partners = grid_nearest(moved, grid[0], grid[1], grid[2], grid[3],
                                             grid[4], grid[5], distance)
        else:
            squared, partners = tree_nearest(moved, tree[0], tree[1], tree[2], tree[3],
                                             tree[4], tree[5], distance)
        delta, motion, pairs = align_step(moved, squared, partners, target, normals, distance,
                                          plane)
        if pairs < 3:
            break
        T = delta @ T
        if motion < converged:
            break
    return T
