"""Hybrid exact solver: roof-duality persistencies, then each residual component by the right
exact method for its shape.

1. QPBO (binary pairwise graphs, hard constraints as infinite arcs) fixes what it can.
2. The rest splits into connected components (the residual graph is small and fragmented on
   the chair-shaped family: ~1500 of 3000 variables in ~37 components of <= ~250).
3. Each component is minimised exactly:

   * ``elimination`` (min-sum variable elimination) when its greedy elimination width is at
     most ``max_width``: geometric components have width ~8-14, so this is the usual case and
     costs milliseconds;
   * else, for dense keep / drop components (exclusions only, few attractive pairs), the
     branch and bound of :mod:`solvers.selection` within a node limit;
   * else HiGHS (``milp``) when it has at most ``milp_max_size`` variables and ``milp`` is
     registered, else CP-SAT with the tuned parameters (1 worker, ``linearization_level=2``)
     and a hint from tabu search.

Graphs that are not binary pairwise skip step 1. ``OPTIMAL`` only when every component is
proven. The persistencies hold for the quantised energy, so the bound is the energy minus twice
the quantisation error (``info["quantization_error"]``), as for ``cpsat``.
"""

from __future__ import annotations

import os

import numpy as np

from factors import CompiledGraph, FactorGraph

from .base import Outcome, Run, Solver, Status, StopReason, get, register, registered
from .decompose import combine_status, combine_stop, graph_components, stated_error, subgraph
from .elimination import TooWide, eliminate, elimination_order, graph_tables
from .local_search import icm_arrays, tabu_arrays
from .pairwise import pairwise_problem, penalised
from .qpbo import complete, probe, reduce_by_roof_duality
from .qpbo_kernel import component_members, components
from .selection import selection_applies, selection_bnb

__all__ = ["Hybrid", "solve_binary_component"]


def _component_tables(u, e, t, hv, hs):
    """(scope, table) list with +inf for forbidden literal pairs / single states."""
    u = u.copy()
    single = hv[:, 0] == hv[:, 1]
    u[hv[single, 0], hs[single, 0]] = np.inf
    facs = [((i,), u[i]) for i in range(len(u))]
    facs += [((a, b), t[k]) for k, (a, b) in enumerate(e.tolist())]
    pr = np.flatnonzero(~single)
    for m in pr.tolist():
        a, b = int(hv[m, 0]), int(hv[m, 1])
        tab = np.zeros((2, 2))
        tab[hs[m, 0], hs[m, 1]] = np.inf
        facs.append(((a, b), tab) if a < b else ((b, a), tab.T.copy()))
    return facs


def solve_binary_component(u, e, t, hv, hs, *, max_width, milp_max_size, time_limit, seed, cpsat_params=None,
                           selection_node_limit=10_000, out_of_time=None):
    """Exact minimum of one binary pairwise component.

    Returns ``(labels, bound, status, method)``; ``bound`` excludes the component's constant.
    """
    m = len(u)
    links = np.concatenate([e, hv[hv[:, 0] != hv[:, 1]]]) if len(hv) else e
    try:
        order, width = elimination_order(m, links, max_width)
        facs = _component_tables(u, e, t, hv, hs)
        x, val = eliminate(np.full(m, 2), facs, order=order)
        if not np.isfinite(val):
            return x, np.inf, Status.INFEASIBLE, "elimination"
        return x, val, Status.OPTIMAL, "elimination"
    except TooWide:
        pass
    if selection_node_limit and selection_applies(u, e, t, hv, hs):
        # dense keep / drop components (crowded images): own branch and bound, a work limit
        xs, val, proven, _ = selection_bnb(u, e, t, hv, hs, node_limit=selection_node_limit,
                                           out_of_time=out_of_time)
        if proven:
            return xs, val, Status.OPTIMAL, "selection"
    g = FactorGraph()
    v = g.add_variables(m, 2)
    g.add_unaries(v, u)
    if len(e):
        g.add_pairwise(e, t)
    if len(hv):
        single = hv[:, 0] == hv[:, 1]
        if single.any():
            g.add_forbidden_batch(hv[single, :1], hs[single, :1])
        if (~single).any():
            g.add_exclusions(hv[~single], hs[~single])
    from .pairwise import PairwiseProblem

    rp = PairwiseProblem(np.full(m, 2), u, e, t, hv, hs, 0.0)
    uu, ee, tt, _ = penalised(rp)
    hint = icm_arrays(uu, ee, tt, np.argmin(uu, axis=1), seed=seed)
    hint, _ = tabu_arrays(uu, ee, tt, hint, max_iter=20 * m, seed=seed)
    cg = g.compile()
    if not cg.is_feasible(hint):
        hint = None
    if m <= milp_max_size and "milp" in registered() and get("milp").is_available():
        name, params = "milp", {"time_limit": time_limit}
    else:
        name = "cpsat"
        params = {"time_limit": time_limit, "num_workers": 1, "linearization_level": 2, "seed": seed}
        params.update(cpsat_params or {})
    cls = get(name)
    params = {k: v for k, v in params.items() if k in cls.param_names()}
    r = cls(**params).solve(cg, init=hint)
    return np.asarray(r.labels), (r.bound if r.bound is not None else -np.inf), r.status, name


@register
class Hybrid(Solver):
    """QPBO persistencies + exact residual components (elimination, HiGHS or CP-SAT).

    Parameters
    ----------
    max_width : int
        Components of greedy elimination width up to this go to variable elimination.
    milp_max_size : int
        Wider components up to this many variables go to HiGHS (``milp``), larger to CP-SAT.
    probe : bool
        Run QPBO-P probing before splitting (more persistencies, much slower here: seconds).
    probe_method, probe_rounds
        As for ``qpbo``.
    weak : bool
        Weak persistencies too.
    resolution : float or None
        QPBO quantisation (None: finest allowed).
    time_limit : float or None
    seed : int
    report_min_size : int
        Anytime trace: report the labelling after each solved component at least this large.
    workers : int
        With 2 and a residual of at least ``parallel_min_size`` variables, a helper process
        (forked once, on first use, and kept) eliminates about half of the components (by
        estimated cost) while this process completes and solves the rest; falls back to one
        process where ``fork`` is missing or fails. Default 1: measured on the shared 2-core
        machine it does not pay (chairs N=3000: median 0.45 s with 2 vs 0.39 s with 1), because
        the kernel's autogroup scheduling gives all processes of a session one share of the
        loaded CPUs, so a second process adds no CPU time, only pickling.
    parallel_min_size : int
        Smallest residual (variables) worth a worker (~15 ms for the fork and the pipe).
    cpsat_deterministic_time : float or None
        Work limit of each CP-SAT component (CP-SAT's ``max_deterministic_time``, one worker):
        where it stops a component, the answer is ``FEASIBLE`` with stop reason
        ``iteration_limit``, the same on an idle and a loaded machine. None: none.
    dual : bool
        General (not binary pairwise) graphs too wide to eliminate: ICM labeling at once,
        then the SRMP dual bound (:mod:`solvers.mplp`) with labelings decoded from it and
        polished by ICM, then every state whose per-label dual bound exceeds the best energy is
        pruned and the rest (:mod:`solvers.reduce`) goes to the components route. False: the
        components route on the whole graph (round two's behaviour).
    dual_sweeps : int
        SRMP sweeps at most (it stops earlier when the bound meets the best energy).
    low_degree : int
        General graphs too wide to eliminate whole: first eliminate, one after another, the
        variables with at most this many neighbours (:func:`solvers.reduce.eliminate_low_degree`:
        pedigree leaves, chains, trees hanging off a core); 0: none.
    selection_nodes : int
        Binary components too wide to eliminate that are keep / drop selections (at most 400
        variables, exclusions only, few attractive pairs) first go to the branch and bound of
        :mod:`solvers.selection` with this node limit (a work limit: past it, HiGHS or
        CP-SAT as before); 0: never. On crowded images' round 1 it proves the ~130-variable
        component several times faster than CP-SAT.
    restricted_states, restricted_at : int, tuple of int
        After the SRMP sweeps in ``restricted_at`` (multiples of 10), a primal labeling from
        the LP restricted to each variable's ``restricted_states`` states of least per-label
        dual bound (multi-label higher-order models, the ``highs_higher_order`` route); 0:
        none. A heuristic for the anytime labeling; the proof is unchanged.
    highs_higher_order : bool
        A wide component with more than 2 states, factors of arity >= 3 and no hard
        constraint beyond forbidden single states goes to HiGHS (``milp``, on the model with
        its pairwise tables absorbed into the higher-order ones) instead of CP-SAT: on the
        surface-labelling family the LP is tight and HiGHS proves what CP-SAT does not.
    """

    name = "hybrid"
    exact = True

    def __init__(
        self,
        *,
        max_width: int = 16,
        milp_max_size: int = 60,
        probe: bool = False,
        probe_method: str = "sequential",
        probe_rounds: int = 2,
        weak: bool = True,
        resolution: float | None = None,
        time_limit: float | None = None,
        seed: int = 0,
        report_min_size: int = 20,
        workers: int = 1,
        parallel_min_size: int = 800,
        cpsat_deterministic_time: float | None = None,
        dual: bool = True,
        dual_sweeps: int = 100,
        low_degree: int = 3,
        highs_higher_order: bool = True,
        selection_nodes: int = 10_000,
        restricted_states: int = 2,
        restricted_at: tuple = (20,),
    ):
        self.selection_nodes = selection_nodes
        self.restricted_states = restricted_states
        self.restricted_at = tuple(int(k) for k in restricted_at)
        self.highs_higher_order = highs_higher_order
        self.low_degree = low_degree
        self.dual = dual
        self.dual_sweeps = dual_sweeps
        self.cpsat_deterministic_time = cpsat_deterministic_time
        self.report_min_size = report_min_size
        self.workers = workers
        self.parallel_min_size = parallel_min_size
        self.max_width = max_width
        self.milp_max_size = milp_max_size
        self.probe = probe
        self.probe_method = probe_method
        self.probe_rounds = probe_rounds
        self.weak = weak
        self.resolution = resolution
        self.time_limit = time_limit
        self.seed = seed

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        if graph.is_binary and graph.is_pairwise:
            return self._binary(graph, init, run)
        return self._general(graph, init, run)

    def _binary(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        p = pairwise_problem(graph, "hybrid")
        red = reduce_by_roof_duality(p, resolution=self.resolution, weak=self.weak)
        info = {"quantization_error": red.quant_error, "roof_dual_bound": red.bound}
        if not np.isfinite(red.bound):
            return Outcome(np.zeros(p.n, np.int64), status=Status.INFEASIBLE, bound=np.inf, info=info)
        if self.probe and not red.fixed.all():
            x0 = red.values.copy()
            u, e, t, hv, hs, _, idx, _ = red.residual()
            x0[idx] = complete(u, e, t, hv, hs, "icm", self.seed)
            run.report(x0, bound=red.bound)
            probe(
                red, float(graph.energy(x0)), time_limit=run.time_left(),
                method=self.probe_method, rounds=self.probe_rounds,
            )
        info["labelled"] = int(red.fixed.sum())
        x = red.values.copy()
        u, e, t, hv, hs, const, idx, broken = red.residual()
        if broken:  # cannot happen: persistencies of a feasible problem are feasible
            return Outcome(x, status=Status.UNKNOWN, info=info)
        links = np.concatenate([e, hv[hv[:, 0] != hv[:, 1]]]) if len(hv) else e
        k, lab = components(len(idx), links)
        order, starts = component_members(k, lab)
        pos = np.empty(len(idx), dtype=np.int64)
        pos[order] = np.arange(len(idx)) - np.repeat(starts[:-1], np.diff(starts))
        elab = lab[e[:, 0]] if len(e) else np.zeros(0, np.int64)
        eord = np.argsort(elab, kind="stable")
        estarts = np.concatenate([[0], np.cumsum(np.bincount(elab, minlength=k))])
        hlab = lab[hv[:, 0]] if len(hv) else np.zeros(0, np.int64)
        statuses, methods = [], {}
        comp_bound = 0.0
        sizes = np.diff(starts)

        def task(c):
            nodes = order[starts[c] : starts[c + 1]]
            es = eord[estarts[c] : estarts[c + 1]]
            hsel = np.flatnonzero(hlab == c) if len(hv) else np.zeros(0, np.int64)
            ce = pos[e[es]] if len(es) else np.zeros((0, 2), np.int64)
            chv = pos[hv[hsel]] if len(hsel) else np.zeros((0, 2), np.int64)
            chs = hs[hsel] if len(hsel) else np.zeros((0, 2), np.int64)
            return nodes, u[nodes], ce, t[es], chv, chs

        # a worker (if any) starts on its share before anything else here.
        # anytime: a quick ICM completion first; then the components, each improving the
        # trace. The trace energy is kept as const + sum of per-component energies (the
        # residual decomposes exactly), so a report costs no full energy evaluation.
        todo = [int(c) for c in np.argsort(sizes, kind="stable")]  # smallest first
        child = None
        if self.workers > 1 and len(idx) >= self.parallel_min_size and k >= 2:
            mine, theirs = _split_by_cost(todo, sizes)
            child = _fork_eliminate([task(c) for c in theirs], theirs, self.max_width)
            if child is not None:
                todo = mine
        done: dict[int, tuple] = {}
        comp_e = np.zeros(k)
        if len(idx):
            x[idx] = complete(u, e, t, hv, hs, "icm", self.seed)
            xr = x[idx]
            comp_e = np.bincount(lab, weights=u[np.arange(len(idx)), xr], minlength=k)
            if len(e):
                comp_e += np.bincount(
                    elab, weights=t[np.arange(len(e)), xr[e[:, 0]], xr[e[:, 1]]], minlength=k
                )
            if not p.has_hard:
                run.report(energy=const + float(comp_e.sum()), bound=red.bound)
        use_report = not p.has_hard
        timed_out = False
        for c in todo:
            if run.out_of_time():
                timed_out = True  # the rest keep the ICM completion
                break
            nodes, cu, ce, ct, chv, chs = task(c)
            if len(nodes) == 1 and not len(chv):
                xc, b, st, meth = np.array([int(np.argmin(cu[0]))]), float(cu[0].min()), Status.OPTIMAL, "trivial"
            else:
                xc, b, st, meth = solve_binary_component(
                    cu, ce, ct, chv, chs, max_width=self.max_width,
                    milp_max_size=self.milp_max_size, time_limit=_left(run), seed=self.seed,
                    cpsat_params=self._cpsat_params(), selection_node_limit=self.selection_nodes,
                    out_of_time=run.out_of_time,
                )
            done[c] = (xc, b, st, meth)
            x[idx[nodes]] = xc
            if use_report and len(nodes) >= self.report_min_size:
                comp_e[c] = _component_energy(cu, ce, ct, xc)
                run.report(energy=const + float(comp_e.sum()))
            if st == Status.INFEASIBLE:
                break
        if child is not None:
            got = _collect(child)
            for c in child[2]:
                if c in got:
                    done[c] = got[c]
                else:  # the worker failed or found it too wide: solve it here
                    nodes, cu, ce, ct, chv, chs = task(c)
                    done[c] = solve_binary_component(
                        cu, ce, ct, chv, chs, max_width=self.max_width,
                        milp_max_size=self.milp_max_size, time_limit=_left(run), seed=self.seed,
                        cpsat_params=self._cpsat_params(), selection_node_limit=self.selection_nodes,
                        out_of_time=run.out_of_time,
                    )
                x[idx[order[starts[c] : starts[c + 1]]]] = done[c][0]
            info["worker_components"] = len(got)
            if use_report:
                run.report(x)
        slack = 0.0
        for c in sorted(done):
            xc, b, st, meth = done[c]
            statuses.append(st)
            methods[meth] = methods.get(meth, 0) + 1
            comp_bound += b
            if st == Status.OPTIMAL and meth in ("milp", "cpsat"):
                # a MILP / CP-SAT proof leaves a gap within its own tolerance: carried into
                # the stated error so the whole's OPTIMAL meets optimality_tolerance
                _, cu, ce, ct, _, _ = task(c)
                slack += max(0.0, _component_energy(cu, ce, ct, np.asarray(xc)) - b)
        if len(done) < k and not any(st == Status.INFEASIBLE for st in statuses):
            statuses.append(Status.UNKNOWN)  # only when out of time: components left unsolved
        status = combine_status(statuses) if statuses else Status.OPTIMAL
        if status == Status.UNKNOWN and timed_out:
            status = Status.FEASIBLE  # the wrapper makes it UNKNOWN if the energy is infinite
        info.update(components=int(k), largest_component=int(sizes.max()) if k else 0, methods=methods)
        info["quantization_error"] = red.quant_error + slack / 2.0
        q2 = 2.0 * info["quantization_error"]
        if status == Status.OPTIMAL:
            bound = float(graph.energy(x)) - q2
        elif status == Status.INFEASIBLE:
            bound = np.inf
        else:
            bound = red.bound if len(done) < k else max(red.bound, const + comp_bound - q2)
        stop = StopReason.TIME_LIMIT if timed_out else None
        if stop is None and status == Status.FEASIBLE and self.cpsat_deterministic_time is not None:
            stop = StopReason.ITERATION_LIMIT  # a CP-SAT component ran out of its work budget
        return Outcome(x, status=status, bound=bound, persistent=red.fixed.copy(), info=info,
                       stop_reason=stop)

    def _highs_model(self, sub):
        """The absorbed model for HiGHS when a wide component is multi-label, higher-order and
        free of hard constraints beyond single states (``highs_higher_order``), else None."""
        if not self.highs_higher_order or "milp" not in registered() or not get("milp").is_available():
            return None
        sub = sub if isinstance(sub, CompiledGraph) else sub.compile()
        if sub.max_states <= 2 or sub.max_arity < 3:
            return None
        if len(sub.excl_vars) or len(sub.amo_vars) or any(sc.shape[1] > 1 and len(sc) for sc, _ in sub.forbidden):
            return None
        from .reduce import absorb_pairwise

        ab = absorb_pairwise(sub)
        return sub if ab is None else ab.compile()

    def _restricted_primal(self, graph, dp, phi, b, x, engine, inner, run):
        """A primal labeling from the LP over each variable's ``restricted_states`` states of
        least dual per-label bound (and the best labeling's): on multi-label higher-order
        models that LP is ~40x smaller than the whole one and, the LP being nearly tight,
        its labeling is near the optimum long before SRMP's decodings are. A heuristic only:
        the proof is left to the exact route. ``x`` when it does not apply."""
        from .milp import lp_certificate
        from .mplp import label_bounds
        from .reduce import restrict

        k = int(self.restricted_states)
        if k <= 0 or k >= graph.max_states or self._highs_model(graph) is None:
            return x
        lb = np.where(graph.state_mask, label_bounds(dp, phi, b), np.inf)
        top = np.argsort(lb, axis=1, kind="stable")[:, :k]
        alive = np.zeros_like(graph.state_mask)
        np.put_along_axis(alive, top, True, axis=1)
        alive[np.arange(graph.n_variables), x] = True
        R = restrict(graph, alive & graph.state_mask)
        if R.infeasible or not len(R.free):
            return x
        ab = self._highs_model(R.graph.compile())
        if ab is None:
            return x
        cert = lp_certificate(ab, time_limit=_left(run))
        if cert.labels is None:
            return x
        return engine.run(R.lift(cert.labels), 20, inner)[0]

    def _cpsat_params(self) -> dict:
        """Extra parameters of the CP-SAT components (its work limit, where set)."""
        if self.cpsat_deterministic_time is None:
            return {}
        return {"max_deterministic_time": float(self.cpsat_deterministic_time)}

    def _general(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        """General graphs: first the variables of at most ``low_degree`` neighbours are
        eliminated exactly (bucket elimination, repeatedly); then :meth:`_core` on the rest."""
        from .feasibility import check

        wit = check(graph).witness  # cached by the wrapper's check: free
        if self.low_degree <= 0 or not graph.n_variables or _narrow(graph, self.max_width):
            return self._core(graph, init, run, wit)
        from .reduce import eliminate_low_degree

        L = eliminate_low_degree(graph, self.low_degree)
        if len(L.kept) == graph.n_variables:
            return self._core(graph, init, run, wit)
        info = {"low_degree_eliminated": int(graph.n_variables - len(L.kept))}
        if not np.isfinite(L.constant):
            return Outcome(graph.unary_argmin(), Status.INFEASIBLE, bound=np.inf, info=info)
        rg = L.graph.compile()
        hint = None
        for c in (init, wit):
            if c is not None and (hint is None or graph.energy(c) < graph.energy(hint)):
                hint = c
        if not rg.n_variables:
            out = Outcome(np.zeros(0, np.int64), Status.OPTIMAL, bound=0.0)
        else:
            out = self._core(rg, None if hint is None else np.asarray(hint)[L.kept],
                             _LiftedRun(run, L), None)
        x = L.lift(out.labels)
        bound = None if out.bound is None else float(out.bound) + L.constant
        if out.status == Status.INFEASIBLE:
            bound = np.inf
        return Outcome(x, out.status, bound=bound, info={**out.info, **info},
                       stop_reason=out.stop_reason)

    def _core(self, graph: CompiledGraph, init, run, wit) -> Outcome:
        """Narrow graphs by components (elimination); the rest by a primal labeling at once
        (ICM), the SRMP dual bound with labelings decoded from it, label pruning by the dual's
        per-label bounds, and the components route on what is left."""
        if not self.dual or not graph.n_variables or _narrow(graph, self.max_width):
            return self._components(graph, init, run)
        from .icm import _ICMEngine
        from .mplp import decode, decode_sequential, dual_problem, label_bounds, run_srmp

        engine = _ICMEngine(graph, self.seed)
        inner = Run(graph, None, run.time_left())
        cands = [graph.unary_argmin()] + ([] if init is None else [init])
        if wit is not None:
            cands.append(wit)
        best = {"x": None, "e": np.inf}

        def consider(x):
            e = float(graph.energy(x))
            if e < best["e"] or best["x"] is None:
                best["x"], best["e"] = np.asarray(x, dtype=np.int64).copy(), e

        for c in cands:
            consider(c)
            consider(engine.run(c, 50, inner)[0])
        run.report(best["x"])
        dp = dual_problem(graph, seed=self.seed)
        every = 10

        def tol(e):
            return 1e-9 * (1.0 + abs(e))

        hist: list[float] = []
        pruned: list[float] = []

        rng = np.random.default_rng(self.seed)

        seen: set = set()
        narrow_seen: dict = {}
        pairs = _scope_pairs(graph)

        def polish(phi):
            # the belief argmin and sequential decodings in the classes' order, reversed and
            # one seeded random order (they differ a lot after ICM), each polished by ICM;
            # a decoding polished before is not polished again (late sweeps repeat them)
            nc = len(dp.__dict__["_plan"].classes) if "_plan" in dp.__dict__ else 0
            decs = [decode(dp, phi)]
            decs += [decode_sequential(dp, phi, order=o) for o in (None, np.arange(nc)[::-1], rng.permutation(nc))]
            for y in decs:
                key = np.asarray(y, dtype=np.int8 if graph.max_states < 128 else np.int64).tobytes()
                if key not in seen:
                    seen.add(key)
                    consider(engine.run(y, 20, inner)[0])

        def on_sweep(phi, b, k):
            hist.append(b)
            if k % every == 0 or k == 1:
                polish(phi)
                if k in self.restricted_at:
                    consider(self._restricted_primal(graph, dp, phi, b, best["x"], engine, inner, run))
                run.report(best["x"], bound=b)
            else:
                run.report(bound=b)
            e = best["e"]
            if not np.isfinite(e):
                return False
            # stop when proven, when the last 20 sweeps closed less than 2% of the gap, or when
            # the states the bound prunes grew by less than 2 points over the last 20 sweeps
            # (the exact route then does the work: more sweeps would only delay it)
            # or when the states left alive make a residual narrow enough to eliminate
            stalled = k > 20 and hist[-1] - hist[-21] < 0.02 * (e - hist[-1])
            if k % 10 == 0 and k >= 20 and not stalled:
                alive = (label_bounds(dp, phi, b) <= e + tol(e)) & graph.state_mask
                alive[np.arange(graph.n_variables), best["x"]] = True
                if k % 20 == 0 and k >= 40:
                    pruned.append(1.0 - alive.sum() / max(int(graph.state_mask.sum()), 1))
                    stalled = len(pruned) >= 2 and pruned[-1] - pruned[-2] < 0.02
                cnt = alive.sum(axis=1)
                # the whole graph is known not to be narrow: the test only once states go
                if not stalled and int(cnt.sum()) < int(graph.state_mask.sum()):
                    key = cnt.tobytes()  # the same alive counts: the same answer
                    if key not in narrow_seen:
                        narrow_seen[key] = _narrow_alive(pairs, cnt, self.max_width)
                    stalled = narrow_seen[key]
            return b >= e - tol(e) or stalled

        phi, b, sweeps, _ = run_srmp(dp, run, max_sweeps=self.dual_sweeps, on_sweep=on_sweep,
                                     seed=self.seed)
        polish(phi)
        if graph.has_hard:
            # hard constraints: the decodings often break one; the closest feasible labeling
            # (CP-SAT repair, a feasibility problem) of the sequential decoding, polished
            from .feasibility import RepairStatus, repair

            xd = decode_sequential(dp, phi)
            if not graph.is_feasible(xd):
                left = run.time_left()
                fixed, rs = repair(graph, xd, time_limit=None if left is None else max(left, 1e-3),
                                   seed=self.seed)
                if rs != RepairStatus.INFEASIBLE and graph.is_feasible(fixed):
                    consider(engine.run(fixed, 20, inner)[0])
        run.report(best["x"], bound=b)
        x, e = best["x"], best["e"]
        info = {"dual_bound": b, "dual_sweeps": sweeps}
        if np.isfinite(e) and b >= e - tol(e):
            info["methods"] = {"dual": 1}
            return Outcome(x, status=Status.OPTIMAL, bound=min(b, e), info=info)
        if not np.isfinite(e):
            out = self._components(graph, init, run)
            return Outcome(out.labels, out.status, bound=_max_bound(out.bound, b),
                           info={**out.info, **info}, stop_reason=out.stop_reason)
        from .reduce import restrict

        lb = label_bounds(dp, phi, b)
        alive = (lb <= e + tol(e)) & graph.state_mask
        alive[np.arange(graph.n_variables), x] = True
        R = restrict(graph, alive)
        info.update(pruned_states=int(graph.state_mask.sum() - alive.sum()),
                    free_variables=int(len(R.free)))
        rg = R.graph.compile()
        out = self._components(rg, R.project(x), run)
        xr = R.lift(out.labels)
        er = float(graph.energy(xr))
        if er < e:
            x, e = xr, er
        info.update({k_: v for k_, v in out.info.items() if k_ != "quantization_error"})
        info["quantization_error"] = float(out.info.get("quantization_error", 0.0) or 0.0)
        if out.status in (Status.OPTIMAL, Status.INFEASIBLE):
            # every labeling outside the alive states is worse than e; inside, the residual's
            # optimum is proven (INFEASIBLE cannot happen: the best labeling is inside)
            status = Status.OPTIMAL
            rb = np.inf if out.status == Status.INFEASIBLE else R.constant + float(out.bound)
            bound = max(b, min(e, rb))
        else:
            status = Status.FEASIBLE
            bound = b if out.bound is None else max(b, min(e, R.constant + float(out.bound)))
        return Outcome(x, status=status, bound=bound, info=info, stop_reason=out.stop_reason)

    def _components(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        k, lab = graph_components(graph)
        order, starts = component_members(k, lab)
        x = np.zeros(graph.n_variables, dtype=np.int64)
        bound = 0.0 if k == 1 else float(graph.constant)
        statuses, methods, stops = [], {}, []
        quant = 0.0
        x[:] = graph.unary_argmin() if init is None else init
        for c in range(k):
            if run.out_of_time():
                statuses.append(Status.UNKNOWN)
                stops.append(StopReason.TIME_LIMIT)
                bound = None
                break
            nodes = order[starts[c] : starts[c + 1]]
            # one component: the graph itself (no copy); its constant then sits in the part
            whole = k == 1
            sub = graph if whole else subgraph(graph, nodes).compile()
            try:
                # the order first, from the scopes alone: a component too wide is refused
                # before its tables are built (the slow part on large multi-label models)
                plan = elimination_order(sub.n_variables, _scope_pairs(sub), self.max_width)[0]
                lx, val = eliminate(sub.n_states, graph_tables(sub), order=plan, max_width=self.max_width)
                st = Status.OPTIMAL if np.isfinite(val) else Status.INFEASIBLE
                b, meth = (val if np.isfinite(val) else np.inf), "elimination"
                if whole and np.isfinite(b):
                    b += float(graph.constant)  # graph_tables leaves the constant out
            except TooWide:
                ab = self._highs_model(sub)
                r = None
                if ab is not None:
                    # multi-label higher-order: the LP is often tight (HiGHS's LP with a
                    # rigorous Lagrangian bound proves it, no branching); else HiGHS's MILP.
                    # CP-SAT's search stalls on these. Pairwise tables absorbed first.
                    from .base import optimality_tolerance
                    from .milp import lp_certificate

                    cert = lp_certificate(ab, time_limit=_left(run))
                    hint = None if init is None else np.asarray(init)[nodes]
                    cands = [y for y in (hint, cert.labels) if y is not None]
                    if cert.bound is not None and cands:
                        lx = min(cands, key=lambda y: float(ab.energy(y)))
                        el = float(ab.energy(lx))
                        if np.isfinite(el) and el - cert.bound <= optimality_tolerance(el):
                            st, b, meth = Status.OPTIMAL, min(cert.bound, el), "lp"
                            quant += max(0.0, el - b) / 2.0
                            stops.append(StopReason.COMPLETED)
                            r = "lp"
                    if r is None:
                        r = get("milp")(time_limit=_left(run)).solve(ab)
                        meth = "milp"
                if ab is None:
                    params = {"time_limit": _left(run), "num_workers": 1, "linearization_level": 2,
                              "seed": self.seed, **self._cpsat_params()}
                    r = get("cpsat")(**params).solve(sub, init=None if init is None else np.asarray(init)[nodes])
                    meth = "cpsat"
                if r != "lp":
                    lx, st, b = r.labels, r.status, r.bound
                    stops.append(r.stop_reason)
                    quant += stated_error(r)
            x[nodes] = lx
            statuses.append(st)
            methods[meth] = methods.get(meth, 0) + 1
            bound = None if (bound is None or b is None) else bound + b
            if st == Status.INFEASIBLE:
                break
        status = combine_status(statuses) if statuses else Status.OPTIMAL
        if status == Status.INFEASIBLE:
            bound = np.inf
        elif status == Status.UNKNOWN:
            status = Status.FEASIBLE  # the wrapper makes it UNKNOWN if the energy is infinite
        info = {"components": int(k), "methods": methods, "quantization_error": quant}
        return Outcome(x, status=status, bound=bound, info=info, stop_reason=combine_stop(stops))


class _LiftedRun:
    """A :class:`Run` seen from a reduced graph: labelings reported are lifted to the
    original, energies and bounds shifted by the eliminated part's constant."""

    def __init__(self, run: Run, lowdeg) -> None:
        self._run, self._l = run, lowdeg

    def __getattr__(self, name):
        return getattr(self._run, name)

    def report(self, labels=None, *, energy=None, bound=None) -> bool:
        c = self._l.constant
        return self._run.report(
            None if labels is None else self._l.lift(labels),
            energy=None if energy is None or labels is not None else energy + c,
            bound=None if bound is None else bound + c,
        )


def _max_bound(a, b):
    if a is None:
        return b
    return max(float(a), float(b))


def _narrow(graph: CompiledGraph, max_width: int, max_table: int = 2**22) -> bool:
    """Whether every component eliminates within ``max_width`` and ``max_table`` entries."""
    from .elimination import _largest_table

    pairs = _scope_pairs(graph)
    try:
        order, width = elimination_order(graph.n_variables, pairs, max_width)
    except TooWide:
        return False
    if int(graph.max_states) ** (width + 1) <= max_table:
        return True
    return _largest_table(graph.n_variables, pairs.tolist(), order, graph.n_states) <= max_table


def _narrow_alive(pairs: np.ndarray, counts: np.ndarray, max_width: int, max_table: int = 2**22) -> bool:
    """Whether the variables of more than one alive state (``counts``), linked by ``pairs``,
    eliminate within ``max_width`` and ``max_table`` entries (the restricted residual's test,
    without building it)."""
    from .elimination import _largest_table

    free = counts > 1
    pos = np.cumsum(free) - 1
    keep = free[pairs[:, 0]] & free[pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
    sub = pos[pairs[keep]] if keep.any() else np.zeros((0, 2), np.int64)
    nf = int(free.sum())
    try:
        order, width = elimination_order(nf, sub, max_width)
    except TooWide:
        return False
    ns = counts[free]
    if nf == 0 or int(ns.max()) ** (width + 1) <= max_table:
        return True
    return _largest_table(nf, sub.tolist(), order, ns) <= max_table


def _scope_pairs(c: CompiledGraph) -> np.ndarray:
    """Every pair of variables sharing a factor or a hard constraint (cliques of the scopes)."""
    parts = [np.asarray(c.edges, dtype=np.int64).reshape(-1, 2)]
    hv, _ = c.hard_pairs
    parts.append(hv[hv[:, 0] != hv[:, 1]])
    scopes = [g.scopes for g in c.higher if len(g)] + [sc for sc, _ in c.forbidden if sc.shape[1] > 2]
    for sc in scopes:
        a, b = np.triu_indices(sc.shape[1], 1)
        parts.append(np.concatenate([sc[:, [p, q]] for p, q in zip(a, b, strict=True)]))
    return np.concatenate(parts).astype(np.int64)


def _left(run: Run) -> float | None:
    """Seconds left for a nested solver (a strictly positive limit, or None)."""
    left = run.time_left()
    return None if left is None else max(left, 1e-3)


def _component_energy(cu, ce, ct, xc) -> float:
    en = float(cu[np.arange(len(cu)), xc].sum())
    if len(ce):
        en += float(ct[np.arange(len(ce)), xc[ce[:, 0]], xc[ce[:, 1]]].sum())
    return en


def _split_by_cost(todo: list[int], sizes: np.ndarray) -> tuple[list[int], list[int]]:
    """Longest-processing-time split of the components between two processes; the cost of a
    component grows faster than its size (wider elimination), so ``size ** 1.5`` is used."""
    cost = sizes.astype(float) ** 1.5
    load = [0.0, 0.0]
    parts: list[list[int]] = [[], []]
    for c in sorted(todo, key=lambda c: -cost[c]):
        j = 0 if load[0] <= load[1] else 1
        parts[j].append(c)
        load[j] += cost[c]
    mine = sorted(parts[0], key=lambda c: sizes[c])  # smallest first, for the trace
    return mine, parts[1]


_POOL = None  # the helper process (concurrent.futures), started on first use and kept


def _forget_pool() -> None:
    """In a forked child the parent's helper is not ours to use."""
    global _POOL
    _POOL = None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def _helper():
    """A one-process pool forked on first use and kept: forking per call made this process pay
    copy-on-write faults on every page it touched afterwards, more than the work handed off.
    None where ``fork`` is missing or fails."""
    global _POOL
    import atexit
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    if _POOL is None:
        if "fork" not in multiprocessing.get_all_start_methods():
            return None
        try:
            _POOL = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"))
        except OSError:
            return None
        atexit.register(_shutdown_pool)  # before interpreter teardown, not during it
    return _POOL


def _shutdown_pool() -> None:
    global _POOL
    if _POOL is not None:
        _POOL.shutdown(wait=True)
        _POOL = None


def _eliminate_tasks(max_width, comps, tasks) -> dict:
    """The helper's job: ``{component: (labels int8, bound, status, method)}`` of the tasks
    narrow enough to eliminate."""
    out = {}
    for c, (cu, ce, ct, chv, chs) in zip(comps, tasks, strict=True):
        res = _eliminate_only(cu, ce, ct, chv, chs, max_width)
        if res is not None:
            out[c] = (res[0].astype(np.int8), res[1], res[2], "elimination")
    return out


def _fork_eliminate(tasks, comps, max_width):
    """Hand ``tasks`` (narrow components: elimination only, no time limit) to the helper
    process; returns a handle for :func:`_collect`, or None when no helper is possible."""
    if not tasks:
        return None
    pool = _helper()
    if pool is None:
        return None
    try:
        fut = pool.submit(_eliminate_tasks, max_width, list(comps), [t[1:] for t in tasks])
    except (OSError, RuntimeError):  # a broken pool: solve everything here
        _forget_pool()
        return None
    return fut, None, list(comps)


def _collect(child) -> dict:
    try:
        got = child[0].result()
    except Exception:  # noqa: BLE001 - the helper died: everything is solved here
        _forget_pool()
        return {}
    return {c: (v[0].astype(np.int64), v[1], v[2], v[3]) for c, v in got.items()}


def _eliminate_only(u, e, t, hv, hs, max_width):
    """Exact minimum of a binary component by elimination, or None if wider than max_width."""
    m = len(u)
    if m == 1 and not len(hv):
        return np.array([int(np.argmin(u[0]))]), float(u[0].min()), Status.OPTIMAL
    links = np.concatenate([e, hv[hv[:, 0] != hv[:, 1]]]) if len(hv) else e
    try:
        order, _ = elimination_order(m, links, max_width)
    except TooWide:
        return None
    x, val = eliminate(np.full(m, 2), _component_tables(u, e, t, hv, hs), order=order)
    if not np.isfinite(val):
        return x, np.inf, Status.INFEASIBLE
    return x, val, Status.OPTIMAL
