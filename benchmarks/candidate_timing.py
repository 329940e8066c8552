"""Candidate-generation time of several settings, interleaved per image in one process.

Each image's ground-truth visible keypoints (ungrouped peaks, maps rendered from them as in
``candidate_recall.py``) go through ``generate_candidates`` once per setting, the settings in a
rotating order, so machine load falls on all of them alike. Settings: the shipped defaults
(shipped template), the defaults with the template refit at the paper's 85% of the variance,
and ``CandidateConfig.high_recall()``. Figures: seconds and candidates per image, and each
setting's time as a ratio to the shipped defaults'.

    python benchmarks/candidate_timing.py --data data/cand_test --every 10
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="rendered split with annotations/")
    ap.add_argument("--every", type=int, default=10, help="every N-th image (default 10)")
    ap.add_argument("--out", type=Path, default=None, help="write the figures as JSON")
    args = ap.parse_args(argv)
    if args.every < 1:
        raise SystemExit(f"--every must be >= 1, got {args.every}")

    import sys

    import torch
    from tqdm import tqdm

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from candidate_recall import _dataset

    from seethrough_pgm.candidates import CandidateConfig, generate_candidates, heatmaps_from_peaks
    from seethrough_pgm.objects import chair_class

    torch.set_num_threads(1)
    shipped = chair_class(priors=False)
    lean = chair_class("procedural", n=400, seed=0, variance=0.85)
    settings = {
        "defaults": (shipped, CandidateConfig()),
        "defaults_template_85": (lean, CandidateConfig()),
        "high_recall": (shipped, CandidateConfig.high_recall()),
    }
    secs = {k: 0.0 for k in settings}
    counts = {k: [] for k in settings}
    images = list(_dataset(args.data))[:: args.every]
    for i, (cam, objs, _) in enumerate(tqdm(images, desc="images", unit="img")):
        pk = [[] for _ in range(shipped.n_keypoints)]
        for _, uv, vis, _, _ in objs:
            for k in np.flatnonzero(vis):
                pk[k].append(uv[k])
        pk = [np.asarray(p, float).reshape(-1, 2) for p in pk]
        hm = heatmaps_from_peaks(pk, shipped.channels, cam.size, sigma=4.0, stride=4)
        names = list(settings)
        names = names[i % len(names):] + names[: i % len(names)]
        for name in names:
            obj, cfg = settings[name]
            t0 = time.perf_counter()
            c = generate_candidates(obj, cam, pk, hm, cfg)
            secs[name] += time.perf_counter() - t0
            counts[name].append(len(c))
    n = len(images)
    res = {
        "what": __doc__.splitlines()[0],
        "data": str(args.data), "every": args.every, "images": n,
        "template_components": {"shipped": int(shipped.n_shape), "85%": int(lean.n_shape)},
        "settings": {k: {"seconds_per_image": round(secs[k] / n, 3),
                         "candidates_per_image_mean": round(float(np.mean(counts[k])), 1),
                         "time_ratio_to_defaults": round(secs[k] / secs["defaults"], 3)}
                     for k in settings},
    }
    print(json.dumps(res, indent=1))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
