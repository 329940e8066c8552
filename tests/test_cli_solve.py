"""``seethrough solve``."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

import solvers
from factors import read_uai, write_uai
from seethrough_pgm.cli import main
from solvers.families import chairs, random_graph


@pytest.fixture()
def model(tmp_path):
    g = random_graph(8, 11, n_states=(2, 3), n_higher=1, n_exclusions=2)
    p = tmp_path / "m.uai"
    write_uai(g, p)
    return p


@pytest.mark.parametrize("solver", ["cpsat", "milp", "bruteforce"])
def test_json_output_matches_bruteforce(model, capsys, solver):
    rc = main(["solve", str(model), "--solver", solver, "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"energy", "status", "stop_reason", "bound", "wall_time", "labels"}
    assert out["stop_reason"] == "completed"
    g = read_uai(model)
    ref = solvers.solve(g, "bruteforce")
    assert out["status"] == "OPTIMAL"
    assert out["energy"] == pytest.approx(ref.energy, abs=1e-5)
    assert g.energy(np.array(out["labels"])) == pytest.approx(out["energy"])
    assert out["bound"] <= out["energy"] + 1e-9


def test_text_output_and_time_limit(tmp_path, capsys):
    p = tmp_path / "c.uai"
    write_uai(chairs(60, 1), p)
    assert main(["solve", str(p), "--solver", "cpsat", "--time-limit", "20"]) == 0
    out = capsys.readouterr().out
    for key in ("energy", "status", "bound", "time", "labels"):
        assert key in out
    assert main(["solve", str(p), "--solver", "icm", "--param", 'start="zeros"']) == 0


@pytest.mark.parametrize(
    "content, args, match",
    [
        (None, [], "no such file"),
        ("MARKOV\n2\n2 2\n1\n2 0 1\n\n4\n0.1 0.2 zz 0.4\n", [], r"bad\.uai:8: "),
        ("MARKOV\n1\n2\n1\n1 0\n2\n0.5 0.5\n", ["--solver", "nope"], "unknown solver"),
        (
            "MARKOV\n1\n2\n1\n1 0\n2\n0.5 0.5\n",
            ["--solver", "bruteforce", "--time-limit", "1"],
            "no time limit",
        ),
        # today's -1 / nan returned TIME_LIMIT with energy 0: refused before any work
        ("MARKOV\n1\n2\n1\n1 0\n2\n0.5 0.5\n", ["--time-limit", "-1"], r"--time-limit .*-1"),
        ("MARKOV\n1\n2\n1\n1 0\n2\n0.5 0.5\n", ["--time-limit", "nan"], r"--time-limit .*nan"),
        ("MARKOV\n1\n2\n1\n1 0\n2\n0.5 0.5\n", ["--time-limit", "inf"], r"--time-limit .*inf"),
        ("MARKOV\n1\n2\n1\n1 0\n2\n0.5 0.5\n", ["--solver", "icm", "--param", "max_iter=-2"],
         r"max_iter must be >= 0, got -2"),
        ("MARKOV\n1\n2\n1\n1 0\n2\n0.5 0.5\n", ["--solver", "icm", "--param", "max_iter=\"x\""],
         r"max_iter must be an integer"),
        ("MARKOV\n1\n2\n1\n1 0\n2\n0.5 0.5\n", ["--solver", "icm", "--param", "nope=1"],
         r"no parameter 'nope'"),
        ("MARKOV\n1\n2\n1\n1 0\n2\n0.5 0.5\n", ["--solver", "icm", "--param", "start=\"up\""],
         r"start must be one of"),
        # declared sizes past the cap are refused before anything is allocated (22 bytes that
        # used to take gigabytes)
        ("MARKOV\n1\n1000000000\n1\n1 0\n", [], r"bad\.uai:1: model too large"),
        ("MARKOV\n2\n4000 4000\n1\n2 0 1\n", [], r"model too large"),
    ],
)
def test_errors_exit_2_with_one_line(tmp_path, capsys, content, args, match):
    p = tmp_path / "bad.uai"
    if content is not None:
        p.write_text(content)
    assert main(["solve", str(p), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert re.search(match, err), err
    assert str(p) in err or "solver" in err or "--time-limit" in err


def test_console_script_infeasible(tmp_path):
    p = tmp_path / "inf.uai"
    p.write_text("MARKOV\n1\n2\n1\n1 0\n2\n0 0\n")
    r = subprocess.run(
        [sys.executable, "-m", "seethrough_pgm.cli", "solve", str(p), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["status"] == "INFEASIBLE" and out["energy"] == "inf"


def test_json_stop_reason_and_wall_time_within_limit(tmp_path, capsys):
    from solvers.families import third_order

    p = tmp_path / "t.uai"
    write_uai(third_order(200, 0, n_states=5), p)
    assert main(["solve", str(p), "--solver", "cpsat", "--time-limit", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] in ("FEASIBLE", "OPTIMAL") and out["stop_reason"] in ("time_limit", "completed")
    assert out["wall_time"] <= 0.5 + 0.5


def test_list_solvers(capsys):
    assert main(["solve", "--list"]) == 0
    names = capsys.readouterr().out.split()
    assert {"cpsat", "milp", "icm", "bruteforce"} <= set(names)
    assert main(["solve"]) == 2
