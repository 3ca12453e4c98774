"""Tests for stablepose.data.render: ray-cast depth against analytic geometry, sensor model."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from conftest import assert_close
from stablepose.camera import Camera, depth_to_points
from stablepose.data import render as rd
from stablepose.data import shapes
from stablepose.geometry import make_transform, random_rotation, rotation_about_axis

CAMERA = Camera.tless_primesense().scaled(0.5)  # 360 x 270 keeps the tests fast


def _box_with_face_labels(size):
    """A box whose faces are labelled 0..5 by outward normal (-x, +x, -y, +y, -z, +z)."""
    box = trimesh.creation.box(size)
    n = box.face_normals
    axis = np.argmax(np.abs(n), axis=1)
    return box, 2 * axis + (n[np.arange(len(n)), axis] > 0)


def test_tilted_plane_gives_the_analytic_depth():
    box, labels = _box_with_face_labels((3.0, 3.0, 0.01))
    R = rotation_about_axis([1.0, 0.3, 0.0], 0.5)
    # Put the +z face towards the camera: model z axis roughly towards -z_camera.
    R = R @ rotation_about_axis([1.0, 0.0, 0.0], np.pi)
    T = make_transform(R, [0.05, -0.02, 0.8])
    out = rd.render(CAMERA, [box], [T], [labels])
    assert np.all(out.instance == 0) and np.all(out.surface == 5), "plane must fill the image"
    n = R @ np.array([0.0, 0.0, 1.0])
    offset = n @ (T[:3, 3] + R @ np.array([0.0, 0.0, 0.005]))
    u, v = np.meshgrid(np.arange(CAMERA.width), np.arange(CAMERA.height))
    d = np.stack([(u - CAMERA.cx) / CAMERA.fx, (v - CAMERA.cy) / CAMERA.fy,
                  np.ones_like(u, dtype=float)], axis=-1)
    expected = offset / (d @ n)
    assert_close(out.depth, expected, rtol=2e-6, what="depth of the plane")
    assert_close(out.normals.reshape(-1, 3), np.tile(n, (u.size, 1)), atol=1e-6,
                 what="normals")
    unit = d / np.linalg.norm(d, axis=-1, keepdims=True)
    assert_close(out.cos_incidence, -(unit @ n), atol=1e-6, what="cos_incidence")
    assert out.masks.shape == (1, CAMERA.height, CAMERA.width) and out.masks.all()


@pytest.mark.parametrize("name", ["square_flange", "t_connector", "pulley", "housing",
                                  "plug", "hex_nut"])
def test_pixel_labels_lie_on_their_analytic_surfaces(name):
    part = shapes.make_part(name)
    rng = np.random.default_rng(len(name))
    T = make_transform(random_rotation(rng), [0.01, -0.01, 0.35])
    out = rd.Renderer([part.mesh], [part.face_surface]).render(CAMERA, [T])
    points, valid = depth_to_points(out.depth, CAMERA)
    assert np.array_equal(valid, out.instance == 0)
    assert np.array_equal(valid, out.surface >= 0)
    model = (points[valid] - T[:3, 3]) @ T[:3, :3]  # back to the model frame
    labels = out.surface[valid]
    normals = out.normals[valid] @ T[:3, :3]
    seen = set()
    for k, s in enumerate(part.surfaces):
        sel = labels == k
        if s.kind == "other" or sel.sum() < 5:
            continue
        seen.add(s.kind)
        if s.kind == "plane":
            assert np.abs(s.distance(model[sel])).max() < 1e-6
            assert_close(normals[sel] @ s.normal, np.ones(sel.sum()), atol=1e-9)
        else:
            assert np.abs(s.distance(model[sel])).max() < 1e-4
    assert seen == {"plane", "cylinder"}
    assert np.all(out.cos_incidence[valid] > 0)  # front faces only
    assert np.all(np.isnan(out.cos_incidence[~valid]))
    assert np.all(np.isnan(out.normals[~valid]))


def test_z_buffer_and_masks_match_single_renders():
    parts = [shapes.make_part(n) for n in ("tube", "l_bracket", "hex_standoff")]
    poses = [make_transform(rotation_about_axis([1, 1, 0], 0.4 * i), [0.03 * i - 0.03, 0.0,
                                                                      0.4 + 0.04 * i])
             for i in range(3)]
    renderer = rd.Renderer([p.mesh for p in parts], [p.face_surface for p in parts])
    both = renderer.render(CAMERA, poses)
    singles = [renderer.render(CAMERA, [T if j == i else None for j in range(3)])
               for i, T in enumerate(poses)]
    stack = np.stack([np.where(s.depth > 0, s.depth, np.inf) for s in singles])
    nearest = stack.min(axis=0)
    hit = np.isfinite(nearest)
    assert np.array_equal(both.instance >= 0, hit)
    assert np.array_equal(both.depth > 0, hit)
    assert_close(both.depth[hit], nearest[hit], what="z-buffer depth")
    assert np.array_equal(both.instance[hit], np.argmin(stack, axis=0)[hit])
    assert (both.instance[hit] != both.instance[hit][0]).any(), "objects should overlap"
    for i, s in enumerate(singles):
        assert np.array_equal(both.masks[i], s.instance == i)
        assert np.array_equal(s.masks[i], s.instance == i)
        assert not s.masks[[j for j in range(3) if j != i]].any()
        assert np.all(both.masks[i][both.instance == i])  # visible is part of the silhouette
        assert np.array_equal(both.surface[both.instance == i], s.surface[both.instance == i])


def test_hidden_or_behind_camera_meshes_give_nothing():
    part = shapes.make_part("tube")
    out = rd.render(CAMERA, [part.mesh, part.mesh],
                    [None, make_transform(np.eye(3), [0.0, 0.0, -0.5])])
    assert np.all(out.depth == 0) and np.all(out.instance == -1) and np.all(out.surface == -1)
    # Camera inside the bounding box (but not the solid): the full-image fallback is used.
    out = rd.render(CAMERA, [part.mesh], [make_transform(np.eye(3), [0.0, 0.0, 0.0])])
    assert np.all(out.depth[out.instance == 0] > 0)


def test_other_camera_sizes_and_bad_inputs():
    part = shapes.make_part("hex_nut")
    renderer = rd.Renderer([part.mesh], [part.face_surface])
    T = make_transform(np.eye(3), [0.0, 0.0, 0.3])
    small = Camera.from_intrinsics(300.0, 300.0, 40.0, 30.0, 80, 60)
    for cam in (small, CAMERA, small):
        out = renderer.render(cam, [T])
        assert out.depth.shape == out.instance.shape == (cam.height, cam.width)
        assert out.normals.shape == (cam.height, cam.width, 3)
        u = round(cam.cx + cam.fx * 0.019 / 0.289)  # on the nut's face, outside its bore
        assert out.instance[round(cam.cy), u] == 0 and out.instance[round(cam.cy), 0] == -1
    with pytest.raises(ValueError, match="one pose per mesh"):
        renderer.render(CAMERA, [T, T])
    with pytest.raises(ValueError, match=r"poses\[0\]"):
        renderer.render(CAMERA, [np.eye(3)])
    with pytest.raises(ValueError, match="rigid"):
        renderer.render(CAMERA, [np.diag([2.0, 1.0, 1.0, 1.0])])
    with pytest.raises(ValueError, match="camera"):
        renderer.render("primesense", [T])
    with pytest.raises(ValueError, match="face_surfaces"):
        rd.Renderer([part.mesh], [part.face_surface, part.face_surface])
    with pytest.raises(ValueError, match=r"face_surfaces\[0\]"):
        rd.Renderer([part.mesh], [part.face_surface[:-1]])
    with pytest.raises(ValueError, match=r"meshes\[0\]"):
        rd.Renderer([np.zeros((3, 3))])


@pytest.fixture(scope="module")
def wall():
    """A plane facing the camera at 0.7 m plus a box in front of it (depth edges)."""
    plane, _ = _box_with_face_labels((3.0, 3.0, 0.01))
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    R = rotation_about_axis([1.0, 0.0, 0.0], np.pi)
    poses = [make_transform(R, [0.0, 0.0, 0.705]), make_transform(np.eye(3), [0.0, 0.0, 0.5])]
    return rd.render(CAMERA, [plane, box], poses)


def test_sensor_noise_is_seeded_and_follows_the_model(wall):
    sensor = rd.SensorModel(quantization=None, edge_dropout=0.0)
    a, b = sensor.apply(wall, 5), sensor.apply(wall, np.random.default_rng(5))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, sensor.apply(wall, 6))
    plane = wall.instance == 0
    z = wall.depth[plane]
    ratio = (a[plane] - z) / sensor.sigma(z)
    assert abs(ratio.mean()) < 0.02 and abs(ratio.std() - 1.0) < 0.02
    assert_close(sensor.sigma(0.4), 0.0012) and sensor.sigma(0.9) == pytest.approx(
        0.0012 + 0.0019 * 0.25)
    assert np.array_equal(rd.SensorModel.noiseless().apply(wall, 0), wall.depth)


def test_sensor_quantisation_edges_and_grazing(wall):
    disparity = rd.SensorModel(axial_noise=False, edge_dropout=0.0)
    out = disparity.apply(wall, 0)
    valid = out > 0
    steps = disparity.focal_baseline / out[valid] / disparity.disparity_step
    assert_close(steps, np.round(steps), atol=1e-6, what="disparity on the 1/8 px lattice")
    assert np.abs(out[valid] - wall.depth[valid]).max() <= 0.7**2 / 43.5 / 16 * 1.01
    mm = rd.SensorModel(axial_noise=False, quantization="mm", edge_dropout=0.0).apply(wall, 0)
    assert_close(mm[mm > 0] * 1000, np.round(mm[mm > 0] * 1000), atol=1e-9)

    edges = rd.SensorModel(axial_noise=False, quantization=None, edge_dropout=1.0,
                           grazing_cos=0.0).apply(wall, 0)
    dropped = (wall.depth > 0) & (edges == 0)
    box = wall.instance == 1
    ring = box & ~np.roll(box, 1, 0) | box & ~np.roll(box, -1, 0)
    assert np.all(dropped[ring]) and dropped.sum() < 0.05 * box.size
    assert_close(edges[~dropped], wall.depth[~dropped], atol=0.0)

    tilted = rd.render(CAMERA, [_box_with_face_labels((3.0, 3.0, 0.01))[0]],
                       [make_transform(rotation_about_axis([1, 0, 0], np.radians(100)),
                                       [0.0, 0.0, 1.0])])
    grazing = rd.SensorModel(axial_noise=False, quantization=None, edge_dropout=0.0,
                             grazing_cos=0.3).apply(tilted, 0)
    low = tilted.cos_incidence < 0.3
    assert low.any() and (~low & (tilted.depth > 0)).any()
    assert np.all(grazing[low] == 0) and np.all(grazing[~low] == tilted.depth[~low])
    # A plain depth image skips the grazing test (no normals).
    assert np.array_equal(rd.SensorModel.noiseless().apply(tilted.depth, 0), tilted.depth)
    with pytest.raises(ValueError, match="quantization"):
        rd.SensorModel(quantization="cm")
    with pytest.raises(ValueError, match="depth"):
        rd.SensorModel().apply(np.zeros(5), 0)


def test_render_is_exact_for_points_moved_with_the_pose():
    """A hit point, mapped back to the model frame, lies on the mesh (distance ~ 0)."""
    part = shapes.make_part("stepped_block")
    T = make_transform(random_rotation(np.random.default_rng(2)), [0.0, 0.02, 0.4])
    out = rd.render(CAMERA, [part.mesh], [T], [part.face_surface])
    points, valid = depth_to_points(out.depth, CAMERA)
    model = (points[valid] - T[:3, 3]) @ T[:3, :3]
    _, dist, _ = trimesh.proximity.closest_point(part.mesh, model[::50])
    assert dist.max() < 1e-6


@pytest.mark.parametrize("field, value", [
    ("disparity_step", 0.0), ("focal_baseline", 0.0), ("noise_a", float("nan")),
    ("grazing_cos", 2.0), ("edge_jump", -1.0), ("edge_dropout", 1.5)])
def test_sensor_model_refuses_settings_that_blank_the_image(field, value):
    with pytest.raises(ValueError, match=f"SensorModel.{field}"):
        rd.SensorModel(**{field: value})


def test_renderer_wants_a_list_of_meshes():
    with pytest.raises(ValueError, match=r"Renderer\(\[mesh\]\)"):
        rd.Renderer(trimesh.creation.box((0.05, 0.05, 0.05)))
