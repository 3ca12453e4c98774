"""Point pair features (Drost et al., "Model globally, match locally", CVPR 2010) via OpenCV.

The paper's "Drost-PPF" row. Training describes every pair of model points ``(m1, m2)`` with
normals by ``F = (|d|, angle(n1, d), angle(n2, d), angle(n1, n2))``, ``d = m2 - m1``, quantised
and stored in a hash table. Matching pairs scene reference points with scene neighbours,
looks their features up, and lets every hit vote for a model point and a rotation angle about
the reference normal (a 2-D Hough space per reference point); the peaks are clustered into
poses. OpenCV contrib's ``cv2.ppf_match_3d.PPF3DDetector`` implements it; this module wraps
it, checks the units and refines its best hypotheses with the kit's ICP.

Facts measured while building it (opencv-contrib 5.1, 2 shared CPU cores):

- **Units.** Every OpenCV parameter is relative to the size of the cloud it applies to, so
  metres work as well as millimetres.
- **Pose convention.** ``match`` returns poses that map model to scene, i.e. ``T_m2c`` when the
  scene is in the camera frame (checked in ``tests/test_baselines.py``).
- **Training time** grows much faster than the number of pairs on planar parts: many pairs
  share a feature, so hash buckets grow long. A 500-point model of ``l_bracket`` trained in
  about 0.7 s, a 1000-point one in about 20 s.
- **Scene sampling.** ``match(scene, 1/40, 0.05)`` (OpenCV's sample values, made for full
  scenes) uses every 40th sampled scene point as a reference; an object crop has a few
  hundred sampled points, so only a handful of references vote. The default here is every
  5th: on six parts (30 isolated and 48 tabletop-scene crops, Kinect-like noise, with the
  ICP below) 1/40 gave ADI recall 1.00 / 0.83 at 0.23 / 0.26 s a crop, 1/5 gave
  0.97 / 0.88 at 0.45 / 0.57 s; pass ``scene_step=1/40`` for speed.
- **Refinement.** OpenCV's own ``ICP.registerModelToScene`` made the poses worse in our
  trials (``l_bracket``, top 5 hypotheses); the hypotheses are refined with
  ``stablepose.refine.IcpScene.refine_best`` (point-to-plane, coarse to fine, back-face
  culled; hypotheses far behind the best after the wide stages stop there) and the
  best-fitting one is kept, as StablePose + ICP does with its hypotheses.
- **A flat cloud crashes it.** A scene or model with no extent along x, y or z (a plane
  at one depth, which quantised depth can produce) ends the process with a segmentation
  fault; such scenes give "failed" here and such models a ValueError.

The detector needs the object separated from its support plane; the estimators take object
crops (the mask does that).
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from stablepose.baselines import BaselineResult
from stablepose.checks import integer, positive
from stablepose.refine import ICP_STAGES, IcpScene, check_cloud, evaluate_fit, model_diameter

__all__ = ["PPFEstimator", "MIN_SCENE_POINTS", "MIN_EXTENT"]

#: Crops with fewer valid points give a "failed" result without matching.
MIN_SCENE_POINTS = 10

#: OpenCV's PPF crashes (segmentation fault) on a cloud with no extent along x, y or z, such
#: as a plane at one depth; clouds flatter than this fraction of the diameter are refused.
MIN_EXTENT = 1e-6


def _cloud6(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """OpenCV's point cloud layout: ``(N, 6)`` float32 rows ``x y z nx ny nz``."""
    return np.ascontiguousarray(np.hstack([points, normals]), dtype=np.float32)


def _nearest_rigid(T: np.ndarray) -> np.ndarray:
    """``T`` with its rotation block projected onto SO(3) (OpenCV's poses are single precision
    quaternion averages, orthonormal only to ~1e-7)."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = np.eye(4)
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    out[:3, 3] = T[:3, 3]
    return out


class PPFEstimator:
    """Drost PPF detector of one object, trained at construction.

    Args:
        model_points: (M, 3) float, metres, model frame (e.g. ``model_cloud(mesh, 500, 0)``).
        model_normals: (M, 3) outward normals.
        rel_sampling: model sampling step, fraction of the model size (OpenCV
            ``relativeSamplingStep``); smaller is denser, more accurate and slower to train.
        rel_distance: quantisation of the pair distance, fraction of the model size (OpenCV
            ``relativeDistanceStep``).
        scene_step: fraction of the sampled scene points used as reference points (OpenCV
            ``relativeSceneSampleStep``; 1/5 = every 5th).
        scene_distance: scene sampling step, relative (OpenCV ``relativeSceneDistance``).
        n_hypotheses: how many of the best-voted poses are refined; the best fit is returned.
        refine: refine with the kit's ICP (``IcpScene.refine_best``); without it the top-voted
            pose is returned.
        diameter: object diameter in metres for the ICP distances and the score; None computes
            it from the model points.

    Attributes:
        name: ``"ppf"``.
        train_seconds: how long training took.
    """

    name = "ppf"

    def __init__(self, model_points, model_normals, rel_sampling: float = 0.025,
                 rel_distance: float = 0.05, scene_step: float = 0.2,
                 scene_distance: float = 0.05, n_hypotheses: int = 5, refine: bool = True,
                 diameter: float | None = None):
        points, normals = check_cloud(model_points, model_normals, "model", min_points=4)
        if normals is None:
            raise ValueError("model_normals: PPF needs model normals, found None")
        self.rel_sampling = positive(rel_sampling, "rel_sampling")
        self.rel_distance = positive(rel_distance, "rel_distance")
        self.scene_step = positive(scene_step, "scene_step")
        if self.scene_step > 1:
            raise ValueError(f"scene_step: expected a fraction in (0, 1], found {scene_step!r}")
        self.scene_distance = positive(scene_distance, "scene_distance")
        self.n_hypotheses = integer(n_hypotheses, "n_hypotheses", 1)
        self.refine = bool(refine)
        self.diameter = model_diameter(points, diameter)
        if np.ptp(points, axis=0).min() <= MIN_EXTENT * self.diameter:
            raise ValueError(f"model_points: PPF needs a model with extent along x, y and z, "
                             f"found extents {np.ptp(points, axis=0)} m")
        self.model_points, self.model_normals = points, normals
        start = time.perf_counter()
        self._detector = cv2.ppf_match_3d.PPF3DDetector(self.rel_sampling, self.rel_distance)
        self._detector.trainModel(_cloud6(points, normals))
        self.train_seconds = time.perf_counter() - start

    def hypotheses(self, scene_points, scene_normals) -> list[np.ndarray]:
        """The detector's poses ``T_m2c`` (4, 4), most votes first, unrefined (maybe empty)."""
        points, normals = check_cloud(scene_points, scene_normals, "scene", min_points=0)
        if normals is None:
            raise ValueError("scene_normals: PPF needs scene normals, found None")
        cloud = _cloud6(points, normals)
        if (len(points) < MIN_SCENE_POINTS
                or np.ptp(cloud[:, :3], axis=0).min() <= MIN_EXTENT * self.diameter):
            return []
        matches = self._detector.match(cloud, self.scene_step, self.scene_distance)
        poses = [np.asarray(m.pose, dtype=np.float64) for m in matches]
        return [_nearest_rigid(T) for T in poses if np.all(np.isfinite(T))]

    def estimate(self, scene_points, scene_normals) -> BaselineResult:
        """Pose of the object in its crop.

        Args:
            scene_points: (N, 3) float, metres, camera frame (the crop's valid pixels).
            scene_normals: (N, 3) normals oriented towards the camera.

        Returns:
            BaselineResult; score = ``evaluate_fit`` fitness at 0.025 x diameter; status
            ``"failed"`` when the crop has fewer than ``MIN_SCENE_POINTS`` points, is flat
            along x, y or z (``MIN_EXTENT``), or the detector returns nothing.
        """
        start = time.perf_counter()
        poses = self.hypotheses(scene_points, scene_normals)[:self.n_hypotheses]
        if not poses:
            return BaselineResult.failed(time.perf_counter() - start)
        if not self.refine:
            fitness, _ = evaluate_fit(poses[0], scene_points, self.model_points,
                                      self.model_normals, ICP_STAGES[-1] * self.diameter)
            return BaselineResult(poses[0], fitness, time.perf_counter() - start)
        # The best fit wins; the lower RMSE breaks ties; then the better-voted hypothesis.
        _, T, fitness, _ = IcpScene(scene_points, scene_normals).refine_best(
            poses, self.model_points, self.model_normals, diameter=self.diameter)
        return BaselineResult(T, fitness, time.perf_counter() - start)
