"""Patch extraction: speed and accuracy against Open3D, on the same synthetic frames.

Compares, on 640x480 frames and on object crops cut from them:

- ``ours``: :func:`stablepose.patches.extract_patches` (CAPE-style, organized), with its
  per-pixel stages compiled (numba kernels, the default);
- ``ours-numpy``: the same with ``compiled=False``, the pure numpy reference; the script
  checks that both give the same labels on every frame and crop;
- ``o3d-planar``: Open3D's ``PointCloud.detect_planar_patches`` (robust-statistics planar
  patches; needs normals, so Open3D's ``estimate_normals`` with 30 neighbours is timed with
  it, as a user must run both). A point belongs to the first patch box that contains it;
- ``o3d-ransac``: iterative ``PointCloud.segment_plane`` (RANSAC, 5 mm, 200 iterations),
  removing inliers until fewer than ``min_points`` remain or 12 planes were found.

Frames: a table plane and three library parts at random poses, rendered by
``stablepose.data.render`` (``--noise`` adds the default ``SensorModel``); cluttered frames:
four library parts scaled to 12-30 cm side by side on the table. Accuracy:
``stablepose.patches.evaluate`` against the rendered surface labels, ground-truth patches of
at least 3000 px (frames) or 200 px (crops). Each method runs on one thread (OMP, BLAS
numba and Open3D's OpenMP pools are set to 1 before any import), the methods run interleaved
(each frame: one run of every method, ``--repeat`` times), a frame's time is the best of its
runs (as ``timeit`` advises: the minimum is the least disturbed by other processes), and
every row gives its time as a ratio to ``ours``.

Run: ``python benchmarks/bench_patches.py [--frames 5] [--repeat 5] [--noise]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402
import trimesh  # noqa: E402

from stablepose import geometry  # noqa: E402
from stablepose.camera import Camera, depth_to_points  # noqa: E402
from stablepose.data.render import Renderer, SensorModel  # noqa: E402
from stablepose.data.shapes import part_library  # noqa: E402
from stablepose.patches import evaluate, extract_patches, labels_from_patches  # noqa: E402

CAMERA = Camera.from_intrinsics(572.4, 573.6, 325.3, 242.0, 640, 480)


def _render_frame(meshes, labels, poses, noise: bool, rng):
    """(points, valid, surface labels, instance image) of meshes at poses, noisy or not."""
    result = Renderer(meshes, labels).render(CAMERA, poses)
    depth = SensorModel().apply(result, rng) if noise else result.depth
    points, valid = depth_to_points(depth, CAMERA)
    return points, valid, result.surface, result.instance


def make_frames(n: int, noise: bool, seed: int = 0):
    """``n`` frames: (points, valid, surface labels, instance image)."""
    parts = part_library()
    table = trimesh.creation.box(extents=(1.5, 1.5, 0.02))
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        chosen = [parts[i] for i in rng.choice(len(parts), 3, replace=False)]
        meshes = [table] + [p.mesh for p in chosen]
        labels = [np.zeros(len(table.faces), dtype=np.int64)] + [
            p.face_surface + 100 * (k + 1) for k, p in enumerate(chosen)]
        tilt = geometry.rotation_about_axis(np.array([1.0, 0, 0]),
                                            np.deg2rad(rng.uniform(-130, -110)))
        poses = [geometry.make_transform(tilt, np.array([0, 0.12, 0.9]))]
        for x in (-0.15, 0.0, 0.15):
            t = np.array([x + rng.uniform(-0.03, 0.03), rng.uniform(-0.05, 0.0),
                          rng.uniform(0.6, 0.8)])
            poses.append(geometry.make_transform(geometry.random_rotation(rng), t))
        frames.append(_render_frame(meshes, labels, poses, noise, rng))
    return frames


def make_cluttered_frames(n: int, noise: bool, n_parts: int = 4, scale: float = 2.5,
                          seed: int = 1):
    """``n`` frames of ``n_parts`` library parts scaled ``scale`` times (12-30 cm, the size of
    household objects) side by side on the table: more, larger and nearer surfaces than
    :func:`make_frames`, so more regions, borders and cylinder fits per frame."""
    parts = part_library()
    table = trimesh.creation.box(extents=(1.5, 1.5, 0.02))
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        chosen = [parts[i] for i in rng.choice(len(parts), n_parts, replace=False)]
        meshes = [table] + [p.mesh.copy().apply_scale(scale) for p in chosen]
        labels = [np.zeros(len(table.faces), dtype=np.int64)] + [
            p.face_surface + 100 * (k + 1) for k, p in enumerate(chosen)]
        tilt = geometry.rotation_about_axis(np.array([1.0, 0, 0]),
                                            np.deg2rad(rng.uniform(-130, -110)))
        poses = [geometry.make_transform(tilt, np.array([0, 0.12, 0.9]))]
        for k in range(n_parts):
            t = np.array([-0.3 + 0.6 * (k + rng.uniform(0.3, 0.7)) / n_parts,
                          rng.uniform(-0.08, 0.02), rng.uniform(0.7, 0.85)])
            poses.append(geometry.make_transform(geometry.random_rotation(rng), t))
        frames.append(_render_frame(meshes, labels, poses, noise, rng))
    return frames


def make_crops(frames, margin: int = 4):
    crops = []
    for points, valid, surface, instance in frames:
        for i in range(1, instance.max() + 1):
            rows, cols = np.nonzero(instance == i)
            if rows.size < 500:
                continue
            w = (slice(max(rows.min() - margin, 0), rows.max() + margin + 1),
                 slice(max(cols.min() - margin, 0), cols.max() + margin + 1))
            v = valid[w] & (instance[w] == i)
            crops.append((points[w], v, np.where(v, surface[w], -1), None))
    return crops


def run_ours(points, valid):
    return labels_from_patches(extract_patches(points, valid), valid.shape)


def run_ours_numpy(points, valid):
    return labels_from_patches(extract_patches(points, valid, compiled=False), valid.shape)


def _cloud(points, valid):
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[valid]))
    return pcd, np.flatnonzero(valid.ravel())


def run_o3d_planar(points, valid):
    pcd, pix = _cloud(points, valid)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
    boxes = pcd.detect_planar_patches(normal_variance_threshold_deg=60, coplanarity_deg=75,
                                      outlier_ratio=0.75, min_plane_edge_length=0.0,
                                      min_num_points=0,
                                      search_param=o3d.geometry.KDTreeSearchParamKNN(30))
    labels = np.full(valid.size, -1, dtype=np.int32)
    taken = np.zeros(len(pix), dtype=bool)
    for k, box in enumerate(boxes):
        inside = np.asarray(box.get_point_indices_within_bounding_box(pcd.points), dtype=int)
        inside = inside[~taken[inside]]
        taken[inside] = True
        labels[pix[inside]] = k
    return labels.reshape(valid.shape)


def run_o3d_ransac(points, valid, min_points: int = 200, max_planes: int = 12):
    pcd, pix = _cloud(points, valid)
    labels = np.full(valid.size, -1, dtype=np.int32)
    remaining = np.arange(len(pix))
    for k in range(max_planes):
        if len(remaining) < min_points:
            break
        sub = pcd.select_by_index(remaining)
        _, inl = sub.segment_plane(distance_threshold=0.005, ransac_n=3, num_iterations=200)
        inl = np.asarray(inl, dtype=int)
        if len(inl) < min_points:
            break
        labels[pix[remaining[inl]]] = k
        remaining = np.delete(remaining, inl)
    return labels.reshape(valid.shape)


METHODS = {"ours": run_ours, "ours-numpy": run_ours_numpy, "o3d-planar": run_o3d_planar,
           "o3d-ransac": run_o3d_ransac}


def bench(items, repeat: int, min_gt: int):
    """Per method: (mean best time per item, mean matched IoU, mean recall); the methods run
    interleaved on each item. Exits if the compiled and numpy paths label any item apart."""
    times = {name: [] for name in METHODS}
    ious = {name: [] for name in METHODS}
    recalls = {name: [] for name in METHODS}
    o3d.utility.random.seed(0)
    for points, valid, gt, _ in items:
        labels = {name: fn(points, valid) for name, fn in METHODS.items()}
        if not np.array_equal(labels["ours"], labels["ours-numpy"]):
            raise SystemExit("the compiled and numpy paths disagree on a frame's labels")
        best = dict.fromkeys(METHODS, np.inf)
        for _ in range(repeat):
            for name, fn in METHODS.items():
                t0 = time.perf_counter()
                fn(points, valid)
                best[name] = min(best[name], time.perf_counter() - t0)
        for name in METHODS:
            times[name].append(best[name])
            ev = evaluate(labels[name], np.where(valid, gt, -1), min_gt_pixels=min_gt)
            ious[name] += [m[2] for m in ev.matches]
            recalls[name].append(ev.recall)
    return {name: (float(np.mean(times[name])),
                   float(np.mean(ious[name])) if ious[name] else float("nan"),
                   float(np.nanmean(recalls[name]))) for name in METHODS}


def print_table(title: str, rows: dict) -> None:
    ours = rows["ours"][0]
    print(f"\n{title}")
    print(f"{'method':<12} {'ms/frame':>9} {'frames/s':>9} {'time/ours':>10} "
          f"{'mean IoU':>9} {'recall@.5':>10}")
    for name, (t, iou, rec) in rows.items():
        print(f"{name:<12} {t * 1e3:9.2f} {1 / t:9.1f} {t / ours:10.2f} {iou:9.3f} {rec:10.3f}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--noise", action="store_true", help="add the default SensorModel noise")
    args = ap.parse_args(argv)
    frames = make_frames(args.frames, args.noise)
    crops = make_crops(frames)
    kind = "sensor noise" if args.noise else "noise-free"
    run_ours(*frames[0][:2])                   # compiles the kernels (or loads their cache)
    print(f"{args.frames} frames 640x480 and {len(crops)} object crops, {kind}, one thread; "
          f"mean IoU of matched patches (IoU >= 0.5), recall of ground-truth patches")
    print_table("640x480 frames (ground-truth patches >= 3000 px)",
                bench(frames, args.repeat, 3000))
    print_table(f"640x480 cluttered frames: 4 parts at 2.5x scale, {args.frames} frames "
                "(ground-truth patches >= 3000 px)",
                bench(make_cluttered_frames(args.frames, args.noise), args.repeat, 3000))
    print_table("object crops (ground-truth patches >= 200 px)", bench(crops, args.repeat, 200))
    print("\nours and ours-numpy gave the same labels on every frame and crop")


if __name__ == "__main__":
    main()
