"""Inference: from raw depth to one pose per object (stability-weighted averaging).

:func:`estimate_pose` runs the whole method on one object: crop the object's depth,
extract planar and cylindrical patches, sample the stable groups, predict a pose per group
with the network, average them weighted by stability, and optionally refine with ICP. The
paper's two fallbacks apply: fewer than three patches -> the whole-object prediction; no
stable group -> the prediction from the inter-patch context feature.

StablePose predicts one pose per stable patch group and averages them, each weighted by its
group's stability score (paper, Sec. 4.4). Two details make the average correct:

- Rotations are averaged as quaternions with the eigenvector method
  (:func:`stablepose.geometry.quat_mean`), which ignores the sign ambiguity ``q ~ -q``.
- For a symmetric object, two groups may predict *different but equivalent* poses
  (``T`` and ``T @ S``). Averaging those directly gives a pose between them that is right
  for neither, so each prediction is first replaced by its symmetric equivalent closest to
  a reference (the most stable group's pose): :func:`reconcile_symmetric`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from stablepose import geometry, stability
from stablepose.camera import Camera, as_depth, check_metres
from stablepose.checks import integer
from stablepose.checks import weights as check_weights
from stablepose.data.bop import SYMMETRY_CLASSES, symmetry_class

__all__ = ["reconcile_symmetric", "average_poses", "pose_from_axis", "average_axes",
           "half_turns", "PoseEstimate", "StablePoseEstimator", "estimate_pose", "STATUS_OK",
           "ROUTE_NAMES", "ICP_HYPOTHESES", "observed_free_dofs", "REQUEST_KEYS"]

STATUS_OK = "ok"
"""``PoseEstimate.status`` of a pose that was estimated; anything else says why not."""

ROUTE_NAMES = ("stable groups", "context fallback", "object fallback")
"""``PoseEstimate.route`` by the network's route index (ROUTE_GROUP, _CONTEXT, _OBJECT)."""

ICP_HYPOTHESES = ("route", "object", "context", "half turn 1", "half turn 2", "half turn 3")
"""The poses ICP starts from, best fit kept (``IcpScene.refine_best``, which stops those far
behind after the wide stages): the route's pose, the whole-object heads'
(``PoseEstimate.head_poses``; a head's pose that is the route's, on a fallback, is refined
once) and, on the object fallback only, the route's pose turned half a turn about each of the
model's principal axes (:func:`half_turns`)."""


def _check_poses(poses, name: str = "poses") -> np.ndarray:
    if np.ndim(poses) != 3 or len(poses) == 0:
        raise ValueError(f"{name}: expected shape (G, 4, 4) with G >= 1, found "
                         f"{np.shape(poses)}")
    return geometry.check_rigid(poses, name)


def reconcile_symmetric(poses, symmetries, reference) -> np.ndarray:
    """Replace each pose by its symmetric equivalent whose rotation is closest to ``reference``.

    Args:
        poses: (G, 4, 4) model-to-camera poses, metres.
        symmetries: (S, 4, 4) model-frame symmetry transforms (identity included), or None.
        reference: (4, 4) the pose to agree with.

    Returns:
        (G, 4, 4): ``poses[g] @ symmetries[s_g]`` with ``s_g`` minimising the rotation angle
        to ``reference``.
    """
    T = _check_poses(poses)
    S = geometry.check_symmetries(symmetries)
    ref = _check_poses(np.asarray(reference)[None], "reference")[0]
    candidates = T[:, None] @ S[None]                                     # (G, S, 4, 4)
    angles = geometry.rotation_angle(ref[:3, :3], candidates[..., :3, :3])  # (G, S)
    return candidates[np.arange(len(T)), np.argmin(angles, axis=1)]


def average_poses(poses, weights=None, symmetries=None) -> np.ndarray:
    """Stability-weighted average of poses ``(G, 4, 4)``; returns a (4, 4) pose.

    Symmetric equivalents are reconciled to the highest-weighted pose first; rotations are
    averaged as quaternions (eigenvector method), translations arithmetically, both with
    the same weights.

    Args:
        poses: (G, 4, 4) model-to-camera, metres.
        weights: (G,) non-negative, not all zero (stability scores); None for equal weights.
        symmetries: (S, 4, 4) model-frame symmetry transforms, or None for none.
    """
    T = _check_poses(poses)
    w = np.ones(len(T)) if weights is None else check_weights(weights, len(T))
    T = reconcile_symmetric(T, symmetries, T[int(np.argmax(w))])
    q = geometry.matrix_to_quat(T[:, :3, :3])
    R = geometry.quat_to_matrix(geometry.quat_mean(q, w))
    t = (w[:, None] * T[:, :3, 3]).sum(axis=0) / w.sum()
    return geometry.make_transform(R, t)


def pose_from_axis(axis_point, axis_dir, model_axis_point, model_axis_dir) -> np.ndarray:
    """A pose of a continuously symmetric object from its predicted symmetry axis.

    The rotation about the axis is undetermined (it is the symmetry), so the pose is the
    smallest rotation taking the model's axis onto the predicted one, with the model's axis
    point placed on the predicted axis point. (The paper writes a rotation of pi/2 about the
    predicted axis; that leaves the model axis pointing anywhere, so the kit aligns the axes.)

    Args:
        axis_point, axis_dir: (3,) the predicted axis in the camera frame, metres.
        model_axis_point, model_axis_dir: (3,) the symmetry axis in the model frame
            (BOP ``symmetries_continuous`` offset and axis).

    Returns:
        (4, 4) model-to-camera pose.
    """
    a = np.asarray(model_axis_dir, dtype=np.float64)
    b = np.asarray(axis_dir, dtype=np.float64)
    if np.linalg.norm(a) < 1e-12 or np.linalg.norm(b) < 1e-12:
        raise ValueError("axis_dir, model_axis_dir: directions must be non-zero")
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    cross, cos = np.cross(a, b), float(a @ b)
    if np.linalg.norm(cross) < 1e-12:
        if cos > 0:
            R = np.eye(3)
        else:  # opposite: half a turn about any axis perpendicular to a
            R = geometry.rotation_about_axis(geometry.perpendicular_basis(a)[0], np.pi)
    else:
        R = geometry.rotation_about_axis(cross, np.arctan2(np.linalg.norm(cross), cos))
    t = np.asarray(axis_point, dtype=np.float64) - R @ np.asarray(model_axis_point, float)
    return geometry.make_transform(R, t)


def average_axes(points, directions, weights, reference_point) -> tuple[np.ndarray, np.ndarray]:
    """Weighted average of rotation axes (a direction's sign is meaningless for an axis).

    Directions are flipped to agree with the highest-weighted one, averaged and normalised;
    each axis is represented by its point nearest ``reference_point`` (an axis point can
    slide along the axis), and those points are averaged.

    Args:
        points, directions: (G, 3) a point on each axis and its direction, metres.
        weights: (G,) non-negative, not all zero.
        reference_point: (3,) e.g. the centre of the observed points.

    Returns:
        (point (3,), unit direction (3,)).
    """
    p = np.asarray(points, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    reference = np.asarray(reference_point, dtype=np.float64)
    if p.ndim != 2 or p.shape[1:] != (3,) or len(p) == 0 or d.shape != p.shape \
            or reference.shape != (3,):
        raise ValueError(f"average_axes: expected points and directions of one shape (G, 3), "
                         f"G >= 1, and a reference_point (3,), found {p.shape}, {d.shape}, "
                         f"{reference.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(d)) and np.all(np.isfinite(reference))):
        raise ValueError("average_axes: points, directions and reference_point must be finite")
    w = check_weights(weights, len(p))
    length = np.linalg.norm(d, axis=1, keepdims=True)
    if np.any(length < 1e-12):
        raise ValueError("directions: expected non-zero axis directions, found a zero row")
    d = d / length
    d = d * np.where(d @ d[int(np.argmax(w))] < 0, -1.0, 1.0)[:, None]
    direction = (w[:, None] * d).sum(axis=0)
    direction /= np.linalg.norm(direction)
    offsets = reference - p
    nearest = p + np.sum(offsets * d, axis=1, keepdims=True) * d
    return (w[:, None] * nearest).sum(axis=0) / w.sum(), direction


def half_turns(T, model_points) -> np.ndarray:
    """``T`` turned half a turn about each principal axis of the model, through its centroid.

    A rotation learned from little evidence (the object fallback: fewer than three patches)
    is often wrong by such a flip of an elongated or flat part, and ICP cannot undo a half
    turn from within its basin. Principal axes in order of decreasing spread.

    Args:
        T: (4, 4) model-to-camera pose, metres.
        model_points: (M, 3) model-frame points, metres, M >= 3.

    Returns:
        (3, 4, 4): ``T @ F_k`` with ``F_k`` the half turn about axis k through the centroid.
    """
    T = geometry.check_pose(T, "T")
    points = np.asarray(model_points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 3:
        raise ValueError(f"model_points: expected shape (M, 3) with M >= 3, found "
                         f"{points.shape}")
    centroid = points.mean(axis=0)
    axes = np.linalg.eigh(np.cov((points - centroid).T))[1][:, ::-1]
    flips = []
    for k in range(3):
        R = geometry.rotation_about_axis(axes[:, k], np.pi)
        flips.append(T @ geometry.make_transform(R, centroid - R @ centroid))
    return np.stack(flips)


def observed_free_dofs(patches) -> int:
    """Rigid motions (0-6) that slide all ``patches`` (list of
    :class:`stablepose.patches.Patch`) along themselves together: the slippable motions of
    their points and model normals (:func:`stablepose.stability.analyze`); 6 when there are
    none. One plane leaves 3 (two slides, the turn about its normal), two planes at an
    angle 1, three independent planes 0."""
    if not patches:
        return 6
    points = np.concatenate([p.points for p in patches])
    normals = np.concatenate([p.normals for p in patches])
    return stability.analyze(points, normals).n_slippable


@dataclass
class PoseEstimate:
    """The result of :func:`estimate_pose` for one object.

    Attributes:
        T_m2c: (4, 4) model-to-camera pose, metres; None unless ``status == "ok"``.
        status: ``"ok"``, or why no pose was estimated ("empty mask", "no valid depth", ...).
        route: which prediction gave the pose (:data:`ROUTE_NAMES`), "" when none.
        group_poses: (G, 4, 4) the per-group poses that were averaged (G = 0 on a fallback).
        group_weights: (G,) their weights (stability scores; 1 each for groups of 1 or 2 patches).
        n_patches: patches extracted from the crop (0 for the PointNet++ baseline, which
            extracts none).
        refined: whether ICP refined the pose.
        head_poses: the whole-object heads' poses (4, 4), model-to-camera, metres, by head:
            ``"object"`` always, ``"context"`` when the object has two or more patches (its
            context is defined). With ICP they are starting poses beside ``T_m2c``
            (:data:`ICP_HYPOTHESES`).
        refined_from: with ICP, the hypothesis whose refinement fitted best and became
            ``T_m2c``, one of :data:`ICP_HYPOTHESES` (``"route"``: the pose of ``route``).
        timings: seconds per stage: "crop", "patches", "groups", "network", "average", "icp".
        patch_poses: (P, 4, 4) the patch head's pose of each patch the network saw
            (hypothesis 0; model-to-camera, metres). P is at most ``n_patches`` (the
            configuration's ``max_patches`` largest) and 0 for the PointNet++ baseline or a
            failed estimate. A patch pose is trained by the point-to-plane / -axis loss only,
            so it is free in the DoFs its patch leaves free (a plane's in-plane slide and
            rotation about its normal; a cylinder's slide along and rotation about its axis).
        patch_kinds: (P,) str, ``"plane"`` or ``"cylinder"``.
        patch_centers: (P, 3) camera frame, metres: plane centre, or the axis point nearest
            the cylinder patch's centroid (as the patch losses use them).
        patch_dirs: (P, 3) camera frame: unit plane normal or cylinder axis (sign arbitrary).
        free_dofs: rigid motions (0-6) the extracted patches leave free, all of them together
            (:func:`observed_free_dofs`); None when not assessed (no pose, or the PointNet++
            baseline, which extracts no patches).
        under_determined: the observed patches do not pin the pose: ``free_dofs`` exceeds
            what the object's symmetry makes irrelevant (1 for a continuous symmetry, the
            rotation about its axis; else 0). The pose may then be wrong in the free DoFs
            (e.g. an object showing one plane: its rotation about the normal and in-plane
            position are guesses of the network), whatever ``status`` says.
    """

    T_m2c: np.ndarray | None
    status: str
    route: str = ""
    group_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    group_weights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_patches: int = 0
    refined: bool = False
    head_poses: dict = field(default_factory=dict)
    refined_from: str = ""
    timings: dict = field(default_factory=dict)
    patch_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    patch_kinds: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype="<U8"))
    patch_centers: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    patch_dirs: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    free_dofs: int | None = None
    under_determined: bool = False

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK

    @property
    def seconds(self) -> float:
        """Total time of all stages."""
        return float(sum(self.timings.values()))


class StablePoseEstimator:
    """A trained network plus the settings it was trained with, ready to estimate poses.

    Args:
        model: a run folder or checkpoint file of ``stablepose train``.
        icp: refine every pose with coarse-to-fine point-to-plane ICP (needs model points).
        min_valid_px: objects with fewer valid pixels get status "too few valid pixels".
        seed: seed of the point draws (inference is deterministic).
    """

    def __init__(self, model, icp: bool = False, min_valid_px: int = 50, seed: int = 0):
        from stablepose.model.pointnet2 import fold_batch_norm
        from stablepose.train import load_run

        self.min_valid_px = integer(min_valid_px, "min_valid_px", 1)
        self.net, self.config = load_run(Path(model))
        # The trained network with its BatchNorms folded into the layers before them: the
        # same outputs to float rounding, an inference pass without one of its passes per
        # layer (on 80 test crops, one process: the network 33.6 -> 30.7 ms an object, the
        # poses after ICP equal to 2e-13). A copy made here: a later change to ``self.net``
        # does not reach it.
        self._inference_net = fold_batch_norm(self.net)
        self.icp = bool(icp)
        self.seed = int(seed)

    def estimate(self, depth, camera, mask, object_info, model_points=None,
                 model_normals=None, icp: bool | None = None) -> PoseEstimate:
        """One object's pose; see :func:`estimate_pose`."""
        return self.estimate_batch([dict(depth=depth, camera=camera, mask=mask,
                                         object_info=object_info, model_points=model_points,
                                         model_normals=model_normals)], icp=icp)[0]

    def estimate_batch(self, requests: list[dict], icp: bool | None = None
                       ) -> list[PoseEstimate]:
        """Poses of several objects (any frames) with one network forward pass.

        Args:
            requests: dicts with the arguments of :meth:`estimate` (``depth``, ``camera``,
                ``mask``, ``object_info``, optional ``model_points``/``model_normals``).
            icp: refine with ICP; None uses the estimator's setting.

        The process's first call (with and without ICP each) estimates its first request
        once more, untimed and discarded: that loads the compiled kernels (patches, normals,
        sampling, ICP; on a fresh install it compiles them, seconds), so that no estimate's
        ``seconds`` include them.
        """
        from stablepose.patches import extract_patches
        from stablepose.prepare import PrepareSettings, record_from_sample, sample_rng
        from stablepose.train import BASELINES

        icp = self.icp if icp is None else bool(icp)
        if requests and icp not in _KERNELS_LOADED:
            _KERNELS_LOADED.add(icp)
            self.estimate_batch(requests[:1], icp=icp)

        settings = PrepareSettings(**self.config.prepare_settings_kwargs())
        results: list[PoseEstimate | None] = []
        prepared, waiting = [], []
        for index, req in enumerate(requests):
            timings = {}
            start = time.perf_counter()
            sample, status = self._observe(req)
            timings["crop"] = time.perf_counter() - start
            if sample is None:
                results.append(PoseEstimate(None, status, timings=timings))
                continue
            start = time.perf_counter()
            # The PointNet++ baselines read the object cloud alone: they get no patches (and
            # so no groups), and their time is that of the object cloud's path only.
            patches = ([] if self.config.method in BASELINES
                       else extract_patches(sample.points, sample.valid))
            free = None if self.config.method in BASELINES else observed_free_dofs(patches)
            timings["patches"] = time.perf_counter() - start
            start = time.perf_counter()
            record = record_from_sample(sample, settings, patches=patches)
            prepared.append(record.resample(self.net.profile,
                                            sample_rng(self.seed, record.ids, 0)))
            timings["groups"] = time.perf_counter() - start
            results.append(None)
            waiting.append((index, sample, len(patches), free, timings))
        if not waiting:
            return results

        start = time.perf_counter()
        batch, out = self._network_pass(prepared)
        network_seconds = (time.perf_counter() - start) / len(waiting)
        for b, (index, sample, n_patches, free, timings) in enumerate(waiting):
            timings["network"] = network_seconds
            start = time.perf_counter()
            estimate = self._pose_from_output(out, batch, b, prepared[b], n_patches)
            if free is not None:
                irrelevant = 1 if sample.symmetry_class == "continuous" else 0
                estimate.free_dofs, estimate.under_determined = free, free > irrelevant
            timings["average"] = time.perf_counter() - start
            if icp:
                start = time.perf_counter()
                estimate = self._refine(estimate, sample, requests[index])
                timings["icp"] = time.perf_counter() - start
            estimate.timings = timings
            results[index] = estimate
        return results

    def estimate_prepared(self, samples: list) -> list[PoseEstimate]:
        """Poses of prepared samples (:class:`stablepose.prepare.PreparedSample`, e.g. the
        items of a training cache) with one network pass: the route, group averaging and
        fallbacks of :meth:`estimate_batch`, from the sample's own patches and groups
        instead of a fresh extraction (no crop, no ICP, no free-DoF analysis)."""
        if not samples:
            return []
        batch, out = self._network_pass(samples)
        return [self._pose_from_output(out, batch, b, s, s.n_patches)
                for b, s in enumerate(samples)]

    def _network_pass(self, samples: list):
        """``(batch, network output)`` of prepared samples, in one no-grad pass."""
        import torch

        from stablepose.prepare import collate

        batch, _ = collate(samples)
        # Inference reads hypothesis 0 only, and the symmetries reconcile the group poses, not
        # the slots: an object with more symmetries than the heads have slots (one no training
        # crop showed) is estimated all the same.
        slots = self.net.profile.n_hypotheses
        if int(batch.n_poses.max()) > slots:
            batch = replace(batch, n_poses=batch.n_poses.clamp(max=slots))
        with torch.no_grad():
            return batch, self._inference_net(batch)

    def _observe(self, req: dict):
        """The object's crop as an ObjectSample with an unknown (NaN) pose, or (None, why)."""
        from stablepose.data.samples import ObjectSample, SampleParams, crop_object
        from stablepose.data.symmetry import symmetry_transforms

        depth, camera, mask, info = _checked_request(req)
        if not mask.any():
            return None, "empty mask"
        observed = depth[mask]
        if not np.any(np.isfinite(observed) & (observed > 0)):
            return None, "no valid depth in the mask"
        check_metres(observed)
        points, normals, valid, offset = crop_object(depth, camera, mask)
        if valid.sum() < self.min_valid_px:
            return None, f"too few valid pixels ({int(valid.sum())} < {self.min_valid_px})"
        sym_class = info.get("symmetry_class") or symmetry_class(info)
        profile = self.net.profile
        sample = ObjectSample(
            scene_id=0, im_id=0, gt_index=0, obj_id=int(info.get("obj_id", 0)),
            points=points.astype(np.float32), normals=normals.astype(np.float32), valid=valid,
            offset=offset, K=camera.K.copy(), T_m2c=np.full((4, 4), np.nan),
            model_points=np.zeros((profile.n_model_points, 3), np.float32),
            diameter=float(info.get("diameter", np.nan)), symmetry_class=sym_class,
            # The same discretisation as the training samples.
            symmetries=symmetry_transforms(info, SampleParams().sym_continuous_step),
            visib_fract=float("nan"))
        return sample, STATUS_OK

    def _pose_from_output(self, out, batch, b: int, prepared, n_patches: int) -> PoseEstimate:
        from stablepose.model.network import (
            ROUTE_CONTEXT,
            ROUTE_GROUP,
            SYM_CONTINUOUS,
        )

        route = int(out.route[b])     # the PointNet++ baselines have no patches: ROUTE_OBJECT
        # The paper's PointNet++ baseline regresses a pose for every object (its loss only
        # knows whether the object is symmetric); every other method predicts the axis of a
        # continuously symmetric object.
        continuous = prepared.sym_class == SYM_CONTINUOUS and self.config.method != "pointnet2"
        centre = batch.object_points[b].double().mean(dim=0).numpy()

        def pose(quat, t) -> np.ndarray:
            return geometry.make_transform(geometry.quat_to_matrix(quat.double().numpy()),
                                           t.double().numpy())

        def axis_pose(point, direction) -> np.ndarray:
            return pose_from_axis(point, direction, prepared.axis_point, prepared.axis_dir)

        def head_pose(head: str) -> np.ndarray:
            if continuous:
                return axis_pose(getattr(out, f"{head}_axis_point")[b].double().numpy(),
                                 getattr(out, f"{head}_axis_dir")[b].double().numpy())
            return pose(getattr(out, f"{head}_quat")[b, 0], getattr(out, f"{head}_t")[b, 0])

        heads = ("object", "context") if bool(out.has_context[b]) else ("object",)
        head_poses = {head: head_pose(head) for head in heads}
        group_poses, weights = np.zeros((0, 4, 4)), np.zeros(0)
        if route == ROUTE_GROUP:
            G = int(batch.group_mask[b].sum())
            # Stability scores (1 each for groups of fewer than 3 patches); a set of groups
            # that all score 0 (size- or distance-sampled, none stable) is averaged uniformly.
            weights = batch.group_weights[b, :G].double().numpy()
            weights = weights if weights.sum() > 0 else np.ones(G)
            if continuous:
                points = out.group_axis_point[b, :G].double().numpy()
                dirs = out.group_axis_dir[b, :G].double().numpy()
                group_poses = np.stack([axis_pose(p, d) for p, d in zip(points, dirs,
                                                                         strict=True)])
                T = axis_pose(*average_axes(points, dirs, weights, centre))
            else:
                group_poses = np.stack([pose(out.group_quat[b, g, 0], out.group_t[b, g, 0])
                                        for g in range(G)])
                T = average_poses(group_poses, weights, prepared.symmetries)
        else:
            T = head_poses["context" if route == ROUTE_CONTEXT else "object"]
        return PoseEstimate(T, STATUS_OK, ROUTE_NAMES[route], group_poses, weights, n_patches,
                            head_poses=head_poses, **self._patch_predictions(out, b, prepared))

    def _patch_predictions(self, out, b: int, prepared) -> dict:
        """The ``patch_*`` fields of :class:`PoseEstimate` for batch row ``b``."""
        from stablepose.losses import PATCH_CYLINDER

        P = prepared.n_patches
        if P == 0:
            return {}
        quat = out.patch_quat[b, :P, 0].double().numpy()
        t = out.patch_t[b, :P, 0].double().numpy()
        return dict(patch_poses=geometry.make_transform(geometry.quat_to_matrix(quat), t),
                    patch_kinds=np.where(prepared.patch_kind == PATCH_CYLINDER, "cylinder",
                                         "plane").astype("<U8"),
                    patch_centers=np.array(prepared.patch_point, np.float64),
                    patch_dirs=np.array(prepared.patch_dir, np.float64))

    def _refine(self, estimate: PoseEstimate, sample, req: dict) -> PoseEstimate:
        """ICP from each distinct pose of :data:`ICP_HYPOTHESES` on the same crop
        (``IcpScene.refine_best``: starts far behind the best after the wide stages stop
        there); the best fit (the lower RMSE, then the earlier hypothesis, on a tie) becomes
        the pose, as the PPF baseline keeps the best of its votes. When even the best fit has
        no inlier, the network's pose stays (``refined`` False)."""
        from stablepose.refine import IcpScene

        if req.get("model_points") is None:
            raise ValueError("model_points: ICP refinement needs the object's model points")
        diameter = req["object_info"].get("diameter")
        candidates = {"route": estimate.T_m2c, **estimate.head_poses}
        if estimate.route == "object fallback":
            turned = half_turns(estimate.T_m2c, req["model_points"])
            candidates.update(zip(ICP_HYPOTHESES[3:], turned, strict=True))
        starts = {}
        for name in ICP_HYPOTHESES:
            T = candidates.get(name)
            if T is not None and not any(np.array_equal(T, other) for other in starts.values()):
                starts[name] = T
        best, T, fitness, _ = IcpScene(*sample.valid_points()).refine_best(
            list(starts.values()), req["model_points"], req.get("model_normals"),
            diameter=diameter)
        if fitness == 0:  # no model point lands near the crop: ICP had nothing to align
            return estimate
        estimate.T_m2c, estimate.refined, estimate.refined_from = T, True, list(starts)[best]
        return estimate


_KERNELS_LOADED: set[bool] = set()
"""The ICP settings (True, False) :meth:`StablePoseEstimator.estimate_batch` has loaded the
compiled kernels for in this process."""

#: The keys every estimate request must have.
REQUEST_KEYS = ("depth", "camera", "mask", "object_info")


def _checked_request(req: dict):
    """``(depth (H, W) float64, camera, mask (H, W) bool, object_info)`` of an estimate
    request, or a ValueError naming the argument that is malformed."""
    missing = [k for k in REQUEST_KEYS if not isinstance(req, dict) or k not in req]
    if missing:
        raise ValueError(f"request: missing {', '.join(missing)}; a request is a dict with "
                         f"the keys {', '.join(REQUEST_KEYS)} (and optionally model_points, "
                         f"model_normals)")
    depth = as_depth(req["depth"])
    camera = req["camera"]
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected a stablepose.camera.Camera (Camera(K, width, "
                         f"height)), found {type(camera).__name__}")
    if (camera.height, camera.width) != depth.shape:
        raise ValueError(f"camera: its image is {camera.width} x {camera.height}, the depth "
                         f"image {depth.shape[1]} x {depth.shape[0]} (Camera.scaled matches "
                         f"intrinsics to a resized image)")
    raw = np.asarray(req["mask"])
    if raw.shape != depth.shape:
        raise ValueError(f"mask: expected the depth's shape {depth.shape}, found {raw.shape}")
    if raw.dtype != bool and (raw.dtype.kind not in "iu" or len(np.unique(raw[raw != 0])) > 1):
        raise ValueError(f"mask: expected a boolean mask (or integers, 0 outside and one value "
                         f"inside), found dtype {raw.dtype} with values "
                         f"{np.unique(raw)[:6].tolist()}; for a label image pass labels == k")
    info = req["object_info"]
    if not isinstance(info, dict):
        raise ValueError(f"object_info: expected the object's models_info entry (a dict), "
                         f"found {type(info).__name__}")
    if info.get("symmetry_class") not in (None, *SYMMETRY_CLASSES):
        raise ValueError(f"object_info: key 'symmetry_class' must be one of "
                         f"{SYMMETRY_CLASSES}, found {info['symmetry_class']!r}")
    return depth, camera, raw != 0, info


def estimate_pose(depth, camera, mask, object_info, model, model_points=None,
                  model_normals=None, icp: bool = False) -> PoseEstimate:
    """StablePose from raw depth to the pose of one object.

    Args:
        depth: (H, W) metres, 0 or NaN where missing.
        camera: :class:`stablepose.camera.Camera` of the image.
        mask: (H, W) bool, the object's visible pixels (from a detector or the ground truth);
            integers work too when they are 0 outside and one value inside (BOP's 0/255 PNGs).
        object_info: the object's parsed ``models_info`` entry (metres): ``diameter``,
            symmetries, ``symmetry_class`` (:meth:`stablepose.data.bop.BopDataset.models_info`;
            derived from the symmetries when absent).
        model: a :class:`StablePoseEstimator`, or a run folder / checkpoint to load.
        model_points, model_normals: (M, 3) model-frame points (and outward normals) for ICP.
        icp: refine with coarse-to-fine point-to-plane ICP.

    Returns:
        A :class:`PoseEstimate`. Bad observations (empty mask, no valid depth, too few
        pixels) give a status saying so and no pose, not an exception; an object without
        patches takes the whole-object fallback.

    Raises:
        ValueError: a malformed request, naming the argument: depth not (H, W) or not in
            metres (``camera.check_metres``), a camera that is not a ``Camera`` or not of
            the image's size, a mask of another shape or a label image, an unknown
            ``symmetry_class``, model points whose extent does not match the diameter
            (``refine.model_diameter``).
    """
    estimator = model if isinstance(model, StablePoseEstimator) else StablePoseEstimator(model)
    return estimator.estimate(depth, camera, mask, object_info, model_points, model_normals,
                              icp=icp)
