"""Why a network learns (or not) to turn: rotation errors on training crops, and a fast probe.

The measurements behind ``book/training_cpu.md``:

* :func:`record_errors`: a trained network's errors on the prepared crops of any split
  (:meth:`stablepose.inference.StablePoseEstimator.estimate_prepared`: its route, group
  averaging and fallbacks, on the cached patches and groups). On the crops it was trained
  on against held-out ones, it separates under-fitting (both bad) from over-fitting (the
  training crops good, the others bad).
* :func:`patch_head_errors`: the patch head's poses on the same crops, per DoF in each
  patch's frame, with the share of patches it turned over (front for back: a half turn that
  Eqs. (2)-(3) cannot see) and the same measure of a head that guesses, for scale.
* :func:`nearest_view_errors`: what the training views alone say about a held-out view's
  rotation: the rotation of the training crop whose object cloud is nearest (Chamfer
  distance, clouds centred), against the truth. A part whose nearest views are often turned
  half-way round looks alike from those poses in a partial depth view (a near-symmetry the
  part's declared symmetries do not have): no regressor can read its rotation from the cloud.
* :func:`probe_object_head`: the encoder and the object head alone (the object cloud to one
  pose, Eq. (1) on asymmetric parts), trained for a few hundred steps on a subset of crops:
  minutes instead of the hours of a ``cpu`` run, to compare options (rotation
  representation, coordinate scale, augmentation, data volume) on what they change.

Rotation errors are against the closest symmetric equivalent of the truth, degrees
(:func:`stablepose.demo.pose_errors`; for a continuous symmetry the tilt of the axis).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from stablepose.checks import integer
from stablepose.model.network import SYM_CONTINUOUS, SYM_DISCRETE, SYM_NONE

__all__ = ["RecordErrors", "record_errors", "PatchHeadErrors", "patch_head_errors", "run_keys",
           "ProbeConfig", "ProbeResult", "probe_object_head", "nearest_view_errors"]

SYMMETRY_NAMES = {SYM_NONE: "none", SYM_DISCRETE: "discrete", SYM_CONTINUOUS: "continuous"}


@dataclass
class RecordErrors:
    """Per-crop errors of a network on prepared crops.

    Attributes (one entry per crop):
        obj_id: (n,) int, the object.
        symmetry: (n,) str, ``"none"``, ``"discrete"`` or ``"continuous"``.
        route: (n,) str, the route the pose came from.
        rotation_deg: (n,) float, to the closest symmetric truth.
        translation_mm: (n,) float, to that same truth.
        adi_correct: (n,) bool, ADI below 0.1 x diameter.
    """

    obj_id: np.ndarray
    symmetry: np.ndarray
    route: np.ndarray
    rotation_deg: np.ndarray
    translation_mm: np.ndarray
    adi_correct: np.ndarray

    def summary(self) -> dict:
        """Medians overall and per symmetry class, the share under 15 degrees, ADI recall."""
        out = {"n": len(self.obj_id), "median_rotation_deg": float(np.median(self.rotation_deg)),
               "rotation_below_15deg": float(np.mean(self.rotation_deg < 15)),
               "median_translation_mm": float(np.median(self.translation_mm)),
               "adi_recall": float(np.mean(self.adi_correct))}
        for name in SYMMETRY_NAMES.values():
            chosen = self.symmetry == name
            if chosen.any():
                out[f"median_rotation_deg_{name}"] = float(np.median(self.rotation_deg[chosen]))
        return out


def record_errors(checkpoint, data_dir, split: str, keys=None, batch_size: int = 32,
                  progress: bool = False) -> RecordErrors:
    """Errors of a trained network on the prepared crops of ``split`` (see the module
    docstring). The crops are prepared with the run's own settings (cached under
    ``DATA/prepared/``), drawn as epoch 0 of the run's seed.

    Args:
        checkpoint: a run folder or checkpoint of ``stablepose train``.
        data_dir: BOP dataset root.
        split: e.g. ``"train_synt"`` (the crops a run trained on) or ``"test"``.
        keys: the ``(scene, im, gt)`` crops to score; None for all.
        batch_size: crops per network pass.
        progress: a tqdm bar over batches.
    """
    from tqdm import tqdm

    from stablepose.data.bop import read_models_info
    from stablepose.data.symmetry import symmetry_transforms
    from stablepose.data.trees import resolve_layout
    from stablepose.demo import pose_errors
    from stablepose.inference import StablePoseEstimator
    from stablepose.prepare import PreparedDataset, PrepareSettings, prepare_dataset

    integer(batch_size, "batch_size", 1)
    estimator = StablePoseEstimator(checkpoint)
    config = estimator.config
    root = prepare_dataset(data_dir, split, PrepareSettings(**config.prepare_settings_kwargs()))
    layout = resolve_layout(data_dir)
    info = read_models_info(layout.train_dataset(split).models_dir / "models_info.json")
    symmetries = {i: symmetry_transforms(entry) for i, entry in info.items()}
    ds = PreparedDataset(root, config.profile, config.seed, keys)
    rows = []
    for start in tqdm(range(0, len(ds), batch_size), disable=not progress, desc="crops"):
        samples = [ds[i] for i in range(start, min(start + batch_size, len(ds)))]
        for s, est in zip(samples, estimator.estimate_prepared(samples), strict=True):
            adi, _, rot, trans = pose_errors(est.T_m2c, s.T_m2c, s.model_points.astype(np.float64),
                                          symmetries[s.obj_id])
            rows.append((s.obj_id, SYMMETRY_NAMES[s.sym_class], est.route, rot, trans * 1e3,
                         adi < 0.1 * info[s.obj_id]["diameter"]))
    if not rows:
        raise ValueError(f"keys: no crop to score in {data_dir} split {split!r}")
    columns = list(zip(*rows, strict=True))
    return RecordErrors(*(np.array(c) for c in columns))


@dataclass
class PatchHeadErrors:
    """Per-patch errors of the patch head on prepared crops of asymmetric parts.

    Errors are :func:`stablepose.experiments.patch_dof_errors` (patch frame, z along the
    plane normal or cylinder axis, about the patch centre), absolute, mm and degrees.

    Attributes (one entry per patch):
        kind: (n,) str, ``"plane"`` or ``"cylinder"``.
        errors: (n, 6) the patch head's pose: ``tx, ty, tz`` mm, ``rx, ry, rz`` degrees.
        turned_over: (n,) bool, the pose maps the patch's normal (axis) to the far side of
            the truth's (their angle above 90 degrees): the half turn about a line in the
            plane (across the axis) that Eqs. (2)-(3) are blind to, as to the free DoFs.
        guess_errors, guess_turned_over: the same for a head that guesses: each patch pose
            replaced by the truth turned about the patch centre by a uniformly random
            rotation (seeded), the chance level of each figure under this same measure.
    """

    kind: np.ndarray
    errors: np.ndarray
    turned_over: np.ndarray
    guess_errors: np.ndarray
    guess_turned_over: np.ndarray

    def summary(self) -> dict:
        """Per kind: the turned-over share, mean errors per DoF, and the constrained / free
        ratios (translation, rotation) over every patch and over the patches not turned over,
        for the head and for the guess."""
        from stablepose.experiments import DOF_NAMES, PATCH_CONSTRAINED

        out = {}
        for kind, constrained in PATCH_CONSTRAINED.items():
            chosen = self.kind == kind
            if not chosen.any():
                continue
            held = np.array([name in constrained for name in DOF_NAMES])
            entry = {"n": int(chosen.sum())}
            for who, errors, turned in (("head", self.errors, self.turned_over),
                                        ("guess", self.guess_errors, self.guess_turned_over)):
                entry[f"{who}_turned_over"] = float(turned[chosen].mean())
                for subset, keep in (("all", chosen), ("not_turned", chosen & ~turned)):
                    mean = errors[keep].mean(axis=0) if keep.any() else np.full(6, np.nan)
                    ratios = [_ratio(mean[part & held].mean(), mean[part & ~held].mean())
                              for part in (np.arange(6) < 3, np.arange(6) >= 3)]
                    entry[f"{who}_{subset}"] = {
                        "n": int(keep.sum()),
                        "mean": dict(zip(DOF_NAMES, mean.round(1).tolist(), strict=True)),
                        "ratio_translation": ratios[0], "ratio_rotation": ratios[1]}
            out[kind] = entry
        return out


def _ratio(constrained: float, free: float) -> float:
    """``constrained / free``; NaN where the free errors are below 1e-6 (mm or degrees:
    none, as the guess's translations, which are 0 but for rounding)."""
    return float(constrained / free) if free > 1e-6 else float("nan")


def patch_head_errors(checkpoint, data_dir, split: str, keys=None, obj_ids=None,
                      batch_size: int = 32, seed: int = 0) -> PatchHeadErrors:
    """The patch head's errors on the prepared crops of ``split`` (as :func:`record_errors`:
    the run's own settings, epoch-0 draws), every patch of every asymmetric crop.

    Args:
        checkpoint: a run folder or checkpoint of ``stablepose train``.
        data_dir: BOP dataset root.
        split: e.g. ``"train_synt"`` or ``"test"``.
        keys: the ``(scene, im, gt)`` crops to score; None for all.
        obj_ids: score the crops of these objects only; None for every asymmetric one.
        batch_size: crops per network pass.
        seed: seed of the guessing head's random rotations (which turn only: the guess's
            patch centres are right, so its translation ratios are NaN).
    """
    from scipy.spatial.transform import Rotation

    from stablepose.experiments import _mm_deg, patch_dof_errors
    from stablepose.geometry import make_transform
    from stablepose.inference import StablePoseEstimator
    from stablepose.prepare import PreparedDataset, PrepareSettings, prepare_dataset

    integer(batch_size, "batch_size", 1)
    estimator = StablePoseEstimator(checkpoint)
    config = estimator.config
    root = prepare_dataset(data_dir, split, PrepareSettings(**config.prepare_settings_kwargs()))
    ds = PreparedDataset(root, config.profile, config.seed, keys)
    rng = np.random.default_rng(seed)

    def measure(T_patch, T_gt, center, direction):
        turned = float(direction @ T_patch[:3, :3] @ T_gt[:3, :3].T @ direction) < 0
        return np.abs(_mm_deg(patch_dof_errors(T_patch, T_gt, center, direction))), turned

    rows = []
    for start in range(0, len(ds), batch_size):
        samples = [ds[i] for i in range(start, min(start + batch_size, len(ds)))]
        for s, est in zip(samples, estimator.estimate_prepared(samples), strict=True):
            if s.sym_class != SYM_NONE or (obj_ids is not None and s.obj_id not in obj_ids):
                continue
            for T, kind, c, d in zip(est.patch_poses, est.patch_kinds, est.patch_centers,
                                     est.patch_dirs, strict=True):
                turn = Rotation.random(random_state=rng).as_matrix()
                about_center = make_transform(turn, c - turn @ c)     # camera frame, about c
                rows.append((kind, *measure(T, s.T_m2c, c, d),
                             *measure(about_center @ s.T_m2c, s.T_m2c, c, d)))
    if not rows:
        raise ValueError(f"keys: no patch of an asymmetric crop to score in {data_dir} split "
                         f"{split!r}")
    kind, errors, turned, guess, guess_turned = zip(*rows, strict=True)
    return PatchHeadErrors(np.array(kind), np.array(errors), np.array(turned), np.array(guess),
                           np.array(guess_turned))


def run_keys(checkpoint, data_dir) -> tuple[list, list]:
    """The ``(scene, im, gt)`` crops a run trained on and those it held out for its validation
    loss: :func:`stablepose.train.train`'s own selection (``obj_ids``, ``max_samples``, the
    seeded ``val_fraction`` split) of its training split."""
    from stablepose import train as training
    from stablepose.prepare import PreparedDataset, PrepareSettings, prepare_dataset

    _, config = training.load_run(checkpoint)
    root = prepare_dataset(data_dir, config.split,
                           PrepareSettings(**config.prepare_settings_kwargs()))
    return training.run_split(PreparedDataset(root, config.profile, config.seed), config)


@dataclass(frozen=True)
class ProbeConfig:
    """A probe run (:func:`probe_object_head`).

    Attributes:
        obj_ids: the objects whose crops train and validate (asymmetric ones: Eq. (1) with
            one truth).
        n_train, n_val: crops for training and for the held-out error (disjoint, a seeded
            shuffle of the objects' crops).
        steps: optimiser steps (batches of ``batch_size``; a new point draw every epoch).
        batch_size, lr: Adam's batch and learning rate (no weight decay, no schedule).
        rotation, coord_scale: the network options (:class:`stablepose.train.TrainConfig`).
        augment_rotation: turn every training crop about its view ray
            (:func:`stablepose.prepare.rotate_about_view_ray`).
        eval_every: steps between two error measurements.
        n_eval: training crops scored at each measurement (all held-out ones are).
        profile: the network profile.
        seed: the shuffle, the initialisation and the point draws.
    """

    obj_ids: tuple[int, ...] = (13,)
    n_train: int = 200
    n_val: int = 60
    steps: int = 1200
    batch_size: int = 16
    lr: float = 1e-3
    rotation: str = "quat"
    coord_scale: float = 1.0
    augment_rotation: bool = False
    eval_every: int = 300
    n_eval: int = 100
    profile: str = "cpu"
    seed: int = 0


@dataclass
class ProbeResult:
    """What :func:`probe_object_head` measured: one row per measurement."""

    config: ProbeConfig
    steps: list[int] = field(default_factory=list)
    train_rotation_deg: list[float] = field(default_factory=list)
    val_rotation_deg: list[float] = field(default_factory=list)
    seconds: float = 0.0


def _rotation_deg(R_pred: torch.Tensor, R_true: torch.Tensor) -> np.ndarray:
    cos = ((R_pred.transpose(1, 2) @ R_true).diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2
    return torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).numpy()


def probe_object_head(data_dir, config: ProbeConfig = ProbeConfig(), split: str = "train_synt"
                      ) -> ProbeResult:
    """Train the encoder and object head on a few crops; median rotation errors on training
    and held-out crops as it goes (see the module docstring). One torch thread is the
    caller's choice (``torch.set_num_threads``).

    The crops are the ``cpu`` run's cache (group size 3, stability, at most 16 groups and 12
    patches); only their object clouds, poses and model points are read. The objects must
    be asymmetric: the loss is Eq. (1) against one truth.
    """
    from stablepose.losses import point_to_point
    from stablepose.model.network import StablePoseNet, quaternion_to_matrix
    from stablepose.prepare import PreparedDataset

    c = config
    root, train_keys, val_keys = _probe_splits(data_dir, c, split)
    train = PreparedDataset(root, c.profile, c.seed, train_keys, rotate=c.augment_rotation)
    val = PreparedDataset(root, c.profile, c.seed, val_keys)
    torch.manual_seed(c.seed)
    net = StablePoseNet(c.profile, rotation=c.rotation, coord_scale=c.coord_scale)
    params = [*net.encoder.parameters(), *net.object_pose.parameters()]
    optimizer = torch.optim.Adam(params, lr=c.lr)

    def tensors(samples):
        T = torch.from_numpy(np.stack([s.T_m2c for s in samples])).float()
        return (torch.from_numpy(np.stack([s.object_points for s in samples])), T[:, :3, :3],
                T[:, :3, 3], torch.from_numpy(np.stack([s.model_points for s in samples])))

    def predict(points):
        centre = points.mean(dim=1)
        quat, t = net.object_pose(net.encoder(points - centre[:, None]), centre)
        return quaternion_to_matrix(quat[:, 0]), t[:, 0]

    def median_error(ds, n):
        net.eval()
        errors = []
        with torch.no_grad():
            for start in range(0, n, 50):
                points, R, _, _ = tensors([ds[i] for i in range(start, min(start + 50, n))])
                errors.append(_rotation_deg(predict(points)[0], R))
        net.train()
        return float(np.median(np.concatenate(errors)))

    result = ProbeResult(c)
    tic = time.perf_counter()
    step, epoch = 0, 0
    while step < c.steps:
        train.set_epoch(epoch)
        order = np.random.default_rng([c.seed, epoch]).permutation(len(train))
        for start in range(0, len(train) - c.batch_size + 1, c.batch_size):
            points, R, t, model = tensors([train[i] for i in order[start:start + c.batch_size]])
            R_pred, t_pred = predict(points)
            loss = point_to_point(R_pred, t_pred, R, t, model).mean()      # Eq. (1)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            step += 1
            if step % c.eval_every == 0 or step == c.steps:
                result.steps.append(step)
                result.train_rotation_deg.append(median_error(train, min(c.n_eval, len(train))))
                result.val_rotation_deg.append(median_error(val, len(val)))
            if step == c.steps:
                break
        epoch += 1
    result.seconds = time.perf_counter() - tic
    return result


def _probe_splits(data_dir, c: ProbeConfig, split: str):
    """The probe's cache, and its training and held-out keys (see :func:`probe_object_head`)."""
    from stablepose.prepare import PreparedDataset, PrepareSettings, prepare_dataset
    from stablepose.train import default_config

    cpu = default_config("cpu", profile="cpu")  # the cpu network's pools: the recorded probes'
    root = prepare_dataset(data_dir, split, PrepareSettings(**cpu.prepare_settings_kwargs()))
    everything = PreparedDataset(root, cpu.profile, c.seed)
    keys = []
    for i, key in enumerate(everything.keys):
        record = everything.record(i)
        if record.obj_id in c.obj_ids:
            if record.sym_class != SYM_NONE:
                raise ValueError(f"obj_ids: object {record.obj_id} has a symmetry; the probe's "
                                 f"loss is Eq. (1) against one truth, so pass asymmetric ones")
            keys.append(key)
    if len(keys) < c.n_train + c.n_val or c.n_train < c.batch_size:
        raise ValueError(f"n_train, n_val: {c.n_train} + {c.n_val} crops asked for (at least "
                         f"one batch of {c.batch_size} to train), objects {c.obj_ids} have "
                         f"{len(keys)}")
    order = np.random.default_rng(c.seed).permutation(len(keys))
    keys = [keys[i] for i in order]
    return root, keys[:c.n_train], keys[c.n_train:c.n_train + c.n_val]


def nearest_view_errors(data_dir, config: ProbeConfig = ProbeConfig(),
                        split: str = "train_synt") -> np.ndarray:
    """Rotation error (degrees) of each held-out crop of :func:`probe_object_head`'s split
    when it takes the rotation of its nearest training crop (symmetric Chamfer distance
    between the object clouds, each centred on its mean; epoch-0 draws). See the module
    docstring for what it tells."""
    from stablepose.prepare import PreparedDataset

    c = config
    root, train_keys, val_keys = _probe_splits(data_dir, c, split)

    def clouds(keys):
        items = [s for s in PreparedDataset(root, c.profile, c.seed, keys)]
        points = torch.from_numpy(np.stack([s.object_points for s in items])).double()
        R = torch.from_numpy(np.stack([s.T_m2c[:3, :3] for s in items]))
        return points - points.mean(dim=1, keepdim=True), R

    train_points, train_R = clouds(train_keys)
    val_points, val_R = clouds(val_keys)
    nearest = []
    for cloud in val_points:
        d = torch.cdist(cloud.expand_as(train_points), train_points)          # (n, N, N)
        chamfer = d.min(dim=-1).values.mean(-1) + d.min(dim=-2).values.mean(-1)
        nearest.append(int(chamfer.argmin()))
    return _rotation_deg(train_R[nearest], val_R)
