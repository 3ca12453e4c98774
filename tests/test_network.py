"""StablePoseNet on synthetic boxes and cylinders: shapes, masking, routes, losses, overfit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from stablepose.geometry import matrix_to_quat, random_rotation, rotation_about_axis
from stablepose.losses import (
    PATCH_CYLINDER,
    PATCH_PLANE,
    PoseTargets,
    dense_point_loss,
    stablepose_loss,
)
from stablepose.model import (
    ROUTE_CONTEXT,
    ROUTE_GROUP,
    ROUTE_OBJECT,
    SYM_CONTINUOUS,
    SYM_DISCRETE,
    SYM_NONE,
    NetworkOutput,
    PatchBatch,
    StablePoseNet,
    get_profile,
    matrix_to_quaternion,
    quaternion_to_matrix,
    rotation_6d_to_matrix,
)
from stablepose.model.pointnet2 import SetAbstraction, SharedMLP, fold_batch_norm
from stablepose.model.relation import RelationNetwork

EXTENT = np.array([0.04, 0.03, 0.02])      # box half extents, metres
RADIUS, HALF_H = 0.03, 0.04                # cylinder along model z
CYL_ANGLES = 20
PROFILE = get_profile("tiny", max_symmetries=3)
BOX_SYMMETRIES = [np.eye(3)] + [rotation_about_axis(np.eye(3)[i], np.pi) for i in range(3)]


pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _face(axis: int, sign: float, n: int, rng) -> tuple[np.ndarray, dict]:
    uv = rng.uniform(-1, 1, (n, 3)) * EXTENT
    uv[:, axis] = sign * EXTENT[axis]
    normal = np.zeros(3)
    normal[axis] = sign
    return uv, {"kind": PATCH_PLANE, "dir": normal}


def _cylinder_patch(part: str, n: int, rng) -> tuple[np.ndarray, dict]:
    if part == "top":
        r, phi = RADIUS * np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
        pts = np.c_[r * np.cos(phi), r * np.sin(phi), np.full(n, HALF_H)]
        return pts, {"kind": PATCH_PLANE, "dir": np.array([0.0, 0.0, 1.0])}
    lo = 0.0 if part == "side0" else np.pi
    phi, z = rng.uniform(lo, lo + np.pi, n), rng.uniform(-HALF_H, HALF_H, n)
    pts = np.c_[RADIUS * np.cos(phi), RADIUS * np.sin(phi), z]
    return pts, {"kind": PATCH_CYLINDER, "dir": np.array([0.0, 0.0, 1.0])}


def _cylinder_model(n: int, n_angles: int = CYL_ANGLES) -> np.ndarray:
    """Model points on rings of ``n_angles`` evenly spaced angles: a sample that a turn by a
    multiple of ``2 pi / n_angles`` maps onto itself, so the axis loss is exactly invariant."""
    phi = np.arange(n_angles) * 2 * np.pi / n_angles
    z = np.linspace(-HALF_H, HALF_H, n // n_angles)
    ring = np.c_[RADIUS * np.cos(phi), RADIUS * np.sin(phi), np.zeros(n_angles)]
    return (ring[None] + np.c_[np.zeros((len(z), 2)), z][:, None]).reshape(-1, 3)


# (symmetry class, patches, groups): one object per route and symmetry class.
OBJECTS = [
    (SYM_NONE, [("x", 1), ("y", 1), ("z", 1)], [(0, 1, 2)]),
    (SYM_DISCRETE, [("x", 1), ("y", 1), ("z", 1), ("x", -1)], [(0, 1, 2), (1, 2, 3)]),
    (SYM_CONTINUOUS, ["top", "side0", "side1"], [(0, 1, 2)]),
    (SYM_NONE, [("x", 1), ("z", 1)], []),
    (SYM_NONE, [("x", 1), ("y", -1), ("z", 1)], []),
]


def make_batch(seed: int = 0, objects=OBJECTS, profile=PROFILE):
    """A PatchBatch and its PoseTargets, noise-free, float32 (what the collate must build)."""
    rng = np.random.default_rng(seed)
    B, P, G = len(objects), max(len(o[1]) for o in objects), max(1, max(len(o[2]) for o in objects))
    n, n_l, H = profile.n_patch_points, profile.n_loss_points, len(BOX_SYMMETRIES)
    f = dict(patch_points=np.zeros((B, P, n, 3)), patch_mask=np.zeros((B, P), bool),
             object_points=np.zeros((B, profile.n_object_points, 3)),
             groups=np.zeros((B, G, 3), np.int64), group_mask=np.zeros((B, G), bool),
             sym_class=np.zeros(B, np.int64), n_poses=np.ones(B, np.int64))
    tg = dict(R=np.zeros((B, 3, 3)), t=np.zeros((B, 3)),
              model_points=np.zeros((B, profile.n_model_points, 3)),
              symmetries=np.tile(np.eye(4), (B, H, 1, 1)), axis_point=np.zeros((B, 3)),
              axis_dir=np.zeros((B, 3)), patch_points=np.zeros((B, P, n_l, 3)),
              patch_kind=np.zeros((B, P), np.int64), patch_point=np.zeros((B, P, 3)),
              patch_dir=np.zeros((B, P, 3)), patch_radius=np.zeros((B, P)))
    for b, (sym, patches, groups) in enumerate(objects):
        R, t = random_rotation(rng), rng.uniform(-0.05, 0.05, 3) + [0, 0, 0.6]
        tg["R"][b], tg["t"][b] = R, t
        cyl = sym == SYM_CONTINUOUS
        if cyl:
            tg["model_points"][b] = _cylinder_model(profile.n_model_points)
        else:
            model = np.concatenate([_face(a, s, 100, rng)[0] for a in range(3) for s in (1, -1)])
            tg["model_points"][b] = model[rng.choice(len(model), profile.n_model_points)]
        observed = []
        for i, spec in enumerate(patches):
            pts, geo = (_cylinder_patch(spec, n + n_l, rng) if cyl
                        else _face("xyz".index(spec[0]), spec[1], n + n_l, rng))
            cam = pts @ R.T + t
            f["patch_points"][b, i], tg["patch_points"][b, i] = cam[:n], cam[n:]
            f["patch_mask"][b, i] = True
            observed.append(cam[:n])
            tg["patch_kind"][b, i], tg["patch_dir"][b, i] = geo["kind"], R @ geo["dir"]
            on_axis = geo["kind"] == PATCH_CYLINDER
            tg["patch_point"][b, i] = t if on_axis else cam[n:].mean(0)
            tg["patch_radius"][b, i] = RADIUS if on_axis else 0.0
        cloud = np.concatenate(observed)
        f["object_points"][b] = cloud[rng.choice(len(cloud), profile.n_object_points)]
        if groups:
            f["groups"][b, :len(groups)], f["group_mask"][b, :len(groups)] = groups, True
        f["sym_class"][b] = sym
        if sym == SYM_DISCRETE:
            f["n_poses"][b] = H
            tg["symmetries"][b, :, :3, :3] = BOX_SYMMETRIES
        if cyl:
            tg["axis_dir"][b] = [0.0, 0.0, 1.0]

    def tensor(x):
        return torch.from_numpy(x).float() if x.dtype == np.float64 else torch.from_numpy(x)

    batch = PatchBatch(**{k: tensor(v) for k, v in f.items()})
    return batch, PoseTargets(**{k: tensor(v) for k, v in tg.items()})


def _truth_output(batch: PatchBatch, targets: PoseTargets) -> NetworkOutput:
    """A NetworkOutput that predicts the ground truth everywhere (slot k = T_gt T^S_k)."""
    B, P = batch.patch_mask.shape
    G, H = batch.groups.shape[1], PROFILE.n_hypotheses
    S = targets.symmetries.double()
    R_k = targets.R.double()[:, None] @ S[..., :3, :3]
    t_k = (targets.R.double()[:, None] @ S[..., :3, 3, None])[..., 0] + targets.t.double()[:, None]
    quat = torch.from_numpy(matrix_to_quat(R_k.numpy())).float()[:, :H]
    t_k = t_k.float()[:, :H]
    axis_p = targets.t + (targets.R @ targets.axis_point[..., None])[..., 0]
    axis_d = (targets.R @ targets.axis_dir[..., None])[..., 0]
    leaf = [quat[:, None].expand(B, G, H, 4), t_k[:, None].expand(B, G, H, 3),
            quat[:, None].expand(B, P, H, 4), t_k[:, None].expand(B, P, H, 3)]
    leaf = [x.clone().requires_grad_(True) for x in leaf]
    return NetworkOutput(
        center=batch.object_points.mean(1), group_quat=leaf[0], group_t=leaf[1],
        group_axis_point=axis_p[:, None].expand(B, G, 3),
        group_axis_dir=axis_d[:, None].expand(B, G, 3),
        patch_quat=leaf[2], patch_t=leaf[3], context_quat=quat, context_t=t_k,
        context_axis_point=axis_p, context_axis_dir=axis_d, object_quat=quat, object_t=t_k,
        object_axis_point=axis_p, object_axis_dir=axis_d, route=batch.route(),
        has_context=batch.patch_mask.sum(1) >= 2)


@pytest.fixture(scope="module")
def data():
    return make_batch()


def test_output_shapes_routes_and_unit_quaternions(data):
    batch, _ = data
    torch.manual_seed(0)
    out = StablePoseNet(PROFILE).eval()(batch)
    B, P = batch.patch_mask.shape
    G, H = batch.groups.shape[1], PROFILE.n_hypotheses
    assert out.group_quat.shape == (B, G, H, 4) and out.group_t.shape == (B, G, H, 3)
    assert out.patch_quat.shape == (B, P, H, 4) and out.group_axis_dir.shape == (B, G, 3)
    assert out.context_quat.shape == (B, H, 4) and out.object_axis_point.shape == (B, 3)
    assert out.route.tolist() == [ROUTE_GROUP] * 3 + [ROUTE_OBJECT, ROUTE_CONTEXT]
    assert out.has_context.tolist() == [True] * 5
    torch.testing.assert_close(out.group_quat.norm(dim=-1), torch.ones(B, G, H))
    torch.testing.assert_close(out.group_axis_dir.norm(dim=-1), torch.ones(B, G))
    # Translations are offsets from the object points' mean: near it at initialisation.
    assert (out.group_t - out.center[:, None, None]).abs().max() < 0.05


def test_padding_does_not_change_predictions(data):
    batch, _ = data
    torch.manual_seed(0)
    net = StablePoseNet(PROFILE).eval()
    full = net(batch)
    alone = PatchBatch(batch.patch_points[:1, :3], batch.patch_mask[:1, :3],
                       batch.object_points[:1], batch.groups[:1, :1], batch.group_mask[:1, :1],
                       batch.sym_class[:1], batch.n_poses[:1])
    one = net(alone)
    torch.testing.assert_close(one.group_quat[0, 0], full.group_quat[0, 0])
    torch.testing.assert_close(one.patch_t[0], full.patch_t[0, :3])
    torch.testing.assert_close(one.context_t[0], full.context_t[0])


def _float64(record):
    return replace(record, **{f: v.double() for f, v in vars(record).items()
                              if isinstance(v, torch.Tensor) and v.is_floating_point()})


def test_set_abstraction_reference_path_gives_the_same_loss_and_gradients(data):
    # The training step of benchmarks/bench_train.py's two paths, in float64 (in float32 the
    # two roundings may flip near-ties of the max-pools).
    batch, targets = (_float64(x) for x in data)
    torch.manual_seed(0)
    net = StablePoseNet(PROFILE).double()
    results = []
    for reference in (True, False):
        for module in net.modules():
            if isinstance(module, SetAbstraction):
                module.reference_path = reference
        net.zero_grad()
        total, _ = stablepose_loss(net(batch), batch, targets)
        total.backward()
        results.append([total.detach(), *(p.grad for p in net.parameters())])
    assert all(g is not None for g in results[1])
    assert results[0][0] > 0.01
    for reference, fast in zip(*results, strict=True):
        torch.testing.assert_close(fast, reference, rtol=1e-9, atol=1e-12)


def test_folded_batch_norm_gives_the_networks_outputs(data):
    """``fold_batch_norm`` (the estimator's inference copy): every output of the eval-mode
    network, in float64, on both set-abstraction paths, with BatchNorm statistics and affine
    parameters far from their initial values; the original is left as it was, the global
    random generator too, and a module in training mode is refused."""
    batch = _float64(data[0])
    torch.manual_seed(0)
    net = StablePoseNet(PROFILE).double()
    gen = torch.Generator().manual_seed(1)
    for norm in (m for m in net.modules() if isinstance(m, torch.nn.BatchNorm1d)):
        c = norm.num_features
        norm.running_mean.copy_(torch.randn(c, generator=gen, dtype=torch.float64))
        norm.running_var.copy_(torch.rand(c, generator=gen, dtype=torch.float64) + 0.1)
        norm.weight.data.copy_(torch.randn(c, generator=gen, dtype=torch.float64))
        norm.bias.data.copy_(torch.randn(c, generator=gen, dtype=torch.float64))
    net.eval()
    folded = fold_batch_norm(net)
    assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in folded.modules())
    assert any(isinstance(m, torch.nn.BatchNorm1d) for m in net.modules())
    for reference in (False, True):
        for module in (*net.modules(), *folded.modules()):
            if isinstance(module, SetAbstraction):
                module.reference_path = reference
        with torch.no_grad():
            expected, found = net(batch), folded(batch)
        for name, value in vars(expected).items():
            torch.testing.assert_close(getattr(found, name), value, rtol=1e-9, atol=1e-11)
    with pytest.raises(ValueError, match="eval mode"):
        SharedMLP(3, (8,)).train().fold()
    torch.manual_seed(3)
    drawn = torch.rand(3)
    torch.manual_seed(3)
    fold_batch_norm(net)                          # draws nothing from the global generator
    torch.testing.assert_close(torch.rand(3), drawn)


@pytest.mark.parametrize("objects", [OBJECTS, [OBJECTS[2], OBJECTS[3]]],
                         ids=["every route", "no group or context term of a box"])
@pytest.mark.parametrize("fallbacks_on_all", [False, True])
def test_loss_of_the_used_terms_equals_every_slot_masked(objects, fallbacks_on_all):
    # stablepose_loss computes the terms it sums; every_slot (the earlier path of
    # benchmarks/bench_train.py) computes every slot, then masks. The same loss and parameter
    # gradients, and the same parameters without one: Adam steps a zero gradient (moments,
    # weight decay) but skips a missing one. In the second batch the box is routed to the
    # object head, so without fallbacks_on_all no group or context term reads a pose head.
    batch, targets = make_batch(objects=objects)
    torch.manual_seed(0)
    net = StablePoseNet(PROFILE)
    results = []
    for every_slot in (True, False):
        net.zero_grad(set_to_none=True)
        total, parts = stablepose_loss(net(batch), batch, targets, every_slot=every_slot,
                                       fallbacks_on_all=fallbacks_on_all)
        total.backward()
        results.append([total.detach(), *parts.values(), *(p.grad for p in net.parameters())])
    assert [g is None for g in results[1]] == [g is None for g in results[0]]
    assert results[0][0] > 0.01
    for used, every in zip(*results, strict=True):
        if every is not None:
            torch.testing.assert_close(used, every, rtol=1e-6, atol=1e-9)


def test_loss_zero_at_truth_with_finite_gradients(data):
    batch, targets = data
    out = _truth_output(batch, targets)
    total, parts = stablepose_loss(out, batch, targets)
    assert total.item() < 1e-5, {k: v.item() for k, v in parts.items()}
    total.backward()
    for x in (out.group_quat, out.group_t, out.patch_quat, out.patch_t):
        assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("symmetric", ["all", "best"])
def test_loss_invariant_to_symmetric_ground_truth(data, symmetric):
    batch, targets = data
    torch.manual_seed(1)
    with torch.no_grad():
        out = StablePoseNet(PROFILE).eval()(batch)
        base, _ = stablepose_loss(out, batch, targets, symmetric=symmetric)
        # The discrete box (object 1) under a symmetric pose, the cylinder (object 2) turned
        # about its axis: the same object, so the same loss.
        R, t = targets.R.clone(), targets.t.clone()
        R[1] = R[1] @ torch.from_numpy(BOX_SYMMETRIES[2]).float()
        turn = 7 * 2 * np.pi / CYL_ANGLES
        R[2] = R[2] @ torch.from_numpy(rotation_about_axis([0, 0, 1], turn)).float()
        moved = PoseTargets(**{**targets.__dict__, "R": R, "t": t})
        again, _ = stablepose_loss(out, batch, moved, symmetric=symmetric)
        assert float(base) > 1e-3
        torch.testing.assert_close(again, base, rtol=1e-4, atol=1e-6)
        # A non-symmetric change of the truth does change it.
        R[1] = R[1] @ torch.from_numpy(rotation_about_axis([0, 0, 1], 0.5)).float()
        other, _ = stablepose_loss(out, batch, PoseTargets(**{**moved.__dict__, "R": R}),
                                   symmetric=symmetric)
        assert abs(float(other) - float(base)) > 1e-4


def test_warmup_and_routing_options(data):
    batch, targets = data
    torch.manual_seed(2)
    with torch.no_grad():
        out = StablePoseNet(PROFILE).eval()(batch)
        total, parts = stablepose_loss(out, batch, targets, patch_only=True)
        assert float(total) == float(parts["patch"]) > 0 and float(parts["group"]) == 0
        _, routed = stablepose_loss(out, batch, targets)       # the paper's reading
        _, everywhere = stablepose_loss(out, batch, targets, fallbacks_on_all=True)
        assert 0 < float(routed["object"]) < float(everywhere["object"])
        assert float(routed["group"]) == pytest.approx(float(everywhere["group"]))
        # The optional centre term only adds to the continuous object's group-level terms.
        _, centred = stablepose_loss(out, batch, targets, axis_center_weight=1.0)
        assert float(centred["group"]) > float(routed["group"])
        assert float(centred["patch"]) == float(routed["patch"])
        # The paper's sums over 100 model points (this profile) and 32 points per patch:
        # the group-level terms weigh 100 / 32 times their means, the patch terms their means.
        _, means = stablepose_loss(out, batch, targets, balance="mean")
        for part in ("group", "context", "object"):
            assert float(routed[part]) == pytest.approx(100 / 32 * float(means[part]), rel=1e-6)
        assert float(routed["patch"]) == float(means["patch"])
        with pytest.raises(ValueError, match="balance"):
            stablepose_loss(out, batch, targets, balance="sum")
        with pytest.raises(ValueError, match="symmetric"):
            stablepose_loss(out, batch, targets, symmetric="first")
        with pytest.raises(ValueError, match="targets.patch_kind"):
            stablepose_loss(out, batch, PoseTargets(**{**targets.__dict__,
                                                       "patch_kind": targets.patch_kind[:, :2]}))


def test_dense_point_loss_is_add_for_asymmetric_and_closest_point_for_symmetric(data):
    """The paper's PointNet++ baseline loss (DenseFusion's): zero at the truth; a pose turned
    by one of the object's symmetries costs nothing for a symmetric object (closest points),
    while for an asymmetric one the same turn costs its ADD."""
    batch, targets = data
    truth = _truth_output(batch, targets)
    assert float(dense_point_loss(truth, batch, targets).abs().max()) < 1e-6
    # Every object's pose replaced by its box-symmetric equivalent (slot 1 of the box).
    half = torch.from_numpy(rotation_about_axis([1.0, 0, 0], np.pi)).float()
    R = targets.R @ half
    turned = replace(truth, object_quat=torch.from_numpy(matrix_to_quat(R.double().numpy()))
                     .float()[:, None].expand_as(truth.object_quat).clone(),
                     object_t=targets.t[:, None].expand_as(truth.object_t).clone())
    per_object = dense_point_loss(turned, batch, targets).tolist()
    pts = targets.model_points
    add = (pts @ half.T - pts).norm(dim=-1).mean(dim=-1)
    for b, loss in enumerate(per_object):
        if int(batch.sym_class[b]) == SYM_NONE:
            assert loss == pytest.approx(float(add[b]), rel=1e-4) and loss > 0.01
        elif int(batch.sym_class[b]) == SYM_DISCRETE:
            # The box's half turn about x is one of its symmetries: only the spacing of the
            # random model points is left (about 8 mm), against the turn's ADD.
            assert loss < 0.25 * float(add[b])


def _fit(net, batch, targets, steps: int) -> list[float]:
    """Adam (lr 3e-3) on one batch for ``steps`` steps; the loss before each step."""
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    history = []
    for _ in range(steps):
        opt.zero_grad()
        loss, _ = stablepose_loss(net(batch), batch, targets)
        loss.backward()
        opt.step()
        history.append(loss.item())
    return history


def test_single_batch_overfits():
    batch, targets = make_batch(seed=3)
    torch.manual_seed(0)
    net = StablePoseNet(PROFILE).train()
    history = _fit(net, batch, targets, 150)
    assert all(np.isfinite(history))
    assert history[-1] < history[0] / 10, history[::10]


def test_bad_input():
    batch, _ = make_batch(objects=OBJECTS[:2])
    kw = {k: getattr(batch, k) for k in ("patch_points", "patch_mask", "object_points", "groups",
                                          "group_mask", "sym_class", "n_poses")}
    with pytest.raises(ValueError, match="patch_mask"):
        PatchBatch(**{**kw, "patch_mask": kw["patch_mask"][:, :2]})
    bad_groups = kw["groups"].clone()
    bad_groups[0, 0] = torch.tensor([0, 1, 3])          # patch 3 of object 0 is padding
    with pytest.raises(ValueError, match="distinct real patches"):
        PatchBatch(**{**kw, "groups": bad_groups})
    with pytest.raises(ValueError, match="n_poses"):
        PatchBatch(**{**kw, "n_poses": torch.tensor([2, 4])})
    with pytest.raises(ValueError, match="object_points: expected dtype"):
        StablePoseNet(PROFILE)(PatchBatch(**{**kw, "patch_points": kw["patch_points"].float(),
                                             "object_points": kw["object_points"].double()}))
    with pytest.raises(ValueError, match="max_symmetries"):
        StablePoseNet(get_profile("tiny", max_symmetries=1))(batch)


def _with_group_size(batch, k):
    """The batch with one k-patch group (its first k patches) per object that has k."""
    n_patches = batch.patch_mask.sum(dim=1)
    groups = torch.arange(k).clamp(max=batch.patch_mask.shape[1] - 1).expand(len(n_patches), 1, k)
    return replace(batch, groups=groups.contiguous(), group_mask=(n_patches >= k)[:, None],
                   group_weights=None)


def test_group_size_and_context_switch():
    """k-patch groups (the paper's ablation) and the no-context ablation."""
    batch, _ = make_batch()
    for k in (1, 2, 5):
        kb = _with_group_size(batch, k)
        out = StablePoseNet(PROFILE, group_size=k).eval()(kb)
        assert out.group_quat.shape[:2] == kb.group_mask.shape
        # Object 3 has two patches: its 1- and 2-patch groups are used (the group head), not
        # the "fewer than three patches" object fallback; the 5-patch groups need 3 patches.
        expected = {1: [ROUTE_GROUP] * 5, 2: [ROUTE_GROUP] * 5,
                    5: [ROUTE_CONTEXT] * 3 + [ROUTE_OBJECT, ROUTE_CONTEXT]}[k]
        assert out.route.tolist() == expected
    with pytest.raises(ValueError, match="3-patch groups"):
        StablePoseNet(PROFILE, group_size=3)(_with_group_size(batch, 2))
    torch.manual_seed(0)
    plain = StablePoseNet(PROFILE).eval()
    torch.manual_seed(0)
    no_ctx = StablePoseNet(PROFILE, use_context=False).eval()
    assert not torch.allclose(plain(batch).group_t, no_ctx(batch).group_t)
    # Without context the context heads see [object feature, zeros]: the object alone.
    out = no_ctx(batch)
    center = batch.object_points.mean(dim=1)
    object_feat = no_ctx.encoder(batch.object_points - center[:, None])
    head_in = torch.cat([object_feat, torch.zeros(len(center), no_ctx.relation.out_channels)], -1)
    torch.testing.assert_close(out.context_quat, no_ctx.context_pose(head_in, center)[0])
    assert not torch.allclose(out.context_quat, plain(batch).context_quat)


def test_axis_loss_ignores_the_axis_sign_only_for_flip_symmetric_objects(data):
    """A reversed predicted axis costs nothing when the object's symmetries reverse its axis
    (axis_flip), and is penalised otherwise (Eq. 8 is signed)."""
    batch, targets = data
    out = _truth_output(batch, targets)
    flipped = replace(out, group_axis_dir=-out.group_axis_dir,
                      context_axis_dir=-out.context_axis_dir, object_axis_dir=-out.object_axis_dir)
    B = batch.batch_size
    plain, _ = stablepose_loss(flipped, batch, targets)
    flip_all = replace(targets, axis_flip=torch.ones(B, dtype=bool))
    with_flip, _ = stablepose_loss(flipped, batch, flip_all)
    assert plain.item() > 1e-3
    assert with_flip.item() < 1e-5
    # Per object: two cylinders, the first axis reversed; only its own axis_flip forgives it.
    two, two_targets = make_batch(objects=[OBJECTS[2], OBJECTS[2]])
    out = _truth_output(two, two_targets)
    sign = torch.tensor([-1.0, 1.0])
    first_reversed = replace(out, group_axis_dir=out.group_axis_dir * sign[:, None, None],
                             context_axis_dir=out.context_axis_dir * sign[:, None],
                             object_axis_dir=out.object_axis_dir * sign[:, None])
    for flips, forgiven in (([True, False], True), ([False, True], False)):
        total, _ = stablepose_loss(first_reversed, two,
                                   replace(two_targets, axis_flip=torch.tensor(flips)))
        assert (total.item() < 1e-5) == forgiven, (flips, total.item())
    with pytest.raises(ValueError, match="axis_flip"):
        replace(targets, axis_flip=torch.ones(B + 1, dtype=bool)).check(batch)


def test_patch_side_weight_spares_objects_whose_symmetry_turns_them_end_over_end():
    """Patch poses turned end over end (a half turn across the symmetry axis) cost the side
    term only where that turn is not one of the object's symmetries (axis_flip False)."""
    two, targets = make_batch(objects=[OBJECTS[2], OBJECTS[2]])
    out = _truth_output(two, targets)
    turned = []
    for b in range(2):
        axis = targets.axis_dir[b].double().numpy()
        across = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        F = rotation_about_axis(across / np.linalg.norm(across), np.pi)
        turned.append(matrix_to_quat(targets.R[b].double().numpy() @ F))
    quat = torch.tensor(np.array(turned), dtype=torch.float32)[:, None, None]
    out = replace(out, patch_quat=quat.expand_as(out.patch_quat).clone())
    for flips, charged in (([True, True], False), ([False, False], True)):
        t = replace(targets, axis_flip=torch.tensor(flips))
        plain = stablepose_loss(out, two, t)[1]["patch"]
        sided = stablepose_loss(out, two, t, patch_side_weight=0.01)[1]["patch"]
        gap = float((sided - plain).detach())
        assert (gap > 1e-3) == charged, (flips, gap)
    with pytest.raises(ValueError, match="patch_side_weight"):
        stablepose_loss(out, two, targets, patch_side_weight=float("nan"))


@pytest.mark.parametrize("channels", [(4,), (7, 4)])
def test_relation_network_matches_the_pairwise_definition(channels):
    """The context is the max over valid ordered pairs i != j of MLP([f_i, f_j]), computed here
    pair by pair; objects with < 2 patches get zeros."""
    torch.manual_seed(0)
    relation = RelationNetwork(5, channels)
    features = torch.randn(3, 4, 5)
    mask = torch.tensor([[True, True, True, False], [True, False, False, False],
                         [True, True, True, True]])
    context, has_pairs = relation(features, mask)
    assert has_pairs.tolist() == [True, False, True]
    for b in range(3):
        real = mask[b].nonzero()[:, 0].tolist()
        pairs = [torch.cat([features[b, i], features[b, j]]) for i in real for j in real if i != j]
        expected = (torch.stack([relation.mlp(x) for x in pairs]).amax(dim=0) if pairs
                    else torch.zeros(4))
        torch.testing.assert_close(context[b], expected)


def test_matrix_to_quaternion_inverts_quaternion_to_matrix_at_every_angle():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(500, 4))
    # Include half turns (w = 0) and near-identity rotations, where one formula alone fails.
    q[:50, 0] = 0.0
    q[50:100, 1:] *= 1e-6
    q = q / np.linalg.norm(q, axis=1, keepdims=True) * np.where(q[:, :1] < 0, -1, 1)
    q = torch.from_numpy(q)
    back = matrix_to_quaternion(quaternion_to_matrix(q))
    # q and -q are one rotation; w >= 0 picks one, except at w = 0 (a half turn).
    error = torch.minimum((back - q).abs().amax(-1), (back + q).abs().amax(-1))
    assert error.max() < 1e-12
    assert (back[50:] - q[50:]).abs().max() < 1e-12 and (back[:, 0] >= 0).all()


def test_rotation_6d_gives_rotations_continuous_and_differentiable():
    rng = np.random.default_rng(1)
    d6 = torch.from_numpy(rng.normal(size=(64, 6))).requires_grad_()
    R = rotation_6d_to_matrix(d6)
    eye = torch.eye(3, dtype=R.dtype).expand_as(R)
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(64, dtype=R.dtype))
    # The first two columns of a rotation are its own 6-D code.
    R0 = torch.from_numpy(np.stack([random_rotation(rng) for _ in range(8)]))
    code = torch.cat([R0[..., 0], R0[..., 1]], dim=-1)
    torch.testing.assert_close(rotation_6d_to_matrix(code), R0)
    assert torch.autograd.gradcheck(lambda x: matrix_to_quaternion(rotation_6d_to_matrix(x)),
                                    (d6[:4].detach().requires_grad_(),))


def test_6d_heads_start_at_the_identity_and_learn(data):
    batch, targets = data
    torch.manual_seed(0)
    net = StablePoseNet(PROFILE, rotation="6d").eval()
    out = net(batch)
    identity = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=out.group_quat.dtype)
    assert (out.group_quat - identity).abs().max() < 0.05
    assert (out.object_quat - identity).abs().max() < 0.05
    net.train()
    history = _fit(net, batch, targets, 100)
    assert history[-1] < history[0] / 5, history[::10]
    with pytest.raises(ValueError, match="rotation"):
        StablePoseNet(PROFILE, rotation="euler")


def test_coord_scale_is_a_change_of_unit(data):
    """coord_scale s on metres is the network of radii x s reading coordinates x s."""
    batch, _ = data
    torch.manual_seed(0)
    scaled = StablePoseNet(PROFILE, coord_scale=10.0).eval()
    plain = StablePoseNet(get_profile("tiny", max_symmetries=3)).eval()
    for sa, spec in ((plain.encoder.sa1, PROFILE.sa1), (plain.encoder.sa2, PROFILE.sa2)):
        sa.radii = tuple(10.0 * r for r in spec.radii)
    plain.load_state_dict(scaled.state_dict())
    x = batch.object_points[:2] - batch.object_points[:2].mean(dim=1, keepdim=True)
    torch.testing.assert_close(scaled.encoder(x), plain.encoder(10.0 * x))
    assert scaled.encoder.sa1.radii == tuple(10.0 * r for r in PROFILE.sa1.radii)
    assert not torch.allclose(scaled.encoder(x), plain.encoder(x))
    with pytest.raises(ValueError, match="coord_scale"):
        StablePoseNet(PROFILE, coord_scale=0.0)
