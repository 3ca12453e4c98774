"""The paper's experiments as functions returning data: variants, evaluation, ``reproduce``.

:func:`reproduce` is ``stablepose reproduce --profile tiny|cpu|paper``: it generates the
synthetic dataset of the profile, trains StablePose, its ablations (the paper's Table 3) and
the PointNet++ direct-regression baseline, evaluates them on the test split beside the
classical depth-only peers (PPF + ICP, FPFH + RANSAC + ICP), and writes a report with the
paper's numbers beside the measured ones, the CSVs behind every table and figure, and the
figures. Output folder::

    OUT/reproduce.json      what the folder's runs and rows were made from (profile, seed,
                            epochs, training cap, a digest of the dataset); a later call with
                            other inputs is refused instead of reusing them
    OUT/data/               the generated dataset (unless --data is given)
    OUT/runs/NAME/          one training run per variant (stablepose.train run folders)
    OUT/targets/NAME.csv    per-target errors of each method (also the evaluation cache)
    OUT/targets/NAME.patches.csv  per-patch errors of single patches' poses (``stablepose``)
    OUT/targets/stablepose_icp.csv  the ``stablepose`` run refined by ICP (the kit's row)
    OUT/targets/NAME.settings.json  the ICP settings the ICP and classical rows were made with
    OUT/main_table.csv      method, ADI / VSD recall (SiSo), seconds per object, paper's
    OUT/ablation_table.csv  the same for the ablations
    OUT/recall_curves.csv   recall against the ADI threshold (x diameter) and the VSD threshold
    OUT/per_dof.csv         mean |error| per DoF (Fig. 4 of the paper); StablePose's paired gains
    OUT/per_dof_patches.csv mean |error| per DoF of single patches' poses, per patch kind
    OUT/fig_per_dof.png  OUT/fig_recall_curves.png  OUT/fig_overlays.png
    OUT/report.md

Evaluation protocols (BOP 2018, as the paper's Table 1 reports them): one estimate per
ground-truth instance of the test split that is at least 10 % visible (on a real BOP tree, of
those its target list names: :mod:`stablepose.data.trees`); the detections are the
ground-truth visible masks (``mask_visib``), so every method gets the same, perfect
segmentation and the numbers measure pose estimation alone (the paper uses a Pix2Pose
detector on T-LESS). Those targets are ViVo (varying number of instances of varying number
of objects: every instance counts). SiSo (single instance of a single object) counts one
target per object and image: the kit takes its most visible instance (the one a detector's
top-1 detection most likely is), :func:`siso_keys`; where no object repeats within an image
(LM-O) the two coincide. Correct if ADI < 0.1 x diameter, or e_VSD < 0.3 (delta 15 mm, tau
20 mm, bop_toolkit's bop18 visibility: pixels without test depth are not visible); ADD(-S)
(the paper's LM-O measure) is ADD for objects without symmetry and ADI for symmetric ones,
< 0.1 x diameter. A method that returns no pose counts as wrong (errors ``inf``).

Per-DoF errors (:func:`per_dof_errors`): the ground truth is first replaced by its symmetric
equivalent ``T_gt @ S`` closest to the estimate (the ``S`` of the object's symmetry set
with the smallest mean model-point distance, ADD); then, in the *model frame*,
``dt = R_gt'^T (t_est - t_gt')`` (translation error along the model's x, y, z axes) and
``dr = rotvec(R_gt'^T R_est)`` (the rotation that takes the ground-truth pose to the
estimate, applied in the model frame, as an axis-angle vector: its components are the
rotation error about the model's x, y, z axes). Both are zero for a perfect estimate.

Fig. 4 of the paper plots these six errors as parallel coordinates. Its caption: "Minimizing
the pose loss of one patch optimizes a specific subset of DoFs (see the curves with light
shading). Minimizing the group pose loss but not per-patch pose loss leads to high overall
pose error (the blue curve). The best overall accuracy is obtained by minimizing both group
and all-patch pose losses (the red curve)." Here the paper's blue and red curves are the
variants ``no_patch_pose`` (group losses only) and ``stablepose`` (both), each the error of
the estimator's final pose; the kit adds ``patch_only`` (every epoch a warm-up epoch:
``warmup_epochs == epochs``, so only the point-to-plane / point-to-axis losses train and the
group head stays as initialised; not in the paper). The light curves are the errors of
single patches' poses
(the patch head, ``PoseEstimate.patch_poses``) of ``stablepose`` (:data:`PATCH_CURVES`), one
mean curve per patch kind. A patch pose is trained by its patch's point-to-plane / -axis loss
alone, which fixes only some DoFs *of the patch*, so :func:`patch_dof_errors` measures it in
the patch's own frame (z = plane normal or cylinder axis), about the patch centre: a plane
constrains tz, rx, ry and leaves tx, ty, rz free; a cylinder constrains tx, ty, rx, ry and
leaves tz, rz free (:data:`PATCH_CONSTRAINED`). Only asymmetric objects (symmetry class
"none") give patch rows: for a symmetric one, which symmetric ground truth a patch pose
should be compared with is ambiguous (the patch loss matches each patch's hypotheses to the
symmetric truths on its own).

Resuming: a variant whose run has trained all its epochs is not trained again, one that has
not is continued with ``train(..., resume=True)``; a method's per-target CSV is reused when
it is newer than its run's checkpoint (for :data:`PATCH_CURVES`, together with its
``NAME.patches.csv``; an older cache without one is evaluated again). A rerun of the same
command therefore only redoes what is missing (and the report). Beside each CSV,
``NAME.call.json`` records which call measured it, so that the report can say which rows'
times were measured together and compare like for like.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import platform
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from stablepose.checks import integer
from stablepose.data.bop import BopDataset, atomic_write_bytes
from stablepose.data.trees import resolve_layout, target_instances
from stablepose.geometry import apply, check_pose, check_symmetries, invert, perpendicular_basis
from stablepose.inference import ICP_HYPOTHESES
from stablepose.metrics import (
    MIN_VISIB_FRACT,
    SISO_ADD_THRESHOLD,
    SISO_VSD_THRESHOLD,
    ErrorRecord,
    compute_recalls,
    paired_recall_gain,
    pose_errors,
    recall,
    symmetry_transforms,
)

__all__ = ["Variant", "VARIANTS", "CLASSICAL", "PROFILE_PRESETS", "CLASSICAL_MAX_TARGETS",
           "DOF_NAMES", "PATCH_CONSTRAINED", "PATCH_CURVES", "Target", "test_targets", "siso_keys",
           "by_frame", "target_instance", "train_variant",
           "variant_config", "per_dof_errors", "patch_dof_errors", "evaluate_run",
           "evaluate_classical", "summarize", "recall_gains", "dof_error_gains", "recall_curves",
           "per_dof_table", "abs_dof_errors", "per_dof_patch_table", "write_target_rows",
           "read_target_rows", "reproduce"]


@dataclass(frozen=True)
class Variant:
    """One trained method of the experiments.

    Attributes:
        name: identifier (run folder ``runs/NAME``, CSV rows).
        label: the paper's row name.
        overrides: :class:`stablepose.train.TrainConfig` fields replaced on the profile's
            default configuration.
        paper_adi, paper_vsd: the paper's SiSo recalls on T-LESS (None where not reported).
        paper_vivo: the paper's ViVo ADI and VSD recalls on T-LESS (main table), or None.
        tables: where it is shown: ``"main"``, ``"ablation"``, ``"figure"`` (Fig. 4 only),
            ``"options"`` (the kit's choices against the paper's reading).
        patch_only: train with the patch losses only (``warmup_epochs = epochs``).
    """

    name: str
    label: str
    overrides: dict = field(default_factory=dict)
    paper_adi: float | None = None
    paper_vsd: float | None = None
    tables: tuple[str, ...] = ("ablation",)
    patch_only: bool = False
    paper_vivo: tuple[float, float] | None = None


VARIANTS: tuple[Variant, ...] = (
    Variant("stablepose", "StablePose", {}, 0.88, 0.73, ("main", "ablation", "figure"),
            paper_vivo=(0.86, 0.69)),
    Variant("pointnet2", "PointNet++ (direct regression, dense point loss)",
            {"method": "pointnet2"}, 0.78, 0.54, ("main",), paper_vivo=(0.74, 0.50)),
    Variant("pointnet2_sym", "PointNet++ with StablePose's symmetry handling (kit)",
            {"method": "pointnet2_sym"}, None, None, ("main",)),
    Variant("one_patch", "one-patch", {"group_size": 1}, 0.70, 0.57),
    Variant("two_patch", "two-patch", {"group_size": 2}, 0.76, 0.63),
    Variant("five_patch", "five-patch", {"group_size": 5}, 0.73, 0.69),
    Variant("size_sampling", "size-based sampling", {"strategy": "size"}, 0.85, 0.69),
    Variant("distance_sampling", "distance-based sampling", {"strategy": "distance"}, 0.77,
            0.68),
    Variant("no_context", "w/o inter-patch contextual feature", {"context": False}),
    Variant("no_patch_pose", "w/o patch-wise pose", {"patch_losses": False}, 0.73, 0.62,
            ("ablation", "figure")),
    Variant("backprop_best", "back-propagate with the best", {"symmetric": "best"}, 0.75, 0.54),
    Variant("patch_only", "patch losses only (Fig. 4)", {}, None, None, ("figure",),
            patch_only=True),
    Variant("paper_losses", "the paper's loss reading (sums, fallbacks on routed objects)",
            {"loss_balance": "paper", "fallbacks_on_all": False}, tables=("options",)),
    Variant("kit_losses", "the kit's loss options (means, fallbacks on every object)",
            {"loss_balance": "mean", "fallbacks_on_all": True}, tables=("options",)),
    Variant("axis_centre", "axis-centre term for continuous objects (kit)",
            {"axis_center_weight": 1.0}, tables=("options",)),
)
"""Every trained method; the paper's numbers are SiSo ADI / VSD recalls (REFERENCES.md) and,
for the main table, ViVo. The paper names the "w/o inter-patch contextual feature" ablation
but reports no number for it. One of ``paper_losses`` and ``kit_losses`` is the profile's own
``stablepose`` configuration (``paper`` takes the paper's reading, ``tiny`` and ``cpu`` the
kit's); :func:`reproduce` trains it once and reports it under both names."""

CLASSICAL: dict[str, dict] = {
    "ppf": dict(label="Drost-PPF + ICP", paper_adi=None, paper_vsd=0.57,
                paper_seconds=1.3),
    "fpfh": dict(label="FPFH + RANSAC + ICP", paper_adi=None, paper_vsd=None,
                 paper_seconds=None),
}
"""Classical depth-only peers (stablepose.baselines) and the paper's numbers where it has them."""

ICP_ROW, ICP_LABEL = "stablepose_icp", "StablePose + ICP (kit; not in the paper)"
"""The main table's extra row: the ``stablepose`` run with every pose refined by the kit's ICP
against the classical peers' model cloud, so that it can be set against PPF + ICP and FPFH +
RANSAC + ICP on equal terms (the paper reports StablePose without refinement)."""

_ICP_START_NAMES = {"route": "the route's pose", "object": "the object head's",
                    "context": "the context head's",
                    **{name: f"the route's pose half-turned about principal axis {name[-1]}"
                       for name in ICP_HYPOTHESES if name.startswith("half turn")}}
"""How the report names each of :data:`stablepose.inference.ICP_HYPOTHESES`."""

PAPER_SECONDS = {"stablepose": 0.4, "pointnet2": 0.4}
"""The paper's inference time per object (T-LESS table), seconds."""

PROFILE_PRESETS = {"tiny": "tiny", "cpu": "small", "paper": "full"}
"""Dataset preset generated for each profile."""

CLASSICAL_MAX_TARGETS = {"tiny": 12, "cpu": 300, "paper": 1000}
"""Targets the classical peers are run on, per profile (a seeded random subset when the test
split has more): PPF takes about 0.5 s per target plus seconds of training per object on two
CPU cores. The tiny test split has 12 targets, so tiny runs them on all."""

DOF_NAMES = ("tx", "ty", "tz", "rx", "ry", "rz")
"""The six per-DoF errors: translation (mm) and rotation (degrees) about the model axes."""

PATCH_CONSTRAINED = {"plane": ("tz", "rx", "ry"), "cylinder": ("tx", "ty", "rx", "ry")}
"""The DoFs (patch frame, z = plane normal / cylinder axis) that a patch's loss constrains;
the others it leaves free."""

PATCH_CURVES = ("stablepose",)
"""Variants whose single patches' poses are evaluated (Fig. 4's light curves)."""

MODEL_POINTS = 1000       # model points for ADD / ADI / MSSD and the per-DoF symmetry choice
CLASSICAL_POINTS = 500    # model points given to PPF / FPFH (PPF training grows fast)
ADI_FRACTIONS = np.linspace(0.0, 0.3, 31)    # recall curve: ADI threshold x diameter
VSD_THRESHOLDS = np.linspace(0.0, 1.0, 21)   # recall curve: e_VSD threshold
N_OVERLAYS = 4


# ---------------------------------------------------------------------------------------
# Targets, configurations, per-DoF errors
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Target:
    """One evaluation target: a ground-truth instance of the test split."""

    scene_id: int
    im_id: int
    gt_index: int
    obj_id: int
    visib_fract: float


def test_targets(dataset: BopDataset, min_visib_fract: float = MIN_VISIB_FRACT,
                 max_targets: int | None = None, seed: int = 0) -> list[Target]:
    """The instances of ``dataset`` at least ``min_visib_fract`` visible, in file order; of
    a test split whose root has a BOP target list, only the listed ones
    (:func:`stablepose.data.trees.target_instances`).

    Args:
        dataset: the test split.
        min_visib_fract: BOP's visibility cut (SiSo: 0.1).
        max_targets: keep a seeded random subset of this many (kept in file order); None: all.
        seed: seed of that subset.
    """
    targets = [Target(scene_id, im_id, inst.gt_index, inst.obj_id, vf)
               for scene_id, im_id, inst, vf in target_instances(dataset, min_visib_fract)]
    if not targets:
        raise ValueError(f"dataset: no instance of {dataset} is at least "
                         f"{min_visib_fract:.0%} visible")
    return targets if max_targets is None else _subset(targets, max_targets, seed)


def _subset(targets: list[Target], max_targets: int, seed: int) -> list[Target]:
    """A seeded random subset of at most ``max_targets`` targets, kept in their order."""
    if len(targets) <= integer(max_targets, "max_targets", 1):
        return targets
    keep = np.sort(np.random.default_rng(seed).permutation(len(targets))[:max_targets])
    return [targets[i] for i in keep]


def siso_keys(targets: Sequence[Target]) -> set[tuple[int, int, int]]:
    """``(scene_id, im_id, gt_index)`` of the SiSo targets among ViVo ``targets``: per object
    and image, its most visible instance (on a tie, the lower gt index)."""
    best: dict[tuple[int, int, int], Target] = {}
    for t in targets:
        key = (t.scene_id, t.im_id, t.obj_id)
        if key not in best or (t.visib_fract, -t.gt_index) > (best[key].visib_fract,
                                                               -best[key].gt_index):
            best[key] = t
    return {(t.scene_id, t.im_id, t.gt_index) for t in best.values()}


def _rows_of(rows: Sequence[dict], keys: set) -> list[dict]:
    """The rows of the targets ``keys`` (``(scene_id, im_id, gt_index)``)."""
    return [r for r in rows if (r["scene_id"], r["im_id"], r["gt_index"]) in keys]


def variant_config(variant: Variant, profile: str, seed: int = 0, epochs: int | None = None,
                   max_samples: int | None = None):
    """The :class:`stablepose.train.TrainConfig` of a variant under a profile."""
    from stablepose.train import default_config

    config = default_config(profile, seed=seed, epochs=epochs, max_samples=max_samples,
                            **variant.overrides)
    if variant.patch_only:
        config = replace(config, warmup_epochs=config.epochs)
    return config


def per_dof_errors(T_est, T_gt, model_points, symmetries=None) -> np.ndarray:
    """Translation and rotation errors per DoF in the model frame, symmetries resolved.

    The ground truth is replaced by ``T_gt @ S`` for the symmetry ``S`` that brings it
    closest to the estimate (smallest mean distance of the model points); then
    ``dt = R_gt^T (t_est - t_gt)`` and ``dr = rotvec(R_gt^T R_est)`` with that ground truth.

    Args:
        T_est, T_gt: (4, 4) model-to-camera poses, metres.
        model_points: (N, 3) model-frame points, metres (to pick the closest symmetry).
        symmetries: (S, 4, 4) model-frame symmetry transforms (identity included), or None.

    Returns:
        (6,) float64: ``dt_x, dt_y, dt_z`` (metres) and ``dr_x, dr_y, dr_z`` (radians), signed.
    """
    T_est = check_pose(T_est, "T_est")
    T_gt = check_pose(T_gt, "T_gt")
    pts = np.asarray(model_points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"model_points: expected shape (N, 3) with N >= 1, found {pts.shape}")
    S = check_symmetries(symmetries)
    candidates = T_gt @ S                                                    # (S, 4, 4)
    posed = np.einsum("sij,nj->sni", candidates[:, :3, :3], pts) + candidates[:, None, :3, 3]
    dist = np.linalg.norm(posed - apply(T_est, pts)[None], axis=2).mean(axis=1)
    gt = candidates[int(np.argmin(dist))]
    delta = invert(gt) @ T_est          # the estimate in the ground truth's model frame
    return np.concatenate([delta[:3, 3], Rotation.from_matrix(delta[:3, :3]).as_rotvec()])


def _patch_frame(z) -> np.ndarray:
    """(3, 3) rows ``x, y, z``: a right-handed orthonormal frame whose z axis is along ``z``.

    Fixed rule: ``x`` is the unit component of the x axis (the y axis when ``z`` is within
    about 25 degrees of x) perpendicular to ``z``; ``y = z cross x``. That is ``x, y = -e2, e1``
    of :func:`stablepose.geometry.perpendicular_basis`.
    """
    z = z / np.linalg.norm(z)
    e1, e2 = perpendicular_basis(z)
    return np.stack([-e2, e1, z])


def patch_dof_errors(T_patch, T_gt, center, direction) -> np.ndarray:
    """A patch pose's six errors in the patch's own frame, about the patch centre.

    The patch centre ``c`` and direction ``d`` are mapped to the model frame with the ground
    truth (``c_m = T_gt^-1 c``, ``d_m = R_gt^T d``); with ``delta = T_gt^-1 T_patch`` (the
    error in the model frame), the translation error at the patch is ``R_d c_m + t_d - c_m``
    and the rotation error ``rotvec(R_d)``, both in the frame of :func:`_patch_frame` of
    ``d_m`` (z along ``d_m``). A plane's loss (Eq. 2) is blind to tx, ty, rz; a cylinder's
    (Eq. 3, ``c`` on the axis) to tz, rz (:data:`PATCH_CONSTRAINED`). The split of an
    in-plane error between tx and ty follows the frame's fixed rule; only the constrained
    and free sets are meaningful. Use it for asymmetric objects (see the module docstring).

    Args:
        T_patch, T_gt: (4, 4) model-to-camera poses, metres.
        center: (3,) camera frame, metres: plane centre, or a point on the cylinder's axis
            (``PoseEstimate.patch_centers``).
        direction: (3,) camera frame: plane normal or cylinder axis, any non-zero length
            and either sign.

    Returns:
        (6,) float64: translation ``x, y, z`` (metres) and rotation ``x, y, z`` (radians),
        signed, patch frame.
    """
    T_patch = check_pose(T_patch, "T_patch")
    T_gt = check_pose(T_gt, "T_gt")
    c = np.asarray(center, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    if c.shape != (3,) or d.shape != (3,) or not np.all(np.isfinite(np.r_[c, d])) \
            or np.linalg.norm(d) < 1e-12:
        raise ValueError(f"center, direction: expected finite (3,) vectors, direction "
                         f"non-zero, found {c!r}, {d!r}")
    gt_inv = invert(T_gt)
    c_m = apply(gt_inv, c[None])[0]
    delta = gt_inv @ T_patch
    frame = _patch_frame(gt_inv[:3, :3] @ d)
    dt = delta[:3, :3] @ c_m + delta[:3, 3] - c_m
    return np.concatenate([frame @ dt, frame @ Rotation.from_matrix(delta[:3, :3]).as_rotvec()])


def _mm_deg(errors: np.ndarray) -> np.ndarray:
    """(6,) metres and radians -> millimetres and degrees."""
    return np.concatenate([errors[:3] * 1000.0, np.degrees(errors[3:])])


# ---------------------------------------------------------------------------------------
# Evaluation
# ---------------------------------------------------------------------------------------

DOF_FIELDS = ("dt_x_mm", "dt_y_mm", "dt_z_mm", "dr_x_deg", "dr_y_deg", "dr_z_deg")
"""The per-DoF error columns (mm, degrees) of the records."""

ROW_FIELDS = ("method", "scene_id", "im_id", "gt_index", "obj_id", "visib_fract", "diameter",
              "status", "route", "refined_from", "seconds", "add", "adi", "add_s", "mssd",
              "vsd", *DOF_FIELDS, "pose")
"""Columns of the per-target records (and of ``targets/NAME.csv``): errors in metres except
the per-DoF ones (mm, degrees) and e_VSD; ``add_s`` is ADD(-S): ADD for an object without
symmetry, ADI for a symmetric one; ``refined_from`` is the ICP hypothesis a refined StablePose
pose came from (``PoseEstimate.refined_from``, "" without ICP); ``pose`` is the estimate's
16 row-major numbers (metres)."""

PATCH_FIELDS = ("method", "scene_id", "im_id", "gt_index", "obj_id", "patch", "kind",
                *DOF_FIELDS)
"""Columns of the per-patch records (``targets/NAME.patches.csv``): the target, the patch's
index among those the network saw, its kind ("plane" / "cylinder") and
:func:`patch_dof_errors` in mm and degrees (patch frame: x, y, z are the patch's axes)."""


def target_instance(frame, target: Target):
    """The frame's ground-truth instance a target names, checked to be the target's object."""
    if not 0 <= target.gt_index < len(frame.instances):
        raise ValueError(f"target {target}: gt_index out of range; image {frame.im_id} of scene "
                         f"{frame.scene_id} has {len(frame.instances)} instances")
    inst = frame.instances[target.gt_index]
    if inst.obj_id != target.obj_id:
        raise ValueError(f"target {target}: instance {target.gt_index} of image {frame.im_id} "
                         f"(scene {frame.scene_id}) is object {inst.obj_id}, not {target.obj_id}")
    return inst


class _Evaluator:
    """Per-object models, points, symmetries and VSD renderers of a dataset, built once."""

    def __init__(self, dataset: BopDataset, seed: int):
        self.dataset, self.seed = dataset, seed
        self._cache: dict[int, dict] = {}

    def object(self, obj_id: int) -> dict:
        if obj_id not in self._cache:
            from stablepose.data.render import Renderer

            info = self.dataset.models_info[obj_id]
            model = self.dataset.model(obj_id)
            if not isinstance(model, trimesh.Trimesh):
                raise ValueError(f"object {obj_id}: its model in {self.dataset.models_dir} is a "
                                 f"point cloud (a PLY without faces); VSD renders the model, so "
                                 f"the evaluation needs meshes")
            self._cache[obj_id] = dict(
                info={**info, "obj_id": obj_id},
                points=self.dataset.model_points(obj_id, MODEL_POINTS, self.seed),
                symmetries=symmetry_transforms(info),
                renderer=Renderer([model]))
        return self._cache[obj_id]

    def peer_cloud(self, obj_id: int) -> tuple[np.ndarray, np.ndarray]:
        """The model points and normals the classical peers are built from, and the ICP row
        refines against: :data:`CLASSICAL_POINTS` surface points, this evaluator's seed."""
        obj = self.object(obj_id)
        if "peer_cloud" not in obj:
            from stablepose.baselines import model_cloud

            obj["peer_cloud"] = model_cloud(self.dataset.model(obj_id), CLASSICAL_POINTS,
                                            seed=self.seed)
        return obj["peer_cloud"]

    def row(self, method: str, target: Target, frame, T_est, status: str, route: str,
            seconds: float, refined_from: str = "") -> dict:
        obj = self.object(target.obj_id)
        inst = target_instance(frame, target)
        diameter = float(obj["info"]["diameter"])
        record = pose_errors(T_est, inst.T_m2c, obj["points"], diameter, camera=frame.camera,
                             symmetries=obj["symmetries"], depth_test=frame.depth,
                             renderer=obj["renderer"], visib_fract=target.visib_fract)
        if T_est is None:
            dof = np.full(6, np.nan)
        else:
            dof = _mm_deg(per_dof_errors(T_est, inst.T_m2c, obj["points"], obj["symmetries"]))
        return dict(method=method, scene_id=target.scene_id, im_id=target.im_id,
                    gt_index=target.gt_index, obj_id=target.obj_id,
                    visib_fract=target.visib_fract, diameter=diameter, status=status,
                    route=route, refined_from=refined_from, seconds=float(seconds),
                    add=record.add, adi=record.adi,
                    add_s=record.add if obj["info"].get("symmetry_class", "none") == "none"
                    else record.adi, mssd=record.mssd, vsd=record.vsd,
                    **dict(zip(DOF_FIELDS, (float(x) for x in dof), strict=True)),
                    pose=None if T_est is None else np.asarray(T_est, dtype=np.float64))

    def patch_rows(self, method: str, target: Target, frame, estimate) -> list[dict]:
        """:data:`PATCH_FIELDS` rows of an estimate's patch poses; none for a symmetric
        object or an estimate without patch poses."""
        if self.object(target.obj_id)["info"].get("symmetry_class", "none") != "none":
            return []
        T_gt = target_instance(frame, target).T_m2c
        return [dict(method=method, scene_id=target.scene_id, im_id=target.im_id,
                     gt_index=target.gt_index, obj_id=target.obj_id, patch=i, kind=str(kind),
                     **dict(zip(DOF_FIELDS, (float(x) for x in _mm_deg(
                         patch_dof_errors(T, T_gt, c, d))), strict=True)))
                for i, (T, kind, c, d) in enumerate(zip(
                    estimate.patch_poses, estimate.patch_kinds, estimate.patch_centers,
                    estimate.patch_dirs, strict=True))]


def by_frame(targets: Sequence[Target]) -> dict[tuple[int, int], list[Target]]:
    """The targets grouped by image, ``(scene_id, im_id) -> targets``, in first-seen order:
    every target of a frame is estimated from one load of it (and in one network batch)."""
    frames: dict[tuple[int, int], list[Target]] = {}
    for t in targets:
        frames.setdefault((t.scene_id, t.im_id), []).append(t)
    return frames


def evaluate_run(run_dir, dataset: BopDataset, targets: Sequence[Target] | None = None,
                 method: str | None = None, seed: int = 0, progress: bool = True,
                 patch_errors: bool = False, icp: bool = False) -> list[dict]:
    """Per-target errors of a trained run (StablePose or a variant) on the test targets.

    Every target of a frame is estimated in one batch (one network pass), from the depth,
    the camera and the ground-truth visible mask as the detection (see the module
    docstring); no ICP unless ``icp``.

    Args:
        run_dir: a ``stablepose train`` run folder.
        dataset: the test split.
        targets: the targets (default :func:`test_targets`).
        method: the name written in the records (default: the run folder's name).
        seed: seed of the model points used for the errors.
        progress: a tqdm bar over frames.
        patch_errors: also measure the single patches' poses: each row gets ``patches``, its
            list of :data:`PATCH_FIELDS` rows (empty for symmetric objects). Needs a run
            trained with the patch losses.
        icp: refine every pose with the kit's coarse-to-fine ICP against the same model
            cloud the classical peers use (:data:`CLASSICAL_POINTS` points); not in the paper.

    Returns:
        One dict per target with the fields of :data:`ROW_FIELDS`; ``seconds`` is the
        estimator's time for that object (its share of the network pass included), ``pose``
        the (4, 4) estimate or None.
    """
    from tqdm import tqdm

    from stablepose.inference import StablePoseEstimator

    estimator = StablePoseEstimator(run_dir)
    if patch_errors and not (estimator.config.patch_losses
                             and estimator.config.method == "stablepose"):
        raise ValueError(f"patch_errors: the run {run_dir} has no patch head trained with "
                         f"the patch losses (patch_losses off, or the PointNet++ baseline)")
    targets = test_targets(dataset) if targets is None else list(targets)
    method = Path(run_dir).name if method is None else method
    evaluator = _Evaluator(dataset, seed)
    rows = []
    for (scene_id, im_id), group in tqdm(by_frame(targets).items(), desc=f"evaluate {method}",
                                         unit="frame", disable=not progress, leave=False):
        frame = dataset.frame(scene_id, im_id)
        requests = [dict(depth=frame.depth, camera=frame.camera,
                         mask=target_instance(frame, t).mask_visib,
                         object_info=evaluator.object(t.obj_id)["info"]) for t in group]
        if icp:
            for req, t in zip(requests, group, strict=True):
                req["model_points"], req["model_normals"] = evaluator.peer_cloud(t.obj_id)
        for t, est in zip(group, estimator.estimate_batch(requests, icp=icp), strict=True):
            rows.append(evaluator.row(method, t, frame, est.T_m2c if est.ok else None,
                                      est.status, est.route, est.seconds, est.refined_from))
            if patch_errors:
                rows[-1]["patches"] = evaluator.patch_rows(method, t, frame, est)
    return rows


def _classical_factory(evaluator: _Evaluator, method: str):
    if method == "ppf":
        from stablepose.baselines.ppf import PPFEstimator as Estimator
    else:
        from stablepose.baselines.fpfh import FPFHEstimator as Estimator

    def build(obj_id: int):
        points, normals = evaluator.peer_cloud(obj_id)
        return Estimator(points, normals,
                         diameter=evaluator.dataset.models_info[obj_id]["diameter"])

    return build


def evaluate_classical(dataset: BopDataset, method: str, targets: Sequence[Target] | None = None,
                       seed: int = 0, progress: bool = True) -> list[dict]:
    """Per-target errors of a classical peer, ``"ppf"`` (PPF + ICP) or ``"fpfh"`` (FPFH +
    RANSAC + ICP), on the same targets and detections as :func:`evaluate_run`.

    The crop's valid points and normals come from ``crop_object`` (depth and the ground-truth
    visible mask); each object's estimator is built once (``EstimatorCache``) from
    ``CLASSICAL_POINTS`` model points. ``seconds`` is the time of the crop (its points and
    normals, as the learned methods' time includes it) and the estimate, without the
    per-object training. Returns rows as :func:`evaluate_run` does (``route`` is the method).
    """
    if method not in CLASSICAL:
        raise ValueError(f"method: expected one of {sorted(CLASSICAL)}, found {method!r}")
    from tqdm import tqdm

    from stablepose.baselines import EstimatorCache
    from stablepose.data.samples import crop_object

    evaluator = _Evaluator(dataset, seed)
    cache = EstimatorCache(_classical_factory(evaluator, method))
    targets = test_targets(dataset) if targets is None else list(targets)
    rows = []
    with tqdm(total=len(targets), desc=f"evaluate {method}", unit="object",
              disable=not progress, leave=False) as bar:
        for (scene_id, im_id), group in by_frame(targets).items():
            frame = dataset.frame(scene_id, im_id)
            for t in group:
                mask = target_instance(frame, t).mask_visib
                estimator = cache[t.obj_id]     # trained here on first use, not timed
                start = time.perf_counter()
                points, normals, valid, _ = crop_object(frame.depth, frame.camera, mask)
                crop_seconds = time.perf_counter() - start
                result = estimator.estimate(points[valid], normals[valid])
                rows.append(evaluator.row(method, t, frame, result.T_m2c if result.ok else None,
                                          result.status, method,
                                          crop_seconds + result.seconds))
                bar.update()
    return rows


# ---------------------------------------------------------------------------------------
# Summaries
# ---------------------------------------------------------------------------------------

def summarize(rows: Sequence[dict]) -> dict:
    """SiSo recalls and timing of one method's records.

    Returns:
        dict: ``n_targets``, ``adi``, ``add``, ``vsd`` (recalls, via
        :func:`stablepose.metrics.compute_recalls`), ``adds`` (ADD(-S) < 0.1 d), ``ar_mssd``,
        ``seconds`` (mean per
        object), ``failed`` (fraction without a pose), ``routes`` (fraction per route) and
        ``refined_from`` (fraction per ICP hypothesis; empty without ICP).
    """
    if not rows:
        raise ValueError("rows: expected the records of at least one target, found none")
    records = [ErrorRecord(r["diameter"], r["visib_fract"], add=r["add"], adi=r["adi"],
                           mssd=r["mssd"], vsd=r["vsd"]) for r in rows]
    out = compute_recalls(records)
    out["adds"] = recall([r["add_s"] for r in rows],
                         SISO_ADD_THRESHOLD * np.array([r["diameter"] for r in rows]))
    routes = [r["route"] for r in rows]
    starts = [r["refined_from"] for r in rows if r.get("refined_from")]
    out.update(seconds=float(np.mean([r["seconds"] for r in rows])),
               failed=float(np.mean([r["status"] != "ok" for r in rows])),
               routes={k: routes.count(k) / len(routes) for k in sorted(set(routes))},
               refined_from={k: starts.count(k) / len(rows) for k in ICP_HYPOTHESES
                             if k in starts})
    return out


def _paired_runs(rows: Sequence, baseline: Sequence) -> tuple[list, list[dict], int]:
    """The targets two methods' records share, for paired comparisons.

    Args:
        rows, baseline: one run's records each, or lists of several runs' records (seeds).

    Returns:
        (keys, by_key, n_rows): the keys of the targets of ``rows`` (its first run) at least
        :data:`stablepose.metrics.MIN_VISIB_FRACT` visible; one ``{key: record}`` per run,
        the runs of ``rows`` first (``n_rows`` of them), then the baseline's.
    """
    def key(r):
        return r["scene_id"], r["im_id"], r["gt_index"]

    def runs(x):
        return [x] if x and isinstance(x[0], dict) else list(x)

    mine, theirs = runs(rows), runs(baseline)
    if not mine or len(mine) != len(theirs):
        raise ValueError(f"baseline: expected as many runs as rows ({len(mine)}), found "
                         f"{len(theirs)}")
    kept = [key(r) for r in mine[0] if r["visib_fract"] >= MIN_VISIB_FRACT]
    by_key = [{key(r): r for r in run} for run in mine + theirs]
    missing = [k for k in kept for run in by_key if k not in run]
    if not kept or missing:
        raise ValueError(f"baseline: expected a record for each of the {len(kept)} targets of "
                         f"rows in every run, {len(missing)} missing (e.g. {missing[:1]})")
    return kept, by_key, len(mine)


def recall_gains(rows: Sequence, baseline: Sequence) -> dict:
    """How much higher one method's ADI and VSD recalls are than a baseline's on the same
    targets, each with its paired standard error (:func:`stablepose.metrics.
    paired_recall_gain`).

    Args:
        rows, baseline: the two methods' records (:func:`evaluate_run`); or lists of the
            records of several runs of each (seeds), paired run by run, each target's
            difference averaged over the pairs. The targets are those of ``rows`` (its first
            run) at least :data:`stablepose.metrics.MIN_VISIB_FRACT` visible, as in
            :func:`summarize`; every run must have a record of each.

    Returns:
        dict: ``n_targets``, ``adi``, ``adi_se``, ``vsd``, ``vsd_se`` (gains, rows minus
        baseline, as fractions of the targets).
    """
    kept, by_key, n_rows = _paired_runs(rows, baseline)
    d = np.array([by_key[0][k]["diameter"] for k in kept], dtype=float)
    out = {"n_targets": len(kept)}
    for name, threshold in (("adi", SISO_ADD_THRESHOLD * d), ("vsd", SISO_VSD_THRESHOLD)):
        errors = np.array([[run[k][name] for k in kept] for run in by_key])
        out[name], out[f"{name}_se"] = paired_recall_gain(
            errors[:n_rows], errors[n_rows:], threshold)
    return out


def dof_error_gains(rows: Sequence, baseline: Sequence) -> dict:
    """How much lower one method's mean absolute error is than a baseline's in each of the
    six DoFs (:data:`DOF_FIELDS`), on the same targets, with paired standard errors: the
    numbers behind the paper's Fig. 4 claim that the full method has the lower errors.

    Args:
        rows, baseline: as in :func:`recall_gains`: one run each, or several runs of each
            (seeds), each target's |error| then averaged over a method's runs before the two
            are differenced (so the standard errors are over targets, not over training runs).

    Returns:
        dict: ``n_targets`` (those every run estimated a pose for; the others, ``n_missing``,
        have no per-DoF error and are left out), ``dofs`` (:data:`DOF_NAMES`), ``units``,
        ``gain`` and ``gain_se`` (six each: baseline's |error| minus rows', mm or degrees, so
        a positive gain is a lower error; the standard error of the per-target differences,
        ddof 1), ``mean`` and ``baseline_mean`` (the two methods' mean |errors| on those
        targets). As in :func:`stablepose.metrics.paired_recall_gain`, ``gain_se`` is NaN
        with one such target; ``gain``, ``gain_se``, ``mean`` and ``baseline_mean`` are NaN
        with none.
    """
    kept, by_key, n_rows = _paired_runs(rows, baseline)
    E = np.abs(np.array([[[run[k][f] for f in DOF_FIELDS] for k in kept] for run in by_key],
                        dtype=np.float64))                                # (runs, N, 6)
    posed = np.all(np.isfinite(E), axis=(0, 2))
    n = int(posed.sum())
    mine, theirs = E[:n_rows, posed].mean(axis=0), E[n_rows:, posed].mean(axis=0)  # (n, 6)
    diff = theirs - mine

    def over_targets(values):
        return values.mean(axis=0).tolist() if n else [math.nan] * 6

    se = (diff.std(axis=0, ddof=1) / math.sqrt(n)).tolist() if n > 1 else [math.nan] * 6
    return {"n_targets": n, "n_missing": len(kept) - n,
            "dofs": list(DOF_NAMES), "units": ["mm"] * 3 + ["deg"] * 3,
            "gain": over_targets(diff), "gain_se": se,
            "mean": over_targets(mine), "baseline_mean": over_targets(theirs)}


def recall_curves(rows: Sequence[dict]) -> list[dict]:
    """Recall against the threshold: ADI < f x diameter over :data:`ADI_FRACTIONS`, and
    e_VSD < th over :data:`VSD_THRESHOLDS`. Rows ``method, metric, threshold, recall``."""
    method = rows[0]["method"]
    adi = np.array([r["adi"] for r in rows], dtype=float)
    d = np.array([r["diameter"] for r in rows], dtype=float)
    e_vsd = np.array([r["vsd"] for r in rows], dtype=float)
    out = [dict(method=method, metric="adi", threshold=float(f), recall=recall(adi, f * d))
           for f in ADI_FRACTIONS]
    out += [dict(method=method, metric="vsd", threshold=float(th), recall=recall(e_vsd, th))
            for th in VSD_THRESHOLDS]
    return out


def abs_dof_errors(rows: Sequence[dict]) -> np.ndarray:
    """(N, 6) absolute per-DoF errors (:data:`DOF_FIELDS`: mm, mm, mm, degrees x 3) of the
    rows with a pose (targets or :data:`PATCH_FIELDS` patch rows), in their order; the arrays
    :func:`stablepose.plots.per_dof_parallel_figure` draws."""
    E = np.abs(np.array([[r[f] for f in DOF_FIELDS] for r in rows], dtype=float)).reshape(-1, 6)
    return E[np.all(np.isfinite(E), axis=1)]


def per_dof_table(rows: Sequence[dict]) -> dict:
    """Mean and median absolute per-DoF error (mm, degrees) over the rows with a pose (targets
    or :data:`PATCH_FIELDS` patch rows)."""
    E = abs_dof_errors(rows)
    if len(E) == 0:
        return {"n": 0, "mean": [math.nan] * 6, "median": [math.nan] * 6}
    return {"n": len(E), "mean": E.mean(axis=0).tolist(), "median": np.median(E, 0).tolist()}


# ---------------------------------------------------------------------------------------
# CSV helpers
# ---------------------------------------------------------------------------------------

def _csv_bytes(rows: Sequence[dict], fields: Sequence[str]) -> bytes:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(fields), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: row.get(k) for k in fields})
    return buf.getvalue().encode()


def _icp_settings() -> dict:
    """What rows refined by the shared ICP depend on besides their run: its settings and the
    peers' model cloud. Cached ICP and classical rows made with other values are evaluated
    again (a change inside the estimators' code is not detected: delete ``targets/`` then)."""
    from stablepose import refine

    return dict(icp_stages=list(refine.ICP_STAGES), max_scene_points=refine.MAX_SCENE_POINTS,
                coarse_model_points=refine.COARSE_MODEL_POINTS, cull_every=refine.CULL_EVERY,
                converged=refine.CONVERGED, screen_after=refine.SCREEN_AFTER,
                screen_margin=refine.SCREEN_MARGIN, classical_points=CLASSICAL_POINTS)


def _icp_row_settings() -> dict:
    """What the ``stablepose_icp`` rows depend on besides their run: the ICP settings and the
    poses ICP starts from."""
    return dict(_icp_settings(), icp_hypotheses=list(ICP_HYPOTHESES))


def _settings_path(csv_path: Path) -> Path:
    return csv_path.with_suffix(".settings.json")


def _call_path(csv_path: Path) -> Path:
    return csv_path.with_suffix(".call.json")


def write_target_rows(path: Path, rows: Sequence[dict],
                       fields: Sequence[str] = ROW_FIELDS, settings: dict | None = None,
                       call: str | None = None) -> None:
    """Write rows as CSV; with ``settings``, then a ``NAME.settings.json`` beside it, and with
    ``call`` (the id of the measuring call) a ``NAME.call.json`` (both after the CSV, and an
    old call file is removed first, so that an interrupted write leaves nothing that vouches
    for an old CSV)."""
    def cell(k, v):
        if k == "pose":
            return "" if v is None else " ".join(repr(float(x)) for x in np.ravel(v))
        return repr(float(v)) if isinstance(v, float) else v

    _call_path(path).unlink(missing_ok=True)
    atomic_write_bytes(path, _csv_bytes([{k: cell(k, r[k]) for k in fields} for r in rows],
                                        fields))
    if settings is not None:
        atomic_write_bytes(_settings_path(path), json.dumps(settings, sort_keys=True).encode())
    if call is not None:
        atomic_write_bytes(_call_path(path), json.dumps({"call": call}).encode())


def _measuring_call(csv_path: Path) -> str | None:
    """The id of the call that measured a cached CSV (``NAME.call.json``), or None when
    unknown (a cache from before the kit recorded it, or an unreadable file)."""
    try:
        call = json.loads(_call_path(csv_path).read_text()).get("call")
    except (OSError, ValueError, AttributeError):
        return None
    return call if isinstance(call, str) else None


def read_target_rows(path: Path, fields: Sequence[str] = ROW_FIELDS) -> list[dict]:
    """The rows of a CSV written by :func:`write_target_rows` (``targets/NAME.csv`` of
    :func:`reproduce`, or :data:`PATCH_FIELDS` rows), with their numbers as numbers and the
    pose as a (4, 4) array (None where the estimate had none)."""
    path = Path(path)
    ints = {"scene_id", "im_id", "gt_index", "obj_id", "patch"}
    text = {"method", "status", "route", "refined_from", "kind"}
    rows = []
    with open(path, newline="") as f:
        for raw in csv.DictReader(f):
            row = {}
            for k in fields:
                v = raw[k]
                if k == "pose":
                    row[k] = (np.array([float(x) for x in v.split()]).reshape(4, 4) if v
                              else None)
                elif k in ints:
                    row[k] = int(v)
                elif k in text:
                    row[k] = v
                else:
                    row[k] = float(v)
            rows.append(row)
    return rows


def _fmt(x, digits: int = 3) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _fmt_signed(x, digits: int = 1) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:+.{digits}f}"


# ---------------------------------------------------------------------------------------
# reproduce
# ---------------------------------------------------------------------------------------

def _run_complete(run: Path, epochs: int) -> bool:
    from stablepose.train import read_checkpoint

    last = run / "last.pt"
    if not last.is_file():
        return False
    return int(read_checkpoint(last, ("epoch",))["epoch"]) >= epochs


def _check_made_from(out: Path, made_from: dict) -> None:
    """Record in ``out/reproduce.json`` what the folder's runs and rows are made from, or
    raise a ValueError when an earlier call there recorded other inputs (its trained runs
    and cached rows would be reused for a report about these). A folder from before the
    record is adopted as it is."""
    record = out / "reproduce.json"
    if record.is_file():
        found = json.loads(record.read_text())
        if found != made_from:
            diff = {k: (found.get(k), v) for k, v in made_from.items() if found.get(k) != v}
            raise ValueError(f"{out}: holds a reproduction made from other inputs (recorded, "
                             f"given: {diff}); choose another --out or delete that folder")
        return
    atomic_write_bytes(record, (json.dumps(made_from, indent=2, sort_keys=True) + "\n").encode())


def train_variant(run: Path, data: Path, config, progress: bool) -> bool:
    """Train (or finish training) one run of ``config`` in ``run``; True if anything was
    trained. A run that has trained all of ``config.epochs`` is left as it is, an unfinished
    one is resumed from its ``last.pt``."""
    from stablepose.train import train

    if _run_complete(run, config.epochs):
        return False
    train(data, run, config, resume=(run / "last.pt").is_file(), progress=progress)
    return True


def _cached_rows(csv_path: Path, newer_than: Path | None,
                 fields: Sequence[str] = ROW_FIELDS, settings: dict | None = None
                 ) -> list[dict] | None:
    """Rows cached by :func:`write_target_rows`, or None when missing, older than
    ``newer_than``, written with other columns (by an earlier version) or (with
    ``settings``) with other settings."""
    if not csv_path.is_file():
        return None
    with open(csv_path, newline="") as f:
        if next(csv.reader(f), None) != list(fields):
            return None
    if newer_than is not None and newer_than.stat().st_mtime > csv_path.stat().st_mtime:
        return None
    if settings is not None:
        saved = _settings_path(csv_path)
        if not saved.is_file() or json.loads(saved.read_text()) != json.loads(
                json.dumps(settings)):
            return None
    return read_target_rows(csv_path, fields)


def reproduce(profile: str = "tiny", out_dir="reproduce", data=None, seed: int = 0,
              progress: bool = True, variants: Sequence[str] | None = None,
              classical: Sequence[str] | None = None, epochs: int | None = None,
              max_classical_targets: int | None = None, command: str | None = None,
              max_samples: int | None = None, category: bool = False) -> dict:
    """Run the paper's experiments end to end and write the report (see the module docstring).

    Args:
        profile: ``"tiny"`` (minutes on a laptop: tiny dataset, tiny network), ``"cpu"``
            (the small preset, hours on a CPU) or ``"paper"`` (the full preset and recipe).
        out_dir: output folder (created; an earlier run there is resumed).
        data: an existing BOP dataset root: the kit's (``train_synt``, ``test``) or a real
            T-LESS or LM-O tree, read as :func:`stablepose.data.trees.resolve_layout` says;
            None generates the profile's preset (:data:`PROFILE_PRESETS`) under
            ``out_dir/data``.
        seed: seed of the dataset, the training and the evaluation's model points.
        progress: tqdm bars and the trainer's per-epoch lines.
        variants: names from :data:`VARIANTS` to train (default: all); those needed by the
            tables are simply missing from them when left out.
        classical: names from :data:`CLASSICAL` to run (default: all).
        epochs: override the profile's epochs for every variant (tests).
        max_samples: train every variant on at most this many samples (a seeded subset).
        max_classical_targets: cap on the classical peers' targets (default:
            :data:`CLASSICAL_MAX_TARGETS` of the profile).
        command: the command line recorded in the report (default: the equivalent
            ``stablepose reproduce`` command, with any extra arguments of this call).
        category: also run the category-level experiment (the paper's Table 4,
            :func:`stablepose.category.run_category`) in ``out_dir/category`` on the
            profile's procedural categories (whatever ``data`` is), with this call's seed and
            epochs; its table becomes a section of the report.

    Returns:
        dict: ``report`` (path), ``main`` and ``ablation`` (table rows as written to the
        CSVs), ``summaries`` (per method, :func:`summarize`), ``trained`` (variants trained
        in this call), ``seconds`` (wall time of this call), ``out_dir``, ``category``
        (the category table's rows, or None).
    """
    if profile not in PROFILE_PRESETS:
        raise ValueError(f"profile: expected one of {sorted(PROFILE_PRESETS)}, found "
                         f"{profile!r}")
    known = {v.name: v for v in VARIANTS}
    names = list(known) if variants is None else list(variants)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"variants: unknown {unknown}; expected names from {list(known)}")
    peers = list(CLASSICAL) if classical is None else list(classical)
    if any(p not in CLASSICAL for p in peers):
        raise ValueError(f"classical: expected names from {list(CLASSICAL)}, found {peers}")
    for name, cap in (("max_samples", max_samples), ("max_classical_targets",
                                                     max_classical_targets)):
        if cap is not None:
            integer(cap, name, 1)
    # Every variant's training configuration, built (and so checked) before anything is
    # written: a bad seed or epoch count fails here.
    configs = {name: variant_config(known[name], profile, seed=seed, epochs=epochs,
                                    max_samples=max_samples) for name in names}
    import torch

    # One torch thread, for the process (as stablepose.train sets it): the learned methods'
    # times then compare with the classical peers' serial Open3D calls on equal terms.
    torch.set_num_threads(1)
    start = time.perf_counter()
    out = Path(out_dir)
    if data is None:
        from stablepose.data.generate import generate

        data = out / "data"
        generate(data, PROFILE_PRESETS[profile], seed=seed, progress=progress)
    data = Path(data)
    tree = resolve_layout(data)
    dataset = tree.test_dataset()
    tree.train_dataset()    # a missing training split fails here, before anything is written
    configs = {name: replace(c, split=tree.train_split) for name, c in configs.items()}
    # The values in force, not the arguments: a rerun that spells out a default agrees.
    # (The classical peers' cap is not among them: their rows are redone when it changes.)
    used = variant_config(VARIANTS[0], profile, seed=seed, epochs=epochs,
                          max_samples=max_samples)
    # The training configurations too: a folder trained under other loss options or another
    # reading of a variant is not reused for this one.
    recipes = hashlib.sha256(json.dumps({n: asdict(c) for n, c in sorted(configs.items())},
                                        sort_keys=True).encode()).hexdigest()
    _check_made_from(out, dict(profile=profile, seed=int(used.seed), epochs=int(used.epochs),
                               max_samples=None if used.max_samples is None
                               else int(used.max_samples),
                               dataset_sha256=tree.digest(), configs_sha256=recipes))
    (out / "targets").mkdir(exist_ok=True)
    targets = test_targets(dataset)

    rows: dict[str, list[dict]] = {}
    patch_rows: dict[str, list[dict]] = {}     # PATCH_CURVES variants trained with patch losses
    # Identifies this call in NAME.call.json: which rows' times were measured together.
    call = datetime.now(timezone.utc).isoformat(timespec="microseconds")
    trained, measured, timings = [], {}, {}
    for name in names:
        run, config = out / "runs" / name, configs[name]
        twin = next((n for n in rows if configs.get(n) == config), None)
        if twin is not None:  # the same training as an earlier variant: its rows, renamed
            rows[name] = [{**r, "method": name} for r in rows[twin]]
            measured[name] = measured[twin]
            continue
        tic = time.perf_counter()
        if train_variant(run, data, config, progress):
            trained.append(name)
        timings[f"train {name}"] = time.perf_counter() - tic
        tic = time.perf_counter()
        cache = out / "targets" / f"{name}.csv"
        patch_cache = out / "targets" / f"{name}.patches.csv"
        patches = (name in PATCH_CURVES and config.patch_losses
                   and config.method == "stablepose")
        rows[name] = _cached_rows(cache, run / "last.pt")
        if patches:
            patch_rows[name] = _cached_rows(patch_cache, run / "last.pt", PATCH_FIELDS)
        if rows[name] is None or (patches and patch_rows[name] is None):
            rows[name] = evaluate_run(run, dataset, targets, name, seed, progress,
                                      patch_errors=patches)
            if patches:
                patch_rows[name] = [p for r in rows[name] for p in r["patches"]]
                write_target_rows(patch_cache, patch_rows[name], PATCH_FIELDS)
            write_target_rows(cache, rows[name], call=call)
        measured[name] = _measuring_call(cache)
        timings[f"evaluate {name}"] = time.perf_counter() - tic
    icp_settings = _icp_settings()
    if "stablepose" in names:
        tic = time.perf_counter()
        run, cache = out / "runs" / "stablepose", out / "targets" / f"{ICP_ROW}.csv"
        settings = _icp_row_settings()
        rows[ICP_ROW] = _cached_rows(cache, run / "last.pt", settings=settings)
        if rows[ICP_ROW] is None:
            rows[ICP_ROW] = evaluate_run(run, dataset, targets, ICP_ROW, seed, progress,
                                         icp=True)
            write_target_rows(cache, rows[ICP_ROW], settings=settings, call=call)
        measured[ICP_ROW] = _measuring_call(cache)
        timings[f"evaluate {ICP_ROW}"] = time.perf_counter() - tic
    cap = CLASSICAL_MAX_TARGETS[profile] if max_classical_targets is None \
        else max_classical_targets
    siso = siso_keys(targets)
    # All targets when the cap allows (ViVo and SiSo rows), else a subset of the SiSo ones.
    classical_targets = targets if len(targets) <= cap else _subset(
        [t for t in targets if (t.scene_id, t.im_id, t.gt_index) in siso], cap, seed)
    for name in peers:
        tic = time.perf_counter()
        cache = out / "targets" / f"{name}.csv"
        rows[name] = _cached_rows(cache, None, settings=icp_settings)
        if rows[name] is None or len(rows[name]) != len(classical_targets):
            rows[name] = evaluate_classical(dataset, name, classical_targets, seed, progress)
            write_target_rows(cache, rows[name], settings=icp_settings, call=call)
        measured[name] = _measuring_call(cache)
        timings[f"evaluate {name}"] = time.perf_counter() - tic

    category_rows = None
    if category:
        from stablepose.category import run_category

        tic = time.perf_counter()
        category_rows = run_category(profile, out / "category", seed=seed, epochs=epochs,
                                     progress=progress)
        timings["category-level experiment"] = time.perf_counter() - tic
    summaries = {name: summarize(_rows_of(r, siso)) for name, r in rows.items()}
    vivo = {name: summarize(r) for name, r in rows.items() if len(r) == len(targets)}
    # StablePose's best row on the classical peers' targets only, to compare like with like.
    peer_keys = {(t.scene_id, t.im_id, t.gt_index) for t in classical_targets}
    mine = ICP_ROW if ICP_ROW in rows else "stablepose"
    on_peer_targets = {mine: summarize(_rows_of(rows[mine], peer_keys & siso))} \
        if peers and peer_keys & siso and mine in rows else {}
    paper = paper_table(tree.root)
    full = _rows_of(rows["stablepose"], siso) if "stablepose" in rows else []
    gains = {name: recall_gains(full, r) for name, r in rows.items()
             if full and name != "stablepose" and len(_rows_of(r, siso)) == len(siso)}
    tables = _tables(names, peers, summaries, vivo, paper, gains)
    dof_gains = {name: dof_error_gains(full, rows[name])
                 for name in PER_DOF_VARIANTS if name != "stablepose" and name in gains}
    patch_table = per_dof_patch_table([p for n in patch_rows for p in patch_rows[n]])
    figures = _figures(out, rows, patch_rows, patch_table, dataset, known, dof_gains)
    atomic_write_bytes(out / "main_table.csv", _csv_bytes(tables["main"], TABLE_FIELDS))
    atomic_write_bytes(out / "ablation_table.csv", _csv_bytes(tables["ablation"], TABLE_FIELDS))
    atomic_write_bytes(out / "options_table.csv", _csv_bytes(tables["options"], TABLE_FIELDS))
    if command is None:
        command = (f"stablepose reproduce --profile {profile} --out {out}"
                   + ("" if data == out / "data" else f" --data {data}") + f" --seed {seed}")
        if category:
            command += " --category"
        extra = {k: v for k, v in dict(variants=variants, classical=classical, epochs=epochs,
                                        max_classical_targets=max_classical_targets,
                                        max_samples=max_samples).items()
                 if v is not None}
        if extra:
            command = f"experiments.reproduce(...) with {extra}, like: {command}"
    seconds = time.perf_counter() - start
    report = _report(profile, tree, seed, command, tables, summaries, figures,
                     used, len(targets), len(siso), len(classical_targets), names, seconds,
                     trained, timings, patch_table, on_peer_targets, measured, call,
                     dof_gains, category_rows)
    atomic_write_bytes(out / "report.md", report.encode())
    return dict(report=str(out / "report.md"), out_dir=str(out), main=tables["main"],
                ablation=tables["ablation"], options=tables["options"], summaries=summaries,
                vivo=vivo, trained=trained, seconds=seconds, category=category_rows)


TABLE_FIELDS = ("method", "label", "n_targets", "adi", "vsd", "adds", "n_targets_vivo",
                "adi_vivo", "vsd_vivo", "seconds", "ar_mssd", "gain_adi", "gain_adi_se",
                "gain_vsd", "gain_vsd_se", "paper_adi", "paper_vsd", "paper_adds",
                "paper_adi_vivo", "paper_vsd_vivo", "paper_seconds")
"""Columns of main_table.csv, ablation_table.csv and options_table.csv (recalls to 3
decimals, as in the report): SiSo ``n_targets``, ADI, VSD and ADD(-S) recalls; the same ADI
and VSD over the ViVo targets (blank for a peer run on a subset); seconds per object;
``ar_mssd``, BOP 2019's average MSSD recall (thresholds 0.05-0.5 x diameter, symmetries
resolved, SiSo targets): stricter than ADI, which forgives a wrong pose whose surface lies
near the right one (common on compact parts); ``gain_adi``, ``gain_vsd``: how much higher
StablePose's SiSo recall is than the row's on the same targets, with ``*_se`` its paired
standard error (:func:`recall_gains`; blank for StablePose itself and for a peer run on a
subset of the targets); the paper's numbers for the dataset
(:func:`paper_table`: T-LESS, its Tables 1 and 3, or LM-O, its Table 2, whose ADI/ADD is the
``paper_adds`` column)."""

LMO_PAPER = {"stablepose": dict(paper_adds=0.63, paper_vsd=0.71), "ppf": dict(paper_vsd=0.55)}
"""The paper's Table 2 (LineMOD-Occluded, SiSo) for the rows the kit runs: ADI/ADD (ADD(-S))
and VSD recalls."""


def paper_table(root) -> str:
    """Which of the paper's tables a dataset's numbers compare with: ``"lmo"`` (Table 2) for a
    root named as BOP names LineMOD-Occluded (``lmo``), else ``"tless"`` (Tables 1 and 3; the
    kit's synthetic data is T-LESS-like)."""
    return "lmo" if Path(root).name.lower() == "lmo" else "tless"


def _tables(names: Sequence[str], peers: Sequence[str], summaries: dict, vivo: dict,
            paper: str = "tless", gains: dict | None = None) -> dict:
    known = {v.name: v for v in VARIANTS}
    gains = gains or {}

    def row(name, label, paper_adi=None, paper_vsd=None, paper_seconds=None, paper_vivo=None):
        s, v, g = summaries[name], vivo.get(name, {}), gains.get(name, {})
        paper_adds = None
        if paper == "lmo":  # Table 2 reports ADI/ADD and VSD only, for some of the rows
            lmo = LMO_PAPER.get(name, {})
            paper_adi = paper_seconds = paper_vivo = None
            paper_vsd, paper_adds = lmo.get("paper_vsd"), lmo.get("paper_adds")
        return dict(method=name, label=label, n_targets=s["n_targets"], adi=_fmt(s["adi"]),
                    vsd=_fmt(s["vsd"]), adds=_fmt(s["adds"]),
                    n_targets_vivo=v.get("n_targets", ""), adi_vivo=_fmt(v.get("adi")),
                    vsd_vivo=_fmt(v.get("vsd")), seconds=_fmt(s["seconds"]),
                    ar_mssd=_fmt(s["ar_mssd"]), gain_adi=_fmt(g.get("adi")),
                    gain_adi_se=_fmt(g.get("adi_se")), gain_vsd=_fmt(g.get("vsd")),
                    gain_vsd_se=_fmt(g.get("vsd_se")), paper_adi=_fmt(paper_adi, 2),
                    paper_vsd=_fmt(paper_vsd, 2), paper_adds=_fmt(paper_adds, 2),
                    paper_adi_vivo=_fmt(paper_vivo and paper_vivo[0], 2),
                    paper_vsd_vivo=_fmt(paper_vivo and paper_vivo[1], 2),
                    paper_seconds=_fmt(paper_seconds, 1))

    def variant_row(n):
        v = known[n]
        return row(n, v.label, v.paper_adi, v.paper_vsd, PAPER_SECONDS.get(n), v.paper_vivo)

    main = [variant_row(n) for n in names if "main" in known[n].tables]
    if ICP_ROW in summaries:
        after = 1 + [r["method"] for r in main].index("stablepose")
        main.insert(after, row(ICP_ROW, ICP_LABEL))
    main += [row(p, CLASSICAL[p]["label"], CLASSICAL[p]["paper_adi"], CLASSICAL[p]["paper_vsd"],
                 CLASSICAL[p]["paper_seconds"]) for p in peers]
    ablation = [variant_row(n) for n in names
                if "ablation" in known[n].tables and n != "stablepose"]
    options = [variant_row(n) for n in names if "options" in known[n].tables]
    if "stablepose" in names:  # the full method closes the table, as in the paper
        ablation.append(variant_row("stablepose"))
    return {"main": main, "ablation": ablation, "options": options}


def per_dof_patch_table(patch_rows: Sequence[dict]) -> list[dict]:
    """Rows of ``per_dof_patches.csv``: per method, patch kind and DoF, the mean and median
    absolute error (mm, degrees, patch frame), the count and whether the kind's patch loss
    constrains that DoF (:data:`PATCH_CONSTRAINED`); kinds without patches are left out."""
    out = []
    for method in dict.fromkeys(r["method"] for r in patch_rows):
        for kind, constrained in PATCH_CONSTRAINED.items():
            table = per_dof_table([r for r in patch_rows
                                   if r["method"] == method and r["kind"] == kind])
            if table["n"]:
                out += [dict(method=method, kind=kind, dof=dof, unit="mm" if k < 3 else "deg",
                             constrained=dof in constrained, n=table["n"],
                             mean_abs=table["mean"][k], median_abs=table["median"][k])
                        for k, dof in enumerate(DOF_NAMES)]
    return out


PER_DOF_VARIANTS = ("patch_only", "no_patch_pose", "stablepose")
"""The variants of the per-DoF figure and ``per_dof.csv`` (the paper's Fig. 4 curves)."""
PER_DOF_FIELDS = ("method", "dof", "unit", "n", "mean_abs", "median_abs", "n_paired",
                  "n_unposed", "paired_mean_abs", "stablepose_paired_mean_abs",
                  "stablepose_lower_by", "stablepose_lower_by_se")
"""Columns of ``per_dof.csv``: per variant and DoF, the mean and median |error| (mm or
degrees) over all its targets with a pose (``n``, the figure's curves); for a variant other
than StablePose, the comparison on the ``n_paired`` SiSo targets both posed (``n_unposed``
SiSo targets left out, without a pose in one of the two): the variant's and StablePose's mean
|error| there, and how much lower StablePose's is, ± its paired standard error
(:func:`dof_error_gains`)."""
PATCH_TABLE_FIELDS = ("method", "kind", "dof", "unit", "constrained", "n", "mean_abs",
                      "median_abs")
"""Columns of ``per_dof_patches.csv`` (:func:`per_dof_patch_table`)."""


def _figures(out: Path, rows: dict, patch_rows: dict, patch_table: list[dict],
             dataset: BopDataset, known: dict, dof_gains: dict) -> dict:
    """Write the figures and their CSVs; returns {figure name: file name} of those written.
    ``dof_gains``: variant -> :func:`dof_error_gains` of StablePose over it."""
    import matplotlib.pyplot as plt  # headless machines fall back to Agg by themselves

    from stablepose import plots

    written = {}
    labels = {**{n: v.label for n, v in known.items()}, ICP_ROW: ICP_LABEL,
              **{n: c["label"] for n, c in CLASSICAL.items()}}

    curves = [c for r in rows.values() for c in recall_curves(r)]
    atomic_write_bytes(out / "recall_curves.csv",
                       _csv_bytes(curves, ("method", "metric", "threshold", "recall")))
    fig = plots.recall_curves_figure(curves, labels)
    fig.savefig(out / "fig_recall_curves.png", dpi=110)
    plt.close(fig)
    written["recall curves"] = "fig_recall_curves.png"

    fig5 = [n for n in PER_DOF_VARIANTS if n in rows]
    dof_rows = []
    for n in fig5:
        table = per_dof_table(rows[n])
        gain = dof_gains.get(n, {})
        for k, dof in enumerate(DOF_NAMES):
            dof_rows.append(dict(method=n, dof=dof, unit="mm" if k < 3 else "deg", n=table["n"],
                                 mean_abs=table["mean"][k], median_abs=table["median"][k],
                                 **({} if not gain else dict(
                                     n_paired=gain["n_targets"], n_unposed=gain["n_missing"],
                                     paired_mean_abs=gain["baseline_mean"][k],
                                     stablepose_paired_mean_abs=gain["mean"][k],
                                     stablepose_lower_by=gain["gain"][k],
                                     stablepose_lower_by_se=gain["gain_se"][k]))))
    atomic_write_bytes(out / "per_dof.csv", _csv_bytes(dof_rows, PER_DOF_FIELDS))
    atomic_write_bytes(out / "per_dof_patches.csv", _csv_bytes(patch_table, PATCH_TABLE_FIELDS))
    if fig5:
        errors = {labels[n]: abs_dof_errors(rows[n]) for n in fig5}
        light = {f"patch pose, {kind} (patch frame)"
                 + ("" if len(patch_rows) == 1 else f", {labels[n]}"): E
                 for n in patch_rows for kind in PATCH_CONSTRAINED
                 if len(E := abs_dof_errors([p for p in patch_rows[n] if p["kind"] == kind]))}
        fig = plots.per_dof_parallel_figure(errors, DOF_NAMES, light=light)
        fig.savefig(out / "fig_per_dof.png", dpi=110)
        plt.close(fig)
        written["per-DoF errors (Fig. 4)"] = "fig_per_dof.png"

    shown = [n for n in ("stablepose", "pointnet2", "ppf", "fpfh") if n in rows]
    if shown:
        fig = _overlay_figure(rows, shown, labels, dataset)
        fig.savefig(out / "fig_overlays.png", dpi=110)
        plt.close(fig)
        written["pose overlays"] = "fig_overlays.png"
    return written


def _overlay_figure(rows: dict, shown: Sequence[str], labels: dict, dataset: BopDataset):
    """Estimated vs ground-truth silhouettes on the depth of the first targets all methods
    estimated (the most visible ones)."""
    from stablepose import plots
    from stablepose.data.render import Renderer

    keyed = {n: {(r["scene_id"], r["im_id"], r["gt_index"]): r for r in rows[n]} for n in shown}
    common = set.intersection(*(set(k) for k in keyed.values()))
    first = keyed[shown[0]]
    picks = sorted(common, key=lambda k: (-first[k]["visib_fract"], k))[:N_OVERLAYS]
    panels = []
    for key in picks:
        frame = dataset.frame(key[0], key[1])
        inst = frame.instances[key[2]]
        renderer = Renderer([dataset.model(inst.obj_id)])

        def silhouette(T, renderer=renderer, frame=frame):
            return None if T is None else renderer.render(frame.camera, [T]).depth > 0

        panels.append(dict(depth=frame.depth, gt=silhouette(inst.T_m2c), box_mask=inst.mask_visib,
                           estimates=[(labels[n].split(" (")[0],
                                       silhouette(keyed[n][key]["pose"]),
                                       keyed[n][key]["adi"] < SISO_ADD_THRESHOLD
                                       * keyed[n][key]["diameter"]) for n in shown],
                           title=f"scene {key[0]} image {key[1]} obj {inst.obj_id}"))
    return plots.pose_overlays_figure(panels)


def _md_table(rows: Sequence[dict], main: bool) -> str:
    """The report's table: SiSo columns (and ADD(-S)), then for the main table the ViVo ones,
    seconds and AR_MSSD; the paper's numbers last."""
    head = "| method | SiSo targets | ADI | VSD | ADD(-S) |"
    rule = "|---|---:|---:|---:|---:|"
    if main:
        head += " ViVo targets | ADI ViVo | VSD ViVo | s / object | AR_MSSD |"
        rule += "---:|---:|---:|---:|---:|"
    else:
        head += " StablePose's gain in ADI | gain in VSD |"
        rule += "---:|---:|"
    head += " paper ADI | paper VSD | paper ADD(-S) |" + (
        " paper ADI ViVo | paper VSD ViVo | paper s |" if main else "")
    rule += "---:|---:|---:|" + ("---:|---:|---:|" if main else "")
    lines = [head, rule]
    for r in rows:
        cells = [f"{r['label']} (`{r['method']}`)", str(r["n_targets"]), r["adi"], r["vsd"],
                 r["adds"]]
        if main:
            cells += [str(r["n_targets_vivo"]) or "-", r["adi_vivo"] or "-",
                      r["vsd_vivo"] or "-", r["seconds"], r["ar_mssd"]]
        else:
            cells += [_gain_cell(r, "adi"), _gain_cell(r, "vsd")]
        cells += [r["paper_adi"] or "-", r["paper_vsd"] or "-", r["paper_adds"] or "-"]
        if main:
            cells += [r["paper_adi_vivo"] or "-", r["paper_vsd_vivo"] or "-",
                      r["paper_seconds"] or "-"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _gain_cell(row: dict, metric: str) -> str:
    """A table row's gain as ``+0.028 ± 0.012`` (``-`` where there is none)."""
    gain, se = row[f"gain_{metric}"], row[f"gain_{metric}_se"]
    return "-" if not gain else f"{float(gain):+.3f} ± {se or '-'}"


def format_table(rows: Sequence[dict], seconds: bool = True) -> str:
    """A plain-text table of :func:`reproduce`'s ``main`` or ``ablation`` rows (for the CLI):
    SiSo recalls."""
    width = max([len("method"), *(len(r["label"]) for r in rows)])
    head = f"{'method':{width}s} {'n':>4s} {'ADI':>6s} {'VSD':>6s} {'ADD(-S)':>7s}" + (
        f" {'s/obj':>6s} {'AR_MSSD':>7s}" if seconds else "")
    head += f" | {'paper ADI':>9s} {'paper VSD':>9s}"
    lines = [head, "-" * len(head)]
    for r in rows:
        line = (f"{r['label']:{width}s} {r['n_targets']:>4d} {r['adi']:>6s} {r['vsd']:>6s} "
                f"{r['adds']:>7s}")
        if seconds:
            line += f" {r['seconds']:>6s} {r['ar_mssd']:>7s}"
        line += f" | {r['paper_adi'] or '-':>9s} {r['paper_vsd'] or '-':>9s}"
        lines.append(line)
    return "\n".join(lines)


def _dof_gains_markdown(dof_gains: dict) -> list[str]:
    """Report lines: for each variant of the per-DoF figure, each DoF's mean |error| and
    StablePose's on the same targets, with StablePose's paired gain
    (:func:`dof_error_gains`); none without variants."""
    if not dof_gains:
        return []
    labels = {v.name: v.label for v in VARIANTS}
    first = next(iter(dof_gains.values()))
    lines = ["## Per-DoF errors (Fig. 4 of the paper)", "",
             "The paper's Fig. 4 claims that the group + patch losses give lower errors than "
             "either alone. Each cell is the row's mean |error| -> StablePose's, on the SiSo "
             "targets both posed (model frame, symmetries resolved; the unposed ones, without "
             "a pose from one of the two, are left out), and how much lower StablePose's is, "
             "± the paired standard error of the per-target differences.", "",
             "| method | targets (unposed) | " + " | ".join(
                 f"{d} ({u})" for d, u in zip(first["dofs"], first["units"], strict=True))
             + " |", "|---|---:|" + "---:|" * len(first["dofs"])]
    for name, g in dof_gains.items():
        cells = [f"{_fmt(theirs, 1) or '-'} -> {_fmt(mine, 1) or '-'} "
                 f"({_fmt_signed(x) or '-'} ± {_fmt(se, 1) or '-'})"
                 for theirs, mine, x, se in zip(g["baseline_mean"], g["mean"], g["gain"],
                                                g["gain_se"], strict=True)]
        lines.append(f"| {labels.get(name, name)} (`{name}`) | {g['n_targets']} "
                     f"({g['n_missing']}) | " + " | ".join(cells) + " |")
    return lines + [""]


def _report(profile, tree, seed, command, tables, summaries, figures, config, n_targets,
            n_siso, n_classical, names, seconds, trained, timings, patch_table,
            on_peer_targets, measured, call, dof_gains, category_rows=None) -> str:
    import torch

    paper = paper_table(tree.root)

    from stablepose import __version__

    meta_path = tree.root / "dataset.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    preset = meta.get("config", {}).get("preset", {}).get("name", "unknown (given with --data)")
    counts = meta.get("counts", {})
    lines = [
        f"# StablePose reproduction: profile `{profile}`",
        "",
        f"Command: `{command}`  ",
        f"Seed: {seed}; kit {__version__}; Python {platform.python_version()}, torch "
        f"{torch.__version__}, {platform.machine()}; torch threads {torch.get_num_threads()}.  ",
        f"Wall time of this call: {seconds:.1f} s (variants trained in it: "
        f"{', '.join(trained) or 'none, all runs were complete'}).",
        "",
        "## Data and protocol",
        "",
        f"Dataset: `{tree.root}` (preset `{preset}`)."
        + "".join(f" {split}: {c.get('scenes')} scenes, {c.get('frames')} frames, "
                  f"{c.get('instances')} instances." for split, c in counts.items())
        + f" Trained on `{tree.train_split}` with the models of `{tree.train_models}`, "
        f"evaluated on `{tree.test_split}` with those of `{tree.eval_models}`.",
        f"Training profile `{profile}`: {config.epochs} epochs ({config.warmup_epochs} warm-up),"
        f" batch {config.batch_size}, lr {config.lr}.",
        "",
        f"Test targets (ViVo): the {n_targets} instances of the test split at least 10 % "
        "visible" + (f" that `{tree.target_list}` lists" if tree.target_list else "")
        + f"; SiSo: the {n_siso} of them that are the most visible instance of their "
        "object in their image (one per object and image). The "
        "detections are the ground-truth visible masks (every method gets the same perfect "
        "segmentation), one estimate per target, no ICP for the learned methods except the "
        f"row `{ICP_ROW}` (the kit's addition: the StablePose run's pose and, where they "
        "differ from it, its whole-object heads' poses, on the object fallback also that pose "
        "turned half a turn about each principal axis of the model, the starting poses of the "
        "same ICP and model cloud as the classical peers, the best fit kept, as PPF keeps the "
        "best of its five hypotheses; with both, starts far behind the best after the two wide "
        "ICP stages stop there). BOP 2018: correct if ADI < 0.1 x diameter, or e_VSD < 0.3 "
        "with delta 15 mm, tau 20 mm and bop_toolkit's bop18 visibility (pixels without test "
        "depth are not visible); ADD(-S), the paper's LM-O measure: ADD for objects without "
        "symmetry, ADI for symmetric ones, < 0.1 x diameter. "
        f"The classical peers run on {n_classical} of the targets "
        + ("(all)." if n_classical == n_targets else "(a seeded random subset of the SiSo "
           "ones, so their ViVo columns are blank).")
        + " Times are wall clock per object on this machine (every method's include cropping "
        "the object's points and normals from the depth; the learned methods' also patch "
        "extraction, group sampling and their share of one network pass per frame; the "
        "classical ones exclude their per-object training). "
        + _timing_provenance(measured, call)
        + (" The paper's numbers are its Table 2, on LineMOD-Occluded (SiSo; its ADI/ADD is "
           "the ADD(-S) column)" if paper == "lmo" else
           " The paper's numbers are on T-LESS (its Tables 1 and 3")
        + ", real depth, Pix2Pose detections; the paper does not say on which hardware it timed "
        "them), so they are a target for the trends, not for the values.",
        "",
        "## Main table",
        "",
        _md_table(tables["main"], True),
        "",
        "## Ablations (Table 3 of the paper)",
        "",
        "One- and two-patch groups: every group of the object's patches, averaged with "
        "uniform weights (the paper's reading); size- and distance-based sampling change which "
        "triplets are sampled, their poses are still averaged by stability. The paper names "
        "the \"w/o inter-patch contextual feature\" ablation without a number for it. "
        "StablePose's gain: its recall minus the row's on the same SiSo targets, ± the "
        "standard error of the per-target differences (paired: the targets every method finds "
        "easy or hard cancel out, so it is smaller than two independent recalls' errors); a "
        "gain above two of them is a margin beyond the noise of this test set, not of the "
        "training seed.",
        "",
        _md_table(tables["ablation"], False),
        "",
        *_dof_gains_markdown(dof_gains),
        *([] if not tables["options"] else [
            "## The kit's options against the paper's reading",
            "",
            "`paper_losses`: the paper's sums (group-level terms weighted N_model / n_patch "
            "against the patch terms) and the fallback heads trained only on the objects "
            "routed to them; `kit_losses`: every term a mean and the fallback heads trained "
            "on every object; `axis_centre`: the kit's term that pins the continuous axis "
            "point, which Eq. (8) leaves free to slide. One of the first two is this "
            f"profile's `stablepose` (profile `{profile}`: loss balance "
            f"`{config.loss_balance}`, fallbacks on every object: {config.fallbacks_on_all}).",
            "",
            _md_table(tables["options"], False),
            ""]),
        "## Routes taken (fraction of targets)",
        "",
        "| method | " + " | ".join(["stable groups", "context fallback", "object fallback",
                                   "no pose"]) + " |",
        "|---|---:|---:|---:|---:|",
    ]
    for name in names:
        r = summaries[name]["routes"]
        lines.append(f"| `{name}` | " + " | ".join(_fmt(r.get(k, 0.0), 2) for k in (
            "stable groups", "context fallback", "object fallback")) + " | "
            + _fmt(summaries[name]["failed"], 2) + " |")
    if summaries.get(ICP_ROW, {}).get("refined_from"):
        starts = summaries[ICP_ROW]["refined_from"]
        lines += ["", f"`{ICP_ROW}`: the best ICP fit started from " + ", ".join(
            f"{_ICP_START_NAMES[k]} for {_fmt(v, 2)}" for k, v in starts.items())
            + " of the targets."]
    lines += ["", "## Figures", ""]
    captions = {
        "recall curves": "Recall against the threshold: ADI threshold as a fraction of the "
                         "diameter (left; SiSo uses 0.1) and e_VSD threshold (right; SiSo "
                         "uses 0.3). Data: `recall_curves.csv`.",
        "per-DoF errors (Fig. 4)": "Per-DoF pose errors as parallel coordinates (the paper's "
                                   "Fig. 4): |translation error| along the model's x, y, z "
                                   "axes (mm) and |rotation error| about them (degrees), "
                                   "symmetries resolved; thin lines are targets, thick lines "
                                   "the means. The light dashed lines (the paper's light "
                                   "curves) are the mean errors of single patches' poses "
                                   "(StablePose's patch head, asymmetric objects only), in "
                                   "each patch's own frame about its centre: z is the plane "
                                   "normal or cylinder axis, so a plane's loss constrains "
                                   "tz, rx, ry and a cylinder's tx, ty, rx, ry; the other "
                                   "DoFs it leaves free. Data: `per_dof.csv` (means, "
                                   "medians), `per_dof_patches.csv` (per patch kind) and "
                                   "`targets/NAME.csv`, `targets/NAME.patches.csv` (per "
                                   "target, per patch).",
        "pose overlays": "Silhouettes of the estimates (coloured outline; title green when "
                         "ADI-correct) against the ground truth (white) on the test depth, "
                         "for the most visible targets. The poses are in `targets/NAME.csv`.",
    }
    for name, file in figures.items():
        lines += [f"![{name}]({file})", "", captions[name], ""]
    if category_rows is not None:
        from stablepose.category import category_markdown

        lines += [category_markdown(category_rows, profile, seed, level=2,
                                    folder="category/")]
    lines += [
        "## Reading it",
        "",
        _reading(profile, summaries, n_siso, patch_table, on_peer_targets, measured),
        "",
        "## Time per stage of this call (s)",
        "",
        "| stage | seconds |",
        "|---|---:|",
        *[f"| {k} | {v:.1f} |" for k, v in timings.items()],
        "",
    ]
    return "\n".join(lines)


def _timing_provenance(measured: dict, call: str) -> str:
    """Which call measured each row's times (``measured``: row name -> call id, None when
    unknown; ``call``: this call's id): times from different calls need not compare."""
    by_call: dict[str | None, list[str]] = {}
    for name, made_by in measured.items():
        by_call.setdefault(made_by, []).append(f"`{name}`")
    if list(by_call) == [call]:
        return "Every row was evaluated in this call, so their times compare like for like."
    if len(by_call) == 1 and None not in by_call:
        return (f"Every row was read from `targets/`, all measured by one earlier call "
                f"({_when(next(iter(by_call)))}), so their times compare like for like.")
    if list(by_call) == [None]:
        return ("Every row was read from `targets/`, cached before the kit recorded which "
                "call measured a row, so their times need not compare (delete "
                "`targets/NAME.csv` to measure a row again).")
    groups = [(("this call" if made_by == call else f"the call of {_when(made_by)}")
               if made_by is not None else "an earlier call the kit did not record")
              + ": " + ", ".join(names) for made_by, names in by_call.items()]
    return (f"Rows were measured in different calls ({'; '.join(groups)}): times from "
            f"different calls compare only if the machine ran as fast in both (delete "
            f"`targets/NAME.csv` to measure a row again).")


def _when(call: str) -> str:
    """A call id (ISO time, UTC) as the report prints it: to the second."""
    return call[:19].replace("T", " ") + " UTC"


def _reading(profile: str, summaries: dict, n_targets: int, patch_table: list[dict],
             on_peer_targets: dict, measured: dict) -> str:
    """What the numbers can and cannot show, written from the measured values;
    ``on_peer_targets``: the summary of StablePose's best row (with ICP if run) on the
    classical peers' targets, by row name, or empty; ``measured``: the id of the call that
    measured each row (None when unknown)."""
    text = []
    if profile == "tiny":
        text.append(
            f"The tiny profile trains the smallest network for seconds to minutes: it checks "
            f"that the pipeline runs end to end, it is not meant to show the paper's trends "
            f"(full StablePose above every ablation and above PointNet++); use `--profile cpu` "
            f"or `paper` for those. One of the {n_targets} targets moves a recall by "
            f"{1 / n_targets:.3f}.")
    full = summaries.get("stablepose")
    if full is not None:
        routes = full["routes"]
        text.append(
            f"StablePose estimated {routes.get('stable groups', 0.0):.0%} of the targets from "
            f"stable groups, {routes.get('context fallback', 0.0):.0%} from the context "
            f"fallback (no stable group) and {routes.get('object fallback', 0.0):.0%} from the "
            f"object fallback (fewer than 3 patches); the paper reports 10-30 % fallbacks.")
        better = [n for n, s in summaries.items() if n != "stablepose" and s["adi"] > full["adi"]]
        text.append(
            f"Measured: StablePose ADI recall {full['adi']:.3f}, VSD recall {full['vsd']:.3f}; "
            + (f"methods above it in ADI recall: {', '.join(better)}."
               if better else "no other method is above it in ADI recall."))
        text.append(
            f"ADI forgives a wrong pose whose surface lies near the right one: StablePose's "
            f"AR_MSSD (symmetry-aware maximum distance, BOP 2019) is {full['ar_mssd']:.3f} "
            f"beside its ADI recall of {full['adi']:.3f}; look at the overlays.")
    for mine, ours in on_peer_targets.items():
        peers = [n for n in summaries if n in CLASSICAL]
        text.append(
            f"On the {ours['n_targets']} targets the classical peers ran on, `{mine}` reaches "
            f"ADI recall {ours['adi']:.3f} at {ours['seconds']:.3f} s an object; "
            + "; ".join(f"`{p}` {summaries[p]['adi']:.3f} at {summaries[p]['seconds']:.3f} s "
                        f"({summaries[p]['seconds'] / ours['seconds']:.1f}x that time"
                        + ("" if measured.get(mine) is not None
                           and measured.get(mine) == measured.get(p)
                           else ", not measured in the same call") + ")"
                        for p in peers) + ".")
    for kind in PATCH_CONSTRAINED:
        picked = [r for r in patch_table if r["kind"] == kind and r["method"] == "stablepose"]
        if picked:
            text.append(_patch_reading(kind, picked))
    return " ".join(text)


def _patch_reading(kind: str, table: list[dict]) -> str:
    """One sentence on a patch kind's constrained against free DoFs, from its six
    :func:`per_dof_patch_table` rows."""

    def mean(constrained: bool, unit: str) -> str:
        picked = [r for r in table if r["constrained"] == constrained and r["unit"] == unit]
        dofs = ", ".join(r["dof"] for r in picked)
        return f"{np.mean([r['mean_abs'] for r in picked]):.1f} {unit} ({dofs})"

    n = table[0]["n"]
    return (f"Single {kind} patches' poses ({n} patch{'es' if n != 1 else ''} of asymmetric "
            f"objects, patch frame): mean |error| {mean(True, 'mm')}, {mean(True, 'deg')} on "
            f"the DoFs the {kind} loss constrains, against {mean(False, 'mm')}, "
            f"{mean(False, 'deg')} on those it leaves free.")
