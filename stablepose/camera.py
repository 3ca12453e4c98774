"""Pinhole camera: intrinsics, depth -> organized points, projection, organized normals.

Depth images are ``(H, W)`` in metres; a pixel with depth 0, negative or NaN is invalid.
Organized points are ``(H, W, 3)`` in the camera frame (x right, y down, z forward), with
NaN at invalid pixels so that forgetting the ``valid`` mask shows up instead of silently
adding points at the origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stablepose.checks import positive

__all__ = ["Camera", "depth_to_points", "project", "organized_normals", "MAX_DEPTH",
           "FIELD_OF_VIEW_DEG", "as_depth", "check_metres"]

#: Depths (metres) beyond which an image is taken to be in other units: depth sensors for
#: object poses see up to a few metres.
MAX_DEPTH = 50.0

#: Fields of view (degrees, per image axis) a camera can have: outside, the focal length is
#: in other units than pixels.
FIELD_OF_VIEW_DEG = (1.0, 170.0)


def check_metres(depth, name: str = "depth") -> None:
    """A ValueError naming ``name`` when the median of the valid (finite, positive) values of
    ``depth`` exceeds :data:`MAX_DEPTH`: millimetres or raw sensor units passed as metres.
    Reads at most about 10 000 evenly spaced values (a whole frame's median took 6 ms)."""
    d = np.asarray(depth, dtype=np.float64).ravel()
    d = d[::max(1, d.size // 10_000)]
    valid = d[np.isfinite(d) & (d > 0)]
    if len(valid) and np.median(valid) > MAX_DEPTH:
        raise ValueError(f"{name}: its valid pixels' median is about {np.median(valid):.4g}, "
                         f"more than {MAX_DEPTH:g} m; expected metres (millimetres or raw sensor "
                         f"units? BOP's depth_scale converts them)")


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics.

    Attributes:
        K: (3, 3) float, pixels; ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.
        width: image width in pixels.
        height: image height in pixels.
    """

    K: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError(f"Camera.K: expected a finite (3, 3) matrix, found shape {K.shape}")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
            raise ValueError(f"Camera.K: expected fx, fy > 0 and last row (0, 0, 1), found {K}")
        if abs(K[0, 1]) > 1e-9 * K[0, 0] or K[1, 0] != 0:
            raise ValueError(f"Camera.K: expected no skew (K[0, 1] = K[1, 0] = 0: the kit's "
                             f"back-projection has none), found {K[0, 1]} and {K[1, 0]}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"Camera: width and height must be positive, found "
                             f"{self.width}x{self.height}")
        low, high = FIELD_OF_VIEW_DEG
        for name, focal, size in (("fx", K[0, 0], int(self.width)),
                                  ("fy", K[1, 1], int(self.height))):
            fov = float(np.degrees(2 * np.arctan(size / (2 * focal))))
            if not low <= fov <= high:
                raise ValueError(f"Camera.K: {name} = {focal:.6g} px gives a field of view of "
                                 f"{fov:.4g} degrees over {size} px, expected {low:g} to "
                                 f"{high:g} (focal length in mm or metres instead of pixels?)")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @classmethod
    def from_intrinsics(cls, fx: float, fy: float, cx: float, cy: float,
                        width: int, height: int) -> Camera:
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(K, width, height)

    @classmethod
    def tless_primesense(cls) -> Camera:
        """T-LESS Primesense Carmine 1.09 test camera (BOP ``camera_primesense.json``), 720x540."""
        return cls.from_intrinsics(1075.65091572, 1073.90347929, 360.0, 270.0, 720, 540)

    def scaled(self, factor: float) -> Camera:
        """The same camera with the image resized by ``factor`` (e.g. 0.5 for half size)."""
        factor = positive(factor, "factor")
        K = self.K.copy()
        K[:2] *= factor
        return Camera(K, round(self.width * factor), round(self.height * factor))


def as_depth(depth, name: str = "depth") -> np.ndarray:
    """``depth`` as an (H, W) float64 image; a ValueError naming it when it has another shape
    or is not numbers (a bool mask passed as depth would read as 1 m everywhere)."""
    d = np.asarray(depth)
    if d.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected depths in metres (floats), found dtype {d.dtype}")
    if d.ndim != 2:
        raise ValueError(f"{name}: expected an (H, W) depth image in metres, found shape "
                         f"{d.shape}")
    return d.astype(np.float64)


def _check_depth(depth, camera: Camera | None = None) -> np.ndarray:
    d = as_depth(depth)
    if camera is not None and d.shape != (camera.height, camera.width):
        raise ValueError(f"depth: shape {d.shape} does not match the camera's "
                         f"(height, width) = ({camera.height}, {camera.width})")
    return d


def depth_to_points(depth, camera: Camera, offset: tuple[int, int] = (0, 0)):
    """Back-project a depth image to an organized point cloud.

    Args:
        depth: (H, W) float, metres; 0, negative or NaN marks a pixel without depth.
        camera: intrinsics of the full image.
        offset: (row, col) of ``depth[0, 0]`` in the full image, for crops.

    Returns:
        points: (H, W, 3) float64, metres, camera frame; NaN where invalid.
        valid: (H, W) bool.
    """
    d = _check_depth(depth, camera if offset == (0, 0) else None)
    valid = np.isfinite(d) & (d > 0)
    rows = np.arange(d.shape[0], dtype=np.float64)[:, None] + offset[0]
    cols = np.arange(d.shape[1], dtype=np.float64)[None, :] + offset[1]
    z = np.where(valid, d, np.nan)
    x = (cols - camera.cx) / camera.fx * z
    y = (rows - camera.cy) / camera.fy * z
    return np.stack([x, y, z], axis=-1), valid


def project(points, camera: Camera) -> np.ndarray:
    """Project camera-frame points ``(N, 3)`` (metres, z > 0) to pixels ``(N, 2)`` as (u, v)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), found {p.shape}")
    if np.any(p[:, 2] <= 0):
        raise ValueError("points: every point must be in front of the camera (z > 0)")
    uvw = p @ camera.K.T
    return uvw[:, :2] / uvw[:, 2:3]


def organized_normals(points, valid, max_depth_jump: float = 0.03, compiled: bool = True):
    """Unit normals of an organized cloud from central differences, robust at depth edges.

    At each pixel the tangents are the differences to the left/right and up/down neighbours;
    where the two sides of a pixel differ a lot in depth (an occlusion edge), the one-sided
    difference towards the closer-in-depth neighbour is used instead, so normals never
    straddle an edge. Normals are oriented towards the camera (``n . p < 0``).

    Args:
        points: (H, W, 3) float, metres; invalid entries may be NaN.
        valid: (H, W) bool.
        max_depth_jump: relative depth difference (fraction of z) above which two neighbours
            are taken to lie on different surfaces.
        compiled: the one-pass compiled kernel (``stablepose.kernels.organized_normals``,
            the same bits); False runs the numpy reference below.

    Returns:
        normals: (H, W, 3) float64, unit; NaN where no normal could be computed.
        ok: (H, W) bool, valid pixels that got a normal.
    """
    p = np.asarray(points, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if p.ndim != 3 or p.shape[2] != 3 or valid.shape != p.shape[:2]:
        raise ValueError(f"points/valid: expected (H, W, 3) and (H, W), found {p.shape} and "
                         f"{valid.shape}")
    if compiled:
        from stablepose import kernels

        return kernels.organized_normals(np.ascontiguousarray(p), valid, float(max_depth_jump))
    p = np.where(valid[..., None], p, np.nan)
    z = p[..., 2]

    def tangent(axis: int) -> np.ndarray:
        pad = [(1, 1) if a == axis else (0, 0) for a in range(2)] + [(0, 0)]
        q = np.pad(p, pad, constant_values=np.nan)
        sl = [slice(None)] * 2
        sl[axis] = slice(2, None)
        after = q[tuple(sl)]
        sl[axis] = slice(None, -2)
        before = q[tuple(sl)]
        tol = max_depth_jump * z
        fwd_ok = np.abs(after[..., 2] - z) < tol
        bwd_ok = np.abs(before[..., 2] - z) < tol
        central = (after - before) / 2.0
        t = np.where((fwd_ok & bwd_ok)[..., None], central,
                     np.where(fwd_ok[..., None], after - p, before * -1 + p))
        return np.where((fwd_ok | bwd_ok)[..., None], t, np.nan)

    with np.errstate(invalid="ignore"):
        n = np.cross(tangent(1), tangent(0))
        norm = np.linalg.norm(n, axis=-1, keepdims=True)
        ok = valid & np.isfinite(norm[..., 0]) & (norm[..., 0] > 1e-12)
        n = np.where(ok[..., None], n / np.where(ok[..., None], norm, 1.0), np.nan)
        flip = np.sum(n * p, axis=-1) > 0
    n[flip] *= -1.0
    return n, ok
