"""The command line: every command registered, and the demo (the README's main job) end to end
on a shrunken case."""
import json
import os

import pytest

from yade_fe2 import cli
from yade_fe2.commands import demo


def test_every_command_has_help(capsys):
    for name in cli.COMMANDS:
        with pytest.raises(SystemExit) as exc:
            cli.main([name, "--help"])
        assert exc.value.code == 0
        assert name in capsys.readouterr().out


def test_demo_is_an_fe2_biaxial_run_with_gem_cells(tmp_path):
    args = cli.build_parser().parse_args(["demo", "--out", str(tmp_path), "--workers", "2"])
    fe2 = cli.build_parser().parse_args(demo.fe2_argv(args))
    assert (fe2.command, fe2.case, fe2.law, fe2.workers) == ("fe2", "biaxial", "gem", 2)
    assert fe2.out == str(tmp_path) and fe2.overwrite and not fe2.resume


def test_demo_end_to_end_on_a_small_case(tmp_path, monkeypatch, capsys):
    case = list(demo.CASE)
    for key, value in (("--mesh", "1x1"), ("--grains", "30"), ("--steps", "2"), ("--axial-strain", "0.002")):
        case[case.index(key) + 1] = value
    monkeypatch.setattr(demo, "CASE", tuple(case))
    out = str(tmp_path / "demo")
    assert cli.main(["demo", "--out", out, "--workers", "1", "--quiet", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["points"] == 4 and summary["steps"] == 2
    # compression loading from the isotropic state: a positive deviator
    assert summary["peak_deviator"] > 0
    for name in ("curve.csv", "curve.png", "mesh.pvd", "results.h5", "gamma_max.png", "checkpoint.pkl"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    # a second demo into the same folder starts afresh rather than failing on the old checkpoint
    assert cli.main(["demo", "--out", out, "--workers", "1", "--quiet"]) == 0
