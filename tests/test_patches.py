"""Tests for stablepose.patches: CAPE-style extraction, RANSAC extraction, evaluation."""

from __future__ import annotations

import functools
import time

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from stablepose import geometry
from stablepose.camera import Camera, depth_to_points, organized_normals
from stablepose.data.render import Renderer, SensorModel
from stablepose.data.shapes import part_library
from stablepose.patches import (
    Patch,
    PatchParams,
    RansacParams,
    auto_cell_size,
    evaluate,
    extract_patches,
    extract_patches_unorganized,
    labels_from_patches,
)
from stablepose.patches.organized import cell_statistics

CAMERA = Camera.tless_primesense()
POSES_PER_PART = 2
_extract = extract_patches


def _crop(result, depth, margin: int = 4):
    """Object crop of a one-object frame: points, valid, ground-truth patch labels."""
    rows, cols = np.nonzero(result.instance == 0)
    r0, c0 = max(rows.min() - margin, 0), max(cols.min() - margin, 0)
    r1, c1 = rows.max() + margin + 1, cols.max() + margin + 1
    points, valid = depth_to_points(depth, CAMERA)
    window = (slice(r0, r1), slice(c0, c1))
    valid = valid[window] & (result.instance[window] == 0)
    surface = np.where(valid, result.surface[window], -1)
    # A ground-truth patch is a connected piece of one surface: two separate visible parts of
    # one plane (the faces either side of a slot) are two patches for any extractor.
    gt = np.full(surface.shape, -1)
    surface_of = []
    for s in np.unique(surface[surface >= 0]):
        pieces, n = ndimage.label(surface == s)
        for k in range(1, n + 1):
            gt[pieces == k] = len(surface_of)
            surface_of.append(int(s))
    return points[window], valid, gt, surface_of


@pytest.fixture(scope="module")
def crops():
    """Two seeded random poses of every library part, 0.4-0.7 m away: clean and noisy crops."""
    out = []
    for i, part in enumerate(part_library()):
        renderer = Renderer([part.mesh], [part.face_surface])
        for j in range(POSES_PER_PART):
            rng = np.random.default_rng(1000 * i + j)
            t = [rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.4, 0.7)]
            T = geometry.make_transform(geometry.random_rotation(rng), np.array(t))
            result = renderer.render(CAMERA, [T])
            kinds = [s.kind for s in part.surfaces]
            for noisy in (False, True):
                depth = SensorModel().apply(result, rng) if noisy else result.depth
                points, valid, gt, surface_of = _crop(result, depth)
                out.append(dict(part=part, noisy=noisy, points=points, valid=valid, gt=gt,
                                gt_kinds=[kinds[s] for s in surface_of],
                                surfaces=[part.surfaces[s].transformed(T) for s in surface_of]))
    return out


def _score(crops, noisy: bool):
    ious, found, total, kinds_ok = [], 0, 0, []
    for c in (c for c in crops if c["noisy"] == noisy):
        patches = extract_patches(c["points"], c["valid"])
        ev = evaluate(labels_from_patches(patches, c["valid"].shape), c["gt"],
                      [p.kind for p in patches], c["gt_kinds"], min_gt_pixels=200)
        ious += [m[2] for m in ev.matches]
        found += len(ev.matches)
        total += len(ev.gt_ids)
        kinds_ok += [patches[p].kind == c["gt_kinds"][g] for g, p, _ in ev.matches]
    return np.mean(ious), found / total, np.mean(kinds_ok)


def test_noise_free_crops_are_segmented(crops):
    mean_iou, recall, kind_acc = _score(crops, noisy=False)
    assert mean_iou >= 0.9, f"mean IoU of matched patches {mean_iou:.3f}"
    assert recall >= 0.9, f"found {recall:.3f} of the ground-truth patches with >= 200 px"
    assert kind_acc >= 0.95, f"kind accuracy {kind_acc:.3f}"


def test_noisy_crops_keep_matched_iou(crops):
    mean_iou, _, _ = _score(crops, noisy=True)
    assert mean_iou >= 0.8, f"mean IoU of matched patches with sensor noise {mean_iou:.3f}"


def test_patch_models_match_the_analytic_surfaces(crops):
    """Matched patches carry the right model: plane normals and cylinder radii and axes."""
    checked = {"plane": 0, "cylinder": 0}
    for c in (c for c in crops if not c["noisy"]):
        patches = extract_patches(c["points"], c["valid"])
        ev = evaluate(labels_from_patches(patches, c["valid"].shape), c["gt"],
                      min_gt_pixels=500, iou_threshold=0.8)
        for g, p, _ in ev.matches:
            patch, surf = patches[p], c["surfaces"][g]
            if patch.kind != surf.kind:
                continue
            assert patch.points.shape == patch.normals.shape == (patch.size, 3)
            assert np.allclose(np.linalg.norm(patch.normals, axis=1), 1.0)
            assert np.all(np.sum(patch.normals * patch.points, axis=1) < 0), "not to camera"
            assert patch.rms < 1e-3
            if surf.kind == "plane":
                assert np.linalg.norm(patch.normal) == pytest.approx(1.0)
                assert patch.normal @ patch.centroid < 0
                assert abs(patch.normal @ surf.normal) > np.cos(np.deg2rad(2.0))
                # Border pixels join within pixel_k * sigma(z) of the cell-level model (3.6 mm
                # at 0.4 m); the refit moves the plane a little.
                dist = np.abs(patch.points @ patch.normal - patch.offset)
                assert dist.max() < 6e-3 and np.median(dist) < 1e-3
            else:
                assert patch.radius == pytest.approx(surf.radius, rel=0.1)
                assert abs(patch.axis_dir @ surf.direction) > np.cos(np.deg2rad(5.0))
            checked[surf.kind] += 1
    assert checked["plane"] >= 20 and checked["cylinder"] >= 5, checked


def test_extraction_is_deterministic_and_ordered(crops):
    c = next(c for c in crops if c["noisy"])
    a = extract_patches(c["points"], c["valid"])
    b = extract_patches(c["points"].copy(), c["valid"].copy())
    assert [p.kind for p in a] == [p.kind for p in b]
    for p, q in zip(a, b, strict=True):
        np.testing.assert_array_equal(p.pixels, q.pixels)
    sizes = [p.size for p in a]
    assert sizes == sorted(sizes, reverse=True)
    all_pixels = np.concatenate([p.pixels for p in a])
    assert len(np.unique(all_pixels)) == len(all_pixels), "patches overlap"
    assert np.all(c["valid"].ravel()[all_pixels]), "a patch holds an invalid pixel"


@pytest.fixture(scope="module")
def full_frame():
    """A 640x480 frame: a table plane and three parts on it, noise-free."""
    parts = part_library()
    table = trimesh.creation.box(extents=(1.5, 1.5, 0.02))
    chosen = [parts[i] for i in (0, 8, 12)]
    meshes = [table] + [p.mesh for p in chosen]
    labels = [np.zeros(len(table.faces), dtype=np.int64)] + [p.face_surface + 100 * (k + 1)
                                                             for k, p in enumerate(chosen)]
    camera = Camera.from_intrinsics(572.4, 573.6, 325.3, 242.0, 640, 480)
    tilt = geometry.rotation_about_axis(np.array([1.0, 0, 0]), np.deg2rad(-120))
    poses = [geometry.make_transform(tilt, np.array([0, 0.12, 0.9]))]
    rng = np.random.default_rng(7)
    for x in (-0.15, 0.0, 0.15):
        poses.append(geometry.make_transform(geometry.random_rotation(rng),
                                             np.array([x, -0.02, 0.75])))
    result = Renderer(meshes, labels).render(camera, poses)
    points, valid = depth_to_points(result.depth, camera)
    return points, valid, result.surface, tilt @ np.array([0, 0, 1.0])


def test_full_frame_scene(full_frame):
    """20 px cells on a 640x480 frame; the big surfaces found."""
    points, valid, surface, table_normal = full_frame
    assert auto_cell_size(480, 640) == 20
    patches = extract_patches(points, valid)
    ev = evaluate(labels_from_patches(patches, valid.shape), surface, min_gt_pixels=3000)
    assert ev.recall >= 0.8 and ev.mean_iou >= 0.9, (ev.recall, ev.mean_iou)
    table_patch = patches[0]
    assert table_patch.kind == "plane"
    assert abs(table_patch.normal @ table_normal) > 0.999


def test_full_frame_speed(full_frame):
    """Catches only a large slowdown: ~6 ms a frame on one core of the dev machine (the
    target is 10 ms, CAPE's C++ 3 ms); 40 ms leaves room for slow CI machines. CPU time of
    this process, not wall time, so that other jobs on a busy machine do not count."""
    points, valid, _, _ = full_frame
    extract_patches(points, valid)
    times = []
    for _ in range(5):
        t0 = time.process_time()
        extract_patches(points, valid)
        times.append(time.process_time() - t0)
    assert np.median(times) < 0.040, f"median {np.median(times) * 1e3:.1f} ms per 640x480 frame"


def _assert_same_patches(a: list, b: list) -> None:
    assert [p.kind for p in a] == [p.kind for p in b]
    for p, q in zip(a, b, strict=True):
        np.testing.assert_array_equal(p.pixels, q.pixels)
        np.testing.assert_array_equal(p.points, q.points)
        np.testing.assert_allclose(p.normals, q.normals, rtol=0, atol=1e-6)  # round-off
        np.testing.assert_allclose(p.rms, q.rms, rtol=1e-6, atol=1e-12)


def test_compiled_kernels_give_the_numpy_patches(crops, full_frame):
    """The numba kernels against the numpy reference: the same patches, pixel for pixel, on
    every clean and noisy crop (planes, cylinders, small faces) and on a 640x480 frame."""
    items = [(c["points"], c["valid"]) for c in crops] + [full_frame[:2]]
    cylinders = 0
    for points, valid in items:
        compiled = extract_patches(points, valid)
        _assert_same_patches(compiled, extract_patches(points, valid, compiled=False))
        cylinders += sum(p.kind == "cylinder" for p in compiled)
    assert cylinders >= 10


def test_cylinder_triples_are_uniform_and_distinct():
    from stablepose.patches.organized import _distinct_triples

    t = _distinct_triples(4, 24000, np.random.default_rng(0))
    assert t.shape == (24000, 3) and t.min() == 0 and t.max() == 3
    assert np.all((t[:, 0] != t[:, 1]) & (t[:, 0] != t[:, 2]) & (t[:, 1] != t[:, 2]))
    counts = np.unique(t @ [16, 4, 1], return_counts=True)[1]
    assert len(counts) == 24 and np.all(np.abs(counts - 1000) < 150)   # 24 ordered triples
    np.testing.assert_array_equal(t, _distinct_triples(4, 24000, np.random.default_rng(0)))


# --- bad input ---------------------------------------------------------------------------

@pytest.mark.parametrize("compiled", [True, False])
def test_bad_input_gives_empty_result_or_value_error(compiled):
    pts = np.zeros((60, 80, 3))
    pts[..., 2] = 0.5
    extract_patches = functools.partial(_extract, compiled=compiled)
    assert extract_patches(np.full((60, 80, 3), np.nan)) == []          # all invalid
    assert extract_patches(pts, np.zeros((60, 80), dtype=bool)) == []   # nothing valid
    assert extract_patches(pts[:3, :3]) == []                           # smaller than a cell
    with pytest.raises(ValueError, match="points"):
        extract_patches(np.zeros((60, 80)))
    with pytest.raises(ValueError, match="valid"):
        extract_patches(pts, np.ones((60, 81), dtype=bool))
    with pytest.raises(ValueError, match="cell_size"):
        extract_patches(pts, params=PatchParams(cell_size=1))
    with pytest.raises(ValueError, match="stats_stride"):
        extract_patches(pts, params=PatchParams(cell_size=5, stats_stride=2))


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("shape", [(96, 128), (480, 640)])
def test_nan_points_never_join_a_patch(compiled, shape):
    """A tilted plane with NaN or inf sprinkled in x, y or z, all marked valid: on a crop
    (small cells, every pixel in the cell sums) and on a full frame (20 px cells whose sums
    skip every other row and column, so a bad pixel may sit in a usable cell)."""
    H, W = shape
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
    depth = 0.6 + 0.001 * rows * 96 / H
    camera = Camera.from_intrinsics(500.0 * W / 128, 500.0 * W / 128, W / 2, H / 2, W, H)
    pts, _ = depth_to_points(depth, camera)
    rng = np.random.default_rng(0)
    bad = rng.random((H, W)) < 0.02
    pts[bad, rng.integers(0, 3, int(bad.sum()))] = rng.choice([np.nan, np.inf], int(bad.sum()))
    patches = extract_patches(pts, np.ones((H, W), dtype=bool), compiled=compiled)
    assert len(patches) == 1 and patches[0].kind == "plane"
    assert np.all(np.isfinite(patches[0].points))
    assert not np.isin(patches[0].pixels, np.flatnonzero(bad)).any()
    assert patches[0].size > 0.8 * H * W


def test_depth_at_or_below_zero_never_joins_a_patch_on_either_path():
    """Pixels marked valid with z = 0, z < 0 or z = NaN (the compiled kernels screen depth
    themselves, the numpy path before its first step): the same patches on both paths, none
    of those pixels in one, and an image of such pixels alone gives no cells."""
    rows, cols = np.mgrid[0:96, 0:128].astype(np.float64)
    camera = Camera.from_intrinsics(500.0, 500.0, 64.0, 48.0, 128, 96)
    pts, _ = depth_to_points(0.6 + 0.001 * rows, camera)
    rng = np.random.default_rng(1)
    bad = rng.random((96, 128)) < 0.05
    pts[bad, 2] = rng.choice([0.0, -0.6, np.nan], int(bad.sum()))
    valid = np.ones((96, 128), dtype=bool)
    compiled = extract_patches(pts, valid)
    _assert_same_patches(compiled, extract_patches(pts, valid, compiled=False))
    assert len(compiled) == 1 and compiled[0].size > 0.8 * 96 * 128
    assert not np.isin(compiled[0].pixels, np.flatnonzero(bad)).any()
    assert np.all(compiled[0].points[:, 2] > 0)
    flat = np.zeros((96, 128, 3))
    for compiled_path in (True, False):
        assert cell_statistics(flat, valid, compiled=compiled_path) is None
        assert extract_patches(flat, valid, compiled=compiled_path) == []


def test_patch_rejects_incomplete_models():
    with pytest.raises(ValueError, match="kind"):
        Patch("sphere", np.arange(3), np.zeros((3, 3)), np.zeros((3, 3)), 0.0)
    with pytest.raises(ValueError, match="plane"):
        Patch("plane", np.arange(3), np.zeros((3, 3)), np.zeros((3, 3)), 0.0)


# --- evaluation --------------------------------------------------------------------------

def test_evaluate_perfect_partial_and_kinds():
    gt = np.full((20, 20), -1)
    gt[:10, :10], gt[:10, 10:], gt[10:, :] = 0, 1, 2
    kinds = ["plane", "plane", "cylinder"]
    perfect = evaluate(gt + 0, gt, kinds, kinds)
    assert perfect.mean_iou == 1.0 and perfect.recall == 1.0 and perfect.precision == 1.0
    assert perfect.kind_accuracy == 1.0
    relabel = np.array([5, 3, 4])[gt]  # same segmentation, other ids
    ev = evaluate(relabel, gt, {5: "plane", 3: "plane", 4: "plane"}, kinds)
    assert ev.mean_iou == 1.0 and ev.kind_accuracy == pytest.approx(2 / 3)
    half = gt.copy()
    half[10:, 10:] = -1  # patch 2 half found: IoU 0.5, still a match
    ev = evaluate(half, gt)
    assert ev.matched_iou.tolist() == [1.0, 1.0, 0.5] and ev.recall == 1.0
    ev = evaluate(half, gt, iou_threshold=0.6)
    assert ev.recall == pytest.approx(2 / 3) and ev.mean_iou == 1.0
    assert ev.mean_iou_all == pytest.approx(2.5 / 3)
    merged = np.where(gt >= 0, 0, -1)  # one prediction for everything
    ev = evaluate(merged, gt)
    assert ev.recall == pytest.approx(1 / 3) and ev.precision == 1.0


def test_evaluate_ignores_other_kinds_and_small_patches():
    gt = np.full((10, 10), -1)
    gt[:5], gt[5:, :2], gt[5:, 2:] = 0, 1, 2
    pred = gt.copy()
    ev = evaluate(pred, gt, gt_kinds=["plane", "plane", "other"], min_gt_pixels=20)
    assert ev.gt_ids.tolist() == [0] and ev.pred_ids.tolist() == [0] and ev.precision == 1.0
    with pytest.raises(ValueError, match="shapes differ"):
        evaluate(pred, gt[:5])
    with pytest.raises(ValueError, match="integer"):
        evaluate(pred.astype(float), gt)


def test_labels_from_patches_round_trip():
    p = Patch("plane", np.array([0, 5, 7]), np.zeros((3, 3)), np.tile([0, 0, -1.0], (3, 1)),
              0.0, normal=np.array([0, 0, -1.0]), offset=-0.5)
    labels = labels_from_patches([p], (3, 3))
    assert labels.ravel().tolist() == [0, -1, -1, -1, -1, 0, -1, 0, -1]
    with pytest.raises(ValueError, match="pixels"):
        labels_from_patches([p], (2, 3))


# --- unorganized clouds ------------------------------------------------------------------

def _plane_and_cylinder(rng, n=3000):
    uv = rng.uniform(-0.04, 0.04, size=(n, 2))
    plane = np.column_stack([uv, np.full(n, 0.7)])
    theta = rng.uniform(np.pi * 0.6, np.pi * 1.4, n)
    cyl = np.column_stack([0.1 + 0.02 * np.cos(theta), rng.uniform(-0.04, 0.04, n),
                           0.68 + 0.02 * np.sin(theta)])
    normals = np.concatenate([np.tile([0, 0, -1.0], (n, 1)),
                              np.column_stack([np.cos(theta), np.zeros(n), np.sin(theta)])])
    return np.concatenate([plane, cyl]), normals


def test_unorganized_finds_plane_and_cylinder():
    pts, nrm = _plane_and_cylinder(np.random.default_rng(0))
    patches = extract_patches_unorganized(pts, nrm, seed=3)
    kinds = sorted(p.kind for p in patches[:2])
    assert kinds == ["cylinder", "plane"], [(p.kind, p.size) for p in patches]
    cyl = next(p for p in patches if p.kind == "cylinder")
    assert cyl.radius == pytest.approx(0.02, rel=0.05)
    assert abs(cyl.axis_dir[1]) > 0.99
    assert cyl.size > 2700 and np.all(cyl.pixels >= 3000)
    again = extract_patches_unorganized(pts, nrm, seed=3)
    assert [p.size for p in again] == [p.size for p in patches]
    # Normals of any length are normalised: the same patches.
    scaled = extract_patches_unorganized(pts, nrm * np.linspace(0.5, 10, len(nrm))[:, None],
                                         seed=3)
    assert [p.size for p in scaled] == [p.size for p in patches]
    # Open3D-estimated normals work too.
    assert {p.kind for p in extract_patches_unorganized(pts, None, seed=3)[:2]} == {"plane",
                                                                                 "cylinder"}


def test_unorganized_bad_input():
    assert extract_patches_unorganized(np.zeros((10, 3)), np.tile([0, 0, 1.0], (10, 1))) == []
    assert extract_patches_unorganized(np.full((500, 3), np.nan), None) == []
    with pytest.raises(ValueError, match="points"):
        extract_patches_unorganized(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="normals"):
        extract_patches_unorganized(np.zeros((10, 3)), np.zeros((9, 3)))


# --- real sensor frames (YCB-Video) ------------------------------------------------------

BOXES = (3, 8, 21)  # sugar box, gelatin box, foam brick
FACE_NORMALS = np.array([[-1, 0, 0], [0, -1, 0], [0, 0, -1], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])


def _object_crop(frame, inst):
    points, valid = depth_to_points(frame.depth, frame.camera)
    rows, cols = np.nonzero(inst.mask_visib)
    window = (slice(rows.min(), rows.max() + 1), slice(cols.min(), cols.max() + 1))
    return points[window], inst.mask_visib[window] & valid[window]


def _model_frame(points, valid, T):
    R, t = T[:3, :3], T[:3, 3]
    return (np.where(valid[..., None], points, 0.0) - t) @ R


def test_real_ycbv_box_faces_and_can(ycbv_root):
    """Box faces (>= 500 visible px) are found as planes; the master chef can as a cylinder.

    Faces are labelled from the ground-truth pose: each visible pixel, moved into the model
    frame, goes to the nearest face of the model's bounding box among the faces turned
    towards the camera (not seen edge-on), if within 1 cm of it. YCB-Video poses are a few mm
    and degrees off (the gelatin box's sides come out ~15 deg off the fitted planes), so a
    face counts as found when one plane patch holds at least half of its pixels with a
    normal within 20 deg of the face's.
    """
    from stablepose.data.bop import BopDataset

    ds = BopDataset(ycbv_root, "test")
    info = ds.models_info
    checked_faces, checked_can = 0, 0
    for im_id in ds.image_ids(0):
        frame = ds.frame(0, im_id)
        for inst in frame.instances:
            if inst.obj_id not in BOXES + (1,):
                continue
            points, valid = _object_crop(frame, inst)
            patches = extract_patches(points, valid)
            xm = _model_frame(points, valid, inst.T_m2c)
            i = info[inst.obj_id]
            lo = np.array([i["min_x"], i["min_y"], i["min_z"]])
            hi = lo + np.array([i["size_x"], i["size_y"], i["size_z"]])
            if inst.obj_id in BOXES:
                dist = np.concatenate([np.abs(xm - lo), np.abs(xm - hi)], -1)
                # Only faces turned towards the camera can be seen.
                centres = np.concatenate([np.diag(lo), np.diag(hi)]) + (1 - np.abs(
                    FACE_NORMALS)) * (lo + hi) / 2
                cam = geometry.apply(inst.T_m2c, centres)
                view_cos = np.sum((FACE_NORMALS @ inst.T_m2c[:3, :3].T) * cam, axis=1) / (
                    np.linalg.norm(cam, axis=1))
                facing = view_cos < -0.25  # seen at least 15 deg away from edge-on
                face = np.argmin(np.where(facing, dist, np.inf), -1)
                near = np.min(np.where(facing, dist, np.inf), -1) < 0.01
                face = np.where(valid & near, face, -1).ravel()
                for f in np.flatnonzero(np.bincount(face[face >= 0], minlength=6) >= 500):
                    n_cam = inst.T_m2c[:3, :3] @ FACE_NORMALS[f]
                    share = [np.sum(face[p.pixels] == f) / np.sum(face == f)
                             for p in patches if p.kind == "plane"
                             and p.normal @ n_cam > np.cos(np.deg2rad(20))]
                    assert max(share, default=0) >= 0.5, (inst.obj_id, f, share)
                    checked_faces += 1
            else:  # master chef can: axis = model z, radius = half the x size
                centre = (lo + hi) / 2
                radial = np.hypot(xm[..., 0] - centre[0], xm[..., 1] - centre[1])
                r0 = i["size_x"] / 2
                side = (valid & (np.abs(radial - r0) < 0.006) & (xm[..., 2] > lo[2] + 0.006)
                        & (xm[..., 2] < hi[2] - 0.006))
                ev = evaluate(labels_from_patches(patches, valid.shape), np.where(side, 0, -1))
                assert ev.matches, "can side not found"
                can = patches[ev.matches[0][1]]
                assert can.kind == "cylinder" and ev.matches[0][2] >= 0.7
                assert can.radius == pytest.approx(r0, rel=0.1)
                assert abs(can.axis_dir @ inst.T_m2c[:3, 2]) > np.cos(np.deg2rad(10))
                checked_can += 1
    assert checked_faces >= 7 and checked_can == 1, (checked_faces, checked_can)


def test_organized_normals_agree_with_patch_normals(crops):
    """Patch model normals agree with per-pixel normals from the camera module."""
    c = next(c for c in crops if not c["noisy"] and c["part"].name == "block_with_bore")
    n, ok = organized_normals(c["points"], c["valid"])
    patch = extract_patches(c["points"], c["valid"])[0]
    pix = patch.pixels[ok.ravel()[patch.pixels]]
    cos = np.sum(n.reshape(-1, 3)[pix] * patch.normal, axis=1)
    assert np.median(cos) > 0.999


@pytest.mark.parametrize("make, message", [
    (lambda: PatchParams(stats_stride=-1), "stats_stride"),
    (lambda: PatchParams(cell_size=6.0), "cell_size"),
    (lambda: PatchParams(cell_size=0), "cell_size"),
    (lambda: PatchParams(n_bins=0), "n_bins"),
    (lambda: PatchParams(min_seed_cells=0), "min_seed_cells"),
    (lambda: PatchParams(cylinder_iters=0), "cylinder_iters"),
    (lambda: PatchParams(fit_max_points=0), "fit_max_points"),
    (lambda: PatchParams(grow_cos=1.5), "grow_cos"),
    (lambda: PatchParams(min_radius=0.6), "min_radius"),
    (lambda: RansacParams(kinds=("planes",)), "kinds"),
    (lambda: RansacParams(distance=0.0), "distance"),
    (lambda: RansacParams(min_points=1), "min_points"),
    (lambda: PatchParams(grow_slope=-0.1), "grow_slope"),
])
def test_parameters_are_checked_when_made(make, message):
    with pytest.raises(ValueError, match=message):
        make()
