"""Scene-prior configurations on cached candidates (issue 20, item 1): the comparison table.

Every configuration selects among the SAME candidates of an image (``prior_cache.py``; stage
(iii) alone). Measures: LocAng precision / recall / F1 over all chairs, per occlusion bin
(``synth.occlusion``) and per layout family (MaxIoU correspondence, tau_J = 0.25, tau_theta = 30
deg); the difference in LocAng F1 of each configuration against the reference (the first, or
``--ref``), with a 95% paired bootstrap interval over images (2000 resamples, seed 0).

Configurations: ``--set NAME:KEY=VALUE`` (JSON value, repeatable; the base is the shipped
default config, ``--base paper`` the paper's, ``InferenceConfig.paper()``) and ``--prior
NAME:PATH`` (a chair-chair ``seethrough.pair_prior`` for that configuration; default the shipped
one). ``no_pairwise`` is the base with ``pairwise: false`` (every pairwise scene term removed:
pair factors, context unaries, the max-mixture refit; the hard exclusions stay).

Example::

    python benchmarks/prior_study.py --cache /work/scratch/h20prior/cache_val \\
        --set paper:pair_floor=0 --set floor1:pair_floor=1 --set no_pairwise:pairwise=false
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import occlusion_aware  # noqa: E402
from prior_cache import load_cached  # noqa: E402

BINS = occlusion_aware.BINS
_rows = occlusion_aware._rows  # the same LocAng counting as the other stage-(iii) studies
f1 = occlusion_aware._f1


def pipeline(prior_path: str | None = None, detector: str = "simulated"):
    """A chair-only ``SeeThrough`` whose chair-chair prior (pair factors, context and the
    max-mixture refit alike) is the file at ``prior_path`` (None: the shipped one); the
    detector only gives the maps' sigma (the maps are cached)."""
    import dataclasses

    from seethrough_pgm.inference.config import InferenceConfig
    from seethrough_pgm.objects import ObjectClass
    from seethrough_pgm.objects.prior import PairPrior
    from seethrough_pgm.pipeline import SeeThrough

    obj = ObjectClass.load("chair")
    if prior_path is not None:
        obj = dataclasses.replace(obj, pair_priors={"chair": PairPrior.load(prior_path)})
    if detector == "simulated":
        from seethrough_pgm.keypoints import SimulatedDetector

        det = SimulatedDetector(seed=1)
    else:
        from seethrough_pgm.keypoints import KeypointDetector

        det = KeypointDetector.load_default()
    return SeeThrough([obj], detector=det, config=InferenceConfig.load_default())


def counts(records, st, cfg) -> tuple[np.ndarray, float]:
    """Per-image LocAng counts ``[images, 4 bins, 4]`` of one configuration, and s/image."""
    from seethrough_pgm.evaluation import Accumulator
    from seethrough_pgm.synth.occlusion import occlusion_bins, occlusion_of_boxes
    from seethrough_pgm.world.visualize import box_corners_3d

    out, t = [], 0.0
    for rec in records:
        t0 = time.perf_counter()
        m = st.select(rec["stage"], rec["camera"], config=cfg)
        t += time.perf_counter() - t0
        res = m.scene_objects()
        pb = occlusion_bins(occlusion_of_boxes(rec["camera"], box_corners_3d(res.boxes), rec["all_corners"])) \
            if len(res) else []
        one = Accumulator()
        one.add(res, rec["gt"], truth_bins=rec["gt_bins"], result_bins=pb)
        out.append([_rows(one, b) for b in BINS])
    return np.asarray(out, float).reshape(len(records), len(BINS), 4), t / max(len(records), 1)


def boot_diff(a: np.ndarray, b: np.ndarray, idx: np.ndarray) -> tuple[float, float, float]:
    """F1(a) - F1(b) on pooled counts ``[images, 4]``, and its bootstrap 95% interval."""
    d = float(f1(a.sum(0)) - f1(b.sum(0)))
    db = f1(a[idx].sum(1)) - f1(b[idx].sum(1))
    lo, hi = np.percentile(db, [2.5, 97.5])
    return d, float(lo), float(hi)


def table(names, arr, families, ref, title, n_boot=2000) -> tuple[list[str], dict]:
    """Markdown lines and a JSON dict: every configuration, every bin and family."""
    rng = np.random.default_rng(0)
    fam_names = sorted(set(families))
    groups = [(b or "all", None, bi) for bi, b in enumerate(BINS)] + [(f"family {f}", f, 0) for f in fam_names]
    lines = [title, "", "| config | group | images | GT | results | LocAng P | LocAng R | LocAng F1 | "
             f"dF1 vs {ref} (95% paired bootstrap) |", "|---|---|---|---|---|---|---|---|---|"]
    res: dict = {}
    fam = np.asarray(families)
    for name in names:
        res[name] = {}
        for label, f, bi in groups:
            sel = np.flatnonzero(fam == f) if f is not None else np.arange(len(fam))
            a, r = arr[name][sel, bi], arr[ref][sel, bi]
            idx = rng.integers(0, len(sel), size=(n_boot, len(sel)))
            d, lo, hi = boot_diff(a, r, idx)
            c = a.sum(0)
            p = c[0] / c[1] if c[1] else 0.0
            rc = c[2] / c[3] if c[3] else 0.0
            res[name][label] = {"images": int(len(sel)), "n_truth": int(c[3]), "n_result": int(c[1]),
                                "precision": float(p), "recall": float(rc), "f1": float(f1(c)),
                                "d_f1": d, "d_f1_ci95": [lo, hi]}
            lines.append(f"| {name} | {label} | {len(sel)} | {int(c[3])} | {int(c[1])} | {p:.3f} | "
                         f"{rc:.3f} | {float(f1(c)):.3f} | {d:+.3f} ({lo:+.3f}, {hi:+.3f}) |")
    return lines, res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, required=True, help="a prior_cache.py folder")
    ap.add_argument("--limit", type=int, help="first N cached images")
    ap.add_argument("--family", help="only the cached images of these layout families (comma-separated)")
    ap.add_argument("--base", choices=("default", "paper"), default="default")
    ap.add_argument("--set", action="append", default=[], metavar="NAME:KEY=VALUE")
    ap.add_argument("--prior", action="append", default=[], metavar="NAME:PATH")
    ap.add_argument("--ref", help="reference configuration (default: the first)")
    ap.add_argument("--out", type=Path, help="write OUT.json and OUT.md")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from seethrough_pgm.inference.config import InferenceConfig

    records = load_cached(args.cache)
    if args.family:
        records = [r for r in records if r["family"] in args.family.split(",")]
    records = records[: args.limit]
    base = InferenceConfig.paper() if args.base == "paper" else InferenceConfig.load_default()
    configs: dict[str, dict] = {}
    for s in args.set:
        name, kv = s.split(":", 1)
        k, v = kv.split("=", 1)
        configs.setdefault(name, {})[k] = json.loads(v)
    priors = dict(p.split(":", 1) for p in args.prior)
    for name in priors:
        configs.setdefault(name, {})
    if not configs:
        configs = {"default": {}}
    ref = args.ref or next(iter(configs))
    pipes: dict = {}
    arr, secs = {}, {}
    for name, ch in configs.items():
        pp = priors.get(name)
        if pp not in pipes:
            pipes[pp] = pipeline(pp, json.loads((args.cache / "index.json").read_text())["detector"])
        arr[name], secs[name] = counts(records, pipes[pp], base.replace(**ch))
        print(f"{name}: F1 {float(f1(arr[name][:, 0].sum(0))):.3f} heavy {float(f1(arr[name][:, 3].sum(0))):.3f} "
              f"({secs[name]:.2f} s/img)", file=sys.stderr, flush=True)
    cmd = "python benchmarks/prior_study.py " + " ".join(argv if argv is not None else sys.argv[1:])
    fams = [r["family"] for r in records]
    title = f"# {len(records)} cached images of `{args.cache}`; base config `{args.base}`; same candidates for every configuration"
    lines, res = table(list(configs), arr, fams, ref, title)
    lines[1:1] = ["", f"`{cmd}`"]
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        out = {"command": cmd, "cache": str(args.cache), "images": len(records), "base": base.to_dict(),
               "configs": configs, "priors": priors, "select_s_per_image": secs, "results": res,
               "per_image_counts": {k: v.tolist() for k, v in arr.items()},
               "stems": [r["stem"] for r in records], "families": fams}
        args.out.with_suffix(".json").write_text(json.dumps(out, indent=1) + "\n")
        args.out.with_suffix(".md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
