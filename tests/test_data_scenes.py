"""Tests for stablepose.data.scenes: tabletop layouts, masks, determinism, physical sanity."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import trimesh

from conftest import assert_close
from stablepose.camera import Camera, depth_to_points
from stablepose.data import render as rd
from stablepose.data import scenes, shapes
from stablepose.geometry import apply, invert

PARTS = shapes.part_library()
CAMERA = Camera.tless_primesense()


@pytest.fixture(scope="module")
def many():
    """A few scenes at half resolution (layout checks) with seeds 0..5."""
    cam = CAMERA.scaled(0.5)
    return [scenes.make_scene(PARTS, np.random.default_rng(s), camera=cam,
                              n_distractors=(1, 2), n_occluders=(1, 1)) for s in range(6)]


def _world_vertices(scene, inst):
    part = PARTS[inst.part_index]
    return apply(invert(scene.T_w2c) @ inst.T_m2c, part.mesh.vertices)


def test_full_size_scene_and_masks_are_consistent():
    scene = scenes.make_scene(PARTS, np.random.default_rng(42))
    H, W = CAMERA.height, CAMERA.width
    assert scene.depth.shape == scene.depth_clean.shape == scene.instance.shape == (H, W)
    assert scene.instance.dtype == np.int32 and scene.surface.dtype == np.int32
    assert 3 <= len(scene.instances) <= 6
    union = np.full((H, W), -1)
    for i, inst in enumerate(scene.instances):
        assert inst.obj_id == PARTS[inst.part_index].obj_id
        assert np.all(inst.mask_visib <= inst.mask)
        assert inst.px_count_all == inst.mask.sum() > 0
        assert inst.px_count_visib == inst.mask_visib.sum()
        assert inst.visib_fract == pytest.approx(inst.px_count_visib / inst.px_count_all)
        x, y, w, h = inst.bbox_obj
        rows, cols = np.nonzero(inst.mask)
        assert (x, y, x + w - 1, y + h - 1) == (cols.min(), rows.min(), cols.max(), rows.max())
        if inst.px_count_visib:
            rows, cols = np.nonzero(inst.mask_visib)
            x, y, w, h = inst.bbox_visib
            assert (x, y, w, h) == (cols.min(), rows.min(), np.ptp(cols) + 1, np.ptp(rows) + 1)
        else:
            assert inst.bbox_visib == (-1, -1, -1, -1)
        union[inst.mask_visib] = i
        labelled = scene.surface[inst.mask_visib]
        assert labelled.min() >= 0 and labelled.max() < len(PARTS[inst.part_index].surfaces)
    assert np.array_equal(union, scene.instance)
    assert np.array_equal(scene.surface >= 0, scene.instance >= 0)
    assert np.all(scene.depth_clean[scene.instance >= 0] > 0)
    # Sensor depth: missing readings are few, the rest is close to the clean depth.
    both = (scene.depth > 0) & (scene.depth_clean > 0)
    assert both.mean() > 0.8
    assert np.all(scene.depth[scene.depth_clean == 0] == 0)
    assert np.abs(scene.depth[both] - scene.depth_clean[both]).max() < 0.02
    assert np.median(np.abs(scene.depth[both] - scene.depth_clean[both])) > 1e-4


def test_masks_match_a_render_of_each_object_alone(many):
    scene = many[0]
    for inst in scene.instances:
        part = PARTS[inst.part_index]
        alone = rd.render(scene.camera, [part.mesh], [inst.T_m2c], [part.face_surface])
        assert np.array_equal(alone.instance == 0, inst.mask)
        visible = inst.mask_visib
        assert_close(alone.depth[visible], scene.depth_clean[visible], what="visible depth")


def test_same_seed_same_scene_other_seed_other_scene():
    cam = CAMERA.scaled(0.25)
    a, b, c = (scenes.make_scene(PARTS, np.random.default_rng(s), camera=cam) for s in (7, 7, 8))
    for name in ("depth", "depth_clean", "instance", "surface", "T_w2c"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert len(a.instances) == len(b.instances)
    for x, y in zip(a.instances, b.instances, strict=True):
        assert x.obj_id == y.obj_id and np.array_equal(x.T_m2c, y.T_m2c)
        assert np.array_equal(x.mask, y.mask) and np.array_equal(x.mask_visib, y.mask_visib)
    assert not np.array_equal(a.depth, c.depth)
    assert np.array_equal(scenes.make_scene(PARTS, 7, camera=cam).depth, a.depth)


def test_objects_inside_image_on_or_above_table_and_apart(many):
    for scene in many:
        H, W = scene.instance.shape
        poses_ok = [np.allclose(i.T_m2c[:3, :3].T @ i.T_m2c[:3, :3], np.eye(3))
                    for i in scene.instances]
        assert all(poses_ok)
        spaces = []
        for inst in scene.instances:
            x, y, w, h = inst.bbox_obj
            assert x >= 1 and y >= 1 and x + w <= W - 1 and y + h <= H - 1, "object cut off"
            z = _world_vertices(scene, inst)[:, 2]
            assert z.min() > -1e-9 and z.min() < 0.021
            part = PARTS[inst.part_index]
            space = o3d.t.geometry.RaycastingScene()
            verts = _world_vertices(scene, inst).astype(np.float32)
            space.add_triangles(o3d.core.Tensor(verts),
                                o3d.core.Tensor(part.mesh.faces.astype(np.uint32)))
            spaces.append(space)
        # No surface point of one object lies inside another.
        for i, inst in enumerate(scene.instances):
            pts, _ = trimesh.sample.sample_surface(PARTS[inst.part_index].mesh, 400, seed=i)
            world = apply(invert(scene.T_w2c) @ inst.T_m2c, pts).astype(np.float32)
            for j, space in enumerate(spaces):
                if j != i:
                    assert space.compute_occupancy(o3d.core.Tensor(world)).numpy().sum() == 0


def test_table_is_seen_and_camera_is_on_the_hemisphere(many):
    for scene in many:
        points, valid = depth_to_points(scene.depth_clean, scene.camera)
        world = apply(invert(scene.T_w2c), points[valid])
        table = np.abs(world[:, 2]) < 1e-6
        assert table.sum() > 0.2 * valid.size
        assert np.all(scene.instance[valid][table] == -1)
        eye = invert(scene.T_w2c)[:3, 3]
        distance = np.linalg.norm(eye)
        elevation = np.degrees(np.arcsin(eye[2] / distance))
        assert 0.5 <= distance <= 0.9 and 15 <= elevation <= 80
        # Looking at the table centre.
        assert_close(scene.T_w2c[:2, 3], [0.0, 0.0], atol=1e-12, what="centre on the axis")


def test_distractors_and_occluders_are_not_instances(many):
    """Some surface that is neither the table nor an object is seen in these scenes."""
    other = 0
    for scene in many:
        points, valid = depth_to_points(scene.depth_clean, scene.camera)
        world = apply(invert(scene.T_w2c), points[valid])
        other += np.sum((scene.instance[valid] == -1) & (world[:, 2] > 1e-4))
    assert other > 100


def test_stable_rest_and_random_orientation():
    cam = CAMERA.scaled(0.25)
    rested = scenes.make_scene(PARTS, 3, camera=cam, n_distractors=0, n_occluders=0,
                               p_stable=1.0)
    for inst in rested.instances:
        z = _world_vertices(rested, inst)[:, 2]
        assert abs(z.min()) < 1e-9
    floating = scenes.make_scene(PARTS, 3, camera=cam, n_distractors=0, p_stable=0.0)
    for inst in floating.instances:
        z = _world_vertices(floating, inst)[:, 2]
        assert 0.002 - 1e-9 <= z.min() <= 0.02 + 1e-9


def test_resting_faces_of_a_box_and_a_bracket():
    normals, areas = scenes.resting_faces(trimesh.creation.box((0.1, 0.06, 0.02)))
    assert len(normals) == 6
    assert_close(np.sort(areas), np.repeat([0.06 * 0.02, 0.1 * 0.02, 0.1 * 0.06], 2),
                 rtol=1e-9)
    # An L bracket rests on a few of its hull facets only (not on the slanted one).
    normals, _ = scenes.resting_faces(shapes.make_part("l_bracket").mesh)
    assert 2 <= len(normals) <= 8
    assert_close(np.linalg.norm(normals, axis=1), np.ones(len(normals)))


def test_parts_from_plain_meshes_work():
    parts = [shapes.Part.from_mesh(trimesh.creation.box((0.05, 0.04, 0.03)), 1, "box"),
             shapes.Part.from_mesh(trimesh.creation.cylinder(0.02, 0.06), 2, "cyl")]
    scene = scenes.make_scene(parts, 0, camera=CAMERA.scaled(0.25), n_objects=(2, 2))
    assert {i.obj_id for i in scene.instances} == {1, 2}
    assert np.all(scene.surface[scene.instance >= 0] == 0)
    # More objects than parts: parts repeat.
    scene = scenes.make_scene(parts, 1, camera=CAMERA.scaled(0.25), n_objects=(3, 3))
    assert len(scene.instances) == 3


def test_look_at_and_bad_inputs():
    T = scenes.look_at([0.0, -0.5, 0.5])
    assert_close(apply(T, np.zeros((1, 3))), [[0.0, 0.0, np.sqrt(0.5)]], atol=1e-12)
    up = T[:3, :3] @ np.array([0.0, 0.0, 1.0])
    assert up[1] < 0  # world up is image up (negative y)
    with pytest.raises(ValueError, match="parallel"):
        scenes.look_at([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="parts"):
        scenes.make_scene([], 0)
    with pytest.raises(ValueError, match="n_objects"):
        scenes.make_scene(PARTS, 0, n_objects=(4, 2))
    with pytest.raises(ValueError, match="n_objects"):
        scenes.make_scene(PARTS, 0, n_objects=(0, 0))


@pytest.mark.parametrize("kwargs, message", [
    (dict(n_objects=(1.5, 3)), "n_objects"), (dict(n_objects=(2,)), "n_objects"),
    (dict(p_stable=5.0), "p_stable"), (dict(camera=np.eye(3)), "camera: expected a Camera"),
    (dict(sensor="kinect"), "sensor: expected a SensorModel")])
def test_bad_scene_settings_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        scenes.make_scene(shapes.part_library()[:2], np.random.default_rng(0), **kwargs)
