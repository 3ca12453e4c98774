"""Rotation diagnostics on the tiny dataset: errors on prepared crops and the object-head probe."""

from __future__ import annotations

import numpy as np
import pytest

from stablepose.data.generate import TRAIN_SPLIT
from stablepose.experiments import patch_dof_errors
from stablepose.geometry import rotation_angle
from stablepose.inference import StablePoseEstimator
from stablepose.prepare import PreparedDataset, PrepareSettings, prepare_dataset
from stablepose.recipe import (
    ProbeConfig,
    nearest_view_errors,
    patch_head_errors,
    probe_object_head,
    record_errors,
)

pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _dataset(tiny_run, tiny_dataset):
    estimator = StablePoseEstimator(tiny_run)
    root = prepare_dataset(tiny_dataset, TRAIN_SPLIT,
                           PrepareSettings(**estimator.config.prepare_settings_kwargs()))
    return estimator, PreparedDataset(root, estimator.config.profile, estimator.config.seed)


def test_estimate_prepared_does_not_depend_on_the_batch(tiny_run, tiny_dataset):
    estimator, ds = _dataset(tiny_run, tiny_dataset)
    samples = [ds[i] for i in range(6)]
    together = estimator.estimate_prepared(samples)
    for s, est in zip(samples, together, strict=True):
        alone = estimator.estimate_prepared([s])[0]
        np.testing.assert_allclose(est.T_m2c, alone.T_m2c, atol=1e-5)
        assert est.route == alone.route
        expected = ("object fallback" if s.n_patches < 3 else
                    "context fallback" if len(s.groups) == 0 else "stable groups")
        assert est.route == expected
    assert estimator.estimate_prepared([]) == []


def test_record_errors_score_each_crop_against_its_truth(tiny_run, tiny_dataset):
    estimator, ds = _dataset(tiny_run, tiny_dataset)
    errors = record_errors(tiny_run, tiny_dataset, TRAIN_SPLIT, keys=ds.keys[:8], batch_size=3)
    assert len(errors.obj_id) == 8
    assert set(errors.symmetry) <= {"none", "discrete", "continuous"}
    assert ((errors.rotation_deg >= 0) & (errors.rotation_deg <= 180)).all()
    # An asymmetric crop's error is the plain angle between the estimate and the truth.
    estimates = estimator.estimate_prepared([ds[i] for i in range(8)])
    for i, est in enumerate(estimates):
        if errors.symmetry[i] == "none":
            angle = np.degrees(rotation_angle(est.T_m2c[:3, :3], ds[i].T_m2c[:3, :3]))
            assert errors.rotation_deg[i] == pytest.approx(angle, abs=1e-6)
    summary = errors.summary()
    assert summary["n"] == 8 and 0 <= summary["adi_recall"] <= 1
    assert summary["median_rotation_deg"] == pytest.approx(np.median(errors.rotation_deg))
    with pytest.raises(ValueError, match="no crop"):
        record_errors(tiny_run, tiny_dataset, TRAIN_SPLIT, keys=[])


def test_patch_head_errors_measure_each_patch_and_say_which_are_turned_over(tiny_run,
                                                                            tiny_dataset):
    estimator, ds = _dataset(tiny_run, tiny_dataset)
    keys = ds.keys[:10]
    result = patch_head_errors(tiny_run, tiny_dataset, TRAIN_SPLIT, keys=keys, batch_size=4)
    samples = [ds[i] for i in range(10)]
    expected, turned = [], []
    for s, est in zip(samples, estimator.estimate_prepared(samples), strict=True):
        if s.sym_class != 0:
            continue
        for T, c, d in zip(est.patch_poses, est.patch_centers, est.patch_dirs, strict=True):
            e = patch_dof_errors(T, s.T_m2c, c, d)
            expected.append(np.abs(np.r_[e[:3] * 1e3, np.degrees(e[3:])]))
            normal_by_head, normal_by_truth = T[:3, :3].T @ d, s.T_m2c[:3, :3].T @ d
            turned.append(float(normal_by_head @ normal_by_truth) < 0)
    assert len(expected) > 0 and result.errors.shape == (len(expected), 6)
    np.testing.assert_allclose(result.errors, expected, atol=1e-6)
    np.testing.assert_array_equal(result.turned_over, turned)
    # The guess turns each patch about its own centre: right centre, a random turn.
    assert np.abs(result.guess_errors[:, :3]).max() < 1e-6
    assert result.guess_errors[:, 3:].max() > 10
    summary = result.summary()
    assert set(summary) <= {"plane", "cylinder"} and sum(e["n"] for e in summary.values()) \
        == len(expected)
    for entry in summary.values():
        assert np.isnan(entry["guess_all"]["ratio_translation"])
        assert entry["head_all"]["n"] == entry["n"] >= entry["head_not_turned"]["n"]
    with pytest.raises(ValueError, match="no patch"):
        patch_head_errors(tiny_run, tiny_dataset, TRAIN_SPLIT, keys=keys, obj_ids=(999,))


def test_probe_is_seeded_and_refuses_symmetric_objects(tiny_dataset):
    root = prepare_dataset(tiny_dataset, TRAIN_SPLIT, PrepareSettings(
        profile="cpu", max_groups=16, max_patches=12))
    ds = PreparedDataset(root, "cpu")
    by_class = {}
    for i in range(len(ds)):
        by_class.setdefault(ds.record(i).sym_class, []).append(ds.record(i).obj_id)
    asymmetric = tuple(sorted(set(by_class[0])))
    config = ProbeConfig(obj_ids=asymmetric, n_train=4, n_val=2, steps=4, batch_size=2,
                         eval_every=2, n_eval=4, profile="tiny")
    first, again = probe_object_head(tiny_dataset, config), probe_object_head(tiny_dataset, config)
    assert first.steps == [2, 4]
    assert first.train_rotation_deg == again.train_rotation_deg
    assert first.val_rotation_deg == again.val_rotation_deg
    assert all(0 <= x <= 180 for x in first.train_rotation_deg + first.val_rotation_deg)
    turned = probe_object_head(tiny_dataset, ProbeConfig(**{**vars(config),
                                                            "augment_rotation": True}))
    assert turned.train_rotation_deg != first.train_rotation_deg
    nearest = nearest_view_errors(tiny_dataset, config)
    assert nearest.shape == (2,) and ((nearest >= 0) & (nearest <= 180)).all()
    symmetric = next(k for k in by_class if k != 0)
    with pytest.raises(ValueError, match="asymmetric"):
        probe_object_head(tiny_dataset, ProbeConfig(obj_ids=(by_class[symmetric][0],)))
    with pytest.raises(ValueError, match="n_train"):
        probe_object_head(tiny_dataset, ProbeConfig(obj_ids=asymmetric, n_train=1000))


def test_run_keys_are_the_crops_the_run_trained_and_validated_on(tiny_run, tiny_dataset):
    import json

    from stablepose.recipe import run_keys

    train_keys, val_keys = run_keys(tiny_run, tiny_dataset)
    assert train_keys and val_keys and not set(train_keys) & set(val_keys)
    config = json.loads((tiny_run / "config.json").read_text())
    n_val = round(config["val_fraction"] * (len(train_keys) + len(val_keys)))
    assert len(val_keys) == max(1, n_val)
