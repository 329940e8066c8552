"""Batched torch pair fitting vs a scipy.optimize.least_squares loop on the same problems.

Each problem is one (pair of detected keypoints, azimuth start) of stage 1 (``L_init``),
taken from random synthetic scenes of chairs. Both solvers get identical inputs; the script
reports wall times, the speed ratio and how often both reach the same minimum.

    python benchmarks/candidates_speed.py            # 10,000 problems
    python benchmarks/candidates_speed.py --n 1000   # quicker
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def problems(n: int, seed: int = 0):
    from seethrough_pgm.camera import Camera
    from seethrough_pgm.candidates import CandidateConfig, pair_problems
    from seethrough_pgm.geometry import object_to_world
    from seethrough_pgm.objects import chair_class

    obj = chair_class(priors=False)
    cam = Camera.look(pitch_deg=20)
    rng = np.random.default_rng(seed)
    qs, kps, starts = [], [], []
    total = 0
    while total < n:
        pts = [[] for _ in range(obj.n_keypoints)]
        for _ in range(5):
            m = obj.models[rng.integers(len(obj.models))]
            uv = cam.project(object_to_world(m, rng.uniform(-1.2, 1.2), rng.uniform(2.5, 5), rng.uniform(-np.pi, np.pi)))
            for k in np.flatnonzero(cam.in_image(uv)):
                pts[k].append(uv[k])
        pr = pair_problems(obj, cam, [np.asarray(p).reshape(-1, 2) for p in pts], CandidateConfig())
        if pr is None:
            continue
        # only the starts the pipeline solves (vertical pairs get more azimuths than others)
        S = pr["starts"].shape[1]
        act = np.asarray(pr["active"]).reshape(-1)
        qs.append(np.repeat(pr["q"], S, 0)[act])
        kps.append(np.repeat(pr["kp"], S, 0)[act])
        starts.append(pr["starts"].reshape(-1, pr["starts"].shape[-1])[act])
        total += len(qs[-1])
    return obj, cam, np.concatenate(qs)[:n], np.concatenate(kps)[:n], np.concatenate(starts)[:n]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10000, help="number of pair problems")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="write the figures as JSON")
    args = ap.parse_args(argv)

    from tqdm import tqdm

    from seethrough_pgm.candidates import CandidateConfig, reference_pair_fit, solve_pairs

    obj, cam, q, kp, starts = problems(args.n, args.seed)
    cfg = CandidateConfig(init_iters=30)
    solve_pairs(obj, cam, q[:64], kp[:64], starts[:64], cfg)  # warm-up
    t0 = time.perf_counter()
    P, cost = solve_pairs(obj, cam, q, kp, starts, cfg)
    t_torch = time.perf_counter() - t0

    Pr = np.zeros_like(P)
    cr = np.zeros(len(P))
    t0 = time.perf_counter()
    for i in tqdm(range(len(P)), desc="scipy least_squares", unit="pair", mininterval=2.0):
        Pr[i], cr[i] = reference_pair_fit(obj, cam, q[i], kp[i], starts[i], cfg)
    t_scipy = time.perf_counter() - t0

    fin = np.isfinite(cost) & np.isfinite(cr)
    rel = np.abs(cost - cr) / np.maximum(cr, 1e-12)
    same_cost = fin & ((rel < 1e-3) | (np.abs(cost - cr) < 1e-8))
    dpos = np.hypot(*(P[:, :2] - Pr[:, :2]).T)
    dth = np.abs((P[:, 2] - Pr[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    same_pose = fin & (dpos < 0.01) & (dth < np.radians(0.5))
    res = {
        "problems": int(len(P)),
        "torch_batched_s": round(t_torch, 3),
        "scipy_loop_s": round(t_scipy, 3),
        "speedup": round(t_scipy / t_torch, 1),
        "both_valid_fraction": round(float(fin.mean()), 4),
        "torch_only_invalid": int(np.sum(~np.isfinite(cost) & np.isfinite(cr))),
        "same_minimum_cost_fraction_of_valid": round(float(same_cost[fin].mean()), 4),
        "same_minimum_pose_fraction_of_valid_1cm_0.5deg": round(float(same_pose[fin].mean()), 4),
        "torch_lower_or_equal_cost_fraction_of_valid": round(float(np.mean((cost <= cr * (1 + 1e-3) + 1e-8)[fin])), 4),
        "median_cost_torch": float(np.median(cost[fin])),
        "median_cost_scipy": float(np.median(cr[fin])),
    }
    print(json.dumps(res, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
