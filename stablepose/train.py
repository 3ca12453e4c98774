"""Training StablePoseNet: configuration profiles, the trainer, checkpoints, DDP.

The recipe of the paper (Implementation details): batch size 16, the patch losses alone for
the first 2-3 epochs as a warm-up, then every loss. The optimiser is the authors' release's
(the paper's text names none): Adam, learning rate 1e-4, decayed by 0.9 every 20 epochs,
weight decay 1e-4.

Run folder (``out_dir``)::

    config.json     the TrainConfig, as plain JSON
    metrics.csv     one row per epoch: lr, train loss and parts, val loss and parts, seconds
    last.pt         checkpoint after the latest epoch (model, optimizer, scheduler, ...)
    best.pt         checkpoint of the epoch with the lowest validation loss

Exact resume. Every random draw is a function of ``(seed, epoch, index)``, not of the
process's history: the network is initialised from ``seed``; the data order of epoch ``e``
is ``DistributedSampler(seed=seed).set_epoch(e)``; the point sets of sample ``i`` in epoch
``e`` come from ``prepare.sample_rng(seed, key_i, e)``; the torch RNG state is saved in
the checkpoint and restored. A run killed during epoch ``e + 1`` and resumed from
``last.pt`` (epoch ``e``) therefore reports the same losses as an uninterrupted one.
Checkpoints hold tensors and plain Python types only, so ``torch.load(...,
weights_only=True)`` reads them.

Ablations (Table 3 of the paper): ``symmetric="best"`` (back-propagate with the best
instead of all), ``patch_losses=False`` (no point-to-plane / -axis losses, and so no
warm-up), ``context=False`` (no inter-patch context: ``StablePoseNet(use_context=False)``), and
``group_size`` 1, 2 or 5 (the k-patch group ablations). :func:`load_model` rebuilds the
network with the saved configuration.

Multi-process: run under ``torchrun`` (``python -m torch.distributed.run --nproc_per_node
N -m stablepose.cli train ...``). Each process takes ``batch_size // N`` objects per step
(DistributedDataParallel; gloo on CPU, nccl on GPU), the losses are all-reduced for the
logs, and only rank 0 writes files.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
from torch import distributed as dist

from stablepose.checks import integer, refuse_foreign_folder
from stablepose.data.bop import atomic_write_bytes
from stablepose.data.generate import TRAIN_SPLIT
from stablepose.losses import (
    BALANCES,
    PoseTargets,
    check_patch_options,
    dense_point_loss,
    stablepose_loss,
)
from stablepose.model.network import ROTATIONS, PatchBatch, StablePoseNet
from stablepose.model.profiles import PROFILES, get_profile
from stablepose.prepare import PreparedDataset, PrepareSettings, collate, prepare_dataset

__all__ = ["TrainConfig", "PROFILE_DEFAULTS", "default_config", "train", "load_model", "load_run",
           "read_checkpoint", "train_step", "run_split", "object_only", "LOSS_PARTS",
           "METRIC_COLUMNS"]

LOSS_PARTS = ("group", "patch", "context", "object")
METHODS = ("stablepose", "pointnet2", "pointnet2_sym")
BASELINES = ("pointnet2", "pointnet2_sym")
"""The direct-regression methods: the object cloud alone, the object head, no patches."""

TRAINED_BEFORE_LOSS_OPTIONS = dict(loss_balance="mean", fallbacks_on_all=True,
                                   axis_center_weight=0.0)
"""How runs were trained before their configuration recorded these options (the kit's
balance then); :func:`load_run` reads a configuration without them so."""
TRAINED_BEFORE_RECIPE_OPTIONS = dict(rotation="quat", coord_scale=1.0, augment_rotation=False,
                                     obj_ids=None, patch_distance="abs", patch_side_weight=0.0)
"""How runs were trained before their configuration recorded these options (the paper's
quaternions, metres, no augmentation, absolute point-to-patch distances, no side term): read
so by :func:`load_run` and when resuming."""
METRIC_COLUMNS = ("epoch", "lr", "warmup", "train_loss",
                  *(f"train_{p}" for p in LOSS_PARTS), "val_loss",
                  *(f"val_{p}" for p in LOSS_PARTS), "seconds")


@dataclass(frozen=True)
class TrainConfig:
    """How to train (defaults: the paper's recipe; see :data:`PROFILE_DEFAULTS`).

    Attributes:
        profile: network profile, ``"tiny"``, ``"cpu"`` or ``"paper"``
            (:data:`stablepose.model.profiles.PROFILES`; the ``cpu`` training profile
            trains the ``tiny`` network).
        method: ``"stablepose"``; ``"pointnet2"``, the paper's PointNet++ direct-regression
            baseline: the same encoder on the whole object cloud, the object head's first
            hypothesis trained with DenseFusion's dense point loss
            (:func:`stablepose.losses.dense_point_loss`: ADD for asymmetric objects, closest
            point for symmetric ones); or ``"pointnet2_sym"``, the kit's stronger variant of
            it: the object head trained with StablePose's own symmetry handling (M + 1
            hypotheses matched by optimal assignment, axis regression for continuous
            symmetries). Neither extracts patches or groups, nor warms up.
        epochs: epochs in all.
        warmup_epochs: first epochs with the patch losses only (paper: 2-3).
        batch_size: objects per optimiser step, over all processes (paper: 16).
        lr: Adam learning rate (the authors' release: 1e-4; the paper states none).
        weight_decay: Adam weight decay (release: 1e-4).
        lr_step_epochs, lr_gamma: the learning rate is multiplied by ``lr_gamma`` every
            ``lr_step_epochs`` epochs (release: x 0.9 every 20).
        seed: seed of the initialisation, the data order and every point draw.
        symmetric: ``"all"`` (optimal assignment, the paper) or ``"best"`` (ablation).
        loss_balance: ``"paper"`` (the paper's sums over 500 model points and 100 patch
            points, as equivalent weights) or ``"mean"`` (the kit's: every term a mean, so
            the patch terms weigh 5x more); see :mod:`stablepose.losses`.
        fallbacks_on_all: train the context and object fallback heads on every object
            (the kit's option), not only on those routed to them (the paper's reading).
        axis_center_weight: weight of the kit's axis-centre term for continuous objects
            (0: Eq. (8) as the paper writes it, blind to a slide along the axis).
        patch_losses: train with the point-to-plane / -axis losses (off: ablation).
        context: use the inter-patch context feature (off: ablation, see module docstring).
        group_size: patches per group k (paper: 3; ablation: 1, 2, 5).
        strategy: group selection, ``"stability"``, ``"size"`` or ``"distance"``.
        max_groups: groups kept per object (the best); None keeps all.
        max_patches: patches kept per object (the largest); None keeps all.
        val_fraction: fraction of the samples held out for the validation loss.
        max_samples: use at most this many samples (a seeded random subset); None: all.
        num_threads: torch intra-op threads on CPU (1 is fastest for these small tensors
            on a shared 2-core machine).
        split: the dataset split to train on.
        max_symmetries: hypotheses per pose head minus one; None: the profile's, raised to
            the largest discrete symmetry count in the data.
        rotation: how the pose heads parameterise rotations, ``"quat"`` (the paper's unit
            quaternion) or ``"6d"`` (the kit's option: Zhou et al. 2019's continuous 6-D
            representation; see :data:`stablepose.model.network.ROTATIONS`).
        coord_scale: factor on the encoder's input coordinates and radii (1: metres, as
            the paper's release; see :class:`stablepose.model.network.PointNet2Encoder`).
        augment_rotation: turn every training item about its camera ray by a random angle
            each epoch (the kit's augmentation, :func:`stablepose.prepare.
            rotate_about_view_ray`); validation items are not turned.
        obj_ids: train (and validate) on the crops of these objects only; None: every
            object (an experiment's option: one part, or the asymmetric ones).
        patch_distance: how Eqs. (2)-(3) average a patch's point distances, ``"abs"`` (the
            paper's absolute distances) or ``"rms"`` (the kit's option: their root mean
            square, which keeps teaching a plane's tilt while its offset is wrong; measured:
            no change, ``book/training_cpu.md`` section 6; see
            :data:`stablepose.losses.PATCH_DISTANCES`).
        patch_side_weight: metres; 0, the paper's Eqs. (2)-(3). Above 0 (the kit's option),
            each patch term also counts this times the mismatch of the patch's normal (axis)
            mapped back by the patch pose and by the truth, so that a patch turned over (a half
            turn those equations cannot see) costs something; see
            :func:`stablepose.losses.stablepose_loss`.
    """

    profile: str = "paper"
    method: str = "stablepose"
    epochs: int = 100
    warmup_epochs: int = 3
    batch_size: int = 16
    lr: float = 1e-4
    weight_decay: float = 1e-4
    lr_step_epochs: int = 20
    lr_gamma: float = 0.9
    seed: int = 0
    symmetric: str = "all"
    loss_balance: str = "paper"
    fallbacks_on_all: bool = False
    axis_center_weight: float = 0.0
    patch_losses: bool = True
    context: bool = True
    group_size: int = 3
    strategy: str = "stability"
    max_groups: int | None = 32
    max_patches: int | None = 24
    val_fraction: float = 0.1
    max_samples: int | None = None
    num_threads: int = 1
    split: str = TRAIN_SPLIT
    max_symmetries: int | None = None
    rotation: str = "quat"
    coord_scale: float = 1.0
    augment_rotation: bool = False
    obj_ids: tuple[int, ...] | None = None
    patch_distance: str = "abs"
    patch_side_weight: float = 0.0

    def __post_init__(self):
        if self.profile not in PROFILES:
            raise ValueError(f"profile: expected one of {sorted(PROFILES)}, found "
                             f"{self.profile!r}")
        if self.method not in METHODS:
            raise ValueError(f"method: expected one of {METHODS}, found {self.method!r}")
        if self.rotation not in ROTATIONS:
            raise ValueError(f"rotation: expected one of {ROTATIONS}, found {self.rotation!r}")
        if self.symmetric not in ("all", "best"):
            raise ValueError(f"symmetric: expected 'all' or 'best', found {self.symmetric!r}")
        check_patch_options(self.patch_distance, self.patch_side_weight)
        if self.loss_balance not in BALANCES:
            raise ValueError(f"loss_balance: expected one of {BALANCES}, found "
                             f"{self.loss_balance!r}")
        if self.obj_ids is not None:
            if isinstance(self.obj_ids, (str, bytes)) or not len(self.obj_ids):
                raise ValueError(f"obj_ids: expected None or a non-empty list of object ids, "
                                 f"found {self.obj_ids!r}")
            object.__setattr__(self, "obj_ids", tuple(integer(i, "obj_ids", 1)
                                                      for i in self.obj_ids))
        if not (math.isfinite(self.coord_scale) and self.coord_scale > 0):
            raise ValueError(f"coord_scale: expected a finite number > 0, found "
                             f"{self.coord_scale}")
        if not (math.isfinite(self.axis_center_weight) and self.axis_center_weight >= 0):
            raise ValueError(f"axis_center_weight: expected a finite number >= 0, found "
                             f"{self.axis_center_weight}")
        for name in ("epochs", "batch_size", "lr_step_epochs", "num_threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected >= 1, found {getattr(self, name)}")
        if self.warmup_epochs < 0:
            raise ValueError(f"warmup_epochs: expected >= 0, found {self.warmup_epochs}")
        if self.max_samples is not None:
            integer(self.max_samples, "max_samples", 1)
        integer(self.seed, "seed")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"val_fraction: expected in [0, 1), found {self.val_fraction}")
        PrepareSettings(**self.prepare_settings_kwargs())  # validates strategy and caps

    def prepare_settings_kwargs(self) -> dict:
        return dict(profile=self.profile, group_size=self.group_size, strategy=self.strategy,
                    max_groups=self.max_groups, max_patches=self.max_patches, seed=self.seed)


PROFILE_DEFAULTS: dict[str, dict] = {
    # tiny: 0.2 s per epoch on the tiny dataset (25 crops; CI, tests, quick notebooks).
    "tiny": dict(profile="tiny", epochs=12, warmup_epochs=1, batch_size=4, lr=1e-3,
                 lr_step_epochs=2, max_groups=8, max_patches=8, val_fraction=0.2,
                 **TRAINED_BEFORE_LOSS_OPTIONS),
    # cpu: the small preset (3 653 training crops) on a CPU, sized to the two-hour budget of
    # one StablePose run. It trains the tiny network: at one thread an epoch of it takes 24-26
    # s (two runs side by side) against 140-176 s for the cpu network alone, so the budget
    # holds 180 epochs against 30, and those passes are worth more than the wider network
    # (book/training_cpu.md, section 9: median rotation error 33.7 against 46.7 deg, VSD
    # recall 0.295 against 0.261, ADI 0.831 against 0.788 on the 679 test targets; 77 min).
    # The decay every 18 epochs keeps the start and end learning rates of 30 epochs with a
    # decay every 3. tiny and cpu keep the kit's loss options (equal means, fallback heads
    # trained on every object), with which their recorded runs were made; book/reproducing.md
    # measures both. Earlier runs of this profile trained the cpu network (profile="cpu").
    "cpu": dict(profile="tiny", epochs=180, warmup_epochs=2, batch_size=16, lr=5e-4,
                lr_step_epochs=18, max_groups=16, max_patches=12, val_fraction=0.1,
                **TRAINED_BEFORE_LOSS_OPTIONS),
    # paper: the paper's recipe and reading of the losses (the TrainConfig defaults); Adam,
    # lr 1e-4, weight decay 1e-4 and the decay (x 0.9 every 20 epochs) are the authors'
    # release's, the 100 epochs and the group/patch caps are ours (neither source states them).
    "paper": dict(profile="paper"),
}
"""Per-profile overrides of the :class:`TrainConfig` defaults."""


def default_config(training_profile: str = "tiny", /, **overrides) -> TrainConfig:
    """The training profile's :class:`TrainConfig`, fields optionally replaced (None values
    ignored); ``profile=`` among them replaces the network: ``default_config("cpu",
    profile="cpu")`` is the ``cpu`` schedule with the ``cpu`` network."""
    if training_profile not in PROFILE_DEFAULTS:
        raise ValueError(f"profile: expected one of {sorted(PROFILE_DEFAULTS)}, found "
                         f"{training_profile!r}")
    return TrainConfig(**{**PROFILE_DEFAULTS[training_profile],
                          **{k: v for k, v in overrides.items() if v is not None}})


# ---------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------

def _build_model(config: TrainConfig) -> StablePoseNet:
    return StablePoseNet(get_profile(config.profile, max_symmetries=config.max_symmetries),
                         group_size=config.group_size, use_context=config.context,
                         rotation=config.rotation, coord_scale=config.coord_scale)


#: What ``train(resume=True)`` reads from ``last.pt``.
_RESUME_KEYS = ("model", "optimizer", "scheduler", "epoch", "config", "history", "best_val",
                "best_epoch", "rng_torch")


def _atomic_save(obj, path: Path) -> None:
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


def _write_metrics(path: Path, history: list[dict]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=METRIC_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in history:
        writer.writerow({k: repr(float(v)) if isinstance(v, float) else v for k, v in row.items()})
    atomic_write_bytes(path, buf.getvalue().encode())


def _is_run_folder(out: Path) -> bool:
    """Whether ``out`` holds a run of :func:`train`: its ``last.pt``, or the ``config.json``
    of a run killed in its first epoch (exactly the fields of a :class:`TrainConfig`)."""
    if (out / "last.pt").exists():
        return True
    try:
        saved = json.loads((out / "config.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(saved, dict) and set(saved) == {f.name for f in fields(TrainConfig)}


def _resumed_config(config: TrainConfig, ckpt: dict, out: Path) -> TrainConfig:
    """``config`` checked against the checkpoint's: the same settings except ``epochs`` (at
    least the epochs done: a run is extended, never shortened) and ``num_threads``;
    ``max_symmetries`` None takes the saved value."""
    if config.max_symmetries is None:
        config = replace(config, max_symmetries=ckpt["config"].get("max_symmetries"))
    free = ("epochs", "num_threads")
    saved = {k: v for k, v in {**TRAINED_BEFORE_RECIPE_OPTIONS, **ckpt["config"]}.items()
             if k not in free}
    mine = {k: v for k, v in asdict(config).items() if k not in free}
    if saved != mine:
        diff = {k: (saved.get(k), mine.get(k)) for k in mine if saved.get(k) != mine[k]}
        raise ValueError(f"config: the run in {out} was made with other settings "
                         f"(saved, given): {diff}")
    if config.epochs < ckpt["epoch"]:
        raise ValueError(f"epochs: the run in {out} has already trained {ckpt['epoch']} "
                         f"epochs, so --epochs {config.epochs} would leave config.json "
                         f"disagreeing with its metrics and checkpoint; pass --epochs "
                         f">= {ckpt['epoch']} to extend it")
    return config


def _split_keys(keys: list, config: TrainConfig) -> tuple[list, list]:
    """Seeded shuffle, ``max_samples`` cap, then ``val_fraction`` held out."""
    order = np.random.default_rng(np.random.SeedSequence([config.seed, 2])).permutation(len(keys))
    keys = [keys[i] for i in order[:config.max_samples]]
    n_val = round(config.val_fraction * len(keys)) if len(keys) > 1 else 0
    if config.val_fraction > 0 and len(keys) > 1:
        n_val = max(1, n_val)
    return sorted(keys[n_val:]), sorted(keys[:n_val])


def run_split(everything: PreparedDataset, config: TrainConfig) -> tuple[list, list]:
    """The training and validation keys of a run: the crops of ``config.obj_ids`` (all when
    None), then :func:`_split_keys` (seeded shuffle, ``max_samples``, ``val_fraction``)."""
    keys = everything.keys
    if config.obj_ids is not None:
        keys = [k for i, k in enumerate(keys) if everything.record(i).obj_id in config.obj_ids]
    return _split_keys(keys, config)


class _Objective(torch.nn.Module):
    """The network and its loss in one module, so that DistributedDataParallel sees the
    loss tensor as the output (it cannot look inside a NetworkOutput dataclass)."""

    def __init__(self, net: StablePoseNet, config: TrainConfig):
        super().__init__()
        self.net = net
        self.config = config
        self.object_only = config.method in BASELINES
        """Drop the patches and groups before the network (:func:`object_only`): the
        baselines' loss reads the object head alone. False encodes them all the same (the
        earlier path; ``benchmarks/bench_train.py`` measures both)."""
        self.every_slot = False
        """``stablepose_loss(every_slot=...)``: True computes the loss of every slot, then
        masks (the earlier path, for ``benchmarks/bench_train.py``)."""
        if config.method in BASELINES:
            self.used = ("object",)
        else:
            self.used = tuple(p for p in LOSS_PARTS if config.patch_losses or p != "patch")

    def forward(self, batch, targets, warmup: bool):
        """Total loss (the terms the config trains on) and the parts (0-d tensors)."""
        c = self.config
        if self.object_only:
            batch, targets = object_only(batch, targets)
        output = self.net(batch)
        if c.method == "pointnet2":
            loss = dense_point_loss(output, batch, targets).mean()
            return loss, {p: loss if p == "object" else loss.new_zeros(()) for p in LOSS_PARTS}
        # The baseline's object head is the only prediction: it is trained on every object.
        _, parts = stablepose_loss(
            output, batch, targets, symmetric=c.symmetric, patch_only=warmup,
            fallbacks_on_all=c.fallbacks_on_all or c.method == "pointnet2_sym",
            axis_center_weight=c.axis_center_weight, balance=c.loss_balance,
            patch_distance=c.patch_distance, patch_side_weight=c.patch_side_weight,
            every_slot=self.every_slot)
        used = ("patch",) if warmup else self.used
        return sum(parts[p] for p in used), parts


def object_only(batch: PatchBatch, targets: PoseTargets) -> tuple[PatchBatch, PoseTargets]:
    """The batch without its patches and groups (one masked row of each), targets to match.

    What the PointNet++ baselines train on: their loss reads the object head, which sees the
    object cloud alone (its encoder pass is separate from the patches', BatchNorm included),
    so its prediction and loss are those of the full batch; the network then encodes no
    patch. BatchNorm's running statistics come from object clouds alone, as the baselines
    see at inference (no patches there either).
    """
    B, k = batch.batch_size, batch.groups.shape[-1]
    none = torch.zeros(B, 1, dtype=torch.bool, device=batch.patch_mask.device)
    batch = replace(batch, patch_points=batch.patch_points[:, :1], patch_mask=none,
                    groups=batch.groups.new_zeros(B, 1, k), group_mask=none, group_weights=None)
    targets = replace(targets, **{name: getattr(targets, name)[:, :1] for name in (
        "patch_points", "patch_kind", "patch_point", "patch_dir", "patch_radius")})
    return batch, targets


class _Mean:
    """Running sums of the loss and its parts, weighted by batch size; all-reduced."""

    def __init__(self):
        self.sums = np.zeros(1 + len(LOSS_PARTS))
        self.count = 0

    def add(self, total: torch.Tensor, parts: dict, n: int) -> None:
        values = torch.stack([total, *(parts[p] for p in LOSS_PARTS)]).detach()
        self.sums += n * values.cpu().double().numpy()
        self.count += n

    def means(self, prefix: str, device, reduce: bool) -> dict:
        v = torch.tensor([*self.sums, self.count], dtype=torch.float64, device=device)
        if reduce:
            dist.all_reduce(v)
        v = (v[:-1] / v[-1]).tolist() if v[-1] > 0 else [math.nan] * len(self.sums)
        return {f"{prefix}_loss": v[0], **{f"{prefix}_{p}": x
                                           for p, x in zip(LOSS_PARTS, v[1:], strict=True)}}


def train_step(model: torch.nn.Module, optimizer: torch.optim.Optimizer, batch, targets,
               warmup: bool) -> tuple[torch.Tensor, dict]:
    """One optimiser step of ``model`` (an ``_Objective``, possibly DDP-wrapped) on a batch;
    returns the total loss and its parts (0-d tensors, still attached)."""
    optimizer.zero_grad(set_to_none=True)
    total, parts = model(batch, targets, warmup)
    total.backward()
    optimizer.step()
    return total, parts


# ---------------------------------------------------------------------------------------
# Trainer
# ---------------------------------------------------------------------------------------

def train(data_dir, out_dir, config: TrainConfig | None = None, resume: bool = False,
          progress: bool = True) -> dict:
    """Train StablePoseNet on a BOP dataset; see the module docstring for the run folder.

    Args:
        data_dir: BOP dataset root (e.g. from ``stablepose generate``); its samples are
            prepared into ``DATA/prepared/`` on first use.
        out_dir: run folder (created); a non-empty folder that is not a run of this function
            is refused.
        config: a :class:`TrainConfig`; None for ``default_config("tiny")``.
        resume: continue from ``out_dir/last.pt`` (the configuration must match, except
            ``epochs``, which may only grow, and ``num_threads``; checked before the data is
            prepared); without it an existing run is refused.
        progress: tqdm bars (preparation and batches) with the running losses.

    Returns:
        Summary dict: ``run_dir``, ``epochs`` (completed), ``n_train``, ``n_val``,
        ``final`` (the last metrics row), ``best_epoch``, ``best_val_loss``,
        ``seconds_per_epoch`` (mean over the epochs run in this call).
    """
    config = config or default_config("tiny")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    distributed = world > 1
    if distributed and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    rank = dist.get_rank() if distributed else 0
    if torch.cuda.is_available():
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    else:
        device = torch.device("cpu")
        torch.set_num_threads(config.num_threads)
        # Flush subnormal numbers to zero: weight decay drives weights without gradient
        # (unused hypothesis slots and heads) below float32's smallest normal number, and
        # CPU arithmetic on them is slow (a cpu-profile step at epoch 14: 1.8 -> 1.3 s).
        torch.set_flush_denormal(True)
    out = Path(out_dir)
    last_path = out / "last.pt"
    if not resume and last_path.exists():
        raise ValueError(f"out_dir: {out} already holds a run (last.pt); pass resume=True "
                         f"(--resume) to continue it or choose another folder")
    if resume and not last_path.exists():
        raise FileNotFoundError(f"out_dir: no {last_path} to resume from")
    # A run killed in its first epoch has config.json but no last.pt; anything else there is
    # someone's files, which config.json and metrics.csv would overwrite.
    refuse_foreign_folder(out, _is_run_folder(out), "a run folder of `stablepose train`")
    ckpt = None
    if resume:  # checked before the data cache is built, which can take hours
        ckpt = read_checkpoint(last_path, _RESUME_KEYS, map_location=device)
        config = _resumed_config(config, ckpt, out)

    # Data: rank 0 prepares the cache and tells the others where it is (the broadcast waits
    # for it), so they neither check it again nor touch it while rank 0 reads it.
    settings = PrepareSettings(**config.prepare_settings_kwargs())
    prepared = [prepare_dataset(data_dir, config.split, settings, progress=progress)
                if rank == 0 else None]
    if distributed:
        dist.broadcast_object_list(prepared, src=0)
    root = prepared[0]
    everything = PreparedDataset(root, config.profile, seed=config.seed)
    train_keys, val_keys = run_split(everything, config)
    if not train_keys:
        raise ValueError(f"data_dir: no usable training samples in {data_dir} split "
                         f"{config.split!r}")
    if config.max_symmetries is None:
        needed = max(everything.record(i).n_poses for i in range(len(everything))) - 1
        config = replace(config, max_symmetries=max(get_profile(config.profile).max_symmetries,
                                                    needed))
    train_ds = PreparedDataset(root, config.profile, config.seed, train_keys,
                               rotate=config.augment_rotation)
    val_ds = PreparedDataset(root, config.profile, config.seed, val_keys)
    per_rank = max(1, config.batch_size // world)

    def loader(ds, shuffle):
        sampler = torch.utils.data.DistributedSampler(ds, num_replicas=world, rank=rank,
                                                      shuffle=shuffle, seed=config.seed)
        return sampler, torch.utils.data.DataLoader(ds, batch_size=per_rank, sampler=sampler,
                                                    collate_fn=collate, num_workers=0)

    train_sampler, train_loader = loader(train_ds, True)
    _, val_loader = loader(val_ds, False) if len(val_ds) else (None, None)

    # Model and optimiser.
    torch.manual_seed(config.seed)
    net = _build_model(config).to(device)
    objective = _Objective(net, config)
    model = (torch.nn.parallel.DistributedDataParallel(objective, find_unused_parameters=True)
             if distributed else objective)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr,
                                 weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=config.lr_step_epochs,
                                                gamma=config.lr_gamma)
    history: list[dict] = []
    best_val, best_epoch, start = math.inf, 0, 1
    if ckpt is not None:
        _load_weights(net, ckpt["model"], last_path)
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        torch.set_rng_state(ckpt["rng_torch"])
        if device.type == "cuda" and "rng_cuda" in ckpt:
            torch.cuda.set_rng_state(ckpt["rng_cuda"], device)
        history, best_val, best_epoch = ckpt["history"], ckpt["best_val"], ckpt["best_epoch"]
        start = ckpt["epoch"] + 1
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(out / "config.json",
                           (json.dumps(asdict(config), indent=2) + "\n").encode())

    from tqdm import tqdm

    seconds = []
    for epoch in range(start, config.epochs + 1):
        tic = time.perf_counter()
        warmup = (config.method == "stablepose" and config.patch_losses
                  and epoch <= config.warmup_epochs)
        lr = optimizer.param_groups[0]["lr"]
        train_sampler.set_epoch(epoch)
        train_ds.set_epoch(epoch)
        model.train()
        running = _Mean()
        bar = tqdm(train_loader, desc=f"epoch {epoch}/{config.epochs}", unit="batch",
                   disable=not progress or rank != 0, leave=False)
        for batch, targets in bar:
            batch, targets = batch.to(device), targets.to(device)
            total, parts = train_step(model, optimizer, batch, targets, warmup)
            running.add(total, parts, batch.batch_size)
            bar.set_postfix(loss=f"{running.sums[0] / running.count:.4f}",
                            **{p: f"{running.sums[1 + i] / running.count:.4f}"
                               for i, p in enumerate(LOSS_PARTS)})
        scheduler.step()
        row = {"epoch": epoch, "lr": lr, "warmup": int(warmup),
               **running.means("train", device, distributed)}
        validation = _Mean()
        if val_loader is not None:
            model.eval()
            with torch.no_grad():
                for batch, targets in val_loader:
                    batch, targets = batch.to(device), targets.to(device)
                    total, parts = model(batch, targets, False)
                    validation.add(total, parts, batch.batch_size)
        row.update(validation.means("val", device, distributed))
        seconds.append(time.perf_counter() - tic)
        row["seconds"] = round(seconds[-1], 3)
        history.append(row)
        score = row["val_loss"] if val_loader is not None else row["train_loss"]
        if rank == 0:
            _write_metrics(out / "metrics.csv", history)
            improved = not warmup and score < best_val
            if improved:
                best_val, best_epoch = score, epoch
            ckpt = {"model": net.state_dict(), "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(), "epoch": epoch,
                    "config": asdict(config), "history": history, "best_val": best_val,
                    "best_epoch": best_epoch, "rng_torch": torch.get_rng_state()}
            if device.type == "cuda":
                ckpt["rng_cuda"] = torch.cuda.get_rng_state(device)
            if improved:
                _atomic_save(ckpt, out / "best.pt")
            _atomic_save(ckpt, last_path)
        if progress and rank == 0:
            print(f"epoch {epoch}: train {row['train_loss']:.4f} val {row['val_loss']:.4f} "
                  f"({row['seconds']:.1f} s)", flush=True)
    if distributed:
        dist.barrier()
    return {"run_dir": str(out), "epochs": len(history), "n_train": len(train_keys),
            "n_val": len(val_keys), "final": history[-1] if history else None,
            "best_epoch": best_epoch, "best_val_loss": best_val,
            "seconds_per_epoch": float(np.mean(seconds)) if seconds else math.nan}


def read_checkpoint(path, keys=("config", "model"), map_location="cpu") -> dict:
    """A checkpoint file of ``stablepose train`` as a dict, with at least ``keys``.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: naming the file, when it cannot be read (truncated, empty, not a torch
            file) or is not a dict holding ``keys``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint file there")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # torch raises RuntimeError, EOFError, KeyError, ... here
        raise ValueError(f"{path}: not a readable checkpoint ({type(error).__name__}: "
                         f"{str(error).splitlines()[0] if str(error) else 'no detail'}); the "
                         f"file may be truncated or not a `stablepose train` checkpoint") from None
    missing = [k for k in keys if not isinstance(ckpt, dict) or k not in ckpt]
    if missing:
        raise ValueError(f"{path}: not a `stablepose train` checkpoint (it lacks "
                         f"{', '.join(map(repr, missing))})")
    if "config" in keys and not isinstance(ckpt["config"], dict):
        raise ValueError(f"{path}: not a `stablepose train` checkpoint (its 'config' is a "
                         f"{type(ckpt['config']).__name__}, not the dict of a TrainConfig)")
    return ckpt


def load_run(path, map_location="cpu") -> tuple[StablePoseNet, TrainConfig]:
    """The trained network and its configuration, from a run folder or a checkpoint file.

    A run folder gives ``best.pt``, else ``last.pt``. The network is in eval mode, built as
    its configuration says (profile, group size, ablations). Subnormal weights (below
    ~1.2e-38, left by weight decay on outputs that get no gradient, e.g. unused hypothesis
    slots) are set to zero: they change no prediction measurably, but CPU arithmetic on them
    is slow (a trained ``cpu`` run's network pass took 2.8x as long with them).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "best.pt" if (path / "best.pt").is_file() else path / "last.pt"
    if not path.is_file():
        raise FileNotFoundError(f"path: no checkpoint at {path}; train one with "
                                f"`stablepose train --data DIR --out RUN`")
    ckpt = read_checkpoint(path, map_location=map_location)
    known = {f.name for f in fields(TrainConfig)}
    try:
        saved = {**TRAINED_BEFORE_LOSS_OPTIONS, **TRAINED_BEFORE_RECIPE_OPTIONS,
                 **ckpt["config"]}
        config = TrainConfig(**{k: v for k, v in saved.items() if k in known})
        net = _build_model(config)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path}: its configuration does not build a network: {error}") from None
    _load_weights(net, ckpt["model"], path)
    with torch.no_grad():
        for tensor in net.state_dict().values():
            if tensor.is_floating_point():
                tensor[tensor.abs() < torch.finfo(tensor.dtype).tiny] = 0.0
    return net.eval(), config


def _load_weights(net: StablePoseNet, state: dict, path: Path) -> None:
    """``net.load_state_dict(state)``, or a ValueError naming the checkpoint when its
    weights do not fit the network its configuration builds (a file made by another layout
    of the network)."""
    try:
        net.load_state_dict(state)
    except RuntimeError as error:
        mismatches = "; ".join(line.strip() for line in str(error).splitlines()[1:])
        raise ValueError(f"{path}: its weights do not fit the network this version of "
                         f"stablepose builds from its configuration (made by another layout "
                         f"of StablePoseNet); train a new run (another --out folder) with "
                         f"this version. {mismatches}") from None


def load_model(path, map_location="cpu") -> StablePoseNet:
    """The trained network of a run folder or checkpoint file (see :func:`load_run`)."""
    return load_run(path, map_location)[0]
