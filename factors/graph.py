"""The discrete factor graph: build with objects or batched arrays, solve on compiled arrays.

Convention: energies, minimised. The energy of a labeling ``x`` is::

    E(x) = constant + sum_i U_i(x_i) + sum_(i,j) P_ij(x_i, x_j) + sum_f T_f(x_scope(f))

and ``inf`` when ``x`` breaks any hard constraint (forbidden assignment, at-most-one, mutual
exclusion). Tables are C-ordered over their scope; scopes in any order are canonicalised to
ascending variable order (tables transposed to match); user arrays are never mutated.

Examples
--------
>>> g = FactorGraph()
>>> a, b = g.add_variables(2)
>>> g.add_unaries([a, b], [[0.0, 1.0], [0.0, -2.0]])
>>> g.add_pairwise([[a, b]], [[0.0, 0.0], [0.0, 3.0]])
>>> float(g.energy([1, 1])), float(g.energy([0, 1]))
(2.0, -2.0)
>>> g.add_exclusions([[a, b]])
>>> float(g.energy([1, 1]))
inf
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .convert import energies_from_probabilities
from .errors import FactorError
from .factor import (
    AtMostOne,
    Factor,
    ForbiddenAssignments,
    MutualExclusion,
    TableFactor,
)
from .tables import (
    DISTANCE_KINDS,
    DistanceTables,
    Potts,
    SparsePairwise,
    SparseTables,
    TruncatedLinear,
    TruncatedQuadratic,
    check_distance_params,
    per_factor,
)

__all__ = ["CompiledGraph", "FactorGraph", "TableGroup"]


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _int_array(x, what: str) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or a.size == 0):
        if (
            np.issubdtype(a.dtype, np.floating)
            and a.size
            and np.all(np.isfinite(a))
            and np.all(a == np.round(a))
        ):
            return a.astype(np.int64)
        raise FactorError(f"{what} must be integers, got dtype {a.dtype}")
    return a.astype(np.int64, copy=False)


def _check_finite(table: np.ndarray, what: str, index_offset: tuple = ()) -> None:
    bad = ~np.isfinite(table)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        val = table[idx]
        kind = "NaN" if np.isnan(val) else repr(float(val))
        raise FactorError(
            f"{what}: entry {index_offset + idx} is {kind}; energies must be finite "
            "(express impossible states with add_forbidden / hard constraints)"
        )


@dataclass(frozen=True)
class TableGroup:
    """Higher-order table factors of one arity: ``tables[f, s_1, ..., s_a]`` over ``scopes[f]``.

    Tables are padded to ``max_states`` per axis (padding entries are 0 and never indexed by a
    valid labeling). Scopes are strictly ascending.
    """

    scopes: np.ndarray  # [F, a] int64
    tables: np.ndarray  # [F, K, ..., K] float64

    @property
    def arity(self) -> int:
        return int(self.scopes.shape[1])

    def __len__(self) -> int:
        return int(self.scopes.shape[0])


@dataclass(frozen=True)
class CompiledGraph:
    """Read-only arrays a solver reads. Build with :meth:`FactorGraph.compile`.

    Attributes
    ----------
    n_states : int64 [n]
        States per variable.
    unary : float64 [n, K]
        Summed unary energies, padded to ``K = max_states`` with 0.
    edges : int64 [E, 2]
        Pairwise scopes with ``edges[:, 0] < edges[:, 1]``; duplicates are kept as added
        (see :attr:`merged_pairwise`).
    pairwise : float64 [E, K, K]
        ``pairwise[e, s_i, s_j]``, padded with 0: a dense view of every pairwise factor,
        compact ones included, materialised (and cached) on first access. Solvers that can
        read :attr:`compact` directly should, to keep memory at O(E).
    dense_index : int64 [Ed]
        Rows of ``edges`` that carry dense tables, ``dense_tables [Ed, K, K]`` (padded with 0).
    compact : tuple of DistanceTables / SparseTables
        Compact pairwise factors (Potts, truncated linear / quadratic, sparse), one group per
        kind; each ``index`` names its rows of ``edges``. Every row of ``edges`` is in exactly
        one of ``dense_index`` and the groups' ``index``.
    higher : tuple of TableGroup
        Higher-order tables grouped by arity.
    forbidden : tuple of TableGroup-like pairs
        ``(scopes[F, a], assignments[F, a])`` per arity: forbidden joint states.
    amo_ptr, amo_vars, amo_states : int64
        At-most-one groups in CSR form: group ``g`` holds literals
        ``amo_vars[amo_ptr[g]:amo_ptr[g+1]] == amo_states[...]``.
    excl_vars, excl_states : int64 [M, 2]
        Mutual exclusions: not both literals.
    constant : float
    names : tuple
        Variable names (``None`` where unnamed).
    """

    n_states: np.ndarray
    unary: np.ndarray
    edges: np.ndarray
    dense_index: np.ndarray
    dense_tables: np.ndarray
    compact: tuple
    higher: tuple
    forbidden: tuple
    amo_ptr: np.ndarray
    amo_vars: np.ndarray
    amo_states: np.ndarray
    excl_vars: np.ndarray
    excl_states: np.ndarray
    constant: float
    names: tuple

    # ---- pairwise views ------------------------------------------------------------------
    @cached_property
    def pairwise(self) -> np.ndarray:
        """float64 ``[E, K, K]``: every pairwise factor as a dense table (padded with 0),
        built on first access from ``dense_tables`` and ``compact``."""
        E, K = len(self.edges), self.max_states
        if not self.compact and len(self.dense_index) == E:
            if np.array_equal(self.dense_index, np.arange(E)):
                return self.dense_tables
        out = np.zeros((E, K, K))
        out[self.dense_index] = self.dense_tables
        for grp in self.compact:
            out[grp.index] = grp.dense(K) * self._pair_mask(grp.index)
        return _ro(out)

    def _pair_mask(self, rows: np.ndarray) -> np.ndarray:
        """``[F, K, K]`` 1.0 on real joint states of the edges ``rows``, 0 on padding."""
        sm = self.state_mask.astype(np.float64)
        e = self.edges[rows]
        return sm[e[:, 0], :, None] * sm[e[:, 1], None, :]

    @property
    def has_compact(self) -> bool:
        """Some pairwise factors are compact (Potts, truncated, sparse)."""
        return any(len(grp) for grp in self.compact)

    @property
    def nbytes(self) -> int:
        """Bytes held by the compiled arrays (cached views such as :attr:`pairwise` not
        counted unless they are the stored dense tables themselves)."""
        arrs = [self.n_states, self.unary, self.edges, self.dense_index, self.dense_tables,
                self.amo_ptr, self.amo_vars, self.amo_states, self.excl_vars, self.excl_states]
        arrs += [g.scopes for g in self.higher] + [g.tables for g in self.higher]
        arrs += [a for pair in self.forbidden for a in pair]
        return int(sum(a.nbytes for a in arrs) + sum(g.nbytes for g in self.compact))

    def pair_rows(self, edge_rows: np.ndarray, other_states: np.ndarray, side: int) -> np.ndarray:
        """Local energies of pairwise factors as functions of one end's state.

        For each ``k``, ``out[k, s]`` is factor ``edge_rows[k]``'s energy with the variable at
        ``side`` (0: ``edges[., 0]``, 1: ``edges[., 1]``) in state ``s`` and the other end in
        ``other_states[k]``; O(K) per factor for compact kinds (O(K + entries) for sparse),
        padded states included (no dense table is built).
        """
        K = self.max_states
        rows = np.asarray(edge_rows, dtype=np.int64)
        out = np.empty((len(rows), K))
        kind, pos = self._row_kind
        k_of, p_of = kind[rows], pos[rows]
        dm = k_of < 0
        if dm.any():
            t = self.dense_tables[p_of[dm]]
            o = np.asarray(other_states)[dm]
            out[dm] = t[np.arange(len(o)), :, o] if side == 0 else t[np.arange(len(o)), o, :]
        for gi, grp in enumerate(self.compact):
            sel = k_of == gi
            if not sel.any():
                continue
            if isinstance(grp, SparseTables):
                out[sel] = grp.rows(K, p_of[sel], np.asarray(other_states)[sel], side)
            else:
                out[sel] = grp.rows(K, p_of[sel], np.asarray(other_states)[sel])
        return out

    @cached_property
    def _row_kind(self) -> tuple[np.ndarray, np.ndarray]:
        """Per row of ``edges``: its group (-1 dense, else index into ``compact``) and its
        position in that group."""
        E = len(self.edges)
        kind = np.full(E, -1, np.int64)
        pos = np.zeros(E, np.int64)
        pos[self.dense_index] = np.arange(len(self.dense_index))
        for gi, grp in enumerate(self.compact):
            kind[grp.index] = gi
            pos[grp.index] = np.arange(len(grp))
        return _ro(kind), _ro(pos)

    # ---- summaries -----------------------------------------------------------------------
    @property
    def n_variables(self) -> int:
        return int(self.n_states.shape[0])

    @property
    def max_states(self) -> int:
        return int(self.unary.shape[1])

    @property
    def is_binary(self) -> bool:
        """All variables have (at most) two states."""
        return bool(np.all(self.n_states <= 2))

    @property
    def max_arity(self) -> int:
        """Largest soft-factor arity (1 if only unaries)."""
        a = [1]
        if len(self.edges):
            a.append(2)
        a += [g.arity for g in self.higher if len(g)]
        return max(a)

    @property
    def is_pairwise(self) -> bool:
        """No higher-order soft tables and no hard constraint of arity > 2."""
        return not any(len(g) for g in self.higher) and all(
            s.shape[1] <= 2 for s, _ in self.forbidden
        )

    @property
    def has_hard(self) -> bool:
        return bool(
            any(len(s) for s, _ in self.forbidden) or len(self.amo_vars) or len(self.excl_vars)
        )

    @cached_property
    def state_mask(self) -> np.ndarray:
        """bool [n, K]: which padded states exist."""
        return _ro(np.arange(self.max_states)[None, :] < self.n_states[:, None])

    # ---- labels & energy -----------------------------------------------------------------
    def check_labels(self, labels) -> np.ndarray:
        """Validate labels (``[n]`` or ``[B, n]``) and return them as int64 ``[B, n]``."""
        L = _int_array(labels, "labels")
        if L.ndim == 1:
            L = L[None, :]
        if L.ndim != 2 or L.shape[1] != self.n_variables:
            raise FactorError(
                f"labels must have shape [{self.n_variables}] or [B, {self.n_variables}], "
                f"got {tuple(np.shape(labels))}"
            )
        bad = (L < 0) | (L >= self.n_states[None, :])
        if bad.any():
            b, v = (int(i) for i in np.argwhere(bad)[0])
            raise FactorError(
                f"label of variable {self._vname(v)} is {int(L[b, v])}, out of range "
                f"[0, {int(self.n_states[v])})"
            )
        return L

    def _vname(self, v: int) -> str:
        nm = self.names[v] if v < len(self.names) else None
        return f"{v} ({nm!r})" if nm is not None else str(v)

    def soft_energy(self, labels) -> np.ndarray:
        """Energy ignoring hard constraints, float64 ``[B]`` (or scalar for one labeling)."""
        L, single = self._prep(labels)
        e = self._soft(L)
        return e[0] if single else e

    def violations(self, labels) -> np.ndarray:
        """Number of broken hard constraints, int64 ``[B]`` (or scalar)."""
        L, single = self._prep(labels)
        v = self._violations(L)
        return v[0] if single else v

    def energy(self, labels) -> np.ndarray:
        """Energy of one labeling ``[n]`` (a float) or a batch ``[B, n]``; ``inf`` if infeasible."""
        L, single = self._prep(labels)
        e = np.where(self._violations(L) > 0, np.inf, self._soft(L))
        return e[0] if single else e

    def is_feasible(self, labels) -> np.ndarray:
        L, single = self._prep(labels)
        ok = self._violations(L) == 0
        return ok[0] if single else ok

    def _prep(self, labels):
        single = np.ndim(labels) == 1
        return self.check_labels(labels), single

    def _soft(self, L: np.ndarray) -> np.ndarray:
        B = L.shape[0]
        e = np.full(B, float(self.constant))
        if self.n_variables:
            e += self.unary[np.arange(self.n_variables)[None, :], L].sum(axis=1)
        if len(self.dense_index):
            ed = self.edges[self.dense_index]
            ar = np.arange(len(ed))[None, :]
            e += self.dense_tables[ar, L[:, ed[:, 0]], L[:, ed[:, 1]]].sum(axis=1)
        for grp in self.compact:
            if len(grp):
                ed = self.edges[grp.index]
                e += grp.energies(L[:, ed[:, 0]], L[:, ed[:, 1]]).sum(axis=1)
        for g in self.higher:
            if len(g):
                idx = (np.arange(len(g))[None, :],) + tuple(
                    L[:, g.scopes[:, k]] for k in range(g.arity)
                )
                e += g.tables[idx].sum(axis=1)
        return e

    def _violations(self, L: np.ndarray) -> np.ndarray:
        B = L.shape[0]
        v = np.zeros(B, dtype=np.int64)
        for scopes, assign in self.forbidden:
            if len(scopes):
                v += np.all(L[:, scopes] == assign[None], axis=2).sum(axis=1)
        if len(self.amo_vars):
            hit = (L[:, self.amo_vars] == self.amo_states[None, :]).astype(np.int64)
            counts = np.add.reduceat(hit, self.amo_ptr[:-1], axis=1)
            v += (counts > 1).sum(axis=1)
        if len(self.excl_vars):
            a = L[:, self.excl_vars[:, 0]] == self.excl_states[None, :, 0]
            b = L[:, self.excl_vars[:, 1]] == self.excl_states[None, :, 1]
            v += (a & b).sum(axis=1)
        return v

    # ---- derived views for solvers -------------------------------------------------------
    @cached_property
    def merged_pairwise(self) -> tuple[np.ndarray, np.ndarray]:
        """``(edges [E', 2], tables [E', K, K])`` with duplicate edges summed (sorted by edge)."""
        if not len(self.edges):
            return self.edges, self.pairwise
        n = max(self.n_variables, 1)
        key = self.edges[:, 0] * n + self.edges[:, 1]
        uniq, inv = np.unique(key, return_inverse=True)
        if len(uniq) == len(key) and np.all(np.diff(key) > 0):
            return self.edges, self.pairwise
        tab = np.zeros((len(uniq),) + self.pairwise.shape[1:])
        np.add.at(tab, inv, self.pairwise)
        e = np.stack([uniq // n, uniq % n], axis=1)
        return _ro(e), _ro(tab)

    @cached_property
    def hard_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """All hard constraints of arity <= 2 as literal conflicts.

        Returns ``(vars [M, 2], states [M, 2])``: the labeling must not have both
        ``x[vars[m, 0]] == states[m, 0]`` and ``x[vars[m, 1]] == states[m, 1]``. Mutual
        exclusions, at-most-one groups (as their cliques) and forbidden pairs are included;
        forbidden single states appear with ``vars[m, 0] == vars[m, 1]`` and equal states.
        Forbidden assignments of arity > 2 are not included.
        """
        vs, ss = [self.excl_vars], [self.excl_states]
        for g in range(len(self.amo_ptr) - 1):
            lv = self.amo_vars[self.amo_ptr[g] : self.amo_ptr[g + 1]]
            ls = self.amo_states[self.amo_ptr[g] : self.amo_ptr[g + 1]]
            a, b = np.triu_indices(len(lv), 1)
            vs.append(np.stack([lv[a], lv[b]], 1))
            ss.append(np.stack([ls[a], ls[b]], 1))
        for scopes, assign in self.forbidden:
            if scopes.shape[1] == 1:
                vs.append(np.repeat(scopes, 2, axis=1))
                ss.append(np.repeat(assign, 2, axis=1))
            elif scopes.shape[1] == 2:
                vs.append(scopes)
                ss.append(assign)
        return _ro(np.concatenate(vs).reshape(-1, 2)), _ro(np.concatenate(ss).reshape(-1, 2))

    def unary_argmin(self) -> np.ndarray:
        """Per-variable argmin of the unary energies (valid states only)."""
        u = np.where(self.state_mask, self.unary, np.inf)
        return np.argmin(u, axis=1).astype(np.int64) if self.n_variables else np.zeros(0, np.int64)


class FactorGraph:
    """A discrete factor graph over variables with any number of states.

    Build with :meth:`add_variables`, the batched adders (:meth:`add_unaries`,
    :meth:`add_pairwise`, :meth:`add_factors`, :meth:`add_exclusions`) or :meth:`add` with
    :mod:`factors.factor` objects; then :meth:`compile` freezes everything into a
    :class:`CompiledGraph`. Adding after compiling is allowed (the next compile sees it).
    """

    def __init__(self) -> None:
        self._ns_chunks: list[np.ndarray] = []
        self._ns_cache: np.ndarray | None = np.zeros(0, np.int64)
        self._n = 0
        self._names: dict[int, str] = {}
        self._index: dict[Hashable, int] = {}
        self._unary: list[tuple[np.ndarray, np.ndarray]] = []
        self._pair: list[tuple[np.ndarray, np.ndarray]] = []
        self._high: list[tuple[np.ndarray, np.ndarray]] = []
        self._forbid: list[tuple[np.ndarray, np.ndarray]] = []
        self._amo: list[tuple[np.ndarray, np.ndarray]] = []
        self._excl: list[tuple[np.ndarray, np.ndarray]] = []
        self._constant = 0.0
        self._compiled: CompiledGraph | None = None

    # ---- variables -----------------------------------------------------------------------
    @property
    def n_variables(self) -> int:
        return self._n

    @property
    def n_states(self) -> np.ndarray:
        """int64 [n], read-only."""
        if self._ns_cache is None:
            self._ns_cache = _ro(np.concatenate(self._ns_chunks))
        return self._ns_cache

    @property
    def names(self) -> tuple:
        return tuple(self._names.get(i) for i in range(self._n))

    def add_variable(self, n_states: int = 2, name: str | None = None) -> int:
        """Add one variable with ``n_states`` states; returns its index."""
        return int(self.add_variables(1, n_states, None if name is None else [name])[0])

    def add_variables(
        self, count: int, n_states: int | Sequence[int] = 2, names: Sequence[str] | None = None
    ) -> np.ndarray:
        """Add ``count`` variables; returns their indices (int64 array).

        Parameters
        ----------
        count : int
        n_states : int or sequence of int
            States per variable (>= 1), shared or one per variable.
        names : sequence of str, optional
            Unique names (any hashable that is not an int).
        """
        count = int(count)
        if count < 0:
            raise FactorError(f"variable count must be >= 0, got {count}")
        ns = np.broadcast_to(_int_array(n_states, "n_states"), (count,)).astype(np.int64)
        if count and ns.min() < 1:
            k = int(np.argmin(ns))
            raise FactorError(f"variable {self._n + k} has n_states={int(ns[k])}; need >= 1")
        ids = np.arange(self._n, self._n + count, dtype=np.int64)
        if names is not None:
            names = list(names)
            if len(names) != count:
                raise FactorError(f"got {len(names)} names for {count} variables")
            for i, nm in zip(ids, names, strict=True):
                if isinstance(nm, (int, np.integer)) or nm is None:
                    raise FactorError(f"variable name {nm!r} must be a non-integer hashable")
                if nm in self._index:
                    raise FactorError(f"duplicate variable name {nm!r}")
                self._index[nm] = int(i)
                self._names[int(i)] = nm
        self._ns_chunks.append(ns)
        self._ns_cache = None
        self._n += count
        self._dirty()
        return ids

    def index(self, var):
        """Index of a variable given by index or name (or a sequence of them)."""
        if isinstance(var, (str, int, np.integer)) or not isinstance(var, Iterable):
            return self._resolve_one(var)
        return np.array([self._resolve_one(v) for v in var], dtype=np.int64)

    def _resolve_one(self, v) -> int:
        if isinstance(v, (bool, np.bool_)):
            raise FactorError(f"unknown variable {v!r}")
        if isinstance(v, (int, np.integer)):
            if not 0 <= int(v) < self._n:
                raise FactorError(f"unknown variable {int(v)} (graph has {self._n} variables)")
            return int(v)
        try:
            return self._index[v]
        except (KeyError, TypeError):
            raise FactorError(f"unknown variable {v!r}") from None

    def _scope(self, scope, what: str) -> np.ndarray:
        if isinstance(scope, np.ndarray) and np.issubdtype(scope.dtype, np.integer):
            s = scope.astype(np.int64).reshape(-1)
            self._check_vars(s, what)
        else:
            s = np.array([self._resolve_one(v) for v in scope], dtype=np.int64)
        if len(np.unique(s)) != len(s):
            raise FactorError(f"{what}: scope {s.tolist()} repeats a variable")
        return s

    def _check_vars(self, v: np.ndarray, what: str) -> None:
        bad = (v < 0) | (v >= self._n)
        if bad.any():
            k = tuple(int(i) for i in np.argwhere(bad)[0])
            raise FactorError(
                f"{what}: unknown variable {int(v[k])} at index {k} (graph has {self._n} variables)"
            )

    def _dirty(self) -> None:
        self._compiled = None

    # ---- soft factors --------------------------------------------------------------------
    def add_constant(self, value: float) -> None:
        """Add a constant to every labeling's energy."""
        value = float(value)
        if not np.isfinite(value):
            raise FactorError(f"constant energy must be finite, got {value!r}")
        self._constant += value
        self._dirty()

    def add_unaries(self, variables, energies) -> None:
        """Add unary energies ``energies[k, s]`` to ``variables[k]`` (batched).

        Parameters
        ----------
        variables : array_like of int, shape [m]
        energies : array_like, shape [m, K]
            All listed variables must have exactly K states.
        """
        v = _int_array(variables, "unary variables").reshape(-1)
        self._check_vars(v, "add_unaries")
        t = np.array(energies, dtype=np.float64, copy=True)
        if t.ndim != 2 or t.shape[0] != len(v):
            raise FactorError(f"add_unaries: energies must have shape [{len(v)}, K], got {t.shape}")
        ns = self.n_states[v]
        bad = ns != t.shape[1]
        if bad.any():
            k = int(np.argmax(bad))
            raise FactorError(
                f"add_unaries: unary {k} on variable {int(v[k])} has {t.shape[1]} entries, "
                f"the variable has {int(ns[k])} states"
            )
        _check_finite(t, "add_unaries: unary table")
        self._unary.append((v, t))
        self._dirty()

    def add_unary(self, var, energies) -> None:
        """Add one unary table to ``var`` (index or name)."""
        self.add_unaries([self._resolve_one(var)], np.asarray(energies, dtype=np.float64)[None])

    def add_pairwise(self, edges, tables) -> None:
        """Add pairwise tables ``tables[e, s_i, s_j]`` on ``edges[e] = (i, j)`` (batched).

        Parameters
        ----------
        edges : array_like of int, shape [E, 2]
            Either order; ``(j, i)`` is stored as ``(i, j)`` with the table transposed.
        tables : array_like, shape [K1, K2] (shared) or [E, K1, K2]
        """
        e = (
            _int_array(edges, "edges").reshape(-1, 2)
            if np.size(edges)
            else np.zeros((0, 2), np.int64)
        )
        self._check_vars(e, "add_pairwise")
        t = np.asarray(tables, dtype=np.float64)
        shared = t.ndim == 2
        if not (shared or (t.ndim == 3 and t.shape[0] == len(e))):
            raise FactorError(
                f"add_pairwise: tables must have shape [K1, K2] or [{len(e)}, K1, K2], "
                f"got {t.shape}"
            )
        if not len(e):
            return
        k1, k2 = t.shape[-2:]
        ns = self.n_states
        bad = (ns[e[:, 0]] != k1) | (ns[e[:, 1]] != k2)
        if bad.any():
            k = int(np.argmax(bad))
            i, j = int(e[k, 0]), int(e[k, 1])
            raise FactorError(
                f"add_pairwise: factor {k} on ({i}, {j}) has table shape ({k1}, {k2}), the "
                f"variables have ({int(ns[i])}, {int(ns[j])}) states"
            )
        same = e[:, 0] == e[:, 1]
        if same.any():
            k = int(np.argmax(same))
            raise FactorError(f"add_pairwise: factor {k} joins variable {int(e[k, 0])} to itself")
        _check_finite(t, "add_pairwise: table")
        swap = e[:, 0] > e[:, 1]
        keep = ~swap
        # swapped edges are stored as (j, i) with the table transposed (own block when the
        # table is not square)
        if shared:
            if keep.any():
                self._pair.append((e[keep].copy(), t.copy()))
            if swap.any():
                self._pair.append((e[swap][:, ::-1].copy(), t.T.copy()))
        elif not swap.any():
            self._pair.append((e.copy(), t.copy()))
        else:
            if keep.any():
                self._pair.append((e[keep], t[keep]))
            self._pair.append((e[swap][:, ::-1].copy(), np.swapaxes(t[swap], 1, 2).copy()))
        self._dirty()

    # ---- compact pairwise tables ---------------------------------------------------------
    def _pair_edges(self, edges, what: str) -> np.ndarray:
        e = (
            _int_array(edges, "edges").reshape(-1, 2)
            if np.size(edges)
            else np.zeros((0, 2), np.int64)
        )
        self._check_vars(e, what)
        same = e[:, 0] == e[:, 1]
        if same.any():
            k = int(np.argmax(same))
            raise FactorError(f"{what}: factor {k} joins variable {int(e[k, 0])} to itself")
        return e

    def _add_distance(self, kind: str, edges, weight, truncation, what: str) -> None:
        e = self._pair_edges(edges, what)
        w, t = check_distance_params(kind, weight, truncation, len(e), what)
        if not len(e):
            return
        e = np.sort(e, axis=1)  # symmetric tables: a swapped edge is the same factor
        self._pair.append((e, ("distance", kind, w, t)))
        self._dirty()

    def add_potts(self, edges, weight) -> None:
        """Potts factors ``weight * [x_i != x_j]`` on ``edges [E, 2]`` (batched).

        ``weight`` is one number or one per edge (finite, any sign). Stored as parameters,
        never as ``K x K`` tables (see :mod:`factors.tables`).
        """
        self._add_distance("potts", edges, weight, None, "add_potts")

    def add_truncated_linear(self, edges, weight, truncation=np.inf) -> None:
        """``weight * min(|x_i - x_j|, truncation)`` on ``edges [E, 2]`` (batched).

        ``weight >= 0`` and ``truncation > 0`` (``inf``: untruncated), scalars or per edge.
        """
        self._add_distance(
            "truncated_linear", edges, weight, truncation, "add_truncated_linear"
        )

    def add_truncated_quadratic(self, edges, weight, truncation=np.inf) -> None:
        """``weight * min((x_i - x_j)**2, truncation)`` on ``edges [E, 2]`` (batched)."""
        self._add_distance(
            "truncated_quadratic", edges, weight, truncation, "add_truncated_quadratic"
        )

    def add_sparse_pairwise(self, edges, default, states, values, factor=None) -> None:
        """Sparse pairwise tables: ``default`` except a few entries (batched).

        Parameters
        ----------
        edges : array_like of int, shape [E, 2]
        default : float or array_like [E]
            The energy of every joint state not listed.
        states : array_like of int, shape [m, 2]
            ``(s_i, s_j)`` of each listed entry, in the order of its edge as given.
        values : array_like, shape [m]
        factor : array_like of int, shape [m], optional
            Which edge each entry belongs to; omitted, every edge gets all ``m`` entries.
        """
        what = "add_sparse_pairwise"
        e = self._pair_edges(edges, what)
        E = len(e)
        d = per_factor(default, "default", E, what)
        bad = ~np.isfinite(d)
        if bad.any():
            k = int(np.argmax(bad))
            raise FactorError(f"{what}: default of factor {k} is {float(d[k])!r}; energies must be finite")
        st = (
            _int_array(states, "states").reshape(-1, 2)
            if np.size(states)
            else np.zeros((0, 2), np.int64)
        )
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if len(v) != len(st):
            raise FactorError(f"{what}: {len(st)} entry states but {len(v)} values")
        bad = ~np.isfinite(v)
        if bad.any():
            k = int(np.argmax(bad))
            raise FactorError(
                f"{what}: value of entry {k} is {float(v[k])!r}; energies must be finite "
                "(express impossible states with add_forbidden / hard constraints)"
            )
        if factor is None:
            fac = np.repeat(np.arange(E), len(st))
            st, v = np.tile(st, (E, 1)), np.tile(v, E)
        else:
            fac = _int_array(factor, "factor").reshape(-1)
            if len(fac) != len(st):
                raise FactorError(f"{what}: {len(st)} entry states but {len(fac)} factor indices")
            bad = (fac < 0) | (fac >= E)
            if bad.any():
                k = int(np.argmax(bad))
                raise FactorError(
                    f"{what}: entry {k} names factor {int(fac[k])}, out of range [0, {E})"
                )
        if not E:
            return
        ns = self.n_states
        lim = ns[e[fac]]
        bad = (st < 0) | (st >= lim)
        if bad.any():
            k, c = (int(i) for i in np.argwhere(bad)[0])
            raise FactorError(
                f"{what}: entry {k % max(len(states) if factor is None else len(st), 1)} of "
                f"factor {int(fac[k])}: state {int(st[k, c])} of variable {int(e[fac[k], c])} "
                f"out of range [0, {int(lim[k, c])})"
            )
        swap = e[:, 0] > e[:, 1]
        e = np.where(swap[:, None], e[:, ::-1], e)
        st = np.where(swap[fac][:, None], st[:, ::-1], st)
        K = int(ns.max())
        key = (fac * K + st[:, 0]) * K + st[:, 1]
        order = np.argsort(key, kind="stable")
        key, fac, st, v = key[order], fac[order], st[order], v[order]
        dup = key[1:] == key[:-1]
        if dup.any():
            k = int(np.argmax(dup)) + 1
            raise FactorError(
                f"{what}: factor {int(fac[k])} lists state ({int(st[k, 0])}, {int(st[k, 1])}) "
                "twice"
            )
        ptr = np.concatenate([[0], np.cumsum(np.bincount(fac, minlength=E))]).astype(np.int64)
        self._pair.append((e.copy(), ("sparse", d, ptr, st.copy(), v.copy())))
        self._dirty()

    def add_factor(self, scope: Sequence, table, name: str | None = None) -> None:
        """Add one table factor of any arity on ``scope`` (indices or names, any order)."""
        what = f"factor {name!r}" if name else f"factor on {list(scope)}"
        s = self._scope(scope, what)
        t = np.array(table, dtype=np.float64, copy=True)
        want = tuple(int(k) for k in self.n_states[s])
        if t.shape != want:
            raise FactorError(f"{what}: table shape {t.shape}, the scope's states are {want}")
        _check_finite(t, what)
        perm = np.argsort(s, kind="stable")
        s, t = s[perm], np.ascontiguousarray(t.transpose(perm))
        if len(s) == 1:
            self._unary.append((s, t[None]))
        elif len(s) == 2:
            self._pair.append((s[None], t[None]))
        elif len(s) == 0:
            self._constant += float(t)
        else:
            self._high.append((s[None], t[None]))
        self._dirty()

    def add_factors(self, scopes, tables) -> None:
        """Batched table factors of one arity: ``scopes [F, a]``, ``tables [F, K1, ..., Ka]``."""
        s = _int_array(scopes, "scopes")
        if s.ndim != 2:
            raise FactorError(f"add_factors: scopes must have shape [F, a], got {s.shape}")
        self._check_vars(s, "add_factors")
        t = np.asarray(tables, dtype=np.float64)
        a = s.shape[1]
        if a == 2:
            return self.add_pairwise(s, t)
        if t.ndim != a + 1 or t.shape[0] != len(s):
            raise FactorError(f"add_factors: tables must have shape [F, K1..K{a}], got {t.shape}")
        if a == 1:
            return self.add_unaries(s[:, 0], t)
        want = self.n_states[s]
        bad = np.any(want != np.array(t.shape[1:])[None], axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise FactorError(
                f"add_factors: factor {k} on {s[k].tolist()} has table shape {t.shape[1:]}, "
                f"the scope's states are {tuple(want[k].tolist())}"
            )
        srt = np.sort(s, axis=1)
        if np.any(srt[:, 1:] == srt[:, :-1]):
            k = int(np.argmax(np.any(srt[:, 1:] == srt[:, :-1], axis=1)))
            raise FactorError(f"add_factors: factor {k} scope {s[k].tolist()} repeats a variable")
        _check_finite(t, "add_factors: table")
        # canonicalise per distinct permutation (usually one)
        perms = np.argsort(s, axis=1, kind="stable")
        uperm, inv = np.unique(perms, axis=0, return_inverse=True)
        for u, p in enumerate(uperm):
            sel = np.flatnonzero(inv.reshape(-1) == u)
            tt = np.ascontiguousarray(t[sel].transpose((0,) + tuple(int(q) + 1 for q in p)))
            self._high.append((s[sel][:, p], tt))
        self._dirty()

    def add_factor_probabilities(self, scope: Sequence, probabilities, name=None) -> None:
        """Add a factor given as potentials ``f >= 0``: energy ``-ln f``, zeros forbidden."""
        what = f"factor {name!r}" if name else f"factor on {list(scope)}"
        e, zero = energies_from_probabilities(probabilities, name=what)
        self.add_factor(scope, e, name=name)
        if zero.any():
            self.add_forbidden(scope, np.argwhere(zero))

    def add_factor_log_potentials(self, scope: Sequence, log_potentials, name=None) -> None:
        """Add a factor given as log-potentials ``g``: energy ``-g``."""
        self.add_factor(scope, -np.asarray(log_potentials, dtype=np.float64), name=name)

    # ---- hard constraints ----------------------------------------------------------------
    def add_forbidden(self, scope: Sequence, assignments) -> None:
        """Forbid the joint states ``assignments [m, a]`` (rows ordered like ``scope``)."""
        what = f"forbidden assignments on {list(scope)}"
        s = self._scope(scope, what)
        a = _int_array(assignments, "assignments").reshape(-1, len(s))
        self._forbid_batch(np.broadcast_to(s, a.shape).copy(), a, what)

    def add_forbidden_batch(self, scopes, assignments) -> None:
        """Batched forbidden assignments: row ``f`` forbids ``x[scopes[f]] == assignments[f]``."""
        s = _int_array(scopes, "scopes")
        a = _int_array(assignments, "assignments")
        if s.ndim != 2 or a.shape != s.shape:
            raise FactorError(
                f"add_forbidden_batch: scopes and assignments must both be [F, a], got "
                f"{s.shape} and {a.shape}"
            )
        self._check_vars(s, "add_forbidden_batch")
        self._forbid_batch(s, a, "add_forbidden_batch")

    def _forbid_batch(self, s: np.ndarray, a: np.ndarray, what: str) -> None:
        if not s.size:
            return
        ns = self.n_states[s]
        bad = (a < 0) | (a >= ns)
        if bad.any():
            f, k = (int(i) for i in np.argwhere(bad)[0])
            raise FactorError(
                f"{what}: state {int(a[f, k])} of variable {int(s[f, k])} out of range "
                f"[0, {int(ns[f, k])})"
            )
        srt = np.sort(s, axis=1)
        if np.any(srt[:, 1:] == srt[:, :-1]):
            raise FactorError(f"{what}: a scope repeats a variable")
        p = np.argsort(s, axis=1, kind="stable")
        self._forbid.append(
            (np.take_along_axis(s, p, 1).copy(), np.take_along_axis(a, p, 1).copy())
        )
        self._dirty()

    def add_at_most_one(self, variables: Sequence, states=None) -> None:
        """At most one literal ``variables[k] == states[k]`` holds (states default to 1)."""
        what = f"at-most-one on {list(variables)}"
        v = self._scope(variables, what)
        st = np.ones(len(v), np.int64) if states is None else _int_array(states, "states")
        st = np.broadcast_to(st, v.shape).astype(np.int64)
        ns = self.n_states[v]
        bad = (st < 0) | (st >= ns)
        if bad.any():
            k = int(np.argmax(bad))
            raise FactorError(
                f"{what}: state {int(st[k])} of variable {int(v[k])} out of range [0, {int(ns[k])})"
            )
        if len(v) >= 2:
            self._amo.append((v, st.copy()))
            self._dirty()

    def add_exclusions(self, pairs, states=(1, 1)) -> None:
        """Mutual exclusions (batched): not both ``x[i] == s_i`` and ``x[j] == s_j``.

        Parameters
        ----------
        pairs : array_like of int, shape [M, 2]
        states : (s_i, s_j) or array_like [M, 2]
        """
        p = (
            _int_array(pairs, "pairs").reshape(-1, 2)
            if np.size(pairs)
            else np.zeros((0, 2), np.int64)
        )
        self._check_vars(p, "add_exclusions")
        st = np.broadcast_to(_int_array(states, "states"), p.shape).astype(np.int64)
        ns = self.n_states[p]
        bad = (st < 0) | (st >= ns)
        if bad.any():
            m, k = (int(i) for i in np.argwhere(bad)[0])
            raise FactorError(
                f"add_exclusions: exclusion {m}: state {int(st[m, k])} of variable "
                f"{int(p[m, k])} out of range [0, {int(ns[m, k])})"
            )
        if np.any(p[:, 0] == p[:, 1]):
            m = int(np.argmax(p[:, 0] == p[:, 1]))
            raise FactorError(
                f"add_exclusions: exclusion {m} joins variable {int(p[m, 0])} to itself"
            )
        if len(p):
            self._excl.append((p.copy(), st.copy()))
            self._dirty()

    # ---- objects -------------------------------------------------------------------------
    def add(self, factor: Factor) -> None:
        """Add a :mod:`factors.factor` object (table factor or hard constraint)."""
        if isinstance(factor, TableFactor):
            self.add_factor(factor.scope, factor.table, name=factor.name)
        elif isinstance(factor, ForbiddenAssignments):
            self.add_forbidden(factor.scope, factor.assignments)
        elif isinstance(factor, AtMostOne):
            self.add_at_most_one(factor.scope, factor.states)
        elif isinstance(factor, Potts):
            self.add_potts([self.index(list(factor.scope))], factor.weight)
        elif isinstance(factor, TruncatedLinear):
            self.add_truncated_linear(
                [self.index(list(factor.scope))], factor.weight, factor.truncation
            )
        elif isinstance(factor, TruncatedQuadratic):
            self.add_truncated_quadratic(
                [self.index(list(factor.scope))], factor.weight, factor.truncation
            )
        elif isinstance(factor, SparsePairwise):
            ent = dict(factor.entries)
            st = np.array(list(ent.keys()), dtype=np.int64).reshape(-1, 2)
            self.add_sparse_pairwise(
                [self.index(list(factor.scope))], factor.default, st,
                np.array(list(ent.values()), dtype=np.float64),
            )
        elif isinstance(factor, MutualExclusion):
            if len(factor.scope) != 2:
                raise FactorError(f"MutualExclusion needs 2 variables, got {factor.scope}")
            self.add_exclusions([self.index(list(factor.scope))], factor.states)
        else:
            raise FactorError(f"cannot add {type(factor).__name__}: not a known factor type")

    # ---- compile & evaluate --------------------------------------------------------------
    def compile(self) -> CompiledGraph:
        """Freeze the graph into read-only arrays (cached until the next addition)."""
        if self._compiled is not None:
            return self._compiled
        n = self._n
        ns = self.n_states
        K = int(ns.max()) if n else 1
        unary = np.zeros((n, K))
        for v, t in self._unary:
            np.add.at(unary, (v[:, None], np.arange(t.shape[1])[None, :]), t)
        edges = [e for e, _ in self._pair]
        tabs, dense_rows = [], []
        dist: dict[str, list] = {k: [] for k in DISTANCE_KINDS}
        sparse = []
        row = 0
        for e, t in self._pair:
            rows = np.arange(row, row + len(e))
            row += len(e)
            if isinstance(t, tuple) and t[0] == "distance":
                dist[t[1]].append((rows, t[2], t[3]))
            elif isinstance(t, tuple):
                sparse.append((rows,) + t[1:])
            else:
                pt = np.zeros((len(e), K, K))
                pt[:, : t.shape[-2], : t.shape[-1]] = t
                tabs.append(pt)
                dense_rows.append(rows)
        edges_a = np.concatenate(edges) if edges else np.zeros((0, 2), np.int64)
        pair_a = np.concatenate(tabs) if tabs else np.zeros((0, K, K))
        dense_idx = np.concatenate(dense_rows) if dense_rows else np.zeros(0, np.int64)
        compact = []
        for kind in DISTANCE_KINDS:
            if dist[kind]:
                compact.append(DistanceTables(
                    kind,
                    _ro(np.concatenate([r for r, _, _ in dist[kind]]).astype(np.int64)),
                    _ro(np.concatenate([w for _, w, _ in dist[kind]])),
                    _ro(np.concatenate([t for _, _, t in dist[kind]])),
                ))
        if sparse:
            ptrs, off = [np.zeros(1, np.int64)], 0
            for _, _, ptr, _, _ in sparse:
                ptrs.append(ptr[1:] + off)
                off += int(ptr[-1])
            compact.append(SparseTables(
                _ro(np.concatenate([r for r, *_ in sparse]).astype(np.int64)),
                _ro(np.concatenate([d for _, d, *_ in sparse])),
                _ro(np.concatenate(ptrs)),
                _ro(np.concatenate([s for *_, s, _ in sparse]).reshape(-1, 2).astype(np.int64)),
                _ro(np.concatenate([v for *_, v in sparse])),
            ))
        by_arity: dict[int, list] = {}
        for s, t in self._high:
            by_arity.setdefault(s.shape[1], []).append((s, t))
        higher = []
        for a in sorted(by_arity):
            ss, tt = [], []
            for s, t in by_arity[a]:
                pt = np.zeros((len(s),) + (K,) * a)
                pt[(slice(None),) + tuple(slice(0, d) for d in t.shape[1:])] = t
                ss.append(s)
                tt.append(pt)
            higher.append(TableGroup(_ro(np.concatenate(ss)), _ro(np.concatenate(tt))))
        fb: dict[int, list] = {}
        for s, a in self._forbid:
            fb.setdefault(s.shape[1], []).append((s, a))
        forbidden = tuple(
            (_ro(np.concatenate([s for s, _ in fb[a]])), _ro(np.concatenate([x for _, x in fb[a]])))
            for a in sorted(fb)
        )
        lens = [len(v) for v, _ in self._amo]
        amo_ptr = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
        amo_vars = np.concatenate([v for v, _ in self._amo]) if self._amo else np.zeros(0, np.int64)
        amo_states = (
            np.concatenate([s for _, s in self._amo]) if self._amo else np.zeros(0, np.int64)
        )
        excl_v = (
            np.concatenate([p for p, _ in self._excl]) if self._excl else np.zeros((0, 2), np.int64)
        )
        excl_s = (
            np.concatenate([s for _, s in self._excl]) if self._excl else np.zeros((0, 2), np.int64)
        )
        self._compiled = CompiledGraph(
            n_states=_ro(ns.copy()),
            unary=_ro(unary),
            edges=_ro(edges_a.astype(np.int64)),
            dense_index=_ro(dense_idx.astype(np.int64)),
            dense_tables=_ro(pair_a),
            compact=tuple(compact),
            higher=tuple(higher),
            forbidden=forbidden,
            amo_ptr=_ro(amo_ptr),
            amo_vars=_ro(amo_vars.astype(np.int64)),
            amo_states=_ro(amo_states.astype(np.int64)),
            excl_vars=_ro(excl_v.astype(np.int64)),
            excl_states=_ro(excl_s.astype(np.int64)),
            constant=float(self._constant),
            names=self.names,
        )
        return self._compiled

    def energy(self, labels):
        """Energy of a labeling ``[n]`` or a batch ``[B, n]``; ``inf`` where a hard constraint
        is broken. See :meth:`CompiledGraph.energy`."""
        return self.compile().energy(labels)

    def __repr__(self) -> str:
        c = self.compile()
        return (
            f"FactorGraph(n_variables={c.n_variables}, max_states={c.max_states}, "
            f"pairwise={len(c.edges)}, higher={sum(len(g) for g in c.higher)}, "
            f"hard={'yes' if c.has_hard else 'no'})"
        )
