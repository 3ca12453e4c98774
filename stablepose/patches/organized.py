"""CAPE-style plane and cylinder extraction from an organized point cloud.

After Proenca & Gao, "Fast Cylinder and Plane Extraction from Depth Cameras for Visual
Odometry" (IROS 2018), written from the paper's description in numpy:

1. **Cells.** The ``(H, W)`` image is tiled into ``c x c`` cells. A cell is usable if at least
   half its pixels have depth and no depth jump appears along its middle row or column.
   Per cell, the sufficient statistics ``n``, ``sum p`` and ``sum p p^T`` come from one
   gather of the cells' pixels and batched matrix products; the plane fit is the smallest
   eigenvector of the scatter, and the cell is *planar* if its fit RMS is within the
   depth-noise bound ``sigma(z) = 1.425e-3 z^2 + margin`` (metres; the Kinect model CAPE
   uses, in mm ``1.425e-6 z^2``). On crops the cell size adapts: cells grow until the cell normals'
   estimated angular error is small (``max_normal_noise_deg``), so noisy depth gets ~10 px
   cells and noise-free depth keeps 4 px ones.
2. **Seeds.** A 2D histogram of the planar cells' normals (camera-facing, so ``(n_x, n_y)``
   identifies a normal; 20 x 20 bins over ``[-1, 1]^2``, which, unlike polar/azimuth bins, has
   no singularity at the frontal normal). The fullest bin's lowest-MSE cell seeds a region;
   seeding stops when the fullest bin holds fewer than ``min_seed_cells`` cells.
3. **Growing.** Two 4-neighbour planar cells are *compatible* if their normals agree
   (``cos >= grow_cos``) and each centroid lies near the other's plane. Because the test is
   symmetric and between neighbours (as in CAPE, so a region can follow a cylinder's gently
   turning normals), the region grown from a seed is its connected component in the graph
   of compatible cells: found once for all seeds (a labelling of the link graph drawn on an
   image, ``scipy.ndimage.label``; compiled: a union-find over the links).
4. **Plane or cylinder.** A region whose merged scatter has ``l1 / l0 > plane_ratio`` is a
   plane. Otherwise, with at least ``min_cylinder_cells`` cells, a cylinder is tried: axis =
   smallest eigenvector of ``sum n n^T`` of the cell normals (the covariance of
   ``[normals; -normals]``), centroids projected onto the plane normal to the axis, RANSAC over
   cell triplets with the closed-form circle through three points, least-squares refit on the
   inliers; the model with the lower error wins. A region that is neither (pairwise growing
   can chain across a blunt edge) is split into planes grown against their seed's normal.
5. **Merging.** Planes close on the cell grid with agreeing normals and offsets are merged.
6. **Pixels.** Cells well inside a region keep all their pixels. Pixels of the cells along a
   region's border, and of the cells just outside it, go to the nearest model within
   ``pixel_k * sigma(z)`` (numpy: one vectorised pass per model; compiled: one pass over the
   image that also groups the pixels and points by model). Models are refit on their final
   pixels.

Patches are returned largest first (ties: smallest first pixel). The steps are public one
by one too (:func:`cell_statistics`, :func:`compatible_components`, :func:`seed_regions`,
:func:`classify_regions`, :func:`merge_planes`, :func:`assign_pixels`), for teaching.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from stablepose.checks import integer, positive
from stablepose.geometry import perpendicular_basis
from stablepose.patches.types import Patch, cylinder_distance, cylinder_normals, plane_distance

__all__ = ["PatchParams", "extract_patches", "auto_cell_size", "depth_sigma", "CellStats",
           "cell_statistics", "compatible_links", "compatible_components", "seed_regions",
           "classify_regions", "merge_planes", "assign_pixels"]


@dataclass(frozen=True)
class PatchParams:
    """Parameters of :func:`extract_patches`. Lengths in metres.

    Attributes:
        cell_size: cell side in pixels; None picks :func:`auto_cell_size` (20 for 640x480,
            4-8 for object crops).
        stats_stride: use every ``stride``-th pixel per row and column for the cell
            statistics (1 = all); None picks 2 for cells of 16 px or more, else 1. A plane
            fit from 100 of a 20x20 cell's 400 pixels is as good for the planarity test
            and 3-4x cheaper. Pixel assignment always uses every pixel.
        max_normal_noise_deg: with ``cell_size=None``, cells grow (up to 20 px) until the
            angular standard error of the cell normals, estimated from the cells' own fit
            residuals, is below this (at ``normal_noise_percentile``). Noisy depth on a small
            object needs cells of ~10 px for usable normals; noise-free depth keeps the small
            cells.
        normal_noise_percentile: which percentile of the cells' normal errors must meet
            ``max_normal_noise_deg``. Not the median: on quantised depth (real sensors) many
            small cells see one depth step only, fit with zero residual, and would hide the
            noise.
        min_valid_fraction: a cell needs at least this fraction of pixels with depth (CAPE 0.5).
        depth_jump: relative depth jump ``|dz| / z`` between neighbouring pixels along a
            cell's middle row or column that makes the cell unusable.
        sigma_coeff: depth noise ``sigma(z) = sigma_coeff z^2 + sigma_margin``; 1.425e-3 per
            metre is CAPE's Kinect value (1.425e-6 per mm).
        sigma_margin: the constant part of ``sigma(z)``.
        planar_k: a cell is planar if its plane-fit RMS is at most ``planar_k * sigma(z)``.
        n_bins: normal histogram bins per axis (CAPE 20).
        min_seed_cells: stop seeding when the fullest histogram bin holds fewer cells (CAPE 5 for
            20 px cells; 2 here so that small faces of object crops are seeded).
        grow_cos: minimum cosine between neighbouring cells' normals (cos 20 deg; CAPE 15 deg
            for 20 px cells, wider here because a small cell on a small cylinder turns more).
        grow_slope: neighbour centroid distance to a cell's plane allowed per metre of
            centroid separation (on top of ``sigma(z)``); 0.15 ~ sin(15 deg / 2) lets regions
            follow a curved surface as far as the normal test does.
        min_region_cells: smallest region kept, in cells.
        plane_ratio: a region is a plane if its scatter eigenvalues satisfy ``l1 / l0``
            above this (CAPE 100).
        min_cylinder_cells: smallest region for which a cylinder is tried (CAPE: more than 5).
        cylinder_iters: RANSAC hypotheses (cell triplets) per cylinder fit.
        cylinder_k: cell-centroid inlier distance for the circle, in ``sigma(z)``.
        cylinder_min_inliers: fraction of the region's pixels the cylinder must explain.
        min_radius, max_radius: plausible cylinder radii; outside, the plane is kept.
        merge_cos: minimum normal cosine to merge two planes.
        merge_k: maximum distance of each plane's centroid to the other plane, in
            ``sigma(z)``, to merge them.
        merge_gap: planes whose cells come within this many cells of each other may merge.
        pixel_k: a border pixel joins a model if within ``pixel_k * sigma(z)`` of it.
        min_patch_pixels: patches with fewer pixels after refinement are dropped.
        fit_max_points: final model refits use at most this many evenly spaced pixels.
        seed: seed of the cylinder RANSAC (results are deterministic for a given seed).
    """

    cell_size: int | None = None
    stats_stride: int | None = None
    max_normal_noise_deg: float = 4.0
    normal_noise_percentile: float = 90.0
    min_valid_fraction: float = 0.5
    depth_jump: float = 0.03
    sigma_coeff: float = 1.425e-3
    sigma_margin: float = 1.0e-3
    planar_k: float = 2.0
    n_bins: int = 20
    min_seed_cells: int = 2
    grow_cos: float = float(np.cos(np.deg2rad(20.0)))
    grow_slope: float = 0.15
    min_region_cells: int = 3
    plane_ratio: float = 100.0
    min_cylinder_cells: int = 4
    cylinder_iters: int = 64
    cylinder_k: float = 3.0
    cylinder_min_inliers: float = 0.8
    min_radius: float = 0.003
    max_radius: float = 0.5
    merge_cos: float = float(np.cos(np.deg2rad(10.0)))
    merge_k: float = 3.0
    merge_gap: int = 2
    pixel_k: float = 3.0
    min_patch_pixels: int = 50
    fit_max_points: int = 20000
    seed: int = 0

    def __post_init__(self):
        if self.cell_size is not None:
            integer(self.cell_size, "PatchParams.cell_size", 2)
        if self.stats_stride is not None:
            integer(self.stats_stride, "PatchParams.stats_stride", 1)
        for name, least in (("n_bins", 1), ("min_seed_cells", 1), ("min_region_cells", 1),
                            ("min_cylinder_cells", 3), ("cylinder_iters", 1), ("merge_gap", 0),
                            ("min_patch_pixels", 1), ("fit_max_points", 3), ("seed", 0)):
            integer(getattr(self, name), f"PatchParams.{name}", least)
        if not self.depth_jump > 0:  # inf: no depth-jump test
            raise ValueError(f"PatchParams.depth_jump: expected > 0, found {self.depth_jump}")
        for name in ("max_normal_noise_deg", "sigma_coeff", "planar_k",
                     "plane_ratio", "cylinder_k", "min_radius", "max_radius", "merge_k",
                     "pixel_k"):
            positive(getattr(self, name), f"PatchParams.{name}")
        for name in ("normal_noise_percentile",):
            if not 0 < getattr(self, name) <= 100:
                raise ValueError(f"PatchParams.{name}: expected a percentile in (0, 100], "
                                 f"found {getattr(self, name)}")
        for name in ("min_valid_fraction", "grow_cos", "cylinder_min_inliers", "merge_cos"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"PatchParams.{name}: expected a value in (0, 1], found "
                                 f"{getattr(self, name)}")
        for name in ("sigma_margin", "grow_slope"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"PatchParams.{name}: expected >= 0, found "
                                 f"{getattr(self, name)}")
        if self.min_radius >= self.max_radius:
            raise ValueError(f"PatchParams: min_radius {self.min_radius} must be below "
                             f"max_radius {self.max_radius}")


def auto_cell_size(height: int, width: int) -> int:
    """Cell side in pixels for an ``(height, width)`` image.

    20 px for full frames (CAPE's choice at 640x480: 24 x 32 = 768 cells); for object crops
    (shorter side under 400 px) ``shorter side / 40`` clipped to 4-8 px, so that a face of a few
    hundred pixels still covers several whole cells.
    """
    short = min(int(height), int(width))
    if short >= 400:
        return 20
    return int(np.clip(short // 40, 4, 8))


def depth_sigma(z, params: PatchParams) -> np.ndarray:
    """Depth noise bound ``sigma_coeff z^2 + sigma_margin`` (metres) at depth ``z`` (metres)."""
    return params.sigma_coeff * np.square(z) + params.sigma_margin


def _check_input(points, valid, screen: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The points as float64 and the pixels to use: ``valid`` (default all) and, with
    ``screen``, finite with ``z > 0``. The compiled kernels screen the points themselves, in
    the passes they make anyway, so the compiled path leaves it to them (``screen=False``)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 3:
        raise ValueError(f"points: expected an organized cloud (H, W, 3), found shape {p.shape}")
    if valid is not None:
        v = np.asarray(valid)
        if v.shape != p.shape[:2]:
            raise ValueError(f"valid: expected shape {p.shape[:2]} (the points' H, W), "
                             f"found {v.shape}")
    if not screen:
        return p, (np.ones(p.shape[:2], dtype=bool) if valid is None
                   else np.ascontiguousarray(v, dtype=bool))
    # The kernels' test: a sum of finite metres is finite, any NaN or inf makes it not.
    with np.errstate(invalid="ignore", over="ignore"):
        usable = (p[..., 2] > 0) & np.isfinite(p[..., 0] + p[..., 1] + p[..., 2])
    return p, usable if valid is None else np.logical_and(usable, v, out=usable)


@dataclass
class _Cells:
    """Per-cell statistics on a ``(gh, gw)`` grid; arrays are flat over cells."""

    gh: int
    gw: int
    size: int
    count: np.ndarray       # (C,) pixels used in the statistics
    s1: np.ndarray          # (C, 3) sum of points
    s2: np.ndarray          # (C, 3, 3) sum of outer products
    mean: np.ndarray        # (C, 3)
    normal: np.ndarray      # (C, 3), towards the camera
    mse: np.ndarray         # (C,) mean squared plane-fit residual
    usable: np.ndarray      # (C,) enough depth, no jump
    planar: np.ndarray      # (C,)


def _cell_statistics(p: np.ndarray, valid: np.ndarray, c: int, stride: int,
                     params: PatchParams, compiled: bool) -> _Cells:
    H, W = valid.shape
    gh, gw = H // c, W // c
    min_count = max(params.min_valid_fraction * len(range(0, c, stride)) ** 2, 3)
    if compiled:
        from stablepose.patches import kernels

        count, s1, s2, usable, mean, normal, mse = kernels.cell_fits(
            p, valid, c, stride, params.depth_jump, min_count)
        cells = _Cells(gh, gw, c, count, s1, s2, mean, normal, mse, usable, usable)
    else:
        cells = _cell_fits(p, valid, c, stride, min_count, params)
    bound = params.planar_k * depth_sigma(cells.mean[:, 2], params)
    cells.planar = cells.usable & (cells.mse <= bound**2)
    return cells


def _cell_fits(p: np.ndarray, valid: np.ndarray, c: int, stride: int, min_count: float,
               params: PatchParams) -> _Cells:
    """The numpy reference of :func:`stablepose.patches.kernels.cell_fits` (``planar`` unset)."""
    H, W = valid.shape
    gh, gw = H // c, W // c
    # Depth jumps along each cell's middle row and column, on every pixel.
    z = p[..., 2]
    mid_row = z[c // 2::c][:gh].reshape(gh, gw, c)
    mid_col = z[:, c // 2::c][:, :gw].reshape(gh, c, gw)
    with np.errstate(invalid="ignore"):
        jump_r = np.abs(np.diff(mid_row, axis=2)) > params.depth_jump * mid_row[..., 1:]
        jump_c = np.abs(np.diff(mid_col, axis=1)) > params.depth_jump * mid_col[:, 1:]
    jump = (jump_r.any(axis=2) | jump_c.any(axis=1)).ravel()

    # Sufficient statistics on the (possibly strided) pixels: gather each cell's points into
    # a (C, n, 3) block (zero where invalid), then batched matrix products give the sums.
    pix = _cell_pixels(gh, gw, c, stride, W)
    pts = np.take(p.reshape(-1, 3), pix, axis=0)        # take: far faster than fancy indexing
    ok = np.take(valid.ravel(), pix)
    pts.reshape(-1, 3)[np.flatnonzero(~ok)] = 0.0
    count = np.count_nonzero(ok, axis=1).astype(np.float64)
    s1 = np.matmul(np.ones(pix.shape[1]), pts)
    s2 = np.matmul(pts.transpose(0, 2, 1), pts)
    usable = (count >= min_count) & ~jump
    usable &= np.isfinite(s1).all(axis=1)

    n_cells = gh * gw
    mean = np.zeros((n_cells, 3))
    normal = np.zeros((n_cells, 3))
    mse = np.full(n_cells, np.inf)
    cells = _Cells(gh, gw, c, count, s1, s2, mean, normal, mse, usable, usable)
    idx = np.flatnonzero(usable)
    if idx.size:
        m, vals, nrm = _eig_cells(cells, idx)
        nrm[np.sum(nrm * m, axis=1) > 0] *= -1.0
        mean[idx], normal[idx], mse[idx] = m, nrm, vals[:, 0]
    return cells


@functools.lru_cache(maxsize=16)
def _cell_pixels(gh: int, gw: int, c: int, stride: int, width: int) -> np.ndarray:
    """Flat pixel indices ``(gh * gw, (c // stride)^2)`` of every cell's strided pixels.

    Cached (a video's frames share one grid); the array is read-only.
    """
    off = np.arange(0, c, stride)
    rows = (np.arange(gh)[:, None] * c + off)[:, None, :, None]     # (gh, 1, cs, 1)
    cols = (np.arange(gw)[:, None] * c + off)[None, :, None, :]     # (1, gw, 1, cs)
    pix = (rows * width + cols).reshape(gh * gw, -1)
    pix.flags.writeable = False
    return pix


def _eig_cells(cells: _Cells, idx: np.ndarray):
    """Per-cell plane fits of cells ``idx``: means (K, 3), eigenvalues (K, 3), normals (K, 3)."""
    return _fit_sums(cells.count[idx], cells.s1[idx], cells.s2[idx])


def _fit_sums(count, s1, s2):
    """Plane fits from point sums ``count (...)``, ``s1 (..., 3)``, ``s2 (..., 3, 3)``.

    Returns means (..., 3), scatter eigenvalues (..., 3) ascending (m^2) and plane normals
    (..., 3) (the eigenvector of the smallest eigenvalue, unit, unoriented). One fit goes to
    LAPACK's ``eigh``; a batch of them is solved in closed form (:func:`_fit_scatters`), as
    ``eigh`` costs microseconds per 3x3 matrix.
    """
    m = s1 / count[..., None]
    cov = s2 / count[..., None, None] - m[..., :, None] * m[..., None, :]
    if cov.ndim == 2:
        vals, vecs = np.linalg.eigh(cov)
        return m, np.maximum(vals, 0.0), vecs[:, 0]
    vals, normal = _fit_scatters(cov)
    return m, np.maximum(vals, 0.0), normal


def _fit_scatters(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (K, 3), ascending, and smallest eigenvectors (K, 3) of symmetric ``(K, 3, 3)``.

    With ``q = tr(A) / 3``, ``B = A - q I``, ``p = sqrt(tr(B^2) / 6)`` and
    ``phi = arccos(det(B) / (2 p^3)) / 3``, the eigenvalues are ``q + 2 p cos(phi + 2 pi k / 3)``
    (Smith 1961). The rows of ``A - l_0 I`` span the plane orthogonal to its eigenvector, so
    the longest cross product of two of them is that eigenvector. Where all three
    eigenvalues are equal any unit vector is one; z is returned.
    """
    a00, a11, a22 = cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2]
    a01, a02, a12 = cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12))
                / 6.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
           + a02 * (a01 * a12 - b11 * a02))
    safe_p = np.where(p > 0, p, 1.0)
    phi = np.arccos(np.clip(det / (2.0 * safe_p**3), -1.0, 1.0)) / 3.0
    high = q + 2.0 * p * np.cos(phi)
    low = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    c00, c11, c22 = a00 - low, a11 - low, a22 - low
    # Rows r0 = (c00, a01, a02), r1 = (a01, c11, a12), r2 = (a02, a12, c22).
    crosses = np.array([[a01 * a12 - a02 * c11, a02 * a01 - c00 * a12, c00 * c11 - a01 * a01],
                        [a01 * c22 - a02 * a12, a02 * a02 - c00 * c22, c00 * a12 - a01 * a02],
                        [c11 * c22 - a12 * a12, a12 * a02 - a01 * c22, a01 * a12 - c11 * a02]])
    length = np.sqrt(np.sum(crosses * crosses, axis=1))            # (3, K)
    best = np.argmax(length, axis=0)
    k = np.arange(len(q))
    normal = crosses[best, :, k]                                   # (K, 3)
    size = length[best, k]
    normal = np.where(size[:, None] > 0, normal / np.where(size > 0, size, 1.0)[:, None],
                      np.array([0.0, 0.0, 1.0]))
    return np.stack([low, 3.0 * q - high - low, high], axis=1), normal


def compatible_links(cells: CellStats, params: PatchParams | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Step 3's links, as numpy computes them: ``(a, b)``, (L,) ids of linked planar cells.

    Two neighbouring planar cells are linked when their normals agree (``grow_cos``) and each
    cell's mean lies within the depth-dependent tolerance of the other's plane.
    """
    params = params or PatchParams()
    gh, gw = cells.gh, cells.gw
    ids = np.arange(gh * gw).reshape(gh, gw)
    a = np.concatenate([ids[:, :-1].ravel(), ids[:-1, :].ravel()])
    b = np.concatenate([ids[:, 1:].ravel(), ids[1:, :].ravel()])
    ok = cells.planar[a] & cells.planar[b]
    a, b = a[ok], b[ok]
    na, nb = cells.normal[a], cells.normal[b]
    d = cells.mean[b] - cells.mean[a]
    tol = params.grow_slope * np.linalg.norm(d, axis=1) + depth_sigma(
        0.5 * (cells.mean[a, 2] + cells.mean[b, 2]), params)
    link = ((np.sum(na * nb, axis=1) >= params.grow_cos)
            & (np.abs(np.sum(na * d, axis=1)) <= tol) & (np.abs(np.sum(nb * d, axis=1)) <= tol))
    return a[link], b[link]


def _compatible_components(cells: _Cells, params: PatchParams, compiled: bool) -> np.ndarray:
    """Connected components ``(C,)`` of planar cells joined by compatible 4-neighbour links.

    Non-planar cells get their own singleton component (never used as regions).
    """
    if compiled:
        from stablepose.patches import kernels

        return kernels.compatible_components(cells.planar, cells.normal, cells.mean, cells.gh,
                                             cells.gw, params.grow_cos, params.grow_slope,
                                             params.sigma_coeff, params.sigma_margin)
    gh, gw = cells.gh, cells.gw
    a, b = compatible_links(cells, params)
    # The graph drawn on a (2 gh - 1, 2 gw - 1) image: cell (i, j) at pixel (2i, 2j), a link
    # at the pixel between its two cells; 4-connected labelling then joins exactly the cells
    # that a chain of links joins.
    image = np.zeros((2 * gh - 1, 2 * gw - 1), dtype=bool)
    image[::2, ::2] = cells.planar.reshape(gh, gw)
    image[(a // gw) + (b // gw), (a % gw) + (b % gw)] = True
    label, count = ndimage.label(image)
    comp = label[::2, ::2].ravel() - 1
    lonely = comp < 0                                       # non-planar cells: singletons
    comp[lonely] = count + np.arange(int(lonely.sum()))
    return comp


def _lowest_mse(cells: _Cells, cand: np.ndarray) -> int:
    """Position in ``cand`` (cell ids) of the cell with the lowest plane-fit MSE.

    MSEs within ``1e-12 z^2`` of the lowest (1 um rms at 1 m, far below any depth noise) tie,
    and the first such cell wins: on noise-free depth every planar cell's MSE is float64
    round-off of its sums, and which of those is smallest depends on the summation order.
    """
    mse = cells.mse[cand]
    return int(np.argmax(mse <= mse.min() + 1e-12 * np.max(cells.mean[cand, 2]) ** 2))


def _seed_regions(cells: _Cells, comp: np.ndarray, params: PatchParams) -> list[np.ndarray]:
    """Histogram seeding: regions (arrays of cell ids) in the order CAPE would grow them."""
    planar = np.flatnonzero(cells.planar)
    if planar.size == 0:
        return []
    nb = params.n_bins
    nxy = cells.normal[planar, :2]
    bins = np.clip(((nxy + 1.0) * 0.5 * nb).astype(np.int64), 0, nb - 1)
    bin_id = bins[:, 0] * nb + bins[:, 1]
    free = np.ones(planar.size, dtype=bool)
    cell_comp = comp[planar]
    regions = []
    while True:
        hist = np.bincount(bin_id[free], minlength=nb * nb)
        best = int(np.argmax(hist))
        if hist[best] < params.min_seed_cells:
            break
        cand = np.flatnonzero(free & (bin_id == best))
        seed = cand[_lowest_mse(cells, planar[cand])]
        members = cell_comp == cell_comp[seed]
        free &= ~members
        if members.sum() >= params.min_region_cells:
            regions.append(planar[members])
    return regions


def _scatter(cells: _Cells, idx: np.ndarray):
    """Merged plane fit of cells ``idx``: mean (3,), eigenvalues (3,), normal (3,)."""
    return _fit_sums(cells.count[idx].sum(), cells.s1[idx].sum(axis=0),
                     cells.s2[idx].sum(axis=0))


def _circle_through(pts: np.ndarray):
    """Circumcircles of triangles ``(T, 3, 2)``: centres (T, 2), radii (T,) (inf if flat)."""
    a, b, c = pts[:, 0], pts[:, 1], pts[:, 2]
    ab, ac = b - a, c - a
    det = 2.0 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    sq_b, sq_c = np.sum(ab**2, axis=1), np.sum(ac**2, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (ac[:, 1] * sq_b - ab[:, 1] * sq_c) / det
        uy = (ab[:, 0] * sq_c - ac[:, 0] * sq_b) / det
    centre = a + np.stack([ux, uy], axis=1)
    radius = np.hypot(ux, uy)
    flat = ~np.isfinite(radius)
    radius[flat] = np.inf
    centre[flat] = 0.0
    return centre, radius


def _fit_circle(uv: np.ndarray, w: np.ndarray):
    """Weighted algebraic (Kasa) circle fit to ``uv (N, 2)``: centre (2,), radius.

    Least squares for ``|x|^2 = 2 c . x + (r^2 - |c|^2)`` by its 3x3 normal equations, in
    coordinates centred on the weighted mean (which keeps them well conditioned).
    """
    mean = w @ uv / w.sum()
    x = uv - mean
    A = np.concatenate([2.0 * x, np.ones((len(x), 1))], axis=1)
    Aw = A * w[:, None]
    sol = np.linalg.lstsq(Aw.T @ A, Aw.T @ np.sum(x**2, axis=1), rcond=None)[0]  # may be singular
    centre = sol[:2]
    return centre + mean, float(np.sqrt(max(sol[2] + centre @ centre, 0.0)))


def _canonical(direction: np.ndarray) -> np.ndarray:
    return direction if direction[np.argmax(np.abs(direction))] >= 0 else -direction


def _distinct_triples(n: int, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` uniform random triples of distinct indices in ``[0, n)``, ``(count, 3)``, n >= 3.

    Triples drawn with replacement, those with a repeat rejected (the distribution of
    ``rng.choice(n, 3, replace=False)``, at one batched draw instead of one call per triple).
    """
    out = np.empty((0, 3), dtype=np.int64)
    while len(out) < count:
        t = rng.integers(0, n, size=(2 * count, 3))
        out = np.concatenate([out, t[(t[:, 0] != t[:, 1]) & (t[:, 0] != t[:, 2])
                                     & (t[:, 1] != t[:, 2])]])
    return out[:count]


def _fit_cylinder_cells(cells: _Cells, idx: np.ndarray, params: PatchParams,
                        rng: np.random.Generator):
    """CAPE's cell-level cylinder fit. Returns (model dict, inlier cell ids, mse) or None."""
    w = cells.count[idx]
    nrm, cen = cells.normal[idx], cells.mean[idx]
    axis = np.linalg.eigh((nrm * w[:, None]).T @ nrm)[1][:, 0]
    e1, e2 = perpendicular_basis(axis)
    uv = np.stack([cen @ e1, cen @ e2], axis=1)
    tri = _distinct_triples(len(idx), params.cylinder_iters, rng)
    centre, radius = _circle_through(uv[tri])
    tol = params.cylinder_k * depth_sigma(float(np.average(cen[:, 2], weights=w)), params)
    resid = np.abs(np.linalg.norm(uv[None] - centre[:, None], axis=2) - radius[:, None])
    plausible = (radius >= params.min_radius) & (radius <= params.max_radius)
    support = np.where(plausible, (resid <= tol) @ w, -1.0)
    best = int(np.argmax(support))
    if support[best] < params.cylinder_min_inliers * w.sum():
        return None
    inl = resid[best] <= tol
    centre, r = _fit_circle(uv[inl], w[inl])
    # One local optimisation step (LO-RANSAC): the inliers of the refit circle, refit.
    inl = np.abs(np.linalg.norm(uv - centre, axis=1) - r) <= tol
    if w[inl].sum() < params.cylinder_min_inliers * w.sum():
        return None
    centre, r = _fit_circle(uv[inl], w[inl])
    if not params.min_radius <= r <= params.max_radius:
        return None
    res = np.abs(np.linalg.norm(uv[inl] - centre, axis=1) - r)
    mse = float(np.average(res**2 + cells.mse[idx[inl]], weights=w[inl]))
    h = float(np.average(cen[inl] @ axis, weights=w[inl]))
    model = dict(axis_point=centre[0] * e1 + centre[1] * e2 + h * axis,
                 axis_dir=_canonical(axis), radius=r)
    return model, idx[inl], mse


def _classify_regions(cells: _Cells, regions: list[np.ndarray], params: PatchParams):
    """Plane or cylinder per region: list of (kind, cell ids, model dict)."""
    rng = np.random.default_rng(params.seed)
    out = []
    for idx in regions:
        m, vals, _ = _scatter(cells, idx)
        plane = _plane_model(cells, idx)
        if vals[1] > params.plane_ratio * vals[0]:
            out.append(("plane", idx, plane))
            continue
        cyl = None
        if len(idx) >= params.min_cylinder_cells:
            cyl = _fit_cylinder_cells(cells, idx, params, rng)
        if cyl is not None and cyl[2] < vals[0]:
            out.append(("cylinder", cyl[1], cyl[0]))
        elif np.sqrt(vals[0]) <= params.planar_k * depth_sigma(m[2], params):
            out.append(("plane", idx, plane))
        else:
            out.extend(("plane", sub, _plane_model(cells, sub)) for sub in _split_planes(
                cells, idx, params))
    return out


def _plane_model(cells: _Cells, idx: np.ndarray) -> dict:
    m, _, normal = _scatter(cells, idx)
    n = normal if normal @ m < 0 else -normal
    return dict(normal=n, offset=float(n @ m))


def _split_planes(cells: _Cells, idx: np.ndarray, params: PatchParams) -> list[np.ndarray]:
    """Split a region that is neither plane nor cylinder into planes grown from seeds.

    Pairwise growing can chain across a blunt edge (two faces whose normals differ by a
    little more than ``grow_cos``, joined through an edge cell in between). Here every cell
    is compared with the *seed* instead: the seed is the lowest-MSE remaining cell; its plane
    takes the connected cells whose normals agree with the seed's and whose centroids lie
    near the seed's plane.
    """
    gh, gw = cells.gh, cells.gw
    free = np.zeros(gh * gw, dtype=bool)
    free[idx] = True
    out = []
    while free.sum() >= params.min_region_cells:
        cand = np.flatnonzero(free)
        seed = cand[_lowest_mse(cells, cand)]
        n, m = cells.normal[seed], cells.mean[seed]
        dist = np.abs((cells.mean[cand] - m) @ n)
        tol = params.grow_slope * np.linalg.norm(cells.mean[cand] - m, axis=1) + depth_sigma(
            m[2], params)
        agree = np.zeros(gh * gw, dtype=bool)
        agree[cand] = (cells.normal[cand] @ n >= params.grow_cos) & (dist <= tol)
        comp = ndimage.label(agree.reshape(gh, gw))[0].ravel()
        members = np.flatnonzero(comp == comp[seed])
        free[members] = False
        free[seed] = False
        if len(members) >= params.min_region_cells:
            out.append(members)
    return out


def _merge_planes(cells: _Cells, models: list, params: PatchParams) -> list:
    """Merge planes that come within ``merge_gap`` cells with agreeing normals and offsets."""
    planes = [i for i, (kind, _, _) in enumerate(models) if kind == "plane"]
    if len(planes) < 2:
        return models
    label = np.full(cells.gh * cells.gw, -1)
    for i in planes:
        label[models[i][1]] = i
    grid = label.reshape(cells.gh, cells.gw)
    parent = list(range(len(models)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    struct = np.ones((3, 3), dtype=bool)
    centroid = {i: _scatter(cells, models[i][1])[0] for i in planes}
    for i in planes:
        near = ndimage.binary_dilation(grid == i, struct, iterations=params.merge_gap)
        for j in np.unique(grid[near]):
            if j <= i:
                continue
            pi, pj, mi, mj = models[i][2], models[j][2], centroid[i], centroid[j]
            tol = params.merge_k * depth_sigma(0.5 * (mi[2] + mj[2]), params)
            if (pi["normal"] @ pj["normal"] >= params.merge_cos
                    and abs(pi["normal"] @ mj - pi["offset"]) <= tol
                    and abs(pj["normal"] @ mi - pj["offset"]) <= tol):
                parent[root(j)] = root(i)
    merged = {}
    for i, model in enumerate(models):
        merged.setdefault(root(i), []).append(model)
    out = []
    for group in merged.values():
        if len(group) == 1:
            out.append(group[0])
            continue
        idx = np.concatenate([g[1] for g in group])
        out.append(("plane", idx, _plane_model(cells, idx)))
    return out


def _model_distance(kind: str, model: dict, pts: np.ndarray) -> np.ndarray:
    if kind == "plane":
        return plane_distance(pts, model["normal"], model["offset"])
    return cylinder_distance(pts, model["axis_point"], model["axis_dir"], model["radius"])


def _label_inputs(cells: _Cells, models: list) -> tuple[np.ndarray, np.ndarray]:
    """Step 6's cell layout: ``cell_label (gh, gw)`` int32, the model whose region holds the
    cell in its interior (-1: none), and ``near (K, gh, gw)`` bool, the cells on or next to
    each model's region (a cell near a region and interior to none is in the border band)."""
    gh, gw = cells.gh, cells.gw
    region = np.zeros((len(models), gh, gw), dtype=bool)
    for k, (_, idx, _) in enumerate(models):
        region[k].flat[idx] = True
    struct = np.zeros((3, 3, 3), dtype=bool)
    struct[1] = True                                       # 3x3 cells, each model on its own
    interior = ndimage.binary_erosion(region, struct, border_value=1)
    cell_label = np.full((gh, gw), -1, dtype=np.int32)
    for k in range(len(models)):
        cell_label[interior[k]] = k
    return cell_label, ndimage.binary_dilation(region, struct)


def _kernel_models(models: list) -> tuple:
    """The models as the kernels read them: ``is_plane (K,)``, ``normal (K, 3)``, ``offset
    (K,)``, ``axis_point (K, 3)``, ``axis_dir (K, 3)``, ``radius (K,)`` (rows of the other kind
    zero)."""
    K = len(models)
    is_plane = np.array([kind == "plane" for kind, _, _ in models], dtype=bool)
    normal, axis_point, axis_dir = np.zeros((K, 3)), np.zeros((K, 3)), np.zeros((K, 3))
    offset, radius = np.zeros(K), np.zeros(K)
    for k, (kind, _, model) in enumerate(models):
        if kind == "plane":
            normal[k], offset[k] = model["normal"], model["offset"]
        else:
            axis_point[k], axis_dir[k], radius[k] = (model["axis_point"], model["axis_dir"],
                                                     model["radius"])
    return is_plane, normal, offset, axis_point, axis_dir, radius


def _assign_pixels(p: np.ndarray, valid: np.ndarray, cells: _Cells, models: list,
                   params: PatchParams, compiled: bool) -> np.ndarray:
    """Pixel labels ``(gh c, gw c)`` int32 (-1: none): whole interior cells plus refined
    borders."""
    if compiled:                  # the compiled pass's pixels by model, as an image
        labels = np.full(valid.shape, -1, dtype=np.int32)
        for k, (pixels, _) in enumerate(_model_pixels(p, valid, *valid.shape, cells, models,
                                                      params, compiled)):
            labels.flat[pixels] = k
        return labels
    c = cells.size
    cell_label, near = _label_inputs(cells, models)
    gh, gw = cells.gh, cells.gw
    labels = np.where(valid.reshape(gh, c, gw, c),
                      cell_label[:, None, :, None], np.int32(-1))
    band = near.any(axis=0) & (cell_label < 0)
    br, bc = np.nonzero(band)
    if br.size == 0:
        return labels.reshape(valid.shape)
    pts = p.reshape(gh, c, gw, c, 3)[br, :, bc]            # (B, c, c, 3)
    ok = valid.reshape(gh, c, gw, c)[br, :, bc]            # (B, c, c)
    tol = params.pixel_k * depth_sigma(np.where(ok, pts[..., 2], 0.0), params)
    best = np.where(ok, tol, -np.inf)                      # only beat within tolerance
    best_label = np.full(ok.shape, -1, dtype=np.int32)
    for k, (kind, _, model) in enumerate(models):
        sel = np.flatnonzero(near[k][br, bc])
        with np.errstate(invalid="ignore"):
            d = _model_distance(kind, model, pts[sel])
        closer = d < best[sel]
        best[sel] = np.where(closer, d, best[sel])
        best_label[sel] = np.where(closer, k, best_label[sel])
    labels[br, :, bc] = best_label
    return labels.reshape(valid.shape)


def _refit(kind: str, model: dict, pts: np.ndarray, max_points: int):
    """Refit a model on its final points; returns (model, normals (N, 3), rms).

    The fit and the rms use at most ``max_points`` evenly spaced points (a 640x480 floor
    plane has 10^5 pixels; 2 * 10^4 fix a plane as well). Plane normals are returned as a
    read-only broadcast view of the one normal. A plane's fit comes from its raw sums, like the
    cells' (float64 round-off at 1 m: an rms below ~10 nm reads as 0).
    """
    sub = pts[::-(-len(pts) // max_points)]
    if kind == "plane":
        # The sums as matrix products: numpy's own reductions over (N, 3) rows are ~5x slower.
        m, vals, normal = _fit_sums(np.float64(len(sub)), sub.T @ np.ones(len(sub)), sub.T @ sub)
        n = normal if normal @ m < 0 else -normal
        model = dict(normal=n, offset=float(n @ m))
        return model, np.broadcast_to(n, pts.shape), float(np.sqrt(vals[0]))
    a, axis = model["axis_point"], model["axis_dir"]
    e1, e2 = perpendicular_basis(axis)
    uv = np.stack([(sub - a) @ e1, (sub - a) @ e2], axis=1)
    centre, r = _fit_circle(uv, np.ones(len(sub)))
    h = float(np.mean((sub - a) @ axis))
    model = dict(axis_point=a + centre[0] * e1 + centre[1] * e2 + h * axis, axis_dir=axis,
                 radius=r)
    res = cylinder_distance(sub, model["axis_point"], axis, r)
    return model, cylinder_normals(pts, model["axis_point"], axis), float(np.sqrt(np.mean(res**2)))


def _pad_to_cells(p: np.ndarray, valid: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray]:
    """Pad to whole cells with invalid pixels (no copy when the size already fits)."""
    H, W = valid.shape
    Hp, Wp = -(-H // c) * c, -(-W // c) * c
    if (Hp, Wp) == (H, W):
        return p, valid
    return (np.pad(p, ((0, Hp - H), (0, Wp - W), (0, 0)), constant_values=np.nan),
            np.pad(valid, ((0, Hp - H), (0, Wp - W))))


def _noise_adapted_cell_size(cells: _Cells, params: PatchParams, max_size: int) -> int:
    """The cell size at which cell normals become as precise as ``max_normal_noise_deg``.

    A least-squares plane through ``n`` points with residual variance ``l0`` and in-plane
    spread ``l1`` (the middle scatter eigenvalue) has a normal whose angular standard error
    is about ``sqrt(l0 / (n l1))``. That error falls as ``1 / size^2`` (``n`` and ``l1`` both
    grow as ``size^2``), so a high percentile of the errors over the usable cells says how
    much larger the cells must be. On noise-free depth the error is ~0 and the cells stay.
    """
    idx = np.flatnonzero(cells.usable & np.isfinite(cells.mse))
    if idx.size == 0:
        return cells.size
    _, vals, _ = _eig_cells(cells, idx)
    err = np.sqrt(vals[:, 0] / (cells.count[idx] * np.maximum(vals[:, 1], 1e-18)))
    limit = np.tan(np.deg2rad(params.max_normal_noise_deg))
    ratio = np.percentile(err, params.normal_noise_percentile) / limit
    if ratio <= 1.0:
        return cells.size
    return int(min(np.ceil(cells.size * np.sqrt(ratio)), max_size, 20))


def _cells_of(p: np.ndarray, valid: np.ndarray, params: PatchParams, compiled: bool):
    """Step 1 with the cell size chosen: (cells, padded points, padded valid), or None.

    None when no usable pixel (valid, finite, ``z > 0``) remains or the image is smaller than one
    cell. The kernels of the compiled path take C-ordered points (a crop's view is copied).
    """
    H, W = valid.shape
    c = auto_cell_size(H, W) if params.cell_size is None else params.cell_size
    if H < c or W < c:
        return None
    p0, valid0 = (np.ascontiguousarray(p), valid) if compiled else (p, valid)
    if compiled:
        from stablepose.patches import kernels

        if not kernels.any_usable(p0, valid0):
            return None
    elif not valid.any():
        return None
    stride = (2 if c >= 16 else 1) if params.stats_stride is None else params.stats_stride
    if c % stride:
        raise ValueError(f"params.stats_stride: must divide the cell size {c}, found {stride}")
    p, valid = _pad_to_cells(p0, valid0, c)

    cells = _cell_statistics(p, valid, c, stride, params, compiled)
    if params.cell_size is None and c < 20:
        bigger = _noise_adapted_cell_size(cells, params, max_size=min(H, W))
        if bigger > c:
            c, stride = bigger, (2 if bigger >= 16 and bigger % 2 == 0 else 1)
            p, valid = _pad_to_cells(p0, valid0, c)
            cells = _cell_statistics(p, valid, c, stride, params, compiled)
    return cells, p, valid


def extract_patches(points, valid=None, params: PatchParams | None = None, *,
                    compiled: bool = True) -> list[Patch]:
    """Planes and cylinders of an organized point cloud, CAPE-style (see the module docstring).

    Args:
        points: (H, W, 3) float, metres, camera frame (e.g. from
            :func:`stablepose.camera.depth_to_points`, on a full frame or an object crop).
            Points with ``z <= 0`` or any non-finite coordinate never join a patch.
        valid: (H, W) bool, optional; pixels to use (e.g. depth present and inside the object
            mask). Default: every finite point.
        params: :class:`PatchParams`; None for the defaults.
        compiled: run the per-pixel stages (cell sums, pixel assignment, pixels by patch) as
            the numba kernels of :mod:`stablepose.patches.kernels`; False runs the pure numpy
            reference, which gives the same patches.

    Returns:
        Patches, largest first (ties broken by first pixel). ``pixels`` are flat indices into
        the ``(H, W)`` image. Empty when no valid pixel remains or the image is smaller than
        one cell.

    Raises:
        ValueError: ``points`` is not (H, W, 3) or ``valid`` does not match it.
    """
    params = params or PatchParams()
    p, valid = _check_input(points, valid, screen=not compiled)
    H, W = valid.shape
    step = _cells_of(p, valid, params, compiled)
    if step is None:
        return []
    cells, p, valid = step
    comp = _compatible_components(cells, params, compiled)
    regions = _seed_regions(cells, comp, params)
    models = _merge_planes(cells, _classify_regions(cells, regions, params), params)
    if not models:
        return []
    patches = []
    for (kind, _, model), (pix, pts) in zip(
            models, _model_pixels(p, valid, H, W, cells, models, params, compiled), strict=True):
        if pix.size < max(params.min_patch_pixels, 6):
            continue
        model, normals, rms = _refit(kind, model, pts, params.fit_max_points)
        patches.append(Patch(kind=kind, pixels=pix, points=pts, normals=normals, rms=rms,
                             **model))
    patches.sort(key=lambda q: (-q.size, int(q.pixels[0])))
    return patches


def _model_pixels(p: np.ndarray, valid: np.ndarray, H: int, W: int, cells: _Cells,
                  models: list, params: PatchParams,
                  compiled: bool) -> list[tuple[np.ndarray, np.ndarray]]:
    """Step 6 by model: its flat pixel indices (N,) int64 into the ``(H, W)`` image,
    increasing, and their points (N, 3); by one compiled pass (:func:`kernels.label_pixels`)
    or from the labels of :func:`_assign_pixels`."""
    if compiled:
        from stablepose.patches import kernels

        cell_label, near = _label_inputs(cells, models)
        start, stop, pixels, points = kernels.label_pixels(
            p, valid, cells.size, H, W, cell_label, near, *_kernel_models(models),
            params.pixel_k, params.sigma_coeff, params.sigma_margin)
        return [(pixels[a:b], points[a:b]) for a, b in zip(start, stop, strict=True)]
    labels = _assign_pixels(p, valid, cells, models, params, compiled)
    # A model's pixels lie in its cells or the ring of cells around them (the border band):
    # search only the image rows those cells span.
    labels = labels[:H, :W].ravel()
    flat = p[:H, :W].reshape(-1, 3)
    out = []
    for k, (_, idx, _) in enumerate(models):
        rows = idx // cells.gw
        start = max(int(rows.min()) - 1, 0) * cells.size * W
        stop = min((int(rows.max()) + 2) * cells.size, H) * W
        pix = np.flatnonzero(labels[start:stop] == k) + start
        out.append((pix, np.take(flat, pix, axis=0)))  # take: several times faster than [pix]
    return out


# --- The steps one by one (for teaching: chapter 02 shows each) ----------------------------
# Thin wrappers around the private steps above; chained in this order they give exactly the
# labels that extract_patches assigns before its final refit.

CellStats = _Cells
"""Per-cell statistics on a ``(gh, gw)`` grid (flat arrays over the ``gh * gw`` cells, row
major): ``count``, ``s1``, ``s2`` (sums of points and outer products), ``mean``, ``normal``
(towards the camera), ``mse`` (plane-fit mean squared residual, m^2; inf where unusable),
``usable``, ``planar``; ``size`` is the cell side in pixels."""


def cell_statistics(points, valid=None, params: PatchParams | None = None, *,
                    compiled: bool = True) -> CellStats | None:
    """Step 1: the cell grid and its statistics, with the cell size :func:`extract_patches` picks.

    Args:
        points: (H, W, 3) organized cloud, metres, as for :func:`extract_patches`.
        valid: (H, W) bool, optional.
        params: :class:`PatchParams`; ``cell_size=None`` adapts the size to the depth noise.
        compiled: the numba kernel for the cell sums (False: the numpy reference).

    Returns:
        A :class:`CellStats` over the image padded to whole cells, or None when no valid pixel
        remains or the image is smaller than one cell.
    """
    params = params or PatchParams()
    step = _cells_of(*_check_input(points, valid, screen=not compiled), params, compiled)
    return None if step is None else step[0]


def compatible_components(cells: CellStats, params: PatchParams | None = None, *,
                          compiled: bool = True) -> np.ndarray:
    """Step 3's graph: component id ``(gh * gw,)`` of every cell (non-planar cells: singletons),
    numbered by first cell in raster order; ``compiled=False``: the numpy reference."""
    return _compatible_components(cells, params or PatchParams(), compiled)


def seed_regions(cells: CellStats, components: np.ndarray,
                 params: PatchParams | None = None) -> list[np.ndarray]:
    """Steps 2-3: the regions (arrays of cell ids) in the order the histogram seeds them."""
    return _seed_regions(cells, components, params or PatchParams())


def classify_regions(cells: CellStats, regions: list[np.ndarray],
                     params: PatchParams | None = None) -> list[tuple[str, np.ndarray, dict]]:
    """Step 4: ``(kind, cell ids, model)`` per region; ``model`` holds ``normal``/``offset``
    for planes, ``axis_point``/``axis_dir``/``radius`` for cylinders (metres)."""
    return _classify_regions(cells, regions, params or PatchParams())


def merge_planes(cells: CellStats, models: list, params: PatchParams | None = None) -> list:
    """Step 5: the models of :func:`classify_regions` with nearby agreeing planes merged."""
    return _merge_planes(cells, models, params or PatchParams())


def assign_pixels(points, valid, cells: CellStats, models: list,
                  params: PatchParams | None = None, *, compiled: bool = True) -> np.ndarray:
    """Step 6: pixel labels ``(H, W)`` int32, index into ``models`` (-1: none).

    Args:
        points, valid: the inputs given to :func:`cell_statistics`.
        cells: its result.
        models: from :func:`merge_planes` (or :func:`classify_regions`).
        compiled: the numba kernel (False: the numpy reference).
    """
    p, v = _check_input(points, valid, screen=not compiled)
    H, W = v.shape
    p, v = _pad_to_cells(p, v, cells.size)
    if v.shape != (cells.gh * cells.size, cells.gw * cells.size):
        raise ValueError(f"cells: expected a grid over the ({H}, {W}) image, found "
                         f"{cells.gh} x {cells.gw} cells of {cells.size} px")
    if compiled:
        p = np.ascontiguousarray(p)
    return _assign_pixels(p, v, cells, models, params or PatchParams(), compiled)[:H, :W]
