"""Tests for stablepose.metrics: hand-computed cases and brute-force reference implementations."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from conftest import assert_close
from stablepose import metrics
from stablepose.camera import Camera
from stablepose.data.render import Renderer
from stablepose.geometry import make_transform, random_rotation, rotation_about_axis

# A tiny camera for per-pixel reference loops: 32 x 24 pixels.
CAM = Camera.from_intrinsics(60.0, 60.0, 15.5, 11.5, 32, 24)


def pose(R=None, t=(0.0, 0.0, 0.5)) -> np.ndarray:
    return make_transform(np.eye(3) if R is None else R, t)


def random_pose(rng, t_scale=0.05, z=0.6) -> np.ndarray:
    return make_transform(random_rotation(rng), rng.normal(0, t_scale, 3) + [0, 0, z])


def box_points(rng, n=200, size=(0.06, 0.04, 0.02)) -> np.ndarray:
    return (rng.random((n, 3)) - 0.5) * np.asarray(size)


# ----------------------------------------------------------------------------- brute force

def brute_add(T_e, T_g, pts):
    total = 0.0
    for p in pts:
        a = T_e[:3, :3] @ p + T_e[:3, 3]
        b = T_g[:3, :3] @ p + T_g[:3, 3]
        total += math.dist(a, b)
    return total / len(pts)


def brute_adi(T_e, T_g, pts):
    est = [T_e[:3, :3] @ p + T_e[:3, 3] for p in pts]
    total = 0.0
    for p in pts:
        g = T_g[:3, :3] @ p + T_g[:3, 3]
        total += min(math.dist(g, e) for e in est)
    return total / len(pts)


def brute_mssd(T_e, T_g, pts, syms, camera=None):
    best = math.inf
    for S in syms:
        G = T_g @ S
        worst = 0.0
        for p in pts:
            a = T_e[:3, :3] @ p + T_e[:3, 3]
            b = G[:3, :3] @ p + G[:3, 3]
            if camera is not None:  # MSPD: compare pixel positions
                a = (camera.K @ a)[:2] / a[2]
                b = (camera.K @ b)[:2] / b[2]
            worst = max(worst, math.dist(a, b))
        best = min(best, worst)
    return best


def test_point_errors_match_brute_force():
    rng = np.random.default_rng(0)
    pts = box_points(rng, 60)
    syms = [np.eye(4), make_transform(rotation_about_axis([0, 0, 1], np.pi), [0.001, 0, 0]),
            make_transform(rotation_about_axis([1, 0, 0], np.pi), [0, 0, 0])]
    camera = Camera.tless_primesense()
    for _ in range(4):
        T_g = random_pose(rng)
        T_e = T_g @ make_transform(random_rotation(rng) if rng.random() < 0.5 else
                                   rotation_about_axis(rng.normal(size=3), 0.2),
                                   rng.normal(0, 0.01, 3))
        assert_close(metrics.add(T_e, T_g, pts), brute_add(T_e, T_g, pts), rtol=1e-12)
        assert_close(metrics.adi(T_e, T_g, pts), brute_adi(T_e, T_g, pts), rtol=1e-12)
        assert_close(metrics.mssd(T_e, T_g, pts, syms, chunk=2),
                     brute_mssd(T_e, T_g, pts, syms), rtol=1e-12)
        assert_close(metrics.mspd(T_e, T_g, pts, camera, syms, chunk=2),
                     brute_mssd(T_e, T_g, pts, syms, camera), rtol=1e-10)


def test_identity_pose_gives_zero_errors():
    rng = np.random.default_rng(1)
    pts = box_points(rng)
    T = random_pose(rng)
    assert metrics.add(T, T, pts) == 0.0
    assert metrics.adi(T, T, pts) == 0.0
    assert metrics.mssd(T, T, pts) < 1e-15  # T @ identity, then batched: rounding only
    assert metrics.mspd(T, T, pts, CAM) < 1e-12
    assert metrics.re(T, T) == 0.0
    assert metrics.te(T, T) == 0.0


def test_hand_computed_translation_and_rotation():
    rng = np.random.default_rng(2)
    pts = box_points(rng)
    T_g = pose()
    shift = np.array([0.003, -0.004, 0.0])  # 5 mm
    T_e = pose(t=T_g[:3, 3] + shift)
    for f in (metrics.add, metrics.mssd, metrics.te):
        assert_close(f(T_e, T_g, pts) if f is not metrics.te else f(T_e, T_g), 0.005, rtol=1e-12)
    # Points on a circle of radius r rotated by theta about its axis all move 2 r sin(theta/2).
    r, theta = 0.05, 0.3
    a = np.linspace(0, 2 * np.pi, 7, endpoint=False)
    ring = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)])
    T_rot = pose(rotation_about_axis([0, 0, 1], theta))
    assert_close(metrics.add(T_rot, T_g, ring), 2 * r * np.sin(theta / 2), rtol=1e-12)
    assert_close(metrics.re(T_rot, T_g), np.degrees(theta), rtol=1e-12)
    # MSPD of a pure shift along x at depth z is fx * dx / z pixels for every point.
    flat = ring + [0, 0, 0]  # all points at z = 0.5 in the camera
    assert_close(metrics.mspd(pose(t=(0.01, 0, 0.5)), T_g, flat, CAM), 60.0 * 0.01 / 0.5,
                 rtol=1e-12)


def test_adi_never_exceeds_add():
    rng = np.random.default_rng(3)
    pts = box_points(rng, 300)
    for _ in range(20):
        T_g, T_e = random_pose(rng), random_pose(rng)
        assert metrics.adi(T_e, T_g, pts) <= metrics.add(T_e, T_g, pts) + 1e-15


def test_symmetric_equivalents_score_zero():
    # A box with two-fold symmetry about z: points symmetrised so the set maps onto itself.
    rng = np.random.default_rng(4)
    half = box_points(rng, 100)
    flip = rotation_about_axis([0, 0, 1], np.pi)
    pts = np.concatenate([half, half @ flip.T])
    syms = [np.eye(4), make_transform(flip, [0, 0, 0])]
    T_g = random_pose(rng)
    T_e = T_g @ syms[1]
    assert metrics.add(T_e, T_g, pts) > 0.01
    assert metrics.adi(T_e, T_g, pts) < 1e-12
    assert metrics.mssd(T_e, T_g, pts, syms) < 1e-12
    assert metrics.mspd(T_e, T_g, pts, Camera.tless_primesense(), syms) < 1e-8
    assert metrics.mssd(T_e, T_g, pts) > 0.01  # without the symmetry set, no forgiveness


def test_continuous_symmetry_mssd_bounded_by_step():
    # A cylinder about z (radius 3 cm, height 8 cm): any rotation about z is a symmetry.
    rng = np.random.default_rng(5)
    a = rng.uniform(0, 2 * np.pi, 400)
    pts = np.column_stack([0.03 * np.cos(a), 0.03 * np.sin(a), rng.uniform(-0.04, 0.04, 400)])
    diameter = 2 * np.hypot(0.03, 0.04)
    syms = metrics.symmetry_transforms({"symmetries_continuous": [
        {"axis": [0, 0, 1], "offset": [0, 0, 0]}]})
    assert len(syms) == math.ceil(np.pi / 0.01) == 315
    T_g = random_pose(rng)
    for angle in (0.7, 2.0, 4.4):
        T_e = T_g @ make_transform(rotation_about_axis([0, 0, 1], angle), [0, 0, 0])
        assert metrics.add(T_e, T_g, pts) > 0.01
        assert metrics.mssd(T_e, T_g, pts, syms) <= 0.01 * diameter
    exact = T_g @ syms[123]
    assert metrics.mssd(exact, T_g, pts, syms) < 1e-12


def test_re_accurate_near_pi():
    eps = 1e-7
    R = rotation_about_axis([1, 2, 3], np.pi - eps)
    T_e, T_g = pose(R), pose()
    assert abs(metrics.re(T_e, T_g) - (180.0 - np.degrees(eps))) < 1e-9
    assert_close(metrics.re(pose(rotation_about_axis([0, 1, 0], np.pi)), T_g), 180.0, rtol=1e-15)


# ----------------------------------------------------------------------------- symmetry sets

def test_symmetry_transforms_counts_and_identity():
    assert_close(metrics.symmetry_transforms({}), np.eye(4)[None])
    flip = make_transform(rotation_about_axis([1, 0, 0], np.pi), [0, 0, 0])
    assert metrics.symmetry_transforms({"symmetries_discrete": [flip]}).shape == (2, 4, 4)
    both = {"symmetries_discrete": [flip.ravel()],
            "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    S = metrics.symmetry_transforms(both)
    assert S.shape == (2 * 315, 4, 4)
    assert_close(S[0], np.eye(4), atol=1e-15)
    # bop_toolkit's order: all continuous steps C_k for each discrete D_i, products C_k @ D_i.
    C_7 = make_transform(rotation_about_axis([0, 0, 1], 2 * np.pi * 7 / 315), [0, 0, 0])
    assert_close(S[7], C_7, atol=1e-15)
    assert_close(S[315 + 7], C_7 @ flip, atol=1e-15)
    assert metrics.symmetry_transforms(both, continuous_step=0.1).shape == (2 * 32, 4, 4)


def test_symmetry_transforms_map_symmetric_object_onto_itself():
    # Cylinder about an axis parallel to z through o (mm in the file), with a top/bottom flip
    # about the x axis through o. Points at angles 2 pi k / 32 so each discretised rotation
    # (continuous_step 0.1 -> 32 steps) maps the sample set exactly onto itself.
    o_mm = np.array([10.0, 20.0, 30.0])
    o = o_mm / 1000
    Rx = rotation_about_axis([1, 0, 0], np.pi)
    flip = make_transform(Rx, o - Rx @ o)
    flip_mm = flip.copy()
    flip_mm[:3, 3] *= 1000
    entry = {"symmetries_discrete": [list(flip_mm.ravel())],
             "symmetries_continuous": [{"axis": [0, 0, 2.0], "offset": list(o_mm)}]}
    S = metrics.symmetry_transforms(entry, continuous_step=0.1, scale=1e-3)
    assert S.shape == (64, 4, 4)
    a = 2 * np.pi * np.arange(32) / 32
    ring = np.column_stack([0.02 * np.cos(a), 0.02 * np.sin(a), np.zeros(32)])
    pts = np.concatenate([ring + [0, 0, 0.015], ring - [0, 0, 0.015]]) + o
    for T in S:
        moved = pts @ T[:3, :3].T + T[:3, 3]
        nearest = np.min(np.linalg.norm(moved[:, None] - pts[None], axis=2), axis=1)
        assert nearest.max() < 1e-12
    # Without the scale the offset is 1000x too large and the set no longer maps onto itself.
    S_bad = metrics.symmetry_transforms(entry, continuous_step=0.1)
    moved = pts @ S_bad[5, :3, :3].T + S_bad[5, :3, 3]
    assert np.min(np.linalg.norm(moved[:, None] - pts[None], axis=2), axis=1).max() > 0.001


# ----------------------------------------------------------------------------- VSD

class SquareRenderer:
    """Ray-casts a flat square (side ``side``, metres) lying in its model's z = 0 plane."""

    def __init__(self, side: float):
        self.side = side

    def render(self, camera, poses):
        T = np.asarray(poses)[0]
        R, t = T[:3, :3], T[:3, 3]
        v, u = np.mgrid[0:camera.height, 0:camera.width].astype(float)
        rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                         np.ones_like(u)], axis=-1)  # z = 1, so depth = ray parameter
        n = R[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (n @ t) / (rays @ n)
        local = (lam[..., None] * rays - t) @ R
        hit = (lam > 0) & np.all(np.abs(local[..., :2]) <= self.side / 2, axis=-1)
        return SimpleNamespace(depth=np.where(hit, lam, 0.0))


def reference_vsd(depth_est, depth_gt, depth_test, camera, delta, tau, visib_mode="bop19"):
    """Per-pixel loop VSD (BOP 2018 definition, step cost; bop19 visibility: a pixel without
    test depth is visible, bop18: it is not)."""
    missing_visible = visib_mode == "bop19"

    def dist(d, r, c):
        if not d > 0:
            return 0.0
        x = (c - camera.cx) / camera.fx * d
        y = (r - camera.cy) / camera.fy * d
        return math.sqrt(x * x + y * y + d * d)

    union = inter = bad = 0
    for r in range(camera.height):
        for c in range(camera.width):
            de = dist(depth_est[r, c], r, c)
            dg = dist(depth_gt[r, c], r, c)
            dt = dist(depth_test[r, c], r, c)
            unseen = dt == 0 and missing_visible
            vis_g = dg > 0 and (unseen or dg - dt <= delta)
            vis_e = de > 0 and (unseen or de - dt <= delta or vis_g)
            if vis_g or vis_e:
                union += 1
            if vis_g and vis_e:
                inter += 1
                bad += abs(dg - de) >= tau
    return 1.0 if union == 0 else (bad + union - inter) / union


def scene_depth(renderer, T_gt, rng):
    """Test depth: the object at T_gt in front of a far wall, an occluder and missing pixels."""
    depth = renderer.render(CAM, T_gt[None]).depth.copy()
    depth[depth == 0] = 1.0  # a wall 1 m away
    depth[14:20, 12:19] = 0.45  # an occluder in front of part of the object
    depth[rng.random(depth.shape) < 0.05] = 0.0  # missing depth
    return depth


@pytest.mark.parametrize("visib_mode", ["bop19", "bop18"])
def test_vsd_matches_per_pixel_reference(visib_mode):
    rng = np.random.default_rng(6)
    renderer = SquareRenderer(0.12)
    T_g = pose(rotation_about_axis([1, 0.5, 0], 0.4))
    depth_test = scene_depth(renderer, T_g, rng)
    taus = [0.005, 0.02, 0.05]
    errors_seen = []
    for _ in range(6):
        T_e = T_g @ make_transform(rotation_about_axis(rng.normal(size=3), rng.uniform(0, 0.5)),
                                   rng.normal(0, 0.015, 3))
        got = metrics.vsd_multi(T_e, T_g, depth_test, CAM, taus=taus, renderer=renderer,
                                visib_mode=visib_mode)
        d_e = renderer.render(CAM, T_e[None]).depth
        d_g = renderer.render(CAM, T_g[None]).depth
        for tau, e in zip(taus, got, strict=True):
            assert_close(e, reference_vsd(d_e, d_g, depth_test, CAM, 0.015, tau, visib_mode),
                         rtol=1e-12)
        assert_close(metrics.vsd(T_e, T_g, depth_test, CAM, tau=0.02, renderer=renderer,
                                 visib_mode=visib_mode), got[1])
        errors_seen.extend(got)
    assert np.mean([0.0 < e < 1.0 for e in errors_seen]) > 0.5  # mostly non-trivial cases
    assert np.all(np.diff(got) <= 0)  # a looser tolerance never gives a larger error


def test_vsd_zero_at_ground_truth_and_one_off_image():
    rng = np.random.default_rng(7)
    renderer = SquareRenderer(0.12)
    T_g = pose(rotation_about_axis([0, 1, 0], 0.3))
    depth_test = scene_depth(renderer, T_g, rng)
    assert metrics.vsd(T_g, T_g, depth_test, CAM, renderer=renderer) == 0.0
    off = pose(t=(2.0, 0.0, 0.5))  # projects far outside the 32 x 24 image
    assert metrics.vsd(off, T_g, depth_test, CAM, renderer=renderer) == 1.0
    # Both outside the image: empty union, error 1 by definition.
    assert metrics.vsd(off, off, depth_test, CAM, renderer=renderer) == 1.0
    # An estimate 5 cm behind the (unoccluded) ground truth: covered pixels all misaligned.
    clear = renderer.render(CAM, T_g[None]).depth
    behind = T_g.copy()
    behind[2, 3] += 0.05
    assert metrics.vsd(behind, T_g, clear, CAM, renderer=renderer) == 1.0
    assert metrics.vsd(behind, T_g, clear, CAM, tau=0.2, renderer=renderer) < 0.5


def test_vsd_with_the_kit_renderer():
    box = trimesh.creation.box(extents=(0.12, 0.08, 0.05))
    renderer = Renderer([box])
    rng = np.random.default_rng(14)
    T_g = pose(rotation_about_axis([1, 1, 0], 0.5))
    depth_test = scene_depth(renderer, T_g, rng)
    assert metrics.vsd(T_g, T_g, depth_test, CAM, box) == 0.0
    assert metrics.vsd(pose(t=(2.0, 0, 0.5)), T_g, depth_test, CAM, box) == 1.0
    T_e = T_g @ make_transform(rotation_about_axis([0, 1, 0], 0.2), [0.01, 0, 0.005])
    got = metrics.vsd_multi(T_e, T_g, depth_test, CAM, box, taus=[0.01, 0.03])
    d_e = renderer.render(CAM, T_e[None]).depth
    d_g = renderer.render(CAM, T_g[None]).depth
    want = [reference_vsd(d_e, d_g, depth_test, CAM, 0.015, tau) for tau in (0.01, 0.03)]
    assert_close(got, want, rtol=1e-12)
    assert 0.0 < got[1] < got[0] < 1.0
    assert_close(metrics.vsd_multi(T_e, T_g, depth_test, CAM, taus=[0.01, 0.03],
                                   renderer=renderer), got)


def test_bop19_vsd_taus():
    assert_close(metrics.bop19_vsd_taus(0.2), 0.2 * np.arange(1, 11) * 0.05, rtol=1e-12)


def test_pose_errors_record_and_missed():
    rng = np.random.default_rng(8)
    renderer = SquareRenderer(0.12)
    T_g = pose(rotation_about_axis([0, 1, 0], 0.3))
    depth_test = scene_depth(renderer, T_g, rng)
    pts = (rng.random((100, 3)) - 0.5) * [0.12, 0.12, 0.0]
    T_e = T_g @ make_transform(np.eye(3), [0.004, 0, 0])
    rec = metrics.pose_errors(T_e, T_g, pts, 0.17, camera=CAM, depth_test=depth_test,
                              renderer=renderer, visib_fract=0.8)
    assert_close(rec.add, 0.004, rtol=1e-12)
    assert_close(rec.mssd, 0.004, rtol=1e-12)
    assert rec.image_width == 32 and rec.visib_fract == 0.8
    # SiSo (BOP 2018) with bop18 visibility; the missing pixels make the modes differ here.
    assert_close(rec.vsd, metrics.vsd(T_e, T_g, depth_test, CAM, renderer=renderer,
                                      visib_mode="bop18"))
    assert rec.vsd != metrics.vsd(T_e, T_g, depth_test, CAM, renderer=renderer)
    assert_close(rec.vsd_bop19, metrics.vsd_multi(T_e, T_g, depth_test, CAM, renderer=renderer,
                                                  taus=metrics.bop19_vsd_taus(0.17)))
    missed = metrics.pose_errors(None, T_g, pts, 0.17, camera=CAM)
    assert missed.add == missed.mspd == math.inf and missed.vsd is None
    with pytest.raises(ValueError, match="renderer"):
        metrics.pose_errors(T_e, T_g, pts, 0.17, camera=CAM, depth_test=depth_test)


# ----------------------------------------------------------------------------- recalls

def test_recall_small_lists():
    assert metrics.recall([0.1, 0.2, 0.3, math.inf, math.nan], 0.25) == 0.4
    assert metrics.recall([0.1, 0.2], 0.2) == 0.5  # strictly below
    assert metrics.recall([1.0, 1.0, 3.0], [2.0, 0.5, 4.0]) == pytest.approx(2 / 3)


def test_paired_recall_gain_hand_computed():
    # A right where B is wrong on targets 0 and 1, B right where A is wrong on target 2, both
    # right on 3, both wrong on 4 (inf, NaN): differences +1, +1, -1, 0, 0.
    a = [0.1, 0.1, 0.5, 0.1, math.inf]
    b = [0.5, 0.5, 0.1, 0.1, math.nan]
    gain, se = metrics.paired_recall_gain(a, b, 0.3)
    diff = np.array([1, 1, -1, 0, 0.0])
    assert gain == pytest.approx(metrics.recall(a, 0.3) - metrics.recall(b, 0.3)) == 0.2
    assert se == pytest.approx(diff.std(ddof=1) / math.sqrt(5))
    # Pairing: a method against itself has no noise, where two independent recalls would.
    assert metrics.paired_recall_gain(a, a, 0.3) == (0.0, 0.0)
    assert math.isnan(metrics.paired_recall_gain([0.1], [0.5], 0.3)[1])
    # Two runs of each (seeds): each target's difference averaged over the pairs first.
    gain, se = metrics.paired_recall_gain([a, b], [b, b], 0.3)
    halves = np.array([0.5, 0.5, -0.5, 0, 0.0])
    assert gain == pytest.approx(0.1) and se == pytest.approx(halves.std(ddof=1) / math.sqrt(5))
    # Per-target thresholds: 3 is wrong under 2, right under 4.
    assert metrics.paired_recall_gain([1.0, 3.0], [3.0, 3.0], [2.0, 4.0])[0] == 0.5
    with pytest.raises(ValueError, match="errors_b"):
        metrics.paired_recall_gain([0.1, 0.2], [0.1], 0.3)
    with pytest.raises(ValueError, match="threshold"):
        metrics.paired_recall_gain([0.1, 0.2], [0.1, 0.2], [0.3])


def test_compute_recalls_hand_computed():
    d = 0.1
    good = metrics.ErrorRecord(d, add=0.005, adi=0.004, vsd=0.2, vsd_bop19=(0.0,) * 10,
                               mssd=0.001, mspd=1.0)
    missed = metrics.ErrorRecord.missed(d)
    hidden = metrics.ErrorRecord(d, visib_fract=0.05, add=0.0, adi=0.0, vsd=0.0,
                                 vsd_bop19=(0.0,) * 10, mssd=0.0, mspd=0.0)
    # add 0.2 d (wrong), adi 0.09 d (right), vsd 0.3 (wrong: strict), e_VSD 0.25 at every tau
    # (right for thresholds 0.3..0.5: 5 of 10), mssd 0.275 d (5 of 10), mspd 26 px in a
    # 1280 px image (thresholds 10..100 px: right for 30..100, 8 of 10).
    mixed = metrics.ErrorRecord(d, image_width=1280, add=0.02, adi=0.009, vsd=0.3,
                                vsd_bop19=(0.25,) * 10, mssd=0.0275, mspd=26.0)
    out = metrics.compute_recalls([good, missed, hidden, mixed])
    expected = {"n_targets": 3, "add": 1 / 3, "adi": 2 / 3, "vsd": 1 / 3, "ar_vsd": 0.5,
                "ar_mssd": 0.5, "ar_mspd": 0.6, "ar": (0.5 + 0.5 + 0.6) / 3}
    assert out.keys() == expected.keys()
    for k, v in expected.items():
        assert_close(out[k], v, rtol=1e-12, what=k)
    # ar_vsd averages over (tau, threshold) pairs: errors growing with tau index.
    ramp = metrics.ErrorRecord(d, vsd_bop19=tuple(np.linspace(0.0, 0.9, 10)))
    e = np.linspace(0.0, 0.9, 10)
    want = np.mean([[ei < th for th in metrics.BOP19_FRACTIONS] for ei in e])
    assert_close(metrics.compute_recalls([ramp])["ar_vsd"], want)
    assert metrics.compute_recalls([ramp]).keys() == {"n_targets", "ar_vsd"}


def test_compute_recalls_rejects_inconsistent_records():
    with pytest.raises(ValueError, match="add"):
        metrics.compute_recalls([metrics.ErrorRecord(0.1, add=0.0), metrics.ErrorRecord(0.1)])
    with pytest.raises(ValueError, match="visible"):
        metrics.compute_recalls([metrics.ErrorRecord(0.1, visib_fract=0.0, add=0.0)])
    with pytest.raises(ValueError, match="vsd_bop19"):
        metrics.ErrorRecord(0.1, vsd_bop19=(0.0,) * 3)


# ----------------------------------------------------------------------------- category level

def test_rot_trans_errors_with_symmetry_axis():
    rng = np.random.default_rng(9)
    T_g = random_pose(rng)
    spun = T_g @ make_transform(rotation_about_axis([0, 1, 0], 2.5), [0, 0, 0])
    r, t = metrics.rot_trans_errors(spun, T_g, symmetry_axis=[0, 1, 0])
    assert r < 1e-6 and t < 1e-15
    assert_close(metrics.rot_trans_errors(spun, T_g)[0], np.degrees(2.5), rtol=1e-12)
    tilted = T_g @ make_transform(rotation_about_axis([1, 0, 0], np.radians(30)), [0, 0, 0.03])
    r, t = metrics.rot_trans_errors(tilted, T_g, symmetry_axis=[0, 2, 0])
    assert_close(r, 30.0, rtol=1e-12)
    assert_close(t, 0.03, rtol=1e-12)


def monte_carlo_iou(size_a, T_a, size_b, T_b, n=200_000, seed=0):
    rng = np.random.default_rng(seed)
    local = (rng.random((n, 3)) - 0.5) * size_a
    pts = local @ T_a[:3, :3].T + T_a[:3, 3]
    in_b = np.all(np.abs((pts - T_b[:3, 3]) @ T_b[:3, :3]) <= np.asarray(size_b) / 2, axis=1)
    inter = in_b.mean() * np.prod(size_a)
    return inter / (np.prod(size_a) + np.prod(size_b) - inter)


def test_box_iou_exact_cases():
    s = np.array([0.2, 0.1, 0.3])
    T = random_pose(np.random.default_rng(10))
    assert_close(metrics.box_iou(s, T, s, T), 1.0, rtol=1e-9)
    half = T @ make_transform(np.eye(3), [0.1, 0, 0])  # shifted by half the x edge
    assert_close(metrics.box_iou(s, T, s, half), 1 / 3, rtol=1e-9)
    touching = T @ make_transform(np.eye(3), [0.2, 0, 0])
    assert metrics.box_iou(s, T, s, touching) == 0.0
    far = T @ make_transform(np.eye(3), [1.0, 0.5, 0])
    assert metrics.box_iou(s, T, s, far) == 0.0
    assert_close(metrics.box_iou(s, T, s / 2, T), 1 / 8, rtol=1e-9)  # nested
    # A unit cube and its copy turned 45 deg about z meet in an octagonal prism: IoU 1/sqrt 2.
    cube = np.ones(3)
    turned = make_transform(rotation_about_axis([0, 0, 1], np.pi / 4), [0, 0, 0])
    assert_close(metrics.box_iou(cube, np.eye(4), cube, turned), 1 / np.sqrt(2), rtol=1e-9)


def test_box_iou_matches_monte_carlo():
    rng = np.random.default_rng(11)
    for _ in range(3):
        sa, sb = rng.uniform(0.05, 0.2, 3), rng.uniform(0.05, 0.2, 3)
        T_a = random_pose(rng, t_scale=0.0)
        T_b = random_pose(rng, t_scale=0.03)
        exact = metrics.box_iou(sa, T_a, sb, T_b)
        assert 0.0 < exact < 1.0
        assert abs(exact - monte_carlo_iou(sa, T_a, sb, T_b)) < 0.01
        assert_close(metrics.box_iou(sb, T_b, sa, T_a), exact, rtol=1e-9)


def test_category_summary_known_lists():
    out = metrics.category_summary([5.0, 10.0, 20.0, 1.0], [0.05, 0.02, 0.01, 0.2],
                                   [0.9, 0.25, 0.1, 0.5])
    assert out == pytest.approx({"acc_10deg10cm": 0.5, "iou25": 0.75, "r_err_deg": 9.0,
                                 "t_err_m": 0.07})


# ----------------------------------------------------------------------------- bad input

def test_bad_input_raises_value_error():
    rng = np.random.default_rng(12)
    pts = box_points(rng, 20)
    T = pose()
    nan = T.copy()
    nan[0, 3] = np.nan
    scaled = T.copy()
    scaled[:3, :3] *= 1.1
    mirror = T.copy()
    mirror[0, 0] = -1.0
    last_row = T.copy()
    last_row[3, 0] = 0.5
    cases = [
        (metrics.add, (np.eye(3), T, pts), "T_est"),
        (metrics.add, (nan, T, pts), "NaN"),
        (metrics.adi, (T, scaled, pts), "rotation"),
        (metrics.mssd, (mirror, T, pts), "det"),
        (metrics.re, (last_row, T), "last row"),
        (metrics.add, (T, T, pts[:, :2]), "model_points"),
        (metrics.adi, (T, T, np.zeros((0, 3))), "model_points"),
        (metrics.mssd, (T, T, pts, [scaled]), "symmetries"),
        (metrics.mssd, (T, T, pts, np.eye(4)), "symmetries"),
        (metrics.mssd, (T, T, pts, [pose(t=(0, 0, 0.01))]), "identity"),
        (metrics.mspd, (T, T, pts, CAM, [pose(t=(0, 0, 0.01))]), "identity"),
        (metrics.mspd, (T, T, pts, "camera"), "camera"),
        (metrics.mssd, (T, T, pts, None, -1), "chunk"),
        (metrics.mspd, (T, pose(t=(0, 0, -1)), pts, CAM), "behind"),
        (metrics.vsd, (T, T, np.zeros((10, 10)), CAM, None), "depth_test"),
        (metrics.vsd, (T, T, np.zeros((24, 32)), CAM, None), "model"),
        (metrics.vsd, (T, T, np.full((24, 32), 800.0), CAM, None), "expected metres"),
        (lambda d: metrics.ErrorRecord(d, image_width=0), (0.1,), "image_width"),
        (metrics.vsd_multi, (T, T, np.zeros((24, 32)), CAM, None, [-0.01]), "taus"),
        (metrics.recall, ([], 0.1), "errors"),
        (metrics.recall, ([0.1, 0.2], [0.1, 0.2, 0.3]), "threshold"),
        (metrics.box_iou, ([0.1, -0.1, 0.1], T, [0.1] * 3, T), "size_a"),
        (metrics.box_iou, ([0.1] * 3, T, [0.1] * 3, scaled), "T_b"),
        (metrics.rot_trans_errors, (T, T, [0, 0, 0]), "symmetry_axis"),
        (metrics.category_summary, ([1.0], [0.1, 0.2], [0.5]), "equal"),
        (metrics.symmetry_transforms, ({"symmetries_discrete": [[1, 0, 0]]},), "16"),
        (metrics.symmetry_transforms, ({"symmetries_discrete": [np.eye(4) * 2]},), "last row"),
        (metrics.symmetry_transforms, ({"symmetries_continuous": [{"axis": [0, 0, 1]}]},),
         "offset"),
        (metrics.symmetry_transforms, ({"symmetries_continuous": [
            {"axis": [0, 0, 0], "offset": [0, 0, 0]}]},), "axis"),
        (metrics.symmetry_transforms, ([],), "mapping"),
        (metrics.ErrorRecord, (-0.1,), "diameter"),
        (metrics.ErrorRecord, (None,), "diameter"),
        (metrics.ErrorRecord, (0.1, 1.5), "visib_fract"),
    ]
    for func, args, match in cases:
        with pytest.raises(ValueError, match=match):
            func(*args)


def test_mspd_estimate_behind_camera_is_inf():
    rng = np.random.default_rng(13)
    pts = box_points(rng, 20)
    assert metrics.mspd(pose(t=(0, 0, -0.5)), pose(), pts, CAM) == math.inf
