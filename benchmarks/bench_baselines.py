"""Classical depth-only baselines on synthetic crops of the part library: time and ADI recall;
with ``--data``, StablePose + ICP beside them on a data set's test targets.

Run: ``python benchmarks/bench_baselines.py [--n 10] [--parts l_bracket,d_shaft] [--scenes]``,
or ``python benchmarks/bench_baselines.py --data data/small [--checkpoint CKPT] [--n 300]``.

``--data``: a seeded ``--n`` of the test split's targets (``experiments.test_targets``), each
estimated by StablePose + ICP (the checkpoint, default the shipped one, with the kit's ICP
from its route's and heads' poses, as ``experiments.evaluate_run(..., icp=True)``), PPF + ICP
and FPFH + RANSAC + ICP (as ``experiments.evaluate_classical``), on the same targets and
detections (ground-truth visible masks), one thread each; the three take turns frame by frame,
so that a change of load on the machine falls on all of them. Times include the crop and
exclude the peers' per-object training and the loading of the compiled kernels (StablePose's
first estimate, untimed, loads those every method uses: ``StablePoseEstimator.
estimate_batch``). ADI recall as the experiments count it (ADI < 0.1 d against
``experiments.MODEL_POINTS`` model points; a failure counts as wrong). The script prints each
method's recall and time per object, the time as a multiple of StablePose + ICP's, and
StablePose + ICP's time per stage (crop, patches, groups, network, averaging, ICP).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from stablepose.baselines import model_cloud, render_crop  # noqa: E402
from stablepose.baselines.fpfh import FPFHEstimator  # noqa: E402
from stablepose.baselines.ppf import PPFEstimator  # noqa: E402
from stablepose.camera import depth_to_points, organized_normals  # noqa: E402
from stablepose.data.render import SensorModel  # noqa: E402
from stablepose.data.scenes import make_scene  # noqa: E402
from stablepose.data.shapes import PART_NAMES, make_part  # noqa: E402
from stablepose.geometry import make_transform, random_rotation  # noqa: E402
from stablepose.metrics import SISO_ADD_THRESHOLD, adi  # noqa: E402

METHODS = [
    ("ppf", lambda part, p, n: PPFEstimator(p, n, diameter=part.diameter)),
    ("fpfh", lambda part, p, n: FPFHEstimator(p, n, diameter=part.diameter)),
]

N_EVAL_POINTS = 2000  # model points for the ADI error (a different sample from the methods')
MIN_CROP_POINTS = 100  # a crop this small is redrawn or skipped
MIN_VISIB_FRACT = 0.1  # scene instances less visible than this are skipped (BOP)
MAX_SCENES = 500  # --scenes gives up drawing after this many frames


def isolated_crops(parts, n: int, seed: int, sensor: SensorModel | None) -> dict:
    """``n`` crops ``(T_m2c, points, normals)`` of each part alone, by part name."""
    crops = {}
    for part in parts:
        rng = np.random.default_rng([seed, part.obj_id])
        crops[part.name] = []
        while len(crops[part.name]) < n:
            T = make_transform(random_rotation(rng), [rng.uniform(-0.05, 0.05),
                                                      rng.uniform(-0.05, 0.05),
                                                      rng.uniform(0.5, 0.9)])
            points, normals = render_crop(part.mesh, T, sensor=sensor, rng=rng)
            if len(points) >= MIN_CROP_POINTS:
                crops[part.name].append((T, points, normals))
    return crops


def scene_crops(parts, n: int, seed: int, sensor: SensorModel | None) -> dict:
    """Up to ``n`` crops of each part's visible pixels in tabletop scenes, by part name."""
    rng = np.random.default_rng(seed)
    crops = {part.name: [] for part in parts}
    sensor = SensorModel.noiseless() if sensor is None else sensor
    for _ in range(MAX_SCENES):
        if all(len(c) >= n for c in crops.values()):
            break
        scene = make_scene(parts, rng, sensor=sensor)
        for inst in scene.instances:
            name = parts[inst.part_index].name
            if len(crops[name]) >= n or inst.visib_fract < MIN_VISIB_FRACT:
                continue
            x, y, w, h = inst.bbox_visib
            box = (slice(y, y + h), slice(x, x + w))
            points, has_depth = depth_to_points(scene.depth[box], scene.camera, offset=(y, x))
            valid = inst.mask_visib[box] & has_depth
            normals, ok = organized_normals(points, valid)
            keep = valid & ok
            if keep.sum() >= MIN_CROP_POINTS:
                crops[name].append((inst.T_m2c, points[keep], normals[keep]))
    return crops


def bench_part(part, crops: list, seed: int, model_points: int, progress) -> dict:
    """Recall, mean seconds per crop and training seconds of every method on one part."""
    points, normals = model_cloud(part.mesh, model_points, seed=seed)
    eval_points, _ = model_cloud(part.mesh, N_EVAL_POINTS, seed=seed + 1)
    row = {"part": part.name, "symmetry": part.symmetry_class, "crops": len(crops),
           "points": int(np.mean([len(c[1]) for c in crops])) if crops else 0}
    for name, factory in METHODS:
        start = time.perf_counter()
        estimator = factory(part, points, normals)
        train = time.perf_counter() - start
        correct, seconds = [], []
        for T, scene_points, scene_normals in crops:
            result = estimator.estimate(scene_points, scene_normals)
            error = adi(result.T_m2c, T, eval_points)
            correct.append(result.ok and error < SISO_ADD_THRESHOLD * part.diameter)
            seconds.append(result.seconds)
            progress.update()
        row[name] = {"recall": float(np.mean(correct)) if crops else np.nan,
                     "seconds": float(np.mean(seconds)) if crops else np.nan, "train": train}
    return row


def print_table(rows: list[dict]) -> None:
    names = [name for name, _ in METHODS]
    head = f"{'part':18s} {'symmetry':10s} {'crops':>5s} {'points':>6s}"
    for name in names:
        head += f" | {name + ' ADI':>9s} {'s/crop':>6s} {'train s':>7s}"
    print(head)
    print("-" * len(head))
    for r in rows:
        line = f"{r['part']:18s} {r['symmetry']:10s} {r['crops']:5d} {r['points']:6d}"
        for name in names:
            m = r[name]
            line += f" | {m['recall']:9.2f} {m['seconds']:6.2f} {m['train']:7.2f}"
        print(line)
    print("-" * len(head))
    line = f"{'all (mean of parts)':18s} {'':10s} {sum(r['crops'] for r in rows):5d} {'':6s}"
    for name in names:
        line += (f" | {np.nanmean([r[name]['recall'] for r in rows]):9.2f}"
                 f" {np.nanmean([r[name]['seconds'] for r in rows]):6.2f}"
                 f" {np.nanmean([r[name]['train'] for r in rows]):7.2f}")
    print(line)


SPLIT_METHODS = (("stablepose_icp", "StablePose + ICP"), ("ppf", "PPF + ICP"),
                 ("fpfh", "FPFH + RANSAC + ICP"))


def bench_split(data, checkpoint, n: int, seed: int, progress: bool) -> None:
    """The ``--data`` mode (see the module docstring)."""
    import cv2
    import torch

    from stablepose import experiments
    from stablepose.baselines import EstimatorCache
    from stablepose.data.bop import BopDataset
    from stablepose.data.samples import crop_object
    from stablepose.inference import StablePoseEstimator

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    dataset = BopDataset(data, "test")
    targets = experiments.test_targets(dataset, max_targets=n, seed=seed)
    clouds, eval_points = {}, {}
    for t in targets:
        if t.obj_id not in clouds:
            clouds[t.obj_id] = model_cloud(dataset.model(t.obj_id), experiments.CLASSICAL_POINTS,
                                           seed=seed)
            eval_points[t.obj_id] = dataset.model_points(t.obj_id, experiments.MODEL_POINTS, seed)
    diameter = {obj: float(dataset.models_info[obj]["diameter"]) for obj in clouds}
    peers = {"ppf": EstimatorCache(lambda obj: PPFEstimator(*clouds[obj],
                                                            diameter=diameter[obj])),
             "fpfh": EstimatorCache(lambda obj: FPFHEstimator(*clouds[obj],
                                                              diameter=diameter[obj]))}
    stablepose = StablePoseEstimator(checkpoint)
    correct = {name: [] for name, _ in SPLIT_METHODS}
    seconds = {name: [] for name, _ in SPLIT_METHODS}
    stages: dict[str, list] = {}
    frames: dict[tuple[int, int], list] = {}
    for t in targets:
        frames.setdefault((t.scene_id, t.im_id), []).append(t)
    for (scene_id, im_id), group in tqdm(frames.items(), disable=not progress, unit="frame"):
        frame = dataset.frame(scene_id, im_id)
        masks = [frame.instances[t.gt_index].mask_visib for t in group]

        def score(name, t, ok, T, spent, frame=frame):
            error = adi(T, frame.instances[t.gt_index].T_m2c, eval_points[t.obj_id]) if ok else 0
            correct[name].append(ok and error < SISO_ADD_THRESHOLD * diameter[t.obj_id])
            seconds[name].append(spent)

        requests = [dict(depth=frame.depth, camera=frame.camera, mask=mask,
                         object_info={**dataset.models_info[t.obj_id], "obj_id": t.obj_id},
                         model_points=clouds[t.obj_id][0], model_normals=clouds[t.obj_id][1])
                    for t, mask in zip(group, masks, strict=True)]
        for t, estimate in zip(group, stablepose.estimate_batch(requests, icp=True),
                               strict=True):
            score("stablepose_icp", t, estimate.ok, estimate.T_m2c, estimate.seconds)
            for stage, spent in estimate.timings.items():
                stages.setdefault(stage, []).append(spent)
        for name, cache in peers.items():   # as experiments.evaluate_classical times them
            for t, mask in zip(group, masks, strict=True):
                estimator = cache[t.obj_id]             # trained on first use, not timed
                start = time.perf_counter()
                points, normals, valid, _ = crop_object(frame.depth, frame.camera, mask)
                crop = time.perf_counter() - start
                result = estimator.estimate(points[valid], normals[valid])
                score(name, t, result.ok, result.T_m2c, crop + result.seconds)
    ours = float(np.mean(seconds["stablepose_icp"]))
    print(f"{len(targets)} test targets of {data} (seed {seed}), checkpoint {checkpoint}; "
          f"one thread (torch, OpenCV, Open3D, BLAS); the methods take turns frame by frame")
    print(f"{'method':<22} {'ADI recall':>10} {'s/object':>9} {'time / StablePose+ICP':>22}")
    for name, label in SPLIT_METHODS:
        t = float(np.mean(seconds[name]))
        print(f"{label:<22} {np.mean(correct[name]):10.3f} {t:9.4f} {t / ours:22.2f}")
    print("StablePose + ICP per stage, s/object: " + ", ".join(
        f"{stage} {np.mean(spent):.4f}" for stage, spent in stages.items()))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10,
                    help="crops per part (with --data: test targets)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--parts", default=",".join(PART_NAMES),
                    help="comma-separated part names (default: the whole library)")
    ap.add_argument("--model-points", type=int, default=500,
                    help="model points given to every method (PPF training grows fast)")
    ap.add_argument("--scenes", action="store_true",
                    help="crops from cluttered tabletop scenes instead of isolated parts")
    ap.add_argument("--clean", action="store_true", help="noise-free depth")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--data", help="a data set root: StablePose + ICP and the peers on --n of "
                                   "its test targets")
    ap.add_argument("--checkpoint", help="with --data: the network (default: the shipped one)")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error(f"--n: expected at least 1 crop per part, found {args.n}")
    if args.data:
        from stablepose.demo import DEFAULT_CHECKPOINT

        bench_split(args.data, args.checkpoint or DEFAULT_CHECKPOINT, args.n, args.seed,
                    not args.quiet)
        return
    try:
        parts = [make_part(name) for name in args.parts.split(",")]
    except ValueError as err:
        ap.error(str(err))
    sensor = None if args.clean else SensorModel()
    print(f"{len(parts)} parts x {args.n} crops, {'scenes' if args.scenes else 'isolated'}, "
          f"{'clean' if args.clean else 'Kinect-like'} depth, {args.model_points} model "
          f"points, seed {args.seed}")
    crops = (scene_crops if args.scenes else isolated_crops)(parts, args.n, args.seed, sensor)
    total = sum(len(c) for c in crops.values()) * len(METHODS)
    with tqdm(total=total, disable=args.quiet) as progress:
        rows = [bench_part(part, crops[part.name], args.seed, args.model_points, progress)
                for part in parts]
    print_table(rows)


if __name__ == "__main__":
    main()
