"""Calibrate the chair generator's proportions on KeypointNet's chairs.

Reads ``../shared/data/keypointnet/chair.json`` (never copied into the project), puts each
chair's lowest leg keypoint on the floor, scales it so the front seat corners sit at
:data:`SEAT_HEIGHT` and measures the generator's parameters. The result (means, standard
deviations, percentiles and the correlation of the parameters, plus the heights that follow)
ships as ``seethrough_pgm/data/chair_proportions.json``, made by::

    python -m seethrough_pgm.synth.calibrate --out seethrough_pgm/data/chair_proportions.json

KeypointNet semantic ids, in our naming (the chair's own right side is +x):
0/1 back_top_right/left, 2/3 seat_rear_right/left, 4/5 seat_front_right/left,
17 leg_front_right, 18 leg_rear_right, 19 leg_rear_left, 20 leg_front_left.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from seethrough_pgm.objects.models import CHAIR_KEYPOINTS
from seethrough_pgm.paths import DATA_DIR, shared_dir

__all__ = ["SEAT_HEIGHT", "PARAMS", "UPRIGHT", "KEYPOINTNET_IDS", "load_keypointnet", "measure", "calibrate",
           "main"]

#: Target seat height (front seat corners above the floor), metres.
SEAT_HEIGHT = 0.45
#: Our 10 standard chair keypoints -> KeypointNet semantic ids.
KEYPOINTNET_IDS = {
    "back_top_left": 1, "back_top_right": 0,
    "seat_rear_left": 3, "seat_rear_right": 2,
    "seat_front_left": 5, "seat_front_right": 4,
    "leg_front_left": 20, "leg_front_right": 17,
    "leg_rear_left": 19, "leg_rear_right": 18,
}
#: Generator parameters measured on each chair (metres).
PARAMS = (
    "seat_width_front",   # |x| span of the front seat corners
    "seat_width_rear",    # |x| span of the rear seat corners
    "seat_depth",         # z from front to rear seat corners
    "seat_slope",         # rear seat height minus front seat height
    "back_height",        # back-rest top above the rear seat
    "back_width",         # x span of the back-rest top
    "back_lean",          # z of the back top minus z of the rear seat (backwards positive)
    "leg_width_front",    # x span of the front leg bottoms
    "leg_width_rear",     # x span of the rear leg bottoms
    "leg_front_out",      # how far the front leg bottoms stand ahead of the front seat edge
    "leg_rear_out",       # how far the rear leg bottoms stand behind the rear seat edge
)


#: Ranges (metres, after normalising to a 0.45 m seat) of an upright chair.
UPRIGHT = {
    "seat_width_front": (0.30, 0.70),
    "seat_depth": (0.28, 0.62),
    "back_height": (0.15, 0.80),
    "leg_width_front": (0.25, 0.80),
}


def load_keypointnet(path: str | Path) -> tuple[list[str], np.ndarray]:
    """Chairs with all 10 standard keypoints, in metres, floor at y = 0.

    Returns
    -------
    ids : list of str
        Model ids.
    points : array [N, 10, 3]
        Keypoints in :data:`KEYPOINTNET_IDS` order (our standard order), facing -z.
    """
    data = json.loads(Path(path).read_text())
    ids, pts = [], []
    want = [KEYPOINTNET_IDS[n] for n in CHAIR_KEYPOINTS]
    for c in data:
        k = {kp["semantic_id"]: kp["xyz"] for kp in c["keypoints"]}
        if all(i in k for i in want):
            ids.append(c["model_id"])
            pts.append([k[i] for i in want])
    P = np.asarray(pts, float)
    floor = P[:, 6:10, 1].min(1)
    P[..., 1] -= floor[:, None]
    seat = P[:, 4:6, 1].mean(1)
    P *= (SEAT_HEIGHT / seat)[:, None, None]
    return ids, P


def measure(P: np.ndarray) -> np.ndarray:
    """Generator parameters ``[N, len(PARAMS)]`` of keypoint sets ``[N, 10, 3]`` (standard order)."""
    btl, btr, srl, srr, sfl, sfr, lfl, lfr, lrl, lrr = (P[:, i] for i in range(10))
    sf = (sfl + sfr) / 2
    sr = (srl + srr) / 2
    bt = (btl + btr) / 2
    cols = [
        sfr[:, 0] - sfl[:, 0],
        srr[:, 0] - srl[:, 0],
        sr[:, 2] - sf[:, 2],
        sr[:, 1] - sf[:, 1],
        bt[:, 1] - sr[:, 1],
        btr[:, 0] - btl[:, 0],
        bt[:, 2] - sr[:, 2],
        lfr[:, 0] - lfl[:, 0],
        lrr[:, 0] - lrl[:, 0],
        sf[:, 2] - (lfl[:, 2] + lfr[:, 2]) / 2,
        (lrl[:, 2] + lrr[:, 2]) / 2 - sr[:, 2],
    ]
    return np.stack(cols, 1)


def calibrate(path: str | Path) -> dict:
    """Statistics of :data:`PARAMS` over KeypointNet's chairs (see the module docstring)."""
    ids, P = load_keypointnet(path)
    M = measure(P)
    # Keep the upright chairs our styles model: mislabelled keypoints (negative widths, back
    # below the seat) and lounge chairs / low seats (which the seat-height normalisation
    # would blow up into 1.5 m wide chairs) are dropped by the UPRIGHT ranges.
    ok = (M[:, [0, 1, 2, 5, 7, 8]] > 0.05).all(1) & (M[:, 4] > 0.05)
    for name, (lo, hi) in UPRIGHT.items():
        col = M[:, PARAMS.index(name)]
        ok &= (col >= lo) & (col <= hi)
    M = M[ok]
    q = np.percentile(M, [2, 50, 98], axis=0)
    top = P[ok][:, 0:2, 1].mean(1)
    return {
        "source": "KeypointNet chair.json (ShapeNet chairs, MIT licence), read from ../shared",
        "command": "python -m seethrough_pgm.synth.calibrate --out seethrough_pgm/data/chair_proportions.json",
        "seat_height": SEAT_HEIGHT,
        "n_chairs": int(ok.sum()),
        "n_rejected": int((~ok).sum()),
        "upright_ranges": UPRIGHT,
        "params": list(PARAMS),
        "mean": M.mean(0).round(4).tolist(),
        "std": M.std(0).round(4).tolist(),
        "p02": q[0].round(4).tolist(),
        "p50": q[1].round(4).tolist(),
        "p98": q[2].round(4).tolist(),
        "corr": np.corrcoef(M.T).round(3).tolist(),
        "heights": {
            "back_top_mean": round(float(top.mean()), 4),
            "back_top_p02": round(float(np.percentile(top, 2)), 4),
            "back_top_p98": round(float(np.percentile(top, 98)), 4),
            "seat_rear_mean": round(float(P[ok][:, 2:4, 1].mean()), 4),
        },
    }


def main(argv: list[str] | None = None) -> int:
    """Command line: write the calibrated proportions (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sd = shared_dir()
    default = None if sd is None else sd / "data/keypointnet/chair.json"
    ap.add_argument("--keypointnet", type=Path, default=default)
    ap.add_argument("--out", type=Path, default=DATA_DIR / "chair_proportions.json")
    args = ap.parse_args(argv)
    if args.keypointnet is None or not Path(args.keypointnet).is_file():
        ap.error(f"KeypointNet chair.json not found ({args.keypointnet}); pass --keypointnet")
    res = calibrate(args.keypointnet)
    args.out.write_text(json.dumps(res, indent=1) + "\n")
    for n, m, s in zip(res["params"], res["mean"], res["std"], strict=True):
        print(f"{n:18s} {m:7.3f} +- {s:.3f}")
    print("heights:", res["heights"], "chairs:", res["n_chairs"])
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
