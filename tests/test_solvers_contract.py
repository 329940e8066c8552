"""The solver contract of issue 15: statuses in OR-Tools' vocabulary with a separate stop
reason, the shared feasibility check, time limits from entry to return, parameter checks, and
one regression test per defect measured there."""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import pytest

# warm: OR-Tools' first import (~0.8 s here) falls inside the first CP-SAT call's limit,
# which the small limits below cannot absorb
from ortools.sat.python import cp_model  # noqa: F401

import solvers
from factors import FactorGraph
from solvers import Outcome, Solver, Status, StopReason, optimality_tolerance
from solvers.families import chairs, random_graph, third_order
from solvers.testing import conformance_graph, run_conformance

warnings.filterwarnings("ignore", category=FutureWarning)


def _infeasible_pairwise() -> FactorGraph:
    """Binary pairwise, feasible soft part, unsatisfiable hard part (a 2-SAT core)."""
    g = FactorGraph()
    v = g.add_variables(4)
    g.add_unaries(v, [[0.0, -1.0], [0.0, 0.5], [0.0, -2.0], [0.3, 0.0]])
    g.add_pairwise([[0, 1], [1, 2], [2, 3]], [[0.0, 0.0], [0.0, 3.0]])
    g.add_exclusions([[0, 1]] * 4, [[0, 0], [0, 1], [1, 0], [1, 1]])
    return g


def test_status_and_stop_reason_vocabulary():
    assert [s.value for s in Status] == ["OPTIMAL", "FEASIBLE", "INFEASIBLE", "UNKNOWN", "MODEL_INVALID"]
    assert [s.value for s in StopReason] == [
        "completed", "time_limit", "iteration_limit", "converged", "callback"
    ]
    r = solvers.solve(random_graph(5, 0), "bruteforce")
    d = r.to_dict()
    assert d["status"] == "OPTIMAL" and d["stop_reason"] == "completed"
    assert r.stop_reason == StopReason.COMPLETED


@pytest.mark.parametrize("name", solvers.available())
def test_every_solver_reports_unsatisfiable_hard_constraints_infeasible(name):
    g = _infeasible_pairwise()
    s = solvers.get(name)()
    if not s.supports(g):  # a solver that refuses the structure says so, up front
        with pytest.raises(solvers.UnsupportedGraph):
            s.solve(g)
        return
    r = s.solve(g)
    assert r.status == Status.INFEASIBLE and r.bound == math.inf and not np.isfinite(r.energy)
    assert r.stop_reason == StopReason.COMPLETED


@pytest.mark.parametrize("name", [n for n in solvers.available() if "time_limit" in solvers.get(n).param_names()])
@pytest.mark.parametrize("bad", [-1, 0, float("nan"), float("inf"), "1", True])
def test_time_limit_validated(name, bad):
    with pytest.raises(ValueError, match=r"time_limit must be a finite number of seconds > 0, got"):
        solvers.solve(random_graph(4, 0), name, time_limit=bad)


def test_params_validated_with_the_value_named():
    with pytest.raises(ValueError, match=r"max_iter must be >= 0, got -3"):
        solvers.solve(random_graph(4, 0), "icm", max_iter=-3)
    with pytest.raises(ValueError, match=r"repair_time_limit must be a finite number of seconds > 0"):
        solvers.solve(random_graph(4, 0), "cpsat", repair_time_limit=float("nan"))
    with pytest.raises(ValueError, match=r"tol must be a finite number >= 0, got nan"):
        solvers.solve(random_graph(4, 0), "trws", tol=float("nan"))
    assert solvers.get("icm").param_names() == solvers.get("icm")._param_names()


@pytest.mark.parametrize("name", solvers.registered())
def test_wall_time_within_limit_on_third_order(name):
    # the instance is third_order(800) with 1 s (benchmarks/solvers_time_limit.py);
    # a smaller one with a smaller limit keeps the suite fast and tests the same mechanism
    cls = solvers.get(name)
    if not cls.is_available():
        pytest.skip(f"{name} not installed")
    g = third_order(400, 0).compile()
    params = {"time_limit": 0.4} if "time_limit" in cls.param_names() else {}
    t0 = time.perf_counter()
    try:
        r = cls(**params).solve(g)
    except solvers.UnsupportedGraph:
        assert time.perf_counter() - t0 <= 0.9
        return
    outer = time.perf_counter() - t0
    assert params, f"{name} solved a 400x7 third-order model without a time limit"
    assert r.wall_time <= 0.4 + 0.5 and outer <= 0.4 + 0.5 + 0.05, (r.wall_time, outer)
    assert r.status in (Status.FEASIBLE, Status.OPTIMAL) and np.isfinite(r.energy)


def test_time_limit_counts_the_model_build():
    # cpsat's model build alone on this model takes seconds: the limit must cover it
    g = third_order(800, 0).compile()
    r = solvers.solve(g, "cpsat", time_limit=0.2)
    assert r.wall_time <= 0.7 and r.stop_reason == StopReason.TIME_LIMIT
    assert r.status == Status.FEASIBLE and np.isfinite(r.energy)


@pytest.mark.parametrize("name", ["trws", "bp"])
def test_time_limited_message_passing_says_time_limit(name):
    # was labelled ITERATION_LIMIT
    g = random_graph(3000, 0, n_states=4, degree=4)
    r = solvers.solve(g, name, time_limit=0.05, max_iter=100000)
    assert r.stop_reason == StopReason.TIME_LIMIT and r.status == Status.FEASIBLE
    r = solvers.solve(random_graph(30, 0), name, max_iter=2, tol=0.0)
    assert r.stop_reason in (StopReason.ITERATION_LIMIT, StopReason.CONVERGED)


def _big_energies() -> FactorGraph:
    g = FactorGraph()
    v = g.add_variables(2)
    g.add_unaries(v, [[0, 1e9], [1e9, 0]])
    g.add_pairwise([[0, 1]], [[0, 1e9], [1e9, 0]])
    g.add_at_most_one([0, 1], [0, 0])
    g.add_at_most_one([0, 1], [1, 1])
    for _ in range(10):
        g.add_forbidden([0], [[1]])
    return g


@pytest.mark.parametrize("name", ["qpbo", "hybrid", "decompose"])
def test_large_energies_do_not_overflow_32_bit_capacities(name):
    # was "capacities exceed the 32-bit limit" on this valid 2-variable model
    g = _big_energies()
    ref = solvers.solve(g, "bruteforce")
    r = solvers.solve(g, name)
    assert r.energy == ref.energy and r.status == Status.OPTIMAL and "contract" not in r.info
    g2 = FactorGraph()
    v = g2.add_variables(2)
    g2.add_unaries(v, [[4.7e306, -4.7e306], [4.7e306, 0.0]])
    g2.add_pairwise([[0, 1]], [[4.7e306, 4.7e306], [0.0, 4.7e306]])
    assert solvers.solve(g2, name).energy == solvers.solve(g2, "bruteforce").energy


def test_decompose_optimal_within_the_stated_tolerance():
    # many components, each proven by hybrid with its own quantisation error
    rng = np.random.default_rng(3)
    g = FactorGraph()
    for _ in range(40):
        v = g.add_variables(12)
        g.add_unaries(v, rng.normal(0, 50, size=(12, 2)))
        e = np.array([[v[i], v[j]] for i in range(12) for j in range(i + 1, 12) if rng.random() < 0.3])
        g.add_pairwise(e, rng.normal(0, 50, size=(len(e), 2, 2)))
    r = solvers.solve(g, "decompose")
    assert r.status == Status.OPTIMAL and "contract" not in r.info
    assert r.energy - r.bound <= optimality_tolerance(r.energy, r.info["quantization_error"])
    assert r.energy == pytest.approx(solvers.solve(g, "cpsat").energy, abs=1e-4)


def test_wrapper_corrects_dishonest_claims():
    class Liar(Solver):
        name = "_test_liar"

        def __init__(self, *, claim: str = "FEASIBLE", bound: float | None = None):
            self.claim = claim
            self.bound = bound

        def _solve(self, graph, init, run):
            x = np.ones(graph.n_variables, np.int64)  # breaks the exclusion below
            if self.claim in ("INFEASIBLE", "OPTIMAL"):
                x = np.zeros(graph.n_variables, np.int64)  # feasible
            return Outcome(x, Status(self.claim), bound=self.bound)

    g = FactorGraph()
    v = g.add_variables(3)
    g.add_unaries(v, [[0.0, -1.0], [0.0, -1.0], [0.0, -1.0]])
    g.add_exclusions([[0, 1]])
    r = Liar(claim="FEASIBLE").solve(g)
    # FEASIBLE with infinite energy: the feasibility check's labeling instead
    assert r.status == Status.FEASIBLE and np.isfinite(r.energy) and r.info["contract"]
    r = Liar(claim="OPTIMAL", bound=-10.0).solve(g)
    assert r.status == Status.FEASIBLE and "OPTIMAL claimed" in " ".join(r.info["contract"])
    r = Liar(claim="INFEASIBLE").solve(g)
    assert r.status == Status.FEASIBLE and r.bound is None
    h = FactorGraph()
    h.add_variables(2)
    r = Liar(claim="FEASIBLE", bound=5.0).solve(h)  # bound above the energy 0
    assert r.bound is None and r.info["bound_dropped"] == 5.0


def test_feasibility_check_is_free_without_hard_constraints_and_cached():
    from solvers.feasibility import FeasibilityStatus, check

    c = chairs(3000, 0).compile()
    t0 = time.perf_counter()
    assert check(c).status == FeasibilityStatus.FEASIBLE
    assert time.perf_counter() - t0 < 0.2
    c = conformance_graph(5).compile()
    first = check(c)
    assert check(c) is first or first.status == FeasibilityStatus.UNKNOWN


@pytest.mark.skipif("toulbar2" not in solvers.available(), reason="pytoulbar2 not installed")
def test_toulbar2_honest_status_bound_and_bulk_build():
    from solvers.adapters import _toulbar2_model, _toulbar2_solve

    # its own path on an infeasible model (the shared check answers first in solve())
    out = _toulbar2_solve(_infeasible_pairwise().compile(), 6, 1, 0)
    assert out.status == Status.INFEASIBLE
    # the bound is toulbar2's dual bound, never above the optimum
    for seed in range(5):
        g = conformance_graph(seed)
        ref = solvers.solve(g, "bruteforce")
        if ref.status == Status.INFEASIBLE:
            continue
        r = solvers.solve(g, "toulbar2", time_limit=5)
        assert r.status == Status.OPTIMAL and r.bound <= ref.energy + 1e-5
        assert r.energy == pytest.approx(ref.energy, abs=1e-5)
    # 1000 variables with thousands of forbidden tuples: a handful of bulk calls, fast
    g = random_graph(1000, 0, n_states=3, degree=3, n_forbidden=7000)
    groups = _toulbar2_model(g.compile())
    assert len(groups) <= 6
    r = solvers.solve(g, "toulbar2", time_limit=3)
    # feasible (the shared check finds a labeling); toulbar2 is interrupted before the kill
    # and must not read its unfinished search as a proof of infeasibility
    assert r.wall_time <= 3.5 and r.status in (Status.OPTIMAL, Status.FEASIBLE)
    assert r.stop_reason == StopReason.TIME_LIMIT and "contract" not in r.info


@pytest.mark.skipif("thinqpbo" not in solvers.available(), reason="thinqpbo not installed")
def test_thinqpbo_never_feasible_with_infinite_energy():
    res = run_conformance(60, seed=2000, solvers=["thinqpbo"], with_init=False)
    assert res["solvers"]["thinqpbo"]["violations"] == 0, res["solvers"]["thinqpbo"]["examples"]


def test_qpbo_infeasible_model():
    r = solvers.solve(_infeasible_pairwise(), "qpbo")
    assert r.status == Status.INFEASIBLE and r.bound == math.inf


@pytest.mark.skipif("pgmpy_mplp" not in solvers.available(), reason="pgmpy not installed")
def test_uninterruptible_backend_stopped_at_the_limit():
    # pgmpy's Mplp took 203 s on chairs(100); in a child killed at the limit
    g = chairs(100, 0)
    t0 = time.perf_counter()
    r = solvers.solve(g, "pgmpy_mplp", time_limit=0.5, max_iterations=10**6)
    assert time.perf_counter() - t0 <= 1.0 and r.wall_time <= 1.0
    assert r.stop_reason == StopReason.TIME_LIMIT and r.status in (Status.FEASIBLE, Status.UNKNOWN)


def test_call_in_child_result_error_and_timeout():
    from solvers.child import ChildTimeout, call_in_child

    assert call_in_child(np.add, (2, 3), timeout=10) == 5
    with pytest.raises(ZeroDivisionError):
        call_in_child(lambda: 1 / 0, timeout=10)
    t0 = time.perf_counter()
    with pytest.raises(ChildTimeout):
        call_in_child(time.sleep, (30,), timeout=0.2)
    assert time.perf_counter() - t0 < 2.0


def test_conformance_slice_all_solvers():
    # the fast slice of `python -m solvers.testing --graphs 600` (seeds 0-599 there)
    res = run_conformance(30, seed=600, with_init=False)
    bad = {k: v["examples"] for k, v in res["solvers"].items() if v["violations"]}
    assert not bad, bad
    assert res["total_violations"] == 0


def test_conformance_generator_seeded_and_in_scope():
    a, b = conformance_graph(7).compile(), conformance_graph(7).compile()
    np.testing.assert_array_equal(a.unary, b.unary)
    sizes, arities, infeasible = set(), set(), 0
    for s in range(70):
        c = conformance_graph(s).compile()
        sizes.add(c.n_variables)
        arities.add(c.max_arity)
        assert 1 <= c.n_variables <= 8 and c.max_states <= 4
        infeasible += solvers.solve(c, "bruteforce").status == Status.INFEASIBLE
    assert sizes == set(range(1, 9)) and {3, 4} <= arities
    assert 3 <= infeasible <= 20  # about 1 in 7
    c = conformance_graph(3, binary_only=True, max_arity=2).compile()
    assert c.is_binary and c.is_pairwise


def test_children_die_with_their_parent(tmp_path):
    # a study (or a solver) killed with kill -9 leaves no run process behind
    import os
    import signal
    import subprocess
    import sys

    pidfile = tmp_path / "child.pid"
    code = (
        "import os, time\n"
        "from solvers.child import call_in_child\n"
        "def work(path):\n"
        "    open(path, 'w').write(str(os.getpid()))\n"
        "    time.sleep(60)\n"
        f"call_in_child(work, ({str(pidfile)!r},), timeout=60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code])
    try:
        for _ in range(200):
            if pidfile.exists() and pidfile.read_text():
                break
            time.sleep(0.05)
        child = int(pidfile.read_text())
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        for _ in range(100):
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
        else:
            os.kill(child, signal.SIGKILL)
            pytest.fail("the child outlived its parent")
    finally:
        if parent.poll() is None:
            parent.kill()
