"""Tests for stablepose.refine: coarse-to-fine ICP of a model onto an object crop."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from stablepose import refine
from stablepose.baselines import model_cloud, render_crop
from stablepose.data.shapes import make_part
from stablepose.geometry import (
    apply,
    compose,
    invert,
    make_transform,
    random_rotation,
    rotation_about_axis,
)
from stablepose.metrics import adi, re, te


def _pose(rng: np.random.Generator, z: float = 0.7) -> np.ndarray:
    return make_transform(random_rotation(rng), [rng.uniform(-0.03, 0.03),
                                                 rng.uniform(-0.03, 0.03), z])


def _perturbation(rng: np.random.Generator, degrees: float = 5.0, metres: float = 0.005):
    """A model-frame motion of exactly ``degrees`` about a random axis and ``metres``."""
    direction = rng.normal(size=3)
    return make_transform(rotation_about_axis(rng.normal(size=3), np.radians(degrees)),
                          metres * direction / np.linalg.norm(direction))


@pytest.fixture(scope="module")
def bracket():
    """l_bracket (asymmetric, 8 mm thick legs): model cloud, a clean crop and its pose."""
    part = make_part("l_bracket")
    points, normals = model_cloud(part.mesh, 800, seed=0)
    T = _pose(np.random.default_rng(1))
    scene_points, scene_normals = render_crop(part.mesh, T)
    return part, points, normals, T, scene_points, scene_normals


@pytest.mark.parametrize("name", ["l_bracket", "stepped_block"])
def test_converges_from_5deg_5mm(name):
    part = make_part(name)
    points, normals = model_cloud(part.mesh, 800, seed=0)
    rng = np.random.default_rng(2)
    for _ in range(2):
        T = _pose(rng)
        scene_points, scene_normals = render_crop(part.mesh, T)
        T0 = compose(T, _perturbation(rng))
        assert re(T0, T) > 4.9 and te(T0, T) > 0.001  # really perturbed
        T_ref, fitness, rmse = refine.refine_icp(T0, scene_points, scene_normals, points,
                                                 normals, diameter=part.diameter)
        assert re(T_ref, T) < 0.5, f"{name}: rotation error {re(T_ref, T):.3f} deg"
        assert te(T_ref, T) < 0.001, f"{name}: translation error {te(T_ref, T) * 1e3:.3f} mm"
        assert fitness > 0.8 and rmse < 0.001


def test_pose_convention_model_to_camera(bracket):
    """The result maps model to camera: posed model points land on the scene points."""
    part, points, normals, T, scene_points, scene_normals = bracket
    T0 = compose(T, _perturbation(np.random.default_rng(3), 3.0, 0.003))
    T_ref, _, _ = refine.refine_icp(T0, scene_points, scene_normals, points, normals)
    assert te(T_ref, T) < 0.001
    assert te(invert(T_ref), T) > 0.3  # the inverse (camera to model) is nowhere near
    # It explains the scene as well as the truth does.
    fit_ref = refine.evaluate_fit(T_ref, scene_points, points, normals, 0.001)[0]
    assert fit_ref > refine.evaluate_fit(T, scene_points, points, normals, 0.001)[0] - 0.02


def test_stays_at_the_truth(bracket):
    part, points, normals, T, scene_points, scene_normals = bracket
    T_ref, fitness, _ = refine.refine_icp(T, scene_points, scene_normals, points, normals)
    assert re(T_ref, T) < 0.1 and te(T_ref, T) < 2e-4
    # Camera-facing but self-occluded model points have no partner: fitness < 1 at the truth.
    assert fitness > 0.7


def test_back_face_culling_removes_the_thin_part_bias(bracket):
    """Without normals the far side of the 8 mm legs pulls the pose through the part."""
    part, points, normals, T, scene_points, scene_normals = bracket
    T0 = compose(T, _perturbation(np.random.default_rng(4), 2.0, 0.002))
    culled, _, _ = refine.refine_icp(T0, scene_points, scene_normals, points, normals)
    every, _, _ = refine.refine_icp(T0, scene_points, scene_normals, points, None,
                                    diameter=part.diameter)
    assert te(culled, T) < 0.5 * te(every, T)


def test_sliding_directions_do_not_blow_up():
    """A tube slides along and about its axis: point-to-plane's normal equations are singular
    there. Open3D alone jumps away from a 5 deg / 5 mm start; refine_icp stays on the part."""
    part = make_part("tube")
    points, normals = model_cloud(part.mesh, 500, seed=0)
    rng = np.random.default_rng(3)
    for _ in range(3):
        T = make_transform(random_rotation(rng), [0.0, 0.0, 0.7])
        scene_points, scene_normals = render_crop(part.mesh, T)
        T_ref, fitness, _ = refine.refine_icp(compose(T, _perturbation(rng)), scene_points,
                                              scene_normals, points, normals)
        assert adi(T_ref, T, points) < 0.05 * part.diameter
        assert fitness > 0.3  # plain Open3D point-to-plane ends at 0 here


def test_thinned_scene_converges_like_the_full_one(bracket, monkeypatch):
    """A scene above MAX_SCENE_POINTS is registered on an even stride of it: same pose."""
    part, points, normals, T, scene_points, scene_normals = bracket
    T0 = compose(T, _perturbation(np.random.default_rng(6)))
    full, _, _ = refine.refine_icp(T0, scene_points, scene_normals, points, normals)
    monkeypatch.setattr(refine, "MAX_SCENE_POINTS", len(scene_points) // 4)
    thinned, fitness, _ = refine.refine_icp(T0, scene_points, scene_normals, points, normals)
    assert re(thinned, T) < 0.5 and te(thinned, T) < 0.001
    assert re(thinned, full) < 0.2 and te(thinned, full) < 0.0005
    assert fitness > 0.7  # as at the truth (test_stays_at_the_truth): self-occlusion


def test_point_to_point_and_single_stage(bracket):
    part, points, normals, T, scene_points, scene_normals = bracket
    T0 = compose(T, _perturbation(np.random.default_rng(5), 2.0, 0.002))
    T_pp, _, _ = refine.refine_icp(T0, scene_points, None, points, normals,
                                   method="point_to_point")
    assert te(T_pp, T) < 0.002 and re(T_pp, T) < 1.5
    T_one, _, _ = refine.refine_icp(T0, scene_points, scene_normals, points, normals,
                                    max_correspondence=0.01)
    assert te(T_one, T) < 0.001


def test_deterministic(bracket):
    part, points, normals, T, scene_points, scene_normals = bracket
    T0 = compose(T, _perturbation(np.random.default_rng(6)))
    a = refine.refine_icp(T0, scene_points, scene_normals, points, normals)
    b = refine.refine_icp(T0, scene_points, scene_normals, points, normals)
    assert a[0].tobytes() == b[0].tobytes() and a[1:] == b[1:]


def test_evaluate_fit(bracket):
    part, points, normals, T, scene_points, scene_normals = bracket
    good, rmse = refine.evaluate_fit(T, scene_points, points, normals, 0.0025)
    assert good > 0.7 and 0 <= rmse < 0.0025
    T_off = compose(T, make_transform(rotation_about_axis([0.0, 0.0, 1.0], 0.3), np.zeros(3)))
    assert refine.evaluate_fit(T_off, scene_points, points, normals, 0.0025)[0] < good - 0.2
    far = compose(make_transform(np.eye(3), [0.0, 0.0, 0.5]), T)
    assert refine.evaluate_fit(far, scene_points, points, normals, 0.0025) == (0.0, 0.0)


def test_cloud_diameter():
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(300, 3))
    assert refine.cloud_diameter(cloud) == pytest.approx(pdist(cloud).max(), rel=1e-12)
    flat = np.c_[rng.normal(size=(50, 2)), np.zeros(50)]  # degenerate hull: all pairs
    assert refine.cloud_diameter(flat) == pytest.approx(pdist(flat).max(), rel=1e-12)
    assert refine.cloud_diameter(make_part("l_bracket").mesh.vertices) == pytest.approx(
        make_part("l_bracket").diameter, rel=1e-9)


def test_bad_input(bracket):
    part, points, normals, T, scene_points, scene_normals = bracket
    args = (scene_points, scene_normals, points, normals)
    with pytest.raises(ValueError, match="T_init"):
        refine.refine_icp(np.eye(3), *args)
    with pytest.raises(ValueError, match="T_init"):
        refine.refine_icp(np.diag([1.0, 1.0, -1.0, 1.0]), *args)  # a reflection
    with pytest.raises(ValueError, match="scene_points"):
        refine.refine_icp(T, scene_points[:, :2], scene_normals, points, normals)
    bad = scene_points.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        refine.refine_icp(T, bad, scene_normals, points, normals)
    with pytest.raises(ValueError, match="scene_normals"):
        refine.refine_icp(T, scene_points, scene_normals[1:], points, normals)
    with pytest.raises(ValueError, match="scene_normals"):
        refine.refine_icp(T, scene_points, np.zeros_like(scene_points), points, normals)
    with pytest.raises(ValueError, match="scene_normals"):
        refine.refine_icp(T, scene_points, None, points, normals)  # point-to-plane needs them
    with pytest.raises(ValueError, match="model_points"):
        refine.refine_icp(T, scene_points, scene_normals, np.zeros((0, 3)), None)
    with pytest.raises(ValueError, match="method"):
        refine.refine_icp(T, *args, method="plane")
    with pytest.raises(ValueError, match="iterations"):
        refine.refine_icp(T, *args, iterations=0)
    with pytest.raises(ValueError, match="max_correspondence"):
        refine.refine_icp(T, *args, max_correspondence=[0.01, -0.005])
    with pytest.raises(ValueError, match="diameter"):
        refine.refine_icp(T, *args, diameter=0.0)
    with pytest.raises(ValueError, match="max_correspondence"):
        refine.evaluate_fit(T, scene_points, points, normals, "far")


def test_one_scene_serves_several_poses(bracket):
    """An IcpScene's trees are built once: refining two poses on it gives what two
    refine_icp calls give, and its fit is evaluate_fit's."""
    part, points, normals, T, scene_points, scene_normals = bracket
    rng = np.random.default_rng(7)
    starts = [compose(T, _perturbation(rng)) for _ in range(2)]
    scene = refine.IcpScene(scene_points, scene_normals)
    for T0 in starts:
        shared = scene.refine(T0, points, normals)
        alone = refine.refine_icp(T0, scene_points, scene_normals, points, normals)
        assert shared[0].tobytes() == alone[0].tobytes() and shared[1:] == alone[1:]
        assert re(shared[0], T) < 0.5
    assert scene.fit(T, points, normals, 0.0025) == refine.evaluate_fit(
        T, scene_points, points, normals, 0.0025)


def test_refine_best_keeps_the_best_start_and_screens_hopeless_ones(bracket, monkeypatch):
    """refine_best gives what refine gives for the winning start; a start far off the crop
    stops after the wide stages (it never reaches the fine ones)."""
    part, points, normals, T, scene_points, scene_normals = bracket
    rng = np.random.default_rng(8)
    near = compose(T, _perturbation(rng))
    away = make_transform(rotation_about_axis([1.0, 0.0, 0.0], np.pi), T[:3, 3] + [0.3, 0, 0])
    scene = refine.IcpScene(scene_points, scene_normals)
    fine_runs = []
    stages = refine.IcpScene._stages

    def spy(self, T0, model, model_n, distances, which, *args):
        if len(distances) - 1 in which:
            fine_runs.append(list(which))
        return stages(self, T0, model, model_n, distances, which, *args)

    monkeypatch.setattr(refine.IcpScene, "_stages", spy)
    index, T_best, fitness, rmse = scene.refine_best([away, near], points, normals)
    assert index == 1 and fine_runs == [[2, 3]]
    alone = scene.refine(near, points, normals)
    assert T_best.tobytes() == alone[0].tobytes() and (fitness, rmse) == alone[1:]
    assert re(T_best, T) < 0.5 and te(T_best, T) < 0.001
    # Two starts that tie: both pass the screen, the earlier one wins.
    fine_runs.clear()
    assert scene.refine_best([near, near], points, normals)[0] == 0 and len(fine_runs) == 2
    # A start a few degrees worse is within the margin after the wide stages: it is finished
    # too, not dropped for being second.
    fine_runs.clear()
    scene.refine_best([near, compose(near, _perturbation(rng, 3.0, 0.002))], points, normals)
    assert len(fine_runs) == 2
    # One start: no screening, the result is refine's.
    assert scene.refine_best([near], points, normals)[1].tobytes() == alone[0].tobytes()
    with pytest.raises(ValueError, match="starts"):
        scene.refine_best([], points, normals)
    with pytest.raises(ValueError, match="starts\\[0\\]"):
        scene.refine_best([np.eye(3)], points, normals)
    # Too few stages to screen after SCREEN_AFTER of them: every start runs every stage.
    monkeypatch.setattr(refine, "ICP_STAGES", (0.05, 0.025))
    fine_runs.clear()
    assert scene.refine_best([away, near], points, normals)[0] == 1
    assert fine_runs == [[0, 1], [0, 1]]


@pytest.mark.parametrize("plane", [False, True])
def test_compiled_step_is_open3ds(plane):
    """The compiled ICP step solves what Open3D's estimators solve, to round-off; with fewer
    than three pairs it is the identity, and a point-to-plane step that slides the model
    farther than the correspondence distance falls back to the point-to-point one."""
    import open3d as o3d

    from stablepose.kernels import align_step

    rng = np.random.default_rng(3)
    ours = rng.normal(size=(200, 3)) * 0.03
    normals = rng.normal(size=(200, 3))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    partners = rng.permutation(200)
    theirs = np.empty_like(ours)                   # ours[i]'s partner is theirs[partners[i]]
    theirs[partners] = apply(make_transform(rotation_about_axis([0.2, -0.1, 0.3], 0.05),
                                            [0.004, -0.002, 0.003]), ours)
    theirs += rng.normal(size=theirs.shape) * 3e-4
    squared = rng.uniform(0, 2e-4, 200)            # pairs beyond 1 cm are dropped
    found = squared <= 1e-4
    regs = o3d.pipelines.registration
    estimation = (regs.TransformationEstimationPointToPlane() if plane
                  else regs.TransformationEstimationPointToPoint(False))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(theirs))
    target.normals = o3d.utility.Vector3dVector(normals)
    pairs = o3d.utility.Vector2iVector(
        np.column_stack([np.flatnonzero(found), partners[found]]).astype(np.int32))
    expected = np.asarray(estimation.compute_transformation(
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ours)), target, pairs))
    delta, motion, n_pairs = align_step(ours, squared, partners, theirs, normals, 0.01, plane)
    assert n_pairs == found.sum()
    np.testing.assert_allclose(delta, expected, atol=1e-12)
    assert motion == pytest.approx(np.linalg.norm(apply(delta, ours) - ours, axis=1).max())

    few = np.full(200, 1.0)
    few[:2] = 0.0
    delta, motion, n_pairs = align_step(ours, few, partners, theirs, normals, 0.01, plane)
    assert n_pairs == 2 and motion == 0.0 and np.array_equal(delta, np.eye(4))


def test_compiled_point_to_plane_falls_back_on_a_sliding_direction():
    """Pairs on one plane leave the in-plane motions free: the 6x6 system is singular and the
    step is the point-to-point one."""
    from stablepose.kernels import align_step

    rng = np.random.default_rng(4)
    ours = np.column_stack([rng.uniform(-0.02, 0.02, (100, 2)), np.zeros(100)])
    theirs = ours + [0.003, 0.001, 0.002]
    normals = np.tile([0.0, 0.0, 1.0], (100, 1))
    squared, partners = np.zeros(100), np.arange(100)
    plane = align_step(ours, squared, partners, theirs, normals, 0.01, True)[0]
    point = align_step(ours, squared, partners, theirs, normals, 0.01, False)[0]
    np.testing.assert_allclose(plane, point, atol=1e-12)
    np.testing.assert_allclose(point[:3, 3], [0.003, 0.001, 0.002], atol=1e-12)


@pytest.mark.parametrize("distance", [0.002, 0.01, 0.05])
def test_grid_search_finds_the_nearest_point_within_the_distance(distance):
    """The grid's answer is the brute-force nearest point whenever one lies within the
    distance, and "none" (inf, -1) otherwise; queries far outside the grid find nothing;
    the scene's search gives the k-d tree's answers within the distance."""
    from scipy.spatial.distance import cdist

    from stablepose.kernels import build_grid, grid_nearest

    rng = np.random.default_rng(5)
    points = rng.uniform(-0.05, 0.05, (3000, 3)) * [1.0, 1.0, 0.2]
    points[:10] = np.round(points[:10], 2)                    # on cell boundaries
    queries = np.vstack([rng.uniform(-0.06, 0.06, (400, 3)), [[5.0, -5.0, 1e6]]])
    cell = max(distance, 0.1 / refine.GRID_CELLS)
    squared, index = grid_nearest(queries, *build_grid(points, cell), cell, distance)
    gaps = cdist(queries, points, "sqeuclidean")
    within = gaps.min(axis=1) <= distance ** 2
    assert 0 < within.sum() < len(queries)
    np.testing.assert_array_equal(index[within], gaps[within].argmin(axis=1))
    np.testing.assert_allclose(squared[within], gaps[within].min(axis=1), rtol=1e-12)
    assert np.all(np.isinf(squared[~within])) and np.all(index[~within] == -1)

    search = refine._SceneSearch(points)
    for d in (distance, 0.5):     # the grid, and the k-d tree for a wide distance
        s, i = search.query(queries, d)
        near = gaps.min(axis=1) <= d ** 2
        np.testing.assert_array_equal(i[near], gaps[near].argmin(axis=1))
        np.testing.assert_allclose(s[near], gaps[near].min(axis=1), rtol=1e-9)
        assert np.all(np.isinf(s[~near])) and np.all(i[~near] == -1)
    assert bool(search._grids) == (distance < refine.GRID_FRACTION * np.ptp(points, 0).max())
    assert search._tree is not None


@pytest.mark.parametrize("leaf_size", [1, 4, 32, 5000])
@pytest.mark.parametrize("distance", [0.003, 0.02, 1.0])
def test_tree_search_finds_the_nearest_point_within_the_distance(leaf_size, distance):
    """The k-d tree's answer is the brute-force nearest point whenever one lies within the
    distance (ties included: points repeated, on one plane, on a grid of equal coordinates),
    and "none" (inf, -1) otherwise, for every leaf size, a single point and a far query."""
    from scipy.spatial.distance import cdist

    from stablepose.kernels import build_tree, tree_nearest

    rng = np.random.default_rng(6)
    surface = rng.uniform(-0.05, 0.05, (2000, 3)) * [1.0, 1.0, 0.0]   # a plane: z = 0
    lattice = np.stack(np.meshgrid(*[np.linspace(0.0, 0.02, 5)] * 3), -1).reshape(-1, 3)
    points = np.vstack([surface, lattice, lattice[:20], [[0.07, 0.0, 0.01]] * 40])
    queries = np.vstack([rng.uniform(-0.06, 0.08, (500, 3)), lattice[::7] + 0.0025,
                         [[5.0, -5.0, 1e6]]])
    for cloud in (points, points[:1]):
        tree = build_tree(cloud, leaf_size)
        squared, index = tree_nearest(queries, *tree, distance)
        gaps = cdist(queries, cloud, "sqeuclidean")
        within = gaps.min(axis=1) <= distance ** 2
        np.testing.assert_allclose(squared[within], gaps[within].min(axis=1), rtol=1e-12)
        nearest = gaps[within, index[within]]                    # a point at that distance
        np.testing.assert_allclose(nearest, gaps[within].min(axis=1), rtol=1e-12)
        assert np.all(np.isinf(squared[~within])) and np.all(index[~within] == -1)
        assert sorted(tree[4]) == list(range(len(cloud)))          # order: a permutation
        if cloud is points:                      # both cases occur
            assert 0 < within.sum() < len(queries) or distance == 1.0


def test_even_stride_is_linspace_rounded():
    """The compiled stride picks numpy's ``linspace(0, count - 1, at_most).round()`` indices
    (the ICP loop's coarse model points and the coarse scene), all items when fewer."""
    from stablepose.kernels import even_stride

    for at_most in (0, 1, 2, 7, 150, 4000):
        for count in [*range(0, 400), 4001, 8703, 12345]:
            expected = (np.arange(count) if count <= at_most
                        else np.linspace(0, count - 1, at_most).round().astype(int))
            np.testing.assert_array_equal(even_stride(count, at_most), expected)
