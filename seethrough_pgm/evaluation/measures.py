"""The paper's full set of measures, per object, ready for breakdowns and threshold sweeps.

Beside the core metrics (``metrics``: IoU3D, Loc, LocAng, AngDiff) this module adds

- **IoU2D** (the paper's AvgMaxDIoU): the IoU of the image-space boxes around the projected
  objects (:func:`projected_boxes`, the projected 3D box, clipped to the image);
- the **MaxIoU correspondence** written as the paper defines it, for either IoU:
  ``J_i*(o_S, T) = argmax_{o_T in T} J_i(o_S, o_T)`` (:func:`max_iou_correspondence`), with
  *source* and *target* explicit: precision takes the result as source and the ground truth as
  target, recall the ground truth as source and the result as target, F1 their harmonic mean;
- **angle differences under each class's azimuth symmetry** (:func:`symmetry_order`): a chair
  has none (period 360 deg), a table with a rectangular top two-fold (180 deg) and a square one
  four-fold (90 deg). The order of a pair is the ground-truth object's (the truth says whether a
  table is square);
- an :class:`ObjectTable`: one row per object (result objects and ground-truth objects) holding
  its J_3* IoU, angle difference to that correspondence, J_2* IoU, occlusion bin and arrangement
  family. Every measure at any ``tau_J`` / ``tau_theta``, restricted to any bin, family or
  class, is a vectorised reduction of this table (:meth:`ObjectTable.measures`), so threshold
  sweeps (:meth:`ObjectTable.sweep`) and bootstrap intervals (:meth:`ObjectTable.bootstrap`)
  cost no re-matching.

Definitions (paper, "Quantitative measures"), for a source scene S and target scene T:

- ``iou3d``: mean over o_S of ``J_3(o_S, J_3*(o_S, T))`` (AvgMaxIoU);
- ``iou2d``: mean over o_S of ``J_2(o_S, J_2*(o_S, T))`` (AvgMaxDIoU);
- ``loc``: fraction of o_S whose J_3* IoU exceeds ``tau_J``;
- ``locang``: fraction of o_S with a correct location and an angle difference to their J_3*
  correspondence below ``tau_theta``;
- ``angdiff``: mean angle difference (degrees) over o_S with a correct location.

Only objects of the same class correspond. A source object with no target of its class has IoU 0
(and counts as wrong). These agree with ``metrics.Accumulator`` (``matching="max_iou"``) for
chairs and rectangular tables; they differ only for square tables, which the core metrics treat as
two-fold.

Examples
--------
>>> import numpy as np
>>> idx, val = max_iou_correspondence(np.array([[0.1, 0.7], [0.0, 0.0]]))
>>> idx.tolist(), val.tolist()
([1, -1], [0.7, 0.0])
>>> symmetry_order("table", dims=(0.9, 0.75, 0.9)), symmetry_order("table", dims=(1.6, 0.75, 0.9))
(4, 2)
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from seethrough_pgm.evaluation.metrics import TAU_J, TAU_THETA_DEG, f1
from seethrough_pgm.objects import AZIMUTH_SYMMETRY
from seethrough_pgm.world.boxes import box_corners_3d, box_iou2d, iou3d

__all__ = [
    "MEASURES",
    "SQUARE_TOLERANCE",
    "ObjectTable",
    "iou2d",
    "max_iou_correspondence",
    "object_rows",
    "paired_bootstrap",
    "projected_boxes",
    "symmetric_angle_difference",
    "symmetry_order",
]

#: Measure keys, in the order reports show them.
MEASURES = ("iou3d", "iou2d", "loc", "locang", "angdiff")
#: A footprint whose sides differ by less than this fraction of the longer side is square.
SQUARE_TOLERANCE = 0.05


def symmetry_order(cls: str, dims: Sequence[float] | None = None,
                   orders: Mapping[str, int] | None = None) -> int:
    """How many equally spaced azimuths look alike for an object of class ``cls``.

    The class's order comes from ``orders`` or else from
    :data:`seethrough_pgm.objects.AZIMUTH_SYMMETRY` (chair 1, table 2; unknown classes 1). A
    two-fold object whose footprint (``dims = (width, height, depth)``) is square within
    :data:`SQUARE_TOLERANCE` is four-fold.
    """
    if orders is None:
        orders = AZIMUTH_SYMMETRY
    k = int(orders.get(cls, 1))
    if k < 1:
        raise ValueError(f"symmetry order of class {cls!r} must be >= 1, got {k}")
    if k == 2 and dims is not None:
        w, d = float(dims[0]), float(dims[2])
        if max(w, d) > 0 and abs(w - d) <= SQUARE_TOLERANCE * max(w, d):
            k = 4
    return k


def symmetric_angle_difference(a: np.ndarray, b: np.ndarray, order: np.ndarray | int = 1) -> np.ndarray:
    """Smallest absolute azimuth difference (radians) under ``order``-fold symmetry.

    Broadcasts; the result lies in ``[0, pi / order]``.

    >>> round(float(np.rad2deg(symmetric_angle_difference(0.0, np.deg2rad(100), 4))), 6)
    10.0
    """
    order = np.asarray(order, float)
    if np.any(order < 1):
        raise ValueError(f"symmetry order must be >= 1, got {order}")
    period = 2 * np.pi / order
    d = np.mod(np.asarray(a, float) - np.asarray(b, float), period)
    return np.minimum(d, period - d)


def projected_boxes(camera, boxes: np.ndarray, clip: bool = True) -> np.ndarray:
    """Image-space boxes ``[N, 4]`` ``(x0, y0, x1, y1)`` around projected 3D boxes.

    Parameters
    ----------
    camera : Camera
    boxes : array [N, 7]
        Ground-aligned 3D boxes (``evaluation.boxes``).
    clip : bool
        Clip to the image (``[-0.5, W - 0.5] x [-0.5, H - 0.5]``): the visible screen space.

    Returns
    -------
    array [N, 4]
        Corners behind the camera are left out; a box wholly behind it, or (clipped) wholly
        outside the image, is the empty box of zero area at its clipped position.
    """
    b = np.asarray(boxes, float).reshape(-1, 7)
    out = np.zeros((len(b), 4))
    if len(b) == 0:
        return out
    X = box_corners_3d(b)  # [N, 8, 3]
    front = camera.depth(X) > 1e-6
    uv = camera.project(X)
    ok = front & np.all(np.isfinite(uv), -1)
    big = np.where(ok[..., None], uv, np.nan)
    with warnings.catch_warnings():  # rows wholly behind the camera are all-NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        lo = np.nanmin(big, 1)
        hi = np.nanmax(big, 1)
    none = ~ok.any(1)
    lo[none] = 0.0
    hi[none] = 0.0
    out = np.concatenate([lo, hi], 1)
    if clip:
        W, H = camera.size
        out[:, [0, 2]] = np.clip(out[:, [0, 2]], -0.5, W - 0.5)
        out[:, [1, 3]] = np.clip(out[:, [1, 3]], -0.5, H - 0.5)
    return out


def iou2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every image box in ``a`` [N, 4] with every box in ``b`` [M, 4] -> [N, M] (J_2).

    Boxes are ``(x0, y0, x1, y1)``; a pair whose union has no area has IoU 0.

    >>> iou2d(np.array([[0, 0, 2, 2.]]), np.array([[1, 0, 3, 2.]])).round(4).tolist()
    [[0.3333]]
    """
    a = np.asarray(a, float).reshape(-1, 4)
    b = np.asarray(b, float).reshape(-1, 4)
    for name, x in (("a", a), ("b", b)):
        if np.any(x[:, 2] < x[:, 0]) or np.any(x[:, 3] < x[:, 1]) or not np.all(np.isfinite(x)):
            raise ValueError(f"iou2d: {name} must hold finite (x0, y0, x1, y1) with x1 >= x0, y1 >= y0")
    return box_iou2d(a, b)


def max_iou_correspondence(J: np.ndarray, allowed: np.ndarray | None = None):
    """The paper's MaxIoU correspondence of every source object (rows) with the target (columns).

    Parameters
    ----------
    J : array [S, T]
        IoU of each source object with each target object.
    allowed : bool array [S, T], optional
        Pairs that may correspond (same class); others are never chosen.

    Returns
    -------
    idx : int array [S]
        ``argmax_t J[s, t]`` over allowed targets, -1 where a source has none.
    value : float array [S]
        Its IoU (0 where none).
    """
    J = np.asarray(J, float)
    if J.ndim != 2:
        raise ValueError(f"J must be a [S, T] matrix, got shape {J.shape}")
    S, T = J.shape
    idx = np.full(S, -1)
    val = np.zeros(S)
    if S == 0 or T == 0:
        return idx, val
    ok = np.ones_like(J, bool) if allowed is None else np.asarray(allowed, bool)
    if ok.shape != J.shape:
        raise ValueError(f"allowed has shape {ok.shape}, J has {J.shape}")
    Jm = np.where(ok, J, -np.inf)
    best = np.argmax(Jm, 1)
    has = ok.any(1)
    idx[has] = best[has]
    val[has] = J[np.arange(S)[has], best[has]]
    return idx, val


def _side(J3, J2, allowed, ang):
    """Per source row: J3* IoU, angle difference to J3*, J2* IoU, J3* index."""
    i3, v3 = max_iou_correspondence(J3, allowed)
    _, v2 = max_iou_correspondence(J2, allowed)
    a = np.full(len(i3), np.nan)
    has = i3 >= 0
    a[has] = ang[np.arange(len(i3))[has], i3[has]]
    return v3, a, v2, i3


def object_rows(result, truth, camera, truth_orders: Sequence[int] | None = None) -> dict:
    """Per-object correspondences of one image, both ways.

    Parameters
    ----------
    result, truth : SceneObjects
        Result and ground-truth objects (``evaluation.SceneObjects``).
    camera : Camera
        For the projected (2D) boxes.
    truth_orders : sequence of int, optional
        Azimuth symmetry order of each ground-truth object (default: :func:`symmetry_order` of
        its class and box footprint).

    Returns
    -------
    dict
        ``"pred"`` and ``"gt"``: dicts of arrays ``j3`` (IoU with the J_3* correspondence),
        ``ang`` (radians, NaN without one), ``j2`` (IoU with the J_2* correspondence), ``match``
        (index of the J_3* correspondence in the other scene, -1 none).
    """
    P, G = len(result), len(truth)
    if truth_orders is None:
        truth_orders = [symmetry_order(c, (2 * b[2], b[6] - b[5], 2 * b[3]))
                        for c, b in zip(truth.classes, truth.boxes, strict=True)]
    orders = np.asarray(truth_orders, float).reshape(G)
    J3 = iou3d(result.boxes, truth.boxes) if P and G else np.zeros((P, G))
    b2r = projected_boxes(camera, result.boxes)
    b2g = projected_boxes(camera, truth.boxes)
    J2 = iou2d(b2r, b2g)
    same = np.array(result.classes, object)[:, None] == np.array(truth.classes, object)[None, :] \
        if P and G else np.zeros((P, G), bool)
    ang = symmetric_angle_difference(result.yaw[:, None], truth.yaw[None, :], orders[None, :]) \
        if P and G else np.zeros((P, G))
    out = {}
    for side, (j3m, j2m, ok, am) in {"pred": (J3, J2, same, ang),
                                     "gt": (J3.T, J2.T, same.T, ang.T)}.items():
        v3, a, v2, i3 = _side(j3m, j2m, ok, am)
        out[side] = {"j3": v3, "ang": a, "j2": v2, "match": i3}
    out["boxes2d"] = {"pred": b2r, "gt": b2g}
    return out


def _pr(tp_p, n_p, tp_r, n_r) -> dict:
    p = tp_p / n_p if n_p else float("nan")
    r = tp_r / n_r if n_r else float("nan")
    return {"precision": float(p), "recall": float(r), "f1": f1(float(p), float(r))}


@dataclass
class ObjectTable:
    """Rows of per-object correspondences pooled over images (one table per method).

    Columns (numpy arrays, one entry per row): ``side`` (``"pred"`` result object / ``"gt"``
    ground-truth object), ``image`` (image index), ``cls``, ``j3``, ``ang`` (radians), ``j2``,
    ``bin`` (ground-truth rows: their occlusion bin; result rows: see :meth:`bins_at`),
    ``match_bin`` (result rows: bin of their J_3* ground-truth correspondence), ``own_bin``
    (result rows: their own occlusion measure's bin against the ground-truth scene), ``family``
    (``"in_family"`` / ``"held_out"``, per image).
    """

    columns: dict = field(default_factory=lambda: {k: [] for k in ObjectTable.KEYS})

    KEYS = ("side", "image", "cls", "j3", "ang", "j2", "bin", "match_bin", "own_bin", "family")

    def add_image(self, image: int, rows: dict, result_classes: Sequence[str],
                  truth_classes: Sequence[str], truth_bins: Sequence[str | None],
                  result_own_bins: Sequence[str | None], family: str) -> None:
        """Append one image's :func:`object_rows` with its bins and family."""
        pr, gr = rows["pred"], rows["gt"]
        tb = list(truth_bins)
        if len(tb) != len(gr["j3"]):
            raise ValueError(f"truth_bins has {len(tb)} entries for {len(gr['j3'])} objects")
        ob = list(result_own_bins)
        if len(ob) != len(pr["j3"]):
            raise ValueError(f"result_own_bins has {len(ob)} entries for {len(pr['j3'])} objects")
        c = self.columns
        for i in range(len(pr["j3"])):
            m = int(pr["match"][i])
            mb = tb[m] if m >= 0 else None
            c["side"].append("pred")
            c["image"].append(image)
            c["cls"].append(result_classes[i])
            c["j3"].append(float(pr["j3"][i]))
            c["ang"].append(float(pr["ang"][i]))
            c["j2"].append(float(pr["j2"][i]))
            c["bin"].append(None)
            c["match_bin"].append(mb)
            c["own_bin"].append(ob[i])
            c["family"].append(family)
        for j in range(len(gr["j3"])):
            c["side"].append("gt")
            c["image"].append(image)
            c["cls"].append(truth_classes[j])
            c["j3"].append(float(gr["j3"][j]))
            c["ang"].append(float(gr["ang"][j]))
            c["j2"].append(float(gr["j2"][j]))
            c["bin"].append(tb[j])
            c["match_bin"].append(None)
            c["own_bin"].append(None)
            c["family"].append(family)
        self._arrays = None

    def __len__(self) -> int:
        return len(self.columns["side"])

    def arrays(self) -> dict:
        """The columns as numpy arrays (cached until the next :meth:`add_image`)."""
        if getattr(self, "_arrays", None) is None:
            c = self.columns
            self._arrays = {
                "side": np.array(c["side"], dtype=object),
                "image": np.array(c["image"], int),
                "cls": np.array(c["cls"], dtype=object),
                "j3": np.array(c["j3"], float),
                "ang": np.array(c["ang"], float),
                "j2": np.array(c["j2"], float),
                "bin": np.array(c["bin"], dtype=object),
                "match_bin": np.array(c["match_bin"], dtype=object),
                "own_bin": np.array(c["own_bin"], dtype=object),
                "family": np.array(c["family"], dtype=object),
            }
        return self._arrays

    def bins_at(self, tau_j: float = TAU_J) -> np.ndarray:
        """Occlusion bin of every row: ground-truth rows their own; a result row the bin of its
        J_3* correspondence where its location is correct (IoU > ``tau_j``), else its own
        measure's bin (as ``metrics.Accumulator``)."""
        a = self.arrays()
        pred = a["side"] == "pred"
        out = a["bin"].copy()
        good = pred & (a["j3"] > tau_j) & np.array([b is not None for b in a["match_bin"]], bool)
        out[good] = a["match_bin"][good]
        rest = pred & ~good
        out[rest] = a["own_bin"][rest]
        return out

    def _select(self, bin=None, family=None, cls=None, tau_j=TAU_J, images=None) -> np.ndarray:
        a = self.arrays()
        keep = np.ones(len(a["side"]), bool)
        if bin is not None:
            keep &= self.bins_at(tau_j) == bin
        if family is not None:
            keep &= a["family"] == family
        if cls is not None:
            keep &= a["cls"] == cls
        if images is not None:
            keep &= np.isin(a["image"], np.asarray(images, int))
        return keep

    def measures(self, tau_j: float = TAU_J, tau_theta_deg: float = TAU_THETA_DEG, *,
                 bin: str | None = None, family: str | None = None, cls: str | None = None,
                 images: Sequence[int] | None = None) -> dict:
        """Every measure of :data:`MEASURES` as ``{"precision", "recall", "f1"}`` (AngDiff: mean
        degrees, F1 NaN), plus ``n_result`` and ``n_truth``; optionally restricted to one
        occlusion bin, family, class or set of images."""
        if not 0 <= tau_j < 1:
            raise ValueError(f"tau_j must lie in [0, 1), got {tau_j!r}")
        if not 0 < tau_theta_deg <= 180:
            raise ValueError(f"tau_theta_deg must lie in (0, 180], got {tau_theta_deg!r}")
        a = self.arrays()
        keep = self._select(bin, family, cls, tau_j, images)
        p = keep & (a["side"] == "pred")
        g = keep & (a["side"] == "gt")
        tt = np.deg2rad(tau_theta_deg)
        loc = a["j3"] > tau_j
        locang = loc & (np.nan_to_num(a["ang"], nan=np.inf) < tt)
        out = {
            "iou3d": _mean_pr(a["j3"], p, g),
            "iou2d": _mean_pr(a["j2"], p, g),
            "loc": _pr(loc[p].sum(), p.sum(), loc[g].sum(), g.sum()),
            "locang": _pr(locang[p].sum(), p.sum(), locang[g].sum(), g.sum()),
        }
        ad = np.rad2deg(a["ang"])
        out["angdiff"] = {
            "precision": float(ad[p & loc].mean()) if (p & loc).any() else float("nan"),
            "recall": float(ad[g & loc].mean()) if (g & loc).any() else float("nan"),
            "f1": float("nan"),
        }
        out["n_result"] = int(p.sum())
        out["n_truth"] = int(g.sum())
        return out

    def sweep(self, measure: str = "locang", *, tau_j: Sequence[float] | None = None,
              tau_theta_deg: Sequence[float] | None = None, stat: str = "f1", **where) -> np.ndarray:
        """``stat`` of ``measure`` over a grid of thresholds (the paper's threshold figure).

        Give exactly one of ``tau_j`` (swept, tau_theta at its default) or ``tau_theta_deg``
        (swept, tau_J at its default); ``where`` as in :meth:`measures`.
        """
        if (tau_j is None) == (tau_theta_deg is None):
            raise ValueError("sweep: give exactly one of tau_j or tau_theta_deg")
        if tau_j is not None:
            return np.array([self.measures(t, **where)[measure][stat] for t in tau_j])
        return np.array([self.measures(TAU_J, t, **where)[measure][stat] for t in tau_theta_deg])

    def images(self) -> np.ndarray:
        """Image indices present."""
        return np.unique(self.arrays()["image"])

    def image_sums(self, measure: str = "locang", tau_j: float = TAU_J,
                   tau_theta_deg: float = TAU_THETA_DEG, images: np.ndarray | None = None,
                   **where) -> np.ndarray:
        """Per image ``[k, 4]``: sum of the measure's per-object value over result objects, their
        number, the same over ground-truth objects (``images``: the image indices, default
        :meth:`images`). Loc / LocAng values are 0/1, IoU3D / IoU2D the correspondence's IoU."""
        a = self.arrays()
        keep = self._select(tau_j=tau_j, **where)
        imgs = self.images() if images is None else np.asarray(images, int)
        loc = a["j3"] > tau_j
        vals = {"loc": loc.astype(float),
                "locang": (loc & (np.nan_to_num(a["ang"], nan=np.inf) < np.deg2rad(tau_theta_deg))).astype(float),
                "iou3d": a["j3"], "iou2d": a["j2"]}
        if measure not in vals:
            raise ValueError(f"measure must be one of {sorted(vals)}, got {measure!r}")
        v = vals[measure]
        k = len(imgs)
        keep &= np.isin(a["image"], imgs)
        pos = np.searchsorted(imgs, a["image"])
        p = keep & (a["side"] == "pred")
        g = keep & (a["side"] == "gt")
        return np.stack([np.bincount(pos[p], v[p], k), np.bincount(pos[p], None, k),
                         np.bincount(pos[g], v[g], k), np.bincount(pos[g], None, k)], 1)

    def bootstrap(self, measure: str = "locang", stat: str = "f1", n: int = 500, seed: int = 0,
                  tau_j: float = TAU_J, tau_theta_deg: float = TAU_THETA_DEG, level: float = 0.95,
                  **where) -> tuple[float, float]:
        """Percentile interval of a statistic (Loc, LocAng, IoU3D, IoU2D) over images resampled
        with replacement."""
        cnt = self.image_sums(measure, tau_j, tau_theta_deg, **where)
        if len(cnt) == 0:
            return float("nan"), float("nan")
        draw = np.random.default_rng(seed).integers(0, len(cnt), size=(n, len(cnt)))
        v = _stats(cnt[draw].sum(1))[stat]
        v = v[np.isfinite(v)]
        if len(v) == 0:
            return float("nan"), float("nan")
        lo, hi = np.quantile(v, [(1 - level) / 2, (1 + level) / 2])
        return float(lo), float(hi)


def _stats(tot: np.ndarray) -> dict:
    with np.errstate(divide="ignore", invalid="ignore"):
        P = tot[..., 0] / tot[..., 1]
        R = tot[..., 2] / tot[..., 3]
        F = np.where(np.isfinite(P) & np.isfinite(R),
                     np.where(P + R > 0, 2 * P * R / np.where(P + R > 0, P + R, 1), 0.0), np.nan)
    return {"precision": P, "recall": R, "f1": F}


def paired_bootstrap(a: ObjectTable, b: ObjectTable, measure: str = "locang", stat: str = "f1",
                     n: int = 1000, seed: int = 0, level: float = 0.95, tau_j: float = TAU_J,
                     tau_theta_deg: float = TAU_THETA_DEG, **where) -> tuple[float, float, float]:
    """Difference ``a - b`` of a statistic and its percentile interval, both tables resampled with
    the same images (a paired bootstrap over images: the two methods saw the same scenes).

    Returns
    -------
    (difference, low, high)
    """
    imgs = np.union1d(a.images(), b.images())
    ca = a.image_sums(measure, tau_j, tau_theta_deg, images=imgs, **where)
    cb = b.image_sums(measure, tau_j, tau_theta_deg, images=imgs, **where)
    d0 = float(_stats(ca.sum(0))[stat] - _stats(cb.sum(0))[stat])
    if len(imgs) == 0:
        return float("nan"), float("nan"), float("nan")
    draw = np.random.default_rng(seed).integers(0, len(imgs), size=(n, len(imgs)))
    d = _stats(ca[draw].sum(1))[stat] - _stats(cb[draw].sum(1))[stat]
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return d0, float("nan"), float("nan")
    lo, hi = np.quantile(d, [(1 - level) / 2, (1 + level) / 2])
    return d0, float(lo), float(hi)


def _mean_pr(v, p, g) -> dict:
    pm = float(v[p].mean()) if p.any() else float("nan")
    gm = float(v[g].mean()) if g.any() else float("nan")
    return {"precision": pm, "recall": gm, "f1": f1(pm, gm)}
