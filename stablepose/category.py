"""Category-level pose on unseen instances: the paper's Table 4, on procedural part categories.

The paper (Sec. 5.4) evaluates category-level pose "in which the object instance is unseen
during training" with "$10^{\\circ}10cm$, $IoU25$, $R_{err}$ and $T_{err}$ as in" NOCS, on
ShapeNetPose, which cannot be downloaded here. :func:`run_category` repeats the experiment on
the procedural categories of :mod:`stablepose.data.categories`::

    OUT/data/               the category dataset (stablepose.data.category_data)
    OUT/runs/METHOD/        one training run per method, on the training instances only
    OUT/category.csv        per-target errors of every method on the unseen test instances
    OUT/category_table.csv  the table: per method the four scores with standard errors
    OUT/category_per_category.csv  the same per method and category
    OUT/category.md         the table beside the paper's Table 4

Methods: ``stablepose`` (the instance-level network and losses, trained with the model points
of each training instance) and ``pointnet2`` (the PointNet++ direct-regression baseline),
both with the profile's :func:`stablepose.train.default_config`. At test time the estimator
knows only the target's category (:func:`category_info`): its symmetries, shared by its
instances, and the mean diameter of its training instances; never the test instance's model.
Detections are the ground-truth visible masks, as in :mod:`stablepose.experiments`.

Errors (:func:`category_errors`), symmetry aware as NOCS: the rotation error is minimised over
the category's discrete symmetries and, for a continuous symmetry, is the angle between the
symmetry axis as each pose maps it (:func:`stablepose.metrics.rot_trans_errors`); the
translation error is the distance between the origins (the bounding-box centres). IoU25 takes
the ground-truth box of the instance (its model's extent, posed by the symmetric equivalent of
the ground truth nearest the estimate in rotation) and the predicted box of
:func:`observed_size`, the same for every method: centred at the estimate's origin, axes along
its axes, edges twice the 98th percentile of the observed points' absolute coordinates in the
predicted frame (the visible half mirrored about the centre).

Standard errors: ``sqrt(p (1 - p) / n)`` for the two fractions, ``std / sqrt(n)`` (ddof 1) for
the two mean errors, over the n test targets.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from stablepose.data.bop import BopDataset, atomic_write_bytes
from stablepose.data.categories import CATEGORY_NAMES
from stablepose.data.category_data import generate_categories, read_category_objects
from stablepose.data.samples import crop_object
from stablepose.data.symmetry import symmetry_transforms
from stablepose.experiments import (
    PROFILE_PRESETS,
    by_frame,
    target_instance,
    test_targets,
    train_variant,
)
from stablepose.geometry import check_pose
from stablepose.metrics import box_iou, category_summary, rot_trans_errors

__all__ = ["METHODS", "PAPER_TABLE4", "SIZE_QUANTILE", "category_info", "observed_size",
           "category_errors", "evaluate_category", "category_table", "per_category_table",
           "format_category_table", "category_markdown", "run_category"]

METHODS = {"stablepose": "StablePose", "pointnet2": "PointNet++ (direct regression)"}
"""The trained methods (``TrainConfig.method``) and their table labels."""

PAPER_TABLE4 = {
    "NOCS": (12.8, 61.7, 33.5, 19.3),
    "CASS": (13.9, 67.3, 32.9, 17.6),
    "StablePose": (21.4, 92.1, 20.9, 9.6),
}
"""The paper's Table 4 (ShapeNetPose): 10°10cm, IoU25, R_err, T_err. The paper gives no
units; NOCS's are percent, percent, degrees and centimetres."""

SIZE_QUANTILE = 0.98  # of |observed coordinates| in the predicted frame: robust to edge pixels

CSV_FIELDS = ("method", "scene_id", "im_id", "gt_index", "obj_id", "category", "instance",
              "visib_fract", "status", "r_err_deg", "t_err_cm", "iou", "size_x_mm", "size_y_mm",
              "size_z_mm")
SCORE_FIELDS = ("n", "n_failed", "acc_10deg10cm", "acc_10deg10cm_se", "iou25", "iou25_se",
                "r_err_deg", "r_err_deg_se", "t_err_cm", "t_err_cm_se")
TABLE_FIELDS = ("method", "label", *SCORE_FIELDS)
PER_CATEGORY_FIELDS = ("method", "category", *SCORE_FIELDS)


def category_info(models_info: dict[int, dict], objects: dict[int, dict]) -> dict[str, dict]:
    """What the estimator may know of each category: a ``models_info``-like entry.

    Args:
        models_info: the dataset's parsed models info (metres).
        objects: :func:`stablepose.data.category_data.read_category_objects`.

    Returns:
        category -> ``symmetries_discrete``, ``symmetries_continuous``, ``symmetry_class``
        (those of its first training instance, identical for all its instances) and
        ``diameter`` (metres, mean over its training instances).
    """
    out: dict[str, dict] = {}
    for obj_id, obj in sorted(objects.items()):
        if obj["role"] != "train":
            continue
        info = models_info[obj_id]
        entry = out.setdefault(obj["category"], {
            "symmetries_discrete": info["symmetries_discrete"],
            "symmetries_continuous": info["symmetries_continuous"],
            "symmetry_class": info["symmetry_class"], "diameters": []})
        entry["diameters"].append(float(info["diameter"]))
    return {c: {**{k: v for k, v in e.items() if k != "diameters"},
                "diameter": float(np.mean(e["diameters"]))} for c, e in out.items()}


def observed_size(points, T_est) -> np.ndarray:
    """The predicted box size: the observed points' extent in the predicted frame, mirrored.

    Args:
        points: (N, 3) observed points of the object, camera frame, metres.
        T_est: (4, 4) estimated pose ``T_m2c``.

    Returns:
        (3,) edge lengths, metres: ``2 x quantile(|R^T (p - t)|, SIZE_QUANTILE)`` per axis,
        at least 1 mm.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0 or not np.all(np.isfinite(p)):
        raise ValueError(f"points: expected a non-empty finite (N, 3) array, found {p.shape}")
    T = check_pose(T_est, "T_est")
    local = (p - T[:3, 3]) @ T[:3, :3]  # x_m = R^T (x_c - t), rows
    return np.maximum(2.0 * np.quantile(np.abs(local), SIZE_QUANTILE, axis=0), 1e-3)


def category_errors(T_est, T_gt, info: dict, size_gt, size_est) -> tuple[float, float, float]:
    """Symmetry-aware rotation error, translation error and 3D box IoU of one estimate.

    Args:
        T_est, T_gt: (4, 4) poses ``T_m2c``, metres.
        info: the category's entry of :func:`category_info` (metres).
        size_gt: (3,) the instance's box edges, metres (its model's extent).
        size_est: (3,) the predicted box edges, metres (:func:`observed_size`).

    Returns:
        (rotation error, degrees; translation error, metres; IoU in [0, 1]). Rotation: the
        minimum over the discrete symmetries ``D`` (identity included) of
        ``rot_trans_errors(T_est, T_gt D, axis)``, ``axis`` the continuous symmetry's axis or
        None. IoU: the ground-truth box at ``T_gt S``, ``S`` the symmetry (continuous ones
        discretised as BOP does) whose rotation is nearest the estimate's.
    """
    T_est, T_gt = check_pose(T_est, "T_est"), check_pose(T_gt, "T_gt")
    continuous = info.get("symmetries_continuous") or []
    axis = np.asarray(continuous[0]["axis"], dtype=np.float64) if continuous else None
    discrete = [np.eye(4)] + [np.asarray(S, dtype=np.float64).reshape(4, 4)
                              for S in info.get("symmetries_discrete") or []]
    errors = [rot_trans_errors(T_est, T_gt @ D, axis) for D in discrete]
    r_err = min(r for r, _ in errors)
    t_err = errors[0][1]
    S = symmetry_transforms(info)
    # cos(angle(R_est, R_gt S)) = (trace(R_est^T R_gt R_S) - 1) / 2: the largest is nearest
    R_gt_s = np.einsum("ij,sjk->sik", T_gt[:3, :3], S[:, :3, :3])
    best = int(np.argmax(np.einsum("ij,sij->s", T_est[:3, :3], R_gt_s)))
    iou = box_iou(size_est, T_est, size_gt, T_gt @ S[best])
    return float(r_err), float(t_err), float(iou)


def evaluate_category(run_dir, dataset: BopDataset, objects: dict[int, dict], method: str,
                      progress: bool = True) -> list[dict]:
    """Per-target rows (:data:`CSV_FIELDS`) of one trained run on the test split's targets.

    Every target at least 10 % visible (:func:`stablepose.experiments.test_targets`) is
    estimated from the depth, the camera, its ground-truth visible mask and its category's
    :func:`category_info`. A target without an estimate gets errors ``inf`` and IoU 0.
    """
    from tqdm import tqdm

    from stablepose.inference import StablePoseEstimator

    estimator = StablePoseEstimator(run_dir)
    infos = category_info(dataset.models_info, objects)
    rows = []
    for (scene_id, im_id), group in tqdm(by_frame(test_targets(dataset)).items(),
                                         desc=f"evaluate {method}", unit="frame",
                                         disable=not progress, leave=False):
        frame = dataset.frame(scene_id, im_id)
        instances = [target_instance(frame, t) for t in group]
        requests = [dict(depth=frame.depth, camera=frame.camera, mask=inst.mask_visib,
                         object_info=infos[objects[t.obj_id]["category"]])
                    for t, inst in zip(group, instances, strict=True)]
        for t, inst, req, est in zip(group, instances, requests,
                                     estimator.estimate_batch(requests), strict=True):
            obj, info = objects[t.obj_id], dataset.models_info[t.obj_id]
            size_gt = np.array([info["size_x"], info["size_y"], info["size_z"]])
            r_err = t_err = math.inf
            iou, size = 0.0, np.full(3, np.nan)
            if est.ok:
                points, _, valid, _ = crop_object(frame.depth, frame.camera, inst.mask_visib)
                size = observed_size(points[valid], est.T_m2c)
                r_err, t_err, iou = category_errors(est.T_m2c, inst.T_m2c, req["object_info"],
                                                    size_gt, size)
            rows.append(dict(method=method, scene_id=t.scene_id, im_id=t.im_id,
                             gt_index=t.gt_index, obj_id=t.obj_id, category=obj["category"],
                             instance=obj["instance"], visib_fract=t.visib_fract,
                             status=est.status, r_err_deg=r_err, t_err_cm=100.0 * t_err,
                             iou=iou, size_x_mm=1000.0 * size[0], size_y_mm=1000.0 * size[1],
                             size_z_mm=1000.0 * size[2]))
    return rows


def category_table(rows: Sequence[dict]) -> list[dict]:
    """:data:`TABLE_FIELDS` rows, one per method in :data:`METHODS` order that has rows, in
    percent, degrees and centimetres, with standard errors (module docstring).

    ``category_summary`` of the targets with an estimate; a target without one (errors
    ``inf``) counts as a miss in 10°10cm and IoU25 (their fractions are over all ``n``
    targets) and is left out of the mean errors (``n_failed`` says how many).
    """
    return [dict(method=method, label=label, **_scores(mine))
            for method, label in METHODS.items()
            if (mine := [r for r in rows if r["method"] == method])]


def per_category_table(rows: Sequence[dict]) -> list[dict]:
    """:func:`category_table`'s scores per method and category (:data:`PER_CATEGORY_FIELDS`),
    methods in :data:`METHODS` order, categories in :data:`CATEGORY_NAMES` order."""
    return [dict(method=method, category=name, **_scores(mine))
            for method in METHODS for name in CATEGORY_NAMES
            if (mine := [r for r in rows if r["method"] == method and r["category"] == name])]


def _scores(rows: Sequence[dict]) -> dict:
    """The four scores of some rows with their standard errors (:func:`category_table`)."""
    r = np.array([float(x["r_err_deg"]) for x in rows])
    t = np.array([float(x["t_err_cm"]) for x in rows])
    iou = np.array([float(x["iou"]) for x in rows])
    ok = np.isfinite(r) & np.isfinite(t)
    n, n_ok = len(rows), int(ok.sum())
    s = (category_summary(r[ok], t[ok] / 100.0, iou[ok]) if n_ok else
         dict(acc_10deg10cm=0.0, iou25=0.0, r_err_deg=math.nan, t_err_m=math.nan))
    acc, iou25 = s["acc_10deg10cm"] * n_ok / n, s["iou25"] * n_ok / n
    return dict(n=n, n_failed=n - n_ok, acc_10deg10cm=100.0 * acc,
                acc_10deg10cm_se=100.0 * _se_fraction(acc, n), iou25=100.0 * iou25,
                iou25_se=100.0 * _se_fraction(iou25, n), r_err_deg=s["r_err_deg"],
                r_err_deg_se=_se_mean(r[ok]), t_err_cm=100.0 * s["t_err_m"],
                t_err_cm_se=_se_mean(t[ok]))


def _se_fraction(p: float, n: int) -> float:
    """Standard error of a fraction ``p`` of ``n`` targets: ``sqrt(p (1 - p) / n)``."""
    return math.sqrt(p * (1.0 - p) / n)


def _se_mean(x: np.ndarray) -> float:
    """Standard error of the mean of ``x``: ``std / sqrt(n)``, ddof 1 (NaN for one value)."""
    return float(np.std(x, ddof=1) / math.sqrt(len(x))) if len(x) > 1 else math.nan


def format_category_table(table: Sequence[dict]) -> str:
    """The measured rows beside the paper's Table 4, as a markdown table."""
    lines = ["| method | data | n (no estimate) | 10°10cm (%) | IoU25 (%) | R_err (°) | "
             "T_err (cm) |", "|---|---|---|---|---|---|---|"]
    for row in table:
        cells = [f"{row[k]:.1f} ± {row[k + '_se']:.1f}"
                 for k in ("acc_10deg10cm", "iou25", "r_err_deg", "t_err_cm")]
        lines.append(f"| {row['label']} (measured) | procedural categories, unseen instances | "
                     f"{row['n']} ({row['n_failed']}) | " + " | ".join(cells) + " |")
    for name, scores in PAPER_TABLE4.items():
        lines.append(f"| {name} (paper, Table 4) | ShapeNetPose | — | "
                     + " | ".join(f"{x:.1f}" for x in scores) + " |")
    return "\n".join(lines) + "\n"


def _csv_bytes(rows: Sequence[dict], fields: Sequence[str]) -> bytes:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(fields), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue().encode()


def run_category(profile: str = "tiny", out_dir="category", seed: int = 0,
                 epochs: int | None = None, progress: bool = True) -> list[dict]:
    """Generate, train, evaluate and report the category-level experiment (module docstring).

    Args:
        profile: ``"tiny"``, ``"cpu"`` or ``"paper"``: the dataset preset
            (:data:`stablepose.experiments.PROFILE_PRESETS`) and training profile.
        out_dir: output folder; a rerun finishes unfinished runs and re-evaluates.
        seed: master seed (instances, scenes, training).
        epochs: training epochs (default: the profile's).
        progress: tqdm bars.

    Returns:
        The table rows (:func:`category_table`), also in ``category_table.csv``.
    """
    from stablepose.train import default_config

    if profile not in PROFILE_PRESETS:
        raise ValueError(f"profile: expected one of {sorted(PROFILE_PRESETS)}, found "
                         f"{profile!r}")
    out = Path(out_dir)
    data = out / "data"
    generate_categories(data, PROFILE_PRESETS[profile], seed=seed, progress=progress)
    objects = read_category_objects(data)
    dataset = BopDataset(data, "test")
    rows = []
    for method in METHODS:
        config = default_config(profile, seed=seed, epochs=epochs, method=method)
        run = out / "runs" / method
        train_variant(run, data, config, progress)
        rows += evaluate_category(run, dataset, objects, method, progress=progress)
    table = category_table(rows)
    atomic_write_bytes(out / "category.csv", _csv_bytes(rows, CSV_FIELDS))
    atomic_write_bytes(out / "category_table.csv", _csv_bytes(table, TABLE_FIELDS))
    atomic_write_bytes(out / "category_per_category.csv",
                       _csv_bytes(per_category_table(rows), PER_CATEGORY_FIELDS))
    atomic_write_bytes(out / "category.md", category_markdown(table, profile, seed).encode())
    return table


def category_markdown(table: Sequence[dict], profile: str, seed: int, level: int = 1,
                      folder: str = "") -> str:
    """``category.md``, and the section of ``stablepose reproduce --category``'s report: a
    heading of ``level`` (1: ``#``), what was measured, then :func:`format_category_table`;
    ``folder`` prefixes the CSV names it points to (e.g. ``"category/"``)."""
    heading = "#" * level
    return (f"{heading} Category-level pose on unseen instances (profile {profile}, seed "
            f"{seed})\n\n"
            "The paper's Table 4 experiment on the kit's procedural part categories: both "
            "methods trained on the training instances of each category, evaluated on "
            "instances never seen in training, with the ground-truth visible masks and no "
            "ICP. Symmetry aware as NOCS: rotation about a continuous axis is ignored and "
            "discrete symmetries are minimised over; the box size of IoU25 is the observed "
            f"points' extent in the predicted frame (2 x their {SIZE_QUANTILE:.0%} quantile "
            f"per axis) for both methods. ± one standard error. Per category: "
            f"`{folder}category_per_category.csv`; per target: `{folder}category.csv`.\n\n"
            + format_category_table(table))
