"""Compact pairwise tables against their dense equivalent, in one process.

Three models: a Potts grid (random unaries), a stereo-like grid (truncated linear pairwise
terms, unaries from a synthetic rectified image pair with a piecewise-constant disparity
map) and a denoising-like grid (truncated quadratic, T = 25: the parabola-envelope path). Each is built twice: with the compact factor types (``add_potts`` /
``add_truncated_linear``) and with the same energies as dense ``[K, K]`` tables. Printed and
written: bytes of the compiled graph, peak Python-traced memory of a TRW-S run, TRW-S and
ICM seconds per sweep (median of ``--repeats``), and compact/dense ratios; plus a check that
both give the same energy and bound.

    python benchmarks/table_types.py --size 100 --labels 16 \\
        --out benchmarks/results/table_types.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import tracemalloc

import numpy as np

import solvers
from factors import FactorGraph


def grid_edges(h: int, w: int) -> np.ndarray:
    idx = np.arange(h * w).reshape(h, w)
    return np.concatenate([
        np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
        np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1),
    ])


def potts_model(size: int, K: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    U = rng.normal(0.0, 1.0, size=(size * size, K))
    return U, grid_edges(size, size), "potts", 1.0, None


def stereo_model(size: int, K: int, seed: int = 0):
    """Unaries ``min(|I_L(x) - I_R(x - d)|, 0.5)`` on a synthetic pair with blocky disparity."""
    rng = np.random.default_rng(seed)
    h = w = size
    block = max(size // 8, 1)
    disp = rng.integers(0, K, size=(h // block + 1, w // block + 1))
    disp = np.kron(disp, np.ones((block, block), int))[:h, :w]
    right = rng.random((h, w + K))
    cols = np.arange(w)[None, :] + K - disp
    left = right[np.arange(h)[:, None], cols] + rng.normal(0, 0.05, size=(h, w))
    d = np.arange(K)
    cand = right[np.arange(h)[:, None, None], np.arange(w)[None, :, None] + K - d[None, None, :]]
    U = np.minimum(np.abs(left[:, :, None] - cand), 0.5).reshape(h * w, K) * 10.0
    return U, grid_edges(h, w), "truncated_linear", 1.0, 2.0


def quadratic_model(size: int, K: int, seed: int = 0):
    """Denoising-like: noisy observations of a smooth ramp, truncated quadratic smoothness with
    ``T = 25`` (radius 4: the parabola-envelope path, not the banded one)."""
    rng = np.random.default_rng(seed)
    truth = (np.add.outer(np.arange(size), np.arange(size)) * (K - 1) / (2 * size - 2))
    obs = truth.ravel() + rng.normal(0, 2.0, size=size * size)
    U = 0.5 * np.minimum((obs[:, None] - np.arange(K)[None, :]) ** 2, 16.0)
    return U, grid_edges(size, size), "truncated_quadratic", 0.3, 25.0


def build(U, E, kind, weight, trunc, compact: bool) -> FactorGraph:
    n, K = U.shape
    g = FactorGraph()
    g.add_variables(n, K)
    g.add_unaries(np.arange(n), U)
    if compact:
        if kind == "potts":
            g.add_potts(E, weight)
        elif kind == "truncated_linear":
            g.add_truncated_linear(E, weight, trunc)
        else:
            g.add_truncated_quadratic(E, weight, trunc)
    else:
        dd = np.arange(K)[:, None] - np.arange(K)[None, :]
        if kind == "potts":
            t = weight * (dd != 0)
        elif kind == "truncated_linear":
            t = weight * np.minimum(np.abs(dd), trunc)
        else:
            t = weight * np.minimum(dd * dd, trunc)
        g.add_pairwise(E, t.astype(float))
    return g


def measure(g: FactorGraph, iters: int, repeats: int) -> dict:
    c = g.compile()
    out = {"compiled_bytes": c.nbytes,
           "pairwise_bytes": int(c.dense_tables.nbytes + c.edges.nbytes + c.dense_index.nbytes
                                 + sum(grp.nbytes for grp in c.compact))}
    tracemalloc.start()
    r = solvers.solve(c, "trws", max_iter=iters, tol=0.0)
    out["trws_peak_traced_bytes"] = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        r = solvers.solve(c, "trws", max_iter=iters, tol=0.0)
        times.append((time.perf_counter() - t) / max(r.info["iterations"], 1))
    out["trws_s_per_sweep"] = float(np.median(times))
    out["trws_energy"], out["trws_bound"] = float(r.energy), float(r.bound)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        ri = solvers.solve(c, "icm", start="unary", max_iter=iters)
        times.append((time.perf_counter() - t) / max(ri.info["sweeps"], 1))
    out["icm_s_per_sweep"] = float(np.median(times))
    out["icm_energy"], out["icm_sweeps"] = float(ri.energy), int(ri.info["sweeps"])
    out["dense_view_built"] = "pairwise" in c.__dict__
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=100)
    ap.add_argument("--labels", type=int, default=16)
    ap.add_argument("--iters", type=int, default=10, help="TRW-S sweeps (and ICM's cap)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    res = {"command": "python benchmarks/table_types.py " + " ".join(argv or __import__("sys").argv[1:]),
           "size": a.size, "labels": a.labels, "iters": a.iters, "repeats": a.repeats,
           "python": platform.python_version(), "numpy": np.__version__, "models": {}}
    models = (("potts_grid", potts_model), ("stereo_truncated_linear", stereo_model),
              ("denoise_truncated_quadratic", quadratic_model))
    for name, maker in models:
        U, E, kind, w, T = maker(a.size, a.labels)
        rec = {"variables": len(U), "edges": len(E), "kind": kind, "weight": w, "truncation": T}
        for tag in ("compact", "dense"):
            rec[tag] = measure(build(U, E, kind, w, T, tag == "compact"), a.iters, a.repeats)
        cpt, den = rec["compact"], rec["dense"]
        rec["ratios_compact_over_dense"] = {
            k: cpt[k] / den[k] for k in ("compiled_bytes", "pairwise_bytes", "trws_peak_traced_bytes",
                                         "trws_s_per_sweep", "icm_s_per_sweep")
        }
        # TRW-S: same energy and bound; ICM: local energies summed in another order
        # (bincount vs add.at) can break exact ties the other way, so its energy is reported
        # as a relative difference
        rec["same_results"] = bool(
            np.isclose(cpt["trws_energy"], den["trws_energy"], rtol=1e-9)
            and np.isclose(cpt["trws_bound"], den["trws_bound"], rtol=1e-9)
        )
        rec["icm_energy_rel_diff"] = abs(cpt["icm_energy"] - den["icm_energy"]) / max(
            abs(den["icm_energy"]), 1e-300)
        res["models"][name] = rec
        r = rec["ratios_compact_over_dense"]
        print(f"{name}: {len(U)} vars, {len(E)} edges, {a.labels} labels | compact/dense: "
              f"compiled bytes {r['compiled_bytes']:.4f} (pairwise part {r['pairwise_bytes']:.4f}), TRW-S peak mem "
              f"{r['trws_peak_traced_bytes']:.3f}, TRW-S s/sweep {r['trws_s_per_sweep']:.3f} "
              f"({cpt['trws_s_per_sweep']:.3f} vs {den['trws_s_per_sweep']:.3f}), ICM s/sweep "
              f"{r['icm_s_per_sweep']:.3f} ({cpt['icm_s_per_sweep']:.4f} vs "
              f"{den['icm_s_per_sweep']:.4f}); TRW-S same energy and bound: {rec['same_results']}, ICM "
              f"energy rel. diff {rec['icm_energy_rel_diff']:.1e}", flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(res, f, indent=1)
            f.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
