"""Loss properties: zero at the truth, positive away, the invariances each loss promises."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from stablepose.geometry import random_rotation, rotation_about_axis
from stablepose.losses import (
    _patch_cost,
    assign_hypotheses,
    assigned_sum,
    axis_rotation_by_matrices,
    axis_rotation_loss,
    best_of,
    point_to_axis,
    point_to_plane,
    point_to_point,
    safe_norm,
)
from stablepose.model.network import quaternion_to_matrix, safe_normalize

RNG = np.random.default_rng(0)
T64 = dict(dtype=torch.float64)


pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _t(x):
    return torch.as_tensor(np.asarray(x), **T64)


def _pose(rng):
    return _t(random_rotation(rng)), _t(rng.uniform(-0.1, 0.1, 3) + [0, 0, 0.7])


def _compose(R, t, Rs, ts):
    """(R, t) o (Rs, ts): the pose T S for a model-frame motion S."""
    return R @ Rs, R @ ts + t


@pytest.fixture
def plane_case():
    """A model-frame plane z = 0.02, 100 points on it, a true pose, the observed patch."""
    rng = np.random.default_rng(1)
    p_model = np.c_[rng.uniform(-0.03, 0.03, (100, 2)), np.full(100, 0.02)]
    R, t = _pose(rng)
    x = _t(p_model) @ R.T + t
    normal = R @ _t([0.0, 0.0, 1.0])
    return R, t, x, x.mean(0), normal


def test_point_to_point_zero_at_truth_positive_away_and_finite_grad():
    R, t = _pose(RNG)
    pts = _t(RNG.uniform(-0.05, 0.05, (500, 3)))
    t_pred = t.clone().requires_grad_(True)
    q = torch.tensor([1.0, 0, 0, 0], **T64, requires_grad=True)
    loss = point_to_point(R @ quaternion_to_matrix(safe_normalize(q)), t_pred, R, t, pts)
    assert loss.item() == 0.0
    loss.backward()
    assert torch.isfinite(t_pred.grad).all() and torch.isfinite(q.grad).all()
    shift = _t([0.01, 0.0, 0.0])
    assert math.isclose(float(point_to_point(R, t + shift, R, t, pts)), 0.01, rel_tol=1e-9)


def test_safe_norm_zero_and_gradient():
    v = torch.zeros(4, 3, **T64, requires_grad=True)
    n = safe_norm(v)
    n.sum().backward()
    assert torch.equal(n, torch.zeros(4, **T64)) and torch.isfinite(v.grad).all()
    torch.testing.assert_close(safe_norm(_t([[3.0, 4.0, 0.0]])), _t([5.0]))


def test_point_to_plane_invariances(plane_case):
    R, t, x, c, n = plane_case
    assert float(point_to_plane(R, t, R, t, x, c, n)) < 1e-12
    # Model-frame motions that keep the plane z = 0.02: slide in it, rotate about its normal.
    slide = _compose(R, t, torch.eye(3, **T64), _t([0.05, -0.02, 0.0]))
    Rz = _t(rotation_about_axis([0, 0, 1], 0.7))
    spin = _compose(R, t, Rz, _t([0.01, 0.0, 0.0]))
    for Rp, tp in (slide, spin):
        assert float(point_to_plane(Rp, tp, R, t, x, c, n)) < 1e-12
    # Moving along the normal by d costs exactly d; tilting the plane costs something.
    Rp, tp = _compose(R, t, torch.eye(3, **T64), _t([0.0, 0.0, 0.004]))
    assert math.isclose(float(point_to_plane(Rp, tp, R, t, x, c, n)), 0.004, rel_tol=1e-9)
    Rx = _t(rotation_about_axis([1, 0, 0], 0.2))
    Rp, tp = _compose(R, t, Rx, torch.zeros(3, **T64))
    assert float(point_to_plane(Rp, tp, R, t, x, c, n)) > 1e-3


def test_rms_patch_distance_keeps_the_tilt_gradient_that_abs_loses(plane_case):
    """Same zeros as the paper's absolute distances; but while the plane lies off by more than
    the tilt moves the points, only the root mean square still says which way to tilt."""
    R, t, x, c, n = plane_case
    for distance in ("abs", "rms"):
        assert float(point_to_plane(R, t, R, t, x, c, n, distance)) < 1e-12
    offset, tilt = 0.01, 0.2                        # 10 mm off; the points move <= 8.5 mm
    Rp, tp = _compose(R, t, torch.eye(3, **T64), _t([0.0, 0.0, offset]))
    signed = offset + torch.zeros(100, **T64)
    assert math.isclose(float(point_to_plane(Rp, tp, R, t, x, c, n, "rms")),
                        float(signed.pow(2).mean().sqrt()), rel_tol=1e-9)
    # The predicted pose maps the patch back tilted about the model x axis through the patch
    # centre and lifted by `offset` along the normal; differentiated at `tilt`.
    centre_m = (c - t) @ R
    gradients = {}
    for distance in ("abs", "rms"):
        angle = torch.tensor(tilt, **T64, requires_grad=True)
        Rx = torch.stack([torch.stack([torch.ones((), **T64), torch.zeros((), **T64),
                                       torch.zeros((), **T64)]),
                          torch.stack([torch.zeros((), **T64), angle.cos(), -angle.sin()]),
                          torch.stack([torch.zeros((), **T64), angle.sin(), angle.cos()])])
        back = Rx.T @ (centre_m + _t([0.0, 0.0, offset]))   # T_pred = T_gt S, S^-1 as above
        loss = point_to_plane(*_compose(R, t, Rx.T, centre_m - back), R, t, x, c, n, distance)
        gradients[distance] = abs(float(torch.autograd.grad(loss, angle)[0]))
    assert gradients["abs"] < 1e-3 * gradients["rms"]
    assert gradients["rms"] > 1e-3                  # m/rad: of the order tilt * lever^2 / rms
    with pytest.raises(ValueError, match="distance"):
        point_to_plane(R, t, R, t, x, c, n, "squared")


def test_patch_side_weight_charges_a_patch_turned_over_and_nothing_eq2_leaves_free(plane_case):
    R, t, x, c, n = plane_case
    half_turn = _t(rotation_about_axis([1, 0, 0], math.pi))        # maps z = 0.02 to -0.02
    poses = {"truth": (R, t),
             "slide": _compose(R, t, torch.eye(3, **T64), _t([0.05, -0.02, 0.0])),
             "spin": _compose(R, t, _t(rotation_about_axis([0, 0, 1], 0.7)), _t([0.01, 0, 0])),
             "turned over": _compose(R, t, half_turn, _t([0.0, 0.0, 0.04]))}

    def cost(pose, weight):
        return float(_patch_cost(*pose, R, t, x, c, n, torch.zeros((), **T64),
                                 torch.tensor(False), "abs", weight))

    for name, pose in poses.items():
        assert cost(pose, 0.0) < 1e-12, name                       # Eq. (2) sees none of them
        assert cost(pose, 0.01) < 1e-12 or name == "turned over", name
    assert cost(poses["turned over"], 0.01) == pytest.approx(0.02)  # 0.01 m x |n - (-n)|


def test_point_to_axis_invariances():
    rng = np.random.default_rng(2)
    radius, centre_m = 0.03, np.array([0.01, -0.02, 0.0])
    phi, h = rng.uniform(0, np.pi, 100), rng.uniform(-0.04, 0.04, 100)
    p_model = centre_m + np.c_[radius * np.cos(phi), radius * np.sin(phi), h]
    R, t = _pose(rng)
    x = _t(p_model) @ R.T + t
    axis_point, axis_dir = R @ _t(centre_m) + t, R @ _t([0.0, 0.0, 1.0])
    r = _t(radius)

    def loss(Rp, tp):
        return float(point_to_axis(Rp, tp, R, t, x, axis_point, axis_dir, r))

    assert loss(R, t) < 1e-12
    # Slide along the axis; rotate about the axis line (through centre_m).
    Rz = _t(rotation_about_axis([0, 0, 1], 1.1))
    assert loss(*_compose(R, t, torch.eye(3, **T64), _t([0.0, 0.0, 0.03]))) < 1e-12
    assert loss(*_compose(R, t, Rz, _t(centre_m) - Rz @ _t(centre_m))) < 1e-12
    # A sideways shift or a tilt of the axis is penalised.
    assert loss(*_compose(R, t, torch.eye(3, **T64), _t([0.005, 0.0, 0.0]))) > 1e-3
    assert loss(*_compose(R, t, _t(rotation_about_axis([1, 0, 0], 0.3)),
                          torch.zeros(3, **T64))) > 1e-3
    # Finite gradient at the truth.
    tp = t.clone().requires_grad_(True)
    point_to_axis(R, tp, R, t, x, axis_point, axis_dir, r).backward()
    assert torch.isfinite(tp.grad).all()


def test_axis_rotation_loss_equals_rotating_by_matrices():
    rng = np.random.default_rng(4)
    pts = _t(rng.uniform(-0.05, 0.05, (2, 1, 200, 3)) + [0, 0, 0.6])
    c_gt, a_gt = _t([[[0.01, 0.0, 0.6]]]), safe_normalize(_t([[[0.2, 0.1, 1.0]]]))
    raw = _t(rng.normal(size=(2, 4, 3))).requires_grad_(True)
    c = _t(rng.normal(scale=0.02, size=(2, 4, 3)) + [0, 0, 0.6]).requires_grad_(True)
    grads = []
    for fn in (axis_rotation_loss, axis_rotation_by_matrices):
        loss = fn(c, safe_normalize(raw), c_gt, a_gt, pts, 8)
        grads.append((loss, *torch.autograd.grad(loss.sum(), (c, raw))))
    assert grads[0][0].shape == (2, 4) and grads[0][0].min() > 1e-3
    for fast, direct in zip(*grads, strict=True):
        torch.testing.assert_close(fast, direct, rtol=1e-10, atol=1e-13)


def test_axis_rotation_loss():
    rng = np.random.default_rng(3)
    pts = _t(rng.uniform(-0.05, 0.05, (300, 3)) + [0, 0, 0.6])
    c, a = _t([0.01, 0.0, 0.6]), safe_normalize(_t([0.2, 0.1, 1.0]))
    c_pred = c.clone().requires_grad_(True)
    loss = axis_rotation_loss(c_pred, a, c, a, pts)
    assert loss.item() == 0.0
    loss.backward()
    assert torch.isfinite(c_pred.grad).all()
    # The centre may slide along the axis (the loss fixes a line, not a point) ...
    assert float(axis_rotation_loss(c + 0.05 * a, a, c, a, pts)) < 1e-12
    # ... but not across it; a tilted or flipped direction is penalised.
    assert float(axis_rotation_loss(c + _t([0.0, 0.01, 0.0]), a, c, a, pts)) > 1e-3
    tilted = safe_normalize(a + _t([0.1, 0.0, 0.0]))
    assert float(axis_rotation_loss(c, tilted, c, a, pts)) > 1e-3
    assert float(axis_rotation_loss(c, -a, c, a, pts)) > 1e-3
    # Batched: (2, 3) axes against one truth.
    out = axis_rotation_loss(torch.stack([c, c + 0.05 * a]), torch.stack([a, a]), c, a, pts)
    assert out.shape == (2,)


def test_assignment_recovers_permutation_and_best_of():
    rng = np.random.default_rng(4)
    H, n = 5, 4
    R_gt = _t(random_rotation(rng, H))
    t_gt = _t(rng.uniform(-0.1, 0.1, (H, 3)))
    pts = _t(rng.uniform(-0.05, 0.05, (200, 3)))
    perm = np.array([2, 0, 3, 1])
    R_pred = R_gt.clone()
    t_pred = t_gt.clone()
    R_pred[:n], t_pred[:n] = R_gt[perm], t_gt[perm] + 1e-3
    cost = point_to_point(R_pred[:, None], t_pred[:, None], R_gt[None], t_gt[None], pts)
    assert cost.shape == (H, H)
    found = assign_hypotheses(cost, torch.tensor(n))
    assert found[:n].tolist() == perm.tolist() and found[n] == -1
    assert math.isclose(float(assigned_sum(cost, found)), n * 1e-3 * math.sqrt(3), rel_tol=1e-6)
    # "With the best": hypothesis 0 against its closest truth among the first n.
    assert float(best_of(cost, torch.tensor(n))) == float(cost[0, :n].min())
    # Batched over leading axes, and n = 1 is the asymmetric case.
    batched = assign_hypotheses(cost.expand(3, H, H), torch.tensor([n, 1, 2]))
    assert batched.shape == (3, H) and batched[1].tolist() == [0, -1, -1, -1, -1]
