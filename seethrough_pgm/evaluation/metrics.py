"""The paper's scene measures: IoU3D, Loc, LocAng and AngDiff, as precision / recall / F1.

*Source* and *target* as in the paper: precision takes the result as source and the ground
truth as target, recall the other way round. For each source object its ``J_3*``
correspondence is the target object of the same class with the largest 3D IoU (the paper's
MaxIoU; several source objects may share one target, ``matching="max_iou"``). With
``matching="one_to_one"`` a target is used at most once (Hungarian assignment on IoU), which is
stricter against duplicates. A source object has a correct location (Loc) when that IoU exceeds
``tau_j`` (default 0.25), and a correct location and angle (LocAng) when also its azimuth
differs from the target's by less than ``tau_theta`` (default 30 degrees). AngDiff is the mean
angle difference over objects with a correct location.

Examples
--------
>>> import numpy as np
>>> gt = SceneObjects(np.array([[0, 0, .25, .25, 0, 0, .9]]), np.array([0.0]), ("chair",))
>>> res = SceneObjects(np.array([[0.05, 0, .25, .25, 0.2, 0, .9]]), np.array([0.2]), ("chair",))
>>> m = scene_measures(res, gt)
>>> m["locang"]["f1"], round(m["angdiff"]["precision"], 1)
(1.0, 11.5)
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from seethrough_pgm.world.boxes import iou3d
from seethrough_pgm.world.scene_objects import SceneObjects

__all__ = [
    "ANGLE_PERIOD",
    "TAU_J",
    "TAU_THETA_DEG",
    "Accumulator",
    "SceneObjects",
    "angle_difference",
    "correspondences",
    "f1",
    "scene_measures",
]

TAU_J = 0.25
TAU_THETA_DEG = 30.0
#: Azimuth symmetry per class (radians): a table looks the same turned by pi.
ANGLE_PERIOD = {"chair": 2 * np.pi, "table": np.pi}


def angle_difference(a: np.ndarray, b: np.ndarray, period: float = 2 * np.pi) -> np.ndarray:
    """Smallest absolute difference of angles (radians) modulo ``period``, in [0, period/2]."""
    d = np.mod(np.asarray(a, float) - np.asarray(b, float), period)
    return np.minimum(d, period - d)


def correspondences(source: SceneObjects, target: SceneObjects, matching: str = "max_iou"):
    """For each source object: index of its J_3* target (-1 if none), the IoU and angle difference.

    Returns
    -------
    idx : int array [N]
    iou : float array [N]
    ang : float array [N], radians (NaN where no target of that class)
    """
    if matching not in ("max_iou", "one_to_one"):
        raise ValueError(f"matching must be 'max_iou' or 'one_to_one', got {matching!r}")
    n = len(source)
    idx = np.full(n, -1)
    iou = np.zeros(n)
    ang = np.full(n, np.nan)
    if n == 0 or len(target) == 0:
        return idx, iou, ang
    J = iou3d(source.boxes, target.boxes)
    same = np.array(source.classes, object)[:, None] == np.array(target.classes, object)[None, :]
    J = np.where(same, J, -1.0)
    if matching == "max_iou":
        best = np.argmax(J, 1)
        ok = J[np.arange(n), best] >= 0
        idx[ok] = best[ok]
    else:
        r, c = linear_sum_assignment(-np.maximum(J, 0))
        keep = J[r, c] > 0
        idx[r[keep]] = c[keep]
    has = idx >= 0
    iou[has] = J[np.arange(n)[has], idx[has]]
    periods = np.array([ANGLE_PERIOD.get(c, 2 * np.pi) for c in source.classes])
    ang[has] = angle_difference(source.yaw[has], target.yaw[idx[has]], periods[has])
    return idx, iou, ang


def _flags(source, target, tau_j, tau_theta, matching):
    idx, iou, ang = correspondences(source, target, matching)
    loc = iou > tau_j
    locang = loc & (np.nan_to_num(ang, nan=np.inf) < tau_theta)
    return idx, iou, ang, loc, locang


def f1(p: float, r: float) -> float:
    """Harmonic mean; 0 where both are 0, NaN where either is NaN."""
    if np.isnan(p) or np.isnan(r):
        return float("nan")
    return 0.0 if p + r == 0 else float(2 * p * r / (p + r))


def _pr(num_p, den_p, num_r, den_r):
    p = num_p / den_p if den_p else float("nan")
    r = num_r / den_r if den_r else float("nan")
    return {"precision": float(p), "recall": float(r), "f1": f1(p, r)}


def scene_measures(
    result: SceneObjects,
    truth: SceneObjects,
    tau_j: float = TAU_J,
    tau_theta_deg: float = TAU_THETA_DEG,
    matching: str = "max_iou",
) -> dict:
    """All measures for one scene (see :class:`Accumulator` for several scenes and bins)."""
    acc = Accumulator(tau_j=tau_j, tau_theta_deg=tau_theta_deg, matching=matching)
    acc.add(result, truth)
    return acc.summary()


class Accumulator:
    """Pools objects over scenes (micro-average) and, optionally, over occlusion bins.

    Parameters
    ----------
    tau_j, tau_theta_deg : float
        IoU3D and angle thresholds (paper: tau_J, tau_theta).
    matching : {"max_iou", "one_to_one"}
        How source objects find their target (see module docstring).
    """

    def __init__(self, tau_j: float = TAU_J, tau_theta_deg: float = TAU_THETA_DEG,
                 matching: str = "max_iou") -> None:
        if not 0 <= tau_j < 1:
            raise ValueError(f"tau_j must lie in [0, 1), got {tau_j!r}")
        if not 0 < tau_theta_deg <= 180:
            raise ValueError(f"tau_theta_deg must lie in (0, 180], got {tau_theta_deg!r}")
        self.tau_j = tau_j
        self.tau_theta = np.deg2rad(tau_theta_deg)
        self.tau_theta_deg = tau_theta_deg
        self.matching = matching
        self._rows: dict[str, list] = {"pred": [], "gt": []}

    def add(self, result: SceneObjects, truth: SceneObjects,
            truth_bins: Sequence[str] | None = None, result_bins: Sequence[str] | None = None) -> None:
        """Add one scene.

        ``truth_bins[j]`` is ground-truth object j's occlusion bin. A result object takes the
        bin of its J_3* ground-truth correspondence when its location is correct, otherwise
        ``result_bins[i]`` (its own measure against the ground-truth scene; ``None``: unbinned).
        """
        ip, jp, ap, lp, lap = _flags(result, truth, self.tau_j, self.tau_theta, self.matching)
        ig, jg, ag, lg, lag = _flags(truth, result, self.tau_j, self.tau_theta, self.matching)
        tb = list(truth_bins) if truth_bins is not None else [None] * len(truth)
        if len(tb) != len(truth):
            raise ValueError(f"truth_bins has {len(tb)} entries for {len(truth)} objects")
        rb = list(result_bins) if result_bins is not None else [None] * len(result)
        if len(rb) != len(result):
            raise ValueError(f"result_bins has {len(rb)} entries for {len(result)} objects")
        for i in range(len(result)):
            b = tb[ip[i]] if (lp[i] and ip[i] >= 0) else rb[i]
            self._rows["pred"].append((result.classes[i], b, jp[i], ap[i], lp[i], lap[i]))
        for j in range(len(truth)):
            self._rows["gt"].append((truth.classes[j], tb[j], jg[j], ag[j], lg[j], lag[j]))

    def summary(self, bin: str | None = None, cls: str | None = None) -> dict:
        """Measures pooled over all added scenes, optionally restricted to one bin / class.

        Returns ``{"loc": {...}, "locang": {...}, "angdiff": {...}, "avg_max_iou": {...},
        "n_result": int, "n_truth": int}`` where each inner dict has precision, recall, f1
        (AngDiff and AvgMaxIoU in degrees and IoU, F1 left NaN for AngDiff).
        """
        def sel(rows: Iterable):
            return [r for r in rows if (bin is None or r[1] == bin) and (cls is None or r[0] == cls)]

        P, G = sel(self._rows["pred"]), sel(self._rows["gt"])
        lp = np.array([r[4] for r in P], bool)
        lap = np.array([r[5] for r in P], bool)
        lg = np.array([r[4] for r in G], bool)
        lag = np.array([r[5] for r in G], bool)
        out = {
            "loc": _pr(lp.sum(), len(P), lg.sum(), len(G)),
            "locang": _pr(lap.sum(), len(P), lag.sum(), len(G)),
        }
        ap = np.array([r[3] for r in P], float)
        ag = np.array([r[3] for r in G], float)
        out["angdiff"] = {
            "precision": float(np.rad2deg(ap[lp].mean())) if lp.any() else float("nan"),
            "recall": float(np.rad2deg(ag[lg].mean())) if lg.any() else float("nan"),
            "f1": float("nan"),
        }
        ip = np.array([r[2] for r in P], float)
        ig = np.array([r[2] for r in G], float)
        pm = float(ip.mean()) if len(ip) else float("nan")
        gm = float(ig.mean()) if len(ig) else float("nan")
        out["avg_max_iou"] = {"precision": pm, "recall": gm, "f1": f1(pm, gm)}
        out["n_result"] = len(P)
        out["n_truth"] = len(G)
        return out

    def bins(self) -> list[str]:
        """The occlusion bins seen so far (ground-truth side), sorted."""
        return sorted({r[1] for r in self._rows["gt"] if r[1] is not None})
