"""``stablepose demo``: the whole method on one synthetic scene, on a laptop CPU, offline.

:func:`run_demo` renders a tabletop scene of 4-6 library parts with the default
Kinect-like sensor noise at the T-LESS camera, takes the ground-truth *visible* masks as the
detections (the kit has no detector; the paper takes a pretrained Pix2Pose detector's),
estimates every object's pose with one batched pass of the small network shipped in
``stablepose/checkpoints/`` (how it was trained: that folder's README), and scores each pose
against the ground truth:

- ADI: mean distance from each ground-truth model point to the nearest estimated one,
  metres; the pose counts as correct below 0.1 x the object's diameter (BOP SiSo).
- Rotation and translation errors against the *closest symmetric equivalent* of the ground
  truth, ``T_gt @ S`` over the object's symmetry set ``S`` (for a continuous symmetry the
  rotation error is then the tilt of the axis, up to the set's 1.1 degree step).

It also reports which route each object took (``stable groups``; ``context fallback`` when
no group is stable; ``object fallback`` below three patches) and writes a figure of the
estimates over the depth image. :func:`evaluate` gives the same errors over a whole BOP
split (the numbers in the checkpoint README); :func:`slim_checkpoint` turns a training
checkpoint into the shipped one (network weights in float16 plus the configuration).
"""

from __future__ import annotations

import io
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stablepose import geometry, metrics
from stablepose.checks import integer
from stablepose.data.bop import (
    SYMMETRY_CLASSES,
    atomic_write_bytes,
    sample_surface,
    symmetry_class,
)
from stablepose.data.symmetry import symmetry_transforms

__all__ = ["DEFAULT_CHECKPOINT", "ObjectResult", "DemoResult", "object_info", "pose_errors",
           "run_demo", "format_table", "draw_figure", "evaluate", "slim_checkpoint"]

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "small_cpu.pt"
"""The network shipped with the kit (see ``stablepose/checkpoints/README.md``)."""

N_MODEL_POINTS = 1000  # model surface points for ADI and ICP
CORRECT_FRACTION = metrics.SISO_ADD_THRESHOLD  # an error below 0.1 x diameter counts as correct


@dataclass
class ObjectResult:
    """One object of the demo scene: what the estimator did and how far off it was.

    Attributes:
        index: position of the object in the scene (its label in the figure).
        name: library part name.
        obj_id: BOP object id.
        symmetry_class: ``"none"``, ``"discrete"`` or ``"continuous"``.
        visib_fract: visible fraction of the object in the frame.
        status: ``"ok"``, or why no pose was estimated.
        route: ``"stable groups"``, ``"context fallback"`` or ``"object fallback"``.
        n_patches: patches extracted from the object's depth.
        n_groups: stable groups whose poses were averaged (0 on a fallback).
        diameter: object diameter, metres.
        adi: ADI error, metres (inf without a pose).
        mssd: MSSD error, metres (inf without a pose): BOP 2019's maximum distance to the
            closest symmetric ground truth, which a wrong turn of a compact part does not
            pass, as it may pass ADI.
        rotation_deg: rotation error to the closest symmetric ground truth, degrees.
        translation: translation error to that same ground truth, metres.
        seconds: time spent on this object (the batched network pass shared evenly).
        free_dofs: rigid motions the observed patches leave free (``PoseEstimate.free_dofs``).
        under_determined: the observed patches do not pin the pose
            (``PoseEstimate.under_determined``): the table marks it with ``*``.
        T_est: (4, 4) estimated ``T_m2c``, or None.
        T_gt: (4, 4) ground-truth ``T_m2c``.
    """

    index: int
    name: str
    obj_id: int
    symmetry_class: str
    visib_fract: float
    status: str
    route: str
    n_patches: int
    n_groups: int
    diameter: float
    adi: float
    mssd: float
    rotation_deg: float
    translation: float
    seconds: float
    T_est: np.ndarray | None
    T_gt: np.ndarray
    free_dofs: int | None = None
    under_determined: bool = False

    @property
    def correct(self) -> bool:
        """MSSD below 0.1 x diameter: the pose is right in place *and* turn (symmetries
        resolved). ADI alone forgives a part in the right place turned the wrong way, whose
        surface still lies near the true one (:attr:`adi_correct`)."""
        return bool(self.mssd < CORRECT_FRACTION * self.diameter)

    @property
    def adi_correct(self) -> bool:
        """ADI below 0.1 x diameter, the paper's criterion (shown beside :attr:`correct`)."""
        return bool(self.adi < CORRECT_FRACTION * self.diameter)


@dataclass
class DemoResult:
    """What :func:`run_demo` did.

    Attributes:
        seed: the scene's seed.
        checkpoint: the network used.
        objects: one :class:`ObjectResult` per object, in scene order.
        figure: path of the written figure, or None.
        seconds: wall time of the whole demo (loading, scene, estimation, figure).
    """

    seed: int
    checkpoint: Path
    objects: list[ObjectResult]
    figure: Path | None
    seconds: float

    def summary(self) -> str:
        """One line: correct poses (MSSD, and ADI), routes, times."""
        n = len(self.objects)
        correct = sum(o.correct for o in self.objects)
        adi_correct = sum(o.adi_correct for o in self.objects)
        routes = {}
        for o in self.objects:
            routes[o.route or o.status] = routes.get(o.route or o.status, 0) + 1
        per_object = np.mean([o.seconds for o in self.objects]) if n else math.nan
        return (f"{correct}/{n} poses correct (MSSD < {CORRECT_FRACTION:g} d; ADI < "
                f"{CORRECT_FRACTION:g} d: {adi_correct}/{n}); routes: "
                + ", ".join(f"{k} {v}" for k, v in routes.items())
                + f"; {per_object:.2f} s per object, {self.seconds:.1f} s in all")

    def report(self) -> str:
        """The table, the summary line and where the figure is."""
        lines = [format_table(self.objects), self.summary()]
        if self.figure is not None:
            lines.append(f"figure written to {self.figure}")
        return "\n".join(lines)


def object_info(part) -> dict:
    """The parsed (metre-valued) ``models_info`` entry of a library part.

    The same fields :func:`stablepose.data.bop.read_models_info` gives for the part's
    ``models_info.json`` entry (``Part.models_info()``, in mm), plus ``obj_id`` and ``name``.
    """
    lo, hi = part.mesh.bounds
    info = {"obj_id": part.obj_id, "name": part.name, "diameter": part.diameter,
            "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
            "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]),
            "size_z": float(hi[2] - lo[2]),
            "symmetries_discrete": [np.array(S) for S in part.symmetries_discrete],
            "symmetries_continuous": [dict(axis=np.array(c["axis"]), offset=np.array(c["offset"]))
                                      for c in part.symmetries_continuous]}
    info["symmetry_class"] = symmetry_class(info)
    return info


def pose_errors(T_est, T_gt, model_points, symmetries) -> tuple[float, float, float, float]:
    """ADI, MSSD, and the rotation/translation errors to the closest symmetric ground truth.

    Args:
        T_est, T_gt: (4, 4) ``T_m2c``, metres.
        model_points: (N, 3) model-frame surface points, metres.
        symmetries: (S, 4, 4) the object's symmetry set (identity included).

    Returns:
        ``(adi metres, mssd metres, rotation degrees, translation metres)``; the last two
        are taken at the ``T_gt @ S`` whose rotation is closest to ``T_est``'s.
    """
    T_est = geometry.check_rigid(T_est, "T_est")
    candidates = geometry.check_rigid(T_gt, "T_gt") @ geometry.check_rigid(symmetries,
                                                                            "symmetries")
    angles = geometry.rotation_angle(T_est[:3, :3], candidates[:, :3, :3])
    best = int(np.argmin(angles))
    return (metrics.adi(T_est, T_gt, model_points),
            metrics.mssd(T_est, T_gt, model_points, symmetries),
            math.degrees(float(angles[best])),
            float(np.linalg.norm(T_est[:3, 3] - candidates[best, :3, 3])))


def _requests(depth, camera, masks, infos, points, with_points: bool) -> list[dict]:
    return [dict(depth=depth, camera=camera, mask=m, object_info=info,
                 model_points=p if with_points else None)
            for m, info, p in zip(masks, infos, points, strict=True)]


def run_demo(seed: int = 0, out="stablepose_demo", checkpoint=None, icp: bool = False,
             n_objects=(4, 6), figure: bool = True) -> DemoResult:
    """Render a scene, estimate every object's pose, score it, draw the figure.

    Args:
        seed: seed of the scene (layout, camera, sensor noise); same seed, same results.
        out: folder for ``demo.png`` (created).
        checkpoint: a run folder or checkpoint of ``stablepose train``; None for the shipped
            :data:`DEFAULT_CHECKPOINT`.
        icp: refine every pose with point-to-plane ICP against the part's model points.
        n_objects: (min, max) parts in the scene.
        figure: write ``out/demo.png``.

    Returns:
        A :class:`DemoResult`; ``print(result.report())`` shows the table.
    """
    from stablepose.camera import Camera
    from stablepose.data.scenes import make_scene
    from stablepose.data.shapes import part_library
    from stablepose.inference import StablePoseEstimator

    integer(seed, "seed")
    start = time.perf_counter()
    checkpoint = Path(DEFAULT_CHECKPOINT if checkpoint is None else checkpoint)
    estimator = StablePoseEstimator(checkpoint, icp=icp)
    parts = part_library()
    scene = make_scene(parts, np.random.default_rng(seed), camera=Camera.tless_primesense(),
                       n_objects=n_objects)
    used = [parts[inst.part_index] for inst in scene.instances]
    infos = [object_info(p) for p in used]
    points = [sample_surface(p.mesh, N_MODEL_POINTS, seed=0) for p in used]
    masks = [inst.mask_visib for inst in scene.instances]  # ground truth as the detector
    estimates = estimator.estimate_batch(_requests(scene.depth, scene.camera, masks, infos,
                                                   points, icp))
    objects = []
    for k, (inst, part, info, pts, est) in enumerate(zip(scene.instances, used, infos, points,
                                                         estimates, strict=True)):
        errors = (pose_errors(est.T_m2c, inst.T_m2c, pts, symmetry_transforms(info))
                  if est.ok else (math.inf, math.inf, math.nan, math.nan))
        objects.append(ObjectResult(
            index=k, name=part.name, obj_id=part.obj_id, symmetry_class=info["symmetry_class"],
            visib_fract=inst.visib_fract, status=est.status, route=est.route,
            n_patches=est.n_patches, n_groups=len(est.group_weights), diameter=part.diameter,
            adi=errors[0], mssd=errors[1], rotation_deg=errors[2], translation=errors[3],
            seconds=est.seconds,
            T_est=est.T_m2c, T_gt=inst.T_m2c, free_dofs=est.free_dofs,
            under_determined=est.under_determined))
    path = None
    if figure:
        path = Path(out) / "demo.png"
        draw_figure(scene, used, objects, path, title=f"stablepose demo, seed {seed}")
    return DemoResult(seed, checkpoint, objects, path, time.perf_counter() - start)


def format_table(objects: list[ObjectResult]) -> str:
    """A fixed-width text table, one row per object; ``ok`` is :attr:`ObjectResult.correct`
    (MSSD below 0.1 x diameter)."""
    header = (f"{'#':>2} {'part':<17}{'symmetry':<11}{'visib':>6}  {'route':<17}{'patches':>7}"
              f"{'groups':>7}{'free':>5}{'ADI mm':>9}{'ADI/d':>7}{'MSSD/d':>7}  {'ok':<3}"
              f"{'rot deg':>8}{'trans mm':>9}{'s':>6}")
    rows = [header, "-" * len(header)]
    for o in objects:
        if o.status != "ok":
            rows.append(f"{o.index:>2} {o.name:<17}{o.symmetry_class:<11}{o.visib_fract:>6.2f}  "
                        f"no pose: {o.status}")
            continue
        free = "-" if o.free_dofs is None else f"{o.free_dofs}{'*' if o.under_determined else ''}"
        rows.append(
            f"{o.index:>2} {o.name:<17}{o.symmetry_class:<11}{o.visib_fract:>6.2f}  "
            f"{o.route:<17}{o.n_patches:>7d}{o.n_groups:>7d}{free:>5}{o.adi * 1e3:>9.1f}"
            f"{o.adi / o.diameter:>7.3f}{o.mssd / o.diameter:>7.3f}  "
            f"{'yes' if o.correct else 'no':<3}"
            f"{o.rotation_deg:>8.1f}{o.translation * 1e3:>9.1f}{o.seconds:>6.2f}")
    if any(o.under_determined for o in objects):
        rows.append("* under-determined: the observed patches leave that many rigid motions "
                    "free, so the pose is a guess in them")
    return "\n".join(rows)


def draw_figure(scene, parts, objects: list[ObjectResult], path, title: str = "") -> Path:
    """Depth with the estimated silhouettes (filled, coloured) over the true ones (dashed).

    Two panels, cropped to the objects: the input (depth and the visible masks used as
    detections) and the result (each estimate's silhouette, rendered from the part's mesh
    at the estimated pose). Each object's number sits at the centre of its true silhouette;
    the legend gives its name, ADI and verdict, and the free DoFs of an under-determined
    pose. Written atomically as PNG.

    Args:
        scene: the :class:`stablepose.data.scenes.Scene`.
        parts: the scene's parts, one per instance.
        objects: the :class:`ObjectResult` of each instance.
        path: output PNG path.
    """
    import matplotlib
    import matplotlib.pyplot as plt  # headless machines fall back to Agg by themselves
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from stablepose.data.render import Renderer
    from stablepose.plots import label_colors

    est = Renderer([p.mesh for p in parts]).render(scene.camera,
                                                   [o.T_est for o in objects]).masks
    gt = np.stack([inst.mask for inst in scene.instances])
    rows, cols = np.nonzero((gt | est).any(axis=0))
    pad = 30
    r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, scene.camera.height)
    c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, scene.camera.width)
    crop = np.s_[r0:r1, c0:c1]
    depth = np.where(scene.depth > 0, scene.depth, np.nan)[crop]
    colours = [matplotlib.colormaps["tab10"](k % 10)[:3] for k in range(len(objects))]

    fig, axes = plt.subplots(1, 2, figsize=(14, 5.2), constrained_layout=True)
    axes[0].imshow(label_colors(scene.instance[crop], depth, alpha=0.55),
                   interpolation="nearest")
    axes[0].set_title("input: depth (grey) + ground-truth visible masks as detections",
                      fontsize=9)
    background = label_colors(np.full(depth.shape, -1), depth)
    overlay = background.copy()
    for k in range(len(objects)):
        m = est[k][crop]
        overlay[m] = 0.5 * overlay[m] + 0.5 * np.array(colours[k])
    axes[1].imshow(overlay, interpolation="nearest")
    for k in range(len(objects)):
        for masks, style in ((gt, "--"), (est, "-")):
            m = masks[k][crop]
            if m.any():
                axes[1].contour(m.astype(float), levels=[0.5], colors=[colours[k]],
                                linestyles=style, linewidths=1.3)
        rr, cc = np.nonzero(gt[k][crop])
        for ax in axes:  # the object's number at the centre of its true silhouette
            ax.text(cc.mean(), rr.mean(), str(k), ha="center", va="center", fontsize=8,
                    fontweight="bold", bbox=dict(boxstyle="round,pad=0.15", fc="white",
                                                 ec=colours[k], alpha=0.8))
    verdicts = [f"{k} {o.name}: " + ("no pose" if o.status != "ok" else
                                    f"ADI {o.adi * 1e3:.1f} mm, MSSD {o.mssd * 1e3:.1f} mm, "
                                    f"{'ok' if o.correct else 'wrong'}"
                                    + (f", {o.free_dofs} DoF free" if o.under_determined else ""))
                for k, o in enumerate(objects)]
    axes[1].legend(handles=[Line2D([], [], color="0.2", ls="--", label="ground truth"),
                            Line2D([], [], color="0.2", ls="-", label="estimate (filled)")]
                   + [Patch(color=colours[k], alpha=0.6, label=v) for k, v in enumerate(verdicts)],
                   loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    axes[1].set_title("estimated poses (filled, solid) vs ground truth (dashed)", fontsize=9)
    for ax in axes:
        ax.set_axis_off()
    if title:
        fig.suptitle(title, fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    return path


def evaluate(checkpoint, data_dir, split: str = "test", icp: bool = False,
             progress: bool = True) -> dict:
    """The demo's errors over every object of a BOP split, ground-truth masks as detections.

    Targets at least 10 % visible count (BOP); a target without a pose counts as wrong.

    Returns:
        dict: ``n_targets``, ``mssd_recall`` (MSSD < 0.1 d, the demo's "correct"),
        ``adi_recall`` (ADI < 0.1 d, the paper's), ``routes`` (targets per route, or per
        status when no pose), ``recall_by_symmetry`` (class -> MSSD recall, targets),
        ``median_rotation_deg`` and ``median_translation_mm`` (of the estimated poses),
        ``seconds_per_object``.
    """
    from tqdm import tqdm

    from stablepose.data.bop import BopDataset
    from stablepose.inference import StablePoseEstimator

    estimator = StablePoseEstimator(checkpoint, icp=icp)
    ds = BopDataset(data_dir, split)
    points = {i: ds.model_points(i, N_MODEL_POINTS, seed=0) for i in ds.obj_ids()}
    symmetries = {i: symmetry_transforms(ds.models_info[i]) for i in ds.obj_ids()}
    frames = [(s, i) for s in ds.scene_ids() for i in ds.image_ids(s)]
    rows, seconds = [], []
    for scene_id, im_id in tqdm(frames, desc=f"evaluate {split}", disable=not progress):
        frame = ds.frame(scene_id, im_id)
        targets = [t for t in frame.instances if t.visib_fract >= metrics.MIN_VISIB_FRACT]
        estimates = estimator.estimate_batch(_requests(
            frame.depth, frame.camera, [t.mask_visib for t in targets],
            [ds.models_info[t.obj_id] for t in targets], [points[t.obj_id] for t in targets],
            icp))
        for t, est in zip(targets, estimates, strict=True):
            info = ds.models_info[t.obj_id]
            errors = (pose_errors(est.T_m2c, t.T_m2c, points[t.obj_id], symmetries[t.obj_id])
                      if est.ok else (math.inf, math.inf, math.nan, math.nan))
            rows.append((info["symmetry_class"], est.route or est.status, info["diameter"],
                         *errors))
            seconds.append(est.seconds)
    if not rows:
        raise ValueError(f"data_dir: no target at least {metrics.MIN_VISIB_FRACT:.0%} visible "
                         f"in {data_dir} split {split!r}")
    sym = np.array([r[0] for r in rows])
    d, adi, mssd, rot, trans = (np.array([r[k] for r in rows]) for k in (2, 3, 4, 5, 6))
    correct = mssd < CORRECT_FRACTION * d
    routes = {}
    for r in rows:
        routes[r[1]] = routes.get(r[1], 0) + 1
    return {"n_targets": len(rows), "mssd_recall": float(correct.mean()),
            "adi_recall": float(np.mean(adi < CORRECT_FRACTION * d)), "routes": routes,
            "recall_by_symmetry": {c: (float(correct[sym == c].mean()), int((sym == c).sum()))
                                   for c in SYMMETRY_CLASSES
                                   if (sym == c).any()},
            "median_rotation_deg": float(np.nanmedian(rot)),
            "median_translation_mm": float(np.nanmedian(trans) * 1e3),
            "seconds_per_object": float(np.mean(seconds))}


def slim_checkpoint(source, target, half: bool = True) -> Path:
    """Keep only what :func:`stablepose.train.load_run` reads: weights and configuration.

    Optimiser state and RNG states go; with ``half`` the floating-point weights are stored
    as float16 (they load back into the float32 network). The epoch, best epoch and metric
    history are kept so the file says how it was made. Written atomically.
    """
    import torch

    from stablepose.train import read_checkpoint

    ckpt = read_checkpoint(source)
    model = {k: v.half() if half and v.is_floating_point() else v
             for k, v in ckpt["model"].items()}
    slim = {"model": model, "config": ckpt["config"],
            **{k: ckpt[k] for k in ("epoch", "best_epoch", "best_val", "history") if k in ckpt}}
    buf = io.BytesIO()
    torch.save(slim, buf)
    atomic_write_bytes(Path(target), buf.getvalue())
    return Path(target)
