"""Define a new object class from scratch and find it in an image, down to its mockup.

A "bench" (4 leg bottoms, 4 seat corners) is data: its keypoint names, a few models, a pair
prior fitted from layouts. The pipeline then runs on it through the same code as chairs:
peaks -> candidates -> each round's factor graph -> MAP selection (and refits) -> mockup.
The image is rendered as keypoint maps of two benches (a stand-in for a detector's output,
with noise); the figure shows the maps with the candidates' and the mockup's keypoints.

    python examples/new_object_class.py [--quick] [--out bench.png]
"""

from __future__ import annotations

import argparse

import numpy as np

from seethrough_pgm.candidates import heatmaps_from_peaks
from seethrough_pgm.inference import InferenceConfig
from seethrough_pgm.objects import ObjectClass
from seethrough_pgm.objects.prior import PairPrior
from seethrough_pgm.pipeline import SeeThrough
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.geometry import object_to_world

NAMES = ["seat_front_left", "seat_front_right", "seat_rear_left", "seat_rear_right",
         "leg_front_left", "leg_front_right", "leg_rear_left", "leg_rear_right"]


def bench_models(n: int, rng: np.random.Generator) -> np.ndarray:
    """Keypoints [n, 8, 3]: length 1-1.8 m, depth 0.35-0.5 m, seat height 0.4-0.5 m."""
    L, D, H = rng.uniform(1.0, 1.8, n), rng.uniform(0.35, 0.5, n), rng.uniform(0.4, 0.5, n)
    sx = np.array([-1, 1, -1, 1, -1, 1, -1, 1]) * 0.5  # left is -x, front is -z
    sz = np.array([-1, -1, 1, 1, -1, -1, 1, 1]) * 0.5
    up = np.array([1, 1, 1, 1, 0, 0, 0, 0])
    inset = np.array([0, 0, 0, 0, 1, 1, 1, 1]) * 0.05  # legs a little inside the seat
    x = sx * (L[:, None] - 2 * inset)
    z = sz * (D[:, None] - 2 * inset)
    return np.stack([x, up * H[:, None], z], -1)


def bench_layouts(n: int, rng: np.random.Generator) -> list[dict]:
    """Benches in rows (side by side) or in facing pairs, as {class: [m, 3] poses}."""
    out = []
    for _ in range(n):
        th = rng.uniform(-np.pi, np.pi)
        if rng.random() < 0.5:  # a row along the bench's own x axis
            k = rng.integers(2, 4)
            t = np.arange(k) * rng.uniform(1.9, 2.1)
            P = np.c_[t * np.cos(th), -t * np.sin(th), np.full(k, th)]
        else:  # two benches facing each other, 1.2 m apart
            P = np.array([[0, 0, th], [-1.2 * np.sin(th), -1.2 * np.cos(th), th + np.pi]])
        out.append({"bench": P + rng.normal(0, [0.03, 0.03, 0.03], P.shape)})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer models and layouts")
    ap.add_argument("--out", default=None, help="save a figure (PNG)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)

    # 1. the class: keypoints + models -> template; layouts -> pair prior
    models = bench_models(30 if args.quick else 200, rng)
    bench = ObjectClass.from_models("bench", NAMES, models)
    prior = PairPrior(n_components=5, max_distance=2.5, classes=("bench", "bench"))
    prior.fit_scenes(bench_layouts(100 if args.quick else 1000, rng))
    bench = bench.with_prior("bench", prior)
    print(bench, "| symmetry", bench.symmetry)

    # 2. an image: two benches facing each other, seen by a camera at eye height
    cam = Camera.look(height_m=1.8, pitch_deg=25, fov_deg=60)
    truth = [(0.0, 3.5, 0.2), (-1.2 * np.sin(0.2), 3.5 - 1.2 * np.cos(0.2), 0.2 + np.pi)]  # facing
    uv = np.stack([cam.project(object_to_world(models[i], *p)) for i, p in enumerate(truth)])
    uv = uv + rng.normal(0, 1.0, uv.shape)  # detector noise, pixels
    peaks = [uv[:, k][cam.in_image(uv[:, k])] for k in range(8)]
    maps = heatmaps_from_peaks(peaks, bench.channels, cam.size, sigma=4.0, stride=4)

    # 3. the pipeline on the bench class, fed the maps (no detector is loaded: the maps'
    #    sigma, the peak threshold and radius are given), at most 20 candidates
    config = InferenceConfig().replace(sigma=4.0, tau_m=0.3, nms_radius=8.0,
                                       candidates={"max_candidates": 20})
    finder = SeeThrough(object_classes=[bench], config=config)
    # peaks of the maps -> pairs of peaks -> refined against the maps -> filtered, merged, capped
    stage = finder.propose(maps, cam)
    cands = stage["candidates"]["bench"]
    print(cands)
    for j, t in enumerate(truth):
        d = np.hypot(cands.x - t[0], cands.z - t[1])
        i = int(np.argmin(d))
        err = np.degrees(abs((cands.theta[i] - t[2] + np.pi) % (2 * np.pi) - np.pi))
        print(f"bench {j}: nearest candidate #{i} at {d[i]:.3f} m, {err:.1f} deg, L = {cands.L[i]:.3f}")
    print("prior NLL of the two true benches:", float(prior.pair_nll(np.array(truth[0]), np.array(truth[1]))))

    # 4. inference: each round's factor graph over the candidates (unaries, the pair prior's
    #    pairwise terms, exclusions), its MAP selection, refits with the prior, then the mockup
    mockup, details = finder.select(stage, cam, return_details=True)
    for rg in details["result"].graphs:
        print(f"round {rg.iteration}: {rg.graph}")  # one binary variable per candidate
    print(mockup.summary())
    for j, t in enumerate(truth):
        o = min(mockup.objects, key=lambda o: np.hypot(o.pose.x - t[0], o.pose.z - t[1]))
        err = np.degrees(abs((o.pose.theta - t[2] + np.pi) % (2 * np.pi) - np.pi))
        print(f"bench {j}: mockup object at {np.hypot(o.pose.x - t[0], o.pose.z - t[1]):.3f} m, "
              f"{err:.1f} deg, scale {o.pose.s:.2f}, model {o.model_id}, round {o.iteration}")

    if args.out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4.5))
        ax.imshow(maps.maps.max(0), extent=(-0.5, cam.width - 0.5, cam.height - 0.5, -0.5), cmap="gray")
        for k2 in cands.keypoints_2d[:3]:
            ax.plot(*k2.T, "o", ms=4, mfc="none")
        for o in mockup.objects:
            ax.plot(*cam.project(o.keypoints_3d).T, "x", ms=6, color="red")
        ax.set_title("bench maps, the 3 best candidates (o) and the mockup (x)")
        fig.savefig(args.out, dpi=100)
        print("wrote", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
