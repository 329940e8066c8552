"""Compact pairwise table types: Potts, truncated linear / quadratic, and sparse tables.

A compact pairwise factor on ``(i, j)`` is stored by its parameters, never as a ``K x K``
table:

=========================  ==========================================================
``potts``                  ``w * [x_i != x_j]``  (any finite ``w``)
``truncated_linear``       ``w * min(|x_i - x_j|, T)``  (``w >= 0``, ``T > 0``, ``inf`` allowed)
``truncated_quadratic``    ``w * min((x_i - x_j)**2, T)``  (``w >= 0``, ``T > 0``, ``inf`` allowed)
``sparse``                 ``default`` everywhere except a few listed ``(s_i, s_j) -> value``
=========================  ==========================================================

:class:`DistanceTables` and :class:`SparseTables` are the compiled groups a
:class:`factors.CompiledGraph` holds (``compact``); both evaluate energies for batches of
labelings, materialise their dense equivalent on request, and compute min-sum messages
``m[t] = min_s pre[s] + f(s, t)`` without the dense table: :func:`distance_messages` uses the
Felzenszwalb-Huttenlocher distance transforms (O(K) per message: two running minima for the
linear case, the lower envelope of parabolas for the quadratic one), :meth:`SparseTables.messages`
costs O(K + entries).

Examples
--------
>>> import numpy as np
>>> from factors import FactorGraph
>>> g = FactorGraph()
>>> v = g.add_variables(3, n_states=4)
>>> g.add_potts([[0, 1], [1, 2]], 2.0)
>>> g.add_truncated_linear([[0, 2]], 1.0, truncation=2)
>>> float(g.energy([0, 3, 3]))
4.0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import FactorError

__all__ = [
    "DISTANCE_KINDS",
    "DistanceTables",
    "Potts",
    "SparsePairwise",
    "SparseTables",
    "TruncatedLinear",
    "TruncatedQuadratic",
    "distance_messages",
    "distance_values",
]

POTTS = "potts"
TRUNCATED_LINEAR = "truncated_linear"
TRUNCATED_QUADRATIC = "truncated_quadratic"
DISTANCE_KINDS = (POTTS, TRUNCATED_LINEAR, TRUNCATED_QUADRATIC)


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


# ---- validation -------------------------------------------------------------------------
def per_factor(value, name: str, count: int, what: str) -> np.ndarray:
    """``value`` (a number or an array of ``count``) as float64 [count], or
    :class:`FactorError` naming ``name`` and the shape given."""
    try:
        return np.broadcast_to(np.asarray(value, dtype=np.float64), (count,)).copy()
    except (ValueError, TypeError):
        raise FactorError(
            f"{what}: {name} must be a number or an array of {count}, got shape {np.shape(value)}"
        ) from None


def check_distance_params(kind: str, weight, truncation, count: int, what: str):
    """``(weight [count], truncation [count])`` as float64, or :class:`FactorError` naming the
    first bad value."""
    if kind not in DISTANCE_KINDS:
        raise FactorError(f"{what}: unknown table kind {kind!r}; expected one of {DISTANCE_KINDS}")
    w = per_factor(weight, "weight", count, what)
    bad = ~np.isfinite(w)
    if bad.any():
        k = int(np.argmax(bad))
        raise FactorError(f"{what}: weight of factor {k} is {float(w[k])!r}; weights must be finite")
    if kind == POTTS:
        return w, np.ones(count)
    neg = w < 0
    if neg.any():
        k = int(np.argmax(neg))
        raise FactorError(
            f"{what}: weight of factor {k} is {float(w[k])!r}; a truncated distance needs weight >= 0"
        )
    if truncation is None:
        raise FactorError(f"{what}: truncation is required (a number > 0, or inf for none)")
    t = per_factor(truncation, "truncation", count, what)
    bad = np.isnan(t) | ~(t > 0)
    if bad.any():
        k = int(np.argmax(bad))
        raise FactorError(
            f"{what}: truncation of factor {k} is {float(t[k])!r}; it must be > 0 (inf: no truncation)"
        )
    return w, t


# ---- values -----------------------------------------------------------------------------
def distance_values(kind: str, weight, truncation, d) -> np.ndarray:
    """``f(d)`` for label differences ``d`` (broadcast against ``weight`` / ``truncation``)."""
    d = np.asarray(d, dtype=np.float64)
    if kind == POTTS:
        return np.where(d != 0, weight, 0.0) * np.ones_like(d)
    if kind == TRUNCATED_LINEAR:
        return weight * np.minimum(np.abs(d), truncation)
    if kind == TRUNCATED_QUADRATIC:
        return weight * np.minimum(d * d, truncation)
    raise FactorError(f"unknown table kind {kind!r}")


def distance_messages(kind: str, pre: np.ndarray, weight, truncation) -> np.ndarray:
    """Min-convolutions ``m[h, t] = min_s pre[h, s] + f_h(s - t)`` in O(K) per row.

    ``pre [H, K]``, ``weight [H]``, ``truncation [H]``. Potts: ``min(pre[t], w + min_{s != t}
    pre[s])`` (any sign of ``w``). Truncated linear: the two-pass distance transform as running
    minima, ``w t + cummin(pre - w s)`` and its mirror, then ``min(., min pre + w T)``.
    Truncated quadratic: the lower envelope of parabolas (Felzenszwalb & Huttenlocher 2012),
    vectorised over rows, then the same truncation.
    """
    pre = np.asarray(pre, dtype=np.float64)
    H, K = pre.shape
    w = np.asarray(weight, dtype=np.float64).reshape(H, 1)
    if H == 0 or K == 0:
        return pre.copy()
    if kind == POTTS:
        if K == 1:
            return pre.copy()
        part = np.partition(pre, 1, axis=1)
        m1, m2 = part[:, :1], part[:, 1:2]
        am = np.argmin(pre, axis=1)[:, None]
        other = np.where(np.arange(K)[None, :] == am, m2, m1)
        return np.minimum(pre, other + w)
    T = np.asarray(truncation, dtype=np.float64).reshape(H, 1)
    lo = pre.min(axis=1, keepdims=True)
    s = np.arange(K, dtype=np.float64)[None, :]
    if kind == TRUNCATED_LINEAR:
        fwd = w * s + np.minimum.accumulate(pre - w * s, axis=1)
        bwd = -w * s + np.minimum.accumulate((pre + w * s)[:, ::-1], axis=1)[:, ::-1]
        dt = np.minimum(fwd, bwd)
    elif kind == TRUNCATED_QUADRATIC:
        R = _band_radius(T, K)
        if R is not None:  # only |s - t| < sqrt(T) can beat the truncation: 2R + 1 shifts
            return _quadratic_band(pre, w, T, lo, R)
        dt = _parabola_envelope(pre, w[:, 0])
    else:
        raise FactorError(f"unknown table kind {kind!r}")
    return np.minimum(dt, lo + w * T)


BAND_MAX_RADIUS = 3  # truncated quadratic: shifts instead of the envelope up to this radius


def _band_radius(T: np.ndarray, K: int) -> int | None:
    """Largest ``|d|`` with ``d**2 < T`` over the rows, when small enough for the band form."""
    tmax = float(T.max())
    if not np.isfinite(tmax):
        return None
    R = min(int(np.ceil(np.sqrt(tmax))) - 1, K - 1)
    return R if R <= BAND_MAX_RADIUS else None


def _quadratic_band(pre, w, T, lo, R: int) -> np.ndarray:
    """``min(min pre + w T, min_{|d| <= R} pre[t + d] + w min(d^2, T))``: exact when every
    ``d`` with ``d**2 < T`` has ``|d| <= R`` (beyond it the term is ``>= min pre + w T``)."""
    out = np.minimum(pre, lo + w * T)
    for d in range(1, R + 1):
        c = w * np.minimum(float(d * d), T)
        np.minimum(out[:, d:], pre[:, :-d] + c, out=out[:, d:])
        np.minimum(out[:, :-d], pre[:, d:] + c, out=out[:, :-d])
    return out


def _parabola_envelope(pre: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``min_s pre[h, s] + w[h] (t - s)**2`` for every row: the lower envelope of the parabolas
    ``(t - s)**2 + pre[h, s] / w[h]`` (Felzenszwalb & Huttenlocher), one pass over ``q`` for all
    rows at once (flat indices; the pops of each step only touch the rows that pop)."""
    H, K = pre.shape
    out = np.empty_like(pre)
    flat = w <= 0
    if flat.any():
        out[flat] = pre[flat].min(axis=1, keepdims=True)
    rows = np.flatnonzero(~flat)
    if not len(rows):
        return out
    f = pre[rows] / w[rows, None]
    R = len(rows)
    apex = (f + np.arange(K, dtype=float)[None, :] ** 2).ravel()  # f[s] + s^2
    base = np.arange(R) * K
    zb = np.arange(R) * (K + 1)
    v = np.zeros(R * K, np.int64)
    z = np.empty(R * (K + 1))
    z[zb], z[zb + 1] = -np.inf, np.inf
    k = np.zeros(R, np.int64)
    for q in range(1, K):
        fq = apex[base + q]
        vk = v[base + k]
        s = (fq - apex[base + vk]) / (2.0 * (q - vk))
        pop = s <= z[zb + k]
        while pop.any():
            idx = np.flatnonzero(pop)
            k[idx] -= 1
            vk = v[base[idx] + k[idx]]
            s_i = (fq[idx] - apex[base[idx] + vk]) / (2.0 * (q - vk))
            s[idx] = s_i
            pop = np.zeros(R, bool)
            pop[idx] = s_i <= z[zb[idx] + k[idx]]
        k += 1
        v[base + k] = q
        z[zb + k] = s
        z[zb + k + 1] = np.inf
    k = np.zeros(R, np.int64)
    res = np.empty((R, K))
    fl = f.ravel()
    for p in range(K):
        adv = z[zb + k + 1] < p
        while adv.any():
            k += adv
            adv = z[zb + k + 1] < p
        vk = v[base + k]
        res[:, p] = (p - vk) ** 2 + fl[base + vk]
    out[rows] = res * w[rows, None]
    return out


# ---- compiled groups --------------------------------------------------------------------
@dataclass(frozen=True)
class DistanceTables:
    """Compiled distance-based pairwise factors of one kind.

    Attributes
    ----------
    kind : str
        ``"potts"``, ``"truncated_linear"`` or ``"truncated_quadratic"``.
    index : int64 [F]
        Rows of :attr:`factors.CompiledGraph.edges` these factors sit on.
    weight, truncation : float64 [F]
        ``truncation`` is 1 for Potts (unused) and may be ``inf`` (no truncation).
    """

    kind: str
    index: np.ndarray
    weight: np.ndarray
    truncation: np.ndarray

    def __len__(self) -> int:
        return int(len(self.index))

    @property
    def nbytes(self) -> int:
        return int(self.index.nbytes + self.weight.nbytes + self.truncation.nbytes)

    def energies(self, a: np.ndarray, b: np.ndarray, rows=None) -> np.ndarray:
        """Energies for states ``a``, ``b`` (``[B, F]`` or ``[F]``; ``rows`` selects factors)."""
        w = self.weight if rows is None else self.weight[rows]
        t = self.truncation if rows is None else self.truncation[rows]
        return distance_values(self.kind, w, t, np.asarray(a) - np.asarray(b))

    def dense(self, K: int, rows=None) -> np.ndarray:
        """The dense tables ``[F, K, K]`` (every entry by the formula)."""
        w = self.weight if rows is None else self.weight[rows]
        t = self.truncation if rows is None else self.truncation[rows]
        d = np.arange(K)[:, None] - np.arange(K)[None, :]
        return distance_values(self.kind, w[:, None, None], t[:, None, None], d[None])

    def rows(self, K: int, rows, other_states: np.ndarray) -> np.ndarray:
        """``f(s, x_other)`` for every ``s < K``: ``[len(rows), K]`` (symmetric in the pair)."""
        d = np.arange(K)[None, :] - np.asarray(other_states)[:, None]
        return distance_values(
            self.kind, self.weight[rows, None], self.truncation[rows, None], d
        )

    def messages(self, pre: np.ndarray, rows, transpose: bool = False) -> np.ndarray:
        """``m[h, t] = min_s pre[h, s] + f_rows[h](s, t)`` (the tables are symmetric)."""
        return distance_messages(self.kind, pre, self.weight[rows], self.truncation[rows])

    def value_range(self, K: np.ndarray, rows=None) -> np.ndarray:
        """An upper bound of ``max - min`` of each factor over states ``< K`` (``K [F]``)."""
        w = self.weight if rows is None else self.weight[rows]
        t = self.truncation if rows is None else self.truncation[rows]
        dmax = np.maximum(np.asarray(K, dtype=np.float64) - 1.0, 0.0)
        if self.kind == POTTS:
            return np.where(dmax > 0, np.abs(w), 0.0)
        if self.kind == TRUNCATED_LINEAR:
            return w * np.minimum(dmax, t)
        return w * np.minimum(dmax * dmax, t)


@dataclass(frozen=True)
class SparseTables:
    """Compiled sparse pairwise tables: ``default[f]`` except the listed entries.

    Attributes
    ----------
    index : int64 [F]
        Rows of :attr:`factors.CompiledGraph.edges`.
    default : float64 [F]
    ptr : int64 [F + 1]
        Entries of factor ``f`` are ``ptr[f]:ptr[f + 1]``, sorted by ``(s_i, s_j)``, unique.
    states : int64 [nnz, 2]
        ``(s_i, s_j)`` in the edge's (ascending) variable order.
    values : float64 [nnz]
    """

    index: np.ndarray
    default: np.ndarray
    ptr: np.ndarray
    states: np.ndarray
    values: np.ndarray
    kind: str = "sparse"

    def __len__(self) -> int:
        return int(len(self.index))

    @property
    def nbytes(self) -> int:
        return int(
            self.index.nbytes + self.default.nbytes + self.ptr.nbytes + self.states.nbytes
            + self.values.nbytes
        )

    @property
    def factor_of_entry(self) -> np.ndarray:
        return np.repeat(np.arange(len(self.index)), np.diff(self.ptr))

    def _keys(self, K: int) -> np.ndarray:
        f = self.factor_of_entry
        return (f * K + self.states[:, 0]) * K + self.states[:, 1]

    def energies(self, a: np.ndarray, b: np.ndarray, rows=None) -> np.ndarray:
        a, b = np.asarray(a, np.int64), np.asarray(b, np.int64)
        F = len(self.index)
        f = np.arange(F) if rows is None else np.asarray(rows)
        out = np.broadcast_to(self.default[f], np.broadcast_shapes(a.shape, b.shape)).copy()
        if not len(self.values):
            return out
        K = int(max(a.max(initial=0), b.max(initial=0), self.states.max(initial=0))) + 1
        keys = self._keys(K)
        q = (f * K + a) * K + b
        pos = np.minimum(np.searchsorted(keys, q), len(keys) - 1)
        hit = keys[pos] == q
        out[hit] = self.values[pos[hit]]
        return out

    def dense(self, K: int, rows=None) -> np.ndarray:
        f = np.arange(len(self.index)) if rows is None else np.asarray(rows)
        out = np.broadcast_to(self.default[f, None, None], (len(f), K, K)).copy()
        fe = self.factor_of_entry
        pos = np.full(len(self.index), -1, np.int64)
        pos[f] = np.arange(len(f))
        sel = pos[fe] >= 0
        out[pos[fe[sel]], self.states[sel, 0], self.states[sel, 1]] = self.values[sel]
        return out

    def rows(self, K: int, rows, other_states: np.ndarray, side: int) -> np.ndarray:
        """``table(s, x_other)`` over ``s < K`` where the row's variable is at ``side`` (0:
        first, 1: second of the edge): ``[len(rows), K]`` in O(K + entries)."""
        rows = np.asarray(rows)
        out = np.broadcast_to(self.default[rows, None], (len(rows), K)).copy()
        if not len(self.values) or not len(rows):
            return out
        h, e = self._entries_of(rows)
        st = self.states[e]
        match = st[:, 1 - side] == np.asarray(other_states)[h]
        out[h[match], st[match, side]] = self.values[e[match]]
        return out

    def _entries_of(self, rows: np.ndarray):
        """``(h, e)``: entry ``e`` belongs to ``rows[h]``."""
        cnt = self.ptr[rows + 1] - self.ptr[rows]
        h = np.repeat(np.arange(len(rows)), cnt)
        start = np.repeat(self.ptr[rows] - np.cumsum(cnt) + cnt, cnt)
        e = start + np.arange(int(cnt.sum()))
        return h, e

    def messages(self, pre: np.ndarray, rows, transpose: bool = False) -> np.ndarray:
        """``m[h, t] = min_s pre[h, s] + table(s, t)`` (``transpose``: ``table(t, s)``), in
        O(K + entries) per row: ``min(min pre + default, entries landing on t)``."""
        rows = np.asarray(rows)
        m = pre.min(axis=1, keepdims=True) + self.default[rows, None]
        m = np.broadcast_to(m, pre.shape).copy()
        if not len(self.values) or not len(rows):
            return m
        h, e = self._entries_of(rows)
        if not len(e):
            return m
        src = self.states[e, 1 if transpose else 0]
        dst = self.states[e, 0 if transpose else 1]
        # a column t holding entries: rebuild table(., t) (default + its entries) and take the
        # full minimum there; O(K) per such column, so O(K + entries) per row overall
        K = pre.shape[1]
        key = np.unique(h * K + dst)  # sorted (h, t) columns with entries
        hh, tt = key // K, key % K
        col = np.broadcast_to(self.default[rows[hh], None], (len(hh), K)).copy()
        col[np.searchsorted(key, h * K + dst), src] = self.values[e]
        m[hh, tt] = (pre[hh] + col).min(axis=1)
        return m

    def value_range(self, K: np.ndarray, rows=None) -> np.ndarray:
        f = np.arange(len(self.index)) if rows is None else np.asarray(rows)
        hi = self.default[f].copy()
        lo = self.default[f].copy()
        fe = self.factor_of_entry
        pos = np.full(len(self.index), -1, np.int64)
        pos[f] = np.arange(len(f))
        sel = pos[fe] >= 0
        np.maximum.at(hi, pos[fe[sel]], self.values[sel])
        np.minimum.at(lo, pos[fe[sel]], self.values[sel])
        return hi - lo


# ---- factor objects (for FactorGraph.add) -----------------------------------------------
@dataclass(frozen=True)
class _Pair:
    """A pairwise table type on the pair ``(a, b)``."""

    a: object
    b: object

    @property
    def scope(self) -> tuple:
        return (self.a, self.b)


@dataclass(frozen=True)
class Potts(_Pair):
    """``weight * [x_a != x_b]`` on the pair ``(a, b)``."""

    weight: float


@dataclass(frozen=True)
class _Truncated(_Pair):
    weight: float
    truncation: float = np.inf


@dataclass(frozen=True)
class TruncatedLinear(_Truncated):
    """``weight * min(|x_a - x_b|, truncation)`` (``weight >= 0``, ``truncation > 0``)."""


@dataclass(frozen=True)
class TruncatedQuadratic(_Truncated):
    """``weight * min((x_a - x_b)**2, truncation)`` (``weight >= 0``, ``truncation > 0``)."""


@dataclass(frozen=True)
class SparsePairwise(_Pair):
    """``default`` on every joint state of ``(a, b)`` except ``entries {(s_a, s_b): value}``."""

    default: float
    entries: dict
