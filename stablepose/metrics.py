"""Pose errors and recalls, following the BOP conventions (bop_toolkit, Hodan et al. 2018/2020).

Instance level (a model with known points/mesh and a ground-truth pose):

- ``add``: mean distance between the model points under the two poses (Hinterstoisser 2012).
- ``adi`` (ADD-S): mean distance from each ground-truth-posed point to the *nearest*
  estimate-posed point, so an estimate that differs by a symmetry scores ~0.
- ``mssd`` / ``mspd``: maximum 3D / projected (pixel) distance, minimised over the object's
  symmetry transforms (BOP 2019).
- ``vsd``: Visible Surface Discrepancy, computed from depth renderings at both poses and the
  test depth image (BOP 2018 definition, step cost). ``visib_mode`` chooses bop_toolkit's
  visibility rule: ``"bop18"`` counts pixels without test depth as *not* visible (the BOP 2018
  evaluation, which the paper cites), ``"bop19"`` as visible. ``pose_errors`` uses bop18 for
  the SiSo error and bop19 for the BOP 2019 errors.
- ``re`` / ``te``: rotation angle (degrees) and translation distance (metres).

Recalls: ``recall`` is the fraction of errors strictly below a threshold (BOP uses ``<``).
``compute_recalls`` turns a list of per-target ``ErrorRecord`` into the SiSo recalls of
BOP 2018 (ADD/ADI < 0.1 d, e_VSD < 0.3 with delta 15 mm, tau 20 mm) and the BOP 2019 average
recalls AR_VSD, AR_MSSD, AR_MSPD and AR.

Category level (NOCS-style, used for ShapeNetPose in the paper): ``rot_trans_errors``,
``box_iou`` (exact IoU of two oriented 3D boxes) and ``category_summary`` (10deg10cm, IoU25,
mean rotation and translation errors).

Units: metres and ``T_m2c`` 4x4 poses everywhere (see DESIGN.md); pixels for MSPD; degrees for
rotation errors. Results CSV reading/writing belongs to ``stablepose.data.bop``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError, cKDTree

from stablepose.camera import Camera, check_metres, depth_to_points, project
from stablepose.checks import integer, positive
from stablepose.data.symmetry import symmetry_transforms
from stablepose.geometry import (
    apply,
    check_pose,
    check_symmetries,
    compose,
    rotate,
    rotation_angle,
)

__all__ = [
    "VSD_DELTA",
    "SISO_VSD_TAU",
    "SISO_VSD_THRESHOLD",
    "SISO_ADD_THRESHOLD",
    "BOP19_FRACTIONS",
    "BOP19_MSPD_PIXELS",
    "add",
    "adi",
    "mssd",
    "mspd",
    "re",
    "te",
    "vsd",
    "vsd_multi",
    "VISIB_MODES",
    "bop19_vsd_taus",
    "symmetry_transforms",
    "ErrorRecord",
    "pose_errors",
    "recall",
    "paired_recall_gain",
    "compute_recalls",
    "rot_trans_errors",
    "box_iou",
    "category_summary",
]

VSD_DELTA = 0.015  # metres, VSD visibility tolerance in both protocols below

# BOP 2018 "SiSo" protocol (single instance, single object): the StablePose paper's recalls.
SISO_VSD_TAU = 0.020        # metres, misalignment tolerance
SISO_VSD_THRESHOLD = 0.3    # correct if e_VSD < 0.3
SISO_ADD_THRESHOLD = 0.1    # correct if ADD / ADI < 0.1 x diameter

# BOP 2019 average recalls.
BOP19_FRACTIONS = np.linspace(0.05, 0.5, 10)  # VSD tau (x d), VSD thresholds, MSSD (x d)
BOP19_MSPD_PIXELS = np.linspace(5.0, 50.0, 10)  # pixels at 640 px image width

MIN_VISIB_FRACT = 0.1  # targets at least 10 % visible count (both protocols)


# ----------------------------------------------------------------------------- input checks

def _check_points(points, name: str = "model_points") -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"{name}: expected shape (N, 3) with N >= 1, found {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: contains NaN or infinite values")
    return p


# ----------------------------------------------------------------------------- point errors

def add(T_est, T_gt, model_points) -> float:
    """ADD: mean distance between corresponding model points under the two poses.

    Args:
        T_est: (4, 4) estimated pose ``T_m2c``.
        T_gt: (4, 4) ground-truth pose ``T_m2c``.
        model_points: (N, 3) float, metres, model frame.

    Returns:
        The error in metres.
    """
    pts = _check_points(model_points)
    diff = apply(check_pose(T_est, "T_est"), pts) - apply(check_pose(T_gt, "T_gt"), pts)
    return float(np.linalg.norm(diff, axis=1).mean())


def adi(T_est, T_gt, model_points) -> float:
    """ADI (ADD-S): mean distance from each ground-truth-posed point to its nearest neighbour
    among the estimate-posed points (a k-d tree query, as in bop_toolkit).

    Never larger than ``add`` for the same inputs. Arguments as for ``add``; metres.
    """
    pts = _check_points(model_points)
    pts_est = apply(check_pose(T_est, "T_est"), pts)
    pts_gt = apply(check_pose(T_gt, "T_gt"), pts)
    dists, _ = cKDTree(pts_est).query(pts_gt, k=1)
    return float(dists.mean())


def _symmetric_gt_points(T_gt, symmetries, points: np.ndarray, chunk: int):
    """Yield ``(k, N, 3)`` batches of the points under ``T_gt @ S_k``, k over the symmetries."""
    poses = compose(check_pose(T_gt, "T_gt"), check_symmetries(symmetries))
    for start in range(0, len(poses), integer(chunk, "chunk", 1)):
        P = poses[start:start + chunk]
        yield np.einsum("kij,nj->kni", P[:, :3, :3], points) + P[:, None, :3, 3]


def mssd(T_est, T_gt, model_points, symmetries=None, chunk: int = 64) -> float:
    """MSSD: ``min_k max_i |T_est x_i - T_gt S_k x_i|`` over the symmetry set (BOP 2019).

    Args:
        T_est, T_gt: (4, 4) poses ``T_m2c``.
        model_points: (N, 3) float, metres, model frame.
        symmetries: (S, 4, 4) model-frame transforms (metres) including the identity, e.g.
            from ``symmetry_transforms``; ``None`` means no symmetry (identity only).
        chunk: symmetries handled per vectorised batch (bounds memory to chunk x N x 3).

    Returns:
        The error in metres.
    """
    pts = _check_points(model_points)
    pts_est = apply(check_pose(T_est, "T_est"), pts)
    best = np.inf
    for pts_gt in _symmetric_gt_points(T_gt, symmetries, pts, chunk):
        best = min(best, float(np.linalg.norm(pts_gt - pts_est, axis=2).max(axis=1).min()))
    return best


def mspd(T_est, T_gt, model_points, camera: Camera, symmetries=None, chunk: int = 64) -> float:
    """MSPD: ``min_k max_i |proj(T_est x_i) - proj(T_gt S_k x_i)|`` in pixels (BOP 2019).

    An estimate that puts any model point at or behind the camera plane (z <= 0) cannot be
    projected; its error is ``inf``. Arguments as for ``mssd`` plus the camera intrinsics.

    Returns:
        The error in pixels.
    """
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected a Camera, found {type(camera).__name__}")
    pts = _check_points(model_points)
    T_gt = check_pose(T_gt, "T_gt")
    pts_est = apply(check_pose(T_est, "T_est"), pts)
    if np.any(pts_est[:, 2] <= 0):
        return math.inf
    uv_est = project(pts_est, camera)
    best = np.inf
    for pts_gt in _symmetric_gt_points(T_gt, symmetries, pts, chunk):
        if np.any(pts_gt[..., 2] <= 0):
            raise ValueError("T_gt: the ground-truth pose (or a symmetric equivalent) puts "
                             "model points at or behind the camera plane")
        uv_gt = project(pts_gt.reshape(-1, 3), camera).reshape(pts_gt.shape[:2] + (2,))
        best = min(best, float(np.linalg.norm(uv_gt - uv_est, axis=2).max(axis=1).min()))
    return best


def re(T_est, T_gt) -> float:
    """Rotation error: angle of ``R_est^T R_gt`` in degrees, in [0, 180] (accurate near 180)."""
    R_est = check_pose(T_est, "T_est")[:3, :3]
    R_gt = check_pose(T_gt, "T_gt")[:3, :3]
    return float(np.degrees(rotation_angle(R_est, R_gt)))


def te(T_est, T_gt) -> float:
    """Translation error: ``|t_est - t_gt|`` in metres."""
    t_est = check_pose(T_est, "T_est")[:3, 3]
    t_gt = check_pose(T_gt, "T_gt")[:3, 3]
    return float(np.linalg.norm(t_est - t_gt))


# ----------------------------------------------------------------------------- symmetries

# ----------------------------------------------------------------------------- VSD

def _distance_image(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """Distance from the camera centre per pixel (metres), 0 where depth is missing."""
    points, valid = depth_to_points(depth, camera)
    return np.where(valid, np.linalg.norm(np.where(valid[..., None], points, 0.0), axis=-1), 0.0)


def _render_depth(camera: Camera, T: np.ndarray, renderer) -> np.ndarray:
    """Depth (H, W) in metres of the renderer's one model at ``T``, 0 where it is not seen."""
    depth = np.asarray(renderer.render(camera, T[None]).depth, dtype=np.float64)
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"renderer: returned depth of shape {depth.shape}, expected "
                         f"({camera.height}, {camera.width})")
    return depth


VISIB_MODES = ("bop18", "bop19")
"""VSD visibility rules of bop_toolkit: pixels without test depth not visible / visible."""


def vsd_multi(T_est, T_gt, depth_test, camera: Camera, model=None, taus=(SISO_VSD_TAU,),
              delta: float = VSD_DELTA, renderer=None, visib_mode: str = "bop19"
              ) -> np.ndarray:
    """VSD errors for several misalignment tolerances from one pair of renderings.

    Steps (bop_toolkit ``pose_error.vsd``, step cost): render the model at both poses; turn
    the rendered and test depth into distance images (distance from the camera centre); the
    ground-truth visibility mask is where the model is rendered and is not behind the test
    surface by more than ``delta``; where the test depth is missing the pixel is visible in
    ``visib_mode="bop19"`` and not visible in ``"bop18"``; the estimate's mask is the same
    test plus the ground-truth-visible pixels the estimate covers. The error for one ``tau`` is
    ``(#{intersection: |d_gt - d_est| >= tau} + #(union minus intersection)) / #union``,
    or 1 where the union is empty.

    Args:
        T_est, T_gt: (4, 4) poses ``T_m2c``.
        depth_test: (H, W) float, metres, the test depth image; 0 or NaN where missing.
        camera: intrinsics of ``depth_test``.
        model: the model mesh (``trimesh.Trimesh``, metres, model frame), rendered with
            ``stablepose.data.render.Renderer``; not needed when ``renderer`` is given.
        taus: misalignment tolerances, metres (e.g. ``bop19_vsd_taus(diameter)``).
        delta: visibility tolerance, metres.
        renderer: optional object with ``render(camera, poses (1, 4, 4))`` returning a result
            with ``.depth`` (H, W) metres, 0 where empty: e.g. ``Renderer([model])`` built once
            and reused over many estimates of the same object.
        visib_mode: ``"bop19"`` or ``"bop18"`` (see above).

    Returns:
        (len(taus),) float64 errors in [0, 1].
    """
    taus = np.asarray(taus, dtype=np.float64)
    if taus.ndim != 1 or len(taus) == 0 or not np.all(np.isfinite(taus) & (taus > 0)):
        raise ValueError(f"taus: expected a non-empty 1-D list of positive numbers, found {taus}")
    delta = positive(delta, "delta")
    if visib_mode not in VISIB_MODES:
        raise ValueError(f"visib_mode: expected one of {VISIB_MODES}, found {visib_mode!r}")
    distances = _vsd_distances(T_est, T_gt, depth_test, camera, model, renderer)
    return _vsd_errors(*distances, taus, delta, visib_mode)


def _vsd_distances(T_est, T_gt, depth_test, camera, model, renderer):
    """The test, estimate and ground-truth distance images (H, W) of :func:`vsd_multi`."""
    T_est = check_pose(T_est, "T_est")
    T_gt = check_pose(T_gt, "T_gt")
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected a Camera, found {type(camera).__name__}")
    d = np.asarray(depth_test, dtype=np.float64)
    if d.shape != (camera.height, camera.width):
        raise ValueError(f"depth_test: expected shape ({camera.height}, {camera.width}) to "
                         f"match the camera, found {d.shape}")
    check_metres(d, "depth_test")
    if renderer is None:
        if model is None:
            raise ValueError("vsd: give the model mesh or a renderer built for it")
        from stablepose.data.render import Renderer  # lazy: Open3D is slow to import

        renderer = Renderer([model])

    return (_distance_image(d, camera),
            _distance_image(_render_depth(camera, T_est, renderer), camera),
            _distance_image(_render_depth(camera, T_gt, renderer), camera))


def _vsd_errors(dist_test, dist_est, dist_gt, taus, delta, visib_mode) -> np.ndarray:
    """(len(taus),) VSD errors from the distance images of :func:`_vsd_distances`; ``taus``
    (metres, (T,) array), ``delta`` and ``visib_mode`` already checked."""
    # bop18: a pixel without test depth is never visible (dist - 0 > delta for any model).
    test_missing = (dist_test == 0) if visib_mode == "bop19" else np.zeros(dist_test.shape, bool)
    visib_gt = (dist_gt > 0) & ((dist_gt - dist_test <= delta) | test_missing)
    visib_est = (dist_est > 0) & ((dist_est - dist_test <= delta) | test_missing)
    visib_est |= visib_gt & (dist_est > 0)

    inter = visib_gt & visib_est
    n_union = int(np.count_nonzero(visib_gt | visib_est))
    if n_union == 0:
        return np.ones(len(taus))
    n_outside = n_union - int(np.count_nonzero(inter))
    dists = np.abs(dist_gt[inter] - dist_est[inter])
    n_misaligned = np.count_nonzero(dists[None, :] >= np.asarray(taus)[:, None], axis=1)
    return (n_misaligned + n_outside) / n_union


def vsd(T_est, T_gt, depth_test, camera: Camera, model=None, delta: float = VSD_DELTA,
        tau: float = SISO_VSD_TAU, renderer=None, visib_mode: str = "bop19") -> float:
    """VSD error in [0, 1] for one tolerance ``tau`` (metres); see ``vsd_multi``.

    ``delta`` and ``tau`` default to the BOP 2018 SiSo settings, 15 mm and 20 mm; the BOP 2018
    evaluation also used ``visib_mode="bop18"``.
    """
    return float(vsd_multi(T_est, T_gt, depth_test, camera, model, [tau], delta, renderer,
                           visib_mode)[0])


def bop19_vsd_taus(diameter: float) -> np.ndarray:
    """BOP 2019 VSD tolerances: 0.05, 0.10, ..., 0.50 x the object diameter (metres)."""
    return BOP19_FRACTIONS * positive(diameter, "diameter")


# ----------------------------------------------------------------------------- records, recalls

@dataclass(frozen=True)
class ErrorRecord:
    """All errors of one evaluation target (a ground-truth instance) and its top estimate.

    An error left ``None`` was not computed; ``inf`` means there was no estimate.

    Attributes:
        diameter: object diameter, metres.
        visib_fract: visible fraction of the ground-truth instance in [0, 1].
        image_width: test image width in pixels (MSPD thresholds scale by width / 640).
        add, adi, mssd: metres.
        mspd: pixels.
        vsd: e_VSD with delta 15 mm, tau 20 mm, bop18 visibility (SiSo, BOP 2018).
        vsd_bop19: (10,) e_VSD with delta 15 mm, tau = ``bop19_vsd_taus(diameter)``, bop19
            visibility.
    """

    diameter: float
    visib_fract: float = 1.0
    image_width: int = 640
    add: float | None = None
    adi: float | None = None
    mssd: float | None = None
    mspd: float | None = None
    vsd: float | None = None
    vsd_bop19: tuple[float, ...] | None = None

    def __post_init__(self):
        positive(self.diameter, "ErrorRecord.diameter")
        integer(self.image_width, "ErrorRecord.image_width", 1)
        if not 0.0 <= float(self.visib_fract) <= 1.0:
            raise ValueError(f"ErrorRecord.visib_fract: expected a value in [0, 1], found "
                             f"{self.visib_fract}")
        if self.vsd_bop19 is not None and len(self.vsd_bop19) != len(BOP19_FRACTIONS):
            raise ValueError(f"ErrorRecord.vsd_bop19: expected {len(BOP19_FRACTIONS)} values, "
                             f"found {len(self.vsd_bop19)}")

    @classmethod
    def missed(cls, diameter: float, visib_fract: float = 1.0, image_width: int = 640,
               metrics: Sequence[str] = ("add", "adi", "mssd", "mspd", "vsd", "vsd_bop19"),
               ) -> ErrorRecord:
        """The record of a target without any estimate: every listed error is ``inf``."""
        errors = {m: (math.inf,) * len(BOP19_FRACTIONS) if m == "vsd_bop19" else math.inf
                  for m in metrics}
        return cls(diameter, visib_fract, image_width, **errors)


def pose_errors(T_est, T_gt, model_points, diameter: float, *, camera: Camera | None = None,
                symmetries=None, depth_test=None, model=None, renderer=None,
                visib_fract: float = 1.0) -> ErrorRecord:
    """Every error of one estimate against its ground truth, as an ``ErrorRecord``.

    ADD, ADI and MSSD are always computed; MSPD needs ``camera``; VSD (SiSo with bop18
    visibility and BOP 2019 with bop19 visibility, from one pair of renderings) needs
    ``camera``, ``depth_test`` and ``model`` or ``renderer``.
    ``T_est=None`` gives ``ErrorRecord.missed`` over the same metrics.

    Args:
        T_est: (4, 4) estimated ``T_m2c``, or None where the method gave no estimate.
        T_gt: (4, 4) ground-truth ``T_m2c``.
        model_points: (N, 3) float, metres, model frame.
        diameter: object diameter, metres.
        camera: intrinsics of the test image.
        symmetries: (S, 4, 4) symmetry transforms for MSSD/MSPD (see ``symmetry_transforms``).
        depth_test: (H, W) float, metres, the test depth image.
        model, renderer: see ``vsd_multi``.
        visib_fract: visible fraction of the ground-truth instance.
    """
    diameter = positive(diameter, "diameter")
    with_vsd = depth_test is not None
    if camera is not None and not isinstance(camera, Camera):
        raise ValueError(f"camera: expected a Camera, found {type(camera).__name__}")
    if with_vsd and (camera is None or (model is None and renderer is None)):
        raise ValueError("depth_test: VSD also needs the camera and the model or a renderer")
    width = camera.width if camera is not None else 640
    metrics = ["add", "adi", "mssd"] + (["mspd"] if camera is not None else []) + (
        ["vsd", "vsd_bop19"] if with_vsd else [])
    if T_est is None:
        return ErrorRecord.missed(diameter, visib_fract, width, metrics)
    errors = {
        "add": add(T_est, T_gt, model_points),
        "adi": adi(T_est, T_gt, model_points),
        "mssd": mssd(T_est, T_gt, model_points, symmetries),
    }
    if camera is not None:
        errors["mspd"] = mspd(T_est, T_gt, model_points, camera, symmetries)
    if with_vsd:
        distances = _vsd_distances(T_est, T_gt, depth_test, camera, model, renderer)
        errors["vsd"] = float(_vsd_errors(*distances, [SISO_VSD_TAU], VSD_DELTA, "bop18")[0])
        errors["vsd_bop19"] = tuple(float(x) for x in _vsd_errors(
            *distances, bop19_vsd_taus(diameter), VSD_DELTA, "bop19"))
    return ErrorRecord(diameter, visib_fract, width, **errors)


def recall(errors, threshold) -> float:
    """Fraction of errors strictly below ``threshold``; NaN and inf errors count as wrong.

    Args:
        errors: (N,) float, N >= 1.
        threshold: a scalar, or (N,) per-error thresholds (e.g. 0.1 x each diameter).
    """
    e = np.asarray(errors, dtype=np.float64)
    if e.ndim != 1 or len(e) == 0:
        raise ValueError(f"errors: expected a non-empty 1-D array, found shape {e.shape}")
    th = np.asarray(threshold, dtype=np.float64)
    if th.shape not in ((), e.shape) or not np.all(np.isfinite(th)):
        raise ValueError(f"threshold: expected a finite scalar or shape {e.shape}, found "
                         f"shape {th.shape}")
    with np.errstate(invalid="ignore"):
        return float(np.mean(e < th))


def paired_recall_gain(errors_a, errors_b, threshold) -> tuple[float, float]:
    """How much higher method A's recall is than method B's on the same targets, and the
    standard error of that gain.

    Each target is correct or not for each method, as in :func:`recall` (an error strictly
    below the threshold; NaN and inf count as wrong). The gain is recall(A) - recall(B), the
    mean of the per-target differences (+1, 0 or -1); its standard error is theirs, std / sqrt(N)
    with ddof 1 (NaN for one target). Pairing the targets takes out what two independent
    recalls' errors would count twice: the targets that every method finds easy or hard.

    Args:
        errors_a, errors_b: (N,) float, the same N targets in the same order; or (S, N) for S
            runs of each method (seeds), paired run by run: each target's difference is then
            averaged over the S pairs before the mean and its standard error.
        threshold: a scalar, or (N,) per-target thresholds.
    """
    a, b = (np.asarray(e, dtype=np.float64) for e in (errors_a, errors_b))
    if a.shape != b.shape or a.ndim not in (1, 2):
        raise ValueError(f"errors_b: expected the shape of errors_a, (N,) or (S, N) (the same "
                         f"targets), found {b.shape} and {a.shape}")
    for run in (*np.atleast_2d(a), *np.atleast_2d(b)):
        recall(run, threshold)  # the same checks of the errors and the threshold
    th = np.asarray(threshold, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        diff = np.atleast_2d((a < th).astype(np.float64) - (b < th)).mean(axis=0)
    se = float(np.std(diff, ddof=1) / math.sqrt(len(diff))) if len(diff) > 1 else math.nan
    return float(diff.mean()), se


def _field(records: Sequence[ErrorRecord], name: str) -> np.ndarray | None:
    values = [getattr(r, name) for r in records]
    missing = sum(v is None for v in values)
    if missing == len(values):
        return None
    if missing:
        raise ValueError(f"records: '{name}' is computed for {len(values) - missing} of "
                         f"{len(values)} records; compute it for all or none")
    return np.asarray(values, dtype=np.float64)


def compute_recalls(records: Sequence[ErrorRecord],
                    min_visib_fract: float = MIN_VISIB_FRACT) -> dict[str, float]:
    """SiSo (BOP 2018) recalls and BOP 2019 average recalls over a list of targets.

    Only targets with ``visib_fract >= min_visib_fract`` count; every such target counts once
    (a missed one as wrong), and recalls are pooled over all targets. Metrics whose errors are
    ``None`` in every record are left out of the result.

    Returns:
        dict with ``n_targets`` and, where available: ``add``, ``adi`` (error < 0.1 d),
        ``vsd`` (e_VSD < 0.3 at tau 20 mm), ``ar_vsd`` (mean over tau x threshold in
        0.05..0.5, 100 pairs), ``ar_mssd`` (thresholds 0.05..0.5 d), ``ar_mspd`` (thresholds
        5..50 px x width / 640) and ``ar`` (mean of the three ARs, when all three exist).
    """
    kept = [r for r in records if r.visib_fract >= min_visib_fract]
    if not kept:
        raise ValueError(f"records: no target is at least {min_visib_fract:.0%} visible "
                         f"(found {len(records)} records)")
    d = np.array([r.diameter for r in kept])
    out: dict[str, float] = {"n_targets": len(kept)}
    for name in ("add", "adi"):
        e = _field(kept, name)
        if e is not None:
            out[name] = recall(e, SISO_ADD_THRESHOLD * d)
    e = _field(kept, "vsd")
    if e is not None:
        out["vsd"] = recall(e, SISO_VSD_THRESHOLD)
    e = _field(kept, "vsd_bop19")
    if e is not None:  # (N, n_tau): recall per (tau, threshold) pair, averaged
        out["ar_vsd"] = float(np.mean([recall(e[:, i], th) for i in range(e.shape[1])
                                       for th in BOP19_FRACTIONS]))
    e = _field(kept, "mssd")
    if e is not None:
        out["ar_mssd"] = float(np.mean([recall(e, f * d) for f in BOP19_FRACTIONS]))
    e = _field(kept, "mspd")
    if e is not None:
        scale = np.array([r.image_width for r in kept]) / 640.0
        out["ar_mspd"] = float(np.mean([recall(e, px * scale) for px in BOP19_MSPD_PIXELS]))
    if all(k in out for k in ("ar_vsd", "ar_mssd", "ar_mspd")):
        out["ar"] = (out["ar_vsd"] + out["ar_mssd"] + out["ar_mspd"]) / 3.0
    return out


# ----------------------------------------------------------------------------- category level

def rot_trans_errors(T_est, T_gt, symmetry_axis=None) -> tuple[float, float]:
    """Rotation error (degrees) and translation error (metres) for category-level poses.

    For an object with a continuous rotational symmetry about ``symmetry_axis`` (model
    frame), rotation about that axis is unobservable, so the rotation error is the angle
    between the axis as each pose maps it, ``angle(R_est a, R_gt a)`` (NOCS convention).

    Args:
        T_est, T_gt: (4, 4) poses ``T_m2c``.
        symmetry_axis: (3,) axis direction in the model frame, or None for a full rotation
            error (``re``).

    Returns:
        (rotation error in [0, 180] degrees, translation error in metres).
    """
    T_est = check_pose(T_est, "T_est")
    T_gt = check_pose(T_gt, "T_gt")
    if symmetry_axis is None:
        return re(T_est, T_gt), te(T_est, T_gt)
    a = np.asarray(symmetry_axis, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-12:
        raise ValueError(f"symmetry_axis: expected a non-zero 3-vector, found {symmetry_axis!r}")
    a_est = rotate(T_est[:3, :3], a[None])[0]
    a_gt = rotate(T_gt[:3, :3], a[None])[0]
    angle = math.atan2(np.linalg.norm(np.cross(a_est, a_gt)), float(a_est @ a_gt))
    return math.degrees(angle), te(T_est, T_gt)


def _box_halfspaces(size: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(6, 4) halfspaces ``[n, b]`` with ``n . x + b <= 0`` inside a box centred at ``T``."""
    R, t = T[:3, :3], T[:3, 3]
    normals = np.concatenate([R.T, -R.T])  # rows: +-box axes in the camera frame
    offsets = -normals @ t - np.concatenate([size, size]) / 2.0
    return np.column_stack([normals, offsets])


def box_iou(size_a, T_a, size_b, T_b) -> float:
    """Exact IoU of two oriented 3D boxes.

    Each box is centred at its pose's origin with edges along its pose's axes; ``size`` holds
    the full edge lengths. The intersection of two boxes is a convex polytope: the halfspaces
    of both boxes are intersected (``scipy.spatial.HalfspaceIntersection``, seeded with the
    Chebyshev centre from a small linear program) and its volume is that of the convex hull.

    Args:
        size_a, size_b: (3,) float, metres, positive edge lengths.
        T_a, T_b: (4, 4) box poses (box frame to camera).

    Returns:
        IoU in [0, 1].
    """
    sizes = []
    for name, s in (("size_a", size_a), ("size_b", size_b)):
        s = np.asarray(s, dtype=np.float64)
        if s.shape != (3,) or not np.all(np.isfinite(s) & (s > 0)):
            raise ValueError(f"{name}: expected 3 positive edge lengths, found {s!r}")
        sizes.append(s)
    T_a = check_pose(T_a, "T_a")
    T_b = check_pose(T_b, "T_b")
    halfspaces = np.concatenate([_box_halfspaces(sizes[0], T_a), _box_halfspaces(sizes[1], T_b)])
    vol_a, vol_b = float(np.prod(sizes[0])), float(np.prod(sizes[1]))

    # Chebyshev centre: the point deepest inside every halfspace (normals are unit length):
    # maximise r subject to n_i . x + r <= -b_i.
    A = np.column_stack([halfspaces[:, :3], np.ones(len(halfspaces))])
    lp = linprog(c=[0, 0, 0, -1], A_ub=A, b_ub=-halfspaces[:, 3],
                 bounds=[(None, None)] * 3 + [(0, None)])
    scale = float(min(sizes[0].min(), sizes[1].min()))
    if not lp.success or lp.x[3] < 1e-9 * scale:
        return 0.0  # no interior: the boxes at most touch
    try:
        vertices = HalfspaceIntersection(halfspaces, lp.x[:3]).intersections
        inter = ConvexHull(vertices).volume
    except QhullError:
        return 0.0  # degenerate (flat) intersection
    return float(inter / (vol_a + vol_b - inter))


def category_summary(rot_errors_deg, trans_errors_m, ious) -> dict[str, float]:
    """Category-level scores over N estimates (the paper's ShapeNetPose table).

    Args:
        rot_errors_deg: (N,) rotation errors, degrees.
        trans_errors_m: (N,) translation errors, metres.
        ious: (N,) 3D box IoUs.

    Returns:
        dict with ``acc_10deg10cm`` (fraction with rotation error <= 10 deg and translation
        error <= 0.10 m), ``iou25`` (fraction with IoU >= 0.25), ``r_err_deg`` and ``t_err_m``
        (mean errors). NOCS reports these as average precision over detections; with one
        estimate per known object, as in the paper's ShapeNetPose table, they are fractions.
    """
    r = np.asarray(rot_errors_deg, dtype=np.float64)
    t = np.asarray(trans_errors_m, dtype=np.float64)
    iou = np.asarray(ious, dtype=np.float64)
    if r.ndim != 1 or len(r) == 0 or t.shape != r.shape or iou.shape != r.shape:
        raise ValueError(f"rot_errors_deg, trans_errors_m, ious: expected three equal non-empty "
                         f"1-D arrays, found shapes {r.shape}, {t.shape}, {iou.shape}")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t)) and np.all(np.isfinite(iou))):
        raise ValueError("rot_errors_deg, trans_errors_m, ious: contain NaN or infinite values")
    return {
        "acc_10deg10cm": float(np.mean((r <= 10.0) & (t <= 0.10))),
        "iou25": float(np.mean(iou >= 0.25)),
        "r_err_deg": float(r.mean()),
        "t_err_m": float(t.mean()),
    }
