"""Object samples: crops, symmetry sets and skips."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from conftest import assert_close
from stablepose import geometry
from stablepose.camera import Camera, depth_to_points
from stablepose.data import bop
from stablepose.data.samples import samples_from_frame
from stablepose.data.symmetry import symmetry_transforms


def test_real_frame_samples(ycbv_root):
    ds = bop.BopDataset(ycbv_root)
    for im_id in ds.image_ids(0):
        frame = ds.frame(0, im_id)
        skipped = []
        samples = samples_from_frame(ds, 0, im_id, skipped=skipped, margin_px=6)
        assert skipped == [] and len(samples) == len(frame.instances)
        full, _ = depth_to_points(frame.depth, frame.camera)
        for s, inst in zip(samples, frame.instances, strict=True):
            h, w = s.valid.shape
            r0, c0 = s.offset
            assert s.points.shape == s.normals.shape == (h, w, 3)
            assert s.model_points.shape == (500, 3) and s.symmetries.shape == (1, 4, 4)
            # The crop is the frame's cloud, cut out: same numbers (float32), valid inside
            # the visible mask only, NaN elsewhere.
            assert np.all(inst.mask_visib[r0:r0 + h, c0:c0 + w][s.valid])
            with_depth = inst.mask_visib & (frame.depth > 0)
            assert with_depth[r0:r0 + h, c0:c0 + w].sum() == with_depth.sum()  # nothing cut off
            assert with_depth.sum() - s.n_valid < 0.02 * s.n_valid  # few lack a normal
            assert_close(s.points[s.valid], full[r0:r0 + h, c0:c0 + w][s.valid], rtol=1e-6,
                         what="crop points")
            assert np.isnan(s.points[~s.valid]).all() and np.isnan(s.normals[~s.valid]).all()
            pts, nrm = s.valid_points()
            assert_close(np.linalg.norm(nrm, axis=1), np.ones(len(nrm)), rtol=1e-5,
                         what="unit normals")
            assert np.all(np.sum(nrm * pts, axis=1) < 0), "normals face the camera"
            # The observed points lie on the ground-truth-posed model.
            posed = geometry.apply(s.T_m2c, ds.model(s.obj_id).vertices)
            dist = cKDTree(posed).query(pts)[0]
            assert np.median(dist) < 0.01, f"obj {s.obj_id}: {np.median(dist) * 1e3:.1f} mm"
            assert np.array_equal(s.model_points,
                                  ds.model_points(s.obj_id, 500, 0).astype(np.float32))


def _on_cylinder_about(axis, offset, pts):
    """Radial distance and axial coordinate of points about the line (offset, axis)."""
    a = np.asarray(axis) / np.linalg.norm(axis)
    v = pts - offset
    along = v @ a
    return np.linalg.norm(v - np.outer(along, a), axis=1), along


def test_symmetry_transforms_continuous_with_flip():
    axis, offset = np.array([1.0, 2.0, 2.0]) / 3.0, np.array([0.01, -0.02, 0.03])
    flip_axis = np.cross(axis, [0.0, 0.0, 1.0])
    flip_R = geometry.rotation_about_axis(flip_axis, np.pi)
    flip = geometry.make_transform(flip_R, offset - flip_R @ offset)
    S = symmetry_transforms({"symmetries_discrete": [flip],
                             "symmetries_continuous": [{"axis": axis, "offset": offset}]},
                            continuous_step=np.pi / 36)
    assert S.shape == (72, 4, 4)
    assert_close(S[0], np.eye(4), atol=1e-15, what="identity first")
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3)) * 0.05
    r, z = _on_cylinder_about(axis, offset, pts)
    for T in S:
        r2, z2 = _on_cylinder_about(axis, offset, geometry.apply(T, pts))
        assert_close(r2, r, atol=1e-12, what="radius preserved")
        assert_close(np.abs(z2), np.abs(z), atol=1e-12, what="|axial| preserved")
    angles = geometry.rotation_angle(S[0, :3, :3], S[:36, :3, :3])
    assert_close(np.sort(angles)[:3], np.deg2rad([0, 10, 10]), atol=1e-9, what="10 deg steps")
    # Distinct transforms: no two are the same.
    flat = S.reshape(len(S), -1)
    assert np.min(np.linalg.norm(flat[:, None] - flat[None], axis=-1)
                  + np.eye(len(S)) * 10) > 1e-3


def test_symmetry_transforms_discrete_and_errors():
    R = geometry.rotation_about_axis([0, 0, 1], np.pi / 2)
    disc = [geometry.make_transform(np.linalg.matrix_power(R, k), np.zeros(3)) for k in (1, 2, 3)]
    S = symmetry_transforms({"symmetries_discrete": disc})
    assert S.shape == (4, 4, 4)
    assert symmetry_transforms({}).shape == (1, 4, 4)
    with pytest.raises(ValueError, match="continuous_step"):
        symmetry_transforms({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]},
                            continuous_step=0)


@pytest.fixture
def small_root(tmp_path):
    """One frame: a well visible box, a barely visible one, a hidden one, a tiny one."""
    cam = Camera.tless_primesense().scaled(0.25)
    depth = np.full((cam.height, cam.width), 0.8)
    depth[:, :20] = 0.0
    T = geometry.make_transform(np.eye(3), [0.0, 0.0, 0.8])

    def inst(gt, rows, cols, visible_rows):
        mask = np.zeros(depth.shape, bool)
        mask[rows, cols] = True
        visib = np.zeros_like(mask)
        visib[visible_rows, cols] = True
        labels = np.where(visib, np.arange(depth.size).reshape(depth.shape) % 3, -1)
        return bop.FrameInstance(1, gt, T, mask, visib, labels)

    instances = [inst(0, slice(30, 80), slice(40, 100), slice(30, 80)),
                 inst(1, slice(10, 60), slice(100, 150), slice(10, 12)),   # 4 % visible
                 inst(2, slice(60, 90), slice(100, 130), slice(0, 0)),     # hidden
                 inst(3, slice(90, 130), slice(0, 21), slice(90, 130))]    # mostly no depth
    bop.write_models(tmp_path, {1: trimesh.creation.box((0.05, 0.05, 0.05))})
    bop.write_scene(tmp_path, "test", [bop.Frame(0, 0, depth, cam, instances)])
    return tmp_path


def test_skips_are_reported_not_crashes(small_root):
    ds = bop.BopDataset(small_root)
    skipped = []
    samples = samples_from_frame(ds, 0, 0, skipped=skipped)
    assert [s.gt_index for s in samples] == [0]
    assert skipped == [(1, "visib_fract < min"), (2, "visib_fract < min"),
                       (3, "few valid pixels")]
    skipped = []
    samples_from_frame(ds, 0, 0, skipped=skipped, min_visib_fract=0.0)
    assert skipped == [(2, "empty mask_visib"), (3, "few valid pixels")]
    s = samples[0]
    assert s.offset == (26, 36) and s.valid.shape == (58, 68)  # 4 px margin
    assert s.symmetry_class == "none" and s.visib_fract == 1.0
    assert s.patch_labels.shape == s.valid.shape
    assert np.all(s.patch_labels[s.valid] >= 0) and np.all(s.patch_labels[:4] == -1)
