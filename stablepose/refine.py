"""ICP refinement of a model-to-camera pose against an observed object crop (Open3D).

Every pose estimator in the kit (the PPF and FPFH baselines, StablePose's inference) ends the
same way: the model, placed at the estimated ``T_m2c``, is pulled onto the observed points
by ICP (Besl and McKay 1992; point-to-plane: Chen and Medioni 1992). ``refine_icp`` runs
Open3D's ``registration_icp`` with the *model* as the source and the *scene* as the target,
so the transformation it returns maps model to camera, like ``T_m2c``.

Three details matter for a partial view of a complete model:

- **Coarse to fine.** ICP's correspondence distance decides its basin: a wide one pulls from
  far away but averages over wrong neighbours, a narrow one is precise but only once close.
  The default runs four stages at 0.3, 0.15, 0.05 and 0.025 x the object diameter (3 cm,
  1.5 cm, 5 mm, 2.5 mm for a 10 cm part), each starting from the last. The widest stage sets
  the basin. Chosen on the 406 validation crops of the `cpu` StablePose run (initial ADI recall
  0.685): after ICP 0.847 with stages (0.1, 0.05, 0.025), 0.911 with a 0.2 stage in front, 0.946
  with these four, and 0.938 with a 0.4 stage added in front of them. The coarse stages minimise
  point-to-point distances (a closed-form step that is always well posed); the last one uses
  ``method``, point-to-plane by default, which reached 0.02-0.06 deg and 0.02 mm on clean
  crops (hex nut, L bracket) where point-to-point stopped at 0.3-1.8 deg and 0.1-0.5 mm.
- **Sliding directions.** Point-to-plane's 6x6 normal equations are singular along motions
  that slide the visible surface over itself (along and about a cylinder's axis, within a
  plane): the *slippable motions* of Gelfand et al. 2003 that StablePose's stability score
  is about. Open3D solves them undamped; from 5 deg / 5 mm off, plain point-to-plane ICP
  jumped off a tube in 10 of 10 trials (flanged cylinder 5/10, D-shaft 4/10). So a
  point-to-plane round that moves any model point farther than the correspondence
  distance is redone point-to-point (0 of 10 failed on each of those parts).
- **A thinned scene for the coarse stages.** Open3D builds a k-d tree of the scene at every
  ``registration_icp`` call (six a stage with culling), and a full-resolution crop has many
  points (median 8 700 on the `cpu` run's 406 validation crops) against 500 model points. The coarse
  stages therefore register onto at most ``MAX_SCENE_POINTS`` scene points (an even stride
  through the crop's pixels); the last stage and the fitness use every point, which keeps the
  precision (thinning every stage moved a clean crop's true pose by 0.18 deg). On those crops,
  same machine and load: 89 ms an object unthinned, 49 ms thinned; ADI recall after ICP 0.946
  and 0.943.
- **Back-face culling.** The camera sees one side of the object. Model points whose normals
  face away from the camera at the current pose cannot have a partner in the scene, yet on a
  thin part (an 8 mm plate) they lie within the correspondence distance of the front face
  and drag the pose through it. With ``model_normals`` given, ICP uses only the model
  points facing the camera (``n_c . x_c < 0``), re-selected every ``CULL_EVERY`` iterations
  as the pose moves.

The score of a pose (``evaluate_fit``) is Open3D's *fitness*: the fraction of those
camera-facing model points that have a scene point within a distance, with the RMSE of
those inlier distances. Self-occluded model points count against it, so a perfect pose of a
concave part scores below 1; it ranks hypotheses of the same object, it is not a probability.

Determinism: ICP has no randomness, but Open3D sums its normal equations over OpenMP
threads in no fixed order, so with several threads two identical calls differed in the last
bits in our tests. The Open3D calls here therefore run inside ``open3d_quiet_serial()``: one
Open3D thread (an object crop takes milliseconds; it cost ~10 % here) and warnings silenced,
both restored afterwards. The thread count is process-wide Open3D state: do not run Open3D
from other Python threads at the same time.
"""

from __future__ import annotations

import contextlib

import numpy as np
import open3d as o3d
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist

from stablepose.checks import positive
from stablepose.geometry import apply, check_pose, rotate

__all__ = ["ICP_STAGES", "MAX_SCENE_POINTS", "CULL_EVERY", "METHODS", "check_cloud",
           "cloud_diameter", "open3d_quiet_serial", "evaluate_fit", "refine_icp"]

#: Correspondence distances of the coarse-to-fine stages, as fractions of the diameter.
ICP_STAGES = (0.3, 0.15, 0.05, 0.025)

#: The coarse ICP stages register onto at most this many scene points (see the docstring).
MAX_SCENE_POINTS = 4000

#: With model normals, the camera-facing model points are re-selected every this many steps.
CULL_EVERY = 5

#: ICP error metrics ``refine_icp`` accepts.
METHODS = ("point_to_plane", "point_to_point")

_REG = o3d.pipelines.registration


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
    p = np.asarray(points, dtype=np.float64)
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


def _cloud(points: np.ndarray, normals: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(normals)
    return pc


def _facing(T: np.ndarray, model_points: np.ndarray, model_normals: np.ndarray | None):
    """The model points that face the camera at pose ``T`` (all of them without normals)."""
    if model_normals is None:
        return model_points
    facing = np.einsum("ij,ij->i", rotate(T[:3, :3], model_normals), apply(T, model_points)) < 0
    # A pose that shows (almost) nothing, e.g. behind the camera, keeps every point.
    return model_points[facing] if np.count_nonzero(facing) >= 3 else model_points


def _largest_motion(T_a: np.ndarray, T_b: np.ndarray, points: np.ndarray) -> float:
    """How far (metres) any of the model points moves between poses ``T_a`` and ``T_b``."""
    return float(np.linalg.norm(apply(T_b, points) - apply(T_a, points), axis=1).max())


def evaluate_fit(T, scene_points, model_points, model_normals=None,
                 max_correspondence: float = 0.0025) -> tuple[float, float]:
    """How well the model at pose ``T`` explains the scene.

    Args:
        T: (4, 4) pose ``T_m2c``, metres.
        scene_points: (N, 3) float, metres, camera frame.
        model_points: (M, 3) float, metres, model frame.
        model_normals: (M, 3) outward model normals, or None (then no back-face culling).
        max_correspondence: inlier distance, metres.

    Returns:
        ``(fitness, rmse)``: the fraction in [0, 1] of camera-facing model points with a scene
        point within ``max_correspondence``, and the RMSE (metres) of those distances
        (0 when there is no inlier).
    """
    T = check_pose(T, "T")
    scene, _ = check_cloud(scene_points, None, "scene")
    model, normals = check_cloud(model_points, model_normals, "model")
    dist = positive(max_correspondence, "max_correspondence")
    with open3d_quiet_serial():
        res = _REG.evaluate_registration(_cloud(_facing(T, model, normals)), _cloud(scene), dist,
                                         T)
    return float(res.fitness), float(res.inlier_rmse)


# ----------------------------------------------------------------------------- ICP

def refine_icp(T_init, scene_points, scene_normals, model_points, model_normals=None, *,
               max_correspondence=None, iterations: int = 30, method: str = "point_to_plane",
               diameter: float | None = None) -> tuple[np.ndarray, float, float]:
    """Refine a pose by coarse-to-fine ICP of the model onto the scene.

    Args:
        T_init: (4, 4) starting pose ``T_m2c`` (model to camera), metres.
        scene_points: (N, 3) float, metres, camera frame: the object's observed points
            (the coarse stages use ``MAX_SCENE_POINTS`` of them at most).
        scene_normals: (N, 3) scene normals (any orientation for point-to-plane), or None
            for ``method="point_to_point"``.
        model_points: (M, 3) float, metres, model frame.
        model_normals: (M, 3) outward model normals, or None; when given, model points that
            face away from the camera are left out (see the module docstring).
        max_correspondence: the stages' correspondence distances in metres, coarse to fine
            (a number for one stage); None means ``ICP_STAGES`` x ``diameter``.
        iterations: the most ICP iterations per stage (Open3D also stops a run when fitness
            and RMSE change by less than 1e-6 relative).
        method: error metric of the last stage (the coarse ones are point-to-point):
            ``"point_to_plane"`` (needs ``scene_normals``) or ``"point_to_point"``.
        diameter: object diameter in metres for the default distances; None computes it
            from ``model_points`` (``cloud_diameter``).

    Returns:
        ``(T (4, 4) float64, fitness, rmse)``: the refined ``T_m2c`` and ``evaluate_fit`` of
        it at the finest distance. A stage without any correspondence leaves the pose as it
        was (fitness 0), it does not raise.

    Raises:
        ValueError: on malformed poses, clouds, distances, iterations or method.
    """
    T = check_pose(T_init, "T_init")
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, found {method!r}")
    if method == "point_to_plane" and scene_normals is None:
        raise ValueError("scene_normals: point_to_plane ICP needs the scene normals, found None "
                         "(pass them or use method='point_to_point')")
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) \
            or iterations < 1:
        raise ValueError(f"iterations: expected a positive integer, found {iterations!r}")
    scene, scene_n = check_cloud(scene_points, scene_normals, "scene")
    model, model_n = check_cloud(model_points, model_normals, "model")
    if max_correspondence is None:
        diameter = cloud_diameter(model) if diameter is None else positive(diameter, "diameter")
    distances = _distances(max_correspondence, diameter if max_correspondence is None else 1.0)

    point_to_point = _REG.TransformationEstimationPointToPoint(False)
    final = (_REG.TransformationEstimationPointToPlane() if method == "point_to_plane"
             else point_to_point)
    # Without normals one Open3D call per stage; with them, re-cull every CULL_EVERY steps.
    per_round = int(iterations) if model_n is None else min(CULL_EVERY, int(iterations))
    rounds = -(-int(iterations) // per_round)
    criteria = _REG.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6,
                                           max_iteration=per_round)
    full = _cloud(scene, scene_n)
    thinned = full
    if len(scene) > MAX_SCENE_POINTS:
        keep = np.linspace(0, len(scene) - 1, MAX_SCENE_POINTS).round().astype(int)
        thinned = _cloud(scene[keep], None if scene_n is None else scene_n[keep])
    with open3d_quiet_serial():
        for k, dist in enumerate(distances):
            last = k == len(distances) - 1
            estimation, target = (final, full) if last else (point_to_point, thinned)
            for _ in range(rounds):
                points = _facing(T, model, model_n)
                source = _cloud(points)
                T_new = np.array(_REG.registration_icp(source, target, dist, T, estimation,
                                                       criteria).transformation)
                if estimation is not point_to_point and _largest_motion(T, T_new, points) > dist:
                    # A sliding direction made the point-to-plane system (near) singular.
                    T_new = np.array(_REG.registration_icp(source, target, dist, T,
                                                           point_to_point,
                                                           criteria).transformation)
                step, T = np.abs(T_new - T).max(), T_new
                if step < 1e-9:
                    break
    fitness, rmse = evaluate_fit(T, scene, model, model_n, distances[-1])
    return T, fitness, rmse
