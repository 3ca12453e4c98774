"""Tests for stablepose.baselines: the shared result type, PPF (OpenCV) and FPFH (Open3D)."""

from __future__ import annotations

import numpy as np
import pytest

from stablepose.baselines import (
    BaselineResult,
    EstimatorCache,
    model_cloud,
    render_crop,
)
from stablepose.baselines.fpfh import FPFHEstimator
from stablepose.baselines.ppf import PPFEstimator
from stablepose.data.render import SensorModel
from stablepose.data.shapes import make_part
from stablepose.geometry import invert, make_transform, random_rotation
from stablepose.metrics import adi, re
from stablepose.refine import cloud_diameter

# l_bracket: asymmetric and planar, the kind of part PPF is made for. Two clean crops.
PART = "l_bracket"


@pytest.fixture(scope="module")
def bracket():
    part = make_part(PART)
    points, normals = model_cloud(part.mesh, 500, seed=0)
    rng = np.random.default_rng(0)
    crops = []
    for _ in range(2):
        T = make_transform(random_rotation(rng), [rng.uniform(-0.05, 0.05),
                                                  rng.uniform(-0.05, 0.05), 0.7])
        crops.append((T,) + render_crop(part.mesh, T))
    return part, points, normals, crops


@pytest.fixture(scope="module")
def ppf(bracket):
    """Trained once for the module: training takes about a second on 500 points."""
    part, points, normals, _ = bracket
    return PPFEstimator(points, normals, diameter=part.diameter)


@pytest.fixture(scope="module")
def fpfh(bracket):
    part, points, normals, _ = bracket
    return FPFHEstimator(points, normals, diameter=part.diameter)


# ----------------------------------------------------------------------------- shared types

def test_baseline_result():
    r = BaselineResult(np.eye(4).tolist(), 1, 0.5)
    assert r.ok and r.T_m2c.dtype == np.float64 and isinstance(r.score, float)
    f = BaselineResult.failed(0.25)
    assert f.status == "failed" and not f.ok and f.score == 0.0 and f.seconds == 0.25
    np.testing.assert_array_equal(f.T_m2c, np.eye(4))
    with pytest.raises(ValueError, match="status"):
        BaselineResult(np.eye(4), 0.0, 0.0, "maybe")
    with pytest.raises(ValueError, match="T_m2c"):
        BaselineResult(np.eye(3), 0.0, 0.0)


def test_estimator_cache_builds_once():
    built = []

    def factory(obj_id):
        built.append(obj_id)
        return f"estimator {obj_id}"

    cache = EstimatorCache(factory)
    assert cache[3] == cache[3] == "estimator 3"
    assert cache[np.int64(5)] == "estimator 5"
    assert built == [3, 5] and len(cache) == 2
    with pytest.raises(ValueError, match="obj_id"):
        cache[1.9]
    with pytest.raises(ValueError, match="factory"):
        EstimatorCache(None)


def test_model_cloud():
    mesh = make_part(PART).mesh
    p, n = model_cloud(mesh, 200, seed=1)
    q, _ = model_cloud(mesh, 200, seed=np.random.default_rng(1))
    assert p.shape == n.shape == (200, 3)
    np.testing.assert_array_equal(p, q)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    _, dist, _ = mesh.nearest.on_surface(p)
    assert dist.max() < 1e-9
    with pytest.raises(ValueError, match="n_points"):
        model_cloud(mesh, 0, seed=0)
    with pytest.raises(ValueError, match="mesh"):
        model_cloud(p, 10, seed=0)


def test_render_crop(bracket):
    part, _, _, crops = bracket
    T, points, normals = crops[0]
    assert len(points) > 1000 and points.shape == normals.shape
    assert np.all(np.isfinite(points)) and np.all(np.sum(points * normals, axis=1) < 0)
    noisy, _ = render_crop(part.mesh, T, sensor=SensorModel(), rng=0)
    assert 0 < len(noisy) <= len(points)
    with pytest.raises(ValueError, match="rng"):
        render_crop(part.mesh, T, sensor=SensorModel())


# ----------------------------------------------------------------------------- estimators

@pytest.mark.parametrize("method", ["ppf", "fpfh"])
def test_recovers_a_known_pose(method, bracket, request):
    part, points, _, crops = bracket
    estimator = request.getfixturevalue(method)
    for T, scene_points, scene_normals in crops:
        result = estimator.estimate(scene_points, scene_normals)
        assert result.ok and 0.5 < result.score <= 1.0 and result.seconds > 0
        error = adi(result.T_m2c, T, points)
        assert error < 0.1 * part.diameter, f"{method}: ADI {error / part.diameter:.3f} d"


def test_ppf_hypotheses_map_model_to_camera(ppf, bracket):
    """OpenCV's raw poses (no ICP) already map model to scene, not scene to model."""
    part, points, _, crops = bracket
    T, scene_points, scene_normals = crops[0]
    poses = ppf.hypotheses(scene_points, scene_normals)[:5]
    assert poses
    best = min(adi(H, T, points) for H in poses)
    assert best < 0.1 * part.diameter
    assert min(adi(invert(H), T, points) for H in poses) > part.diameter
    for H in poses:  # re-orthonormalised: rigid to double precision
        np.testing.assert_allclose(H[:3, :3].T @ H[:3, :3], np.eye(3), atol=1e-12)


def test_unrefined_estimates(bracket):
    part, points, normals, crops = bracket
    T, scene_points, scene_normals = crops[0]
    result = FPFHEstimator(points, normals, refine=False).estimate(scene_points, scene_normals)
    assert result.ok and 0.0 < result.score <= 1.0
    assert adi(result.T_m2c, T, points) < 0.2 * part.diameter


@pytest.mark.parametrize("method", ["ppf", "fpfh"])
def test_deterministic(method, bracket, request):
    """Same input, same bytes, even after estimating another crop in between."""
    estimator = request.getfixturevalue(method)
    _, _, _, crops = bracket
    _, p0, n0 = crops[0]
    first = estimator.estimate(p0, n0)
    if method == "fpfh":  # PPF is slow: one repeat is enough to show it
        estimator.estimate(*crops[1][1:])
    again = estimator.estimate(p0, n0)
    assert first.T_m2c.tobytes() == again.T_m2c.tobytes() and first.score == again.score


@pytest.mark.parametrize("method", ["ppf", "fpfh"])
def test_nothing_to_match_fails_softly(method, bracket, request):
    estimator = request.getfixturevalue(method)
    _, _, _, crops = bracket
    _, points, normals = crops[0]
    # A plane at one depth (OpenCV's PPF would crash on it: it has no extent along z).
    plane = np.c_[np.random.default_rng(0).uniform(0.0, 0.05, (200, 2)), np.full(200, 0.7)]
    facing = np.tile([0.0, 0.0, -1.0], (200, 1))
    cases = [(points[:0], normals[:0]), (points[:5], normals[:5])]
    for scene_points, scene_normals in cases + ([(plane, facing)] if method == "ppf" else []):
        result = estimator.estimate(scene_points, scene_normals)
        assert result.status == "failed" and result.score == 0.0
        np.testing.assert_array_equal(result.T_m2c, np.eye(4))


@pytest.mark.parametrize("method", ["ppf", "fpfh"])
def test_bad_scene_input(method, bracket, request):
    estimator = request.getfixturevalue(method)
    _, _, _, crops = bracket
    _, points, normals = crops[0]
    with pytest.raises(ValueError, match="scene_points"):
        estimator.estimate(points[:, :2], normals)
    with pytest.raises(ValueError, match="scene_normals"):
        estimator.estimate(points, normals[:-1])
    with pytest.raises(ValueError, match="scene_normals"):
        estimator.estimate(points, None)
    bad = points.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        estimator.estimate(bad, normals)


def test_bad_construction(bracket):
    _, points, normals, _ = bracket
    for cls in (PPFEstimator, FPFHEstimator):
        with pytest.raises(ValueError, match="model_normals"):
            cls(points, None)
        with pytest.raises(ValueError, match="model_points"):
            cls(points[:2], normals[:2])
        with pytest.raises(ValueError, match="diameter: .* does not fit the model points"):
            cls(points, normals, diameter=1000 * cloud_diameter(points))   # millimetres
    with pytest.raises(ValueError, match="all points coincide"):
        FPFHEstimator(np.zeros_like(points), normals)
    flat = np.c_[points[:, :2], np.zeros(len(points))]
    with pytest.raises(ValueError, match="extent"):
        PPFEstimator(flat, normals)
    with pytest.raises(ValueError, match="rel_sampling"):
        PPFEstimator(points, normals, rel_sampling=0)
    with pytest.raises(ValueError, match="scene_step"):
        PPFEstimator(points, normals, scene_step=2.0)
    with pytest.raises(ValueError, match="n_hypotheses"):
        PPFEstimator(points, normals, n_hypotheses=0)
    with pytest.raises(ValueError, match="voxel"):
        FPFHEstimator(points, normals, voxel=-0.01)
    with pytest.raises(ValueError, match="confidence"):
        FPFHEstimator(points, normals, confidence=1.0)
    with pytest.raises(ValueError, match="seed"):
        FPFHEstimator(points, normals, seed=-1)


def test_ppf_is_unit_free(ppf, bracket):
    """Millimetres in, millimetres out: the same pose as in metres (parameters are relative)."""
    part, points, normals, crops = bracket
    T, scene_points, scene_normals = crops[0]
    in_mm = PPFEstimator(points * 1000.0, normals)
    T_mm = in_mm.estimate(scene_points * 1000.0, scene_normals).T_m2c
    T_m = ppf.estimate(scene_points, scene_normals).T_m2c
    assert re(T_mm, T_m) < 0.5
    assert np.linalg.norm(T_mm[:3, 3] / 1000.0 - T_m[:3, 3]) < 0.001
