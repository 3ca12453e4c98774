import numpy as np
import pytest

from conftest import assert_close
from stablepose import geometry as g


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def test_transform_compose_invert_apply_round_trip(rng):
    R = g.random_rotation(rng, 5)
    t = rng.normal(size=(5, 3))
    T = g.make_transform(R, t)
    identity = np.broadcast_to(np.eye(4), T.shape)
    assert_close(T @ g.invert(T), identity, atol=1e-12, what="T @ T^-1")
    pts = rng.normal(size=(10, 3))
    back = g.apply(g.invert(T[0]), g.apply(T[0], pts))
    assert_close(back, pts, atol=1e-12, what="apply then invert")
    assert_close(g.apply(g.compose(T[0], T[1]), pts), g.apply(T[0], g.apply(T[1], pts)),
                 atol=1e-12, what="compose acts right to left")
    R2, t2 = g.split_transform(T)
    assert_close(R2, R, atol=0, what="R")
    assert_close(t2, t, atol=0, what="t")


def test_quaternion_matrix_round_trip(rng):
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    R = g.quat_to_matrix(q)
    assert_close(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12,
                 what="R^T R")
    assert_close(np.linalg.det(R), np.ones(200), atol=1e-12, what="det R")
    assert_close(g.matrix_to_quat(R), q, atol=1e-12, what="quaternion round trip")


def test_quaternion_convention_is_scalar_first():
    # 90 degrees about z: (w, x, y, z) = (cos 45, 0, 0, sin 45) maps x to y.
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    assert_close(g.quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12, what="R x")


def test_near_pi_rotations_round_trip_and_angle(rng):
    for _ in range(50):
        axis = rng.normal(size=3)
        angle = np.pi - 10.0 ** rng.uniform(-9, -3)
        R = g.rotation_about_axis(axis, angle)
        assert_close(g.quat_to_matrix(g.matrix_to_quat(R)), R, atol=1e-12, what="near-pi R")
        assert abs(g.rotation_angle(np.eye(3), R) - angle) < 1e-10
    R = g.rotation_about_axis([0, 0, 1], np.pi)
    assert abs(g.rotation_angle(np.eye(3), R) - np.pi) < 1e-12
    assert abs(g.rotation_angle(R, R)) < 1e-12


def test_rotation_angle_small_angles_are_accurate():
    R = g.rotation_about_axis([1, 2, 3], 1e-7)
    assert abs(g.rotation_angle(np.eye(3), R) - 1e-7) < 1e-15


def test_quat_mean_is_sign_invariant_and_weighted(rng):
    base = g.matrix_to_quat(g.random_rotation(rng))
    noise = [g.matrix_to_quat(g.rotation_about_axis(rng.normal(size=3), 0.05) @
                              g.quat_to_matrix(base)) for _ in range(20)]
    qs = np.array(noise)
    flipped = qs * rng.choice([-1.0, 1.0], size=(20, 1))
    assert_close(g.quat_mean(flipped), g.quat_mean(qs), atol=1e-12, what="sign invariance")
    naive = flipped.mean(axis=0)
    naive /= np.linalg.norm(naive)
    assert abs(abs(g.quat_mean(flipped) @ base) - 1) < 1e-2
    assert abs(abs(naive @ base) - 1) > abs(abs(g.quat_mean(flipped) @ base) - 1)
    # Weights: all weight on one quaternion returns it.
    w = np.zeros(20)
    w[3] = 1.0
    assert_close(g.quat_mean(qs, w), qs[3] * np.sign(qs[3, 0]), atol=1e-12, what="one weight")
    # Two rotations about z, weights 3:1 -> angle at 1/4 of the way (exact for the eigen mean
    # only approximately; check it lies between and closer to the heavier one).
    qa = g.matrix_to_quat(g.rotation_about_axis([0, 0, 1], 0.0))
    qb = g.matrix_to_quat(g.rotation_about_axis([0, 0, 1], 0.4))
    mean = g.quat_mean(np.stack([qa, qb]), [3.0, 1.0])
    angle = g.rotation_angle(np.eye(3), g.quat_to_matrix(mean))
    assert 0.05 < angle < 0.15


def test_perpendicular_basis_is_a_right_handed_orthonormal_frame(rng):
    near_x = np.array([0.95, 0.3, 0.1])        # |d_x| > 0.9 once normalised: helper y
    near_y = np.array([0.05, 0.99, -0.1])
    directions = [*rng.normal(size=(50, 3)), [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], near_x,
                  near_y, -near_x]
    for raw in directions:
        d = np.asarray(raw) / np.linalg.norm(raw)
        e1, e2 = g.perpendicular_basis(d)
        frame = np.stack([e1, e2, d])
        assert_close(frame @ frame.T, np.eye(3), atol=1e-15, what=f"frame of {d}")
        assert_close(np.cross(e1, e2), d, atol=1e-15, what="e1 x e2")
        helper = [0, 1.0, 0] if abs(d[0]) >= 0.9 else [1.0, 0, 0]
        assert abs(e1 @ helper) < 1e-15      # the fixed rule: e1 = normalize(d x helper)
        for scale in (-3.0, 1e-3, 250.0):    # any non-zero length, either sign
            f1, f2 = g.perpendicular_basis(scale * d)
            sign = np.sign(scale)
            assert_close(np.stack([f1, f2]), np.stack([sign * e1, e2]), atol=1e-15,
                         what=f"basis of {scale} * d")


def test_perpendicular_basis_rejects_zero_and_batches():
    with pytest.raises(ValueError, match="non-zero"):
        g.perpendicular_basis([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="direction"):
        g.perpendicular_basis(np.ones((2, 3)))
    with pytest.raises(ValueError, match="direction"):
        g.perpendicular_basis([0.0, 1.0])


@pytest.mark.parametrize("call, message", [
    (lambda: g.make_transform(np.eye(2), np.zeros(3)), "R"),
    (lambda: g.apply(np.eye(4), np.zeros((5, 2))), "points"),
    (lambda: g.quat_to_matrix([0, 0, 0, 0]), "zero length"),
    (lambda: g.quat_mean(np.ones((3, 4)), [1, -1, 1]), "weights"),
    (lambda: g.rotation_about_axis([0, 0, 0], 1.0), "axis"),
    (lambda: g.invert(np.full((4, 4), np.nan)), "NaN"),
    (lambda: g.invert(np.diag([2.0, 2.0, 2.0, 1.0])), "not a rotation"),
    (lambda: g.matrix_to_quat(np.zeros((3, 3))), "not close to a rotation"),
    (lambda: g.matrix_to_quat(np.stack([np.eye(3), 2 * np.eye(3)])), r"index \[1\]"),
    (lambda: g.check_symmetries(np.zeros((0, 4, 4))), "non-empty"),
    (lambda: g.random_rotation(np.random.default_rng(0), -1), "size"),
    (lambda: g.check_symmetries([g.make_transform(np.eye(3), [0, 0, 1e-3])]), "identity"),
    (lambda: g.check_symmetries([np.eye(4), np.diag([2.0, 2.0, 2.0, 1.0])]), "rotation"),
])
def test_bad_input_raises_value_error(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_check_rigid_names_what_is_wrong():
    T = g.make_transform(g.rotation_about_axis([0, 0, 1], 0.3), [1, 2, 3])
    assert g.check_rigid(np.stack([T, T])).shape == (2, 4, 4)
    bad_row, scaled, mirrored = T.copy(), T.copy(), T.copy()
    bad_row[3, 0] = 1.0
    scaled[:3, :3] *= 2
    mirrored[:3, :3] = np.diag([1.0, 1.0, -1.0])
    for bad, message in [(bad_row, "last row"), (scaled, "not a rotation"),
                         (mirrored, "det = -1"), (np.full((4, 4), np.nan), "NaN")]:
        with pytest.raises(ValueError, match=message):
            g.check_rigid(bad, "pose")


def test_nearest_rigid_projects_rounded_rotations():
    rng = np.random.default_rng(2)
    T = g.make_transform(g.random_rotation(rng, 3), rng.normal(size=(3, 3)))
    rounded = T.copy()
    rounded[:, :3, :3] = np.round(T[:, :3, :3], 2)  # up to about 1e-2 off orthonormal
    near = g.nearest_rigid(rounded)
    R = near[:, :3, :3]
    assert_close(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-12,
                 what="R^T R")
    assert np.all(np.linalg.det(R) > 0)
    assert np.abs(R - T[:, :3, :3]).max() < 1e-2
    assert_close(near[:, :3, 3], T[:, :3, 3], what="translation")
    assert_close(g.nearest_rigid(T), T, atol=1e-12, what="an exact rotation")
    for scale, message in ((1.1, "not a rotation"), (-1.0, "det = -1")):
        bad = T[0].copy()
        bad[:3, 2] *= scale
        with pytest.raises(ValueError, match=message):
            g.nearest_rigid(bad, "pose")
