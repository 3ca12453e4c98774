"""Training on a tiny generated dataset: exact resume, checkpoints, ablations, torchrun."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import pytest
import torch

import stablepose.train as train_module
from stablepose import cli
from stablepose.model import StablePoseNet
from stablepose.prepare import PreparedDataset, PrepareSettings, collate, prepare_dataset
from stablepose.train import METRIC_COLUMNS, TrainConfig, default_config, load_model, train

EPOCHS = 12  # the tiny profile's default


@pytest.fixture(scope="module")
def data_dir(tiny_dataset):
    return tiny_dataset


def _rows(run_dir):
    with open(run_dir / "metrics.csv") as f:
        return [{k: float(v) for k, v in row.items() if k != "seconds"}
                for row in csv.DictReader(f)]


def _cache(data_dir, config):
    """The prepared cache a configuration trains from (the session's dataset holds caches of
    other group sizes and strategies too)."""
    return prepare_dataset(data_dir, config.split,
                           PrepareSettings(**config.prepare_settings_kwargs()))


@pytest.fixture(scope="module")
def baseline(data_dir, tmp_path_factory):
    """The tiny profile's default run, uninterrupted."""
    run = tmp_path_factory.mktemp("runs") / "baseline"
    summary = train(data_dir, run, default_config("tiny"), progress=False)
    return run, summary


def test_run_folder_and_validation_loss_goes_down(baseline):
    run, summary = baseline
    rows = _rows(run)
    assert [r["epoch"] for r in rows] == list(range(1, EPOCHS + 1))
    assert list(csv.DictReader(open(run / "metrics.csv")).fieldnames) == list(METRIC_COLUMNS)
    assert rows[0]["warmup"] == 1 and rows[0]["train_group"] == 0.0 and rows[1]["warmup"] == 0
    val = [r["val_loss"] for r in rows]
    assert val[-1] < val[0] and min(val[-3:]) < 0.97 * val[0], val
    assert rows[1]["lr"] == 1e-3 and rows[2]["lr"] == pytest.approx(0.9e-3)   # step 2, x 0.9
    assert summary["epochs"] == EPOCHS and summary["n_val"] >= 1
    config = json.loads((run / "config.json").read_text())
    assert config["profile"] == "tiny" and config["max_symmetries"] >= 7


def test_checkpoints_load_with_weights_only(baseline, data_dir):
    run, summary = baseline
    last = torch.load(run / "last.pt", weights_only=True)
    best = torch.load(run / "best.pt", weights_only=True)
    assert last["epoch"] == EPOCHS and best["epoch"] == summary["best_epoch"] > 1
    assert best["best_val"] == pytest.approx(min(r["val_loss"] for r in _rows(run)[1:]))
    net = load_model(run)
    assert isinstance(net, StablePoseNet) and not net.training
    ds = PreparedDataset(_cache(data_dir, default_config("tiny")), "tiny")
    batch, _ = collate([ds[i] for i in range(4)])
    with torch.no_grad():
        a, b = net(batch), load_model(run / "best.pt")(batch)
    torch.testing.assert_close(a.group_t, b.group_t)


def test_subnormal_weights_are_zero_after_loading(baseline, data_dir, tmp_path):
    """Weight decay leaves weights below float32's smallest normal number on outputs without
    gradient; they are slow on a CPU and change nothing, so load_run zeroes them."""
    run, _ = baseline
    ckpt = torch.load(run / "best.pt", weights_only=True)
    ckpt["model"]["object_pose.mlp.4.weight"][:, :5] = 0.0
    torch.save(ckpt, tmp_path / "zero.pt")
    ckpt["model"]["object_pose.mlp.4.weight"][:, :5] = 1e-40          # subnormal in float32
    torch.save(ckpt, tmp_path / "subnormal.pt")
    net = load_model(tmp_path / "subnormal.pt")
    tiny = torch.finfo(torch.float32).tiny
    assert all(not ((v != 0) & (v.abs() < tiny)).any() for v in net.state_dict().values()
               if v.is_floating_point())
    ds = PreparedDataset(_cache(data_dir, default_config("tiny")), "tiny")
    batch, _ = collate([ds[i] for i in range(4)])
    with torch.no_grad():
        torch.testing.assert_close(net(batch).object_t,
                                   load_model(tmp_path / "zero.pt")(batch).object_t, rtol=0, atol=0)


def test_max_samples_must_be_positive():
    with pytest.raises(ValueError, match="max_samples"):
        TrainConfig(max_samples=-5)


def test_unreadable_checkpoints_are_refused_clearly(baseline, data_dir, tmp_path):
    run, _ = baseline
    whole = (run / "best.pt").read_bytes()
    cases = {"truncated.pt": whole[: len(whole) // 2], "empty.pt": b"", "text.pt": b"weights"}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ValueError, match=f"{name}: not a readable checkpoint"):
            load_model(tmp_path / name)
    torch.save({"model": {}}, tmp_path / "no_config.pt")
    with pytest.raises(ValueError, match="no_config.pt: not a `stablepose train` checkpoint.*"
                                         "'config'"):
        load_model(tmp_path / "no_config.pt")
    ckpt = torch.load(run / "best.pt", weights_only=True)
    ckpt["config"]["profile"] = "huge"
    torch.save(ckpt, tmp_path / "huge.pt")
    with pytest.raises(ValueError, match="huge.pt: its configuration does not build"):
        load_model(tmp_path / "huge.pt")
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(ValueError, match="list.pt: not a `stablepose train` checkpoint"):
        load_model(tmp_path / "list.pt")
    # Resuming from a truncated last.pt says which file is broken.
    broken = tmp_path / "broken_run"
    broken.mkdir()
    (broken / "last.pt").write_bytes(whole[:1000])
    with pytest.raises(ValueError, match="last.pt: not a readable checkpoint"):
        train(data_dir, broken, default_config("tiny"), resume=True, progress=False)


def test_checkpoint_of_another_network_layout_is_refused_clearly(baseline, tmp_path):
    run, _ = baseline
    ckpt = torch.load(run / "best.pt", weights_only=True)
    weight = ckpt["model"]["context_pose.mlp.0.weight"]
    ckpt["model"]["context_pose.mlp.0.weight"] = weight[:, : weight.shape[1] // 2].clone()
    torch.save(ckpt, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="do not fit the network.*context_pose"):
        load_model(tmp_path / "old.pt")


def test_killed_run_resumes_to_the_same_losses(baseline, data_dir, tmp_path, monkeypatch):
    run = tmp_path / "killed"
    config = default_config("tiny")
    calls = {"n": 0}
    real_loss = train_module.stablepose_loss

    def dies_in_epoch_7(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 7 * 6 + 3:      # 5 train + 2 val batches per epoch: mid epoch 7
            raise KeyboardInterrupt
        return real_loss(*args, **kwargs)

    monkeypatch.setattr(train_module, "stablepose_loss", dies_in_epoch_7)
    with pytest.raises(KeyboardInterrupt):
        train(data_dir, run, config, progress=False)
    monkeypatch.setattr(train_module, "stablepose_loss", real_loss)
    assert torch.load(run / "last.pt", weights_only=True)["epoch"] == 6
    assert len(_rows(run)) == 6
    with pytest.raises(ValueError, match="already holds a run"):
        train(data_dir, run, config, progress=False)
    with pytest.raises(ValueError, match="other settings"):
        train(data_dir, run, default_config("tiny", lr=1e-4), resume=True, progress=False)
    train(data_dir, run, config, resume=True, progress=False)
    assert _rows(run) == _rows(baseline[0])


def test_ablation_flags_change_the_losses(baseline, data_dir, tmp_path):
    full = _rows(baseline[0])[1]                       # epoch 2: the first with every loss
    for name, overrides in [("best", dict(symmetric="best")), ("nocontext", dict(context=False)),
                            ("nopatch", dict(patch_losses=False))]:
        run = tmp_path / name
        train(data_dir, run, default_config("tiny", epochs=2, **overrides), progress=False)
        rows = _rows(run)
        assert rows[1]["train_loss"] != pytest.approx(full["train_loss"], rel=1e-4), name
        assert rows[1]["val_loss"] != pytest.approx(full["val_loss"], rel=1e-4), name
        if name == "nopatch":                           # no warm-up, no patch term trained
            assert rows[0]["warmup"] == 0
            assert rows[1]["train_loss"] == pytest.approx(
                rows[1]["train_group"] + rows[1]["train_context"] + rows[1]["train_object"])
        if name == "nocontext":                         # the switch comes back with the model
            assert not load_model(run).use_context


def test_cli_and_bad_config(data_dir, tmp_path, capsys):
    run = tmp_path / "cli"
    args = ["train", "--data", str(data_dir), "--out", str(run), "--profile", "tiny",
            "--epochs", "1", "--quiet", "--backprop", "best", "--seed", "1"]
    assert cli.main(args) == 0
    assert json.loads((run / "config.json").read_text())["symmetric"] == "best"
    assert cli.main(args) == 2                          # an existing run without --resume
    assert "--resume" in capsys.readouterr().err
    # The k-patch ablation: pairs instead of triplets, end to end.
    assert cli.main(["train", "--data", str(data_dir), "--out", str(tmp_path / "k2"),
                     "--profile", "tiny", "--epochs", "1", "--group-size", "2", "--quiet"]) == 0
    assert load_model(tmp_path / "k2").group_size == 2
    # --network replaces the profile's network only: the cpu network under tiny's schedule.
    assert cli.main(["train", "--data", str(data_dir), "--out", str(tmp_path / "wide"),
                     "--profile", "tiny", "--network", "cpu", "--epochs", "1", "--quiet"]) == 0
    wide = json.loads((tmp_path / "wide" / "config.json").read_text())
    assert wide["profile"] == "cpu" and wide["batch_size"] == default_config("tiny").batch_size
    assert load_model(tmp_path / "wide").profile.name == "cpu"
    with pytest.raises(ValueError, match="1, 2, 3 or 5"):
        TrainConfig(profile="tiny", group_size=4)
    with pytest.raises(ValueError, match="symmetric"):
        default_config("tiny", symmetric="first")
    with pytest.raises(ValueError, match="profile"):
        default_config("huge")


def test_two_processes_with_torchrun(data_dir, tmp_path):
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone",
         "--nproc_per_node", "2", "-m", "stablepose.cli", "train", "--data", str(data_dir),
         "--out", str(run), "--profile", "tiny", "--epochs", "2", "--quiet"],
        capture_output=True, text=True, env=env, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = _rows(run)
    assert [r["epoch"] for r in rows] == [1, 2]
    assert all(r["train_loss"] > 0 and r["val_loss"] > 0 for r in rows)
    ckpt = torch.load(run / "last.pt", weights_only=True)
    assert ckpt["epoch"] == 2 and not any(k.startswith("module.") for k in ckpt["model"])
    assert isinstance(load_model(run), StablePoseNet)


def test_pointnet2_baseline_trains_the_object_head_only(data_dir, tmp_path):
    from stablepose.inference import StablePoseEstimator

    run = tmp_path / "pn2"
    train(data_dir, run, default_config("tiny", epochs=2, method="pointnet2"), progress=False)
    rows = _rows(run)
    assert all(r["warmup"] == 0 for r in rows)
    assert rows[-1]["train_loss"] == pytest.approx(rows[-1]["train_object"])
    assert StablePoseEstimator(run).config.method == "pointnet2"
    with pytest.raises(ValueError, match="method"):
        default_config("tiny", method="ppf")


# -- hostile input (issue 22) ----------------------------------------------------------

def test_refuses_a_folder_that_is_not_a_run(data_dir, tmp_path):
    """The user's own config.json and metrics.csv must not be overwritten."""
    out = tmp_path / "mine"
    out.mkdir()
    (out / "config.json").write_text('{"my": "settings"}')
    (out / "metrics.csv").write_text("my,numbers\n1,2\n")
    with pytest.raises(ValueError, match="the folder holds files but is not a run folder"):
        train(data_dir, out, default_config("tiny", epochs=1), progress=False)
    assert (out / "config.json").read_text() == '{"my": "settings"}'
    assert (out / "metrics.csv").read_text() == "my,numbers\n1,2\n"


def test_a_run_killed_in_its_first_epoch_starts_again(data_dir, tmp_path):
    """config.json of the kit but no last.pt yet: the kit's own folder, trained afresh."""
    from dataclasses import asdict

    out = tmp_path / "killed_early"
    out.mkdir()
    (out / "config.json").write_text(json.dumps(asdict(default_config("tiny", epochs=1))))
    assert train(data_dir, out, default_config("tiny", epochs=1), progress=False)["epochs"] == 1


def test_resume_checks_the_configuration_before_building_the_cache(baseline, data_dir, tmp_path,
                                                                   monkeypatch):
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes((baseline[0] / "last.pt").read_bytes())

    def no_cache(*args, **kwargs):
        raise AssertionError("the data cache was built before the configuration was checked")

    monkeypatch.setattr(train_module, "prepare_dataset", no_cache)
    with pytest.raises(ValueError, match=r"other settings .*'seed': \(0, 1\)"):
        train(data_dir, run, default_config("tiny", seed=1), resume=True, progress=False)


def test_resume_refuses_fewer_epochs_than_done(baseline, data_dir, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    for name in ("last.pt", "config.json", "metrics.csv"):
        (run / name).write_bytes((baseline[0] / name).read_bytes())
    with pytest.raises(ValueError, match=f"already trained {EPOCHS} epochs.*--epochs >= "
                                         f"{EPOCHS}"):
        train(data_dir, run, default_config("tiny", epochs=5), resume=True, progress=False)
    assert json.loads((run / "config.json").read_text())["epochs"] == EPOCHS
    # The same number of epochs is a finished run: nothing to do, nothing rewritten wrongly.
    summary = train(data_dir, run, default_config("tiny"), resume=True, progress=False)
    assert summary["epochs"] == EPOCHS
    assert json.loads((run / "config.json").read_text())["epochs"] == EPOCHS


def test_checkpoint_whose_config_is_not_a_dict_is_refused(baseline, tmp_path):
    ckpt = torch.load(baseline[0] / "best.pt", weights_only=True)
    ckpt["config"] = "tiny"
    torch.save(ckpt, tmp_path / "string_config.pt")
    with pytest.raises(ValueError, match=r"string_config\.pt: not a `stablepose train` "
                                         r"checkpoint \(its 'config' is a str"):
        load_model(tmp_path / "string_config.pt")


def test_recipe_options_train_load_and_resume_older_runs(baseline, data_dir, tmp_path):
    """The kit's rotation and patch-loss options change the losses, are rebuilt by
    load_run, and a run saved before they existed (its config.json without them) still
    resumes and loads."""
    full = _rows(baseline[0])[1]
    for name, overrides in [("sixd", dict(rotation="6d")), ("scaled", dict(coord_scale=10.0)),
                            ("turned", dict(augment_rotation=True)),
                            ("rms", dict(patch_distance="rms")),
                            ("side", dict(patch_side_weight=0.01))]:
        run = tmp_path / name
        train(data_dir, run, default_config("tiny", epochs=2, **overrides), progress=False)
        rows = _rows(run)
        assert rows[1]["train_loss"] != pytest.approx(full["train_loss"], rel=1e-4), name
        net, config = train_module.load_run(run)
        assert (config.rotation, config.coord_scale) == (net.rotation, net.encoder.coord_scale)
        assert config.patch_distance == overrides.get("patch_distance", "abs")
    assert load_model(tmp_path / "sixd").group_pose.rotation == "6d"
    with pytest.raises(ValueError, match="rotation"):
        default_config("tiny", rotation="euler")
    with pytest.raises(ValueError, match="coord_scale"):
        default_config("tiny", coord_scale=0.0)
    with pytest.raises(ValueError, match="patch_distance"):
        default_config("tiny", patch_distance="squared")
    with pytest.raises(ValueError, match="patch_side_weight"):
        default_config("tiny", patch_side_weight=-1.0)
    # An older run: the options absent from its saved configuration.
    run = tmp_path / "older"
    train(data_dir, run, default_config("tiny", epochs=1), progress=False)
    ckpt = torch.load(run / "last.pt", weights_only=True)
    for key in train_module.TRAINED_BEFORE_RECIPE_OPTIONS:
        del ckpt["config"][key]
    torch.save(ckpt, run / "last.pt")
    older = train_module.load_run(run / "last.pt")[1]
    assert (older.rotation, older.patch_distance, older.patch_side_weight) == ("quat", "abs", 0.0)
    train(data_dir, run, default_config("tiny", epochs=2), resume=True, progress=False)
    assert len(_rows(run)) == 2


@pytest.mark.parametrize("method", ["pointnet2", "pointnet2_sym"])
def test_baselines_skip_the_patches_with_the_same_loss_and_gradients(data_dir, method):
    """The baselines' loss reads the object head alone: dropping the patches before the
    network (train.object_only) leaves the loss and every gradient as they were."""
    config = default_config("tiny", method=method, max_symmetries=11)
    ds = PreparedDataset(_cache(data_dir, config), "tiny")
    batch, targets = collate([ds[i] for i in range(6)])
    assert batch.patch_mask.sum() > 6                       # the crops have patches to drop
    results = {}
    for skip in (False, True):
        torch.manual_seed(0)
        objective = train_module._Objective(train_module._build_model(config), config).train()
        objective.object_only = skip
        total, _ = objective(batch, targets, False)
        total.backward()
        results[skip] = total.detach(), {n: p.grad for n, p in objective.named_parameters()
                                         if p.grad is not None}
    torch.testing.assert_close(results[True][0], results[False][0], rtol=1e-6, atol=0)
    assert results[True][1].keys() == results[False][1].keys()
    for name, grad in results[True][1].items():
        torch.testing.assert_close(grad, results[False][1][name], rtol=1e-5, atol=1e-8,
                                   msg=name)
    assert train_module._Objective(train_module._build_model(config), config).object_only
    stripped, _ = train_module.object_only(batch, targets)
    assert stripped.patch_points.shape[1] == 1 and not stripped.patch_mask.any()


def test_obj_ids_train_on_those_objects_only(data_dir, tmp_path):
    config = default_config("tiny", epochs=1)
    ds = PreparedDataset(_cache(data_dir, config), "tiny")
    objects = sorted({ds.record(i).obj_id for i in range(len(ds))})
    chosen = [o for o in objects[:2]]
    count = sum(ds.record(i).obj_id in chosen for i in range(len(ds)))
    summary = train(data_dir, tmp_path / "two", default_config("tiny", epochs=1, obj_ids=chosen),
                    progress=False)
    assert summary["n_train"] + summary["n_val"] == count < len(ds)
    assert train_module.load_run(tmp_path / "two")[1].obj_ids == tuple(chosen)
    for bad in ([], "12", [0]):
        with pytest.raises(ValueError, match="obj_ids"):
            default_config("tiny", obj_ids=bad)
