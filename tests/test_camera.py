import numpy as np
import pytest

from conftest import assert_close
from stablepose.camera import Camera, depth_to_points, organized_normals, project


@pytest.fixture
def cam():
    return Camera.from_intrinsics(500.0, 510.0, 32.0, 24.0, 64, 48)


def test_back_projection_then_projection_round_trip(cam):
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 1.5, size=(48, 64))
    pts, valid = depth_to_points(depth, cam)
    assert valid.all()
    uv = project(pts.reshape(-1, 3), cam)
    rows, cols = np.mgrid[0:48, 0:64]
    assert_close(uv, np.stack([cols.ravel(), rows.ravel()], axis=1).astype(float), atol=1e-9,
                 what="pixel coordinates")
    assert_close(pts[..., 2], depth, what="z")


def test_invalid_depth_gives_nan_points_and_false_valid(cam):
    depth = np.ones((48, 64))
    depth[0, 0], depth[1, 1], depth[2, 2] = 0.0, np.nan, -1.0
    pts, valid = depth_to_points(depth, cam)
    assert not valid[0, 0] and not valid[1, 1] and not valid[2, 2] and valid.sum() == 48 * 64 - 3
    assert np.isnan(pts[0, 0]).all()


def test_crop_offset_matches_full_image(cam):
    depth = np.random.default_rng(1).uniform(0.5, 1.0, size=(48, 64))
    full, _ = depth_to_points(depth, cam)
    crop, _ = depth_to_points(depth[10:20, 30:40], cam, offset=(10, 30))
    assert_close(crop, full[10:20, 30:40], what="cropped points")


def test_normals_of_a_tilted_plane_and_an_occlusion_edge(cam):
    # Plane z = 1 + 0.3 x, with a foreground square at z = 0.6 on the left half.
    rows, cols = np.mgrid[0:48, 0:64].astype(float)
    x_over_z = (cols - cam.cx) / cam.fx
    depth = 1.0 / (1.0 - 0.3 * x_over_z)
    depth[:, :20] = 0.6
    pts, valid = depth_to_points(depth, cam)
    normals, ok = organized_normals(pts, valid)
    expected = np.array([0.3, 0.0, -1.0]) / np.linalg.norm([0.3, 0.0, -1.0])
    plane = ok.copy()
    plane[:, :20] = False
    assert_close(normals[plane], np.broadcast_to(expected, normals[plane].shape), atol=1e-9,
                 what="plane normals, including the pixels next to the edge")
    assert_close(normals[:, 1:19][ok[:, 1:19]][:, 2], -np.ones(int(ok[:, 1:19].sum())),
                 atol=1e-9, what="foreground normals face the camera")


def test_compiled_normals_are_the_numpy_paths_bits(cam):
    """Occlusion edges, holes, NaN points inside ``valid``, one-sided and missing tangents:
    the compiled kernel returns the numpy reference's normals and mask bit for bit."""
    rng = np.random.default_rng(2)
    rows, cols = np.mgrid[0:48, 0:64].astype(float)
    depth = 0.8 + 0.1 * np.sin(cols / 7.0) + 0.05 * rows / 48
    depth[10:30, 15:35] = 0.5 + 0.02 * rng.random((20, 20))          # a box in front
    depth[rng.random(depth.shape) < 0.1] = 0.0                       # holes
    pts, valid = depth_to_points(depth, cam)
    valid[0, :] = True                                                # NaN points "valid"
    pts[0, ::3] = np.nan
    for jump in (0.03, 0.3):
        compiled = organized_normals(pts, valid, jump)
        reference = organized_normals(pts, valid, jump, compiled=False)
        assert np.array_equal(compiled[1], reference[1]) and 0 < compiled[1].sum() < valid.sum()
        assert np.array_equal(compiled[0], reference[0], equal_nan=True)


def test_bad_input(cam):
    with pytest.raises(ValueError, match="depth"):
        depth_to_points(np.ones((10, 10)), cam)
    with pytest.raises(ValueError, match="Camera.K"):
        Camera(np.eye(2), 10, 10)
    with pytest.raises(ValueError, match="in front"):
        project(np.array([[0.0, 0.0, -1.0]]), cam)
    with pytest.raises(ValueError, match="points/valid"):
        organized_normals(np.ones((4, 4, 3)), np.ones((3, 4), bool))


def test_tless_camera_is_720_by_540():
    cam = Camera.tless_primesense()
    assert (cam.width, cam.height) == (720, 540)
    half = cam.scaled(0.5)
    assert (half.width, half.height) == (360, 270) and half.fx == pytest.approx(cam.fx / 2)


@pytest.mark.parametrize("K, message", [
    ([[500.0, 3.0, 32], [0, 510.0, 24], [0, 0, 1]], "no skew"),
    ([[500.0, 0, 32], [2.0, 510.0, 24], [0, 0, 1]], "no skew"),
    ([[1e-9, 0, 32], [0, 510.0, 24], [0, 0, 1]], r"fx = 1e-09 px gives a field of view of 180"),
    ([[500.0, 0, 32], [0, 1e7, 24], [0, 0, 1]], r"fy = 1e\+07 px .* expected 1 to 170"),
])
def test_cameras_the_kit_would_misread_are_refused(K, message):
    """A focal length of 1e-9 px put objects 1e14 mm away; a skew was silently ignored."""
    with pytest.raises(ValueError, match=message):
        Camera(np.array(K), 64, 48)


def test_depth_must_be_numbers(cam):
    with pytest.raises(ValueError, match="depth: expected depths in metres .* dtype bool"):
        depth_to_points(np.ones((48, 64), bool), cam)
