"""The study's report: ``metrics.json``, a markdown table, the figures, and a claims check.

``write_report(data, study_out, report_dir, methods)`` scores the cache of
:class:`~seethrough_pgm.evaluation.study.Study` (``evaluate_study``) and writes

- ``metrics.json``: every measure (precision / recall / F1) per method, overall, per occlusion
  bin and per arrangement family (in-family vs held-out), LocAng F1 with a 95 % bootstrap
  interval over images, the threshold sweeps, per-image seconds, and the paper's claims with
  whether each holds here;
- ``table.md``: the same as markdown tables;
- ``measures.png`` (every measure per method), ``occlusion.png`` (LocAng F1 and recall per
  bin), ``thresholds.png`` (LocAng F1 against tau_theta and tau_J), ``gallery.png`` (images
  with each method's projected boxes and top views with the ground truth in grey).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from seethrough_pgm.atomic import atomic_path, write_text
from seethrough_pgm.evaluation.measures import MEASURES, paired_bootstrap
from seethrough_pgm.evaluation.metrics import TAU_J, TAU_THETA_DEG, SceneObjects
from seethrough_pgm.evaluation.study import _family, evaluate_study
from seethrough_pgm.keypoints.detector import load_image
from seethrough_pgm.world.boxes import box_corners_3d, box_corners_xz
from seethrough_pgm.world.geometry import front_direction
from seethrough_pgm.world.mockup import SceneMockup
from seethrough_pgm.world.schema import Scene, load_annotation

__all__ = ["CLAIMS", "METHOD_COLOURS", "check_claims", "summarise", "write_report"]

BINS = ("low", "medium", "heavy")
FAMILIES = ("in_family", "held_out")
TAU_THETA_GRID = tuple(float(v) for v in range(5, 95, 5))
TAU_J_GRID = tuple(round(float(v), 2) for v in np.arange(0.05, 0.80, 0.05))
METHOD_COLOURS = {"seethrough": "#1fbf3f", "no-pairwise": "#7f7fff", "single-iteration": "#e01ee0",
                  "detector": "#1f6fff", "exemplar": "#ff8c00"}
_LABEL = {"iou3d": "IoU3D (AvgMaxIoU)", "iou2d": "IoU2D (AvgMaxDIoU)", "loc": "Loc",
          "locang": "LocAng", "angdiff": "AngDiff (deg)"}

#: The paper's claims (Results), checked on our data by :func:`check_claims`.
CLAIMS = {
    "low_comparable": "all methods comparable at low occlusion (LocAng F1 within 0.10 of the best)",
    "ahead_medium": "SeeThrough ahead of every other method at medium occlusion on LocAng F1",
    "ahead_heavy": "SeeThrough ahead of every other method at heavy occlusion on LocAng F1",
    "no_pairwise_recall": "no-pairwise has higher IoU2D recall than SeeThrough",
    "no_pairwise_precision": "no-pairwise has lower IoU2D precision than SeeThrough",
    "single_iteration_precision": "single-iteration has higher IoU2D precision than SeeThrough",
    "single_iteration_recall": "single-iteration has lower IoU2D recall than SeeThrough",
    "best_f1_iou2d": "SeeThrough has the best IoU2D F1 of all methods",
    "best_f1_locang": "SeeThrough has the best LocAng F1 of all methods",
}


def _clean(x):
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return None if not np.isfinite(x) else round(float(x), 5)
    if isinstance(x, np.integer):
        return int(x)
    return x


def summarise(tables: dict, tau_j: float = TAU_J, tau_theta_deg: float = TAU_THETA_DEG,
              n_boot: int = 500) -> dict:
    """All numbers of the report from the per-method object tables."""
    out: dict = {"overall": {}, "by_bin": {}, "by_family": {}, "ci95_locang_f1": {}, "angle_errors": {},
                 "sweeps": {"tau_theta_deg": {"values": list(TAU_THETA_GRID)},
                            "tau_j": {"values": list(TAU_J_GRID)}}}
    for m, tb in tables.items():
        out["overall"][m] = tb.measures(tau_j, tau_theta_deg)
        out["by_bin"][m] = {b: tb.measures(tau_j, tau_theta_deg, bin=b) for b in BINS}
        out["by_family"][m] = {f: tb.measures(tau_j, tau_theta_deg, family=f) for f in FAMILIES}
        ci = {"all": tb.bootstrap("locang", "f1", n_boot, tau_j=tau_j, tau_theta_deg=tau_theta_deg)}
        for b in BINS:
            ci[b] = tb.bootstrap("locang", "f1", n_boot, tau_j=tau_j, tau_theta_deg=tau_theta_deg, bin=b)
        out["ci95_locang_f1"][m] = ci
        a = tb.arrays()
        located = (a["side"] == "gt") & (a["j3"] > tau_j)
        deg = np.rad2deg(a["ang"][located])
        n = max(len(deg), 1)
        # where the angle goes wrong for well-placed chairs: small, sideways, or turned round
        out["angle_errors"][m] = {"located_gt": int(located.sum()),
                                  "below_tau_theta": float((deg < tau_theta_deg).sum() / n),
                                  "tau_theta_to_150": float(((deg >= tau_theta_deg) & (deg < 150)).sum() / n),
                                  "from_150": float((deg >= 150).sum() / n)}
        out["sweeps"]["tau_theta_deg"][m] = tb.sweep("locang", tau_theta_deg=TAU_THETA_GRID).tolist()
        out["sweeps"]["tau_j"][m] = tb.sweep("locang", tau_j=TAU_J_GRID).tolist()
    return out


def _get(summary, m, key, stat, bin=None):
    src = summary["overall"][m] if bin is None else summary["by_bin"][m][bin]
    return src[key][stat]


def check_claims(summary: dict, tables: dict | None = None, n_boot: int = 1000) -> dict:
    """Each of :data:`CLAIMS` as ``{"claim", "holds" (True / False / None: not testable),
    "evidence"}`` from :func:`summarise` output; with the object ``tables`` also the paired
    bootstrap (over images) of the deciding difference: ``difference``, ``ci95`` and
    ``significant`` (the interval excludes 0)."""
    ms = list(summary["overall"])
    out = {}

    def fmt(v):
        return "nan" if v is None or not np.isfinite(v) else f"{v:.3f}"

    def res(key, holds, evidence, pair=None, measure="locang", stat="f1", bin=None):
        c = {"claim": CLAIMS[key], "holds": holds, "evidence": evidence}
        if pair is not None and tables is not None and all(m in tables for m in pair):
            d, lo, hi = paired_bootstrap(tables[pair[0]], tables[pair[1]], measure, stat, n=n_boot, bin=bin)
            c.update(difference=d, ci95=[lo, hi], significant=bool(lo > 0 or hi < 0))
            c["evidence"] += (f"; {pair[0]} - {pair[1]} = {d:+.3f} (95% CI {lo:+.3f} to {hi:+.3f}, "
                              "paired bootstrap over images)")
        out[key] = c

    low = {m: _get(summary, m, "locang", "f1", "low") for m in ms}
    fin = {m: v for m, v in low.items() if np.isfinite(v)}
    pair = None
    if len(fin) >= 2:
        pair = (max(fin, key=fin.get), min(fin, key=fin.get))
    res("low_comparable", (fin[pair[0]] - fin[pair[1]] <= 0.10) if pair else None,
        "low-bin LocAng F1: " + ", ".join(f"{m} {fmt(v)}" for m, v in low.items()), pair, bin="low")
    for key, b in (("ahead_medium", "medium"), ("ahead_heavy", "heavy")):
        v = {m: _get(summary, m, "locang", "f1", b) for m in ms}
        others = {m: x for m, x in v.items() if m != "seethrough" and np.isfinite(x)}
        ok = None if "seethrough" not in v or not others or not np.isfinite(v["seethrough"]) \
            else bool(v["seethrough"] > max(others.values()))
        pair = ("seethrough", max(others, key=others.get)) if ok is not None else None
        res(key, ok, f"{b}-bin LocAng F1: " + ", ".join(f"{m} {fmt(x)}" for m, x in v.items()),
            pair, bin=b)

    def cmp(key, other, stat, sign):
        if "seethrough" not in ms or other not in ms:
            res(key, None, f"{other} or seethrough not run")
            return
        a, b = _get(summary, other, "iou2d", stat), _get(summary, "seethrough", "iou2d", stat)
        ok = None if not (np.isfinite(a) and np.isfinite(b)) else bool((a - b) * sign > 0)
        res(key, ok, f"IoU2D {stat}: {other} {fmt(a)} vs seethrough {fmt(b)}", (other, "seethrough"),
            "iou2d", stat)

    cmp("no_pairwise_recall", "no-pairwise", "recall", +1)
    cmp("no_pairwise_precision", "no-pairwise", "precision", -1)
    cmp("single_iteration_precision", "single-iteration", "precision", +1)
    cmp("single_iteration_recall", "single-iteration", "recall", -1)
    for key, meas in (("best_f1_iou2d", "iou2d"), ("best_f1_locang", "locang")):
        v = {m: _get(summary, m, meas, "f1") for m in ms}
        others = {m: x for m, x in v.items() if m != "seethrough" and np.isfinite(x)}
        ok = None if "seethrough" not in v or not others or not np.isfinite(v["seethrough"]) \
            else bool(v["seethrough"] > max(others.values()))
        pair = ("seethrough", max(others, key=others.get)) if ok is not None else None
        res(key, ok, f"{meas} F1: " + ", ".join(f"{m} {fmt(x)}" for m, x in v.items()), pair, meas)
    return out


def _f(v, nd=3):
    return "–" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def markdown(summary: dict, info: dict) -> str:
    """The report's markdown tables."""
    ms = list(summary["overall"])
    L = [f"# Evaluation: {info.get('n_images')} images of `{info.get('data')}`", "",
         f"Detector for the SeeThrough variants: {info.get('detector')}. tau_J = {info.get('tau_j')}, "
         f"tau_theta = {info.get('tau_theta_deg')} deg; MaxIoU correspondence (result as source "
         "for precision, ground truth as source for recall). Chairs only.", ""]
    L += ["## All chairs", "",
          "| method | IoU3D P | IoU3D R | IoU2D P | IoU2D R | IoU2D F1 | Loc P | Loc R | Loc F1 | "
          "LocAng P | LocAng R | LocAng F1 (95% CI) | AngDiff P (deg) | results | GT | "
          "s/img mean | s/img median | unproven rounds |",
          "|---|" + "---|" * 17]
    for m in ms:
        s = summary["overall"][m]
        ci = summary["ci95_locang_f1"][m]["all"]
        t = info.get("seconds", {}).get(m)
        tmed = info.get("seconds_median", {}).get(m)
        ur = info.get("unproven_rounds", {}).get(m)
        ur = f"{ur['unproven']} / {ur['rounds']}" if ur and ur["rounds"] else "–"  # baselines: no rounds
        L.append(f"| {m} | {_f(s['iou3d']['precision'])} | {_f(s['iou3d']['recall'])} | "
                 f"{_f(s['iou2d']['precision'])} | {_f(s['iou2d']['recall'])} | {_f(s['iou2d']['f1'])} | "
                 f"{_f(s['loc']['precision'])} | {_f(s['loc']['recall'])} | {_f(s['loc']['f1'])} | "
                 f"{_f(s['locang']['precision'])} | {_f(s['locang']['recall'])} | "
                 f"**{_f(s['locang']['f1'])}** ({_f(ci[0], 2)}-{_f(ci[1], 2)}) | "
                 f"{_f(s['angdiff']['precision'], 1)} | {s['n_result']} | {s['n_truth']} | {_f(t, 2)} | "
                 f"{_f(tmed, 2)} | {ur} |")
    L += ["", "## LocAng by occlusion bin (P / R / F1; 95% CI of F1)", "",
          "| method | " + " | ".join(BINS) + " |", "|---|" + "---|" * len(BINS)]
    for m in ms:
        cells = []
        for b in BINS:
            s = summary["by_bin"][m][b]["locang"]
            ci = summary["ci95_locang_f1"][m][b]
            cells.append(f"{_f(s['precision'], 2)} / {_f(s['recall'], 2)} / **{_f(s['f1'], 2)}** "
                         f"({_f(ci[0], 2)}-{_f(ci[1], 2)})")
        L.append(f"| {m} | " + " | ".join(cells) + " |")
    n_gt = {b: summary["by_bin"][ms[0]][b]["n_truth"] for b in BINS} if ms else {}
    L += ["", "Ground-truth chairs per bin: " + ", ".join(f"{b} {n}" for b, n in n_gt.items()), ""]
    held = info.get("held_out_family")
    L += ["## By arrangement family (LocAng P / R / F1)", "",
          f"| method | in-family | held-out family{f' ({held})' if held else ''} |", "|---|---|---|"]
    for m in ms:
        cells = []
        for f in FAMILIES:
            s = summary["by_family"][m][f]
            la = s["locang"]
            cells.append(f"{_f(la['precision'], 2)} / {_f(la['recall'], 2)} / **{_f(la['f1'], 2)}** "
                         f"({s['n_truth']} GT)")
        L.append(f"| {m} | " + " | ".join(cells) + " |")
    L += ["", "## Angle errors of well-placed chairs (ground-truth chairs with a correct location)", "",
          f"| method | located | < {info.get('tau_theta_deg')} deg | to 150 deg | >= 150 deg (turned round) |",
          "|---|---|---|---|---|"]
    for m in ms:
        e = summary["angle_errors"][m]
        L.append(f"| {m} | {e['located_gt']} | {_f(e['below_tau_theta'], 2)} | {_f(e['tau_theta_to_150'], 2)} | "
                 f"{_f(e['from_150'], 2)} |")
    L += ["", "## The paper's claims on this data", "", "| claim | holds | evidence |", "|---|---|---|"]
    for c in summary.get("claims", {}).values():
        h = {True: "yes", False: "**no**", None: "not testable"}[c["holds"]]
        if c["holds"] is not None and c.get("significant") is False:
            h += " (not significant)"
        L.append(f"| {c['claim']} | {h} | {c['evidence']} |")
    L += ["", "s/img: seconds per image (mean and median over the scored images). Unproven "
          "rounds: selection rounds whose solver status is neither OPTIMAL nor EMPTY, of all "
          "rounds."]
    fails = info.get("failed", {})
    if any(fails.values()):
        L += ["", "Failed images (left out of every score; a rerun retries them): " +
              ", ".join(f"{m} {len(v)}" for m, v in fails.items() if v)]
    return "\n".join(L) + "\n"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path, dpi: int = 110) -> Path:
    """Lay out, write (atomically) and close a figure (closing keeps long studies from piling
    up figures)."""
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return path


def plot_measures(summary: dict, path: Path) -> Path:
    """Every measure per method: precision, recall and F1 bars (AngDiff: degrees)."""
    plt = _plt()
    ms = list(summary["overall"])
    fig, axes = plt.subplots(1, len(MEASURES), figsize=(3.2 * len(MEASURES), 3.2))
    stats = ("precision", "recall", "f1")
    w = 0.8 / len(ms)
    for ax, key in zip(axes, MEASURES, strict=True):
        st = stats[:2] if key == "angdiff" else stats
        for i, m in enumerate(ms):
            v = [summary["overall"][m][key][s] for s in st]
            ax.bar(np.arange(len(st)) + (i - (len(ms) - 1) / 2) * w, np.nan_to_num(v), w,
                   color=METHOD_COLOURS.get(m, f"C{i}"), label=m)
        ax.set_xticks(np.arange(len(st)), [s[0].upper() if s != "f1" else "F1" for s in st])
        ax.set_title(_LABEL[key], fontsize=9)
        if key != "angdiff":
            ax.set_ylim(0, 1)
        ax.grid(axis="y", lw=0.3)
    axes[0].legend(fontsize=7, loc="lower left")
    return _save(plt, fig, path)


def plot_occlusion(summary: dict, path: Path) -> Path:
    """LocAng F1 (with 95 % bootstrap intervals) and recall per occlusion bin."""
    plt = _plt()
    ms = list(summary["overall"])
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    x = np.arange(len(BINS))
    for i, m in enumerate(ms):
        c = METHOD_COLOURS.get(m, f"C{i}")
        f = np.array([summary["by_bin"][m][b]["locang"]["f1"] for b in BINS], float)
        ci = np.array([summary["ci95_locang_f1"][m][b] for b in BINS], float)
        off = (i - (len(ms) - 1) / 2) * 0.06
        axes[0].errorbar(x + off, f, yerr=np.abs(np.stack([f - ci[:, 0], ci[:, 1] - f])),
                         color=c, marker="o", capsize=3, label=m)
        r = [summary["by_bin"][m][b]["locang"]["recall"] for b in BINS]
        axes[1].plot(x + off, r, color=c, marker="s", label=m)
    for ax, t in zip(axes, ("LocAng F1 by occlusion bin (95% CI)", "LocAng recall by occlusion bin"),
                     strict=True):
        ax.set_xticks(x, BINS)
        ax.set_ylim(0, 1)
        ax.set_title(t, fontsize=9)
        ax.grid(lw=0.3)
    axes[0].legend(fontsize=7)
    return _save(plt, fig, path)


def plot_thresholds(summary: dict, path: Path) -> Path:
    """LocAng F1 against tau_theta (tau_J fixed) and against tau_J (tau_theta fixed)."""
    plt = _plt()
    ms = list(summary["overall"])
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for key, ax, lab in (("tau_theta_deg", axes[0], "tau_theta (deg), tau_J = 0.25"),
                         ("tau_j", axes[1], "tau_J, tau_theta = 30 deg")):
        sw = summary["sweeps"][key]
        for i, m in enumerate(ms):
            ax.plot(sw["values"], sw[m], color=METHOD_COLOURS.get(m, f"C{i}"), marker=".", label=m)
        ax.set_xlabel(lab, fontsize=8)
        ax.set_ylabel("LocAng F1", fontsize=8)
        ax.set_ylim(0, 1)
        ax.grid(lw=0.3)
    axes[0].legend(fontsize=7)
    return _save(plt, fig, path)


def plot_gallery(data: str | Path, study_out: str | Path, stems: Sequence[str],
                 methods: Sequence[str], path: Path, dirs: dict | None = None) -> Path:
    """One row per image: the image with every method's projected 3D boxes, then one top view per
    method (its objects coloured, the ground truth in grey)."""
    from matplotlib.patches import Polygon

    plt = _plt()
    data, study_out = Path(data), Path(study_out)
    n, k = len(stems), len(methods)
    fig, axes = plt.subplots(n, k + 1, figsize=(2.6 * (k + 1), 2.3 * n), squeeze=False)
    edges = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    for r, s in enumerate(stems):
        ann = load_annotation(data / "annotations" / f"{s}.json")
        cam = ann.camera
        chairs = Scene(ann.scene.of_class("chair"))
        gt = SceneObjects.from_scene(chairs)
        ax = axes[r, 0]
        ax.imshow(load_image(data / "images" / f"{s}.png"))
        ax.set_xlim(-0.5, cam.width - 0.5)
        ax.set_ylim(cam.height - 0.5, -0.5)
        bins = [a.occlusion_bin for a in ann.for_class("chair")]
        counts = ", ".join(f"{bins.count(b)} {b}" for b in BINS if bins.count(b))
        ax.set_title(f"{s} {ann.scene.layout}: {counts}", fontsize=6)
        mks = {}
        for m in methods:
            p = (Path(dirs[m]) if dirs else study_out / "cache" / m) / f"{s}.json"
            mks[m] = SceneMockup.load(p) if p.is_file() else None
        for m, mk in mks.items():
            if m != methods[0] or mk is None or not len(mk):  # the image shows the first method
                continue
            uv = cam.project(box_corners_3d(mk.boxes))
            for q in uv:
                for a, b in edges:
                    ax.plot(q[[a, b], 0], q[[a, b], 1], color=METHOD_COLOURS.get(m, "k"), lw=0.6)
        ax.axis("off")
        lo = np.array([np.inf, np.inf])
        hi = -lo
        for mk in [None] + list(mks.values()):
            b = gt.boxes if mk is None else mk.boxes
            if len(b):
                c = box_corners_xz(b).reshape(-1, 2)
                lo, hi = np.minimum(lo, c.min(0)), np.maximum(hi, c.max(0))
        C = cam.center[[0, 2]]
        lo, hi = np.minimum(lo, C) - 0.4, np.maximum(hi, C) + 0.4
        ctr, rad = (lo + hi) / 2, max(hi - lo) / 2
        for j, m in enumerate(methods):
            ax = axes[r, j + 1]
            for boxes, yaws, col, alpha in [(gt.boxes, gt.yaw, "#9a9a9a", 0.4)] + (
                    [(mks[m].boxes, mks[m].poses[:, 2], METHOD_COLOURS.get(m, "k"), 0.3)]
                    if mks[m] is not None and len(mks[m]) else []):
                if not len(boxes):
                    continue
                for c, y, b in zip(box_corners_xz(boxes), yaws, boxes, strict=True):
                    ax.add_patch(Polygon(c, closed=True, facecolor=col, edgecolor=col, alpha=alpha))
                    f = front_direction(y)
                    rr = max(b[2], b[3]) * 1.2
                    ax.plot([b[0], b[0] + f[0] * rr], [b[1], b[1] + f[2] * rr], color=col, lw=0.8)
            ax.plot([C[0]], [C[1]], "k^", ms=4)
            ax.set_xlim(ctr[0] + rad, ctr[0] - rad)  # +x to the left, as seen from above
            ax.set_ylim(ctr[1] - rad, ctr[1] + rad)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(m, fontsize=8, color=METHOD_COLOURS.get(m, "k"))
    return _save(plt, fig, path, 100)


def gallery_stems(tables: dict, stems: Sequence[str], n: int = 6, seed: int = 0) -> list[str]:
    """Gallery images: the most occluded ground truth first (heavy chairs), spread over the split."""
    tb = next(iter(tables.values()))
    a = tb.arrays()
    g = a["side"] == "gt"
    heavy = np.bincount(a["image"][g & (a["bin"] == "heavy")], minlength=len(stems))
    medium = np.bincount(a["image"][g & (a["bin"] == "medium")], minlength=len(stems))
    rng = np.random.default_rng(seed)
    order = np.lexsort((rng.random(len(stems)), -(heavy + 0.5 * medium)))
    top = list(order[: max(n - 2, 1)])
    rest = [i for i in rng.permutation(len(stems)) if i not in top][: n - len(top)]
    return [stems[i] for i in top + rest]


def write_report(data: str | Path, study_out: str | Path, report_dir: str | Path,
                 methods: Sequence[str], info: dict | None = None, gallery: int = 6,
                 tau_j: float = TAU_J, tau_theta_deg: float = TAU_THETA_DEG,
                 progress: bool = False, dirs: dict | None = None) -> dict:
    """Score the study's cache and write the report (see the module docstring); returns
    the ``metrics.json`` content. ``dirs``: method -> cache folder (``Study.dirs``; default:
    the one under ``study_out`` made on this dataset). Every file is written atomically."""
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    ev = evaluate_study(data, study_out, methods, progress=progress, dirs=dirs)
    if not ev["stems"]:
        raise ValueError(f"{study_out}: no image has a result of every method {list(methods)}")
    summary = summarise(ev["tables"], tau_j, tau_theta_deg)
    summary["claims"] = check_claims(summary, ev["tables"])
    held = ev["held_out_family"]
    fam = {f: sum((_family(lay, held) == f)
                  for lay in ev["layouts"].values()) for f in FAMILIES}
    info = dict(info or {})
    recs = {}
    for m in methods:
        rp = Path(ev["dirs"][m]) / "method.json"
        if rp.is_file():
            recs[m] = json.loads(rp.read_text())
    if recs.get("seethrough", {}).get("config"):
        # what the cached results were made with, not the caller's current defaults
        info["config"] = recs["seethrough"]["config"]
        info["detector"] = recs["seethrough"].get("detector", info.get("detector"))
    info.update({"cache_records": recs, "data": str(data), "n_images": len(ev["stems"]), "tau_j": tau_j,
                 "tau_theta_deg": tau_theta_deg, "images_per_family": fam,
                 "held_out_family": held,
                 "seconds": {m: float(np.nanmean(v)) if v else None for m, v in ev["seconds"].items()},
                 "seconds_median": {m: float(np.nanmedian(v)) if v else None
                                    for m, v in ev["seconds"].items()},
                 "unproven_rounds": ev["rounds"],
                 "failed": {m: v for m, v in ev["failed"].items()},
                 "errors": ev["errors"],
                 "stale_left_out": {m: len(v) for m, v in ev["stale"].items()}})
    doc = {"schema": "seethrough.evaluation", "version": 1, "info": info, **summary}
    write_text(report_dir / "metrics.json", json.dumps(_clean(doc), indent=1) + "\n")
    write_text(report_dir / "table.md", markdown(summary, info))
    plot_measures(summary, report_dir / "measures.png")
    plot_occlusion(summary, report_dir / "occlusion.png")
    plot_thresholds(summary, report_dir / "thresholds.png")
    if gallery:
        plot_gallery(data, study_out, gallery_stems(ev["tables"], ev["stems"], gallery), methods,
                     report_dir / "gallery.png", dirs=ev["dirs"])
    return doc
