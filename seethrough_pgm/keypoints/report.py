"""Evaluation report of a keypoint detector: synthetic test split, real-photo transfer, figures.

Usage::

    python -m seethrough_pgm.keypoints.report --test DIR [--weights PATH] [--real DIR]
        [--json OUT.json] [--figures docs/figures]

``--test`` is a ``seethrough synth`` dataset folder (the test split); ``--real`` a folder of
``sunrgbd_*`` photos with ``detections.json`` (``../shared/data/real``). The figures are a
grid of test renders (ground truth | peaks | heatmaps) and the photos with heatmap overlays.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from PIL import Image

from .data import FLAG_OCCLUDED, FLAG_VISIBLE, load_keypoint_data
from .detector import KeypointDetector, load_image
from .evaluate import format_metrics
from .train import evaluate_model

__all__ = [
    "evaluate_split",
    "transfer_check",
    "figure_synthetic",
    "figure_real",
    "markdown",
    "main",
]

THRESHOLDS = (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6)


def evaluate_split(det: KeypointDetector, folder, cache_dir=None, thresholds=THRESHOLDS) -> dict:
    """Metrics of ``det`` on a dataset folder at several thresholds (see ``evaluate``)."""
    data = load_keypoint_data(folder, det.config, cache_dir, progress=False)
    th = tuple(sorted(set(thresholds) | {round(det.threshold, 2)}))
    m = evaluate_model(det.model, data, th, det.nms_radius)
    m["n_images"] = len(data)
    m["shipped_threshold"] = det.threshold
    return m


def _class_maps(det: KeypointDetector, img, cls: str | None = None):
    """Heatmaps of one class (default: the detector's first) and their peaks."""
    cls = cls or det.classes[0]
    hm = det.heatmaps(img)
    if hm.classes:
        hm = hm.select(cls=cls)
    return hm, det.peaks(hm)


def _real_dirs(real) -> list[Path]:
    return sorted(p for p in Path(real).iterdir() if (p / "detections.json").is_file())


def _transfer_counts(allp: np.ndarray, chairs: np.ndarray) -> dict:
    inside = (
        (allp[:, None, 0] >= chairs[None, :, 0])
        & (allp[:, None, 0] <= chairs[None, :, 2])
        & (allp[:, None, 1] >= chairs[None, :, 1])
        & (allp[:, None, 1] <= chairs[None, :, 3])
    )
    return {
        "boxed_chairs": int(len(chairs)),
        "chairs_with_response": int(inside.any(0).sum()) if len(chairs) else 0,
        "responses": int(len(allp)),
        "responses_outside_chairs": int((~inside.any(1)).sum()) if len(chairs) else len(allp),
    }


def transfer_check(
    det: KeypointDetector, real, threshold: float | None = None, sweep=(0.2, 0.3, 0.4, 0.5, 0.6)
) -> dict:
    """Per photo: boxed chairs with a response inside their box, responses outside any chair.

    Responses are the peaks of the detector's first class (chairs) at ``threshold`` (default:
    the shipped one); ``"sweep"`` gives the same counts at other thresholds.
    """
    thr = det.threshold if threshold is None else float(threshold)
    lo = min([thr, *sweep])
    out = {}
    for d in _real_dirs(real):
        img = load_image(d / "img.jpg")
        boxes = json.loads((d / "detections.json").read_text())
        chairs = np.array([b["bbox"] for b in boxes if b["class"] == "chair"], float).reshape(-1, 4)
        hm, _ = _class_maps(det, img)
        pk = det.peaks(hm, lo)
        allp = np.concatenate([p for p in pk if len(p)] or [np.zeros((0, 3))])
        rec = _transfer_counts(allp[allp[:, 2] > thr], chairs)
        rec["threshold"] = thr
        rec["sweep"] = {
            f"{t:.2f}": {
                k: v
                for k, v in _transfer_counts(allp[allp[:, 2] > t], chairs).items()
                if k != "boxed_chairs"
            }
            for t in sweep
        }
        out[d.name] = rec
    return out


_COLOURS = (
    np.array(
        [
            [230, 25, 75],
            [60, 180, 75],
            [255, 225, 25],
            [0, 130, 200],
            [245, 130, 48],
            [145, 30, 180],
            [70, 240, 240],
            [240, 50, 230],
            [210, 245, 60],
            [250, 190, 212],
            [0, 128, 128],
            [170, 110, 40],
        ]
    )
    / 255.0
)


def _heat_overlay(img: np.ndarray, hm) -> np.ndarray:
    """Image darkened to grey, with each channel's map in its colour (max over channels)."""
    H, W = img.shape[:2]
    C = hm.maps.shape[0]
    # maps -> image grid through the stored transform
    ys, xs = np.mgrid[0:H, 0:W]
    xy = np.stack([xs, ys], -1).reshape(-1, 1, 2).repeat(C, 1)
    vals = hm.sample(xy).reshape(H, W, C)
    col = _COLOURS[np.arange(C) % len(_COLOURS)]
    best = vals.argmax(-1)
    # colour only where a map is clearly on (weak background responses stay grey)
    v = np.clip((vals.max(-1, keepdims=True) - 0.1) / 0.5, 0, 1)
    base = img.astype(float).mean(-1, keepdims=True) / 255 * 0.6
    out = base * (1 - v) + col[best] * v
    return np.clip(out, 0, 1)


def figure_synthetic(det: KeypointDetector, folder, out_png, n: int = 4, cache_dir=None) -> None:
    """Test renders: ground truth (o visible, x occluded) | predicted peaks | heatmaps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = load_keypoint_data(folder, det.config, cache_dir, progress=False)
    # images with the most occluded keypoints first: where the point of the paper shows
    # a spread of occlusion: images ranked by occluded keypoints, taken at quantiles
    occl = (data.flags == FLAG_OCCLUDED).sum((1, 2)) + 0.01 * (data.flags == FLAG_VISIBLE).sum(
        (1, 2)
    )
    order = np.argsort(-occl, kind="stable")
    idx = order[(np.linspace(0.05, 0.6, n) * (len(order) - 1)).astype(int)]
    first = det.classes[0]
    sl = det.model.channel_slice(first)
    names = det.channels[sl]
    C = len(names)
    fig, axes = plt.subplots(len(idx), 3, figsize=(12, 3.0 * len(idx)), squeeze=False)
    root = Path(folder)
    for row, i in enumerate(idx):
        img = np.asarray(
            Image.open(root / "images" / f"{data.names[i].split('/')[-1]}.png").convert("RGB")
        )
        hm, pk = _class_maps(det, img)
        r = float(data.ratio[i])
        pts = (data.points[i] + 0.5) / r - 0.5
        for ax in axes[row]:
            ax.imshow(img)
            ax.set_axis_off()
        for c in range(C):
            col = _COLOURS[c % len(_COLOURS)]
            v = data.flags[i, :, sl.start + c] == FLAG_VISIBLE
            o = data.flags[i, :, sl.start + c] == FLAG_OCCLUDED
            axes[row, 0].scatter(
                pts[v, sl.start + c, 0],
                pts[v, sl.start + c, 1],
                s=22,
                facecolors="none",
                edgecolors=[col],
                linewidths=1.5,
            )
            axes[row, 0].scatter(
                pts[o, sl.start + c, 0], pts[o, sl.start + c, 1], s=22, marker="x", c=[col]
            )
            if len(pk[c]):
                axes[row, 1].scatter(
                    pk[c][:, 0],
                    pk[c][:, 1],
                    s=10 + 30 * pk[c][:, 2],
                    c=[col],
                    edgecolors="k",
                    linewidths=0.5,
                )
        axes[row, 2].imshow(_heat_overlay(img, hm))
        if row == 0:
            axes[row, 0].set_title("ground truth (o visible, x occluded)")
            axes[row, 1].set_title(f"peaks (threshold {det.threshold:.2f})")
            axes[row, 2].set_title("heatmaps (colour = keypoint)")
    handles = [
        plt.Line2D([], [], marker="o", ls="", color=_COLOURS[c % 12], label=name)
        for c, name in enumerate(names)
    ]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    Path(out_png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=80)
    plt.close(fig)


def figure_real(det: KeypointDetector, real, out_png, transfer: dict | None = None) -> None:
    """The real photos with heatmap overlays, chair boxes (white) and peaks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dirs = _real_dirs(real)
    fig, axes = plt.subplots(len(dirs), 2, figsize=(12, 3.6 * len(dirs)), squeeze=False)
    for row, d in enumerate(dirs):
        img = load_image(d / "img.jpg")
        hm, pk = _class_maps(det, img)
        boxes = json.loads((d / "detections.json").read_text())
        axes[row, 0].imshow(img)
        axes[row, 1].imshow(_heat_overlay(img, hm))
        for ax in axes[row]:
            ax.set_axis_off()
            for b in boxes:
                x0, y0, x1, y1 = b["bbox"]
                chair = b["class"] == "chair"
                ax.add_patch(
                    plt.Rectangle(
                        (x0, y0),
                        x1 - x0,
                        y1 - y0,
                        fill=False,
                        ec="w" if chair else "0.5",
                        lw=1.5 if chair else 0.8,
                        ls="-" if chair else "--",
                    )
                )
        for c, p in enumerate(pk):
            if len(p):
                axes[row, 0].scatter(
                    p[:, 0],
                    p[:, 1],
                    s=12 + 30 * p[:, 2],
                    c=[_COLOURS[c % 12]],
                    edgecolors="k",
                    linewidths=0.5,
                )
        t = (transfer or {}).get(d.name)
        title = d.name
        if t:
            title += (
                f": {t['chairs_with_response']}/{t['boxed_chairs']} boxed chairs with a "
                f"response, {t['responses_outside_chairs']} responses outside chairs"
            )
        axes[row, 0].set_title(title, fontsize=9, loc="left")
    fig.tight_layout()
    Path(out_png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=70)
    plt.close(fig)


def markdown(res: dict) -> str:
    """Markdown tables of a report (as written by ``--json``)."""

    def f(v):
        return "-" if v is None else f"{v:.3f}"

    lines = []
    t = res.get("test")
    if t:
        head = next(k for k in t if isinstance(t[k], dict) and "by_keypoint" in t[k])
        row = t[head]
        lines += [
            f"Synthetic test split ({t['n_images']} images), {head} keypoints, threshold "
            f"{t['threshold']:.2f}, tolerance {100 * t['tol_frac']:.0f}% of the image width:",
            "",
            "| | recall visible | recall occluded | precision | n visible | n occluded |",
            "|---|---|---|---|---|---|",
            f"| all | {f(row['recall_visible'])} | {f(row['recall_occluded'])} | "
            f"{f(row['precision'])} | {row['n_visible']} | {row['n_occluded']} |",
        ]
        for name, r in row["by_keypoint"].items():
            lines.append(
                f"| {name} | {f(r['recall_visible'])} | {f(r['recall_occluded'])} | "
                f"{f(r['precision'])} | {r['n_visible']} | {r['n_occluded']} |"
            )
        for name, r in row["by_bin"].items():
            lines.append(
                f"| occlusion {name} | {f(r['recall_visible'])} | {f(r['recall_occluded'])} | "
                f"| {r['n_visible']} | {r['n_occluded']} |"
            )
        for c, r in t.get("classes", {}).items():
            if c != head:
                lines.append(
                    f"| class {c} | {f(r['recall_visible'])} | {f(r['recall_occluded'])} | "
                    f"{f(r['precision'])} | {r['n_visible']} | {r['n_occluded']} |"
                )
        lines += [
            "",
            "| threshold | recall visible | recall occluded | precision | peaks |",
            "|---|---|---|---|---|",
        ]
        for th, r in t["by_threshold"].items():
            lines.append(
                f"| {th} | {f(r['recall_visible'])} | {f(r['recall_occluded'])} | "
                f"{f(r['precision'])} | {r['n_peaks']} |"
            )
    real = res.get("real")
    if real:
        lines += [
            "",
            "| photo | boxed chairs | with a response inside | responses | outside any chair |",
            "|---|---|---|---|---|",
        ]
        for k, v in real.items():
            lines.append(
                f"| {k} | {v['boxed_chairs']} | {v['chairs_with_response']} | "
                f"{v['responses']} | {v['responses_outside_chairs']} |"
            )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="keypoint detector evaluation report")
    ap.add_argument("--weights", help="weights (default: shipped)")
    ap.add_argument("--test", help="synthetic test dataset folder")
    ap.add_argument("--real", help="folder of sunrgbd_* photos")
    ap.add_argument("--json", help="write the figures (numbers) here")
    ap.add_argument("--figures", help="folder for the PNG figures")
    ap.add_argument("--cache", help="dataset cache folder")
    ap.add_argument("--markdown", help="print the tables of an existing report JSON and exit")
    args = ap.parse_args(argv)
    if args.markdown:
        print(markdown(json.loads(Path(args.markdown).read_text())))
        return 0
    det = KeypointDetector.load(args.weights) if args.weights else KeypointDetector.load_default()
    res: dict = {"weights": args.weights or "shipped", "threshold": det.threshold}
    if args.test:
        m = evaluate_split(det, args.test, args.cache)
        row = m["by_threshold"][f"{det.threshold:.2f}"]
        res["test"] = {
            "data": str(args.test),
            "n_images": m["n_images"],
            "tol_frac": m["tol_frac"],
            "threshold": det.threshold,
            "chair" if det.classes[0] == "chair" else det.classes[0]: row,
            "classes": {
                c: {
                    k: v
                    for k, v in cm["by_threshold"][f"{det.threshold:.2f}"].items()
                    if k != "by_keypoint"
                }
                for c, cm in m.get("classes", {}).items()
            },
            "by_threshold": {
                t: {k: r[k] for k in ("recall_visible", "recall_occluded", "precision", "n_peaks")}
                for t, r in m["by_threshold"].items()
            },
        }
        manifest = Path(args.test) / "manifest.json"
        if manifest.is_file():
            man = json.loads(manifest.read_text())
            res["test"]["data_seed"] = {
                k: man.get(k) for k in ("seed", "split", "n", "generator_version")
            }
        print(f"test ({m['n_images']} images) @ {det.threshold:.2f}: {format_metrics(row)}")
        for name, r in row["by_bin"].items():
            print(
                f"  bin {name:7s} visible {r['recall_visible']} (n={r['n_visible']}), "
                f"occluded {r['recall_occluded']} (n={r['n_occluded']})"
            )
        for cls, cm in m.get("classes", {}).items():
            r = cm["by_threshold"][f"{det.threshold:.2f}"]
            print(f"  class {cls}: {format_metrics(r)}")
        if args.figures:
            figure_synthetic(
                det, args.test, Path(args.figures) / "keypoints_synthetic.png", cache_dir=args.cache
            )
    if args.real:
        t = transfer_check(det, args.real)
        res["real"] = t
        for k, v in t.items():
            print(f"{k}: " + str({a: b for a, b in v.items() if a != "sweep"}))
        if args.figures:
            figure_real(det, args.real, Path(args.figures) / "keypoints_real.png", t)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
