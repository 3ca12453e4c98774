"""StablePoseNet: patch features, inter-patch context, group / patch / symmetry heads.

The network of Section 4.3 of the paper, in four parts:

1. A shared PointNet++ encoder turns each patch cloud and the whole object cloud into an
   F-D feature. A patch's feature is ``[object feature, patch feature]`` (2F, as in the
   authors' release), so it carries both its own geometry and the object it sits in.
2. A relation network over ordered patch pairs, max-pooled, gives the context feature.
3. Heads, each a 3-layer MLP:
   * group pose: input ``[f_i, f_j, f_k, context]`` for the group's patches in the order the
     group lists them. This is the paper's "concatenation of its per-patch geometric
     features and the inter-patch contextual feature"; we keep the concatenation (not a
     symmetric pooling) so the head can tell the three patches apart, which makes the
     result depend on the order: the collate must list each group in one canonical order
     (groups.py's, e.g. ascending patch index), or permute groups at random as augmentation.
   * group axis: same input, a rotation axis (point + unit direction) for objects with a
     continuous symmetry.
   * patch pose: input ``[f_i, context]``, one pose per patch (trained with the
     point-to-plane / point-to-axis losses).
   * the two fallbacks: "object" heads on the object feature alone (fewer than 3 patches:
     the paper's "PointNet++ on the object points", here the shared encoder's object
     feature), and "context" heads on ``[object feature, context]`` (no stable group). The
     paper's context head sees the context alone; every other head here sees the object
     feature (through the patch features). Without it, in a 20-epoch ``cpu`` run the context
     axis head placed continuous objects far worse than the object head did (ADI recall 0.32
     against 0.74 on the 31 such test targets that took the context fallback), so the context
     heads get it too: the context-fallback targets then went from 0.61 to 0.72, all targets
     from 0.73 to 0.78 (``book/reproducing.md``).
4. Symmetry. Every pose head outputs ``H = max_symmetries + 1`` pose hypotheses (fixed
   slots). An object with M discrete symmetries uses the first ``M + 1`` slots and the loss
   matches them to its M + 1 symmetric ground truths by optimal assignment ("back-propagate
   with all"); an asymmetric object is the case M = 0 (slot 0 only), so one head serves
   both. Slots past ``n_poses`` are ignored by the losses and at inference.

Rotations are unit quaternions ``(w, x, y, z)``; translations are predicted as an offset
from ``center``, the mean of the object points. Every pose and axis is in the camera frame,
metres, model-to-camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
from torch import nn

from stablepose.model.pointnet2 import GroupAll, SetAbstraction, SharedMLP, index_points
from stablepose.model.profiles import NetworkProfile, get_profile
from stablepose.model.relation import RelationNetwork

__all__ = [
    "SYM_NONE", "SYM_DISCRETE", "SYM_CONTINUOUS",
    "ROUTE_GROUP", "ROUTE_CONTEXT", "ROUTE_OBJECT",
    "ROTATIONS", "safe_normalize", "quaternion_to_matrix", "matrix_to_quaternion",
    "rotation_6d_to_matrix",
    "PatchBatch", "NetworkOutput", "PointNet2Encoder", "StablePoseNet",
]

SYM_NONE, SYM_DISCRETE, SYM_CONTINUOUS = 0, 1, 2
"""Symmetry classes (``PatchBatch.sym_class``)."""

ROUTE_GROUP, ROUTE_CONTEXT, ROUTE_OBJECT = 0, 1, 2
"""Which prediction is the object's pose: its stable groups, the context fallback (no stable
group), or the object fallback (fewer than 3 patches; see ``PatchBatch.route``)."""


ROTATIONS = ("quat", "6d")
"""How a pose head parameterises its rotations (``StablePoseNet(rotation=...)``): a unit
quaternion, the paper's; or the continuous 6-D representation of Zhou et al. (2019), two
3-vectors made orthonormal by Gram-Schmidt (the kit's option)."""


def safe_normalize(v: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Unit vectors (quaternions, directions) along the last axis of ``v (..., D)``.

    The norm is clamped at ``eps`` so that the gradient stays finite near zero.
    """
    return v / v.norm(dim=-1, keepdim=True).clamp_min(eps)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` from unit quaternions ``(..., 4)`` ``(w, x, y, z)``.

    Same formula as :func:`stablepose.geometry.quat_to_matrix`, batched in torch; the input
    must already be unit length (see :func:`safe_normalize`).
    """
    w, x, y, z = q.unbind(-1)
    R = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1)
    return R.reshape(*q.shape[:-1], 3, 3)


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` from 6-D vectors ``(..., 6)`` (Zhou et al., CVPR 2019).

    The first three numbers give the first column (normalised), the last three the second
    (Gram-Schmidt against the first), their cross product the third. Unlike a quaternion
    (``q`` and ``-q`` are one rotation, so no continuous map covers every rotation once),
    this map is continuous from the rotations' side: a network can regress every rotation
    without a cut.
    """
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = safe_normalize(a1)
    b2 = safe_normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1)
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2)], dim=-1)


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(..., 4)`` ``(w, x, y, z)``, ``w >= 0``, from rotations ``(..., 3, 3)``.

    Shepperd's method: of the four candidate formulas it takes, per rotation, the one whose
    square root argument is largest (at least 1), so the value and its gradient stay finite
    for every angle. The inverse of :func:`quaternion_to_matrix` for unit quaternions.
    """
    m = R
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    # 4 q_i^2 for i = w, x, y, z; each candidate row is q scaled by 4 q_i.
    sq = torch.stack([1 + tr, 1 + 2 * m[..., 0, 0] - tr, 1 + 2 * m[..., 1, 1] - tr,
                      1 + 2 * m[..., 2, 2] - tr], dim=-1)
    a, b, c = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    d, e, f = m[..., 1, 0] + m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] + m[..., 1, 2]
    best = sq.argmax(dim=-1, keepdim=True)                                   # (..., 1)
    root = torch.sqrt(torch.gather(sq, -1, best).clamp_min(1e-12))           # 2 |q_i|
    rows = torch.stack([torch.stack([sq[..., 0], a, b, c], -1),
                        torch.stack([a, sq[..., 1], d, e], -1),
                        torch.stack([b, d, sq[..., 2], f], -1),
                        torch.stack([c, e, f, sq[..., 3]], -1)], dim=-2)      # (..., 4, 4)
    q = torch.gather(rows, -2, best[..., None].expand(*best.shape, 4))[..., 0, :] / root
    return safe_normalize(q * torch.where(q[..., :1] < 0, -1.0, 1.0))


@dataclass
class PatchBatch:
    """Network input for B objects, padded to P patches and G groups.

    Attributes (B objects, P = most patches in the batch, n points per patch, N object
    points, G = most groups in the batch; camera frame, metres):
        patch_points: (B, P, n, 3) float, each patch resampled to n points (with repetition
            when it has fewer); padded patches are ignored (zeros are fine).
        patch_mask: (B, P) bool, True for real patches; real patches come first.
        object_points: (B, N, 3) float, the whole object cloud resampled to N points.
        groups: (B, G, k) long, indices into the P axis of each group's k patches, in
            one canonical order (see the module docstring); padded rows may hold anything
            in ``[0, P)``, e.g. zeros.
        group_mask: (B, G) bool, True for real (stable) groups.
        sym_class: (B,) long, SYM_NONE / SYM_DISCRETE / SYM_CONTINUOUS.
        n_poses: (B,) long, ``M + 1`` for an object with M discrete symmetries, 1 otherwise.
        group_weights: (B, G) float weights of the groups in the pose average at inference
            at inference), or None.
    """

    patch_points: torch.Tensor
    patch_mask: torch.Tensor
    object_points: torch.Tensor
    groups: torch.Tensor
    group_mask: torch.Tensor
    sym_class: torch.Tensor
    n_poses: torch.Tensor
    group_weights: torch.Tensor | None = None

    def __post_init__(self):
        pp = self.patch_points
        if not isinstance(pp, torch.Tensor) or pp.ndim != 4 or pp.shape[-1] != 3:
            raise ValueError(f"patch_points: expected shape (B, P, n, 3), found "
                             f"{tuple(getattr(pp, 'shape', ()))}")
        B, P = pp.shape[:2]
        G = self.groups.shape[1] if self.groups.ndim == 3 else -1
        if P < 1 or G == 0:
            raise ValueError(f"patch_points, groups: expected P >= 1 and G >= 1 (pad with one "
                             f"masked row when no object has any), found P={P}, G={G}")
        expected = {
            "patch_mask": (B, P), "groups": (B, G, self.groups.shape[-1]), "group_mask": (B, G),
            "sym_class": (B,), "n_poses": (B,),
        }
        if self.object_points.ndim != 3 or self.object_points.shape[0] != B \
                or self.object_points.shape[-1] != 3:
            raise ValueError(f"object_points: expected shape ({B}, N, 3), found "
                             f"{tuple(self.object_points.shape)}")
        if self.group_weights is not None:
            expected["group_weights"] = (B, G)
        for name, shape in expected.items():
            found = tuple(getattr(self, name).shape)
            if found != shape or G < 0:
                raise ValueError(f"{name}: expected shape {shape}, found {found}")
        dtypes = {"patch_mask": torch.bool, "group_mask": torch.bool, "groups": torch.long,
                  "sym_class": torch.long, "n_poses": torch.long}
        for name, dtype in dtypes.items():
            found = getattr(self, name).dtype
            if found != dtype:
                raise ValueError(f"{name}: expected dtype {dtype}, found {found}")
        if not torch.equal(self.patch_mask, self.patch_mask.cummin(dim=1).values):
            raise ValueError("patch_mask: real patches must come first (True before False)")
        if ((self.groups < 0) | (self.groups >= P)).any():
            raise ValueError(f"groups: indices must lie in [0, {P}), found "
                             f"{int(self.groups.min())}..{int(self.groups.max())}")
        g = self.groups
        valid_patches = torch.gather(self.patch_mask, 1, g.flatten(1)).view_as(g).all(-1)
        sorted_g = g.sort(dim=-1).values
        distinct = (sorted_g[..., 1:] != sorted_g[..., :-1]).all(-1)
        if (self.group_mask & ~(valid_patches & distinct)).any():
            raise ValueError("groups: every real group needs distinct real patches")
        if ((self.sym_class < 0) | (self.sym_class > 2)).any():
            raise ValueError("sym_class: expected values in {0, 1, 2} (none, discrete, "
                             f"continuous), found {self.sym_class.tolist()}")
        if (self.n_poses < 1).any() or (self.n_poses[self.sym_class != SYM_DISCRETE] != 1).any():
            raise ValueError("n_poses: expected M + 1 >= 1 for discrete objects and 1 for the "
                             f"others, found {self.n_poses.tolist()}")

    @property
    def batch_size(self) -> int:
        return self.patch_points.shape[0]

    def to(self, device) -> PatchBatch:
        """A copy with every tensor on ``device``."""
        return PatchBatch(**{f.name: None if getattr(self, f.name) is None
                             else getattr(self, f.name).to(device) for f in fields(self)})

    def route(self) -> torch.Tensor:
        """(B,) long: the paper's two fallbacks (Implementation details). ROUTE_OBJECT with
        fewer than ``min(k, 3)`` patches (k the group size: the paper's "less than three
        patches" for its triplets and five-patch groups; a one- or two-patch group needs only
        its k patches), else ROUTE_CONTEXT with no group, else ROUTE_GROUP."""
        n_patches = self.patch_mask.sum(dim=1)
        has_group = self.group_mask.any(dim=1)
        route = torch.full_like(n_patches, ROUTE_GROUP)
        route = torch.where(has_group, route, torch.full_like(route, ROUTE_CONTEXT))
        too_few = n_patches < min(self.groups.shape[-1], 3)
        return torch.where(too_few, torch.full_like(route, ROUTE_OBJECT), route)


@dataclass
class NetworkOutput:
    """Everything :class:`StablePoseNet` predicts; camera frame, metres, model-to-camera.

    H = ``profile.n_hypotheses``; slots ``>= n_poses`` of an object are unused. Quaternions
    are unit ``(w, x, y, z)``; axis directions are unit vectors.

    Attributes:
        center: (B, 3) mean of the object points (the origin of every predicted offset).
        group_quat, group_t: (B, G, H, 4), (B, G, H, 3) pose hypotheses per group.
        group_axis_point, group_axis_dir: (B, G, 3) rotation axis per group.
        patch_quat, patch_t: (B, P, H, 4), (B, P, H, 3) pose hypotheses per patch.
        context_quat, context_t, context_axis_point, context_axis_dir: (B, H, 4), (B, H, 3),
            (B, 3), (B, 3) the no-stable-group fallback (from ``[object feature, context]``).
        object_quat, object_t, object_axis_point, object_axis_dir: the same shapes, the
            fewer-than-3-patches fallback (from the object feature).
        route: (B,) long, ROUTE_GROUP / ROUTE_CONTEXT / ROUTE_OBJECT (``PatchBatch.route``).
        has_context: (B,) bool, the object has >= 2 patches, so its context is defined.
    """

    center: torch.Tensor
    group_quat: torch.Tensor
    group_t: torch.Tensor
    group_axis_point: torch.Tensor
    group_axis_dir: torch.Tensor
    patch_quat: torch.Tensor
    patch_t: torch.Tensor
    context_quat: torch.Tensor
    context_t: torch.Tensor
    context_axis_point: torch.Tensor
    context_axis_dir: torch.Tensor
    object_quat: torch.Tensor
    object_t: torch.Tensor
    object_axis_point: torch.Tensor
    object_axis_dir: torch.Tensor
    route: torch.Tensor
    has_context: torch.Tensor


class PointNet2Encoder(nn.Module):
    """Point MLP, two multi-scale set abstractions, group-all: (B, n, 3) -> (B, F).

    ``coord_scale`` multiplies the coordinates (and the radii with them) before the layers
    see them: 1 reads metres, as the profiles' radii are written; 10 reads decimetres. The
    set abstractions and the group-all layer concatenate relative coordinates with features
    of order 1 (after BatchNorm and ReLU), so in metres the coordinates of parts a few
    centimetres across enter their first layer about 100 times weaker than the features.
    """

    def __init__(self, profile: NetworkProfile, coord_scale: float = 1.0):
        super().__init__()
        if not (math.isfinite(coord_scale) and coord_scale > 0):
            raise ValueError(f"coord_scale: expected a finite number > 0, found {coord_scale}")
        self.coord_scale = float(coord_scale)
        self.point_mlp = SharedMLP(3, profile.point_mlp)
        s1, s2 = profile.sa1, profile.sa2
        self.sa1 = SetAbstraction(s1.n_centroids, [r * coord_scale for r in s1.radii], s1.ks,
                                  self.point_mlp.out_channels, s1.mlps)
        self.sa2 = SetAbstraction(s2.n_centroids, [r * coord_scale for r in s2.radii], s2.ks,
                                  self.sa1.out_channels, s2.mlps)
        self.group_all = GroupAll(self.sa2.out_channels, profile.global_mlp)
        self.out_channels = self.group_all.out_channels

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        """Args: xyz (B, n, 3) metres, centred on the object. Returns (B, F)."""
        if self.coord_scale != 1.0:
            xyz = xyz * self.coord_scale
        xyz1, f1 = self.sa1(xyz, self.point_mlp(xyz))
        xyz2, f2 = self.sa2(xyz1, f1)
        return self.group_all(xyz2, f2)


def _mlp3(in_channels: int, hidden: tuple[int, int], out_channels: int) -> nn.Sequential:
    """The paper's three-layer MLP head; the last layer starts small so that initial
    predictions sit near the bias (identity rotation, zero offset)."""
    last = nn.Linear(hidden[1], out_channels)
    with torch.no_grad():
        last.weight.mul_(0.01)
        last.bias.zero_()
    return nn.Sequential(nn.Linear(in_channels, hidden[0]), nn.ReLU(),
                         nn.Linear(hidden[0], hidden[1]), nn.ReLU(), last)


class PoseHead(nn.Module):
    """3-layer MLP -> H hypotheses of (unit quaternion, translation offset).

    ``rotation="6d"`` regresses each rotation as a 6-D vector (:func:`rotation_6d_to_matrix`)
    and returns it as the quaternion of that matrix, so every consumer reads quaternions.
    """

    def __init__(self, in_channels: int, hidden: tuple[int, int], n_hypotheses: int,
                 rotation: str = "quat"):
        super().__init__()
        if rotation not in ROTATIONS:
            raise ValueError(f"rotation: expected one of {ROTATIONS}, found {rotation!r}")
        self.n_hypotheses = n_hypotheses
        self.rotation = rotation
        self.width = 7 if rotation == "quat" else 9
        self.mlp = _mlp3(in_channels, hidden, self.width * n_hypotheses)
        with torch.no_grad():                                        # start at the identity
            bias = self.mlp[-1].bias.view(n_hypotheses, self.width)
            if rotation == "quat":
                bias[:, 0] = 1.0                                     # w = 1
            else:
                bias[:, 0] = bias[:, 4] = 1.0                        # columns e_x, e_y

    def forward(self, x: torch.Tensor, center: torch.Tensor):
        """Args: x (..., C); center (..., 3). Returns quat (..., H, 4), t (..., H, 3)."""
        out = self.mlp(x).view(*x.shape[:-1], self.n_hypotheses, self.width)
        rot, offset = out[..., :-3], out[..., -3:]
        quat = (safe_normalize(rot) if self.rotation == "quat"
                else matrix_to_quaternion(rotation_6d_to_matrix(rot)))
        return quat, center[..., None, :] + offset


class AxisHead(nn.Module):
    """3-layer MLP -> rotation axis (point as an offset from the centre, unit direction)."""

    def __init__(self, in_channels: int, hidden: tuple[int, int]):
        super().__init__()
        self.mlp = _mlp3(in_channels, hidden, 6)
        with torch.no_grad():
            self.mlp[-1].bias[5] = 1.0                                   # start along +z

    def forward(self, x: torch.Tensor, center: torch.Tensor):
        """Args: x (..., C); center (..., 3). Returns point (..., 3), direction (..., 3)."""
        out = self.mlp(x)
        return center + out[..., :3], safe_normalize(out[..., 3:])


class StablePoseNet(nn.Module):
    """The StablePose network (see the module docstring).

    Args:
        profile: a :class:`NetworkProfile` or its name (``"paper"``, ``"cpu"``, ``"tiny"``).
        group_size: patches per group k (the paper: 3; its ablation: 1, 2, 5); the group
            heads take ``k`` concatenated patch features.
        use_context: feed the inter-patch context feature to the group and patch heads.
            ``False`` is the paper's "without context" ablation: the context is replaced by
            zeros, so those heads see patch features only (the context fallback heads then
            see the object feature only).
        rotation: ``"quat"`` (the paper) or ``"6d"`` (see :data:`ROTATIONS`), for every
            pose head.
        coord_scale: factor on the encoder's input coordinates (see
            :class:`PointNet2Encoder`); 1 reads metres.
    """

    def __init__(self, profile: NetworkProfile | str = "cpu", group_size: int = 3,
                 use_context: bool = True, rotation: str = "quat", coord_scale: float = 1.0):
        super().__init__()
        if group_size < 1:
            raise ValueError(f"group_size: expected >= 1, found {group_size}")
        self.profile = get_profile(profile) if isinstance(profile, str) else profile
        self.group_size = int(group_size)
        self.use_context = bool(use_context)
        self.rotation = rotation
        p = self.profile
        self.encoder = PointNet2Encoder(p, coord_scale)
        F = self.encoder.out_channels
        self.relation = RelationNetwork(2 * F, p.relation_mlp)
        C = self.relation.out_channels
        H = p.n_hypotheses
        group_in = 2 * F * self.group_size + C
        self.group_pose = PoseHead(group_in, p.head_hidden, H, rotation)
        self.group_axis = AxisHead(group_in, p.head_hidden)
        self.patch_pose = PoseHead(2 * F + C, p.head_hidden, H, rotation)
        self.context_pose = PoseHead(F + C, p.head_hidden, H, rotation)
        self.context_axis = AxisHead(F + C, p.head_hidden)
        self.object_pose = PoseHead(F, p.head_hidden, H, rotation)
        self.object_axis = AxisHead(F, p.head_hidden)

    def forward(self, batch: PatchBatch) -> NetworkOutput:
        """Predict every head for every object; the losses and inference pick by route."""
        if not isinstance(batch, PatchBatch):
            raise ValueError(f"batch: expected a PatchBatch, found {type(batch).__name__}")
        if int(batch.n_poses.max()) > self.profile.n_hypotheses:
            raise ValueError(f"n_poses: the heads serve at most {self.profile.n_hypotheses} "
                             f"poses (max_symmetries={self.profile.max_symmetries}), found "
                             f"{int(batch.n_poses.max())}; raise the profile's max_symmetries")
        dtype = self.group_pose.mlp[0].weight.dtype
        for name in ("patch_points", "object_points"):
            if getattr(batch, name).dtype != dtype:
                raise ValueError(f"batch.{name}: expected dtype {dtype} (the network's), "
                                 f"found {getattr(batch, name).dtype}")
        B, P, n, _ = batch.patch_points.shape
        center = batch.object_points.mean(dim=1)                               # (B, 3)
        object_feat = self.encoder(batch.object_points - center[:, None])       # (B, F)
        F = object_feat.shape[1]

        # Encode only the real patches, then scatter them back into the padded layout.
        local = batch.patch_points - center[:, None, None]
        patch_feat = object_feat.new_zeros(B, P, F)
        if batch.patch_mask.any():
            patch_feat = patch_feat.index_put((batch.patch_mask,),
                                              self.encoder(local[batch.patch_mask]))
        patch_feat = torch.cat([object_feat[:, None].expand(B, P, F), patch_feat], dim=-1)

        context, has_context = self.relation(patch_feat, batch.patch_mask)     # (B, C)
        if not self.use_context:
            context = torch.zeros_like(context)
        G, k = batch.groups.shape[1:]
        if k != self.group_size:
            raise ValueError(f"groups: the network was built for {self.group_size}-patch "
                             f"groups, found groups of {k}")
        groups = torch.where(batch.group_mask[..., None], batch.groups,
                             torch.zeros_like(batch.groups))
        group_in = torch.cat([index_points(patch_feat, groups).flatten(2),
                              context[:, None].expand(B, G, context.shape[1])], dim=-1)
        patch_in = torch.cat([patch_feat, context[:, None].expand(B, P, context.shape[1])],
                             dim=-1)

        group_quat, group_t = self.group_pose(group_in, center[:, None].expand(B, G, 3))
        group_axis_point, group_axis_dir = self.group_axis(group_in,
                                                           center[:, None].expand(B, G, 3))
        patch_quat, patch_t = self.patch_pose(patch_in, center[:, None].expand(B, P, 3))
        context_in = torch.cat([object_feat, context], dim=-1)
        context_quat, context_t = self.context_pose(context_in, center)
        context_axis_point, context_axis_dir = self.context_axis(context_in, center)
        object_quat, object_t = self.object_pose(object_feat, center)
        object_axis_point, object_axis_dir = self.object_axis(object_feat, center)
        return NetworkOutput(
            center=center, group_quat=group_quat, group_t=group_t,
            group_axis_point=group_axis_point, group_axis_dir=group_axis_dir,
            patch_quat=patch_quat, patch_t=patch_t,
            context_quat=context_quat, context_t=context_t,
            context_axis_point=context_axis_point, context_axis_dir=context_axis_dir,
            object_quat=object_quat, object_t=object_t,
            object_axis_point=object_axis_point, object_axis_dir=object_axis_dir,
            route=batch.route(), has_context=has_context)
