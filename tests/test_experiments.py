"""Tests of stablepose.experiments: per-DoF errors, and a reduced tiny reproduction."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from stablepose import cli, experiments
from stablepose.data.bop import BopDataset
from stablepose.data.symmetry import symmetry_transforms
from stablepose.geometry import make_transform, random_rotation, rotation_about_axis
from stablepose.inference import ICP_HYPOTHESES

VARIANTS = ["stablepose", "no_patch_pose", "two_patch"]


# ----------------------------------------------------------------------------- per-DoF errors

def test_per_dof_errors_zero_for_every_symmetric_equivalent():
    rng = np.random.default_rng(0)
    half_turn = make_transform(rotation_about_axis([0, 0, 1], np.pi), [0.0, 0.0, 0.0])
    info = {"symmetries_discrete": [half_turn],  # 2-fold about z
            "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0.01, 0.0, 0.0]}]}
    S = symmetry_transforms(info)
    points = rng.uniform(-0.05, 0.05, (300, 3))
    T_gt = make_transform(random_rotation(rng), [0.02, -0.01, 0.6])
    for k in (0, 1, len(S) // 3, len(S) - 1):
        np.testing.assert_allclose(experiments.per_dof_errors(T_gt @ S[k], T_gt, points, S),
                                   0.0, atol=1e-9)


def test_per_dof_errors_are_model_frame_components():
    rng = np.random.default_rng(1)
    points = rng.uniform(-0.05, 0.05, (200, 3))
    T_gt = make_transform(random_rotation(rng), [0.0, 0.0, 0.7])
    offset = make_transform(rotation_about_axis([1, 0, 0], 0.1), [0.01, -0.002, 0.0])
    errors = experiments.per_dof_errors(T_gt @ offset, T_gt, points)
    np.testing.assert_allclose(errors, [0.01, -0.002, 0.0, 0.1, 0.0, 0.0], atol=1e-12)


def test_per_dof_errors_pick_the_closest_symmetric_ground_truth():
    # An object symmetric by a half turn about z: an estimate a half turn plus 5 degrees
    # away is 5 degrees from the symmetric ground truth, not 175.
    rng = np.random.default_rng(2)
    points = rng.uniform(-0.05, 0.05, (200, 3))
    S = symmetry_transforms({"symmetries_discrete": [
        make_transform(rotation_about_axis([0, 0, 1], np.pi), [0.0, 0.0, 0.0])]})
    T_gt = make_transform(random_rotation(rng), [0.0, 0.0, 0.7])
    T_est = T_gt @ make_transform(rotation_about_axis([0, 0, 1], np.pi + np.radians(5)),
                                  [0.0, 0.0, 0.0])
    errors = experiments.per_dof_errors(T_est, T_gt, points, S)
    np.testing.assert_allclose(np.degrees(errors[3:]), [0, 0, 5], atol=1e-9)


def test_per_dof_errors_bad_input():
    with pytest.raises(ValueError, match="model_points"):
        experiments.per_dof_errors(np.eye(4), np.eye(4), np.zeros((0, 3)))


def _patch_case(kind: str, seed: int):
    """A ground-truth pose and a patch (camera-frame centre, direction; model-frame too)."""
    rng = np.random.default_rng(seed)
    T_gt = make_transform(random_rotation(rng), [0.02, -0.01, 0.6])
    c_m, d_m = rng.uniform(-0.03, 0.03, 3), rng.normal(size=3)
    d_m /= np.linalg.norm(d_m)
    return T_gt, T_gt[:3, :3] @ c_m + T_gt[:3, 3], T_gt[:3, :3] @ d_m, c_m, d_m


def _about(c_m, axis, angle, slide=(0.0, 0.0, 0.0)):
    """Model-frame motion: rotation by ``angle`` about ``axis`` through ``c_m``, then ``slide``."""
    R = rotation_about_axis(axis, angle)
    return make_transform(R, c_m - R @ c_m + np.asarray(slide))


@pytest.mark.parametrize("kind", ["plane", "cylinder"])
def test_patch_dof_errors_split_constrained_from_free(kind):
    T_gt, c, d, c_m, d_m = _patch_case(kind, 3)
    in_plane = np.cross(d_m, [1.0, 0, 0])
    in_plane /= np.linalg.norm(in_plane)
    constrained = [experiments.DOF_NAMES.index(n) for n in experiments.PATCH_CONSTRAINED[kind]]
    free = [k for k in range(6) if k not in constrained]
    # What the patch loss cannot see: about the direction, and along it (cylinder) or
    # across it (plane).
    slide = 0.01 * (d_m if kind == "cylinder" else in_plane)
    invisible = T_gt @ _about(c_m, d_m, 0.3, slide)
    # What it sees: a tilt of the direction about the patch centre, and a shift off the
    # surface (along the normal / across the axis).
    shift = 0.01 * (in_plane if kind == "cylinder" else d_m)
    visible = T_gt @ _about(c_m, in_plane, 0.2, shift)
    for T, zero, nonzero in ((invisible, constrained, free), (visible, free, constrained)):
        for direction in (d, -3.0 * d):   # any length, either sign
            e = experiments.patch_dof_errors(T, T_gt, c, direction)
            np.testing.assert_allclose(e[zero], 0.0, atol=1e-12)
            assert np.linalg.norm(e[[k for k in nonzero if k < 3]]) == pytest.approx(0.01)
            assert np.linalg.norm(e[[k for k in nonzero if k >= 3]]) == pytest.approx(
                0.3 if T is invisible else 0.2)
    np.testing.assert_allclose(experiments.patch_dof_errors(T_gt, T_gt, c, d), 0.0, atol=1e-12)


def test_patch_dof_errors_bad_input():
    with pytest.raises(ValueError, match="direction"):
        experiments.patch_dof_errors(np.eye(4), np.eye(4), [0, 0, 1], [0, 0, 0])
    with pytest.raises(ValueError, match="T_patch"):
        experiments.patch_dof_errors(np.zeros((4, 4)), np.eye(4), [0, 0, 1], [0, 0, 1])


def test_variants_cover_the_paper_ablations():
    by_name = {v.name: v for v in experiments.VARIANTS}
    assert by_name["one_patch"].overrides == {"group_size": 1}
    assert by_name["no_patch_pose"].overrides == {"patch_losses": False}
    assert by_name["backprop_best"].overrides == {"symmetric": "best"}
    assert by_name["pointnet2"].overrides == {"method": "pointnet2"}
    assert by_name["pointnet2_sym"].overrides == {"method": "pointnet2_sym"}
    assert by_name["no_context"].overrides == {"context": False}
    assert (by_name["stablepose"].paper_adi, by_name["stablepose"].paper_vsd) == (0.88, 0.73)
    assert by_name["stablepose"].paper_vivo == (0.86, 0.69)
    # The paper profile reads the losses as the paper does; the CPU profiles keep the kit's.
    paper = experiments.variant_config(by_name["stablepose"], "paper")
    assert (paper.loss_balance, paper.fallbacks_on_all, paper.axis_center_weight) == (
        "paper", False, 0.0)
    assert paper == experiments.variant_config(by_name["paper_losses"], "paper")
    tiny = experiments.variant_config(by_name["stablepose"], "tiny")
    assert tiny == experiments.variant_config(by_name["kit_losses"], "tiny")
    assert (tiny.loss_balance, tiny.fallbacks_on_all) == ("mean", True)
    config = experiments.variant_config(by_name["patch_only"], "tiny", epochs=3)
    assert config.warmup_epochs == config.epochs == 3


def test_reproduce_runs_the_new_variants(tmp_path):
    """Every variant of the paper's readings runs end to end (one epoch each); the twin of
    the profile's own configuration is trained once and reported under both names."""
    names = ["stablepose", "pointnet2", "pointnet2_sym", "one_patch", "no_context",
             "paper_losses", "kit_losses", "axis_centre"]
    result = experiments.reproduce("tiny", tmp_path, variants=names, classical=[], epochs=1,
                                   progress=False)
    assert result["trained"] == [n for n in names if n != "kit_losses"]
    assert [r["method"] for r in result["main"]] == ["stablepose", "stablepose_icp",
                                                     "pointnet2", "pointnet2_sym"]
    assert [r["method"] for r in result["options"]] == ["paper_losses", "kit_losses",
                                                        "axis_centre"]
    rows = {r["method"]: r for r in result["options"]}
    full = next(r for r in result["main"] if r["method"] == "stablepose")
    assert [rows["kit_losses"][k] for k in ("adi", "vsd")] == [full["adi"], full["vsd"]]
    assert result["summaries"]["one_patch"]["routes"].get("stable groups", 0) > 0.5
    assert (tmp_path / "options_table.csv").is_file()


def test_reproduce_rejects_unknown_names(tmp_path):
    with pytest.raises(ValueError, match="variants"):
        experiments.reproduce("tiny", tmp_path, variants=["three_patch"])
    with pytest.raises(ValueError, match="profile"):
        experiments.reproduce("huge", tmp_path)


# ----------------------------------------------------------------------------- reproduce

@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    first = experiments.reproduce("tiny", out, variants=VARIANTS, classical=["ppf"], epochs=2,
                                  max_classical_targets=3, progress=False)
    first["report_text"] = (out / "report.md").read_text()
    cached = {p.name: p.stat().st_mtime_ns for p in (out / "targets").iterdir()}
    second = experiments.reproduce("tiny", out, variants=VARIANTS, classical=["ppf"], epochs=2,
                                   max_classical_targets=3, progress=False)
    second["cache_unchanged"] = cached == {p.name: p.stat().st_mtime_ns
                                           for p in (out / "targets").iterdir()}
    return out, first, second


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _report_rows(text: str) -> dict[str, list[str]]:
    """Markdown table rows of report.md by section title and method: the cells."""
    tables, section = {}, None
    for line in text.splitlines():
        if line.startswith("## "):
            section = line[3:].strip()
        elif line.startswith("| ") and "(`" in line:
            cells = [c.strip() for c in line.strip("|").split("|")]
            method = cells[0].split("(`")[-1].rstrip("`)")
            tables.setdefault(section, {})[method] = cells[1:]
    return tables


def test_reproduce_writes_report_csvs_and_figures(reproduced):
    out, first, _ = reproduced
    for name in ("report.md", "main_table.csv", "ablation_table.csv", "recall_curves.csv",
                 "per_dof.csv", "fig_recall_curves.png", "fig_per_dof.png",
                 "fig_overlays.png",
                 *(f"targets/{n}.csv" for n in VARIANTS + ["stablepose_icp", "ppf"])):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert first["trained"] == VARIANTS


def _siso(records):
    """The SiSo records: per object and image its most visible instance (lower gt on a tie)."""
    best = {}
    for r in records:
        key = (r["scene_id"], r["im_id"], r["obj_id"])
        rank = (float(r["visib_fract"]), -int(r["gt_index"]))
        if key not in best or rank > best[key][0]:
            best[key] = (rank, r)
    return [r for _, r in best.values()]


def test_report_numbers_equal_the_csvs(reproduced):
    out, _, _ = reproduced
    tables = _report_rows((out / "report.md").read_text())
    main = tables["Main table"]
    ablation = tables["Ablations (Table 3 of the paper)"]
    columns = ("n_targets", "adi", "vsd", "adds", "n_targets_vivo", "adi_vivo", "vsd_vivo",
               "seconds", "ar_mssd")
    for row in _read_csv(out / "main_table.csv"):
        assert main[row["method"]][:9] == [row[c] or "-" for c in columns]
    for row in _read_csv(out / "ablation_table.csv"):
        assert ablation[row["method"]][:4] == [row[c] for c in columns[:4]]
    # and the tables are what the per-target records give: SiSo, ADD(-S) and ViVo
    for row in _read_csv(out / "main_table.csv") + _read_csv(out / "ablation_table.csv"):
        records = _read_csv(out / "targets" / f"{row['method']}.csv")
        siso = _siso(records)
        for name, subset, suffix in (("SiSo", siso, ""), ("ViVo", records, "_vivo")):
            if not row[f"adi{suffix}"]:
                continue
            adi = np.mean([float(r["adi"]) < 0.1 * float(r["diameter"]) for r in subset])
            vsd = np.mean([float(r["vsd"]) < 0.3 for r in subset])
            assert (f"{adi:.3f}", f"{vsd:.3f}") == (row[f"adi{suffix}"], row[f"vsd{suffix}"]), name
            assert int(row[f"n_targets{suffix}"]) == len(subset)
        adds = np.mean([float(r["add_s"]) < 0.1 * float(r["diameter"]) for r in siso])
        assert f"{adds:.3f}" == row["adds"]
    # ADD(-S) is ADD for objects without symmetry and ADI for the others.
    records = _read_csv(out / "targets" / "stablepose.csv")
    from stablepose.data.bop import BopDataset

    info = BopDataset(out / "data", "test").models_info
    for r in records:
        symmetric = info[int(r["obj_id"])]["symmetry_class"] != "none"
        assert r["add_s"] == (r["adi"] if symmetric else r["add"])


def test_ablation_gains_are_the_paired_differences_of_the_target_records(reproduced):
    out, _, _ = reproduced
    ablation = _report_rows((out / "report.md").read_text())["Ablations (Table 3 of the paper)"]
    full = {(r["scene_id"], r["im_id"], r["gt_index"]): r
            for r in _siso(_read_csv(out / "targets" / "stablepose.csv"))}
    rows = {r["method"]: r for r in _read_csv(out / "ablation_table.csv")}
    assert rows["stablepose"]["gain_adi"] == "" and ablation["stablepose"][4:6] == ["-", "-"]
    for name in ("no_patch_pose", "two_patch"):
        theirs = {(r["scene_id"], r["im_id"], r["gt_index"]): r
                  for r in _read_csv(out / "targets" / f"{name}.csv")}
        for metric, threshold in (("adi", lambda r: 0.1 * float(r["diameter"])),
                                  ("vsd", lambda r: 0.3)):
            diff = np.array([float(float(a[metric]) < threshold(a))
                             - float(float(theirs[k][metric]) < threshold(a))
                             for k, a in full.items()])
            assert rows[name][f"gain_{metric}"] == f"{diff.mean():.3f}"
            assert rows[name][f"gain_{metric}_se"] == f"{diff.std(ddof=1) / len(diff) ** 0.5:.3f}"
        assert ablation[name][4] == f"{float(rows[name]['gain_adi']):+.3f} ± " \
            f"{rows[name]['gain_adi_se']}"
    records = [{**r, **{f: float(r[f]) for f in ("visib_fract", "diameter", "adi", "vsd")}}
               for r in full.values()]
    assert experiments.recall_gains(records, records[::-1])["vsd_se"] == 0.0
    with pytest.raises(ValueError, match="1 missing"):
        experiments.recall_gains(records, records[1:])


def test_per_dof_gains_are_the_paired_differences_of_the_target_records(reproduced):
    out, _, _ = reproduced
    key = ("scene_id", "im_id", "gt_index")
    full = {tuple(r[k] for k in key): r for r in _siso(_read_csv(out / "targets" /
                                                                 "stablepose.csv"))}
    theirs = {tuple(r[k] for k in key): r
              for r in _read_csv(out / "targets" / "no_patch_pose.csv")}
    posed = [k for k in full if full[k]["dt_x_mm"] not in ("", "nan")
             and theirs[k]["dt_x_mm"] not in ("", "nan")]
    dof = {r["dof"]: r for r in _read_csv(out / "per_dof.csv") if r["method"] == "no_patch_pose"}
    assert len(dof) == 6 and int(dof["tx"]["n_paired"]) == len(posed) >= 2
    assert int(dof["tx"]["n_unposed"]) == len(full) - len(posed)
    row = _report_rows((out / "report.md").read_text())[
        "Per-DoF errors (Fig. 4 of the paper)"]["no_patch_pose"]
    assert row[0] == f"{len(posed)} ({len(full) - len(posed)})" and len(row) == 7
    for name, field, cell in zip(experiments.DOF_NAMES, experiments.DOF_FIELDS, row[1:],
                                 strict=True):
        mine = np.array([abs(float(full[k][field])) for k in posed])
        their = np.array([abs(float(theirs[k][field])) for k in posed])
        diff = their - mine
        csv_row = {k: float(v) for k, v in dof[name].items()
                   if k.startswith(("stablepose_", "paired_"))}
        assert csv_row["stablepose_lower_by"] == pytest.approx(diff.mean())
        assert csv_row["stablepose_lower_by_se"] == pytest.approx(
            diff.std(ddof=1) / len(diff) ** 0.5)
        assert csv_row["paired_mean_abs"] == pytest.approx(their.mean())
        assert csv_row["stablepose_paired_mean_abs"] == pytest.approx(mine.mean())
        assert cell == (f"{their.mean():.1f} -> {mine.mean():.1f} ({diff.mean():+.1f} ± "
                        f"{diff.std(ddof=1) / len(diff) ** 0.5:.1f})")
    assert all(r["stablepose_lower_by"] == "" for r in _read_csv(out / "per_dof.csv")
               if r["method"] == "stablepose")


def test_recorded_runs_pair_the_same_targets():
    """The records chapter 04 reads: four runs on the same 92 targets, the patch rows of the
    two full ones, and the gains it prints recomputed from them."""
    recorded = Path(experiments.__file__).parent / "data" / "recorded"
    rows = experiments.read_target_rows(recorded / "two_parts_targets.csv")
    by_method = {}
    for r in rows:
        by_method.setdefault(r["method"], set()).add((r["scene_id"], r["im_id"], r["gt_index"]))
    assert sorted(by_method) == ["no_patch_pose_seed0", "no_patch_pose_seed1",
                                 "stablepose_seed0", "stablepose_seed1"]
    assert all(keys == by_method["stablepose_seed0"] and len(keys) == 92
               for keys in by_method.values())
    assert {r["obj_id"] for r in rows} == {12, 14} and all(r["pose"] is None for r in rows)
    patches = experiments.read_target_rows(recorded / "two_parts_patches.csv",
                                           experiments.PATCH_FIELDS)
    assert {p["method"] for p in patches} == {"stablepose_seed0", "stablepose_seed1"}
    assert {p["kind"] for p in patches} == {"plane", "cylinder"}
    runs = {m: [r for r in rows if r["method"] == m] for m in by_method}
    gain = experiments.recall_gains(runs["stablepose_seed1"], runs["no_patch_pose_seed1"])
    assert (round(gain["vsd"], 3), round(gain["vsd_se"], 3)) == (0.098, 0.044)
    both = experiments.recall_gains([runs["stablepose_seed0"], runs["stablepose_seed1"]],
                                    [runs["no_patch_pose_seed0"], runs["no_patch_pose_seed1"]])
    assert (round(both["vsd"], 3), round(both["vsd_se"], 3)) == (0.087, 0.027)
    dof = experiments.dof_error_gains([runs["stablepose_seed0"], runs["stablepose_seed1"]],
                                      [runs["no_patch_pose_seed0"], runs["no_patch_pose_seed1"]])
    assert dof["n_targets"] == 92 and all(g > 0 for g in dof["gain"])   # chapter 06's Fig. 4
    with pytest.raises(ValueError, match="as many runs"):
        experiments.recall_gains([runs["stablepose_seed0"]], [])


def _dof_record(key, errors, visib=1.0):
    """A target record with only what the paired comparisons read: key, visibility, six
    signed per-DoF errors (mm, degrees)."""
    return {"scene_id": 0, "im_id": key, "gt_index": 0, "visib_fract": visib, "diameter": 0.1,
            **dict(zip(experiments.DOF_FIELDS, errors, strict=True))}


def test_dof_error_gains_are_paired_differences_of_absolute_errors():
    mine = [_dof_record(0, [1, -2, 0, 10, 0, 5]), _dof_record(1, [-1, 2, 0, -20, 0, 5]),
            _dof_record(2, [3, 0, 0, 0, 0, 0], visib=0.05)]          # too little visible
    theirs = [_dof_record(1, [3, 2, 1, 30, 0, 5]), _dof_record(0, [-2, -2, 1, 20, 0, 5]),
              _dof_record(2, [0, 0, 0, 0, 0, 0])]
    g = experiments.dof_error_gains(mine, theirs)
    assert (g["n_targets"], g["n_missing"], g["dofs"]) == (2, 0, list(experiments.DOF_NAMES))
    # Per-target |theirs| - |mine|: target 0: 1, 0, 1, 10, 0, 0; target 1: 2, 0, 1, 10, 0, 0.
    np.testing.assert_allclose(g["gain"], [1.5, 0, 1, 10, 0, 0])
    np.testing.assert_allclose(g["gain_se"], [0.5, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(g["mean"], [1, 2, 0, 15, 0, 5])
    np.testing.assert_allclose(g["baseline_mean"], [2.5, 2, 1, 25, 0, 5])
    # Two seeds: each target's difference averaged over the pairs before the statistics.
    both = experiments.dof_error_gains([mine, mine], [theirs, mine])
    np.testing.assert_allclose(both["gain"], [0.75, 0, 0.5, 5, 0, 0])
    assert both["n_targets"] == 2            # averaged per target, not pooled into 4 rows
    np.testing.assert_allclose(both["gain_se"], [0.25, 0, 0, 0, 0, 0])
    # A target without a pose in one run is left out of every run, and counted.
    extra = _dof_record(3, [1, 1, 1, 1, 1, 1])
    unposed = [_dof_record(0, [np.nan] * 6), *mine[1:], extra]
    g = experiments.dof_error_gains([mine + [extra]] * 2, [theirs + [extra], unposed])
    assert (g["n_targets"], g["n_missing"]) == (2, 1)
    np.testing.assert_allclose(g["gain"], [0.5, 0, 0.25, 2.5, 0, 0])  # targets 1 and 3
    one = experiments.dof_error_gains(unposed[:3], theirs)            # target 1 only
    assert (one["n_targets"], one["n_missing"]) == (1, 1) and np.isnan(one["gain_se"]).all()
    np.testing.assert_allclose(one["gain"], [2, 0, 1, 10, 0, 0])
    none = experiments.dof_error_gains(unposed[:1] + mine[2:], theirs[1:2] + theirs[2:])
    assert none["n_targets"] == 0 and np.isnan(none["gain"]).all()
    with pytest.raises(ValueError, match="1 missing"):
        experiments.dof_error_gains(mine, theirs[1:])


def test_recorded_whole_preset_runs_pair_the_same_targets():
    """Chapter 06's second record: two seeds of the cpu network and its ablation, 679 targets."""
    recorded = Path(experiments.__file__).parent / "data" / "recorded"
    runs = {}
    for r in experiments.read_target_rows(recorded / "small_cpu_targets.csv"):
        runs.setdefault(r["method"], []).append(r)
    assert sorted(runs) == ["no_patch_pose_seed0", "no_patch_pose_seed1",
                            "stablepose_seed0", "stablepose_seed1"]
    keys = [{(r["scene_id"], r["im_id"], r["gt_index"]) for r in rows} for rows in runs.values()]
    assert all(k == keys[0] for k in keys) and len(keys[0]) == 679
    earlier = experiments.summarize(runs["stablepose_seed0"])
    assert round(earlier["adi"], 3) == 0.767   # the 20-epoch network the kit shipped before
    full = [runs["stablepose_seed0"], runs["stablepose_seed1"]]
    group_only = [runs["no_patch_pose_seed0"], runs["no_patch_pose_seed1"]]
    gain = experiments.recall_gains(full, group_only)
    assert (round(gain["adi"], 3), round(gain["adi_se"], 3)) == (0.033, 0.011)
    assert gain["adi"] > 2 * gain["adi_se"]                   # Table 3's margin, issue 18
    dof = experiments.dof_error_gains(full, group_only)
    assert sum(g > 0 for g in dof["gain"]) == 5 and dof["n_missing"] == 0
    patches = experiments.read_target_rows(recorded / "small_cpu_patches.csv",
                                           experiments.PATCH_FIELDS)
    assert {p["method"] for p in patches} == {"stablepose_seed0", "stablepose_seed1"}
    assert len(patches) > 1000


def test_target_rows_survive_a_round_trip(tmp_path):
    row = dict(zip(experiments.ROW_FIELDS, ["m", 0, 1, 2, 3, 0.5, 0.1, "ok", "stable groups", "",
                                            0.02, 0.01, 0.005, 0.005, 0.02, 0.25,
                                            *np.arange(6.0), np.eye(4)], strict=True))
    missed = {**row, "status": "no pose", "pose": None, "adi": math.inf}
    experiments.write_target_rows(tmp_path / "rows.csv", [row, missed])
    back = experiments.read_target_rows(str(tmp_path / "rows.csv"))
    assert back[1]["pose"] is None and back[1]["adi"] == math.inf
    np.testing.assert_array_equal(back[0].pop("pose"), np.eye(4))
    assert back[0] == {k: v for k, v in row.items() if k != "pose"}


def test_siso_keeps_the_most_visible_instance_of_each_object_and_image():
    T = experiments.Target
    targets = [T(0, 0, 0, 1, 0.4), T(0, 0, 1, 1, 0.9), T(0, 0, 2, 2, 0.3), T(0, 1, 0, 1, 0.5),
               T(0, 1, 1, 1, 0.5), T(1, 0, 0, 1, 0.2)]
    assert experiments.siso_keys(targets) == {(0, 0, 1), (0, 0, 2), (0, 1, 0), (1, 0, 0)}


def test_icp_row_refines_the_stablepose_run(reproduced):
    out, _, _ = reproduced
    plain = {(r["scene_id"], r["im_id"], r["gt_index"]): r
             for r in _read_csv(out / "targets" / "stablepose.csv")}
    refined = _read_csv(out / "targets" / "stablepose_icp.csv")
    assert len(refined) == len(plain)
    moved, seconds, plain_seconds = 0, 0.0, 0.0
    for r in refined:
        p = plain[(r["scene_id"], r["im_id"], r["gt_index"])]
        assert r["route"] == p["route"] and r["status"] == p["status"]
        assert p["refined_from"] == "" and (r["refined_from"] in ICP_HYPOTHESES
                                           or not r["pose"])
        if r["pose"]:
            moved += not np.allclose(np.array(r["pose"].split(), float),
                                     np.array(p["pose"].split(), float), atol=1e-6)
            seconds += float(r["seconds"])
            plain_seconds += float(p["seconds"])
    assert moved > 0
    # ICP is timed with the estimate: over all targets, not per target (the two rows come from
    # two passes, and on a loaded machine one target's plain pass can be the slower one).
    assert seconds > plain_seconds


def test_recall_tables_include_every_requested_variant(reproduced):
    out, first, _ = reproduced
    assert [r["method"] for r in first["main"]] == ["stablepose", "stablepose_icp", "ppf"]
    assert [r["method"] for r in first["ablation"]] == ["no_patch_pose", "two_patch",
                                                        "stablepose"]
    curves = _read_csv(out / "recall_curves.csv")
    assert {r["method"] for r in curves} == set(VARIANTS) | {"stablepose_icp", "ppf"}
    recall = [float(r["recall"]) for r in curves if r["method"] == "stablepose"
              and r["metric"] == "adi"]
    assert recall == sorted(recall) and recall[0] == 0.0   # non-decreasing from 0
    dof = _read_csv(out / "per_dof.csv")
    assert {r["method"] for r in dof} == {"no_patch_pose", "stablepose"}
    assert all(math.isfinite(float(r["mean_abs"])) for r in dof)


def test_per_patch_errors_of_stablepose(reproduced):
    out, _, _ = reproduced
    patches = _read_csv(out / "targets" / "stablepose.patches.csv")
    with open(out / "targets" / "stablepose.patches.csv") as f:
        assert tuple(f.readline().strip().split(",")) == experiments.PATCH_FIELDS
    assert patches, "the tiny test split has asymmetric objects with patches"
    from stablepose.data.bop import BopDataset

    info = BopDataset(out / "data", "test").models_info
    assert {info[int(r["obj_id"])]["symmetry_class"] for r in patches} == {"none"}
    assert {r["kind"] for r in patches} <= {"plane", "cylinder"}
    # only the variants of PATCH_CURVES (and trained with patch losses) get patch rows
    assert not (out / "targets" / "no_patch_pose.patches.csv").exists()
    assert not (out / "targets" / "two_patch.patches.csv").exists()

    table = _read_csv(out / "per_dof_patches.csv")
    assert tuple(table[0]) == experiments.PATCH_TABLE_FIELDS
    kinds = {r["kind"] for r in patches}
    assert {(r["method"], r["kind"]) for r in table} == {("stablepose", k) for k in kinds}
    for r in table:
        assert (r["constrained"] == "True") == (r["dof"]
                                                in experiments.PATCH_CONSTRAINED[r["kind"]])
        column = experiments.DOF_FIELDS[experiments.DOF_NAMES.index(r["dof"])]
        values = [abs(float(p[column])) for p in patches if p["kind"] == r["kind"]]
        assert int(r["n"]) == len(values)
        assert float(r["mean_abs"]) == pytest.approx(np.mean(values))
    report = (out / "report.md").read_text()
    assert all(f"Single {kind} patches' poses" in report for kind in kinds)


def test_patch_errors_need_a_trained_patch_head(reproduced):
    from stablepose.data.bop import BopDataset

    out, _, _ = reproduced
    with pytest.raises(ValueError, match="patch_errors"):
        experiments.evaluate_run(out / "runs" / "no_patch_pose", BopDataset(out / "data", "test"),
                                 patch_errors=True, progress=False)


def test_old_cache_without_patch_rows_is_evaluated_again(reproduced, tmp_path):
    import shutil

    out, _, _ = reproduced
    shutil.copytree(out / "runs" / "stablepose", tmp_path / "runs" / "stablepose")
    (tmp_path / "targets").mkdir()
    shutil.copy2(out / "targets" / "stablepose.csv", tmp_path / "targets")
    result = experiments.reproduce("tiny", tmp_path, data=out / "data", variants=["stablepose"],
                                   classical=[], epochs=2, progress=False)
    assert result["trained"] == []
    assert _read_csv(tmp_path / "targets" / "stablepose.patches.csv") == _read_csv(
        out / "targets" / "stablepose.patches.csv")
    assert _read_csv(tmp_path / "per_dof_patches.csv") == _read_csv(out / "per_dof_patches.csv")


def test_icp_rows_made_with_other_icp_settings_are_evaluated_again(reproduced, tmp_path,
                                                                   monkeypatch):
    import shutil

    from stablepose import refine

    out, _, _ = reproduced
    shutil.copytree(out / "targets", tmp_path / "targets")
    settings = {"ppf": experiments._icp_settings, experiments.ICP_ROW:
                experiments._icp_row_settings}
    for name, made_with in settings.items():
        cached = experiments._cached_rows(tmp_path / "targets" / f"{name}.csv", None,
                                          settings=made_with())
        assert cached, name          # valid before the change: the test can fail
    for changed in (("ICP_STAGES", (0.1, 0.05, 0.025)), ("SCREEN_MARGIN", 0.2)):
        monkeypatch.setattr(refine, *changed)
        for name, made_with in settings.items():
            assert experiments._cached_rows(tmp_path / "targets" / f"{name}.csv", None,
                                            settings=made_with()) is None, changed
        monkeypatch.undo()
    (tmp_path / "targets" / "ppf.settings.json").unlink()  # a cache from before the settings
    assert experiments._cached_rows(tmp_path / "targets" / "ppf.csv", None,
                                    settings=experiments._icp_settings()) is None


def test_a_folder_made_from_other_inputs_is_refused(reproduced, tmp_path):
    """Reusing OUT with another seed, epoch count, training cap or dataset would report the
    first call's runs and rows as this one's: refused, and nothing is written."""
    out, _, _ = reproduced
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    for change, differs in ((dict(seed=5), "seed"), (dict(max_samples=4), "max_samples"),
                            (dict(epochs=3), "epochs"), (dict(epochs=None), "epochs")):
        kwargs = dict(data=out / "data", variants=VARIANTS, classical=["ppf"], epochs=2,
                      max_classical_targets=3, progress=False) | change
        with pytest.raises(ValueError, match=f"other inputs.*'{differs}'"):
            experiments.reproduce("tiny", out, **kwargs)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == before
    assert json.loads((out / "reproduce.json").read_text())["seed"] == 0
    # Bad arguments fail before the record is written, so the corrected call can follow.
    with pytest.raises(ValueError, match="epochs"):
        experiments.reproduce("tiny", tmp_path, data=out / "data", classical=[], epochs=0,
                              progress=False)
    assert not (tmp_path / "reproduce.json").exists()


def test_bad_data_leaves_no_output_folder(tmp_path):
    with pytest.raises(FileNotFoundError):
        experiments.reproduce("tiny", tmp_path / "out", data=tmp_path / "missing",
                              classical=[], progress=False)
    assert not (tmp_path / "out").exists()


def test_point_cloud_models_are_named(reproduced, tmp_path):
    import shutil

    import trimesh

    from stablepose.data import bop

    out, _, _ = reproduced
    shutil.copytree(out / "data", tmp_path / "data")
    dataset = BopDataset(tmp_path / "data", "test")
    target = experiments.test_targets(dataset)[0]
    cloud = trimesh.PointCloud(bop.sample_surface(dataset.model(target.obj_id), 300, 0) * 1000)
    (tmp_path / "data" / "models" / f"obj_{target.obj_id:06d}.ply").write_bytes(
        trimesh.exchange.ply.export_ply(cloud))
    with pytest.raises(ValueError, match=f"object {target.obj_id}: its model .* point cloud"):
        experiments.evaluate_run(out / "runs" / "stablepose", BopDataset(tmp_path / "data",
                                 "test"), [target], "x", 0, progress=False)


def test_targets_must_name_their_instance(reproduced):
    out, _, _ = reproduced
    dataset = BopDataset(out / "data", "test")
    target = experiments.test_targets(dataset)[0]
    wrong_object = dataclasses.replace(target, obj_id=target.obj_id + 1)
    wrong_index = dataclasses.replace(target, gt_index=-1)
    for bad, message in ((wrong_object, "is object"), (wrong_index, "out of range")):
        with pytest.raises(ValueError, match=message):
            experiments.evaluate_run(out / "runs" / "stablepose", dataset, [bad], "x", 0,
                                     progress=False)
    with pytest.raises(ValueError, match="max_targets"):
        experiments.test_targets(dataset, max_targets=-1)


def test_resuming_a_complete_reproduce_trains_nothing(reproduced):
    out, first, second = reproduced
    assert second["trained"] == [] and second["cache_unchanged"]
    assert second["main"] == first["main"] and second["ablation"] == first["ablation"]
    assert "all runs were complete" in (out / "report.md").read_text()


def test_report_says_which_call_measured_each_rows_times(reproduced, tmp_path):
    """Each cached CSV records the call that measured it: the report says which rows' times
    were measured together and flags a speed ratio between rows of different calls."""
    out, first, _ = reproduced
    assert "Every row was evaluated in this call" in first["report_text"]
    assert "not measured in the same call" not in first["report_text"]
    again = (out / "report.md").read_text()       # every row read from the first call's cache
    assert "all measured by one earlier call" in again
    assert "not measured in the same call" not in again
    now, earlier = "2026-12-14T01:00:00.000001+00:00", "2026-12-13T22:00:00.000001+00:00"
    mixed = experiments._timing_provenance(
        {"stablepose": earlier, experiments.ICP_ROW: now, "ppf": now, "fpfh": None}, now)
    assert ("this call: `stablepose_icp`, `ppf`" in mixed
            and "the call of 2026-12-13 22:00:00 UTC: `stablepose`" in mixed
            and "an earlier call the kit did not record: `fpfh`" in mixed)
    ours = {experiments.ICP_ROW: dict(n_targets=3, adi=0.9, seconds=0.05)}
    for peer_call, flagged in ((now, False), (earlier, True), (None, True)):
        reading = experiments._reading(
            "cpu", {"ppf": dict(adi=0.8, seconds=0.2)}, 3, [], ours,
            {experiments.ICP_ROW: now, "ppf": peer_call})
        assert "4.0x that time" in reading
        assert ("not measured in the same call" in reading) == flagged, peer_call
    assert "need not compare" in experiments._timing_provenance({"ppf": None}, now)
    # A CSV written without a call id, or rewritten after one, has no measuring call.
    path = tmp_path / "rows.csv"
    experiments.write_target_rows(path, [], call=now)
    assert experiments._measuring_call(path) == now
    experiments.write_target_rows(path, [])
    assert experiments._measuring_call(path) is None


def test_cli_reproduce_prints_the_tables(reproduced, capsys, monkeypatch):
    out, first, _ = reproduced
    calls = {}

    def fake(profile, out_dir, **kwargs):
        calls.update(profile=profile, out_dir=out_dir, **kwargs)
        return first

    monkeypatch.setattr(experiments, "reproduce", fake)
    assert cli.main(["reproduce", "--profile", "tiny", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert first["report"] in printed and "Drost-PPF" in printed
    assert calls["profile"] == "tiny" and calls["progress"] is False


def test_format_table_keeps_long_labels_whole_and_aligned(reproduced):
    _, first, _ = reproduced
    lines = experiments.format_table(first["main"]).splitlines()
    assert experiments.ICP_LABEL in "\n".join(lines)
    # Every row's "|" sits in the column of the header's.
    assert len({line.index("|") for line in lines if "|" in line}) == 1
