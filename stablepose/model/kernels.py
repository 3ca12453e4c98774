"""Compiled (numba) farthest point sampling, for :func:`stablepose.model.pointnet2.
farthest_point_sample` on CPU tensors.

The torch loop runs four small tensor operations per sample (a few microseconds each, most of
it dispatch); inference samples 32 centroids of each 128-point patch and 16 of each 32, so the
loop cost several milliseconds an object. One compiled pass per sample does the same float32
arithmetic in the same order (the tests hold the two paths to the same indices). Compiled on
first use and cached on disk; imported on first use (importing numba costs about half a
second).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["farthest_points"]


@numba.njit(cache=True, nogil=True)
def farthest_points(points, n_samples, starts):
    """Farthest point sampling of each cloud.

    Args:
        points: (B, N, 3) float32 or float64, metres.
        n_samples: S, ``1 <= S <= N``.
        starts: (B,) int64, each cloud's first sample.

    Returns:
        (B, S) int64: each next sample is the point whose squared distance to the chosen set
        is largest (ties: the lowest index).
    """
    B, N = points.shape[0], points.shape[1]
    chosen = np.empty((B, n_samples), dtype=np.int64)
    nearest = np.empty(N, dtype=points.dtype)
    for b in range(B):
        nearest[:] = np.inf
        current = starts[b]
        for s in range(n_samples):
            chosen[b, s] = current
            x, y, z = points[b, current, 0], points[b, current, 1], points[b, current, 2]
            farthest = 0
            for i in range(N):
                dx, dy, dz = points[b, i, 0] - x, points[b, i, 1] - y, points[b, i, 2] - z
                d = dx * dx + dy * dy + dz * dz
                if d < nearest[i]:
                    nearest[i] = d
                if nearest[i] > nearest[farthest]:
                    farthest = i
            current = farthest
    return chosen
