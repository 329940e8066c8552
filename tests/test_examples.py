"""Every script in examples/ runs (with ``--quick``; every example must accept it), and prints
the figures it prints today, within tolerances.

Each example has a checker below that reads its output: exact figures where the computation is
exact and seeded (solver energies, the UAI model), tolerances where a network or a fit is
involved (the keypoint CNN's chairs, the camera estimate, the bench's mockup). A new example
without a checker must still run and print something.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
TIMEOUT_S = 240  # per script, on a loaded 2-core machine
NUM = r"[-+]?\d+(?:\.\d+)?"


def _find(pattern: str, out: str) -> re.Match:
    m = re.search(pattern, out, flags=re.M)
    assert m, f"no line matching {pattern!r} in:\n{out}"
    return m


def _wrap_deg(a: float) -> float:
    return abs((a + 180.0) % 360.0 - 180.0)


# ------------------------------------------------------------------ checkers (stdout, folder)
def check_build_and_solve(out: str, cwd: Path) -> None:
    _find(r"^FactorGraph\(n_variables=12, max_states=3, pairwise=17, higher=1, hard=yes\)$", out)
    rows = {m[1]: m for m in re.finditer(
        rf"^(\w+)\s+({NUM}|-)\s+({NUM}|-)\s+(\w+)\s+({NUM})$", out, flags=re.M)}
    assert "bruteforce" in rows, out
    optimum = float(rows["bruteforce"][2])
    assert optimum == pytest.approx(-1.832911, abs=1e-6)
    proven = [n for n, m in rows.items() if m[4] == "OPTIMAL"]
    assert {"bruteforce", "cpsat", "elimination", "hybrid", "milp"} <= set(proven), out
    for m in rows.values():
        if m[2] == "-":
            assert m[4] == "unsupported", m[0]
            continue
        e = float(m[2])
        assert e >= optimum - 1e-6, m[0]  # nobody beats the optimum
        if m[4] == "OPTIMAL":
            assert e == pytest.approx(optimum, abs=1e-5), m[0]
        if m[3] != "-":
            assert float(m[3]) <= optimum + 1e-5, m[0]  # bounds are lower bounds
    assert float(rows["icm"][2]) == pytest.approx(-1.661419, abs=1e-5)  # a local optimum


def check_estimate_camera(out: str, cwd: Path) -> None:
    t = _find(rf"^rendered room: true pitch ({NUM}) deg, roll ({NUM}) deg, focal ({NUM}) px", out)
    e = _find(rf"^pitch ({NUM}) deg, roll ({NUM}) deg, focal ({NUM}) px .*confidence ({NUM})", out)
    tp, tr, tf = map(float, t.groups())
    ep, er, ef, conf = map(float, e.groups())
    assert (tp, tr, tf) == (34.7, 0.8, 234.0)  # the rendered room (seeded)
    assert ep == pytest.approx(35.6, abs=0.3) and er == pytest.approx(-0.1, abs=0.3)
    assert ef == pytest.approx(223, abs=3) and conf == pytest.approx(0.77, abs=0.05)
    assert abs(ep - tp) < 2 and abs(er - tr) < 2 and abs(ef / tf - 1) < 0.1
    assert (cwd / "rendered_camera.png").is_file()


def check_find_chairs(out: str, cwd: Path) -> None:
    s = _find(r"^(\d+) chairs \((\d+) in round 1\)$", out)
    n, n1 = int(s[1]), int(s[2])
    assert n == n1  # --quick: one round of selection
    assert 4 <= n <= 8, out  # 6 with the shipped network
    assert len(re.findall(r"^  chair at x=", out, flags=re.M)) == n
    m = _find(rf"^LocAng precision ({NUM}), recall ({NUM}) against (\d+) chairs", out)
    assert int(m[3]) == 5  # the demo scene's ground truth
    assert float(m[1]) == pytest.approx(0.17, abs=0.2) and float(m[2]) == pytest.approx(0.2, abs=0.2)
    folder = cwd / "find_chairs_out"
    for f in ("overlay.png", "topview.png", "mockup.json", "mockup.obj"):
        assert (folder / f).is_file(), f
    assert len(json.loads((folder / "mockup.json").read_text())["objects"]) == n


def check_new_object_class(out: str, cwd: Path) -> None:
    _find(r"^ObjectClass\('bench', K=8, models=30, .*priors=\['bench'\]\)", out)
    _find(r"^Candidates\(n=20, bench: 20\)$", out)
    for j in (0, 1):  # the nearest candidate to each true bench
        m = _find(rf"^bench {j}: nearest candidate #\d+ at ({NUM}) m, ({NUM}) deg", out)
        assert float(m[1]) < 0.05 and float(m[2]) < 5
    nll = float(_find(rf"^prior NLL of the two true benches: ({NUM})", out)[1])
    assert nll == pytest.approx(-3.013, abs=0.01)
    # through inference: the first round's factor graph has one variable per candidate
    _find(r"^round 1: FactorGraph\(n_variables=20, max_states=2, pairwise=\d+, .*hard=yes\)$", out)
    _find(r"^2 benchs? \(2 in round 1\)$", out)
    for j in (0, 1):  # the mockup finds both benches where they are
        m = _find(rf"^bench {j}: mockup object at ({NUM}) m, ({NUM}) deg, scale ({NUM}), "
                  r"model bench-\d+, round 1$", out)
        assert float(m[1]) < 0.05 and float(m[2]) < 5 and 0.7 < float(m[3]) < 1.3


def check_read_uai(out: str, cwd: Path) -> None:
    _find(r"^demo\.uai: 4 variables, states \[2, 3, 2, 2\], 3 pairwise, hard constraints: True$", out)
    m = _find(rf"^cpsat: energy ({NUM}) \(-sum ln f\), status OPTIMAL, bound ({NUM}), "
              r"labels \[1, 1, 1, 0\]$", out)
    assert float(m[1]) == pytest.approx(0.972861, abs=1e-6)
    assert float(m[2]) == pytest.approx(float(m[1]), abs=1e-5)
    _find(r"^bruteforce: energy 0\.972861, labels \[1, 1, 1, 0\]$", out)
    _find(r"^written and read back: energy of the MAP labeling 0\.972861$", out)


def check_solver_study(out: str, cwd: Path) -> None:
    rows = {}
    for line in out.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 11 and cells[0] == "chairs":
            rows[(int(cells[1]), cells[2])] = cells
    assert set(rows) == {(n, s) for n in (30, 100) for s in ("hybrid", "icm", "qpbo")}, out
    for n, energy in ((30, -29.5092), (100, -136.4185)):  # seeded instances, proven optima
        h = rows[(n, "hybrid")]
        assert float(h[5]) == pytest.approx(energy, abs=1e-3)
        assert h[6] == "0.000%" and h[8] == "1/1" and h[10] == "OPTIMAL/completed"
        for s in ("icm", "qpbo"):  # heuristics: never below the optimum
            assert float(rows[(n, s)][5]) >= energy - 1e-3
            assert float(rows[(n, s)][6].rstrip("%")) >= 0
    plots = _find(r"^plots: (\S+) (\S+)$", out)
    assert Path(plots[1]).is_file() and Path(plots[2]).is_file()


CHECKS = {
    "build_and_solve.py": check_build_and_solve,
    "estimate_camera.py": check_estimate_camera,
    "find_chairs.py": check_find_chairs,
    "new_object_class.py": check_new_object_class,
    "read_uai.py": check_read_uai,
    "solver_study.py": check_solver_study,
}


def test_examples_exist():
    names = {p.name for p in EXAMPLES}
    assert {"build_and_solve.py", "read_uai.py", "new_object_class.py"} <= names


def test_every_example_has_a_checker():
    missing = sorted({p.name for p in EXAMPLES} - set(CHECKS))
    assert not missing, f"examples whose printed figures no test checks: {missing}"


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_runs_quick(script, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    try:
        r = subprocess.run(
            [sys.executable, str(script), "--quick"],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"{script.name} --quick took longer than {TIMEOUT_S} s")
    assert r.returncode == 0, f"{script.name} failed:\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    assert r.stdout.strip(), f"{script.name} printed nothing"
    check = CHECKS.get(script.name)
    if check is not None:
        check(r.stdout, tmp_path)
