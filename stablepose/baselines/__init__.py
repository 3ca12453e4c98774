"""Depth-only pose baselines the paper compares with, behind one small interface.

Every estimator is built once per object from model points and normals (training can be
slow) and then called per object crop::

    est = PPFEstimator(model_points, model_normals)          # stablepose.baselines.ppf
    result = est.estimate(scene_points, scene_normals)       # -> BaselineResult
    result.T_m2c, result.score, result.seconds, result.status

- ``stablepose.baselines.ppf``: point pair features, Drost et al. 2010 (OpenCV contrib), the
  paper's "Drost-PPF" row.
- ``stablepose.baselines.fpfh``: FPFH features (Rusu et al. 2009) with RANSAC global
  registration (Open3D), a common learning-free peer.

Both end with the shared coarse-to-fine ICP of ``stablepose.refine``. An estimator that finds
nothing returns ``BaselineResult.failed`` (identity pose, score 0, status ``"failed"``); only
malformed input raises ``ValueError``. StablePose's inference can return the same type, so
benchmarks treat all methods alike.

The submodules are not imported here, so ``import stablepose.baselines`` does not pull in
OpenCV. ``model_cloud`` and ``render_crop`` make the inputs the estimators take from a part's
mesh, for tests, benchmarks and notebooks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import trimesh

from stablepose.camera import Camera, depth_to_points, organized_normals
from stablepose.checks import integer
from stablepose.data.render import Renderer, SensorModel
from stablepose.geometry import check_pose

__all__ = ["STATUSES", "BaselineResult", "PoseEstimator", "EstimatorCache", "model_cloud",
           "render_crop"]

#: Values of ``BaselineResult.status``.
STATUSES = ("ok", "failed")


@dataclass(frozen=True)
class BaselineResult:
    """One pose estimate for one object crop.

    Attributes:
        T_m2c: (4, 4) float64 pose, model to camera, metres (identity when failed).
        score: confidence in [0, 1], higher is better (0 when failed); for the baselines the
            ICP fitness of ``stablepose.refine.evaluate_fit``.
        seconds: wall time the estimate took, seconds.
        status: ``"ok"`` or ``"failed"`` (nothing found; the pose means nothing).
    """

    T_m2c: np.ndarray
    score: float
    seconds: float
    status: str = "ok"

    def __post_init__(self):
        T = check_pose(self.T_m2c, "BaselineResult.T_m2c")
        if self.status not in STATUSES:
            raise ValueError(f"BaselineResult.status: expected one of {STATUSES}, found "
                             f"{self.status!r}")
        object.__setattr__(self, "T_m2c", T)
        object.__setattr__(self, "score", float(self.score))
        object.__setattr__(self, "seconds", float(self.seconds))

    @classmethod
    def failed(cls, seconds: float) -> BaselineResult:
        """The result of an estimator that found no pose."""
        return cls(np.eye(4), 0.0, seconds, "failed")

    @property
    def ok(self) -> bool:
        return self.status == "ok"


class PoseEstimator(Protocol):
    """What benchmarks and evaluation expect of a per-object pose estimator."""

    name: str

    def estimate(self, scene_points, scene_normals) -> BaselineResult:
        """Pose of the object from its crop: ``(N, 3)`` points (metres, camera frame) and
        unit normals oriented towards the camera."""
        ...


class EstimatorCache:
    """One estimator per object id, built on first use and kept (PPF trains for seconds).

    Args:
        factory: builds the estimator of an ``obj_id``, e.g.
            ``lambda i: PPFEstimator(*model_cloud(parts[i - 1].mesh, 1000, seed=0))``.

    Example:
        >>> cache = EstimatorCache(make_ppf)             # doctest: +SKIP
        >>> cache[obj_id].estimate(points, normals)      # doctest: +SKIP
    """

    def __init__(self, factory: Callable[[int], PoseEstimator]):
        if not callable(factory):
            raise ValueError(f"factory: expected a callable obj_id -> estimator, found "
                             f"{type(factory).__name__}")
        self._factory = factory
        self._built: dict[int, PoseEstimator] = {}

    def __getitem__(self, obj_id: int) -> PoseEstimator:
        key = integer(obj_id, "obj_id")
        if key not in self._built:
            self._built[key] = self._factory(key)
        return self._built[key]

    def __len__(self) -> int:
        return len(self._built)


def model_cloud(mesh: trimesh.Trimesh, n_points: int, seed) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals sampled on a mesh surface, area-weighted, for the baselines.

    Args:
        mesh: the object model, metres, model frame.
        n_points: how many points.
        seed: int or ``np.random.Generator``; same seed, same points.

    Returns:
        ``(points (n, 3) float64 metres, normals (n, 3) float64 unit)``; each normal is the
        normal of the face the point lies on.
    """
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"mesh: expected a non-empty trimesh.Trimesh, found "
                         f"{type(mesh).__name__}")
    points, faces = trimesh.sample.sample_surface(mesh, integer(n_points, "n_points", 1),
                                                  seed=np.random.default_rng(seed))
    return np.asarray(points, dtype=np.float64), np.asarray(mesh.face_normals[faces],
                                                            dtype=np.float64)


def render_crop(mesh: trimesh.Trimesh, T_m2c, camera: Camera | None = None,
                sensor: SensorModel | None = None, rng=None) -> tuple[np.ndarray, np.ndarray]:
    """The crop a depth camera would give of ``mesh`` alone at ``T_m2c``: its valid points and
    normals, computed from the (optionally corrupted) depth image as from a real sensor.

    Args:
        mesh: the object, metres, model frame.
        T_m2c: (4, 4) pose, metres.
        camera: intrinsics; default ``Camera.tless_primesense()``.
        sensor: depth corruption, e.g. ``SensorModel()``; None keeps the clean depth.
        rng: seed or ``np.random.Generator`` of the sensor noise (needed with a sensor).

    Returns:
        ``(points (N, 3), normals (N, 3))`` float64: metres, camera frame, the object's pixels
        with depth and a normal (``camera.organized_normals``, oriented towards the camera),
        row-major pixel order. N may be 0 when the object is out of view.
    """
    camera = Camera.tless_primesense() if camera is None else camera
    rendered = Renderer([mesh]).render(camera, [T_m2c])
    depth = rendered.depth
    if sensor is not None:
        if rng is None:
            raise ValueError("rng: a sensor model needs a seed or Generator, found None")
        depth = sensor.apply(rendered, rng)
    points, valid = depth_to_points(depth, camera)
    normals, ok = organized_normals(points, valid)
    keep = ok & (rendered.instance == 0)
    return points[keep], normals[keep]
