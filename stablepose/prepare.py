"""Training data: object samples -> patches, groups, fixed-size point sets -> batches.

The flow for one object instance (an :class:`~stablepose.data.samples.ObjectSample`):

1. :func:`record_from_sample` extracts planes and cylinders from the organized crop
   (:func:`stablepose.patches.extract_patches`), keeps the ``max_patches`` largest, samples
   the ``k``-patch groups that pass the strategy's threshold (:func:`stablepose.groups.
   sample_groups`, best first, at most ``max_groups``) and keeps a pool of points per patch
   and for the whole object. This is the slow part; a :class:`SampleRecord` is what the disk
   cache stores.
2. :meth:`SampleRecord.resample` draws the fixed-size point sets a network profile asks for
   (``n_patch_points`` per patch, ``n_object_points`` for the object, ``n_loss_points`` per
   patch for the point-to-plane / -axis losses), with repetition when a patch has fewer
   points. The generator is seeded by ``(seed, scene, image, gt, epoch)``
   (:func:`sample_rng`), so every epoch sees new draws and a rerun sees the same ones.
3. :func:`collate` pads a list of :class:`PreparedSample` to the batch's most patches P
   and most groups G (at least one masked row each) and returns the network input
   :class:`~stablepose.model.network.PatchBatch` and the loss targets
   :class:`~stablepose.losses.PoseTargets`, float32.

Ground truth of the patch losses. Eq. (2) of the paper uses "the center ``c_i`` of patch
``p_i`` and the normal ``n_i`` of the plane that ``p_i`` lies in"; Eq. (3) the patch's
cylinder axis and radius. We use the patch's *observed fit*, as the paper does: the plane
(normal, centroid of the patch's points) or cylinder (axis point, direction, radius) that
the extractor fitted to the noisy crop, in the camera frame. The losses map it back to the
model frame with the ground-truth pose. The alternative, the model's own surface moved by
the ground-truth pose, would need a model-frame surface for every patch (the data has only
per-pixel surface ids); the price of the observed fit is a small floor: at the true pose
the patch loss is the patch's mean fit residual (about its ``rms``, a millimetre or two on
the synthetic sensor), not zero.

Symmetry. Discrete objects carry their ``M + 1`` model-frame symmetry transforms (identity
first, ``n_poses = M + 1``). Continuous objects (a continuous symmetry, possibly with
discrete ones too) carry the identity only (``n_poses = 1``) and their rotation axis in the
model frame, recovered from the sample's symmetry transforms: the direction of the first
non-identity rotation and the axis point nearest the model origin (BOP's ``offset`` up to a
slide along the axis, which the axis loss does not see).

Cache. :func:`prepare_dataset` writes one ``.npz`` per sample under
``DATA/prepared/SPLIT/TAG/SCENEID/IMID_GTID.npz`` (atomic writes) and a per-frame index
``IMID.json`` written last, where ``TAG`` is a hash of every setting that changes a record
(:class:`PrepareSettings`, the sample and patch parameters, the profile's point counts, the
dataset's models and ``CACHE_VERSION``): changing the profile, strategy or group size
re-prepares into another folder, and a killed run resumes frame by frame. Each index records
the frame's :meth:`~stablepose.data.bop.BopDataset.frame_digest`, so an edited or replaced
frame is prepared again; ``frames.json``, written at the end, lists the frames the split has
now, and only those are served.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch

from stablepose.data.bop import atomic_write_bytes, models_digest
from stablepose.data.samples import ObjectSample, SampleParams, samples_from_frame
from stablepose.data.trees import resolve_layout
from stablepose.geometry import matrix_to_quat, rotation_about_axis
from stablepose.groups import STRATEGIES, sample_groups
from stablepose.losses import PATCH_CYLINDER, PATCH_PLANE, PoseTargets
from stablepose.model.network import SYM_CONTINUOUS, SYM_DISCRETE, SYM_NONE, PatchBatch
from stablepose.model.profiles import NetworkProfile, get_profile
from stablepose.patches import PatchParams, extract_patches

__all__ = ["CACHE_VERSION", "POOL_FACTOR", "PrepareSettings", "SampleLabels", "SampleRecord",
           "PreparedSample", "sample_rng", "record_from_sample", "prepare_sample",
           "prepare_dataset", "PreparedDataset", "rotate_about_view_ray", "collate"]

#: Bumped whenever what a record holds or how it is computed changes.
CACHE_VERSION = 4  # 2: records carry axis_flip; 3: and group_weights (k < 3: every group);
#                   4: patches of the compiled extraction (seed ties, batched cylinder draws)

#: A record keeps at most ``POOL_FACTOR x`` the profile's point count per patch and for the
#: object (a random subset): enough for fresh draws every epoch, bounded on disk.
POOL_FACTOR = 4

_SYM_CLASSES = {"none": SYM_NONE, "discrete": SYM_DISCRETE, "continuous": SYM_CONTINUOUS}
_KINDS = {"plane": PATCH_PLANE, "cylinder": PATCH_CYLINDER}


def _as_profile(profile: NetworkProfile | str) -> NetworkProfile:
    return get_profile(profile) if isinstance(profile, str) else profile


@dataclass(frozen=True)
class PrepareSettings:
    """Everything, besides the data, that decides a :class:`SampleRecord`.

    Attributes:
        profile: network profile name (its point counts size the pools and model points).
        group_size: patches per group, k (1, 2, 3 or 5).
        strategy: group selection, ``"stability"``, ``"size"`` or ``"distance"``.
        threshold: the strategy's threshold; None for the paper's value.
        max_groups: keep at most this many groups (the best); None keeps all.
        max_patches: keep at most this many patches (the largest); None keeps all.
        seed: seed of the pools and of the group sampling.
    """

    profile: str = "cpu"
    group_size: int = 3
    strategy: str = "stability"
    threshold: float | None = None
    max_groups: int | None = None
    max_patches: int | None = None
    seed: int = 0

    def __post_init__(self):
        get_profile(self.profile)
        if self.group_size not in (1, 2, 3, 5):
            raise ValueError(f"group_size: expected 1, 2, 3 or 5, found {self.group_size}")
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy: expected one of {STRATEGIES}, found {self.strategy!r}")
        for name in ("max_groups", "max_patches"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name}: expected None or >= 1, found {value}")


def sample_rng(seed: int, ids, epoch: int | None = 0) -> np.random.Generator:
    """The generator of one sample's draws: a function of ``(seed, *ids, epoch)`` only.

    Args:
        seed: master seed (>= 0).
        ids: ``(scene_id, im_id, gt_index)``.
        epoch: the epoch (>= 0) of the fixed-size draws; None for the record's own stream
            (point pools, group sampling), independent of every epoch's.
    """
    stream = [0] if epoch is None else [1, int(epoch)]
    return np.random.default_rng(np.random.SeedSequence([int(seed), *map(int, ids), *stream]))


@dataclass
class SampleLabels:
    """What a cached record and its fixed-size draw share: the object's patches (geometry,
    not points), groups, symmetries and ground truth.

    P patches (may be 0), G groups (may be 0), k patches per group; camera frame, metres.

    Attributes:
        patch_kind: (P,) int64, PATCH_PLANE or PATCH_CYLINDER.
        patch_point: (P, 3) float64, plane centre or the axis point nearest the centroid.
        patch_dir: (P, 3) float64, unit plane normal or unit axis direction.
        patch_radius: (P,) float64, cylinder radius (0 for planes).
        groups: (G, k) int64, patch indices, ascending within a group, best group first.
        group_scores: (G,) float64, the strategy's scores.
        group_weights: (G,) float64, the groups' weights in the pose average
            (:attr:`stablepose.groups.PatchGroup.weight`: stability, or 1 for k < 3).
        sym_class: SYM_NONE, SYM_DISCRETE or SYM_CONTINUOUS.
        n_poses: M + 1 for M discrete symmetries, else 1.
        symmetries: (n_poses, 4, 4) float64 model-frame symmetries, identity first.
        axis_point, axis_dir: (3,), (3,) float64 continuous rotation axis, model frame
            (zeros for other objects).
        axis_flip: the object's symmetries also reverse that axis (its sign is meaningless).
        T_m2c: (4, 4) float64 ground-truth pose.
        model_points: (n_model_points, 3) float32, model frame (a record keeps the most any
            profile needs; a draw keeps its profile's count).
        obj_id, scene_id, im_id, gt_index: provenance.
    """

    patch_kind: np.ndarray
    patch_point: np.ndarray
    patch_dir: np.ndarray
    patch_radius: np.ndarray
    groups: np.ndarray
    group_scores: np.ndarray
    group_weights: np.ndarray
    sym_class: int
    n_poses: int
    symmetries: np.ndarray
    axis_point: np.ndarray
    axis_dir: np.ndarray
    axis_flip: bool
    T_m2c: np.ndarray
    model_points: np.ndarray
    obj_id: int
    scene_id: int
    im_id: int
    gt_index: int

    @property
    def n_patches(self) -> int:
        return len(self.patch_kind)

    @property
    def ids(self) -> tuple[int, int, int]:
        return self.scene_id, self.im_id, self.gt_index


@dataclass
class PreparedSample(SampleLabels):
    """One object, ready for :func:`collate`: the :class:`SampleLabels` plus fixed per-profile
    point sets (float32, camera frame, metres).

    Attributes:
        patch_points: (P, n_patch_points, 3) network input per patch.
        loss_points: (P, n_loss_points, 3) points of the patch losses (Eqs. 2-3).
        object_points: (n_object_points, 3) the whole visible object.
    """

    patch_points: np.ndarray
    loss_points: np.ndarray
    object_points: np.ndarray


_IDS = ("obj_id", "scene_id", "im_id", "gt_index", "sym_class", "n_poses")


@dataclass
class SampleRecord(SampleLabels):
    """What the cache stores for one sample: the :class:`SampleLabels` plus point pools of
    variable sizes (float32, camera frame, metres) to draw from.

    Attributes:
        patch_start: (P + 1,) int64; patch i's pool is ``patch_pool[start[i]:start[i+1]]``.
        patch_pool: (sum, 3) a random subset of each patch's points.
        object_pool: (m, 3) a random subset of the valid points of the crop.
    """

    patch_start: np.ndarray
    patch_pool: np.ndarray
    object_pool: np.ndarray

    def resample(self, profile: NetworkProfile | str, rng: np.random.Generator
                 ) -> PreparedSample:
        """Fixed-size point sets for ``profile``, drawn with ``rng`` (see the module docstring)."""
        p = _as_profile(profile)
        pools = [self.patch_pool[a:b] for a, b in zip(self.patch_start[:-1],
                                                      self.patch_start[1:], strict=True)]
        empty = np.zeros((0, 0, 3), np.float32)
        patch_points = (np.stack([_draw(x, p.n_patch_points, rng) for x in pools])
                        if pools else empty.reshape(0, p.n_patch_points, 3))
        loss_points = (np.stack([_draw(x, p.n_loss_points, rng) for x in pools])
                       if pools else empty.reshape(0, p.n_loss_points, 3))
        if len(self.model_points) < p.n_model_points:
            raise ValueError(f"model_points: profile {p.name!r} needs {p.n_model_points}, the "
                             f"record has {len(self.model_points)}")
        labels = {f.name: getattr(self, f.name) for f in fields(SampleLabels)}
        return PreparedSample(**{**labels, "patch_points": patch_points,
                                 "loss_points": loss_points,
                                 "object_points": _draw(self.object_pool, p.n_object_points, rng),
                                 "model_points": self.model_points[:p.n_model_points]})

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez(buf, **{f.name: np.asarray(getattr(self, f.name)) for f in fields(self)})
        return buf.getvalue()

    @classmethod
    def from_file(cls, path) -> SampleRecord:
        """The record in a cache file; a ValueError naming the file when it is unreadable."""
        try:
            with np.load(path, allow_pickle=False) as z:
                return cls(**{f.name: int(z[f.name]) if f.name in _IDS
                              else bool(z[f.name]) if f.name == "axis_flip" else z[f.name]
                              for f in fields(cls)})
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
            raise ValueError(f"{path}: not a readable prepared record ({type(exc).__name__}: "
                             f"{exc}); preparing the dataset again (e.g. rerunning `stablepose "
                             f"train`) rebuilds it") from None


def _draw(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` rows of ``points (m, 3)``: without repetition if ``m >= n``, else with."""
    if len(points) == 0:
        raise ValueError("points: cannot draw from an empty point set")
    return points[rng.choice(len(points), n, replace=len(points) < n)]


def _subset(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """At most ``n`` rows of ``points``, a random subset kept in the original order."""
    if len(points) <= n:
        return points
    return points[np.sort(rng.choice(len(points), n, replace=False))]


def continuous_axis(symmetries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation axis of a continuous symmetry from its discretised transforms.

    Args:
        symmetries: (S, 4, 4) as :func:`stablepose.data.symmetry.symmetry_transforms` makes
            them: identity first, then rotations by one step, two steps, ... about the axis.

    Returns:
        (point (3,), unit direction (3,)), model frame, metres: the axis point nearest the
        model origin; the direction is the BOP ``axis`` (the step rotation turns about it by
        a positive angle).
    """
    if len(symmetries) < 2:
        raise ValueError(f"symmetries: a continuous symmetry needs at least 2 transforms, found "
                         f"{len(symmetries)}")
    R, t = symmetries[1, :3, :3], symmetries[1, :3, 3]
    q = matrix_to_quat(R)
    direction = q[1:] / np.linalg.norm(q[1:])
    point = np.linalg.lstsq(np.eye(3) - R, t, rcond=None)[0]      # minimum norm: nearest origin
    return point - (point @ direction) * direction, direction


def record_from_sample(sample: ObjectSample, settings: PrepareSettings,
                       patch_params: PatchParams | None = None,
                       patches: list | None = None) -> SampleRecord:
    """Patches, groups and point pools of one sample (step 1 of the module docstring).

    Args:
        sample: the object instance (its crop, pose, model points and symmetries).
        settings: profile, group size, strategy, caps and seed.
        patch_params: patch extraction parameters; None for the defaults.
        patches: the crop's patches if already extracted (inference times the stages
            apart); None extracts them here.

    Returns:
        The record; an object with no patch gets P = 0, one with no passing group G = 0.
    """
    p = get_profile(settings.profile)
    if len(sample.model_points) < p.n_model_points:
        raise ValueError(f"sample.model_points: profile {p.name!r} needs {p.n_model_points} "
                         f"points, found {len(sample.model_points)}")
    rng = sample_rng(settings.seed, (sample.scene_id, sample.im_id, sample.gt_index), None)
    if patches is None:
        patches = extract_patches(sample.points, sample.valid, patch_params)
    patches = patches[:settings.max_patches]
    groups = sample_groups(patches, k=settings.group_size, strategy=settings.strategy,
                           threshold=settings.threshold, max_groups=settings.max_groups, seed=rng)
    pool_n = POOL_FACTOR * max(p.n_patch_points, p.n_loss_points)
    pools = [_subset(patch.points.astype(np.float32), pool_n, rng) for patch in patches]
    points, _ = sample.valid_points()
    cyl = [patch.kind == "cylinder" for patch in patches]

    sym_class = _SYM_CLASSES[sample.symmetry_class]
    axis_point, axis_dir, axis_flip = np.zeros(3), np.zeros(3), False
    if sym_class == SYM_CONTINUOUS:
        axis_point, axis_dir = continuous_axis(sample.symmetries)
        reversed_axis = (sample.symmetries[:, :3, :3] @ axis_dir) @ axis_dir < -0.99
        axis_flip = bool(np.any(reversed_axis))
        symmetries = np.eye(4)[None]
    else:
        symmetries = sample.symmetries
    return SampleRecord(
        patch_kind=np.array([_KINDS[patch.kind] for patch in patches], np.int64),
        patch_point=np.array([patch.axis_point if c else patch.centroid
                              for patch, c in zip(patches, cyl, strict=True)]).reshape(-1, 3),
        patch_dir=np.array([patch.axis_dir if c else patch.normal
                            for patch, c in zip(patches, cyl, strict=True)]).reshape(-1, 3),
        patch_radius=np.array([patch.radius if c else 0.0
                               for patch, c in zip(patches, cyl, strict=True)], np.float64),
        patch_start=np.cumsum([0] + [len(x) for x in pools]).astype(np.int64),
        patch_pool=(np.concatenate(pools) if pools else np.zeros((0, 3), np.float32)),
        object_pool=_subset(points.astype(np.float32), POOL_FACTOR * p.n_object_points, rng),
        groups=np.array([g.indices for g in groups], np.int64).reshape(-1, settings.group_size),
        group_scores=np.array([g.score for g in groups], np.float64),
        group_weights=np.array([g.weight for g in groups], np.float64),
        sym_class=sym_class, n_poses=len(symmetries), symmetries=np.asarray(symmetries),
        axis_point=axis_point, axis_dir=axis_dir, axis_flip=axis_flip,
        T_m2c=np.asarray(sample.T_m2c, np.float64),
        model_points=np.asarray(sample.model_points[:p.n_model_points], np.float32),
        obj_id=int(sample.obj_id), scene_id=int(sample.scene_id), im_id=int(sample.im_id),
        gt_index=int(sample.gt_index))


def prepare_sample(sample: ObjectSample, profile: NetworkProfile | str = "cpu",
                   group_size: int = 3, strategy: str = "stability",
                   max_groups: int | None = None, seed: int = 0, epoch: int = 0, *,
                   max_patches: int | None = None, threshold: float | None = None,
                   patch_params: PatchParams | None = None) -> PreparedSample:
    """One sample, start to end: :func:`record_from_sample` then its resampling.

    Args:
        sample: the object instance.
        profile: network profile (name or object) fixing the point counts.
        group_size, strategy, max_groups, max_patches, threshold: see
            :class:`PrepareSettings`.
        seed: seed of every draw.
        epoch: which epoch's draw of the fixed-size point sets.
        patch_params: patch extraction parameters; None for the defaults.

    Returns:
        The :class:`PreparedSample`, the same as item ``epoch`` of a
        :class:`PreparedDataset` prepared with the same settings.
    """
    p = _as_profile(profile)
    settings = PrepareSettings(profile=p.name, group_size=group_size, strategy=strategy,
                               threshold=threshold, max_groups=max_groups,
                               max_patches=max_patches, seed=seed)
    record = record_from_sample(sample, settings, patch_params)
    return record.resample(p, sample_rng(seed, record.ids, epoch))


# ---------------------------------------------------------------------------------------
# Disk cache and dataset
# ---------------------------------------------------------------------------------------

def _tag(settings: PrepareSettings, sample_params: SampleParams,
         patch_params: PatchParams, models: str) -> str:
    p = get_profile(settings.profile)
    key = {"version": CACHE_VERSION, "settings": asdict(settings),
           "sample_params": asdict(sample_params), "patch_params": asdict(patch_params),
           "points": [p.n_patch_points, p.n_object_points, p.n_model_points, p.n_loss_points],
           "models": models}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def prepare_dataset(data_dir, split: str, settings: PrepareSettings, *,
                    sample_params: SampleParams | None = None,
                    patch_params: PatchParams | None = None,
                    progress: bool = False) -> Path:
    """Prepare (or finish preparing) every sample of a split into the disk cache.

    Args:
        data_dir: BOP dataset root.
        split: split folder, e.g. ``"train_synt"`` or ``"train_pbr"``; read with the
            root's training models (:meth:`stablepose.data.trees.Layout.train_dataset`).
        settings: the preparation settings.
        sample_params: how samples are cropped; None for the defaults (the model point
            count is raised to the profile's when it needs more).
        patch_params: patch extraction parameters; None for the defaults.
        progress: tqdm bar over frames.

    Returns:
        The cache folder ``DATA/prepared/SPLIT/TAG`` (read it with :class:`PreparedDataset`).
    """
    dataset = resolve_layout(data_dir).train_dataset(split)
    p = get_profile(settings.profile)
    sample_params = sample_params or SampleParams()
    if sample_params.n_model_points < p.n_model_points:
        sample_params = replace(sample_params, n_model_points=p.n_model_points)
    patch_params = patch_params or PatchParams()
    models = models_digest(dataset.models_dir)
    tag = _tag(settings, sample_params, patch_params, models)
    root = Path(data_dir) / "prepared" / split / tag
    settings_bytes = json.dumps(
        {"version": CACHE_VERSION, "tag": tag, "settings": asdict(settings),
         "sample_params": asdict(sample_params), "patch_params": asdict(patch_params),
         "models_sha256": models}, indent=2, sort_keys=True).encode()
    settings_path = root / "settings.json"
    if not settings_path.is_file() or settings_path.read_bytes() != settings_bytes:
        atomic_write_bytes(settings_path, settings_bytes)
    from tqdm import tqdm

    frames = [(s, i) for s in dataset.scene_ids() for i in dataset.image_ids(s)]
    stale = []                              # (scene, image, digest) of frames to prepare
    for scene_id, im_id in tqdm(frames, desc=f"check {split}", unit="frame",
                                disable=not progress):
        source = dataset.frame_digest(scene_id, im_id)
        if not _index_is_current(root, root / f"{scene_id:06d}" / f"{im_id:06d}.json", source):
            stale.append((scene_id, im_id, source))
    manifest = root / "frames.json"
    if not stale and manifest.is_file() and json.loads(manifest.read_text()) == \
            [list(f) for f in frames]:
        return root  # complete: left untouched, so others may read it meanwhile
    # Until this preparation completes, the folder must not pass for a complete cache.
    manifest.unlink(missing_ok=True)
    for scene_id, im_id, source in tqdm(stale, desc=f"prepare {split}", unit="frame",
                                        disable=not progress):
        index = root / f"{scene_id:06d}" / f"{im_id:06d}.json"
        skipped: list = []
        kept = []
        for sample in samples_from_frame(dataset, scene_id, im_id, sample_params,
                                         skipped=skipped):
            record = record_from_sample(sample, settings, patch_params)
            atomic_write_bytes(_record_path(root, *record.ids), record.to_bytes())
            kept.append(record.gt_index)
        atomic_write_bytes(index, json.dumps({"kept": kept, "skipped": skipped,
                                              "source": source}).encode())
    # Written last: the frames of the split as it is now (a removed scene drops out).
    atomic_write_bytes(manifest, json.dumps(frames).encode())
    return root


def _index_is_current(root: Path, index: Path, source: str) -> bool:
    """Whether a frame's index exists, was made from the frame as it is now (``source``, its
    digest) and every record it lists is a whole ``.npz`` (one truncated by a full disk or a
    crash is not: the frame is then prepared again)."""
    try:
        entry = json.loads(index.read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(entry, dict) or entry.get("source") != source:
        return False
    scene_id, im_id = int(index.parent.name), int(index.stem)
    return all(zipfile.is_zipfile(_record_path(root, scene_id, im_id, g))
               for g in entry.get("kept", []))


def _record_path(root: Path, scene_id: int, im_id: int, gt_index: int) -> Path:
    return root / f"{int(scene_id):06d}" / f"{int(im_id):06d}_{int(gt_index):06d}.npz"


class PreparedDataset(torch.utils.data.Dataset):
    """A ``torch`` Dataset over a prepared cache folder; items are :class:`PreparedSample`.

    Item ``i`` of epoch ``e`` is record ``keys[i]`` resampled with
    ``sample_rng(seed, key, e)``; call :meth:`set_epoch` before each epoch. Records are read
    from their files once and then kept in memory (a few tens of kB each), since only the
    draws change between epochs.

    Args:
        root: a folder returned by :func:`prepare_dataset`.
        profile: the network profile (point counts).
        seed: seed of the draws.
        keys: the ``(scene, im, gt)`` samples to serve; None for every sample of the cache
            (sorted).
        keep_records: keep the records in memory after their first read; False re-reads
            the file for every item (the earlier path, kept for ``benchmarks/bench_train.py``
            until the ratio is recorded).
        rotate: turn every item about its view ray by a random angle, uniform in
            ``[0, 2 pi)``, drawn from the item's generator after its points
            (:func:`rotate_about_view_ray`; ``TrainConfig.augment_rotation``).
    """

    def __init__(self, root, profile: NetworkProfile | str, seed: int = 0, keys=None,
                 keep_records: bool = True, rotate: bool = False):
        self.root = Path(root)
        self.profile = _as_profile(profile)
        self.seed = int(seed)
        self.rotate = bool(rotate)
        self.epoch = 0
        self.keys = [tuple(map(int, k)) for k in (self._all_keys() if keys is None else keys)]
        self.keep_records = keep_records
        self._records: dict[int, SampleRecord] = {}

    def _all_keys(self) -> list[tuple[int, int, int]]:
        manifest = self.root / "frames.json"
        if not manifest.is_file():
            raise FileNotFoundError(f"{self.root}: not a complete prepared cache (no "
                                    f"frames.json); run prepare_dataset first")
        keys = []
        for scene_id, im_id in json.loads(manifest.read_text()):
            index = self.root / f"{scene_id:06d}" / f"{im_id:06d}.json"
            keys += [(scene_id, im_id, g) for g in json.loads(index.read_text())["kept"]]
        return keys

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.keys)

    def record(self, i: int) -> SampleRecord:
        if i in self._records:
            return self._records[i]
        record = SampleRecord.from_file(_record_path(self.root, *self.keys[i]))
        if self.keep_records:
            self._records[i] = record
        return record

    def __getitem__(self, i: int) -> PreparedSample:
        record = self.record(i)
        rng = sample_rng(self.seed, record.ids, self.epoch)
        sample = record.resample(self.profile, rng)
        if self.rotate:
            sample = rotate_about_view_ray(sample, rng.uniform(0.0, 2.0 * np.pi))
        return sample


def rotate_about_view_ray(sample: PreparedSample, angle: float) -> PreparedSample:
    """The sample turned by ``angle`` radians about the camera ray through its object points'
    mean: points, patch fits and ground-truth pose together (an augmentation, the kit's).

    A turn about that ray is, to first order, what the camera sees of the same object rolled
    about its line of sight (the silhouette turns in the image); the crop's points, the
    patch geometry of the losses and the pose stay consistent, so every loss is the same
    function of the turned prediction. Model-frame data (model points, symmetries, the
    continuous axis) do not change.
    """
    centre = sample.object_points.astype(np.float64).mean(axis=0)
    ray = centre / np.linalg.norm(centre)
    R = rotation_about_axis(ray, angle)

    def turn(points):                       # about the ray through the centre, float32 kept
        return ((points.astype(np.float64) - centre) @ R.T + centre).astype(points.dtype)

    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = centre - R @ centre
    return replace(sample, patch_points=turn(sample.patch_points),
                   loss_points=turn(sample.loss_points), object_points=turn(sample.object_points),
                   patch_point=turn(sample.patch_point), patch_dir=sample.patch_dir @ R.T,
                   T_m2c=T @ sample.T_m2c)


def collate(samples: list[PreparedSample]) -> tuple[PatchBatch, PoseTargets]:
    """Pad samples to the batch's P patches and G groups: ``(PatchBatch, PoseTargets)``.

    P and G are at least 1 (a masked row when no object has any); padded patches are zeros
    with ``patch_mask`` False, padded groups ``(0, 1, 2..)`` rows with ``group_mask`` False;
    symmetries are padded with identities to the batch's largest ``n_poses``. Every float
    tensor is float32.

    Groups keep their width k (the network must be built for the same k).

    Raises:
        ValueError: empty list, or samples with different point counts or group sizes.
    """
    if not samples:
        raise ValueError("samples: expected at least one PreparedSample, found none")
    first = samples[0]
    k = first.groups.shape[1]
    for name in ("object_points", "model_points"):
        shapes = {getattr(s, name).shape for s in samples}
        if len(shapes) > 1:
            raise ValueError(f"samples.{name}: expected one shape, found {sorted(shapes)}")
    if any(s.groups.shape[1] != k for s in samples):
        raise ValueError(f"samples.groups: expected one group size, found "
                         f"{sorted({s.groups.shape[1] for s in samples})}")
    B = len(samples)
    P = max(1, max(s.n_patches for s in samples))
    G = max(1, max(len(s.groups) for s in samples))
    H = max(s.n_poses for s in samples)
    n, n_l = first.patch_points.shape[1], first.loss_points.shape[1]

    patch_points = np.zeros((B, P, n, 3), np.float32)
    loss_points = np.zeros((B, P, n_l, 3), np.float32)
    patch_mask = np.zeros((B, P), bool)
    patch_kind = np.zeros((B, P), np.int64)
    patch_point, patch_dir = np.zeros((B, P, 3)), np.zeros((B, P, 3))
    patch_radius = np.zeros((B, P))
    groups = np.tile(np.arange(k, dtype=np.int64) % P, (B, G, 1))
    group_mask = np.zeros((B, G), bool)
    group_weights = np.zeros((B, G))
    symmetries = np.tile(np.eye(4), (B, H, 1, 1))
    for b, s in enumerate(samples):
        m, g = s.n_patches, len(s.groups)
        if s.patch_points.shape[1:] != (n, 3) or s.loss_points.shape[1:] != (n_l, 3):
            raise ValueError(f"samples[{b}]: expected {n} patch and {n_l} loss points per "
                             f"patch, found {s.patch_points.shape[1]} and "
                             f"{s.loss_points.shape[1]}")
        patch_points[b, :m], loss_points[b, :m], patch_mask[b, :m] = (s.patch_points,
                                                                      s.loss_points, True)
        patch_kind[b, :m], patch_point[b, :m] = s.patch_kind, s.patch_point
        patch_dir[b, :m], patch_radius[b, :m] = s.patch_dir, s.patch_radius
        groups[b, :g], group_mask[b, :g], group_weights[b, :g] = s.groups, True, s.group_weights
        symmetries[b, :s.n_poses] = s.symmetries
    T = np.stack([s.T_m2c for s in samples])

    def f32(x):
        return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))

    batch = PatchBatch(
        patch_points=f32(patch_points), patch_mask=torch.from_numpy(patch_mask),
        object_points=f32(np.stack([s.object_points for s in samples])),
        groups=torch.from_numpy(groups), group_mask=torch.from_numpy(group_mask),
        sym_class=torch.tensor([s.sym_class for s in samples], dtype=torch.long),
        n_poses=torch.tensor([s.n_poses for s in samples], dtype=torch.long),
        group_weights=f32(group_weights))
    targets = PoseTargets(
        R=f32(T[:, :3, :3]), t=f32(T[:, :3, 3]),
        model_points=f32(np.stack([s.model_points for s in samples])),
        symmetries=f32(symmetries),
        axis_point=f32(np.stack([s.axis_point for s in samples])),
        axis_dir=f32(np.stack([s.axis_dir for s in samples])),
        patch_points=f32(loss_points), patch_kind=torch.from_numpy(patch_kind),
        patch_point=f32(patch_point), patch_dir=f32(patch_dir), patch_radius=f32(patch_radius),
        axis_flip=torch.tensor([bool(s.axis_flip) for s in samples]))
    return batch, targets
