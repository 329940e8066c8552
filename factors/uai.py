"""The UAI model format (MARKOV and BAYES preambles), read and written.

A UAI file lists potentials ``f >= 0``; reading turns each table into energies ``-ln f`` and
every zero entry into a forbidden assignment (never an infinite or NaN energy), so the energy
of a labeling is ``-sum ln f`` and ``inf`` where some ``f`` is 0. BAYES files are read the same
way (a CPT is a factor over parents and child, child last). Variables get the names
``x0, x1, ...`` unless the caller supplies names.

Errors in a file raise :class:`factors.FileFormatError` naming the file and the 1-based line.

A file's declared sizes are checked before anything is allocated: the model's table entries,
as the compiled graph stores them (every table padded to the largest cardinality), may not
exceed :data:`MAX_TABLE_ENTRIES` (10**7, 80 MB of float64); a 22-byte file declaring one
variable of 10**9 states is refused at once instead of allocating gigabytes.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np

from .convert import energies_from_probabilities
from .errors import FactorError, FileFormatError
from .graph import CompiledGraph, FactorGraph

__all__ = ["MAX_TABLE_ENTRIES", "bayes_tables", "potential_tables", "read_uai", "write_uai"]

#: Largest model :func:`read_uai` accepts, in table entries as compiled (padded to the largest
#: cardinality): unaries ``n * K`` plus ``K ** arity`` per factor.
MAX_TABLE_ENTRIES = 10**7


class _Tokens:
    def __init__(self, path: str, text: str) -> None:
        self.path = path
        toks, lines = [], []
        for ln, line in enumerate(text.splitlines(), start=1):
            parts = line.split()
            toks.extend(parts)
            lines.extend([ln] * len(parts))
        self.toks, self.lines, self.pos = toks, lines, 0
        self.last_line = len(text.splitlines()) or 1

    def line(self) -> int:
        return self.lines[self.pos] if self.pos < len(self.lines) else self.last_line

    def fail(self, msg: str, line: int | None = None):
        raise FileFormatError(self.path, self.line() if line is None else line, msg)

    def word(self, what: str) -> str:
        if self.pos >= len(self.toks):
            self.fail(f"unexpected end of file, expected {what}")
        t = self.toks[self.pos]
        self.pos += 1
        return t

    def int(self, what: str, lo: int = 0, hi: int | None = None) -> int:
        ln = self.line()
        t = self.word(what)
        try:
            v = int(t)
        except ValueError:
            self.fail(f"expected an integer {what}, got {t!r}", ln)
        if v < lo or (hi is not None and v >= hi):
            rng = f">= {lo}" if hi is None else f"in [{lo}, {hi})"
            self.fail(f"{what} {v} out of range (must be {rng})", ln)
        return v

    def floats(self, count: int, what: str) -> np.ndarray:
        if self.pos + count > len(self.toks):
            self.fail(f"unexpected end of file in {what}: expected {count} values")
        chunk = self.toks[self.pos : self.pos + count]
        try:
            out = np.array(chunk, dtype=np.float64)
        except ValueError:
            for k, t in enumerate(chunk):
                try:
                    float(t)
                except ValueError:
                    self.fail(f"{what}: expected a number, got {t!r}", self.lines[self.pos + k])
            raise
        bad = ~np.isfinite(out) | (out < 0)
        if bad.any():
            k = int(np.argmax(bad))
            self.fail(
                f"{what}: value {chunk[k]} is not a finite non-negative potential",
                self.lines[self.pos + k],
            )
        self.pos += count
        return out


def read_uai(path: str | os.PathLike, *, names=None) -> FactorGraph:
    """Read a UAI MARKOV or BAYES model into a :class:`FactorGraph` (energies ``-ln f``).

    Parameters
    ----------
    path : path-like
    names : sequence of str, optional
        Variable names (default ``x0, x1, ...``).

    Raises
    ------
    FileNotFoundError
    FileFormatError
        With the file and line of the first problem.
    """
    p = str(path)
    try:
        text = Path(p).read_text()
    except UnicodeDecodeError:
        raise FileFormatError(p, None, "not a text file") from None
    tk = _Tokens(p, text)
    kind = tk.word("the preamble (MARKOV or BAYES)")
    if kind.upper() not in ("MARKOV", "BAYES"):
        tk.fail(f"preamble must be MARKOV or BAYES, got {kind!r}", tk.lines[0])
    n = tk.int("number of variables")
    cards = [tk.int(f"cardinality of variable {i}", lo=1) for i in range(n)]
    nf = tk.int("number of factors")
    scopes = []
    K = max(cards, default=1)
    entries = n * K  # the compiled unary table, padded
    for f in range(nf):
        a = tk.int(f"scope size of factor {f}")
        sc = [tk.int(f"variable of factor {f}", 0, n) for _ in range(a)]
        if len(set(sc)) != len(sc):
            tk.fail(f"factor {f} scope {sc} repeats a variable")
        scopes.append(sc)
        if a >= 2:
            entries += K**a  # exact (Python int): a padded table of this arity
    if entries > MAX_TABLE_ENTRIES:
        tk.fail(
            f"model too large: {entries:.3g} table entries (tables padded to {K} states) exceed "
            f"the cap of {MAX_TABLE_ENTRIES:.0e} (factors.uai.MAX_TABLE_ENTRIES)",
            tk.lines[0] if tk.lines else 1,
        )
    g = FactorGraph()
    g.add_variables(
        n, cards if n else 2, names=list(names) if names else [f"x{i}" for i in range(n)]
    )
    # parse every table first, then add them in batches grouped by shape (fast for big files)
    groups: dict[tuple, tuple[list, list]] = {}
    for f, sc in enumerate(scopes):
        ln = tk.line()
        want = int(np.prod([cards[v] for v in sc])) if sc else 1
        cnt = tk.int(f"entry count of factor {f}")
        if cnt != want:
            tk.fail(f"factor {f} has {cnt} entries, its scope {sc} needs {want}", ln)
        vals = tk.floats(cnt, f"factor {f}")  # validated: finite, >= 0
        if not sc:
            if vals[0] == 0:
                tk.fail(f"factor {f} is a zero constant: no labeling has positive probability", ln)
            g.add_constant(float(-np.log(vals[0])))
            continue
        ss, tt = groups.setdefault(tuple(cards[v] for v in sc), ([], []))
        ss.append(sc)
        tt.append(vals)
    for shape, (ss, tt) in groups.items():
        sc = np.array(ss, dtype=np.int64)
        tab, zero = energies_from_probabilities(np.stack(tt).reshape((len(ss),) + shape))
        if sc.shape[1] == 1:
            g.add_unaries(sc[:, 0], tab)
        else:
            g.add_factors(sc, tab)
        if zero.any():
            rows = np.argwhere(zero)  # [m, 1 + arity]: factor index, then states
            g.add_forbidden_batch(sc[rows[:, 0]], rows[:, 1:])
    if tk.pos < len(tk.toks):
        tk.fail(f"unexpected trailing content {tk.toks[tk.pos]!r}")
    return g


def _hard_tables(c: CompiledGraph):
    """Hard constraints as 0/1 potential tables: yields (scope list, table)."""
    ns = c.n_states
    for scopes, assign in c.forbidden:
        for sc, a in zip(scopes, assign, strict=True):
            t = np.ones(tuple(int(ns[v]) for v in sc))
            t[tuple(a)] = 0.0
            yield [int(v) for v in sc], t
    for grp in range(len(c.amo_ptr) - 1):
        sl = slice(int(c.amo_ptr[grp]), int(c.amo_ptr[grp + 1]))
        lv, ls = c.amo_vars[sl], c.amo_states[sl]
        sc = sorted(set(int(v) for v in lv))
        pos = {v: k for k, v in enumerate(sc)}
        shape = tuple(int(ns[v]) for v in sc)
        if int(np.prod(shape)) > 2**20:
            raise FactorError(f"at-most-one group {grp} is too large to write as a table")
        t = np.ones(shape)
        for idx in itertools.product(*[range(k) for k in shape]):
            if sum(idx[pos[int(v)]] == s for v, s in zip(lv, ls, strict=True)) > 1:
                t[idx] = 0.0
        yield sc, t
    for (a, b), (sa, sb) in zip(c.excl_vars, c.excl_states, strict=True):
        t = np.ones((int(ns[a]), int(ns[b])))
        t[sa, sb] = 0.0
        if a < b:
            yield [int(a), int(b)], t
        else:
            yield [int(b), int(a)], t.T


def potential_tables(graph: FactorGraph | CompiledGraph):
    """Every factor as ``(scope, potential table exp(-E), is_hard)``; hard ones are 0/1 tables.

    The graph's constant is folded into the first table. Used by :func:`write_uai` and
    :func:`factors.interop.to_pgmpy`.
    """
    c = graph.compile() if isinstance(graph, FactorGraph) else graph
    ns = c.n_states
    out = []
    for v in range(c.n_variables):
        out.append(([v], c.unary[v, : ns[v]]))
    E, P = c.merged_pairwise
    for e in range(len(E)):
        i, j = int(E[e, 0]), int(E[e, 1])
        out.append(([i, j], P[e, : ns[i], : ns[j]]))
    for grp in c.higher:
        for f in range(len(grp)):
            sc = [int(v) for v in grp.scopes[f]]
            out.append((sc, grp.tables[(f,) + tuple(slice(0, int(ns[v])) for v in sc)]))
    res = [(sc, np.exp(-np.asarray(t, dtype=np.float64)), False) for sc, t in out]
    if res and c.constant:
        res[0] = (res[0][0], res[0][1] * np.exp(-c.constant), False)
    res.extend((sc, t, True) for sc, t in _hard_tables(c))
    return res


def bayes_tables(
    graph: FactorGraph | CompiledGraph, *, rtol: float = 1e-9
) -> list[tuple[list[int], np.ndarray]]:
    """The graph as one conditional probability table per variable, or :class:`FactorError`.

    A BAYES model is ``p(x) = prod_i P(x_i | parents_i)`` over a directed acyclic graph: one
    table per variable, normalised over its child for every parent configuration. A factor
    graph is an arbitrary sum of energies, so in general it has no such form with the same
    scopes (a cycle of pairwise terms, any energy whose ``sum exp(-E)`` is not 1, a table that
    sums to 1 over none of its variables); it is written as BAYES exactly when its factors are
    already CPTs. This function finds them: hard constraints are folded into the soft table of
    the same scope (a zero CPT entry is read as such a constraint), all-zero-energy unaries are
    dropped, a unary that is not itself a CPT is folded into a table it makes normalised over
    that variable, each table is assigned to one variable it is normalised over (a matching),
    and the parent graph must be acyclic.

    Returns
    -------
    list of (scope, table)
        Entry ``i`` is the CPT of variable ``i``: scope ``parents + [i]`` (child last), table of
        probabilities with the child on the last axis.

    Raises
    ------
    FactorError
        Naming the table or variable that prevents the BAYES form.
    """
    c = graph.compile() if isinstance(graph, FactorGraph) else graph
    n = c.n_variables
    tabs = potential_tables(c)
    soft: list[list] = []
    by_scope: dict[frozenset, int] = {}
    for sc, t, hard in tabs:
        key = frozenset(sc)
        if hard and key in by_scope:
            k = by_scope[key]
            hs = soft[k][0]
            perm = [sc.index(v) for v in hs]  # hard table axes into the host's order
            soft[k][1] = soft[k][1] * np.transpose(t, perm)
            continue
        by_scope.setdefault(key, len(soft))
        soft.append([list(sc), np.asarray(t, dtype=np.float64)])

    def normal_axes(sc, t) -> list[int]:
        return [
            k for k in range(len(sc)) if np.allclose(t.sum(axis=k), 1.0, rtol=rtol, atol=rtol)
        ]

    multi = [k for k, (sc, _) in enumerate(soft) if len(sc) > 1]
    drop = set()
    for k, (sc, t) in enumerate(soft):
        if len(sc) != 1:
            continue
        v = sc[0]
        if np.all(t == 1.0):
            drop.add(k)
            continue
        if normal_axes(sc, t):
            continue  # a root's prior
        for m in multi:
            hs, ht = soft[m]
            if v in hs:
                shape = [1] * len(hs)
                shape[hs.index(v)] = len(t)
                prod = ht * t.reshape(shape)
                if hs.index(v) in normal_axes(hs, prod):
                    soft[m][1] = prod
                    drop.add(k)
                    break
        else:
            raise FactorError(
                f"write_uai BAYES: the unary of variable {v} sums to {float(t.sum()):.6g}, not 1, "
                "and makes no table containing it a CPT; the graph is not a Bayesian network "
                "(write MARKOV)"
            )
    facs = [f for k, f in enumerate(soft) if k not in drop]
    if len(facs) != n:
        raise FactorError(
            f"write_uai BAYES: a Bayesian network has one CPT per variable; this graph has "
            f"{len(facs)} tables (hard constraints and unaries folded) for {n} variables "
            "(write MARKOV)"
        )
    cands = []
    for sc, t in facs:
        ax = normal_axes(sc, t)
        if not ax:
            raise FactorError(
                f"write_uai BAYES: the table on variables {sc} sums to 1 over none of them for "
                "every configuration of the others: not a CPT (write MARKOV)"
            )
        cands.append([sc[k] for k in ax])
    # one table per child: augmenting-path bipartite matching (tables -> variables)
    owner = [-1] * n
    for f in range(len(facs)):
        seen: set = set()

        def augment(f: int, seen: set = seen) -> bool:
            for v in cands[f]:
                if v not in seen:
                    seen.add(v)
                    if owner[v] < 0 or augment(owner[v]):
                        owner[v] = f
                        return True
            return False

        if not augment(f):
            raise FactorError(
                f"write_uai BAYES: no assignment of one CPT per variable exists (the table on "
                f"{facs[f][0]} finds no free child) (write MARKOV)"
            )
    out = []
    indeg = [0] * n
    kids: list[list[int]] = [[] for _ in range(n)]
    for v in range(n):
        sc, t = facs[owner[v]]
        k = sc.index(v)
        parents = [u for u in sc if u != v]
        for u in parents:
            kids[u].append(v)
            indeg[v] += 1
        out.append((parents + [v], np.moveaxis(t, k, -1)))
    queue = [v for v in range(n) if indeg[v] == 0]
    seen_n = 0
    while queue:
        u = queue.pop()
        seen_n += 1
        for w in kids[u]:
            indeg[w] -= 1
            if indeg[w] == 0:
                queue.append(w)
    if seen_n != n:
        cyc = [v for v in range(n) if indeg[v] > 0]
        raise FactorError(
            f"write_uai BAYES: the CPTs' parent graph has a cycle through variables {cyc[:10]} "
            "(write MARKOV)"
        )
    return out


def write_uai(
    graph: FactorGraph | CompiledGraph, path: str | os.PathLike, *, kind: str = "MARKOV"
) -> None:
    """Write ``graph`` as a UAI MARKOV or BAYES model (potentials ``exp(-E)``, 17 digits).

    ``kind="MARKOV"`` always works: hard constraints become 0/1 tables, so :func:`read_uai`
    restores them as forbidden assignments; unaries are written for every variable (also
    all-zero ones), so the file lists each variable in at least one factor. ``kind="BAYES"``
    writes one CPT per variable (factor ``i`` is the CPT of variable ``i``, child last) when the
    graph's factors are CPTs, see :func:`bayes_tables`, and raises :class:`FactorError` saying
    why when they are not. Energies beyond about 700 under- or overflow ``exp``; such graphs
    raise :class:`FactorError`.
    """
    kind = str(kind).upper()
    if kind not in ("MARKOV", "BAYES"):
        raise FactorError(f"write_uai: kind must be 'MARKOV' or 'BAYES', got {kind!r}")
    c = graph.compile() if isinstance(graph, FactorGraph) else graph
    if kind == "BAYES":
        tables = [(sc, t, False) for sc, t in bayes_tables(c)]
    else:
        tables = potential_tables(c)
    for sc, t, hard in tables:
        if not hard and (not np.all(np.isfinite(t)) or (kind == "MARKOV" and np.any(t == 0))):
            raise FactorError(f"factor on {sc}: energies too large for exp() in UAI output")
    lines = [
        kind,
        str(c.n_variables),
        " ".join(str(int(k)) for k in c.n_states),
        str(len(tables)),
    ]
    lines += [" ".join([str(len(sc))] + [str(v) for v in sc]) for sc, _, _ in tables]
    lines.append("")
    for _, t, _ in tables:
        flat = np.asarray(t, dtype=np.float64).reshape(-1)
        lines.append(str(len(flat)))
        lines.append(" ".join(repr(float(x)) for x in flat))
        lines.append("")
    Path(path).write_text("\n".join(lines))
