"""Training-data preparation on a tiny generated dataset: records, resampling, cache, collate."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
import torch

from stablepose.data import shapes
from stablepose.data.bop import BopDataset
from stablepose.data.generate import TRAIN_SPLIT, generate
from stablepose.data.samples import samples_from_frame
from stablepose.data.symmetry import symmetry_transforms
from stablepose.geometry import make_transform
from stablepose.losses import PATCH_PLANE, point_to_plane
from stablepose.model import SYM_CONTINUOUS, SYM_DISCRETE, StablePoseNet, get_profile
from stablepose.prepare import (
    PreparedDataset,
    PrepareSettings,
    collate,
    continuous_axis,
    prepare_dataset,
    prepare_sample,
    sample_rng,
)
from tests.conftest import assert_close

PROFILE = get_profile("tiny")
SETTINGS = PrepareSettings(profile="tiny", max_groups=8, max_patches=8)


FLIP_PARTS = {"stepped_cylinder", "tube", "pulley"}


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    generate(root, preset="tiny", seed=0, progress=False)
    return root


@pytest.fixture(scope="module")
def cache(data_dir):
    return prepare_dataset(data_dir, TRAIN_SPLIT, SETTINGS)


def test_records_and_items_have_profile_sizes(cache):
    ds = PreparedDataset(cache, "tiny", seed=0)
    assert len(ds) > 10
    n_groups = 0
    for i in range(len(ds)):
        s = ds[i]
        P = s.n_patches
        assert s.patch_points.shape == (P, PROFILE.n_patch_points, 3)
        assert s.loss_points.shape == (P, PROFILE.n_loss_points, 3)
        assert s.object_points.shape == (PROFILE.n_object_points, 3)
        assert s.model_points.shape == (PROFILE.n_model_points, 3)
        assert s.symmetries.shape == (s.n_poses, 4, 4) and np.allclose(s.symmetries[0], np.eye(4))
        assert P <= SETTINGS.max_patches and len(s.groups) <= SETTINGS.max_groups
        assert s.groups.shape[1] == 3 and np.all(np.diff(s.groups, axis=1) > 0)
        assert np.all(s.groups < max(P, 1)) and np.all(np.diff(s.group_scores) <= 0)
        assert np.all(s.group_scores > 0.5)                     # the stability threshold
        assert_close(np.linalg.norm(s.patch_dir, axis=1), np.ones(P), atol=1e-9)
        if s.sym_class == SYM_CONTINUOUS:
            assert s.n_poses == 1
            assert_close(s.axis_dir, [0, 0, 1], atol=1e-9)      # the built-in parts' axis
            assert_close(s.axis_point, [0, 0, 0], atol=1e-9)
            # Parts with an end-over-end flip make the axis' sign meaningless.
            assert s.axis_flip == (shapes.PART_NAMES[s.obj_id - 1] in FLIP_PARTS)
        else:
            assert not s.axis_flip
        n_groups += len(s.groups)
    assert n_groups > 0


def test_patch_targets_are_the_observed_fit(cache):
    """At the true pose the point-to-plane loss is the fit residual: millimetres, not zero."""
    ds = PreparedDataset(cache, "tiny")
    samples = [ds[i] for i in range(len(ds))]
    batch, targets = collate(samples)
    plane = batch.patch_mask & (targets.patch_kind == PATCH_PLANE)
    loss = point_to_plane(targets.R[:, None], targets.t[:, None], targets.R[:, None],
                          targets.t[:, None], targets.patch_points, targets.patch_point,
                          targets.patch_dir)
    assert plane.sum() > 5
    assert float(loss[plane].max()) < 0.005
    # ... and a wrong pose (5 mm along the plane normal) adds about 5 mm.
    shifted = targets.t[:, None] + 0.005 * targets.patch_dir
    moved = point_to_plane(targets.R[:, None], shifted, targets.R[:, None], targets.t[:, None],
                           targets.patch_points, targets.patch_point, targets.patch_dir)
    assert float((moved - loss)[plane].min()) > 0.003


def test_draws_depend_on_seed_sample_and_epoch_only(cache):
    ds = PreparedDataset(cache, "tiny", seed=3)
    i = next(i for i in range(len(ds)) if ds[i].n_patches > 0)
    a = ds[i]
    ds.set_epoch(1)
    b = ds[i]
    other = PreparedDataset(cache, "tiny", seed=3)
    other.set_epoch(1)
    np.testing.assert_array_equal(other[i].patch_points, b.patch_points)
    assert not np.array_equal(a.patch_points, b.patch_points)
    np.testing.assert_array_equal(a.groups, b.groups)           # the record is fixed
    # Resampling draws points of the record's pools, with repetition only when needed.
    record = ds.record(i)
    pool = record.patch_pool[record.patch_start[0]:record.patch_start[1]]
    assert {tuple(p) for p in b.patch_points[0]} <= {tuple(p) for p in pool}
    if len(pool) >= PROFILE.n_patch_points:
        assert len(np.unique(b.patch_points[0], axis=0)) == PROFILE.n_patch_points


def test_kept_records_give_the_items_of_reread_files(cache):
    kept = PreparedDataset(cache, "tiny", seed=1)
    reread = PreparedDataset(cache, "tiny", seed=1, keep_records=False)
    for epoch in (0, 1):                                        # the second epoch: from memory
        kept.set_epoch(epoch)
        reread.set_epoch(epoch)
        for i in range(len(kept)):
            a, b = kept[i], reread[i]
            for name in ("patch_points", "loss_points", "object_points", "groups", "T_m2c"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name),
                                              err_msg=name)
    assert kept.record(0) is kept.record(0) and reread.record(0) is not reread.record(0)


def test_prepare_sample_matches_the_cached_item(data_dir, cache):
    ds = PreparedDataset(cache, "tiny", seed=0)
    ds.set_epoch(2)
    scene, im, gt = ds.keys[0]
    sample = next(s for s in samples_from_frame(BopDataset(data_dir, TRAIN_SPLIT), scene, im)
                  if s.gt_index == gt)
    mine = prepare_sample(sample, "tiny", max_groups=8, max_patches=8, seed=0, epoch=2)
    item = ds[0]
    for name in ("patch_points", "loss_points", "object_points", "groups", "patch_point",
                 "model_points", "T_m2c"):
        np.testing.assert_array_equal(getattr(mine, name), getattr(item, name), err_msg=name)
    # Other group sizes are prepared too (the network takes 3).
    pairs = prepare_sample(sample, "tiny", group_size=2, strategy="distance", seed=0)
    assert pairs.groups.shape[1] == 2


def test_cache_is_reused_keyed_and_resumable(data_dir, cache):
    files = sorted(cache.glob("*/*.npz"))
    stamps = [f.stat().st_mtime_ns for f in files]
    top = {name: (cache / name).stat() for name in ("frames.json", "settings.json")}
    assert prepare_dataset(data_dir, TRAIN_SPLIT, SETTINGS) == cache
    assert [f.stat().st_mtime_ns for f in files] == stamps
    # A complete cache is left as it is: its manifest never goes missing under a reader (a
    # second training on the same data checking the cache while the first reads it).
    for name, stat in top.items():
        assert (cache / name).stat().st_ino == stat.st_ino
        assert (cache / name).stat().st_mtime_ns == stat.st_mtime_ns
    settings = json.loads((cache / "settings.json").read_text())
    assert settings["settings"]["profile"] == "tiny"
    other = PrepareSettings(profile="tiny", max_groups=8, max_patches=8, strategy="size")
    assert prepare_dataset(data_dir, TRAIN_SPLIT, other, progress=False) != cache
    # A frame without its index (a killed run) is prepared again.
    index = sorted(cache.glob("*/*.json"))[0]
    kept = json.loads(index.read_text())["kept"]
    index.unlink()
    prepare_dataset(data_dir, TRAIN_SPLIT, SETTINGS)
    assert json.loads(index.read_text())["kept"] == kept


def test_cache_follows_edits_and_removals_of_the_dataset(data_dir, cache, tmp_path,
                                                         monkeypatch):
    root = tmp_path / "data"
    shutil.copytree(data_dir, root)
    first = prepare_dataset(root, TRAIN_SPLIT, SETTINGS)
    keys = PreparedDataset(first, "tiny").keys
    scene, im, gt = keys[0]

    def indices():
        return {f.relative_to(first): f.read_text() for f in first.glob("*/*.json")}

    before = indices()
    # Move one object by 5 mm in scene_gt.json: only its frame is prepared again.
    gt_path = root / TRAIN_SPLIT / f"{scene:06d}" / "scene_gt.json"
    annotations = json.loads(gt_path.read_text())
    annotations[str(im)][gt]["cam_t_m2c"][0] += 5.0
    gt_path.write_text(json.dumps(annotations))
    # A re-preparation killed half-way leaves no folder that passes for a complete cache.
    import stablepose.prepare as prepare_module

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(prepare_module, "samples_from_frame", killed)
    with pytest.raises(KeyboardInterrupt):
        prepare_dataset(root, TRAIN_SPLIT, SETTINGS)
    with pytest.raises(FileNotFoundError, match="not a complete prepared cache"):
        PreparedDataset(first, "tiny")
    monkeypatch.undo()
    assert prepare_dataset(root, TRAIN_SPLIT, SETTINGS) == first
    after = indices()
    edited = [index for index in before if before[index] != after[index]]
    assert [str(index) for index in edited] == [f"{scene:06d}/{im:06d}.json"]
    moved = PreparedDataset(first, "tiny").record(0).T_m2c[0, 3]
    assert_close(moved - PreparedDataset(cache, "tiny").record(0).T_m2c[0, 3], 0.005,
                 atol=1e-9, what="edited translation")
    # Remove a scene: its samples are no longer served.
    last = keys[-1][0]
    assert last != scene
    shutil.rmtree(root / TRAIN_SPLIT / f"{last:06d}")
    prepare_dataset(root, TRAIN_SPLIT, SETTINGS)
    served = PreparedDataset(first, "tiny").keys
    assert served == [k for k in keys if k[0] != last]


def test_collate_pads_and_the_network_runs(cache, torch_one_thread):
    ds = PreparedDataset(cache, "tiny")
    samples = [ds[i] for i in range(len(ds))]
    batch, targets = collate(samples)                           # PatchBatch validates itself
    B = len(samples)
    P = max(s.n_patches for s in samples)
    G = max(len(s.groups) for s in samples)
    assert batch.patch_points.shape == (B, P, PROFILE.n_patch_points, 3)
    assert batch.groups.shape == (B, max(G, 1), 3) and batch.patch_points.dtype == torch.float32
    assert batch.patch_mask.sum().item() == sum(s.n_patches for s in samples)
    assert batch.group_mask.sum().item() == sum(len(s.groups) for s in samples)
    H = max(s.n_poses for s in samples)
    assert targets.symmetries.shape == (B, H, 4, 4)
    targets.check(batch)
    b = next(b for b, s in enumerate(samples) if s.sym_class == SYM_DISCRETE and s.n_poses < H)
    n = samples[b].n_poses
    assert torch.equal(targets.symmetries[b, n:], torch.eye(4).expand(H - n, 4, 4))
    profile = get_profile("tiny", max_symmetries=H - 1)
    torch.manual_seed(0)
    out = StablePoseNet(profile).eval()(batch)
    assert out.group_quat.shape[:2] == (B, max(G, 1))
    # A lone object with no patch still collates, with one masked patch and group row.
    empty = next((s for s in samples if s.n_patches == 0), None)
    if empty is not None:
        lone, _ = collate([empty])
        assert lone.patch_mask.shape == (1, 1) and not lone.patch_mask.any()


def test_continuous_axis_and_bad_input():
    offset = np.array([0.01, 0.02, 0.0])
    S = symmetry_transforms({"symmetries_continuous": [{"axis": np.array([0.0, 0.0, -1.0]),
                                                        "offset": offset}]})
    point, direction = continuous_axis(S)
    assert_close(direction, [0, 0, -1], atol=1e-12)
    assert_close(point, offset, atol=1e-12)
    S2 = symmetry_transforms({
        "symmetries_discrete": [make_transform(np.diag([1.0, -1, -1]), np.zeros(3))],
        "symmetries_continuous": [{"axis": np.array([0.0, 0, 1]), "offset": np.zeros(3)}]})
    assert_close(continuous_axis(S2)[1], [0, 0, 1], atol=1e-12)
    with pytest.raises(ValueError, match="samples"):
        collate([])
    with pytest.raises(ValueError, match="strategy"):
        PrepareSettings(profile="tiny", strategy="biggest")
    with pytest.raises(ValueError, match="group_size"):
        PrepareSettings(profile="tiny", group_size=4)
    with pytest.raises(ValueError, match="profile"):
        PrepareSettings(profile="huge")
    assert sample_rng(0, (1, 2, 3), None).random() != sample_rng(0, (1, 2, 3), 0).random()


def test_truncated_record_is_named_and_rebuilt(data_dir, cache):
    """A record cut short (full disk, crash) names its file, and preparing again rebuilds it
    instead of failing the same way on every rerun."""
    ds = PreparedDataset(cache, PROFILE)
    path = cache / f"{ds.keys[0][0]:06d}" / f"{ds.keys[0][1]:06d}_{ds.keys[0][2]:06d}.npz"
    whole = path.read_bytes()
    path.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": not a readable prepared "
                                                                "record"):
        ds.record(0)
    assert prepare_dataset(data_dir, TRAIN_SPLIT, SETTINGS) == cache
    assert path.read_bytes() == whole
    assert ds.record(0).ids == ds.keys[0]


def test_rotation_augmentation_turns_points_patch_fits_and_pose_together(cache):
    plain = PreparedDataset(cache, "tiny", seed=0)
    turned = PreparedDataset(cache, "tiny", seed=0, rotate=True)
    i = next(i for i in range(len(plain)) if plain[i].n_patches >= 2)
    a, b = plain[i], turned[i]
    # The same point draws (the angle is drawn after them), then the turn.
    assert not np.allclose(a.object_points, b.object_points, atol=1e-4)
    centre = a.object_points.astype(float).mean(axis=0)
    assert_close(b.object_points.astype(float).mean(axis=0), centre, atol=1e-6)
    # One rigid motion for everything: pairwise distances kept, and the pose moves the model
    # points exactly as the observed points moved.
    T = b.T_m2c @ np.linalg.inv(a.T_m2c)
    moved = a.object_points.astype(float) @ T[:3, :3].T + T[:3, 3]
    assert_close(moved, b.object_points, atol=1e-6)
    assert_close(a.patch_points.astype(float) @ T[:3, :3].T + T[:3, 3], b.patch_points,
                 atol=1e-6)
    assert_close(a.patch_dir @ T[:3, :3].T, b.patch_dir, atol=1e-12)
    # The turn is about the ray through the centre: the ray's direction is fixed.
    ray = centre / np.linalg.norm(centre)
    assert_close(T[:3, :3] @ ray, ray, atol=1e-12)
    # So the patch losses of the truth are unchanged (each patch stays on its fitted plane).
    def plane_losses_at_truth(sample):
        _, targets = collate([sample])
        R, t = targets.R[:, None], targets.t[:, None]
        loss = point_to_plane(R, t, R, t, targets.patch_points, targets.patch_point,
                              targets.patch_dir)[0]
        return loss[targets.patch_kind[0] == PATCH_PLANE]

    assert len(plane_losses_at_truth(a)) > 0
    assert_close(plane_losses_at_truth(b), plane_losses_at_truth(a), atol=1e-6)
    # Deterministic per (seed, sample, epoch), and a new angle every epoch.
    np.testing.assert_array_equal(PreparedDataset(cache, "tiny", seed=0, rotate=True)[i]
                                  .object_points, b.object_points)
    turned.set_epoch(1)
    plain.set_epoch(1)
    T1 = turned[i].T_m2c @ np.linalg.inv(plain[i].T_m2c)
    assert not np.allclose(T1[:3, :3], T[:3, :3], atol=1e-3)
