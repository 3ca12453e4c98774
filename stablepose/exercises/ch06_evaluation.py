"""Checkers for the exercises of chapter 06, evaluation (``notebooks/exercises/06_*``)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from stablepose import geometry, primitives
from stablepose.exercises._core import (
    _as_scalar,
    _call,
    _checker,
    _fail,
    _nudge,
    _pose,
    _say,
    _scalar_case,
)
from stablepose.exercises.ch05_symmetry import _discrete_symmetries

# ----------------------------------------------------------------------------- 06 ADD, MSSD

def _eval_cases(rng: np.random.Generator):
    """A 4-fold symmetric part, T_gt, and (name, T_est) pairs for the evaluation exercises."""
    points, _ = primitives.sample_box(400, rng, size=(0.06, 0.06, 0.03))
    S = _discrete_symmetries(4)
    T_gt = _pose(rng, (0.03, 0.01, 0.75))
    cases = [("identical poses", T_gt),
             ("a pose 5 degrees and 1 cm off", _nudge(5, [0.01, 0.0, 0.0]) @ T_gt),
             ("the part turned 90 degrees about its symmetry axis", T_gt @ S[1]),
             ("the turned part, 2 degrees and 3 mm off", T_gt @ S[3] @ _nudge(2, [0.003, 0, 0])),
             ("the part turned 45 degrees (halfway between two equivalents) and moved 1 cm",
              T_gt @ geometry.make_transform(geometry.rotation_about_axis([0, 0, 1], np.pi / 4),
                                             [0.01, 0.0, 0.0]))]
    return points, S, T_gt, cases


@_checker("stablepose.metrics:add")
def check_add(answer: Callable) -> None:
    """Exercise 06.1: ``answer(T_est, T_gt, model_points) -> float``, ADD in metres.

    The mean distance between each model point moved by the estimate and the *same* point
    moved by the truth. Cases: identical poses, a pose 5 degrees and 1 cm off, and poses of a
    symmetric part turned about its axis (large ADD, small ADI). The reference is
    ``stablepose.metrics.add``.
    """
    from stablepose import metrics

    rng = np.random.default_rng(20)
    points, _, T_gt, cases = _eval_cases(rng)
    for name, T in cases:
        est, gt = geometry.apply(T, points), geometry.apply(T_gt, points)
        dist = np.linalg.norm(est - gt, axis=1)
        no_t = np.linalg.norm((est - T[:3, 3]) - (gt - T_gt[:3, 3]), axis=1)
        _scalar_case(answer, (T, T_gt, points), metrics.add(T, T_gt, points), "ADD in metres",
                     name, [
            (metrics.adi(T, T_gt, points), "That is ADI (nearest-point distance): ADD pairs "
                                           "point i with point i."),
            (dist.max(), "That is the largest distance; ADD is the mean."),
            (np.mean(dist**2), "That is the mean squared distance; ADD averages distances."),
            (dist.sum(), "That is the sum; ADD is the mean over the model points."),
            (no_t.mean(), "You forgot the translations: x -> R x + t."),
            (1000 * dist.mean(), "That is millimetres; the kit works in metres."),
        ], "Move the points by both poses (geometry.apply) and average the distances between "
           "corresponding points.")
    _say("Correct: ADD is 0 for identical poses and large for a symmetric turn, which it "
         "cannot tell from an error.")


@_checker("stablepose.metrics:mssd")
def check_mssd(answer: Callable) -> None:
    """Exercise 06.3: ``answer(T_est, T_gt, model_points, symmetries) -> float``, MSSD (metres).

    ``min_k max_i |T_est x_i - T_gt S_k x_i|`` over the model-frame symmetries ``S_k``
    (identity included): the *largest* point error against the *closest* symmetric truth (BOP
    2019). Cases as for ADD, with the part's 4 symmetries. The reference is
    ``stablepose.metrics.mssd``.
    """
    from stablepose import metrics

    rng = np.random.default_rng(21)
    points, S, T_gt, cases = _eval_cases(rng)
    for name, T in cases:
        est = geometry.apply(T, points)
        d = np.stack([np.linalg.norm(est - geometry.apply(T_gt @ s, points), axis=1) for s in S])
        d_left = np.stack([np.linalg.norm(est - geometry.apply(s @ T_gt, points), axis=1)
                           for s in S])
        _scalar_case(answer, (T, T_gt, points, S), metrics.mssd(T, T_gt, points, S),
                     "MSSD in metres", name, [
            (d[0].max(), "You ignored the symmetries: take the minimum over T_gt @ S_k."),
            (d.mean(axis=1).min(), "You averaged over the points; MSSD takes the *maximum* "
                                   "distance (then the minimum over symmetries)."),
            (d.max(axis=1).max(), "You took the maximum over the symmetries; take the minimum "
                                  "(the closest equivalent pose)."),
            (d.max(axis=1).mean(), "You averaged over the symmetries; take the minimum."),
            (d.min(axis=0).max(), "You took the minimum per point (over symmetries) before the "
                                  "maximum: the symmetry must be the same for all points, "
                                  "min_k max_i, not max_i min_k."),
            (d_left.max(axis=1).min(), "You applied the symmetry on the wrong side: it acts in "
                                       "the model frame, T_gt @ S_k."),
            (1000 * d.max(axis=1).min(), "That is millimetres; the kit works in metres."),
        ], "For each S_k: the largest distance between T_est x_i and (T_gt @ S_k) x_i over "
           "the points; return the smallest of these.")
    _say("Correct: MSSD is the worst point error against the closest symmetric ground truth: "
         "0 for a symmetric turn.")


# ----------------------------------------------------------------------------- 06 ADI

@_checker("stablepose.metrics:adi")
def check_adi(answer: Callable) -> None:
    """Exercise 06.2: ``answer(T_est, T_gt, model_points) -> float``, ADI (ADD-S) in metres.

    Cases: identical poses (0), a pose 5 degrees and 1 cm off, and a 180-degree turn of a box
    about its symmetry axis (ADI small, ADD large). The reference is ``metrics.adi``.
    """
    from stablepose import metrics

    rng = np.random.default_rng(7)
    points, _ = primitives.sample_box(500, rng)
    T_gt = geometry.make_transform(geometry.random_rotation(rng), [0.03, 0.01, 0.75])
    nudge = geometry.make_transform(geometry.rotation_about_axis([1, 2, 3], np.radians(5)),
                                    [0.01, 0.0, 0.0])
    flip = geometry.make_transform(geometry.rotation_about_axis([0, 0, 1], np.pi), np.zeros(3))
    cases = [("identical poses", T_gt), ("a pose 5 degrees and 1 cm off", nudge @ T_gt),
             ("the box turned 180 degrees about its z axis (a symmetry)", T_gt @ flip)]
    for name, T_est in cases:
        expected = metrics.adi(T_est, T_gt, points)
        result, _ = _call(answer, T_est, T_gt, points)
        value = _as_scalar(result, "the ADI error in metres")
        if abs(value - expected) <= 1e-6 * max(expected, 1e-3):
            continue
        est = geometry.apply(T_est, points)
        gt = geometry.apply(T_gt, points)
        d = np.linalg.norm(gt[:, None] - est[None], axis=-1)
        candidates = {
            "add": (metrics.add(T_est, T_gt, points),
                    "That is ADD: you paired point i with point i. ADI pairs each ground-truth "
                    "point with its *nearest* estimated point, so a symmetric pose scores ~0."),
            "swapped": (d.min(axis=0).mean(),
                        "You took, for each estimated point, the nearest ground-truth point. The "
                        "BOP definition goes the other way: for each ground-truth point, the "
                        "nearest estimated point."),
            "max": (d.min(axis=1).max(), "That is the largest distance; ADI is the mean."),
            "sum": (d.min(axis=1).sum(), "That is the sum; ADI is the mean over model points."),
            "mm": (expected * 1000, "That is millimetres; the kit works in metres."),
            "squared": (np.mean(d.min(axis=1) ** 2),
                        "That is the mean squared distance; ADI averages plain distances."),
        }
        hint = next((text for v, text in candidates.values()
                     if abs(v - value) <= 1e-6 * max(abs(v), 1e-9) and abs(v - expected) > 1e-9),
                    "ADI: move the model points by both poses; for each ground-truth-posed point "
                    "find the nearest estimate-posed point (scipy.spatial.cKDTree); average.")
        _fail(f"On {name}, your ADI ({value:.6g} m) is not the right one.", hint)
    _say("Correct: ADI is 0 for identical poses, right for a small error and small for a "
          "symmetric pose, where ADD would be large.")


# ============================================================================= later chapters
# Shared helper: explain a wrong value by the first known wrong variant that reproduces it.


# ----------------------------------------------------------------------------- 06 recall

@_checker("stablepose.metrics:recall")
def check_recall(answer: Callable) -> None:
    """Exercise 06.4: ``answer(errors (N,), diameters (N,)) -> float``, the ADD(-S) recall.

    The fraction of targets whose error (metres) is *strictly* below 0.1 x the object's
    diameter (metres); NaN or inf (a missed target) counts as wrong. Cases: three sets of 10
    to 30 targets of three object sizes, drawn afresh at every call (so that no constant
    passes twice), each with two errors exactly at the threshold and two missed targets. The
    reference is ``stablepose.metrics.recall(errors, 0.1 * diameters)``.
    """
    from stablepose import metrics

    rng = np.random.default_rng()  # fresh cases at every call
    for _ in range(3):
        n = int(rng.integers(10, 31))
        diameters = rng.choice([0.08, 0.15, 0.3], n)
        errors = diameters * rng.uniform(0.0, 0.25, n)
        at, missed = rng.choice(n, 4, replace=False).reshape(2, 2)
        errors[at] = 0.1 * diameters[at]          # exactly at the threshold
        errors[missed] = [np.nan, np.inf]         # missed
        expected = metrics.recall(errors, 0.1 * diameters)
        th = 0.1 * diameters
        with np.errstate(invalid="ignore"):
            variants = [
                (np.mean(errors <= th), "You counted errors equal to the threshold: BOP uses a "
                                        "strict `<`."),
                (100 * expected, "That is a percentage; return a fraction in [0, 1]."),
                (np.sum(errors < th), "That is the count; return the fraction (divide by N)."),
                (np.mean(~(errors >= th)), "Missing targets (NaN) counted as correct: "
                                           "`~(e >= th)` is True for NaN. Use `errors < th`, "
                                           "which is False for NaN."),
                (np.mean((errors < th)[np.isfinite(errors)]),
                 "You dropped the missed targets; they count as wrong (they stay in N)."),
                # broad mistakes last: on a random case they may match another one's value
                (np.mean(errors < 0.1), "You used 0.1 m for every object; the threshold is 0.1 "
                                        "x each object's diameter."),
                (np.mean(errors < 0.1 * diameters.mean()),
                 "You used 0.1 x the mean diameter; each target has its own: 0.1 * diameters."),
            ]
        _scalar_case(answer, (errors, diameters), expected, "the recall (a fraction)",
                     "a random set of targets (two exactly at the threshold, two missed)",
                     variants,
                     "Count the targets whose error is strictly below 0.1 x their own diameter, "
                     "missed ones as wrong, and divide by the number of targets.", atol=1e-12,
                     show_value=False)  # random cases: the output stays the same
    _say("Correct: the recall at 0.1 x each object's diameter, on three random sets of targets "
         "(strict threshold, missed targets wrong).")


# ----------------------------------------------------------------------------- 06 VSD

class _FixedRenderer:
    """Stands in for ``data.render.Renderer``: a prepared depth image per pose."""

    def __init__(self, images: list[tuple[np.ndarray, np.ndarray]]):
        self.images = images

    def render(self, camera, poses):
        from types import SimpleNamespace

        depth = next(d for T, d in self.images if np.array_equal(T, poses[0]))
        return SimpleNamespace(depth=depth)


def _vsd_case():
    """A 64 x 48 camera; depth of a slanted 'object' at the true and an estimated pose, and a
    test image where a box occludes part of the object and some pixels have no depth."""
    from stablepose.camera import Camera

    camera = Camera(np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]]), 64, 48)
    rows, cols = np.mgrid[0:48, 0:64]

    def object_depth(c0, z0):
        inside = (np.abs(cols - c0) < 14) & (np.abs(rows - 24) < 12)
        return np.where(inside, z0 + 0.002 * (cols - c0), 0.0)

    depth_gt = object_depth(30, 0.60)
    depth_est = object_depth(34, 0.61)
    depth_est += (depth_est > 0) * (0.0008 * (cols - 34) + 0.017 * (rows > 30))  # a tilt, a step
    depth_test = np.where(depth_gt > 0, depth_gt + 0.001, 0.75)
    depth_test[10:20, 14:24] = 0.5                     # an occluder in front of the object
    depth_test[30:33, 20:40] = 0.0                     # no depth
    T_gt = geometry.make_transform(np.eye(3), [0.0, 0.0, 0.6])
    T_est = geometry.make_transform(np.eye(3), [0.004, 0.0, 0.61])
    return camera, T_est, T_gt, depth_est, depth_gt, depth_test


def _vsd_variant(d_est, d_gt, d_test, delta, tau, visibility=True, est_union=True,
                 missing=True, over="union"):
    """VSD from distance images, with optional mistakes (see check_vsd)."""
    miss = (d_test == 0) if missing else np.zeros_like(d_test, dtype=bool)
    if visibility:
        v_gt = (d_gt > 0) & ((d_gt - d_test <= delta) | miss)
        v_est = (d_est > 0) & ((d_est - d_test <= delta) | miss)
        if est_union:
            v_est |= v_gt & (d_est > 0)
    else:
        v_gt, v_est = d_gt > 0, d_est > 0
    inter, union = v_gt & v_est, v_gt | v_est
    bad = np.count_nonzero(np.abs(d_gt - d_est)[inter] >= tau) + np.count_nonzero(union & ~inter)
    return bad / np.count_nonzero(inter if over == "inter" else union)


@_checker("stablepose.metrics:vsd", "stablepose.metrics:vsd_multi")
def check_vsd(answer: Callable) -> None:
    """Exercise 06.5: ``answer(dist_est, dist_gt, dist_test, delta, tau) -> float``, VSD.

    The inputs are *distance* images (H, W), metres from the camera centre, 0 where nothing is
    rendered or the test depth is missing: the model rendered at the estimated and true poses,
    and the test image. Visibility ("bop19"): a pixel of a rendering is visible where it is not
    behind the test surface by more than ``delta`` (or the test has no depth); the estimate is
    also visible on the ground-truth-visible pixels it covers. Then
    ``e = (#{intersection: |d_gt - d_est| >= tau} + #(union - intersection)) / #union``.
    Cases: a tiny rendered scene (64 x 48) with an occluder and missing depth, for two tau.
    The reference is ``stablepose.metrics.vsd`` (with the renderings given).
    """
    from stablepose import metrics
    from stablepose.camera import depth_to_points

    camera, T_est, T_gt, d_est, d_gt, d_test = _vsd_case()
    renderer = _FixedRenderer([(T_est, d_est), (T_gt, d_gt)])

    def distance(depth):
        points, valid = depth_to_points(depth, camera)
        return np.where(valid, np.linalg.norm(np.nan_to_num(points), axis=-1), 0.0)

    dist = [distance(d) for d in (d_est, d_gt, d_test)]
    for tau in (0.02, 0.005):
        name = f"the small scene with tau = {tau * 1000:.0f} mm (delta 15 mm)"
        expected = metrics.vsd(T_est, T_gt, d_test, camera, delta=0.015, tau=tau,
                               renderer=renderer)
        args = (*dist, 0.015, tau)
        _scalar_case(answer, args, expected, "the VSD error in [0, 1]", name, [
            (_vsd_variant(*args, visibility=False),
             "You compared the whole renderings: only their *visible* parts count (a pixel "
             "more than delta behind the test surface is occluded)."),
            (_vsd_variant(*args, est_union=False),
             "The estimate must also count as visible on the ground-truth-visible pixels it "
             "covers (the bop19 mode): v_est |= v_gt & (d_est > 0)."),
            (_vsd_variant(*args, missing=False),
             "Pixels without test depth (0) cannot occlude anything: count them as visible."),
            (_vsd_variant(*args, over="inter"), "Divide by the size of the union of the two "
                                                "visibility masks, not the intersection."),
            (1.0 - expected, "That is 1 - e: VSD is an error (0 = perfect), counting the "
                             "misaligned and the non-overlapping pixels."),
        ], "visible_gt = (d_gt > 0) & ((d_gt - d_test <= delta) | (d_test == 0)), the same for "
           "the estimate, or-ed with visible_gt & (d_est > 0); then count, over the union, the "
           "pixels outside the intersection and those inside with |d_gt - d_est| >= tau.",
            atol=1e-12)
    _say("Correct: your VSD matches metrics.vsd on a scene with an occluder and missing depth.")


# ----------------------------------------------------------------------------- 06 10°10cm

def _ten_ten_cases(rng: np.random.Generator):
    """(name, T_est, T_gt, symmetries (M, 4, 4), axis or None, hint) of Exercise 06.6: each
    case is one that a typical mistake judges wrongly (the hint says which)."""
    T_gt = _pose(rng, (0.03, -0.02, 0.8))
    z = np.array([0.0, 0.0, 1.0])
    none = np.zeros((0, 4, 4))
    nut = _discrete_symmetries(6)[1:]                                  # 6-fold, about z

    def turn(axis, degrees):
        return geometry.make_transform(geometry.rotation_about_axis(axis, np.radians(degrees)),
                                       np.zeros(3))

    flip = turn([1, 0, 0], 180)[None]
    symmetric = ("Its rotation error is the smallest over the symmetric ground truths "
                 "T_gt @ S, S in the identity and every one of `symmetries`.")
    return [
        ("an asymmetric part 6 degrees and 4 cm off", T_gt @ _nudge(6, [0.04, 0, 0]), T_gt,
         none, None, "Both errors are within the limits. (With no symmetries, the set of "
         "ground truths is T_gt alone: did you forget the identity?)"),
        ("an asymmetric part 14 degrees off", T_gt @ _nudge(14, [0.0, 0.01, 0]), T_gt, none,
         None, "The rotation error is the angle of R_gt^T R_est, arccos((trace - 1) / 2), in "
         "degrees; compare it with 10."),
        ("an asymmetric part 3 degrees and 10.5 cm off", T_gt @ _nudge(3, [0.0, 0.105, 0]),
         T_gt, none, None, "The translation error is |t_est - t_gt| in metres; compare it "
         "with 0.10 m (10 cm)."),
        ("a hex nut turned 120 degrees about its axis, 5 degrees off",
         T_gt @ nut[1] @ _nudge(5, [0, 0, 0]), T_gt, nut, None,
         "The nut turned by one of its symmetries looks exactly like the truth. " + symmetric),
        ("a hex nut turned 30 degrees about its axis", T_gt @ turn(z, 30),
         T_gt, nut, None, "30 degrees is halfway between two of the nut's equivalents: the "
         "nearest symmetric ground truth is 30 degrees away."),
        ("a tube spun 73 degrees about its axis, 4 degrees off",
         T_gt @ turn(z, 73) @ turn([1, 0, 0], 4), T_gt, flip, z,
         "Rotation about a continuous symmetry axis cannot be seen: the error is the angle "
         "between the axis as each pose maps it, angle(R_est a, R_gt a)."),
        ("a tube tilted 12 degrees", T_gt @ turn([1, 0, 0], 12), T_gt, flip, z,
         "Tilting the axis can be seen: the angle between R_est a and R_gt a is the tilt."),
        ("a tube turned end over end and spun 40 degrees",
         T_gt @ flip[0] @ turn(z, 40), T_gt, flip, z,
         "The tube's half turn is one of its discrete symmetries: take the axis angle against "
         "every symmetric ground truth T_gt @ S and keep the smallest."),
        ("a flanged cylinder turned end over end", T_gt @ flip[0], T_gt, none, z,
         "This part has a continuous axis but no half turn: its axis is a direction, not a "
         "line. The estimate maps a to -a, 180 degrees from the truth (do not take |cos|)."),
    ]


@_checker("stablepose.metrics:rot_trans_errors", "stablepose.category:category_errors",
          "stablepose.metrics:category_summary")
def check_10deg10cm(answer: Callable) -> None:
    """Exercise 06.6: ``answer(T_est, T_gt, symmetries, axis) -> bool``, the 10°10cm verdict.

    True when the symmetry-aware rotation error is at most 10 degrees and the translation
    error at most 10 cm, as NOCS scores category-level poses: the rotation error is the
    minimum over the ground truths ``T_gt @ S`` (``S`` the identity and each of the (M, 4, 4)
    discrete ``symmetries``) of the angle of ``R_gt^T R_est``, or, for an object with a
    continuous symmetry ``axis`` ((3,) model frame), of the angle between the axis as each
    pose maps it. Cases: asymmetric parts inside and outside each limit, a hex nut turned by
    a symmetry and between two, tubes spun, tilted and flipped, and a flanged cylinder
    (continuous axis, no flip) turned end over end. The references are
    ``stablepose.metrics.rot_trans_errors`` and ``stablepose.category.category_errors``.
    """
    from stablepose import metrics

    rng = np.random.default_rng(66)
    for name, T_est, T_gt, symmetries, axis, hint in _ten_ten_cases(rng):
        truths = [T_gt] + [T_gt @ S for S in symmetries]
        errors = [metrics.rot_trans_errors(T_est, T, axis) for T in truths]
        expected = min(r for r, _ in errors) <= 10.0 and errors[0][1] <= 0.10
        args = (T_est, T_gt, symmetries, None if axis is None else axis.copy())
        result, _ = _call(answer, *(a.copy() if isinstance(a, np.ndarray) else a for a in args))
        if not isinstance(result, (bool, np.bool_)):
            _fail(f"Your function returned {type(result).__name__}; return a bool (True when "
                  "the pose is within 10 degrees and 10 cm).")
        if bool(result) != expected:
            _fail(f"On {name}, your verdict ({bool(result)}) is not the right one.", hint)
    _say("Correct: your 10°10cm verdict is right on asymmetric, discretely symmetric and "
         "continuously symmetric parts.")
