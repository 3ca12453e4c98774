"""FPFH features + RANSAC global registration + ICP (Open3D), a learning-free peer.

Fast Point Feature Histograms (Rusu et al., ICRA 2009) describe each point by histograms of
the angles between its normal and its neighbours' within a radius. Both the model and the
crop are voxel-downsampled, described, and matched feature to feature; RANSAC draws three
matches at a time, fits a rigid transform, prunes it with cheap checks (edge-length ratios,
inlier distance), and keeps the transform with the most inliers (Open3D's
``registration_ransac_based_on_feature_matching``). The result is refined by the kit's
coarse-to-fine point-to-plane ICP (``stablepose.refine``).

Source is the model and target the scene, so every transform maps model to camera
(``T_m2c``). RANSAC draws from Open3D's global generator; ``estimate`` seeds it
(``o3d.utility.random.seed``) before every call, so one crop gives the same pose whatever was
estimated before, and runs it on one Open3D thread (``refine.open3d_quiet_serial``), so
that repeated runs return the same bytes.
"""

from __future__ import annotations

import time

import numpy as np
import open3d as o3d

from stablepose.baselines import BaselineResult
from stablepose.checks import integer, positive
from stablepose.refine import check_cloud, model_diameter, open3d_quiet_serial, refine_icp

__all__ = ["FPFHEstimator", "MIN_SCENE_POINTS"]

#: Crops with fewer points after downsampling than this give a "failed" result.
MIN_SCENE_POINTS = 10

_REG = o3d.pipelines.registration


def _features(points: np.ndarray, normals: np.ndarray, voxel: float, radius: float):
    """Voxel-downsampled cloud (normals averaged, re-normalised) and its FPFH features."""
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.normals = o3d.utility.Vector3dVector(normals)
    pc = pc.voxel_down_sample(voxel)
    pc.normalize_normals()
    feat = _REG.compute_fpfh_feature(pc, o3d.geometry.KDTreeSearchParamHybrid(radius=radius,
                                                                              max_nn=100))
    return pc, feat


class FPFHEstimator:
    """FPFH + RANSAC + ICP pose estimator of one object.

    Args:
        model_points: (M, 3) float, metres, model frame (a few thousand points are plenty:
            they are voxel-downsampled).
        model_normals: (M, 3) outward normals.
        voxel: downsampling voxel size in metres; None means 0.05 x diameter.
        feature_radius: FPFH radius in voxels (5: a quarter of the diameter by default).
        ransac_distance: RANSAC inlier distance in voxels.
        max_iterations: RANSAC iterations at most.
        confidence: RANSAC stops early once this confident that it has the best model.
        seed: seed of Open3D's generator before each RANSAC run.
        refine: refine the RANSAC pose with ``refine_icp``.
        diameter: object diameter in metres; None computes it from the model points.

    Attributes:
        name: ``"fpfh"``.
    """

    name = "fpfh"

    def __init__(self, model_points, model_normals, voxel: float | None = None,
                 feature_radius: float = 5.0, ransac_distance: float = 1.5,
                 max_iterations: int = 100_000, confidence: float = 0.999, seed: int = 0,
                 refine: bool = True, diameter: float | None = None):
        points, normals = check_cloud(model_points, model_normals, "model", min_points=4)
        if normals is None:
            raise ValueError("model_normals: FPFH needs model normals, found None")
        self.diameter = model_diameter(points, diameter)
        self.voxel = 0.05 * self.diameter if voxel is None else positive(voxel, "voxel")
        self.feature_radius = positive(feature_radius, "feature_radius") * self.voxel
        self.ransac_distance = positive(ransac_distance, "ransac_distance") * self.voxel
        self.max_iterations = integer(max_iterations, "max_iterations", 1)
        if not 0.0 < float(confidence) < 1.0:
            raise ValueError(f"confidence: expected a number in (0, 1), found {confidence!r}")
        self.confidence = float(confidence)
        self.seed = integer(seed, "seed")
        self.refine = bool(refine)
        self.model_points, self.model_normals = points, normals
        self._model, self._model_features = _features(points, normals, self.voxel,
                                                      self.feature_radius)

    def estimate(self, scene_points, scene_normals) -> BaselineResult:
        """Pose of the object in its crop.

        Args:
            scene_points: (N, 3) float, metres, camera frame (the crop's valid pixels).
            scene_normals: (N, 3) normals oriented towards the camera.

        Returns:
            BaselineResult; score = ICP fitness (``evaluate_fit`` at 0.025 x diameter), or the
            RANSAC inlier fraction without refinement; status ``"failed"`` when the downsampled
            crop has fewer than ``MIN_SCENE_POINTS`` points or RANSAC finds no inlier.
        """
        start = time.perf_counter()
        points, normals = check_cloud(scene_points, scene_normals, "scene", min_points=0)
        if normals is None:
            raise ValueError("scene_normals: FPFH needs scene normals, found None")
        if len(points) < MIN_SCENE_POINTS:
            return BaselineResult.failed(time.perf_counter() - start)
        scene, scene_features = _features(points, normals, self.voxel, self.feature_radius)
        if len(scene.points) < MIN_SCENE_POINTS:
            return BaselineResult.failed(time.perf_counter() - start)
        checkers = [_REG.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                    _REG.CorrespondenceCheckerBasedOnDistance(self.ransac_distance)]
        with open3d_quiet_serial():
            o3d.utility.random.seed(self.seed)
            ransac = _REG.registration_ransac_based_on_feature_matching(
                self._model, scene, self._model_features, scene_features, False,
                self.ransac_distance, _REG.TransformationEstimationPointToPoint(False), 3,
                checkers, _REG.RANSACConvergenceCriteria(self.max_iterations, self.confidence))
        if ransac.fitness <= 0:
            return BaselineResult.failed(time.perf_counter() - start)
        T = np.array(ransac.transformation, dtype=np.float64)
        score = float(ransac.fitness)
        if self.refine:
            T, score, _ = refine_icp(T, points, normals, self.model_points, self.model_normals,
                                     diameter=self.diameter)
        return BaselineResult(T, score, time.perf_counter() - start)
