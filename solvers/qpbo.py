"""QPBO: roof duality for binary pairwise energies of any submodularity.

Kernel in :mod:`solvers.qpbo_kernel` (doubled graph, one scipy max-flow, persistencies from the
symmetric residual graph). This module adds what turns the partial labelling into a solver:

* hard constraints (forbidden literal pairs) as infinite arcs: exact, 2-SAT infeasibility
  detected;
* completion of unlabelled variables by ``complete`` ("icm", "tabu" or "zeros"), on the residual
  problem with the persistent labels fixed;
* QPBO-P (``probe=True``): each unlabelled variable is fixed to 0 and to 1 in turn, roof duality
  is run on its residual component, and every variable labelled alike in both branches (or a
  branch whose bound exceeds the best energy known) gets fixed; repeated while it helps;
* QPBO-I (``improve=R``): R rounds of fixing a random half of the unlabelled variables to the
  current labelling and relabelling the rest by roof duality, which never raises the energy
  (the labelled part is an autarky).

Exact on submodular energies (every variable labelled, ``OPTIMAL``).
"""

from __future__ import annotations

import numpy as np

from factors import CompiledGraph

from .base import Outcome, Run, Solver, Status, register
from .local_search import icm_arrays, tabu_arrays
from .pairwise import PairwiseProblem, pairwise_problem
from .qpbo_kernel import (
    choose_scale,
    component_members,
    components,
    condition,
    condition_hard,
    roof_dual,
)

__all__ = ["QPBO", "Reduction", "reduce_by_roof_duality", "probe"]


class Reduction:
    """Fixed variables of a binary pairwise problem and the roof-dual bound."""

    def __init__(self, p: PairwiseProblem, fixed, values, bound, quant, scale, strong):
        self.p = p
        self.fixed = fixed
        self.values = values
        self.bound = bound
        self.quant_error = quant
        self.scale = scale
        self.strong = strong

    def residual(self):
        """``(unary, edges, tables, hard_vars, hard_states, const, free_index, broken)``."""
        p = self.p
        u, e, t, c, idx = condition(p.unary, p.edges, p.tables, self.fixed, self.values)
        hv, hs, broken = condition_hard((p.hard_vars, p.hard_states), self.fixed, self.values)
        return u, e, t, hv, hs, c + p.constant, idx, broken


def reduce_by_roof_duality(p: PairwiseProblem, *, resolution: float | None = None, weak: bool = True) -> Reduction:
    """Roof duality on ``p``: which variables it fixes and the bound (``inf``: infeasible)."""
    scale = choose_scale(p.unary, p.tables, resolution)
    rd = roof_dual(p.unary, p.edges, p.tables, hard=(p.hard_vars, p.hard_states), scale=scale, weak=weak)
    fixed = rd.labels >= 0
    values = np.maximum(rd.labels, 0).astype(np.int64)
    return Reduction(p, fixed, values, rd.bound + p.constant, rd.quant_error, rd.scale, rd.strong)


def probe(
    red: Reduction,
    upper: float,
    *,
    rounds: int = 2,
    time_limit: float | None = None,
    method: str = "sequential",
    batch_edges: int = 20_000,
) -> int:
    """QPBO-P on the residual components of ``red`` (in place); returns variables newly fixed.

    For each free variable v and each value a, fix v = a, run roof duality on v's residual
    component. Variables labelled the same in both branches are fixed.

    ``method="sequential"``: one variable at a time (two roof-dual calls each), every probe on
    the problem conditioned by all earlier fixings, weak persistencies used (whichever branch
    holds an optimum, one optimum agrees with that branch's autarky); a branch whose bound
    exceeds ``upper`` (an achieved energy) forces the other value. Python-bound: ~3 ms per
    probed variable.

    ``method="batch"``: all free variables of a component probed at once: the component is
    copied twice per probed variable (``v = 0`` / ``v = 1`` as a forbidden single state), the
    copies are one disjoint problem (up to ``batch_edges`` pairwise terms per max-flow call),
    and one roof-dual call labels them all. Only *strong* persistencies are used (every
    optimum of a branch agrees), so the deductions of different probes hold jointly; ``rounds``
    passes, each on the residual left by the previous one. Much cheaper per variable; fewer
    fixings per round than sequential (no weak labels, no conditioning within a round).
    """
    import time

    if method not in ("sequential", "batch"):
        raise ValueError(f"probe method must be 'sequential' or 'batch', got {method!r}")
    t0 = time.perf_counter()

    def out_of_time() -> bool:
        return time_limit is not None and time.perf_counter() - t0 > time_limit

    # one loop for both methods: rounds over the residual's components; the method only
    # decides how a component's variables are probed (both return fixings over its nodes)
    total = 0
    for _ in range(rounds):
        gained = 0
        res = red.residual()
        u, e, t, hv, hs, const, idx, broken = res
        if broken or len(idx) == 0:
            break
        conn = np.concatenate([e, hv[hv[:, 0] != hv[:, 1]]]) if len(hv) else e
        k, lab = components(len(idx), conn)
        order, starts = component_members(k, lab)
        if method == "batch":
            pos = np.empty(len(idx), dtype=np.int64)
            pos[order] = np.arange(len(idx)) - np.repeat(starts[:-1], np.diff(starts))
            elab = lab[e[:, 0]] if len(e) else np.zeros(0, np.int64)
            hlab = lab[hv[:, 0]] if len(hv) else np.zeros(0, np.int64)
        for c in range(k):
            nodes = order[starts[c] : starts[c + 1]]
            if len(nodes) < 2:
                continue
            if method == "batch":
                fixed_c, vals_c = _probe_component_batch(
                    red, res, nodes, pos, elab == c, hlab == c, batch_edges, out_of_time
                )
            else:
                fixed_c, vals_c = _probe_component_sequential(red, res, nodes, upper, out_of_time)
            if fixed_c.any():
                gained += _fix(red, idx[nodes[fixed_c]], vals_c[fixed_c])
            if out_of_time():
                return total + gained
        total += gained
        if gained == 0:
            break
    return total


def _probe_component_sequential(red: Reduction, res, nodes, upper, out_of_time):
    """Sequential probing of one residual component (weak persistencies, conditioning as it
    goes); fixings over ``nodes``."""
    u, e, t, hv, hs, const, idx, _ = res
    sel = np.zeros(len(idx), dtype=bool)
    sel[nodes] = True
    # the component alone: condition everything else away (it is disconnected)
    cu, ce, ct, cc, cidx = condition(u, e, t, ~sel, np.zeros(len(idx), np.int64))
    chv, chs, _ = condition_hard((hv, hs), ~sel, np.zeros(len(idx), np.int64))
    other = const + _min_rest(u, e, t, hv, hs, sel)
    fixed_c = np.zeros(len(cidx), dtype=bool)
    vals_c = np.zeros(len(cidx), dtype=np.int64)
    comp_upper = upper - other
    margin = 2.0 * red.quant_error + 1e-9
    for v in range(len(cidx)):
        if fixed_c[v]:
            continue
        if out_of_time():
            break
        branch = []
        for a in (0, 1):
            f = fixed_c.copy()
            f[v] = True
            val = vals_c.copy()
            val[v] = a
            bu, be, bt, bc, bidx = condition(cu, ce, ct, f, val)
            bhv, bhs, bro = condition_hard((chv, chs), f, val)
            if bro:
                branch.append(None)
                continue
            rd = roof_dual(bu, be, bt, hard=(bhv, bhs), scale=red.scale)
            if not np.isfinite(rd.bound):
                branch.append(None)
                continue
            lab_full = np.full(len(cidx), -1, dtype=np.int64)
            lab_full[f] = val[f]
            lab_full[bidx] = rd.labels
            branch.append((lab_full, rd.bound + bc))
        b0, b1 = branch
        if b0 is not None and b0[1] > comp_upper + margin:
            b0 = None
        if b1 is not None and b1[1] > comp_upper + margin:
            b1 = None
        if b0 is None and b1 is None:
            continue  # cannot happen with a valid upper bound; stay safe
        if b0 is None or b1 is None:
            lab_b = (b1 if b0 is None else b0)[0]
            newly = (lab_b >= 0) & ~fixed_c
            newval = np.maximum(lab_b, 0)
        else:
            newly = (b0[0] == b1[0]) & (b0[0] >= 0) & ~fixed_c
            newval = np.maximum(b0[0], 0)
        if newly.any():
            fixed_c |= newly
            vals_c[newly] = newval[newly]
    return fixed_c, vals_c


def _fix(red: Reduction, orig: np.ndarray, vals: np.ndarray) -> int:
    """Record persistencies found on residual variables ``orig``; returns how many."""
    red.fixed[orig] = True
    red.values[orig] = vals
    return len(orig)


def _probe_component_batch(red: Reduction, res, nodes, pos, emask, hmask, batch_edges, out_of_time):
    """Batch probing of one residual component: its free variables probed together on
    stacked copies, strong persistencies only; fixings over ``nodes``."""
    u, e, t, hv, hs = res[:5]
    m = len(nodes)
    es = np.flatnonzero(emask)
    hsel = np.flatnonzero(hmask)
    cu, ce, ct = u[nodes], pos[e[es]], t[es]
    chv, chs = pos[hv[hsel]], hs[hsel]
    fixed_c = np.zeros(m, dtype=bool)
    vals_c = np.zeros(m, dtype=np.int64)
    step = max(1, batch_edges // (2 * (len(ce) + len(chv) + 1)))
    lo = 0
    while lo < m:
        if out_of_time():
            break
        probes = np.arange(lo, min(m, lo + step))
        C = 2 * len(probes)
        off = np.arange(C, dtype=np.int64) * m
        bu = np.tile(cu, (C, 1))
        be = (ce[None] + off[:, None, None]).reshape(-1, 2)
        bt = np.tile(ct, (C, 1, 1))
        a = np.tile([0, 1], len(probes))
        w = np.repeat(probes, 2) + off
        fv = np.stack([w, w], 1)
        fs = np.stack([1 - a, 1 - a], 1)  # forbid the other value: v = a in copy
        bhv = np.concatenate([(chv[None] + off[:, None, None]).reshape(-1, 2), fv])
        bhs = np.concatenate([np.tile(chs, (C, 1)), fs])
        try:
            rd = roof_dual(bu, be, bt, hard=(bhv, bhs), scale=red.scale, weak=False, rescale=False)
        except ValueError:  # the copies' capacities overflow 32 bits: fewer copies
            if step == 1:
                raise
            step = max(1, step // 2)
            continue
        lo += len(probes)
        if not np.isfinite(rd.bound):
            continue  # some branch is infeasible: leave these to sequential probing
        L = rd.labels.reshape(C, m).astype(np.int64)
        L0, L1 = L[0::2], L[1::2]
        agree = (L0 == L1) & (L0 >= 0)
        newly = agree.any(axis=0) & ~fixed_c
        if newly.any():
            val = np.where(agree, L0, -1).max(axis=0)
            conflict = (np.where(agree, L0, 2).min(axis=0) != val) & newly
            newly &= ~conflict  # cannot happen (strong persistencies); stay safe
            fixed_c |= newly
            vals_c[newly] = val[newly]
    return fixed_c, vals_c


def _min_rest(u, e, t, hv, hs, sel) -> float:
    """A lower bound on the residual energy outside the component ``sel`` (unary minima plus
    pair minima): only used to turn the global upper bound into a per-component one."""
    lo = float(np.min(u[~sel], axis=1).sum()) if (~sel).any() else 0.0
    out = ~sel[e[:, 0]] if len(e) else np.zeros(0, bool)
    if out.any():
        lo += float(t[out].reshape(-1, 4).min(axis=1).sum())
    return lo


def complete(u, e, t, hv, hs, method: str, seed: int, x0=None) -> np.ndarray:
    """Label a residual binary problem heuristically (penalising its hard constraints)."""
    n = len(u)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    from .pairwise import PairwiseProblem, penalised, repair

    rp = PairwiseProblem(np.full(n, 2), u, e, t, hv, hs, 0.0)
    uu, ee, tt, _ = penalised(rp)
    if method == "zeros":
        x = np.zeros(n, dtype=np.int64)
    elif method in ("icm", "tabu"):
        x = np.argmin(uu, axis=1) if x0 is None else np.asarray(x0, dtype=np.int64)
        x = icm_arrays(uu, ee, tt, x, seed=seed)
        if method == "tabu":
            x, _ = tabu_arrays(uu, ee, tt, x, max_iter=max(2000, 20 * n), seed=seed)
    else:
        raise ValueError(f"complete must be 'icm', 'tabu' or 'zeros', got {method!r}")
    return repair(rp, x, uu, ee, tt)


@register
class QPBO(Solver):
    """Roof duality (QPBO) with persistencies, completion, probing (QPBO-P), improve (QPBO-I).

    Parameters
    ----------
    complete : {"icm", "tabu", "zeros"}
        How unlabelled variables are completed (on the residual problem).
    improve : int
        QPBO-I rounds (0: off).
    probe : bool
        QPBO-P probing on the residual components.
    probe_method : {"sequential", "batch"}
        ``"sequential"``: one variable at a time with weak persistencies; ``"batch"``: the
        free variables of a component probed together in roof-dual calls on stacked copies,
        strong persistencies only (see :func:`probe`). Both cost about the same here (the
        max-flow work, quadratic in the component size, dominates, not Python); bound the
        cost with ``time_limit`` or ``probe_rounds``.
    probe_rounds : int
        Probing passes (each on the residual the previous one left).
    weak : bool
        Use weak persistencies (strongly connected components), not only strong ones.
    resolution : float or None
        Energy per integer capacity step (None: the finest that 32-bit max-flow allows).
    time_limit : float or None
    seed : int

    Notes
    -----
    ``persistent`` marks the variables fixed by roof duality (and probing): some optimum of the
    quantised energy agrees with them. ``bound`` is the roof-dual bound minus the quantisation
    error (``info["quantization_error"]``). ``OPTIMAL`` when every variable is labelled.
    """

    name = "qpbo"
    exact = False
    max_arity = 2
    binary_only = True

    def __init__(
        self,
        *,
        complete: str = "icm",
        improve: int = 0,
        probe: bool = False,
        probe_method: str = "sequential",
        probe_rounds: int = 2,
        weak: bool = True,
        resolution: float | None = None,
        time_limit: float | None = None,
        seed: int = 0,
    ):
        self.complete = complete
        self.improve = improve
        self.probe = probe
        self.probe_method = probe_method
        self.probe_rounds = probe_rounds
        self.weak = weak
        self.resolution = resolution
        self.time_limit = time_limit
        self.seed = seed

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        if self.complete not in ("icm", "tabu", "zeros"):
            raise ValueError(f"complete must be 'icm', 'tabu' or 'zeros', got {self.complete!r}")
        p = pairwise_problem(graph, "qpbo")
        red = reduce_by_roof_duality(p, resolution=self.resolution, weak=self.weak)
        info = {"quantization_error": red.quant_error, "scale": red.scale}
        if not np.isfinite(red.bound):
            return Outcome(np.zeros(p.n, np.int64), status=Status.INFEASIBLE, bound=np.inf, info=info)
        x = self._fill(red, init)
        if p.has_hard and not graph.is_feasible(x):
            from .pairwise import ensure_feasible, penalised

            uu, ee, tt, _ = penalised(p)
            x, _ = ensure_feasible(graph, p, x, uu, ee, tt, self.seed, time_limit=run.time_left())
        run.report(x, bound=red.bound)
        n_rd = int(red.fixed.sum())
        if self.probe and not red.fixed.all():
            probe(
                red, float(graph.energy(x)), time_limit=run.time_left(),
                method=self.probe_method, rounds=self.probe_rounds,
            )
            y = self._fill(red, x)
            if graph.energy(y) <= graph.energy(x):
                x = y
            run.report(x)
        rng = np.random.default_rng(self.seed)
        for _ in range(int(self.improve)):
            if red.fixed.all() or run.out_of_time() or run.stopped:
                break
            x = _improve_round(p, red, x, rng)
            run.report(x)
        info.update(
            labelled=int(red.fixed.sum()),
            labelled_roof_dual=n_rd,
            strong=int(red.strong.sum()),
            n=p.n,
        )
        all_fixed = bool(red.fixed.all())
        # an infeasible completion is UNKNOWN (the wrapper substitutes a feasible labeling
        # when the shared feasibility check found one)
        e = float(graph.energy(x))
        bound = red.bound
        if not np.isfinite(e):
            status = Status.UNKNOWN
        elif all_fixed and np.array_equal(x, red.values):
            # every variable persistent (weak ones included): the labeling is optimal for the
            # quantised energy even where the roof-dual value is lower, so the proven bound
            # is the energy less twice the quantisation error
            status = Status.OPTIMAL
            bound = max(bound, e - 2.0 * red.quant_error)
        else:
            status = Status.FEASIBLE
        return Outcome(x, status=status, bound=bound, persistent=red.fixed.copy(), info=info)

    def _fill(self, red: Reduction, start) -> np.ndarray:
        x = red.values.copy()
        u, e, t, hv, hs, _, idx, _ = red.residual()
        x0 = None if start is None else np.asarray(start)[idx]
        x[idx] = complete(u, e, t, hv, hs, self.complete, self.seed, x0)
        return x


def _improve_round(p: PairwiseProblem, red: Reduction, x: np.ndarray, rng) -> np.ndarray:
    """One QPBO-I round: fix a random half of the unlabelled variables to ``x``, roof-dual the
    rest, and keep the labelling the autarky gives (never worse; checked)."""
    free = np.flatnonzero(~red.fixed)
    pick = free[rng.random(len(free)) < 0.5]
    fixed = red.fixed.copy()
    fixed[pick] = True
    vals = red.values.copy()
    vals[~red.fixed] = x[~red.fixed]
    u, e, t, c, idx = condition(p.unary, p.edges, p.tables, fixed, vals)
    hv, hs, broken = condition_hard((p.hard_vars, p.hard_states), fixed, vals)
    if broken or len(idx) == 0:
        return x
    rd = roof_dual(u, e, t, hard=(hv, hs), scale=red.scale)
    if not np.isfinite(rd.bound):
        return x
    y = x.copy()
    lab = rd.labels >= 0
    y[idx[lab]] = rd.labels[lab]
    ex = p.soft_energy(x) + (np.inf if p.violations(x).any() else 0.0)
    ey = p.soft_energy(y) + (np.inf if p.violations(y).any() else 0.0)
    return y if ey <= ex else x
