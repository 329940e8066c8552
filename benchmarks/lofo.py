"""Leave-one-family-out validation of the scene prior (issue 20, item 1).

For every layout family F: the chair-chair prior is fitted on layouts of all families but F
(``--folds DIR``: ``chair-chair.no-F.json`` from ``seethrough fit-prior --families ...``; for
the held-out family, which no training layout contains, the shipped prior). The configuration
is chosen among ``--grid`` candidates on val images only, never F's: by the macro-averaged
LocAng F1 over the val families G != F, each G scored with the prior fitted without G (the
same leave-one-family-out question asked of val, so the choice rewards a prior that carries
to families it has not seen). Then, on the test images of family F, the full method (the chosen
configuration, the fold's prior) is scored against no-pairwise (the same configuration with
``pairwise: false``: every pairwise scene term removed, the hard exclusions kept) and against
the paper's configuration (``InferenceConfig.paper()``) with the fold's prior. Candidates come
from ``prior_cache.py`` (the same candidates for every configuration). LocAng F1 differences
carry a 95% paired bootstrap interval over the family's test images (2000 resamples, seed 0).

Example::

    python benchmarks/lofo.py --val /work/scratch/h20prior/cache_val \\
        --test /work/scratch/h20prior/cache_test --folds benchmarks/results/prior_v2/folds \\
        --grid '{"paper": {"pair_floor": 0.0}, "floor": {"pair_floor": 1.0}}' \\
        --out benchmarks/results/prior_v2/lofo
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from prior_cache import load_cached  # noqa: E402
from prior_study import boot_diff, counts, f1, pipeline  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--val", type=Path, required=True, help="prior_cache.py folder of val images")
    ap.add_argument("--test", type=Path, required=True, help="prior_cache.py folder of test images")
    ap.add_argument("--folds", type=Path, required=True, help="folder of chair-chair.no-<family>.json")
    ap.add_argument("--grid", required=True, help="JSON {name: config changes}: the candidates of the tuning")
    ap.add_argument("--families", help="comma-separated families (default: every family of the test images)")
    ap.add_argument("--val-scores", type=Path,
                    help="JSON {val family: {config: F1}} of an earlier run's val part (same grid), reused")
    ap.add_argument("--paper-families",
                    help="comma-separated families to score the paper's configuration on (default: all)")
    ap.add_argument("--out", type=Path, help="write OUT.json and OUT.md")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from seethrough_pgm.inference.config import InferenceConfig
    from seethrough_pgm.synth.scenes import FAMILIES, HELD_OUT_FAMILY

    grid = json.loads(args.grid)
    base = InferenceConfig.load_default()
    val, test = load_cached(args.val), load_cached(args.test)
    fams = args.families.split(",") if args.families else [f for f in FAMILIES if any(r["family"] == f for r in test)]
    detector = json.loads((args.test / "index.json").read_text())["detector"]
    rng = np.random.default_rng(0)
    out = {"grid": grid, "base": base.to_dict(), "folds": {}, "val_lofo_f1": {}}
    cmd = "python benchmarks/lofo.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = ["# Leave-one-family-out: full method (fold prior, configuration tuned on val without the "
             "family) against no-pairwise, on the family's test images", "", f"`{cmd}`", ""]
    # val, leave-one-family-out: F1 of every grid configuration on each val family G, prior without G
    vf = sorted({r["family"] for r in val})
    pipes = {}
    if args.val_scores:
        out["val_lofo_f1"] = json.loads(args.val_scores.read_text())
        if sorted(out["val_lofo_f1"]) != vf or any(set(grid) - set(v) for v in out["val_lofo_f1"].values()):
            raise SystemExit(f"--val-scores must hold every val family {vf} and grid configuration")
    for g in ([] if args.val_scores else vf):
        pipes[g] = pipeline(str(args.folds / f"chair-chair.no-{g}.json"), detector)
        v = [r for r in val if r["family"] == g]
        out["val_lofo_f1"][g] = {}
        for name, ch in grid.items():
            c, _ = counts(v, pipes[g], base.replace(**ch))
            out["val_lofo_f1"][g][name] = float(f1(c[:, 0].sum(0)))
        c, _ = counts(v, pipes[g], base.replace(pairwise=False))
        out["val_lofo_f1"][g]["no_pairwise"] = float(f1(c[:, 0].sum(0)))
        print(f"val {g}: {out['val_lofo_f1'][g]}", file=sys.stderr, flush=True)
    lines += ["Val, leave-one-family-out (LocAng F1 on the val images of G, prior fitted without G):", "",
              "| val family G | " + " | ".join([*grid, "no_pairwise"]) + " |",
              "|---|" + "---|" * (len(grid) + 1)]
    for g in vf:
        lines.append(f"| {g} | " + " | ".join(f"{out['val_lofo_f1'][g][k]:.3f}" for k in [*grid, "no_pairwise"]) + " |")
    lines += ["", "Test, leave-one-family-out:", "",
              "| left-out family | prior | chosen config | val macro F1 (tuning) | test images | GT | "
              "full P / R / F1 | no-pairwise P / R / F1 | paper F1 | full - no-pairwise (95% CI) | "
              "full - paper (95% CI) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for fam in fams:
        prior = None if fam == HELD_OUT_FAMILY else str(args.folds / f"chair-chair.no-{fam}.json")
        st = pipeline(prior, detector)
        others = [g for g in vf if g != fam]
        scores = {k: float(np.mean([out["val_lofo_f1"][g][k] for g in others])) for k in grid}
        best = max(scores, key=lambda k: (scores[k], -list(grid).index(k)))
        cfg = base.replace(**grid[best])
        t = [r for r in test if r["family"] == fam]
        full, _ = counts(t, st, cfg)
        nopw, _ = counts(t, st, cfg.replace(pairwise=False))
        with_paper = not args.paper_families or fam in args.paper_families.split(",")
        paper = counts(t, st, InferenceConfig.paper())[0] if with_paper else None
        idx = rng.integers(0, len(t), size=(2000, len(t)))
        d, lo, hi = boot_diff(full[:, 0], nopw[:, 0], idx)
        dp, plo, phi = boot_diff(full[:, 0], paper[:, 0], idx) if with_paper else (np.nan,) * 3

        def prf(c):
            if c is None:
                return None
            s = c[:, 0].sum(0)
            return float(s[0] / s[1]) if s[1] else 0.0, float(s[2] / s[3]) if s[3] else 0.0, float(f1(s))

        pf, pn, pp = prf(full), prf(nopw), prf(paper)
        pc = {"full": full.tolist(), "no_pairwise": nopw.tolist()}
        if with_paper:
            pc["paper"] = paper.tolist()
        out["folds"][fam] = {"prior": prior or "shipped", "val_families": others, "val_macro_f1": scores,
                             "chosen": best, "test_images": len(t), "full": pf, "no_pairwise": pn,
                             "paper": pp, "d_f1_vs_no_pairwise": [d, lo, hi],
                             "d_f1_vs_paper": [dp, plo, phi] if with_paper else None,
                             "per_image_counts": pc, "stems": [r["stem"] for r in t]}
        gt = int(full[:, 0, 3].sum())
        ptxt = f"{pp[2]:.3f}" if with_paper else "-"
        dtxt = f"{dp:+.3f} ({plo:+.3f}, {phi:+.3f})" if with_paper else "-"
        lines.append(f"| {fam} | {Path(prior).name if prior else 'shipped'} | {best} | {scores[best]:.3f} | "
                     f"{len(t)} | {gt} | {pf[0]:.3f} / {pf[1]:.3f} / {pf[2]:.3f} | "
                     f"{pn[0]:.3f} / {pn[1]:.3f} / {pn[2]:.3f} | {ptxt} | {d:+.3f} ({lo:+.3f}, {hi:+.3f}) | "
                     f"{dtxt} |")
        print(lines[-1], file=sys.stderr, flush=True)
    worst = min(out["folds"][f]["d_f1_vs_no_pairwise"][0] for f in out["folds"])
    lines += ["", f"Worst family: full - no-pairwise = {worst:+.3f} (done when >= -0.02)."]
    out["worst_d_f1"] = worst
    out["command"] = cmd
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.with_suffix(".json").write_text(json.dumps(out, indent=1) + "\n")
        args.out.with_suffix(".md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
