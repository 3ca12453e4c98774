"""ICP refinement of a model-to-camera pose against an observed object crop (Open3D).

Every pose estimator in the kit (the PPF and FPFH baselines, StablePose's inference) ends the
same way: the model, placed at the estimated ``T_m2c``, is pulled onto the observed points
by ICP (Besl and McKay 1992; point-to-plane: Chen and Medioni 1992). Each iteration pairs
every (camera-facing) model point with its nearest scene point within the correspondence
distance (a k-d tree or a grid, :mod:`stablepose.kernels`) and solves for the motion that best
aligns the pairs: the closed forms of Open3D's ``TransformationEstimationPointToPoint`` /
``...PointToPlane``, in one compiled pass over the pairs (:mod:`stablepose.kernels`; the
Open3D calls need a point cloud and a pair list built for every iteration, which cost as much
as the search: on 80 test crops, ICP 82 -> 64 ms an object, the same poses to 1e-13). Each
stage runs as one compiled loop (``kernels.icp_stage``: culling, search and step without a
return to Python between iterations; on 80 test crops, another run at another load, ICP
44.5 -> 35.8 ms an object, the poses equal to 2e-14).
The *model* is the source and the *scene* the target, so the result maps model to camera,
like ``T_m2c``.

Three details matter for a partial view of a complete model:

- **Coarse to fine.** ICP's correspondence distance decides its basin: a wide one pulls from
  far away but averages over wrong neighbours, a narrow one is precise but only once close.
  The default runs four stages at 0.3, 0.15, 0.05 and 0.025 x the object diameter (3 cm,
  1.5 cm, 5 mm, 2.5 mm for a 10 cm part), each starting from the last. The widest stage sets
  the basin. Chosen on the 406 validation crops of the previous `cpu` StablePose run (initial
  ADI recall 0.685): after ICP 0.847 with stages (0.1, 0.05, 0.025), 0.911 with a 0.2 stage in
  front, 0.946 with these four, and 0.938 with a 0.4 stage added in front of them. The coarse
  stages minimise point-to-point distances (a closed-form step that is always well posed); the
  last one uses ``method``, point-to-plane by default, which reached 0.02-0.06 deg and 0.02 mm
  on clean crops (hex nut, L bracket) where point-to-point stopped at 0.3-1.8 deg and
  0.1-0.5 mm.
- **Sliding directions.** Point-to-plane's 6x6 normal equations are singular along motions
  that slide the visible surface over itself (along and about a cylinder's axis, within a
  plane): the *slippable motions* of Gelfand et al. 2003 that StablePose's stability score
  is about. Open3D solves them undamped; from 5 deg / 5 mm off, plain point-to-plane ICP
  (``registration_icp``) jumped off a tube in 10 of 10 trials (flanged cylinder 5/10,
  D-shaft 4/10). So a point-to-plane step that moves any model point farther than the
  correspondence distance is replaced by the point-to-point step (then 0 of 10 failed on
  each of those parts).
- **Trees built once.** A k-d tree of a full-resolution crop (median 8 700 points on the `cpu`
  run's 406 validation crops, against 500 model points) costs about as much as ten
  nearest-neighbour queries of the model; Open3D's ``registration_icp`` builds one at every
  call, and back-face culling needs a call every few iterations. :class:`IcpScene` builds the
  crop's search structures once, on first use, and serves every ICP run and fit score on it
  (PPF screens five hypotheses per crop, StablePose up to three, or six on its object
  fallback; see below): a k-d tree for the wide stages, and for the short distances of the
  fine stages and the fit scores a grid of cells as wide as the distance
  (:mod:`stablepose.kernels`; on 80 test crops ICP 1.43x faster than with Open3D's tree
  alone, the same poses to 1e-13). The tree is the kit's own compiled one (leaves of
  ``TREE_LEAF_SIZE`` points, split by median selection): on the wide stages' queries of 11
  test crops 125 us a search of 150 points against 178 us with Open3D's ``open3d.core.nns``
  tree (the same neighbours), whose call also converts every query array to and from its
  tensors, and 0.66 ms to build on 3 500 points; on 80 test crops ICP 49 -> 37 ms an object
  (1.32x, one run), the same poses to the bit. The coarse
  stages search at most ``MAX_SCENE_POINTS`` scene points (an even stride through the crop's
  pixels) and align at most ``COARSE_MODEL_POINTS`` model points; the last stage and the
  fitness use every point, which keeps the precision. A stage ends after ``iterations`` or
  once an iteration moves no aligned model point more than ``CONVERGED`` x the diameter. On
  the 300 test crops the `cpu` run shares with the classical peers, starting from its
  StablePose poses (same machine and load): ADI recall after ICP 0.947 at 52 ms an object
  with ``registration_icp`` (30 iterations a stage), 0.950 at 23 ms this way; on the 406
  validation crops 0.931 at 54 ms and 0.924 at 28 ms. Looser settings cost recall there:
  ``CONVERGED`` 3e-3 0.909, 100 coarse model points 0.911, 20 iterations a stage 0.914.
  Also not kept: ending the wide stages once a step moves less than 1 % of their distance
  (validation crops 0.970 at 50 ms against 0.968 at 55 ms, within a crop; on the 300 test
  targets of ``benchmarks/bench_baselines.py`` it then lost two, 0.963 against 0.970).
- **Screening several starts.** A crop often has several candidate poses (PPF's five
  best-voted, StablePose's route and head poses), and only the best fit is kept.
  :meth:`IcpScene.refine_best` runs the two widest stages for every start, then scores each
  by its fitness at the next stage's distance (0.05 x diameter); a start more than
  ``SCREEN_MARGIN`` (0.05) below the best one's stops there. On the 406 validation crops of
  the `cpu` StablePose run (1314 starts, 3.2 a crop): ADI recall after ICP 0.968 either way,
  ICP time 44 -> 38-40 ms a crop (two runs in one process); on 160 of the same crops PPF's
  five hypotheses: recall 0.969 either way, ICP 88 -> 64 ms a crop. Every margin from 0.02 to
  0.2 kept the recall; screening after the widest stage alone lost it (0.963 at 0.05). On the
  400 validation crops of the `tiny` network's small-set run (weaker starts) the screening
  raised the recall after ICP from 0.930 to 0.938.
  Also tried there and not kept: point-to-plane steps in the coarse stages (0.911) and
  Anderson acceleration of the point-to-point steps (0.956, no fewer iterations).
- **Back-face culling.** The camera sees one side of the object. Model points whose normals
  face away from the camera at the current pose cannot have a partner in the scene, yet on a
  thin part (an 8 mm plate) they lie within the correspondence distance of the front face
  and drag the pose through it. With ``model_normals`` given, ICP uses only the model
  points facing the camera (``n_c . x_c < 0``), re-selected every ``CULL_EVERY`` iterations
  as the pose moves.

The score of a pose (``IcpScene.fit``, ``evaluate_fit``) is Open3D's *fitness*: the fraction
of the camera-facing model points that have a scene point within a distance, with the RMSE
of those inlier distances. Self-occluded model points count against it, so a perfect pose of
a concave part scores below 1; it ranks hypotheses of the same object, it is not a
probability.

Determinism: ICP has no randomness, and its compiled searches and step run in one fixed
order. Open3D's own reductions (the baselines' RANSAC and registration calls) run over OpenMP
threads in no fixed order, so with several threads two identical calls differed in the last
bits in our tests. Those callers therefore run Open3D inside ``open3d_quiet_serial()``: one
Open3D thread (an object crop takes milliseconds) and warnings silenced, both restored
afterwards. The thread count is process-wide Open3D state: do not run Open3D from other
Python threads at the same time.
"""

from __future__ import annotations

import contextlib

import numpy as np
import open3d as o3d
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist

from stablepose.checks import integer, positive
from stablepose.geometry import check_pose

__all__ = ["ICP_STAGES", "MAX_SCENE_POINTS", "COARSE_MODEL_POINTS", "CULL_EVERY", "CONVERGED",
           "SCREEN_AFTER", "SCREEN_MARGIN", "GRID_FRACTION", "GRID_CELLS", "TREE_LEAF_SIZE",
           "METHODS", "check_cloud", "cloud_diameter", "model_diameter", "open3d_quiet_serial",
           "IcpScene", "evaluate_fit", "refine_icp"]

#: Correspondence distances of the coarse-to-fine stages, as fractions of the diameter.
ICP_STAGES = (0.3, 0.15, 0.05, 0.025)

#: The coarse ICP stages register onto at most this many scene points (see the docstring).
MAX_SCENE_POINTS = 4000

#: The coarse ICP stages align at most this many of the camera-facing model points.
COARSE_MODEL_POINTS = 150

#: A nearest-neighbour search within less than this fraction of the scene's extent uses a grid
#: of cells as wide as its distance, of at most ``GRID_CELLS`` cells along any axis.
GRID_FRACTION = 1 / 16
GRID_CELLS = 64

#: Points per leaf of the k-d tree of the longer searches (16-32 were fastest on test crops).
TREE_LEAF_SIZE = 32

#: With model normals, the camera-facing model points are re-selected every this many steps.
CULL_EVERY = 5

#: A stage ends once an iteration moves no model point more than this fraction of the diameter.
CONVERGED = 1e-3

#: ``IcpScene.refine_best`` runs this many of the widest stages for every starting pose ...
SCREEN_AFTER = 2

#: ... and continues only those whose fitness at the next stage's distance is at most this
#: far below the best start's.
SCREEN_MARGIN = 0.05

#: ICP error metrics ``IcpScene.refine`` accepts.
METHODS = ("point_to_plane", "point_to_point")

# ----------------------------------------------------------------------------- input checks

def check_cloud(points, normals, name: str, min_points: int = 1):
    """Validate a point cloud and (optionally) its normals; normals are re-normalised.

    Args:
        points: (N, 3) float, metres.
        normals: (N, 3) float, any non-zero length, or None.
        name: what the caller calls this cloud, for the error message (``"scene"``).
        min_points: the fewest points accepted.

    Returns:
        ``(points (N, 3) float64, normals (N, 3) float64 unit or None)``.

    Raises:
        ValueError: wrong shape, too few points, NaN/inf, or a zero-length normal.
    """
    p = np.ascontiguousarray(points, dtype=np.float64)     # C order: one kernel signature
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name}_points: expected shape (N, 3), found {p.shape}")
    if len(p) < min_points:
        raise ValueError(f"{name}_points: expected at least {min_points} points, found {len(p)}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name}_points: contains NaN or infinite values (drop invalid pixels "
                         f"first)")
    if normals is None:
        return p, None
    n = np.asarray(normals, dtype=np.float64)
    if n.shape != p.shape:
        raise ValueError(f"{name}_normals: expected shape {p.shape} like {name}_points, "
                         f"found {n.shape}")
    length = np.linalg.norm(n, axis=1)
    if not np.all(np.isfinite(length)) or np.any(length < 1e-9):
        raise ValueError(f"{name}_normals: expected finite non-zero vectors, found "
                         f"{int(np.sum(~(length >= 1e-9)))} NaN, infinite or zero rows")
    return p, n / length[:, None]


def _distances(max_correspondence, diameter: float) -> tuple[float, ...]:
    if max_correspondence is None:
        return tuple(f * diameter for f in ICP_STAGES)
    d = np.atleast_1d(np.asarray(max_correspondence, dtype=np.float64))
    if d.ndim != 1 or len(d) == 0 or not np.all(np.isfinite(d) & (d > 0)):
        raise ValueError(f"max_correspondence: expected one or more positive distances "
                         f"(metres), found {max_correspondence!r}")
    return tuple(float(x) for x in d)


def cloud_diameter(points) -> float:
    """Largest distance between two of the points ``(N, 3)`` (metres), via the convex hull."""
    p, _ = check_cloud(points, None, "model", min_points=2)
    try:
        p = p[ConvexHull(p).vertices]
    except QhullError:
        pass  # flat or degenerate cloud: all pairs (fine for the few points such clouds have)
    return float(pdist(p).max())


def model_diameter(points: np.ndarray, diameter: float | None = None) -> float:
    """The object's diameter in metres: :func:`cloud_diameter` of ``points`` (N, 3) when
    ``diameter`` is None, else ``diameter`` checked positive and in line with the points'
    extent, so that a diameter in millimetres (or points in other units) is refused."""
    if diameter is None:
        d = cloud_diameter(points)
        if not d > 0:
            raise ValueError("model_points: all points coincide (diameter 0)")
        return d
    d = positive(diameter, "diameter")
    diagonal = float(np.linalg.norm(np.ptp(np.asarray(points, dtype=np.float64), axis=0)))
    # The bounding box's diagonal lies between the diameter and sqrt(3) times it.
    if not 0.5 * d <= diagonal <= 2 * d:
        raise ValueError(f"diameter: {d:.4g} does not fit the model points, whose bounding "
                         f"box's diagonal is {diagonal:.4g}; expected both in metres")
    return d


# ----------------------------------------------------------------------------- Open3D glue

@contextlib.contextmanager
def open3d_quiet_serial():
    """Run Open3D on one thread with warnings silenced, restoring both on exit.

    One thread makes Open3D's reductions (ICP normal equations, RANSAC) repeatable to the bit.
    """
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            yield
    finally:
        o3d.utility.set_max_threads(threads)


_NO_GRID = (np.zeros(3), np.zeros(3, dtype=np.int64), np.zeros(1, dtype=np.int64),
            np.zeros(0, dtype=np.int64), np.zeros((0, 3)), 0.0)
_NO_TREE = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 2), dtype=np.int64),
            np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros((0, 3)))


class _SceneSearch:
    """The nearest point of a fixed cloud within a distance: a grid of cells as wide as the
    distance when it is short against the cloud (under ``GRID_FRACTION`` of its extent),
    else a k-d tree (:mod:`stablepose.kernels` says why); each structure is built once, on
    first use."""

    def __init__(self, points: np.ndarray):
        self.points = np.ascontiguousarray(points)
        self._extent = float(np.ptp(self.points, axis=0).max())
        self._tree = None
        self._grids: dict[float, tuple] = {}

    def structure(self, distance: float) -> tuple[bool, tuple, tuple]:
        """``(use_grid, grid, tree)`` for searches within ``distance`` (metres), as
        :func:`stablepose.kernels.icp_stage` takes them: the grid's arrays and cell side, or
        the tree's arrays (the unused one empty)."""
        from stablepose.kernels import build_grid, build_tree

        if distance < GRID_FRACTION * self._extent:
            cell = max(distance, self._extent / GRID_CELLS)
            if cell not in self._grids:
                self._grids[cell] = (*build_grid(self.points, cell), cell)
            return True, self._grids[cell], _NO_TREE
        if self._tree is None:
            self._tree = build_tree(self.points, TREE_LEAF_SIZE)
        return False, _NO_GRID, self._tree

    def query(self, queries: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray]:
        """For each of ``queries`` (Q, 3): the squared distance (m^2) to and index of its
        nearest point within ``distance`` (metres), ``(Q,) float64`` and ``(Q,) int64``;
        ``inf`` and -1 where none lies within it."""
        from stablepose.kernels import grid_nearest, tree_nearest

        use_grid, grid, tree = self.structure(distance)
        return (grid_nearest(queries, *grid, distance) if use_grid
                else tree_nearest(queries, *tree, distance))


def _check_method(method: str, normals) -> None:
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, found {method!r}")
    if method == "point_to_plane" and normals is None:
        raise ValueError("scene_normals: point_to_plane ICP needs the scene normals, found None "
                         "(pass them or use method='point_to_point')")


class IcpScene:
    """An object crop made ready for ICP: its points, normals and k-d trees, built once.

    Every ICP run and fit score on the crop shares the trees (see the module docstring): a
    PPF crop screens five hypotheses, and a tree costs about ten nearest-neighbour queries.

    Args:
        points: (N, 3) float, metres, camera frame: the object's observed points.
        normals: (N, 3) normals (any orientation), or None (then point-to-point ICP only).

    Raises:
        ValueError: on a malformed cloud (``check_cloud``).
    """

    def __init__(self, points, normals=None):
        from stablepose.kernels import even_stride

        self.points, self.normals = check_cloud(points, normals, "scene")
        self._search = _SceneSearch(self.points)
        self._coarse_search = (self._search if len(self.points) <= MAX_SCENE_POINTS else
                               _SceneSearch(self.points[even_stride(len(self.points),
                                                                    MAX_SCENE_POINTS)]))

    def fit(self, T, model_points, model_normals=None,
            max_correspondence: float = 0.0025) -> tuple[float, float]:
        """How well the model at pose ``T`` explains the scene.

        Args:
            T: (4, 4) pose ``T_m2c``, metres.
            model_points: (M, 3) float, metres, model frame.
            model_normals: (M, 3) outward model normals, or None (then no back-face culling).
            max_correspondence: inlier distance, metres.

        Returns:
            ``(fitness, rmse)``: the fraction in [0, 1] of camera-facing model points with a
            scene point within ``max_correspondence``, and the RMSE (metres) of those
            distances (0 when there is no inlier).
        """
        T = check_pose(T, "T")
        model, normals = check_cloud(model_points, model_normals, "model")
        distance = positive(max_correspondence, "max_correspondence")
        from stablepose.kernels import facing_points, moved_points

        facing = model if normals is None else facing_points(T, model, normals)
        squared, _ = self._search.query(moved_points(T, facing), distance)
        inliers = squared[squared <= distance * distance]
        if len(inliers) == 0:
            return 0.0, 0.0
        return len(inliers) / len(squared), float(np.sqrt(np.mean(inliers)))

    def refine(self, T_init, model_points, model_normals=None, *, max_correspondence=None,
               iterations: int = 30, method: str = "point_to_plane",
               diameter: float | None = None) -> tuple[np.ndarray, float, float]:
        """Refine a pose by coarse-to-fine ICP of the model onto this scene.

        Args:
            T_init: (4, 4) starting pose ``T_m2c`` (model to camera), metres.
            model_points: (M, 3) float, metres, model frame.
            model_normals: (M, 3) outward model normals, or None; when given, model points
                that face away from the camera are left out (see the module docstring).
            max_correspondence: the stages' correspondence distances in metres, coarse to
                fine (a number for one stage); None means ``ICP_STAGES`` x ``diameter``.
            iterations: the most ICP iterations per stage; a stage also ends once an
                iteration moves none of the model points it aligns more than
                ``CONVERGED`` x ``diameter``.
            method: error metric of the last stage (the coarse ones are point-to-point):
                ``"point_to_plane"`` (needs the scene normals) or ``"point_to_point"``.
            diameter: object diameter in metres; None computes it from ``model_points``
                (``cloud_diameter``).

        Returns:
            ``(T (4, 4) float64, fitness, rmse)``: the refined ``T_m2c`` and :meth:`fit` of it
            at the finest distance. A stage with fewer than three correspondences leaves the
            pose as it was, it does not raise.

        Raises:
            ValueError: on malformed poses, clouds, distances, iterations or method.
        """
        T = check_pose(T_init, "T_init").copy()
        model, model_n, diameter, distances = self._checked(
            model_points, model_normals, max_correspondence, iterations, method, diameter)
        T = self._stages(T, model, model_n, distances, range(len(distances)), iterations,
                         method, diameter)
        fitness, rmse = self.fit(T, model, model_n, distances[-1])
        return T, fitness, rmse

    def refine_best(self, starts, model_points, model_normals=None, *,
                    iterations: int = 30, method: str = "point_to_plane",
                    diameter: float | None = None) -> tuple[int, np.ndarray, float, float]:
        """Refine several starting poses of the object and keep the best fit.

        Every start runs the ``SCREEN_AFTER`` widest stages of ``ICP_STAGES``; only the starts
        whose :meth:`fit` at the next stage's distance is within ``SCREEN_MARGIN`` of the best
        one's run the finer stages (see the module docstring). The result is as if each
        survivor had been given to :meth:`refine`.

        Args:
            starts: a sequence of (4, 4) starting poses ``T_m2c``, at least one.
            model_points, model_normals, iterations, method, diameter: as for :meth:`refine`
                (the stages are always ``ICP_STAGES`` x ``diameter``).

        Returns:
            ``(index, T (4, 4), fitness, rmse)``: of the starts that passed the screen, the
            one whose refined pose fits best (the higher fitness at the finest distance, then
            the lower RMSE, then the earlier start), and that refined pose with its
            :meth:`fit`.

        Raises:
            ValueError: on no starts, or as :meth:`refine`.
        """
        starts = [check_pose(T, f"starts[{i}]").copy() for i, T in enumerate(starts)]
        if not starts:
            raise ValueError("starts: expected at least one starting pose, found none")
        model, model_n, diameter, distances = self._checked(
            model_points, model_normals, None, iterations, method, diameter)
        # With fewer stages than SCREEN_AFTER + 1 (ICP_STAGES changed), or SCREEN_AFTER = 0,
        # nothing is screened.
        n_wide = SCREEN_AFTER if len(distances) > SCREEN_AFTER else 0
        poses = [self._stages(T, model, model_n, distances, range(n_wide), iterations, method,
                              diameter) for T in starts]
        survivors = list(range(len(starts)))
        if len(starts) > 1 and n_wide:
            screen_fitness = [self.fit(T, model, model_n, distances[n_wide])[0] for T in poses]
            bar = max(screen_fitness) - SCREEN_MARGIN
            survivors = [i for i in survivors if screen_fitness[i] >= bar]
        fine = range(n_wide, len(distances))
        fits = {}
        for i in survivors:
            T = self._stages(poses[i], model, model_n, distances, fine, iterations, method,
                             diameter)
            fits[i] = (T, *self.fit(T, model, model_n, distances[-1]))
        best = max(survivors, key=lambda i: (fits[i][1], -fits[i][2]))
        return best, *fits[best]

    def _checked(self, model_points, model_normals, max_correspondence, iterations, method,
                 diameter):
        """The checked model cloud, diameter and stage distances of a refinement."""
        _check_method(method, self.normals)
        integer(iterations, "iterations", 1)
        model, model_n = check_cloud(model_points, model_normals, "model")
        diameter = model_diameter(model, diameter)
        return model, model_n, diameter, _distances(max_correspondence, diameter)

    def _stages(self, T, model, model_n, distances, stages, iterations, method,
                diameter) -> np.ndarray:
        """``T`` after the ICP stages ``stages`` (indices into ``distances``); the last of
        ``distances`` is the fine one (every scene point, error metric ``method``)."""
        from stablepose.kernels import icp_stage

        cull = model_n is not None
        for k in stages:
            distance, last = distances[k], k == len(distances) - 1
            plane = last and method == "point_to_plane"
            search = self._search if last else self._coarse_search
            normals = self.normals if plane else search.points  # read if ``plane``
            T = icp_stage(T, model, model_n if cull else model, cull,
                          0 if last else COARSE_MODEL_POINTS, *search.structure(distance),
                          search.points, normals, plane, distance, int(iterations), CULL_EVERY,
                          CONVERGED * diameter)
        return T


def evaluate_fit(T, scene_points, model_points, model_normals=None,
                 max_correspondence: float = 0.0025) -> tuple[float, float]:
    """:meth:`IcpScene.fit` of one pose on a crop ``scene_points`` (N, 3), metres."""
    return IcpScene(scene_points).fit(T, model_points, model_normals, max_correspondence)


def refine_icp(T_init, scene_points, scene_normals, model_points, model_normals=None, *,
               max_correspondence=None, iterations: int = 30, method: str = "point_to_plane",
               diameter: float | None = None) -> tuple[np.ndarray, float, float]:
    """:meth:`IcpScene.refine` of one pose on a crop; to refine several poses on the same
    crop, build one :class:`IcpScene` and call its ``refine`` for each, or its
    ``refine_best`` when only the best fit is wanted.

    Args:
        T_init: (4, 4) starting pose ``T_m2c``, metres.
        scene_points, scene_normals: (N, 3) the crop's points (metres, camera frame) and
            normals (or None for ``method="point_to_point"``).
        model_points, model_normals: (M, 3) model points (metres) and outward normals.
        max_correspondence, iterations, method, diameter: as for :meth:`IcpScene.refine`.

    Returns:
        ``(T (4, 4), fitness, rmse)``.
    """
    return IcpScene(scene_points, scene_normals).refine(
        T_init, model_points, model_normals, max_correspondence=max_correspondence,
        iterations=iterations, method=method, diameter=diameter)
