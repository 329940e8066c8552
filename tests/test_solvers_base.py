"""The solver protocol, registry, built-in solvers, quantisation, families, conformance."""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest

import solvers
from factors import FactorGraph
from solvers import Outcome, Solver, Status, StopReason, UnsupportedGraph, register
from solvers.base import _REGISTRY
from solvers.families import chairs, chairs_instance, random_graph
from solvers.milp import lp_relaxation
from solvers.testing import check_solver

warnings.filterwarnings("ignore", category=FutureWarning)


def test_builtin_registry():
    av = solvers.available()
    for name in ("bruteforce", "cpsat", "icm", "milp"):
        assert name in av and name in solvers.registered()
    with pytest.raises(KeyError, match="unknown solver 'nope'"):
        solvers.get("nope")


@pytest.mark.parametrize("name", solvers.available())
def test_conformance(name):
    # every registered solver, including those other modules add
    check_solver(name, max_examples=12)


def test_register_custom_solver_and_protocol():
    @register
    class Zeros(Solver):
        name = "_test_zeros"

        def __init__(self, *, bias: int = 0, seed: int | None = None):
            self.bias = bias
            self.seed = seed

        def _solve(self, graph, init, run):
            run.report(np.zeros(graph.n_variables, np.int64))
            return Outcome(np.zeros(graph.n_variables, np.int64), Status.FEASIBLE)

    try:
        assert "_test_zeros" in solvers.available()
        g = random_graph(5, 0)
        r = solvers.solve(g, "_test_zeros", bias=3)
        assert r.energy == g.energy(np.zeros(5, np.int64)) and r.params == {"bias": 3, "seed": None}
        with pytest.raises(TypeError):
            solvers.solve(g, "_test_zeros", nonsense=1)
        with pytest.raises(TypeError, match="no parameter"):
            Zeros().set_params(nonsense=1)
        with pytest.raises(ValueError, match="already registered"):

            @register
            class Other(Solver):
                name = "_test_zeros"

        check_solver(Zeros, max_examples=5, hard=False)
    finally:
        _REGISTRY.pop("_test_zeros", None)


def test_result_is_frozen_and_json():
    g = random_graph(6, 1)
    r = solvers.solve(g, "bruteforce")
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.energy = 0.0
    with pytest.raises(ValueError):
        r.labels[0] = 1
    d = json.loads(json.dumps(r.to_dict()))
    assert set(d) >= {"energy", "status", "bound", "wall_time", "labels"}
    assert d["status"] == "OPTIMAL" and r.gap == 0.0


def test_bruteforce_refuses_large_graphs():
    g = random_graph(30, 0)
    with pytest.raises(UnsupportedGraph, match="labelings"):
        solvers.solve(g, "bruteforce")


def test_callback_stops_and_trace():
    g = chairs(200, 3)
    seen = []
    r = solvers.solve(g, "icm", callback=lambda p: seen.append(p) or True)
    assert r.status == Status.FEASIBLE and r.stop_reason == StopReason.CALLBACK and seen
    r = solvers.solve(g, "cpsat", time_limit=20, callback=lambda p: True)
    assert (r.status, r.stop_reason) in (
        (Status.FEASIBLE, StopReason.CALLBACK), (Status.OPTIMAL, StopReason.COMPLETED)
    )
    assert np.isfinite(r.energy)


def test_init_is_validated():
    g = random_graph(4, 0)
    with pytest.raises(ValueError, match="out of range"):
        solvers.solve(g, "icm", init=[0, 0, 0, 5])
    with pytest.raises(ValueError, match="needs init"):
        solvers.solve(g, "icm", start="given")


def test_icm_is_a_local_minimum_and_uses_init():
    g = random_graph(40, 5, n_states=(2, 4), n_higher=3)
    r = solvers.solve(g, "icm", start="zeros")
    c = g.compile()
    x = r.labels
    for v in range(c.n_variables):
        for s in range(int(c.n_states[v])):
            y = x.copy()
            y[v] = s
            assert c.energy(y) >= r.energy - 1e-9
    opt = solvers.solve(chairs(60, 2), "cpsat")
    r2 = solvers.solve(chairs(60, 2), "icm", start="given", init=opt.labels)
    assert r2.energy == pytest.approx(opt.energy)


def test_cpsat_hint_time_limit_and_params():
    g = chairs(300, 0)
    r = solvers.solve(g, "cpsat", time_limit=30, num_workers=1, linearization_level=2)
    assert r.status == Status.OPTIMAL and r.bound <= r.energy
    assert r.energy - r.bound <= 2 * r.info["quantization_error"] + 1e-9
    assert r.params["linearization_level"] == 2 and r.info["cpsat_status"] == "OPTIMAL"
    m = solvers.solve(g, "milp", time_limit=60)
    assert m.status == Status.OPTIMAL and m.energy == pytest.approx(r.energy, abs=1e-5)
    # the hint alone is returned when no time is left to improve on it
    h = solvers.solve(g, "cpsat", time_limit=30, init=r.labels)
    assert h.energy == pytest.approx(r.energy)


def test_cpsat_without_a_solution_returns_a_feasible_start(monkeypatch):
    from ortools.sat.python import cp_model

    # unaries favour both chairs of an exclusion: the unary argmin breaks it
    g = FactorGraph()
    g.add_variables(3)
    g.add_unary(0, [0.0, -1.0])
    g.add_unary(1, [0.0, -2.0])
    g.add_unary(2, [0.0, -0.5])
    g.add_exclusions([[0, 1]])
    assert not g.compile().is_feasible(g.compile().unary_argmin())
    # CP-SAT ending with no solution at all (a time limit hit before the first one)
    orig, calls = cp_model.CpSolver.solve, []

    def first_finds_nothing(self, model, cb=None):
        st = orig(self, model, cb)
        calls.append(st)
        return cp_model.UNKNOWN if len(calls) == 1 else st  # the repair's own solve runs as is

    monkeypatch.setattr(cp_model.CpSolver, "solve", first_finds_nothing)
    r = solvers.solve(g, "cpsat", time_limit=1.0)
    assert r.status == Status.FEASIBLE and r.stop_reason == StopReason.TIME_LIMIT
    assert np.isfinite(r.energy) and r.info["repaired"] == "FEASIBLE"
    assert r.labels[2] == 1 and r.labels[:2].sum() == 1  # one label changed


def test_cpsat_agrees_with_pgmpy_exact_map():
    from pgmpy.inference import VariableElimination

    import factors

    for seed in range(5):
        g = random_graph(7, seed, n_states=(2, 3), n_higher=1, n_exclusions=1, degree=2.5)
        mp = VariableElimination(factors.to_pgmpy(g)).map_query(show_progress=False)
        e_pg = g.energy(factors.labels_from_pgmpy(g, mp))
        r = solvers.solve(g, "cpsat")
        b = solvers.solve(g, "bruteforce")
        assert r.energy == pytest.approx(b.energy, abs=1e-5)
        assert e_pg == pytest.approx(b.energy, abs=1e-9)


def test_infeasible_status():
    g = FactorGraph()
    g.add_variables(2)
    g.add_forbidden([0], [[0]])
    g.add_forbidden([0], [[1]])
    for name in ("bruteforce", "cpsat", "milp", "icm"):
        r = solvers.solve(g, name)
        assert r.status == Status.INFEASIBLE and np.isinf(r.energy) and r.bound == np.inf


def test_quantize_error_bound():
    rng = np.random.default_rng(0)
    U = rng.normal(size=(20, 3))
    P = rng.normal(size=(15, 3, 3)) * 7
    q = solvers.quantize([U, P], resolution=0.05)
    assert q.scale == 20.0 and q.max_entry_error <= 0.025 + 1e-12
    for _ in range(50):
        iu = (np.arange(20), rng.integers(0, 3, 20))
        ip = (np.arange(15), rng.integers(0, 3, 15), rng.integers(0, 3, 15))
        exact = U[iu].sum() + P[ip].sum()
        approx = (q.values[0][iu].sum() + q.values[1][ip].sum()) / q.scale
        assert abs(exact - approx) <= q.max_error + 1e-12
    small = solvers.quantize([P], resolution=1e-9, max_total=1e6)
    assert np.abs(small.values[0]).max(axis=(1, 2)).sum() <= 1e6 and small.scale < 1e9
    with pytest.raises(ValueError, match="non-finite"):
        solvers.quantize([np.array([np.inf])])


def test_chairs_family():
    inst = chairs_instance(500, 4)
    again = chairs_instance(500, 4)
    np.testing.assert_array_equal(inst.positions, again.positions)
    np.testing.assert_array_equal(inst.pair_costs, again.pair_costs)
    assert inst.positions.min() >= 0 and inst.positions.max() <= np.sqrt(500)
    d = np.linalg.norm(inst.positions[inst.pairs[:, 0]] - inst.positions[inst.pairs[:, 1]], axis=1)
    assert d.max() < 1.5
    assert np.all(inst.pair_costs[inst.duplicate] >= 5) and np.all(
        inst.pair_costs[~inst.duplicate] <= 3
    )
    # non-submodular terms: positive both-kept costs (table [[0,0],[0,c]], c > 0)
    frac = np.mean(inst.pair_costs > 0)
    assert 0.4 < frac < 0.7
    assert np.std(inst.unary) == pytest.approx(2.0, rel=0.15)
    hard = chairs(500, 4, hard_duplicates=True).compile()
    assert len(hard.excl_vars) == inst.duplicate.sum() > 0
    assert len(hard.edges) == (~inst.duplicate).sum()


def test_lp_relaxation_bounds_and_is_tight_on_trees():
    g = chairs(80, 1)
    lp = lp_relaxation(g)
    opt = solvers.solve(g, "cpsat")
    assert lp.bound <= opt.energy + 1e-7
    # a tree (path) with arbitrary multi-state tables: the local polytope is tight
    rng = np.random.default_rng(3)
    t = FactorGraph()
    t.add_variables(8, 3)
    t.add_unaries(np.arange(8), rng.normal(size=(8, 3)))
    t.add_pairwise(np.stack([np.arange(7), np.arange(1, 8)], 1), rng.normal(size=(7, 3, 3)) * 3)
    b = solvers.solve(t, "bruteforce")
    assert lp_relaxation(t).bound == pytest.approx(b.energy, abs=1e-6)
    assert lp.marginals.shape == (80, 2)


def test_no_torch_and_all_exported():
    code = (
        "import sys, factors, solvers, solvers.testing, solvers.families, solvers.milp;"
        "import factors.interop, factors.uai, factors.density;"
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for name in solvers.__all__:
        assert hasattr(solvers, name)


def test_doctests():
    import doctest
    import importlib

    for name in (
        "factors.graph",
        "factors.convert",
        "factors.density",
        "solvers.base",
        "solvers.quantize",
        "solvers.families",
    ):
        mod = importlib.import_module(name)
        res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
        assert res.failed == 0 and res.attempted > 0, name


def test_check_solver_catches_broken_solvers():
    class ClaimsOptimal(Solver):
        name = "_test_claims_optimal"
        exact = True

        def __init__(self):
            pass

        def _solve(self, graph, init, run):
            return Outcome(graph.unary_argmin(), Status.OPTIMAL)

    class BadBound(Solver):
        name = "_test_bad_bound"

        def __init__(self):
            pass

        def _solve(self, graph, init, run):
            b = solvers.get("bruteforce")().solve(graph)
            return Outcome(b.labels, Status.FEASIBLE, bound=b.energy + 1.0)

    for cls in (ClaimsOptimal, BadBound):
        with pytest.raises(AssertionError):
            check_solver(cls, max_examples=20, hard=False)


def test_random_family_options():
    from solvers.families import make

    g = make("random", 30, 2, submodular=True, degree=4).compile()
    P = g.pairwise
    assert len(P) > 20
    assert np.all(P[:, 0, 0] + P[:, 1, 1] <= P[:, 0, 1] + P[:, 1, 0] + 1e-12)
    m = make("random", 12, 3, n_states=(2, 4), n_higher=2, n_forbidden=2, n_exclusions=1).compile()
    assert m.max_states <= 4 and m.max_arity == 3 and m.has_hard
    a = make("random", 12, 3).compile()
    b = make("random", 12, 3).compile()
    np.testing.assert_array_equal(a.pairwise, b.pairwise)
    with pytest.raises(KeyError, match="unknown family"):
        make("nope", 3)


@pytest.mark.parametrize("name", ["bruteforce", "cpsat", "icm", "milp"])
def test_degenerate_graphs(name):
    g = FactorGraph()
    g.add_constant(2.0)
    r = solvers.solve(g, name)
    assert r.energy == 2.0 and r.labels.shape == (0,)
    g = FactorGraph()
    g.add_variables(3, 1)
    g.add_unaries([0, 1, 2], [[1.0], [2.0], [0.5]])
    r = solvers.solve(g, name)
    assert r.energy == 3.5 and r.labels.tolist() == [0, 0, 0]


@pytest.mark.parametrize("doc", ["docs/factors.md", "docs/solvers.md"])
def test_doc_quickstart_runs(doc):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / doc).read_text()
    first = re.findall(r"```python\n(.*?)```", text, re.S)[0]
    exec(compile(first, doc, "exec"), {})


def test_icm_binary_fast_path_matches_generic_engine():
    from solvers.base import Run
    from solvers.icm import _BinaryICMEngine, _ICMEngine

    for s in range(10):
        g = random_graph(30, s, degree=3, n_exclusions=5, n_at_most_one=2, n_forbidden=3).compile()
        x0 = np.random.default_rng(s).integers(0, 2, 30)
        a = _ICMEngine(g, 0).run(x0, 100, Run(g, None, None))[0]
        b = _BinaryICMEngine(g, 0).run(x0, 100, Run(g, None, None))[0]
        np.testing.assert_array_equal(a, b)
    assert solvers.solve(chairs(50, 0), "icm").info["binary_fast_path"]
