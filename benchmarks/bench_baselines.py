"""Classical depth-only baselines on synthetic crops of the part library: time and ADI recall;
with ``--data``, StablePose + ICP beside them on a data set's test targets.

Run: ``python benchmarks/bench_baselines.py [--n 10] [--parts l_bracket,d_shaft] [--scenes]``,
or ``python benchmarks/bench_baselines.py --data data/small [--checkpoint CKPT] [--n 300]``.

``--data``: a seeded ``--n`` of the test split's targets (``experiments.test_targets``), each
estimated by StablePose + ICP (the checkpoint, default the shipped one, with the kit's ICP
from its route's and heads' poses: ``experiments.evaluate_run(..., icp=True)``), PPF + ICP and
FPFH + RANSAC + ICP (``experiments.evaluate_classical``), in this process, one after the
other on the same targets and detections (ground-truth visible masks), one thread. Times
include the crop and exclude the peers' per-object training and the first call's loading of
the compiled patch kernels (done before any timing). The script prints each method's ADI
recall and time per object, the time as a multiple of StablePose + ICP's, and StablePose +
ICP's time per stage (crop, patches, groups, network, averaging, ICP; the estimator's own
timings, from a second pass over the same targets).

Every method runs in this process on the same crops, back-projected from depth with normals
from the organized cloud, exactly what a depth camera and an instance mask would give:

- default: each part alone at a random orientation 0.5-0.9 m in front of the T-LESS camera,
  fully visible (the easy case);
- ``--scenes``: the visible pixels of the parts in tabletop scenes (``data.scenes``:
  resting poses, other parts, distractors, occluders), instances at least 10 % visible.

Depth is corrupted by the Kinect-like ``SensorModel`` (``--clean`` skips that). Per part and
method the
script prints the ADI recall (ADI < 0.1 x diameter, which handles symmetries: an estimate one
symmetry away scores ~0; a failed estimate counts as wrong), the mean time per crop, and the
training time. Times are wall clock on this machine, so compare methods within one run.

Methods are a list of ``(name, factory)``: ``factory(part, model_points, model_normals)``
returns an object with ``.estimate(scene_points, scene_normals) -> BaselineResult``. Adding
StablePose needs a trained network and organized depth, so it runs in the ``--data`` mode.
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


def stage_times(checkpoint, dataset, targets, seed: int) -> dict:
    """StablePose + ICP's mean seconds per object and stage, from ``PoseEstimate.timings``,
    on the targets (a frame's targets in one batch, as ``evaluate_run`` runs them)."""
    from stablepose.experiments import CLASSICAL_POINTS
    from stablepose.inference import StablePoseEstimator

    estimator = StablePoseEstimator(checkpoint)
    clouds, stages = {}, {}
    frames = {}
    for t in targets:
        frames.setdefault((t.scene_id, t.im_id), []).append(t)
    for (scene_id, im_id), group in frames.items():
        frame = dataset.frame(scene_id, im_id)
        requests = []
        for t in group:
            if t.obj_id not in clouds:
                clouds[t.obj_id] = model_cloud(dataset.model(t.obj_id), CLASSICAL_POINTS, seed)
            info = {**dataset.models_info[t.obj_id], "obj_id": t.obj_id}
            requests.append(dict(depth=frame.depth, camera=frame.camera,
                                 mask=frame.instances[t.gt_index].mask_visib, object_info=info,
                                 model_points=clouds[t.obj_id][0],
                                 model_normals=clouds[t.obj_id][1]))
        for estimate in estimator.estimate_batch(requests, icp=True):
            for stage, seconds in estimate.timings.items():
                stages.setdefault(stage, []).append(seconds)
    return {stage: float(np.mean(v)) for stage, v in stages.items()}


def bench_split(data, checkpoint, n: int, seed: int, progress: bool) -> None:
    """The ``--data`` mode (see the module docstring)."""
    import torch

    from stablepose import experiments
    from stablepose.data.bop import BopDataset
    from stablepose.patches import extract_patches

    torch.set_num_threads(1)
    dataset = BopDataset(data, "test")
    targets = experiments.test_targets(dataset, max_targets=n, seed=seed)
    extract_patches(np.ones((40, 40, 3)))          # loads (or compiles) the patch kernels
    rows = {"stablepose_icp": experiments.evaluate_run(
        checkpoint, dataset, targets, "stablepose_icp", seed, progress, icp=True)}
    for method in ("ppf", "fpfh"):
        rows[method] = experiments.evaluate_classical(dataset, method, targets, seed, progress)
    summary = {name: experiments.summarize(r) for name, r in rows.items()}
    stages = stage_times(checkpoint, dataset, targets, seed)
    ours = summary["stablepose_icp"]["seconds"]
    print(f"{len(targets)} test targets of {data} (seed {seed}), checkpoint {checkpoint}, "
          f"one thread")
    print(f"{'method':<22} {'ADI recall':>10} {'s/object':>9} {'time / StablePose+ICP':>22}")
    for name, label in SPLIT_METHODS:
        m = summary[name]
        print(f"{label:<22} {m['adi']:10.3f} {m['seconds']:9.4f} {m['seconds'] / ours:22.2f}")
    print("StablePose + ICP per stage (s/object, second pass): " + ", ".join(
        f"{stage} {seconds:.4f}" for stage, seconds in stages.items())
          + f"; total {sum(stages.values()):.4f}")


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
