"""StablePose training losses (Sections 4.3-4.4 of the paper), in torch.

Units are metres. Every pose is model-to-camera, ``x_c = R x_m + t``, given as rotation
``R (..., 3, 3)`` and translation ``t (..., 3)``; leading axes broadcast, which is how the
hypothesis-by-ground-truth matrices of the symmetric losses are built. Equation numbers
count the paper's numbered equations in order (its LaTeX source).

Sums and means. The paper writes every per-item loss as a *sum* over its points: 500 model
points in the group and axis losses (Eqs. (1), (8)), 100 points per patch in the patch losses
(Eqs. (2), (3)); the totals (Eqs. (4), (7), (9)) then sum the items. Each function here
returns the *mean* over its points (the unit stays metres). For one term alone that changes
nothing but a constant factor; in the total it changes the balance: with means every patch
term weighs 500/100 = 5 times more against the group terms than in the paper.
:func:`stablepose_loss` therefore takes ``balance``: ``"paper"`` multiplies the group-level
terms (group, axis and fallback heads) by ``N_model / n_patch`` (500 / 100 in the paper),
which is the paper's sum divided by the constant ``n_patch``: the paper's balance and
minimiser, at the scale of the means (so the recipe's learning rate and weight decay keep
their meaning); ``"mean"`` is the kit's equal weighting of the means.

* :func:`point_to_point` - Eq. (1), the dense group loss (and the benefit of Eq. (6)).
* :func:`point_to_plane` - Eq. (2), planar patches.
* :func:`point_to_axis` - Eq. (3), cylindrical patches.
* :func:`assign_hypotheses`, :func:`assigned_sum`, :func:`best_match`, :func:`best_of` -
  discrete symmetry: "back-propagate with all" (Eqs. (5)-(7)) and the "with the best" baseline.
  :func:`stablepose_loss` matches on detached costs and differentiates the matched pairs only.
* :func:`axis_rotation_loss` - Eq. (8), continuous symmetry.
* :func:`stablepose_loss` - Eqs. (4), (7), (9) over a batch, with the fallbacks.
* :func:`dense_point_loss` - the paper's PointNet++ baseline: DenseFusion's per-point loss
  (ADD for asymmetric objects, closest point for symmetric ones) on one regressed pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import partial

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from stablepose.model.network import (
    ROUTE_CONTEXT,
    ROUTE_GROUP,
    ROUTE_OBJECT,
    SYM_CONTINUOUS,
    SYM_NONE,
    NetworkOutput,
    PatchBatch,
    quaternion_to_matrix,
)

__all__ = [
    "PATCH_PLANE", "PATCH_CYLINDER",
    "safe_norm", "transform", "axis_angle_matrix",
    "point_to_point", "point_to_plane", "point_to_axis", "axis_rotation_loss",
    "assign_hypotheses", "assigned_sum", "best_match", "best_of",
    "PoseTargets", "stablepose_loss", "dense_point_loss", "BALANCES", "PATCH_DISTANCES",
    "check_patch_options",
]

BALANCES = ("paper", "mean")
"""``stablepose_loss(balance=...)``: the paper's sums (as equivalent weights) or equal means."""

PATCH_DISTANCES = ("abs", "rms")
"""How Eqs. (2)-(3) average a patch's point-to-patch distances (``distance=...``): ``"abs"``,
the paper's sum of absolute distances (here their mean); ``"rms"``, the kit's option, their
root mean square. Both are zero exactly where the other is, in metres. They differ in what
they teach a plane's tilt: while the predicted plane lies off the true one by more than the
tilt moves the patch's points (offset > tilt x patch radius), every point is on one side, the
absolute distances' signs are all equal, and their gradient with respect to the tilt is the
mean lever arm about the centre, about zero; the root mean square's is
``tilt * mean(lever^2) / rms``, which only weakens as the offset grows. Measured: no change
(80 epochs on two parts, ``book/training_cpu.md`` section 6)."""

PATCH_PLANE, PATCH_CYLINDER = 0, 1
"""Patch kinds (``PoseTargets.patch_kind``)."""

_EPS2 = 1e-20  # squared norms below this count as zero (1e-10 m)


def safe_norm(v: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over the last axis, exactly 0 at 0 with a finite (zero) gradient there.

    ``torch.linalg.norm`` has a NaN gradient at the zero vector (0/0); here the square root
    only ever sees values clamped above a tiny threshold, and the result below it is 0.
    """
    return _safe_sqrt((v * v).sum(dim=-1))


def _safe_sqrt(sq: torch.Tensor) -> torch.Tensor:
    """:func:`safe_norm` from the squared norms: 0, with a zero gradient, at or below
    ``_EPS2`` (a rounding below 0 included). The clamp keeps the square root's gradient
    finite where the ``where`` then zeroes it."""
    return torch.where(sq > _EPS2, sq.clamp_min(_EPS2).sqrt(), 0.0)


def transform(R: torch.Tensor, t: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``R x + t`` for points ``x (..., N, 3)``, ``R (..., 3, 3)``, ``t (..., 3)`` (broadcast)."""
    return x @ R.transpose(-1, -2) + t[..., None, :]


def _inverse_transform(R: torch.Tensor, t: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``R^T (x - t)`` for points ``x (..., N, 3)``: camera -> model frame under pose (R, t)."""
    return (x - t[..., None, :]) @ R


def axis_angle_matrix(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues rotations ``(..., 3, 3)``: ``angle (...)`` radians about unit ``axis (..., 3)``."""
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*axis.shape, 3)
    s, c = torch.sin(angle)[..., None, None], torch.cos(angle)[..., None, None]
    eye = torch.eye(3, dtype=axis.dtype, device=axis.device)
    return eye + s * K + (1 - c) * (K @ K)


def point_to_point(R_pred, t_pred, R_gt, t_gt, model_points) -> torch.Tensor:
    """Eq. (1): mean distance between model points under the predicted and the true pose.

    Args:
        R_pred, t_pred: (..., 3, 3), (..., 3) predicted pose.
        R_gt, t_gt: (..., 3, 3), (..., 3) ground-truth pose (broadcast against the above).
        model_points: (..., N, 3) points on the model, model frame, metres.

    Returns:
        (...) metres.
    """
    # Two transforms then their difference: with broadcast hypothesis and truth axes this
    # poses the points once per hypothesis and once per truth, not once per pair.
    diff = transform(R_pred, t_pred, model_points) - transform(R_gt, t_gt, model_points)
    return safe_norm(diff).mean(dim=-1)


def point_to_plane(R_pred, t_pred, R_gt, t_gt, points, plane_point, plane_normal,
                   distance: str = "abs"):
    """Eq. (2): mean distance of a planar patch's points, mapped back to the model frame by
    the predicted pose, to the patch's plane mapped back by the true pose.

    ``|[(T_pred^-1 x_j) - (T_gt^-1 c)] . (R_gt^-1 n)|``: zero whenever ``T_pred`` differs from
    ``T_gt`` by a model-frame slide in the plane or rotation about its normal (the DoFs one
    plane leaves free); positive when it moves the points off the plane.

    Args:
        R_pred, t_pred: (..., 3, 3), (..., 3) predicted (patch) pose.
        R_gt, t_gt: (..., 3, 3), (..., 3) ground-truth pose.
        points: (..., n, 3) observed points of the patch, camera frame, metres.
        plane_point: (..., 3) a point of the patch's plane (its centre), camera frame.
        plane_normal: (..., 3) unit normal of the plane, camera frame.
        distance: how the points' distances are averaged (:data:`PATCH_DISTANCES`).

    Returns:
        (...) metres.
    """
    x_model = _inverse_transform(R_pred, t_pred, points)                   # (..., n, 3)
    c_model = _inverse_transform(R_gt, t_gt, plane_point[..., None, :])    # (..., 1, 3)
    n_model = (plane_normal[..., None, :] @ R_gt)                          # (..., 1, 3)
    return _average_distance(((x_model - c_model) * n_model).sum(-1), distance)


def point_to_axis(R_pred, t_pred, R_gt, t_gt, points, axis_point, axis_dir, radius,
                  distance: str = "abs"):
    """Eq. (3): mean ``|d(T_pred^-1 x_j, axis_gt) - r|`` for a cylindrical patch.

    The axis is mapped to the model frame by the true pose; the loss is zero when the
    back-mapped points lie on the cylinder, so it leaves free the slide along and the
    rotation about the axis.

    Args:
        R_pred, t_pred: (..., 3, 3), (..., 3) predicted (patch) pose.
        R_gt, t_gt: (..., 3, 3), (..., 3) ground-truth pose.
        points: (..., n, 3) observed points of the patch, camera frame, metres.
        axis_point: (..., 3) a point on the cylinder's axis, camera frame.
        axis_dir: (..., 3) unit direction of the axis, camera frame.
        radius: (...) cylinder radius, metres.
        distance: how the points' distances are averaged (:data:`PATCH_DISTANCES`).

    Returns:
        (...) metres.
    """
    x_model = _inverse_transform(R_pred, t_pred, points)                   # (..., n, 3)
    a_model = _inverse_transform(R_gt, t_gt, axis_point[..., None, :])     # (..., 1, 3)
    d_model = axis_dir[..., None, :] @ R_gt                                # (..., 1, 3)
    w = x_model - a_model
    radial = w - (w * d_model).sum(-1, keepdim=True) * d_model
    return _average_distance(safe_norm(radial) - radius[..., None], distance)


def check_patch_options(patch_distance: str, patch_side_weight: float) -> None:
    """Raise a ValueError unless ``patch_distance`` is one of :data:`PATCH_DISTANCES` and
    ``patch_side_weight`` (metres) a finite number >= 0 (:func:`stablepose_loss`'s options)."""
    if not (math.isfinite(patch_side_weight) and patch_side_weight >= 0):
        raise ValueError(f"patch_side_weight: expected a finite number >= 0, found "
                         f"{patch_side_weight}")
    if patch_distance not in PATCH_DISTANCES:
        raise ValueError(f"patch_distance: expected one of {PATCH_DISTANCES}, found "
                         f"{patch_distance!r}")


def _average_distance(signed: torch.Tensor, distance: str) -> torch.Tensor:
    """(...) the mean absolute value (``"abs"``) or the root mean square (``"rms"``) of
    the signed point-to-patch distances ``signed (..., n)``, metres."""
    if distance == "abs":
        return signed.abs().mean(dim=-1)
    if distance == "rms":
        return _safe_sqrt((signed * signed).mean(dim=-1))
    raise ValueError(f"distance: expected one of {PATCH_DISTANCES}, found {distance!r}")


def axis_rotation_loss(axis_point, axis_dir, axis_point_gt, axis_dir_gt, points,
                       n_angles: int = 16) -> torch.Tensor:
    """Eq. (8): mean over ``theta = k 2 pi / n_angles``, ``k = 1..n_angles`` (the paper's
    ``k pi / 8`` for 16), of the mean distance between points rotated by theta about the
    predicted and about the true axis.

    It is zero for the true axis, and also for any point slid along it: the loss fixes the
    axis as a line, not the centre along it. The direction is signed (a rotation about
    ``-a`` is the inverse rotation), so the axis must be predicted with its model's sign.

    Args:
        axis_point, axis_dir: (..., 3), (..., 3) predicted axis (unit direction), camera frame.
        axis_point_gt, axis_dir_gt: (..., 3), (..., 3) true axis, camera frame.
        points: (..., N, 3) model points posed by the true pose, camera frame, metres.
        n_angles: number of angles (16 in the paper).

    Returns:
        (...) metres.
    """
    theta = torch.arange(1, n_angles + 1, dtype=torch.float64,
                         device=points.device) * (2 * math.pi / n_angles)   # (A,)

    # Rotating x by theta about the line (c, a), with u = x - c (Rodrigues):
    #   c + R u = x + (cos(theta) - 1) [u - (u.a) a] + sin(theta) [a x u],
    # so the difference of the two rotations is (cos - 1) r + sin s for the differences r, s
    # of two (..., N, 3) fields, and its squared norm is linear in their three products per
    # point: the squared distances at every angle are one matrix product, with no rotation
    # matrix and no (..., A, N, 3) tensor. In float64, so that where the two terms cancel
    # no float32 digit of the fields is lost.
    def fields(c, a):                                                      # 2 x (..., N, 3)
        u = points - c[..., None, :]
        a = a[..., None, :].expand_as(u)
        return u - (u * a).sum(-1, keepdim=True) * a, torch.linalg.cross(a, u)

    r, s = (p.double() - g.double() for p, g in zip(
        fields(axis_point, axis_dir), fields(axis_point_gt, axis_dir_gt), strict=True))
    products = torch.stack([(r * r).sum(-1), (s * s).sum(-1), (r * s).sum(-1)], -1)  # (.., N, 3)
    cos_1, sin = torch.cos(theta) - 1, torch.sin(theta)
    weights = torch.stack([cos_1 * cos_1, sin * sin, 2 * cos_1 * sin])     # (3, A)
    return _safe_sqrt((products @ weights).to(points.dtype)).mean(dim=(-1, -2))  # (.., N, A)


def axis_rotation_by_matrices(axis_point, axis_dir, axis_point_gt, axis_dir_gt, points,
                              n_angles: int = 16) -> torch.Tensor:
    """:func:`axis_rotation_loss` computed as Eq. (8) reads: the points rotated by a
    Rodrigues matrix per angle about each axis (the earlier, slower path; kept for its test
    and ``benchmarks/bench_train.py`` until the ratio is recorded)."""
    theta = torch.arange(1, n_angles + 1, dtype=points.dtype,
                         device=points.device) * (2 * math.pi / n_angles)   # (A,)

    def rotate(c, a):                                                      # -> (..., A, N, 3)
        R = axis_angle_matrix(a[..., None, :], theta)                      # (..., A, 3, 3)
        return transform(R, c[..., None, :] - (R @ c[..., None, :, None])[..., 0],
                         points[..., None, :, :])

    diff = rotate(axis_point, axis_dir) - rotate(axis_point_gt, axis_dir_gt)
    return safe_norm(diff).mean(dim=(-1, -2))


@torch.no_grad()
def assign_hypotheses(cost: torch.Tensor, n_valid: torch.Tensor) -> torch.Tensor:
    """Optimal one-to-one matching of hypotheses to symmetric ground truths (Eq. (5)).

    The paper maximises a "benefit" it defines as a point-wise error (Eq. (6)); a larger
    error must mean a *smaller* benefit, so we minimise the error with the Hungarian method
    (``scipy.optimize.linear_sum_assignment``), on detached values.

    Args:
        cost: (..., H, H) float, ``cost[..., m, k]`` the loss of hypothesis m against ground
            truth k (only the top-left ``n x n`` block is used).
        n_valid: (...) long, n, the number of hypotheses and ground truths of each item.

    Returns:
        (..., H) long: the ground truth matched to each hypothesis, -1 for slots ``>= n``.
    """
    H = cost.shape[-1]
    flat = cost.detach().reshape(-1, H, H).cpu().numpy()
    counts = n_valid.reshape(-1).cpu().numpy()
    perm = np.full((len(flat), H), -1, dtype=np.int64)
    for i, (c, n) in enumerate(zip(flat, counts, strict=True)):
        if n == 1:
            perm[i, 0] = 0
        elif n > 1:
            rows, cols = linear_sum_assignment(c[:n, :n])
            perm[i, rows] = cols
    return torch.from_numpy(perm).to(cost.device).reshape(cost.shape[:-1])


def assigned_sum(cost: torch.Tensor, perm: torch.Tensor) -> torch.Tensor:
    """Eq. (7): sum of ``cost[..., m, perm[m]]`` over the matched hypotheses; (..., H, H) ->
    (...). Slots with ``perm == -1`` add nothing."""
    picked = torch.gather(cost, -1, perm.clamp_min(0)[..., None])[..., 0]
    return torch.where(perm >= 0, picked, torch.zeros_like(picked)).sum(dim=-1)


def best_match(cost: torch.Tensor, n_valid: torch.Tensor) -> torch.Tensor:
    """The "with the best" matching: hypothesis 0 to its closest symmetric ground truth,
    every other slot unmatched; (..., H, H) -> (..., H) long, -1 for unmatched slots."""
    k = torch.arange(cost.shape[-1], device=cost.device)
    row = cost.detach()[..., 0, :]
    closest = torch.where(k < n_valid[..., None], row, torch.full_like(row, math.inf)).argmin(-1)
    perm = torch.full(cost.shape[:-1], -1, dtype=torch.long, device=cost.device)
    perm[..., 0] = closest
    return perm


def best_of(cost: torch.Tensor, n_valid: torch.Tensor) -> torch.Tensor:
    """"Back-propagate with the best" (the ablation's baseline): hypothesis 0 only, against
    its closest symmetric ground truth; (..., H, H) -> (...)."""
    return assigned_sum(cost, best_match(cost, n_valid))


@dataclass
class PoseTargets:
    """Ground truth for a :class:`~stablepose.model.network.PatchBatch` (same B and P).

    Attributes (metres):
        R, t: (B, 3, 3), (B, 3) true model-to-camera pose (for a continuous object, any one
            of its equivalent poses).
        model_points: (B, N_m, 3) points sampled on the model (500 in the paper), model frame.
        symmetries: (B, H, 4, 4) model-frame symmetry transforms ``T^S``, slot 0 the
            identity, slots ``< n_poses`` used (``PatchBatch.n_poses``); H at least
            ``max(n_poses)``, pad with identities.
        axis_point, axis_dir: (B, 3), (B, 3) continuous-symmetry axis in the model frame
            (unit direction; BOP ``symmetries_continuous`` ``offset`` in metres and ``axis``);
            ignored (zeros are fine) for other objects.
        patch_points: (B, P, n_l, 3) observed points per patch for Eqs. (2)-(3) (100 in the
            paper), camera frame.
        patch_kind: (B, P) long, PATCH_PLANE or PATCH_CYLINDER.
        patch_point: (B, P, 3) plane centre, or a point on the cylinder's axis; camera frame.
        patch_dir: (B, P, 3) unit plane normal, or unit axis direction; camera frame.
        patch_radius: (B, P) cylinder radius (ignored for planes).
        axis_flip: (B,) bool, the object also has an end-over-end symmetry that reverses its
            continuous axis (a tube, a stepped cylinder), so the axis' sign is meaningless and
            the axis loss takes the better of ``a`` and ``-a``; None means False for all.
    """

    R: torch.Tensor
    t: torch.Tensor
    model_points: torch.Tensor
    symmetries: torch.Tensor
    axis_point: torch.Tensor
    axis_dir: torch.Tensor
    patch_points: torch.Tensor
    patch_kind: torch.Tensor
    patch_point: torch.Tensor
    patch_dir: torch.Tensor
    patch_radius: torch.Tensor
    axis_flip: torch.Tensor | None = None

    def check(self, batch: PatchBatch) -> None:
        """Raise ValueError unless the shapes agree with ``batch``."""
        B, P = batch.patch_mask.shape
        H = self.symmetries.shape[1] if self.symmetries.ndim == 4 else -1
        n_m = self.model_points.shape[1] if self.model_points.ndim == 3 else -1
        n_l = self.patch_points.shape[2] if self.patch_points.ndim == 4 else -1
        expected = {"R": (B, 3, 3), "t": (B, 3), "model_points": (B, n_m, 3),
                    "symmetries": (B, H, 4, 4), "axis_point": (B, 3), "axis_dir": (B, 3),
                    "patch_points": (B, P, n_l, 3), "patch_kind": (B, P),
                    "patch_point": (B, P, 3), "patch_dir": (B, P, 3), "patch_radius": (B, P)}
        for name, shape in expected.items():
            found = tuple(getattr(self, name).shape)
            if found != shape or min(shape) < 1:
                raise ValueError(f"targets.{name}: expected shape {shape}, found {found}")
        if self.axis_flip is not None and tuple(self.axis_flip.shape) != (B,):
            raise ValueError(f"targets.axis_flip: expected shape ({B},), found "
                             f"{tuple(self.axis_flip.shape)}")
        if H < int(batch.n_poses.max()):
            raise ValueError(f"targets.symmetries: {int(batch.n_poses.max())} poses needed "
                             f"(batch.n_poses), found {H} slots")

    def to(self, device) -> PoseTargets:
        """A copy with every tensor on ``device``."""
        return PoseTargets(**{f.name: None if getattr(self, f.name) is None
                              else getattr(self, f.name).to(device) for f in fields(self)})


def _patch_cost(R, t, R_gt, t_gt, points, point, direction, radius, cylinder, distance,
                side_weight):
    """Eq. (3) where ``cylinder`` is True, else Eq. (2); arguments as those functions'. With
    ``side_weight`` (metres, broadcast against the cost; None: none), plus that times
    ``|R^T d - R_gt^T d|``: the patch's normal (axis) ``d`` mapped back by the prediction
    against the truth (see ``stablepose_loss``)."""
    cost = torch.where(cylinder,
                       point_to_axis(R, t, R_gt, t_gt, points, point, direction, radius, distance),
                       point_to_plane(R, t, R_gt, t_gt, points, point, direction, distance))
    if side_weight is not None:
        d = direction[..., None, :]
        cost = cost + side_weight * safe_norm((d @ R - d @ R_gt)[..., 0, :])
    return cost


def _zero_from(*tensors: torch.Tensor) -> torch.Tensor:
    """Exactly 0 (a sum over none of their rows), differentiable in ``tensors`` with zero
    gradients: it keeps them in the graph."""
    return sum(x[:0].sum() for x in tensors)


def _symmetric_loss(cost_fn, quat, t, R_gt, t_gt, n_poses, symmetric: str):
    """Eq. (7) (``"all"``) or the baseline (``"best"``) for hypotheses against symmetric truths.

    The matching needs the cost of every hypothesis against every ground truth, but the loss
    is the sum over the matched pairs only, so the full (..., H, K) matrix is computed without
    gradient and only the H matched costs are recomputed with it: the same value and gradient
    as differentiating the matrix, at a fraction of the memory and time.

    Args:
        cost_fn: ``cost_fn(R, t, R_gt, t_gt)`` with two broadcast axes (hypothesis, truth)
            before the pose dimensions.
        quat, t: (..., H, 4), (..., H, 3) hypotheses.
        R_gt, t_gt: (..., K, 3, 3), (..., K, 3) symmetric ground truths (leading axes
            broadcast against ``quat``'s).
        n_poses: (...) long, hypotheses and truths in use per item.

    Returns:
        (...) the summed loss of the matched pairs.
    """
    R = quaternion_to_matrix(quat)
    K = R_gt.shape[-3]
    if K == 1 and quat.shape[-2] == 1:
        # One hypothesis, one truth (asymmetric objects): the matching is that pair.
        lead = torch.broadcast_shapes(quat.shape[:-2], R_gt.shape[:-3])
        perm = torch.zeros((*lead, 1), dtype=torch.long, device=quat.device)
    else:
        with torch.no_grad():
            cost = cost_fn(R[..., :, None, :, :], t[..., :, None, :], R_gt[..., None, :, :, :],
                           t_gt[..., None, :, :])                          # (..., H, K)
            perm = (assign_hypotheses(cost, n_poses) if symmetric == "all"
                    else best_match(cost, n_poses))                        # (..., H)
        lead = perm.shape[:-1]
    index = perm.clamp_min(0)
    R_m = torch.gather(R_gt.expand(*lead, K, 3, 3), -3,
                       index[..., None, None].expand(*index.shape, 3, 3))
    t_m = torch.gather(t_gt.expand(*lead, K, 3), -2, index[..., None].expand(*index.shape, 3))
    matched = cost_fn(R[..., :, None, :, :], t[..., :, None, :], R_m[..., :, None, :, :],
                      t_m[..., :, None, :])[..., 0]                        # (..., H)
    return torch.where(perm >= 0, matched, torch.zeros_like(matched)).sum(dim=-1)


def stablepose_loss(output: NetworkOutput, batch: PatchBatch, targets: PoseTargets, *,
                    symmetric: str = "all", patch_only: bool = False,
                    fallbacks_on_all: bool = False, n_angles: int = 16,
                    axis_center_weight: float = 0.0, balance: str = "paper",
                    patch_distance: str = "abs", patch_side_weight: float = 0.0,
                    every_slot: bool = False,
                    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The paper's training loss over a batch, mean over objects.

    Per object, by symmetry class (each item with weight 1, as in the paper's sums; see
    ``balance`` for the weight between group-level and patch terms):

    * none / discrete (Eqs. (4), (7)): for every stable group, the point-to-point loss of its
      ``n_poses`` hypotheses against the ``n_poses`` symmetric ground truths
      ``T_gt T^S_k``, matched optimally (asymmetric objects: one hypothesis, one truth); for
      every patch, the point-to-plane or point-to-axis loss, matched the same way.
    * continuous (Eq. (9)): the axis loss of every stable group, plus the patch losses
      against the one given ground truth (patches of a surface of revolution - planes
      normal to the axis, coaxial cylinders - give the same loss for every equivalent pose).
    * fallbacks: the object head (whole-cloud feature) and the context head use the same
      group-level loss, on the objects routed to them (the paper's fallbacks are what
      predicts those objects; Eq. (4) has no fallback term for the others).
      ``fallbacks_on_all`` (the kit's option) trains them on every object where they are
      defined (the context needs >= 2 patches), not only on the 10-30 % routed to them:
      their ground truth is always there, and the kit's ICP row starts from their poses.

    Args:
        output: the network's prediction for ``batch``.
        batch: the network input.
        targets: the ground truth.
        symmetric: ``"all"`` (the paper's optimal assignment) or ``"best"`` (the baseline:
            hypothesis 0 against its closest symmetric truth).
        patch_only: the warm-up of the first 2-3 epochs: patch losses only.
        fallbacks_on_all: see above; False (the paper's reading) trains a fallback head
            only on the objects routed to it.
        n_angles: angles of the continuous axis loss.
        axis_center_weight: weight of an extra term ``|c_pred - c_gt|`` (metres) for
            continuous objects. Eq. (8) is blind to the axis point sliding along the axis
            (a slide of 6 cm costs nothing), yet inference takes the translation from that
            point, so the translation along the axis is not supervised at all: a gap of the
            paper's loss. 0 (the default) is the paper as written; > 0 is the kit's fix.
        balance: ``"paper"`` or ``"mean"`` (see the module docstring).
        patch_distance: ``"abs"`` (the paper's) or ``"rms"``, for Eqs. (2)-(3)
            (:data:`PATCH_DISTANCES`).
        patch_side_weight: metres; 0 is the paper's. Above 0 (the kit's option), each patch
            term adds this times the distance between the unit normal (cylinder axis) mapped
            back to the model frame by the patch pose and by the truth: Eqs. (2)-(3) are zero
            also for a patch turned over (a half turn about a line in the plane, across the
            axis), this term is not; it leaves the DoFs they leave free (slides in the plane
            and turns about the normal; slides along and turns about the axis) as free. Not
            for an object whose continuous symmetry reverses its axis (``axis_flip``): a pose
            turned end over end is then as right as the one truth the term would compare with.
        every_slot: also compute the terms the total leaves out (padded patches and groups,
            groups of objects routed to a fallback, fallbacks not trained on an object), then
            mask them: the same loss and gradients, slower (the earlier path, kept for
            ``benchmarks/bench_train.py`` and its test until the ratio is recorded). False
            computes the used terms only, in one flat row per term.

    Returns:
        The total (scalar) and its parts, each a mean over the batch and weighted as in the
        total: ``group``, ``patch``, ``context``, ``object``.
    """
    if symmetric not in ("all", "best"):
        raise ValueError(f"symmetric: expected 'all' or 'best', found {symmetric!r}")
    if balance not in BALANCES:
        raise ValueError(f"balance: expected one of {BALANCES}, found {balance!r}")
    check_patch_options(patch_distance, patch_side_weight)
    targets.check(batch)
    n_poses = batch.n_poses                                                # (B,)
    continuous = batch.sym_class == SYM_CONTINUOUS                         # (B,)
    B, P = batch.patch_mask.shape

    def pose_buckets(obj: torch.Tensor, keep: torch.Tensor):
        """``(i, n)``: the positions ``i`` of the rows to ``keep`` grouped by the pose count n
        of their objects ``obj`` (both (R,)), so that each group is matched with exactly its
        n hypotheses and truths."""
        counts = n_poses[obj]
        for n in torch.unique(counts[keep]).tolist():
            yield torch.nonzero(keep & (counts == n))[:, 0], int(n)

    def symmetric_truths(r: torch.Tensor, n: int):
        """``T_gt T^S_k`` of objects ``r``: (len(r), n, 3, 3), (len(r), n, 3)."""
        S = targets.symmetries[r, :n].to(targets.R.dtype)
        R = targets.R[r, None]
        return R @ S[..., :3, :3], (R @ S[..., :3, 3, None])[..., 0] + targets.t[r, None]

    def slots(used: torch.Tensor) -> torch.Tensor:
        """The slots whose loss is computed: ``used``, or every slot with ``every_slot``."""
        return torch.ones_like(used) if every_slot else used

    # Patch losses, Eqs. (2)-(3), summed over the real patches.
    flip = (targets.axis_flip if targets.axis_flip is not None
            else torch.zeros_like(continuous))
    reversible = continuous & flip
    index = slots(batch.patch_mask).nonzero(as_tuple=True)
    owner, slot = index
    flat = output.patch_t.new_zeros(len(owner))
    for i, n in pose_buckets(owner, torch.ones_like(owner, dtype=torch.bool)):
        r, s = owner[i], slot[i]
        R_k, t_k = symmetric_truths(r, n)
        cost_fn = partial(_patch_cost, points=targets.patch_points[r, s, None, None],
                          point=targets.patch_point[r, s, None, None],
                          direction=targets.patch_dir[r, s, None, None],
                          radius=targets.patch_radius[r, s, None, None],
                          cylinder=(targets.patch_kind[r, s] == PATCH_CYLINDER)[:, None, None],
                          distance=patch_distance,
                          side_weight=None if patch_side_weight == 0 else
                          patch_side_weight * (~reversible[r]).to(targets.R.dtype)[:, None, None])
        flat = flat.index_put((i,), _symmetric_loss(
            cost_fn, output.patch_quat[r, s, :n], output.patch_t[r, s, :n], R_k, t_k,
            n_poses[r], symmetric))
    # Adam steps every parameter that has a gradient, zeros included (its moments, the weight
    # decay): as when every slot was computed, each head's outputs get one, zeros where unused.
    per_patch = (output.patch_t.new_zeros(B, P).index_put(index, flat)
                 + _zero_from(output.patch_quat, output.patch_t))
    patch = torch.where(batch.patch_mask, per_patch, 0.0).sum(dim=1)       # (B,)

    parts = {"patch": patch.mean()}
    if patch_only:
        return parts["patch"], {**parts, "group": patch.new_zeros(()),
                                "context": patch.new_zeros(()), "object": patch.new_zeros(())}

    model_pts = targets.model_points.to(targets.R.dtype)
    posed = transform(targets.R, targets.t, model_pts)                     # (B, N_m, 3)
    axis_c = transform(targets.R, targets.t, targets.axis_point[:, None])[:, 0]     # (B, 3)
    axis_a = (targets.R @ targets.axis_dir[..., None])[..., 0]

    def object_level(quat, t, axis_point, axis_dir, used):
        """Group-level loss of heads with predictions ``(B, *lead, ...)`` where ``used
        (B, *lead)`` (or every slot), 0 elsewhere: (B, *lead). The pose head's outputs are
        differentiated (zeros where unused) when the batch holds a discrete or asymmetric
        object, the axis head's when it holds a continuous one, as with every slot."""
        served = ((quat, t) if bool((~continuous).any()) else ()) + (
            (axis_point, axis_dir) if bool(continuous.any()) else ())
        index = slots(used).nonzero(as_tuple=True)
        obj = index[0]
        quat, t, axis_point, axis_dir = (x[index] for x in (quat, t, axis_point, axis_dir))
        loss = t.new_zeros(len(obj))
        for i, n in pose_buckets(obj, ~continuous[obj]):
            r = obj[i]
            R_k, t_k = symmetric_truths(r, n)
            cost_fn = partial(point_to_point, model_points=model_pts[r, None, None])
            loss = loss.index_put((i,), _symmetric_loss(
                cost_fn, quat[i, :n], t[i, :n], R_k, t_k, n_poses[r], symmetric))
        i = torch.nonzero(continuous[obj])[:, 0]
        if len(i):
            r = obj[i]
            c, a, pts = axis_c[r], axis_a[r], posed[r]
            rot = axis_rotation_loss(axis_point[i], axis_dir[i], c, a, pts, n_angles)
            f = torch.nonzero(flip[r])[:, 0]
            if len(f):
                # Eq. (8) is signed: a rotation about -a is the inverse one. For an object
                # whose symmetries reverse the axis, -a is as right as a: take the better.
                reversed_ = axis_rotation_loss(axis_point[i[f]], -axis_dir[i[f]], c[f], a[f],
                                               pts[f], n_angles)
                rot = rot.index_put((f,), torch.minimum(rot[f], reversed_))
            if axis_center_weight:
                rot = rot + axis_center_weight * safe_norm(axis_point[i] - c)
            loss = loss.index_put((i,), rot)
        return loss.new_zeros(used.shape).index_put(index, loss) + _zero_from(*served)

    routed = output.route
    use_group = batch.group_mask & (routed == ROUTE_GROUP)[:, None]
    use_context = output.has_context if fallbacks_on_all else routed == ROUTE_CONTEXT
    use_object = torch.ones_like(use_context) if fallbacks_on_all else routed == ROUTE_OBJECT
    per_group = object_level(output.group_quat, output.group_t, output.group_axis_point,
                             output.group_axis_dir, use_group)
    group = torch.where(use_group, per_group, 0.0).sum(dim=1)
    context = object_level(output.context_quat, output.context_t, output.context_axis_point,
                           output.context_axis_dir, use_context)
    obj = object_level(output.object_quat, output.object_t, output.object_axis_point,
                       output.object_axis_dir, use_object)
    context = torch.where(use_context, context, 0.0)
    obj = torch.where(use_object, obj, 0.0)
    # The paper's sums: N_model points per group-level term against n_patch per patch term.
    weight = (targets.model_points.shape[1] / targets.patch_points.shape[2]
              if balance == "paper" else 1.0)
    parts.update(group=weight * group.mean(), context=weight * context.mean(),
                 object=weight * obj.mean())
    total = parts["group"] + parts["patch"] + parts["context"] + parts["object"]
    return total, parts


def dense_point_loss(output: NetworkOutput, batch: PatchBatch, targets: PoseTargets
                     ) -> torch.Tensor:
    """The paper's PointNet++ baseline loss, "dense-pixel loss" of DenseFusion (Wang et al.
    2019), on the object head's first hypothesis, per object.

    Per object, the mean over its model points of the distance between the point under the
    predicted pose and, for an asymmetric object, the same point under the true pose (ADD);
    for a symmetric one (discrete or continuous), the *closest* model point under the true
    pose (DenseFusion's symmetric loss, ADI-like). No hypotheses, no assignment, no axis:
    the baseline knows only whether the object is symmetric.

    Returns:
        (B,) metres.
    """
    targets.check(batch)
    model_pts = targets.model_points.to(targets.R.dtype)
    R = quaternion_to_matrix(output.object_quat[:, 0])
    predicted = transform(R, output.object_t[:, 0], model_pts)                 # (B, N, 3)
    true = transform(targets.R, targets.t, model_pts)
    per_point = safe_norm(predicted - true)                                     # (B, N)
    closest = torch.cdist(predicted, true, compute_mode="donot_use_mm_for_euclid_dist"
                          ).min(dim=-1).values                                  # (B, N)
    symmetric = (batch.sym_class != SYM_NONE)[:, None]
    return torch.where(symmetric, closest, per_point).mean(dim=-1)
