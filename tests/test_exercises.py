"""The exercise checkers pass the solutions and explain plausible wrong answers."""

import itertools
import re

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.special import expit

from stablepose import exercises as ex
from stablepose import geometry, metrics, stability
from stablepose.exercises import ch03_network, ch06_evaluation

# ----------------------------------------------------------------------------- solutions
# The same as in notebooks/exercises/solutions/.


def covariance(points, normals):
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    centred = points - points.mean(axis=0)
    s = np.sqrt(np.mean(np.sum(centred**2, axis=1)))
    a = np.hstack([np.cross(centred / s, n), n])
    return a.T @ a


def score(C):
    lam = np.linalg.eigvalsh(C)
    if lam[0] <= 1e-12 * lam[-1]:
        return 0.0
    return float(expit(-0.05 * (lam[-1] / lam[0] - 200)))


def count_slippable(points, normals):
    lam = np.linalg.eigvalsh(stability.covariance(points, normals))
    return int(np.sum(lam[-1] > 200 * lam))


def stable_triplets(patches):
    moments = stability.PatchMoments.stack(
        [stability.PatchMoments.from_points(p, n) for p, n in patches])
    triplets = np.array(list(itertools.combinations(range(len(patches)), 3)))
    return triplets[stability.group_scores(moments, triplets) > 0.5]


def fit_cylinder(points, normals):
    axis = np.linalg.eigh(normals.T @ normals)[1][:, 0]
    e1 = np.linalg.svd(np.eye(3) - np.outer(axis, axis))[0][:, 0]
    e2 = np.cross(axis, e1)
    c0 = points.mean(axis=0)
    uv = (points - c0) @ np.stack([e1, e2], axis=1)
    A = np.hstack([2 * uv, np.ones((len(uv), 1))])
    (a, b, c), *_ = np.linalg.lstsq(A, np.sum(uv**2, axis=1), rcond=None)
    return c0 + a * e1 + b * e2, axis, float(np.sqrt(c + a * a + b * b))


def point_to_plane_loss(R_pred, t_pred, R_gt, t_gt, points, plane_point, plane_normal):
    x_model = (points - t_pred) @ R_pred           # R^T (x - t), row-wise
    c_model = (plane_point - t_gt) @ R_gt
    n_model = plane_normal @ R_gt
    return float(np.mean(np.abs((x_model - c_model) @ n_model)))


def _cost(pred, gt, points):
    P = np.stack([geometry.apply(T, points) for T in pred])
    G = np.stack([geometry.apply(T, points) for T in gt])
    return np.linalg.norm(P[:, None] - G[None], axis=-1).sum(axis=-1)


def assign(pred, gt, model_points):
    return linear_sum_assignment(_cost(pred, gt, model_points))[1]


def adi(T_est, T_gt, model_points):
    d, _ = cKDTree(geometry.apply(T_est, model_points)).query(geometry.apply(T_gt, model_points))
    return float(d.mean())


# ----------------------------------------------------------------------------- solutions, 02-06
# The same as in notebooks/exercises/solutions/02_* to 06_*.


def fit_plane(points):
    centred = points - points.mean(axis=0)
    normal = np.linalg.eigh(centred.T @ centred)[1][:, 0]
    if normal @ points.mean(axis=0) > 0:
        normal = -normal
    return normal, float(normal @ points.mean(axis=0))


def planar_cell(points):
    centred = points - points.mean(axis=0)
    mse = np.linalg.eigvalsh(centred.T @ centred)[0] / len(points)
    sigma = 1.425e-3 * points[:, 2].mean() ** 2 + 1e-3
    return bool(mse <= (2 * sigma) ** 2)


def patch_iou(pred_labels, gt_labels):
    gt_ids = np.unique(gt_labels[gt_labels >= 0])
    pred_ids = np.unique(pred_labels[pred_labels >= 0])
    G = (gt_labels.ravel() == gt_ids[:, None]).astype(float)
    P = (pred_labels.ravel() == pred_ids[:, None]).astype(float)
    inter = G @ P.T
    return inter / (G.sum(1)[:, None] + P.sum(1)[None, :] - inter)


def farthest_point_sample(points, n_samples, start=0):
    chosen = [start]
    nearest = np.full(len(points), np.inf)
    for _ in range(n_samples - 1):
        nearest = np.minimum(nearest, np.sum((points - points[chosen[-1]]) ** 2, axis=1))
        chosen.append(int(np.argmax(nearest)))
    return np.array(chosen)


def ball_query(points, centroids, radius, k):
    d2 = np.sum((centroids[:, None] - points[None]) ** 2, axis=-1)
    out = np.empty((len(centroids), k), dtype=np.int64)
    for s, row in enumerate(d2):
        inside = np.flatnonzero(row <= radius**2)[:k]
        out[s] = np.concatenate([inside, np.full(k - len(inside), inside[0])])
    return out


def head_input_sizes(profile):
    F, C = profile.feature_dim, profile.context_dim
    return {"group": 6 * F + C, "patch": 2 * F + C, "context": F + C, "object": F,
            "pose_outputs": 7 * (profile.max_symmetries + 1)}


def point_to_point_loss(R_pred, t_pred, R_gt, t_gt, model_points):
    diff = (model_points @ R_pred.T + t_pred) - (model_points @ R_gt.T + t_gt)
    return float(np.linalg.norm(diff, axis=1).mean())


def point_to_axis_loss(R_pred, t_pred, R_gt, t_gt, points, axis_point, axis_dir, radius):
    x_model = (points - t_pred) @ R_pred
    a_model, d_model = (axis_point - t_gt) @ R_gt, axis_dir @ R_gt
    w = x_model - a_model
    dist = np.linalg.norm(w - (w @ d_model)[:, None] * d_model, axis=1)
    return float(np.mean(np.abs(dist - radius)))


def free_twists(kind, point, direction):
    d = direction / np.linalg.norm(direction)
    rotation = np.r_[d, np.cross(point, d)]          # about the line through point
    if kind == "cylinder":
        return np.array([rotation, np.r_[np.zeros(3), d]])
    u = np.linalg.svd(np.eye(3) - np.outer(d, d))[0][:, :2].T  # two in-plane directions
    return np.array([rotation, np.r_[np.zeros(3), u[0]], np.r_[np.zeros(3), u[1]]])


def symmetric_loss(R_pred, t_pred, R_gt, t_gt, symmetries, model_points):
    T_gt = geometry.make_transform(R_gt, t_gt)
    pred = model_points @ R_pred.T + t_pred
    return min(float(np.linalg.norm(pred - geometry.apply(T_gt @ S, model_points), axis=1).mean())
               for S in symmetries)


def quat_mean(quats, weights):
    M = np.einsum("n,ni,nj->ij", weights, quats, quats)
    return np.linalg.eigh(M)[1][:, -1]


def reconcile(poses, symmetries, reference):
    cand = poses[:, None] @ symmetries[None]
    angles = geometry.rotation_angle(reference[:3, :3], cand[..., :3, :3])
    return cand[np.arange(len(poses)), np.argmin(angles, axis=1)]


def add(T_est, T_gt, model_points):
    diff = geometry.apply(T_est, model_points) - geometry.apply(T_gt, model_points)
    return float(np.linalg.norm(diff, axis=1).mean())


def mssd(T_est, T_gt, model_points, symmetries):
    est = geometry.apply(T_est, model_points)
    return min(float(np.linalg.norm(est - geometry.apply(T_gt @ S, model_points), axis=1).max())
               for S in symmetries)


def recall(errors, diameters):
    return float(np.mean(errors < 0.1 * diameters))


def within_10deg10cm(T_est, T_gt, symmetries, axis):
    def angle(a, b):
        return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b))

    errors = []
    for S in [np.eye(4), *symmetries]:
        R = (T_gt @ S)[:3, :3]
        if axis is None:
            errors.append(np.degrees(np.arccos(np.clip((np.trace(R.T @ T_est[:3, :3]) - 1) / 2,
                                                       -1.0, 1.0))))
        else:
            errors.append(angle(T_est[:3, :3] @ axis, R @ axis))
    return bool(min(errors) <= 10 and np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]) <= 0.10)


def vsd(dist_est, dist_gt, dist_test, delta, tau):
    missing = dist_test == 0
    visible_gt = (dist_gt > 0) & ((dist_gt - dist_test <= delta) | missing)
    visible_est = (dist_est > 0) & ((dist_est - dist_test <= delta) | missing)
    visible_est |= visible_gt & (dist_est > 0)
    inter, union = visible_gt & visible_est, visible_gt | visible_est
    misaligned = np.count_nonzero(np.abs(dist_gt - dist_est)[inter] >= tau)
    return (misaligned + np.count_nonzero(union & ~inter)) / np.count_nonzero(union)


def _assert_explains(check, wrong, pattern):
    """``check(wrong)`` raises ExerciseError whose message (line breaks ignored) has ``pattern``."""
    with pytest.raises(ex.ExerciseError) as info:
        check(wrong)
    text = " ".join(str(info.value).split())
    assert re.search(pattern, text), str(info.value)


@pytest.mark.parametrize("check, answer", [
    (ex.check_covariance, covariance), (ex.check_score, score),
    (ex.check_count_slippable, count_slippable), (ex.check_stable_triplets, stable_triplets),
    (ex.check_fit_cylinder, fit_cylinder), (ex.check_point_to_plane_loss, point_to_plane_loss),
    (ex.check_assignment, assign), (ex.check_adi, adi),
    (ex.check_fit_plane, fit_plane), (ex.check_planar_cell, planar_cell),
    (ex.check_patch_iou, patch_iou), (ex.check_farthest_point_sample, farthest_point_sample),
    (ex.check_ball_query, ball_query), (ex.check_head_input_sizes, head_input_sizes),
    (ex.check_point_to_point_loss, point_to_point_loss),
    (ex.check_point_to_axis_loss, point_to_axis_loss), (ex.check_free_twists, free_twists),
    (ex.check_symmetric_loss, symmetric_loss), (ex.check_quat_mean, quat_mean),
    (ex.check_reconcile, reconcile), (ex.check_add, add), (ex.check_mssd, mssd),
    (ex.check_recall, recall), (ex.check_vsd, vsd), (ex.check_10deg10cm, within_10deg10cm)])
def test_checkers_pass_the_solutions(check, answer, capsys):
    check(answer)
    assert capsys.readouterr().out.startswith("Correct")


def test_exercise_error_is_an_assertion_error():
    assert issubclass(ex.ExerciseError, AssertionError)


def test_attempt_reports_unsolved_and_solved(capsys):
    def covariance(points, normals):
        raise NotImplementedError

    ex.attempt(ex.check_covariance, covariance)
    assert capsys.readouterr().out.startswith("Not solved yet: write `covariance`")
    ex.attempt(ex.check_score, score)
    assert capsys.readouterr().out.startswith("Correct")


def test_attempt_prints_the_hint_of_a_wrong_answer_without_a_traceback(capsys):
    ex.attempt(ex.check_score, lambda C: 0.5)
    out = capsys.readouterr().out
    assert out.startswith("Not right yet.") and "Your scores are wrong" in out
    assert "Traceback" not in out and "stablepose/exercises" not in out


def test_a_checker_in_ipython_shows_the_hint_alone(capsys):
    from IPython.core.interactiveshell import InteractiveShell

    shell = InteractiveShell.instance()
    try:
        result = shell.run_cell("from stablepose import exercises as ex\n"
                                "ex.check_adi(lambda T_est, T_gt, points: 0.0)")
    finally:
        InteractiveShell.clear_instance()
    out = capsys.readouterr().out
    assert isinstance(result.error_in_exec, ex.ExerciseError)
    assert out.strip().startswith("ExerciseError: On ") and "not the right one" in out
    assert "Traceback" not in out and "_fail" not in out and len(out.strip().splitlines()) < 8


def _torch_point_to_point(R_pred, t_pred, R_gt, t_gt, model_points):
    import torch

    from stablepose import losses
    return float(losses.point_to_point(*(torch.as_tensor(a) for a in
                                         (R_pred, t_pred, R_gt, t_gt, model_points))))


def _calls_evaluate(pred, gt):
    from stablepose.patches import evaluate
    return evaluate(pred, gt).iou


def _calls_reconcile(poses, symmetries, reference):
    from stablepose import inference
    return inference.reconcile_symmetric(poses, symmetries, reference)


@pytest.mark.parametrize("check, reference", [
    (ex.check_covariance, stability.covariance),                      # the reference itself
    (ex.check_score, lambda C: stability.score(C)),                   # a wrapper around it
    (ex.check_count_slippable, lambda p, n: stability.analyze(p, n).n_slippable),
    (ex.check_adi, metrics.adi), (ex.check_add, metrics.add),
    (ex.check_mssd, lambda T_est, T_gt, pts, S: metrics.mssd(T_est, T_gt, pts, S)),
    (ex.check_recall, lambda errors, diameters: metrics.recall(errors, 0.1 * diameters)),
    (ex.check_quat_mean, geometry.quat_mean), (ex.check_reconcile, _calls_reconcile),
    (ex.check_patch_iou, _calls_evaluate),
    (ex.check_point_to_point_loss, _torch_point_to_point),            # torch inside numpy
    (ex.check_10deg10cm, lambda T_est, T_gt, S, axis: metrics.rot_trans_errors(
        T_est, T_gt, axis)[0] <= 10)])
def test_checkers_refuse_the_kits_reference(check, reference):
    _assert_explains(check, reference, r"Your function calls `stablepose\.[a-z_.]+`, the kit's own")


@pytest.mark.parametrize("check", [ex.check_adi, ex.check_add, ex.check_mssd,
                                   ex.check_point_to_point_loss, ex.check_point_to_plane_loss,
                                   ex.check_point_to_axis_loss, ex.check_symmetric_loss])
@pytest.mark.parametrize("value", [0.0, 0.004, 0.02])
def test_checkers_reject_a_constant(check, value):
    with pytest.raises(ex.ExerciseError):
        check(lambda *args: value)


def test_recall_cases_are_fresh_at_every_call(capsys):
    for value in np.linspace(0.0, 1.0, 41):  # no constant recall passes
        with pytest.raises(ex.ExerciseError) as info:
            ex.check_recall(lambda errors, diameters, value=value: value)
        assert "expected" not in str(info.value)  # the right value is never shown
    ex.check_recall(recall)
    assert capsys.readouterr().out.startswith("Correct")


@pytest.mark.parametrize("check", [ex.check_covariance, ex.check_score, ex.check_adi,
                                   ex.check_recall, ex.check_quat_mean, ex.check_vsd])
def test_checkers_reject_a_trivial_answer(check):
    with pytest.raises(ex.ExerciseError):
        check(lambda *args: None)


# ----------------------------------------------------------------------------- 01 covariance

def _cov_with(centre=True, scale="rms", unit=True, swapped=False):
    def wrong(points, normals):
        n = normals / np.linalg.norm(normals, axis=1, keepdims=True) if unit else normals
        p = points - points.mean(axis=0) if centre else points
        d = np.linalg.norm(points - points.mean(axis=0), axis=1)
        s = {"rms": np.sqrt(np.mean(d**2)), "mean": d.mean(), "none": 1.0}[scale]
        u = np.cross(p / s, n)
        a = np.hstack([n, u] if swapped else [u, n])
        return a.T @ a
    return wrong


@pytest.mark.parametrize("wrong, message", [
    (_cov_with(centre=False), "did not centre"),
    (_cov_with(scale="none"), "did not scale"),
    (_cov_with(centre=False, scale="none"), "did not centre.*did not scale"),
    (_cov_with(unit=False), "normals were not normalised"),
    (_cov_with(swapped=True), r"rows are \[n, p x n\]"),
    (_cov_with(centre=False, scale="mean"), "did not centre.*mean distance"),
    (lambda p, n: np.hstack([np.cross(p - p.mean(0), n), n]), r"matrix A .*A\.T @ A"),
    (lambda p, n: covariance(p, n)[:, ::-1], "not symmetric"),
])
def test_covariance_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_covariance, wrong, message)


def test_covariance_mean_distance_passes_with_a_note(capsys):
    ex.check_covariance(_cov_with(scale="mean"))
    out = capsys.readouterr().out
    assert out.startswith("Accepted, with a note") and "RMS" in out


def test_covariance_in_place_change_is_caught():
    def in_place(points, normals):
        points -= points.mean(axis=0)
        return covariance(points, normals)

    _assert_explains(ex.check_covariance, in_place, "changed its input array in place")


# ----------------------------------------------------------------------------- 01 score

def _naive_score(sort=True, inverted=False, guard=False, use_expit=False):
    def wrong(C):
        lam = np.linalg.eigvalsh(C) if sort else np.linalg.eigvals(C).real
        if guard and lam[0] <= 1e-12 * lam[-1]:
            return 0.0
        ratio = lam[0] / lam[-1] if inverted else lam[-1] / lam[0]
        if use_expit:
            return float(expit(-0.05 * (ratio - 200)))
        return float(1 / (1 + np.exp(0.05 * (ratio - 200))))
    return wrong


@pytest.mark.parametrize("wrong, message", [
    (_naive_score(inverted=True), "You used l1 / l6"),
    (lambda C: 1 - score(C), "sign in the exponent is flipped"),
    (_naive_score(sort=False, guard=True, use_expit=True), "not sorted"),
    (_naive_score(guard=True), "overflow.*expit"),
    (_naive_score(use_expit=True), "singular C .*exactly 0"),
    (lambda C: np.linalg.eigvalsh(C), r"array of shape \(6,\)"),
])
def test_score_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_score, wrong, message)


def test_score_with_math_exp_is_caught():
    import math

    def wrong(C):
        lam = np.linalg.eigvalsh(C)
        if lam[0] <= 1e-12 * lam[-1]:
            return 0.0
        return 1 / (1 + math.exp(0.05 * (lam[-1] / lam[0] - 200)))

    _assert_explains(ex.check_score, wrong, "OverflowError")


# ----------------------------------------------------------------------------- 01 counting

def _count_unnormalised(points, normals):
    lam = np.linalg.eigvalsh(stability.covariance(points, normals, normalize=False))
    return int(np.sum(lam[-1] > 200 * lam))


@pytest.mark.parametrize("wrong, message", [
    (lambda p, n: int(np.sum(np.linalg.eigvalsh(stability.covariance(p, n)) < 1e-6)),
     "never exactly zero"),
    (_count_unnormalised, "raw coordinates: normalise"),
    (lambda p, n: 6 - count_slippable(p, n), "6 minus the right one"),
    (lambda p, n: count_slippable(p, n) + 0.5, "whole number"),
])
def test_count_slippable_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_count_slippable, wrong, message)


# ----------------------------------------------------------------------------- 01 triplets

def _scores(patches):
    moments = stability.PatchMoments.stack(
        [stability.PatchMoments.from_points(p, n) for p, n in patches])
    triplets = np.array(list(itertools.combinations(range(len(patches)), 3)))
    return triplets, stability.group_scores(moments, triplets)


@pytest.mark.parametrize("wrong, message", [
    (lambda patches: _scores(patches)[1], "scores or a mask"),
    (lambda patches: np.array([p for t in stable_triplets(patches)
                               for p in itertools.permutations(t)]), "not permutations"),
    (lambda patches: (lambda t, s: t[s < 0.5])(*_scores(patches)), "exactly the unstable"),
    (lambda patches: stable_triplets(patches) + 1, "counts from 0"),
    (lambda patches: stable_triplets(patches)[:-1], r"missing: \[\(1, 3, 5\)\]"),
])
def test_stable_triplets_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_stable_triplets, wrong, message)


# ----------------------------------------------------------------------------- 02 cylinder

def _largest_axis(points, normals):
    p, _, r = fit_cylinder(points, normals)
    return p, np.linalg.eigh(normals.T @ normals)[1][:, 2], r


@pytest.mark.parametrize("wrong, message", [
    (_largest_axis, "largest eigenvalue"),
    (lambda p, n: (p.mean(axis=0), *fit_cylinder(p, n)[1:]), "centroid of the points"),
    (lambda p, n: (*fit_cylinder(p, n)[:2], 2 * fit_cylinder(p, n)[2]), "diameter"),
    (lambda p, n: (fit_cylinder(p, n)[0], 2 * fit_cylinder(p, n)[1], fit_cylinder(p, n)[2]),
     "unit vector"),
])
def test_fit_cylinder_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_fit_cylinder, wrong, message)


# ----------------------------------------------------------------------------- 04 losses

def _signed_loss(R_pred, t_pred, R_gt, t_gt, points, plane_point, plane_normal):
    x_model = (points - t_pred) @ R_pred
    return float(np.mean((x_model - (plane_point - t_gt) @ R_gt) @ (plane_normal @ R_gt)))


def _loss_with_pred_normal(R_pred, t_pred, R_gt, t_gt, points, plane_point, plane_normal):
    x_model = (points - t_pred) @ R_pred
    return float(np.mean(np.abs((x_model - (plane_point - t_pred) @ R_pred)
                                @ (plane_normal @ R_pred))))


@pytest.mark.parametrize("wrong, message", [
    (_signed_loss, "mean \\*signed\\* distance"),
    (lambda *a: 1000 * point_to_plane_loss(*a), "millimetres"),
    (_loss_with_pred_normal, "Map points to the model frame"),
])
def test_point_to_plane_loss_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_point_to_plane_loss, wrong, message)


# ----------------------------------------------------------------------------- 05 assignment

def _greedy(pred, gt, points):
    cost = _cost(pred, gt, points)
    perm = -np.ones(len(cost), dtype=int)
    for flat in np.argsort(cost, axis=None):
        m, k = np.unravel_index(flat, cost.shape)
        if perm[m] < 0 and k not in perm:
            perm[m] = k
    return perm


@pytest.mark.parametrize("wrong, message", [
    (lambda pred, gt, pts: np.argmin(_cost(pred, gt, pts), axis=1), "not a permutation"),
    (lambda pred, gt, pts: linear_sum_assignment(_cost(pred, gt, pts), maximize=True)[1],
     "maximised the summed distance"),
    (lambda pred, gt, pts: np.argsort(assign(pred, gt, pts)), "inverse permutation"),
    (_greedy, "Greedy matching"),
])
def test_assignment_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_assignment, wrong, message)


# ----------------------------------------------------------------------------- 06 ADI

def _adi_swapped(T_est, T_gt, pts):
    d, _ = cKDTree(geometry.apply(T_gt, pts)).query(geometry.apply(T_est, pts))
    return float(d.mean())


@pytest.mark.parametrize("wrong, message", [
    (metrics.add, "That is ADD"),
    (_adi_swapped, "for each estimated point"),
    (lambda T_est, T_gt, pts: 1000 * adi(T_est, T_gt, pts), "millimetres"),
])
def test_adi_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_adi, wrong, message)


# ----------------------------------------------------------------------------- 02 plane, cell, IoU

def _plane_away(points):
    n, d = fit_plane(points)
    return -n, -d


def _plane_largest(points):
    centred = points - points.mean(axis=0)
    n = np.linalg.eigh(centred.T @ centred)[1][:, 2]
    return n, float(n @ points.mean(axis=0))


@pytest.mark.parametrize("wrong, message", [
    (_plane_away, "points away from the camera"),
    (_plane_largest, "largest .*eigenvalue"),
    (lambda p: (fit_plane(p)[0], -fit_plane(p)[1]), "wrong sign"),
    (lambda p: (2 * fit_plane(p)[0], fit_plane(p)[1]), "unit vector"),
    (lambda p: (fit_plane(p)[0], 1000 * fit_plane(p)[1]), "millimetres"),
])
def test_fit_plane_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_fit_plane, wrong, message)


def _cell_with(k=2.0, squared=True, total=False, coeff=1.425e-3):
    def wrong(points):
        centred = points - points.mean(axis=0)
        mse = np.linalg.eigvalsh(centred.T @ centred)[0] / (1 if total else len(points))
        bound = k * (coeff * points[:, 2].mean() ** 2 + 1e-3)
        return bool(mse <= (bound**2 if squared else bound))
    return wrong


@pytest.mark.parametrize("wrong, message", [
    (_cell_with(squared=False), "square the bound"),
    (_cell_with(total=True), "mean.* squared residual"),
    (_cell_with(k=1.0), "planar_k = 2"),
    (_cell_with(coeff=1.425e-6), "does not grow with depth"),
    (lambda p: not planar_cell(p), "inverted"),
    (lambda p: int(planar_cell(p)), "return True or False"),
])
def test_planar_cell_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_planar_cell, wrong, message)


def _iou_parts(pred_labels, gt_labels):
    gt_ids = np.unique(gt_labels[gt_labels >= 0])
    pred_ids = np.unique(pred_labels[pred_labels >= 0])
    G = (gt_labels.ravel() == gt_ids[:, None]).astype(float)
    P = (pred_labels.ravel() == pred_ids[:, None]).astype(float)
    return G @ P.T, G.sum(1)[:, None], P.sum(1)[None, :]


@pytest.mark.parametrize("wrong, message", [
    (lambda p, g: patch_iou(p, g).T, "Transpose"),
    (lambda p, g: (lambda i, a, b: i / (a + b))(*_iou_parts(p, g)), "double-counts"),
    (lambda p, g: (lambda i, a, b: i / a)(*_iou_parts(p, g)), "recall, not IoU"),
    (lambda p, g: np.pad(patch_iou(p, g), ((1, 0), (1, 0))), "counted -1"),
])
def test_patch_iou_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_patch_iou, wrong, message)


# ----------------------------------------------------------------------------- 03 network

def _fps_argmin(points, n_samples, start=0):
    chosen = [start]
    nearest = np.full(len(points), np.inf)
    for _ in range(n_samples - 1):
        nearest = np.minimum(nearest, np.sum((points - points[chosen[-1]]) ** 2, axis=1))
        chosen.append(int(np.argmin(nearest)))
    return np.array(chosen)


@pytest.mark.parametrize("wrong, message", [
    (lambda p, n, s: ch03_network._fps_last_only(p, n, s), "distance to the \\*last\\* chosen"),
    (_fps_argmin, "argmin"),
    (lambda p, n, s: p[farthest_point_sample(p, n, s)], "Return their indices"),
    (lambda p, n, s: farthest_point_sample(p, n, 0), "must be `start`"),
])
def test_farthest_point_sample_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_farthest_point_sample, wrong, message)


@pytest.mark.parametrize("wrong, message", [
    (ch03_network._knn, "k \\*nearest\\* points"),
    (lambda p, c, r, k: ch03_network._ball_variant(p, c, r, k, limit=r), "radius\\*\\*2"),
    (lambda p, c, r, k: ch03_network._ball_variant(p, c, r, k, pad="none"), "not -1"),
    (lambda p, c, r, k: ball_query(p, c, r, k)[:, :4], "expected \\(8, 8\\)"),
])
def test_ball_query_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_ball_query, wrong, message)


def _sizes_with(**changes):
    def wrong(profile):
        sizes = head_input_sizes(profile)
        F, C, M = profile.feature_dim, profile.context_dim, profile.max_symmetries
        values = {"F+C": F + C, "3F+C": 3 * F + C, "7M": 7 * M, "C": C,
                  "F+C0": F + profile.relation_mlp[0]}
        return {**sizes, **{key: values[v] for key, v in changes.items()}}
    return wrong


@pytest.mark.parametrize("wrong, message", [
    (_sizes_with(group="3F+C"), "3F \\+ C: each patch feature"),
    (_sizes_with(patch="F+C"), "2F; with the context"),
    (_sizes_with(pose_outputs="7M"), "identity too"),
    (_sizes_with(context="F+C0"), "\\*last\\* width"),
    (_sizes_with(context="C"), "\\[object feature, context\\]: F \\+ C"),
    (lambda profile: list(head_input_sizes(profile).values()), "Return a dict"),
])
def test_head_input_sizes_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_head_input_sizes, wrong, message)


# ----------------------------------------------------------------------------- 04 losses

def _p2p_squared(R_pred, t_pred, R_gt, t_gt, pts):
    diff = (pts @ R_pred.T + t_pred) - (pts @ R_gt.T + t_gt)
    return float(np.mean(np.sum(diff**2, axis=1)))


def _p2p_transposed(R_pred, t_pred, R_gt, t_gt, pts):
    return float(np.linalg.norm((pts @ R_pred + t_pred) - (pts @ R_gt + t_gt), axis=1).mean())


@pytest.mark.parametrize("wrong, message", [
    (_p2p_squared, "mean \\*squared\\* distance"),
    (_p2p_transposed, "rotated with R\\^T"),
    (lambda *a: 1000 * point_to_point_loss(*a), "millimetres"),
])
def test_point_to_point_loss_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_point_to_point_loss, wrong, message)


def _axis_with(subtract_radius=True, signed=False, axis_point=True):
    def wrong(R_pred, t_pred, R_gt, t_gt, points, axis_point_c, axis_dir, radius):
        x_model = (points - t_pred) @ R_pred
        a_model, d_model = (axis_point_c - t_gt) @ R_gt, axis_dir @ R_gt
        w = x_model - (a_model if axis_point else 0.0)
        dist = np.linalg.norm(w - (w @ d_model)[:, None] * d_model, axis=1)
        err = dist - (radius if subtract_radius else 0.0)
        return float(np.mean(err if signed else np.abs(err)))
    return wrong


@pytest.mark.parametrize("wrong, message", [
    (_axis_with(subtract_radius=False), "subtract the radius"),
    (_axis_with(signed=True), "\\*signed\\* error"),
    (_axis_with(axis_point=False), "line through the origin"),
])
def test_point_to_axis_loss_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_point_to_axis_loss, wrong, message)


def _constrained(kind, point, direction):
    free = free_twists(kind, point, direction)
    return np.linalg.svd(free)[2][len(free):]          # the orthogonal complement


def _rotation_through_origin(kind, point, direction):
    B = free_twists(kind, point, direction)
    B[0, 3:] = 0.0
    return B


@pytest.mark.parametrize("wrong, message", [
    (_constrained, "\\*constrained\\* motions"),
    (_rotation_through_origin, "parallel axis through the origin"),
    (lambda kind, p, d: free_twists(kind, p, d)[:1], "returned 1 free twists"),
    (lambda kind, p, d: np.vstack([free_twists(kind, p, d)] * 2), "not independent"),
])
def test_free_twists_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_free_twists, wrong, message)


# ----------------------------------------------------------------------------- 05 symmetry

def _sym_loss_with(reduce=min, left=False):
    def wrong(R_pred, t_pred, R_gt, t_gt, symmetries, pts):
        T_gt = geometry.make_transform(R_gt, t_gt)
        pred = pts @ R_pred.T + t_pred
        return reduce([float(np.linalg.norm(
            pred - geometry.apply(S @ T_gt if left else T_gt @ S, pts), axis=1).mean())
            for S in symmetries])
    return wrong


@pytest.mark.parametrize("wrong, message", [
    (_sym_loss_with(reduce=np.mean), "mean over the symmetries"),
    (_sym_loss_with(left=True), "wrong side"),
    (lambda R, t, Rg, tg, S, pts: point_to_point_loss(R, t, Rg, tg, pts), "against T_gt alone"),
])
def test_symmetric_loss_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_symmetric_loss, wrong, message)


def _naive_quat(q, w):
    m = (w[:, None] * q).sum(axis=0)
    return m / np.linalg.norm(m)


@pytest.mark.parametrize("wrong, message", [
    (_naive_quat, "q and -q cancel"),
    (lambda q, w: quat_mean(q, np.ones(len(q))), "ignored the weights"),
    (lambda q, w: np.linalg.eigh(np.einsum("n,ni,nj->ij", w, q, q))[1][:, 0], "\\*smallest\\*"),
    (lambda q, w: geometry.quat_to_matrix(quat_mean(q, w)), "rotation matrix"),
])
def test_quat_mean_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_quat_mean, wrong, message)


def _reconcile_farthest(poses, symmetries, reference):
    cand = poses[:, None] @ symmetries[None]
    angles = geometry.rotation_angle(reference[:3, :3], cand[..., :3, :3])
    return cand[np.arange(len(poses)), np.argmax(angles, axis=1)]


@pytest.mark.parametrize("wrong, message", [
    (_reconcile_farthest, "\\*farthest\\*"),
    (lambda poses, S, ref: poses.copy(), "unchanged"),
    (lambda poses, S, ref: np.zeros(len(poses)), "one number per pose"),
])
def test_reconcile_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_reconcile, wrong, message)


# ----------------------------------------------------------------------------- 06 evaluation

@pytest.mark.parametrize("wrong, message", [
    (metrics.adi, "That is ADI"),
    (lambda T_est, T_gt, pts: 1000 * add(T_est, T_gt, pts), "millimetres"),
    (lambda T_est, T_gt, pts: float(np.linalg.norm(
        (pts @ T_est[:3, :3].T) - (pts @ T_gt[:3, :3].T), axis=1).mean()), "forgot the transl"),
])
def test_add_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_add, wrong, message)


def _mssd_mean(T_est, T_gt, pts, symmetries):
    est = geometry.apply(T_est, pts)
    return min(float(np.linalg.norm(est - geometry.apply(T_gt @ S, pts), axis=1).mean())
               for S in symmetries)


@pytest.mark.parametrize("wrong, message", [
    (lambda T_est, T_gt, pts, S: mssd(T_est, T_gt, pts, S[:1]), "ignored the symmetries"),
    (_mssd_mean, "averaged over the points"),
    (lambda T_est, T_gt, pts, S: max(mssd(T_est, T_gt, pts, s[None]) for s in S),
     "maximum over the symmetries"),
])
def test_mssd_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_mssd, wrong, message)


@pytest.mark.parametrize("wrong, message", [
    (lambda e, d: float(np.mean(e <= 0.1 * d)), "strict `<`"),
    (lambda e, d: float(np.mean(e < 0.1)), "0.1 m for every object"),
    (lambda e, d: 100 * recall(e, d), "percentage"),
    (lambda e, d: float(np.mean(~(e >= 0.1 * d))), "NaN\\) counted as correct"),
])
def test_recall_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_recall, wrong, message)


def _mssd_max_of_min(T_est, T_gt, pts, symmetries):
    est = geometry.apply(T_est, pts)
    d = np.stack([np.linalg.norm(est - geometry.apply(T_gt @ S, pts), axis=1) for S in symmetries])
    return float(d.min(axis=0).max())


def test_mssd_per_point_symmetry_is_explained():
    _assert_explains(ex.check_mssd, _mssd_max_of_min, "max_i min_k")


@pytest.mark.parametrize("wrong, message", [
    (lambda *a: ch06_evaluation._vsd_variant(*a, visibility=False), "\\*visible\\* parts"),
    (lambda *a: ch06_evaluation._vsd_variant(*a, est_union=False), "bop19 mode"),
    (lambda *a: ch06_evaluation._vsd_variant(*a, missing=False), "without test depth"),
    (lambda *a: 1.0 - vsd(*a), "That is 1 - e"),
])
def test_vsd_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_vsd, wrong, message)


def test_planar_cell_constants_are_the_extractor_defaults():
    from stablepose.patches import organized

    p = organized.PatchParams()
    assert (p.sigma_coeff, p.sigma_margin, p.planar_k) == (1.425e-3, 1e-3, 2.0)


# ----------------------------------------------------------------------------- 06 10°10cm

def _ten_ten_with(symmetries=True, axis=True, axis_as_line=False):
    def wrong(T_est, T_gt, S, a):
        discrete = S if symmetries else []
        if not axis or a is None:
            return within_10deg10cm(T_est, T_gt, discrete, None)
        if axis_as_line:
            r = min(np.degrees(np.arccos(min(abs((T_est[:3, :3] @ a) @ ((T_gt @ D)[:3, :3] @ a)),
                                             1.0))) for D in [np.eye(4), *discrete])
            return bool(r <= 10 and np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]) <= 0.10)
        return within_10deg10cm(T_est, T_gt, discrete, a)
    return wrong


def _ten_ten_rotation_only(T_est, T_gt, S, a):
    T = T_gt.copy()
    T[:3, 3] = T_est[:3, 3]   # the translation error left out
    return within_10deg10cm(T_est, T, S, a)


@pytest.mark.parametrize("wrong, message", [
    (_ten_ten_with(symmetries=False), "hex nut turned 120 degrees.*one of its symmetries"),
    (_ten_ten_with(axis=False), "tube spun 73 degrees.*cannot be seen"),
    (_ten_ten_with(axis_as_line=True), "flanged cylinder.*do not take \\|cos\\|"),
    (_ten_ten_rotation_only, "10.5 cm off.*translation error"),
    (lambda T_est, T_gt, S, a: True, "14 degrees off"),
    (lambda T_est, T_gt, S, a: False, "6 degrees and 4 cm off"),
    (lambda T_est, T_gt, S, a: 1.0, "returned float; return a bool"),
    (lambda T_est, T_gt, S, a: None, "returned NoneType"),
])
def test_10deg10cm_mistakes_are_explained(wrong, message):
    _assert_explains(ex.check_10deg10cm, wrong, message)
