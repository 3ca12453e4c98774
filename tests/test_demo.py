import numpy as np
import pytest

from stablepose import cli, demo
from stablepose.data.bop import sample_surface
from stablepose.data.shapes import make_part
from stablepose.data.symmetry import symmetry_transforms
from stablepose.geometry import make_transform, random_rotation, rotation_about_axis
from stablepose.inference import ROUTE_NAMES, STATUS_OK


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    return demo.run_demo(seed=0, out=tmp_path_factory.mktemp("demo"))


def test_shipped_checkpoint_loads():
    assert demo.DEFAULT_CHECKPOINT.is_file()
    from stablepose.train import load_run

    net, config = load_run(demo.DEFAULT_CHECKPOINT)
    assert config.profile in ("tiny", "cpu") and not net.training


def test_shipped_checkpoint_is_the_cpu_profiles_network():
    """The checkpoint README's recipe is `stablepose train --profile cpu`: the profile and the
    shipped network must not drift apart (max_symmetries is raised to the data's at train time)."""
    from dataclasses import asdict

    from stablepose.train import default_config, load_run

    _, config = load_run(demo.DEFAULT_CHECKPOINT)
    profile = default_config("cpu")
    assert {k for k, v in asdict(config).items() if getattr(profile, k) != v} == {
        "max_symmetries"}


def test_demo_one_ok_row_per_object(result):
    assert 4 <= len(result.objects) <= 6
    for k, o in enumerate(result.objects):
        assert o.index == k and o.status == STATUS_OK and o.route in ROUTE_NAMES
        assert np.isfinite(o.adi) and o.adi >= 0 and 0 <= o.rotation_deg <= 180
        assert o.correct == (o.mssd < 0.1 * o.diameter)
        assert o.adi_correct == (o.adi < 0.1 * o.diameter)
        assert o.mssd >= o.adi  # the worst point of the best truth, against mean nearest points
        assert (o.n_groups > 0) == (o.route == "stable groups")
        if o.route == "object fallback":
            assert o.n_patches < 3
    table = demo.format_table(result.objects).splitlines()
    rows = table[2:2 + len(result.objects)]
    assert [line.split()[1] for line in rows] == [o.name for o in result.objects]
    # The free-DoF column marks under-determined poses, and a footnote says what * means.
    assert [line.split()[-8] for line in rows] == [
        f"{o.free_dofs}{'*' if o.under_determined else ''}" for o in result.objects]
    flagged = [o for o in result.objects if o.under_determined]
    assert flagged, "seed 0 shows the d_shaft by one plane and a cylinder: 1 free DoF"
    assert len(table) == 3 + len(result.objects) and table[-1].startswith("* under-determined")
    assert result.figure.is_file() and result.figure.stat().st_size > 10_000
    assert result.figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_is_deterministic(result):
    again = demo.run_demo(seed=0, figure=False)
    assert again.figure is None
    for a, b in zip(result.objects, again.objects, strict=True):
        assert (a.name, a.route, a.n_patches, a.n_groups) == (b.name, b.route, b.n_patches,
                                                              b.n_groups)
        np.testing.assert_allclose([a.adi, a.mssd, a.rotation_deg, a.translation],
                                   [b.adi, b.mssd, b.rotation_deg, b.translation], rtol=1e-6,
                                   atol=1e-9)


def test_pose_errors_are_symmetry_aware():
    part = make_part("hex_nut")  # discrete symmetry: 6-fold plus flips
    info = demo.object_info(part)
    assert info["symmetry_class"] == "discrete" and info["diameter"] == part.diameter
    S = symmetry_transforms(info)
    T_gt = make_transform(random_rotation(np.random.default_rng(1)), [0.05, -0.02, 0.7])
    points = np.asarray(part.mesh.vertices)
    adi, mssd, rot, trans = demo.pose_errors(T_gt @ S[3], T_gt, points, S)
    assert adi < 1e-4 and mssd < 1e-6 and rot < 1e-6 and trans < 1e-9
    # Without the symmetry set the same pose is a large rotation error.
    _, mssd_plain, rot_plain, _ = demo.pose_errors(T_gt @ S[3], T_gt, points, S[:1])
    assert rot_plain > 30 and mssd_plain > 0.1 * part.diameter


def test_a_wrong_turn_passes_adi_but_not_the_demos_verdict():
    """A hex nut turned 30 degrees about its axis (halfway between two of its equivalents), in
    the right place: its surface lies near the true one (ADI forgives it), but its corners are
    far from theirs (MSSD does not)."""
    part = make_part("hex_nut")
    info = demo.object_info(part)
    S = symmetry_transforms(info)
    T_gt = make_transform(random_rotation(np.random.default_rng(2)), [0.0, 0.03, 0.8])
    turn = make_transform(rotation_about_axis([0, 0, 1], np.radians(30)), np.zeros(3))
    points = sample_surface(part.mesh, 2000, seed=0)
    adi, mssd, rot, _ = demo.pose_errors(T_gt @ turn, T_gt, points, S)
    o = demo.ObjectResult(0, part.name, part.obj_id, "discrete", 1.0, STATUS_OK,
                          "stable groups", 5, 3, part.diameter, adi, mssd, rot, 0.0, 0.0,
                          T_gt @ turn, T_gt)
    assert rot == pytest.approx(30.0, abs=1e-6)
    assert o.adi_correct and not o.correct


def test_demo_verb_prints_the_table(tmp_path, capsys):
    assert cli.main(["demo", "--seed", "3", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "poses correct" in out and (tmp_path / "demo.png").is_file()
    assert cli.main(["demo", "--checkpoint", str(tmp_path / "missing.pt")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
