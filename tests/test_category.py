"""Tests for stablepose.category: symmetry-aware errors, the size rule, the tiny experiment."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from stablepose import category
from stablepose.cli import main
from stablepose.data.categories import make_instance
from stablepose.data.category_data import read_category_objects
from stablepose.geometry import make_transform, random_rotation, rotation_about_axis
from stablepose.metrics import category_summary


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def _info(name: str) -> dict:
    part = make_instance(name, 0).part
    return {"symmetries_discrete": part.symmetries_discrete,
            "symmetries_continuous": part.symmetries_continuous,
            "symmetry_class": part.symmetry_class}


def _gt(rng) -> np.ndarray:
    return make_transform(random_rotation(rng), [0.05, -0.02, 0.7])


def test_errors_of_a_hand_made_asymmetric_estimate(rng):
    T_gt = _gt(rng)
    T_est = T_gt @ make_transform(rotation_about_axis([1, 0, 0], math.radians(15)), np.zeros(3))
    T_est[:3, 3] += [0.03, 0.0, 0.04]  # 5 cm away
    size = np.array([0.08, 0.05, 0.04])
    r, t, iou = category.category_errors(T_est, T_gt, _info("l_bracket"), size, size)
    assert r == pytest.approx(15.0)
    assert t == pytest.approx(0.05)
    assert 0.0 < iou < 1.0


def test_a_discrete_symmetry_costs_nothing(rng):
    T_gt = _gt(rng)
    info = _info("hex_nut")
    size = np.array([0.05, 0.045, 0.02])
    T_est = T_gt @ make_transform(rotation_about_axis([0, 0, 1], math.radians(120)),
                                  np.zeros(3))
    r, t, iou = category.category_errors(T_est, T_gt, info, size, size)
    assert r == pytest.approx(0.0, abs=1e-6) and t == pytest.approx(0.0, abs=1e-12)
    assert iou == pytest.approx(1.0, abs=1e-6)
    # Not a symmetry of a hexagon: 30 degrees about z is 30 degrees away.
    T_off = T_gt @ make_transform(rotation_about_axis([0, 0, 1], math.radians(30)), np.zeros(3))
    assert category.category_errors(T_off, T_gt, info, size, size)[0] == pytest.approx(30.0)


def test_a_spin_about_the_axis_and_the_flip_cost_nothing(rng):
    T_gt = _gt(rng)
    info = _info("tube")
    size = np.array([0.05, 0.05, 0.1])
    spin = rotation_about_axis([0, 0, 1], math.radians(37)) @ rotation_about_axis([1, 0, 0],
                                                                                 math.pi)
    T_est = T_gt @ make_transform(spin, np.zeros(3))
    r, t, iou = category.category_errors(T_est, T_gt, info, size, size)
    assert r == pytest.approx(0.0, abs=1e-6)
    assert iou > 0.98  # the continuous symmetry is discretised in 1.1 degree steps
    # A tilt of the axis by 12 degrees is 12 degrees of error whatever the spin.
    tilt = T_est @ make_transform(rotation_about_axis([0, 1, 0], math.radians(12)), np.zeros(3))
    assert category.category_errors(tilt, T_gt, info, size, size)[0] == pytest.approx(12.0)


def test_observed_size_mirrors_the_points_about_the_predicted_centre(rng):
    half = np.array([0.04, 0.025, 0.01])
    local = rng.uniform(-half, half, size=(4000, 3))
    T = _gt(rng)
    size = category.observed_size(local @ T[:3, :3].T + T[:3, 3], T)
    np.testing.assert_allclose(size, 2 * half * category.SIZE_QUANTILE, rtol=0.02)
    visible_half = local[local[:, 2] > 0]  # one side only: mirrored, the same box
    size_half = category.observed_size(visible_half @ T[:3, :3].T + T[:3, 3], T)
    np.testing.assert_allclose(size_half, size, rtol=0.03)
    with pytest.raises(ValueError, match="points"):
        category.observed_size(np.zeros((0, 3)), T)


def test_table_of_hand_made_rows_counts_a_failure_as_a_miss():
    rows = [dict(method="stablepose", r_err_deg=r, t_err_cm=t, iou=i) for r, t, i in
            [(5.0, 2.0, 0.9), (20.0, 4.0, 0.5), (8.0, 12.0, 0.1), (math.inf, math.inf, 0.0)]]
    (row,) = category.category_table(rows)
    assert row["n"] == 4 and row["n_failed"] == 1
    assert row["acc_10deg10cm"] == pytest.approx(25.0)   # only (5 deg, 2 cm)
    assert row["iou25"] == pytest.approx(50.0)           # 0.9 and 0.5 of 4
    assert row["iou25_se"] == pytest.approx(100 * math.sqrt(0.5 * 0.5 / 4))
    assert row["r_err_deg"] == pytest.approx(11.0)       # mean of 5, 20, 8
    assert row["t_err_cm"] == pytest.approx(6.0)
    assert row["t_err_cm_se"] == pytest.approx(np.std([2.0, 4.0, 12.0], ddof=1) / math.sqrt(3))


@pytest.fixture(scope="module")
def category_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("category_run")
    table = category.run_category("tiny", out, seed=0, epochs=1, progress=False)
    return out, table


def test_tiny_run_evaluates_unseen_instances_and_the_table_equals_the_csv(category_run):
    out, table = category_run
    with open(out / "category.csv") as f:
        rows = list(csv.DictReader(f))
    objects = read_category_objects(out / "data")
    assert rows and all(objects[int(r["obj_id"])]["role"] == "test" for r in rows)
    assert [t["method"] for t in table] == list(category.METHODS)
    for t in table:
        mine = [r for r in rows if r["method"] == t["method"]]
        s = category_summary([float(r["r_err_deg"]) for r in mine],
                             [float(r["t_err_cm"]) / 100 for r in mine],
                             [float(r["iou"]) for r in mine])
        assert t["n"] == len(mine)
        assert t["acc_10deg10cm"] == pytest.approx(100 * s["acc_10deg10cm"])
        assert t["iou25"] == pytest.approx(100 * s["iou25"])
        assert t["r_err_deg"] == pytest.approx(s["r_err_deg"])
        assert t["t_err_cm"] == pytest.approx(100 * s["t_err_m"])
        p = t["iou25"] / 100
        assert t["iou25_se"] == pytest.approx(100 * math.sqrt(p * (1 - p) / t["n"]))
    with open(out / "category_per_category.csv") as f:
        per = list(csv.DictReader(f))
    for t in table:
        mine = [p for p in per if p["method"] == t["method"]]
        assert sum(int(p["n"]) for p in mine) == t["n"]
        hits = sum(float(p["iou25"]) * int(p["n"]) for p in mine) / 100
        assert hits == pytest.approx(t["iou25"] * t["n"] / 100)
    md = (out / "category.md").read_text()
    assert "| 21.4 | 92.1 | 20.9 | 9.6 |" in md and "| 12.8 | 61.7 | 33.5 | 19.3 |" in md
    assert f"{table[0]['iou25']:.1f} ± {table[0]['iou25_se']:.1f}" in md


def test_cli_verb_reuses_the_finished_run(category_run, capsys):
    out, table = category_run
    assert main(["category", "--profile", "tiny", "--out", str(out), "--epochs", "1",
                 "--quiet"]) == 0
    assert capsys.readouterr().out == category.format_category_table(table)
    with pytest.raises(SystemExit):
        main(["category", "--profile", "nope", "--out", str(out)])


def test_reproduce_category_puts_the_table_in_the_report(category_run, tmp_path, capsys):
    import shutil

    out, table = category_run
    for part in ("data", "runs"):  # the finished tiny experiment: reproduce reuses it
        shutil.copytree(out / part, tmp_path / "category" / part)
    assert main(["reproduce", "--profile", "tiny", "--out", str(tmp_path), "--variants",
                 "stablepose", "--classical", "none", "--epochs", "1", "--category",
                 "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert printed.endswith(category.format_category_table(table))
    report = (tmp_path / "report.md").read_text()
    assert "## Category-level pose on unseen instances (profile tiny, seed 0)" in report
    assert category.format_category_table(table) in report
    assert "`category/category_per_category.csv`" in report
    assert (tmp_path / "category" / "category.csv").read_text() == (out / "category.csv"
                                                                   ).read_text()
    assert "| category-level experiment |" in report
