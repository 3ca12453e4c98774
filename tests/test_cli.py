import subprocess
import sys

from stablepose import cli


def test_help_lists_verbs(capsys):
    assert cli.main([]) == 0
    out = capsys.readouterr().out
    assert "stability" in out


def test_stability_verb_prints_expected_dof_counts(capsys):
    assert cli.main(["stability", "--points", "800"]) == 0
    out = capsys.readouterr().out
    rows = {line[:24].strip(): line.split()[-2:] for line in out.splitlines()
            if line[:24].strip() in {"plane", "cylinder", "sphere", "two planes",
                                     "three orthogonal planes", "box"}}
    dofs = {name: int(vals[0]) for name, vals in rows.items()}
    assert dofs == {"plane": 3, "cylinder": 2, "sphere": 3, "two planes": 1,
                    "three orthogonal planes": 0, "box": 0}
    assert float(rows["box"][1]) > 0.5 and float(rows["plane"][1]) < 0.01


def test_bad_arguments_give_a_message_not_a_traceback(capsys, tmp_path):
    assert cli.main(["stability", "--points", "-3"]) == 2
    assert "n_points: expected an integer >= 6" in capsys.readouterr().err
    (tmp_path / "a_file").write_text("")
    assert cli.main(["generate", "--out", str(tmp_path / "a_file" / "data")]) == 2
    assert "stablepose generate: error:" in capsys.readouterr().err
    assert cli.main(["demo", "--seed", "-1", "--out", str(tmp_path / "demo")]) == 2
    assert "seed: expected an integer >= 0" in capsys.readouterr().err


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "stablepose.cli", "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "stability" in out
