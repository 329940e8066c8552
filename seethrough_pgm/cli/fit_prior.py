"""``seethrough fit-prior``: fit a pair prior (GMM over relative poses) on a scene database."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

#: Largest ``--reg-covar``: the features are metres and radians, so a variance of 100 already
#: flattens every component.
MAX_REG_COVAR = 100.0
#: Largest ``--max-distance`` (metres): pairs in one room.
MAX_DISTANCE_M = 100.0
#: Formats of ``--figure`` (matplotlib picks the format from the extension).
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")

NAME = "fit-prior"
HELP = "fit a pair prior (5-component GMM over relative poses) on generated layouts"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenes", type=int, default=10000, help="number of training layouts")
    parser.add_argument("--seed", type=int, default=0, help="seed of the training layouts")
    parser.add_argument("--out", required=True, help="output prior JSON")
    parser.add_argument("--classes", default="chair,chair",
                        help="FRAME,OTHER classes: the pose of OTHER in FRAME's frame (default chair,chair)")
    parser.add_argument("--components", type=int, default=5, help="mixture components (paper: 5)")
    parser.add_argument("--reg-covar", type=float, default=0.01, help="added to the covariance diagonal")
    parser.add_argument("--max-distance", type=float, default=1.5, help="delta_r, metres")
    parser.add_argument("--heldout", type=int, default=2000,
                        help="held-out layouts (seed --heldout-seed) to score against a single Gaussian; 0 skips")
    parser.add_argument("--heldout-seed", type=int, default=None, help="default: --seed + 1000")
    parser.add_argument("--families", default=None,
                        help="comma-separated layout families of the training layouts (default: the "
                             "training families, every family but the held-out one); e.g. all but one "
                             "for a leave-one-family-out fold")
    parser.add_argument("--figure", default=None, help="write a top-view density figure (PNG)")
    parser.add_argument("--report", default=None, help="write the held-out figures as JSON")


def _layouts(n: int, seed: int, families=None) -> tuple[list, int]:
    """``scene_database``'s layouts (scene i from ``default_rng([seed, i])``), skipping any the
    generator fails on; returns the scenes and the number skipped."""
    from seethrough_pgm.synth.scenes import TRAIN_FAMILIES, ModelPool, generate_scene

    fams = tuple(families or TRAIN_FAMILIES)
    pool = ModelPool(seed)
    out, skipped = [], 0
    for i in tqdm(range(n), desc="layouts", unit="scene", mininterval=2.0):
        try:
            out.append(generate_scene(np.random.default_rng([seed, i]), families=fams, pool=pool))
        except RuntimeError:
            skipped += 1
    return out, skipped


def run(args: argparse.Namespace) -> int:
    from seethrough_pgm.atomic import atomic_path, write_text
    from seethrough_pgm.cli import CLIError, _checks
    from seethrough_pgm.objects.prior import PairPrior, relative_poses
    from seethrough_pgm.synth.scenes import FAMILIES, HELD_OUT_FAMILY, TRAIN_FAMILIES

    # Every argument and output path is checked before the first layout is drawn.
    classes = tuple(c.strip() for c in args.classes.split(","))
    if len(classes) != 2 or not all(classes):
        raise CLIError(f"--classes must be FRAME,OTHER, got {args.classes!r}")
    from seethrough_pgm.objects.models import CLASSES

    unknown = [c for c in classes if c not in CLASSES]
    if unknown:
        raise CLIError(f"--classes: unknown class {unknown[0]!r}; known: {', '.join(CLASSES)}")
    families = TRAIN_FAMILIES
    if args.families is not None:
        families = tuple(f.strip() for f in args.families.split(",") if f.strip())
        bad = [f for f in families if f not in FAMILIES]
        if not families or bad:
            raise CLIError(f"--families: unknown layout family {(bad or [args.families])[0]!r}; "
                           f"known: {', '.join(FAMILIES)}")
    _checks.int_in(args.scenes, "--scenes", 1)
    _checks.int_in(args.seed, "--seed", 0, 2**32 - 1)  # scikit-learn's random_state range
    if args.heldout_seed is not None:
        _checks.int_in(args.heldout_seed, "--heldout-seed", 0, 2**63 - 1)
    _checks.int_in(args.components, "--components", 1)
    _checks.int_in(args.heldout, "--heldout", 0)
    _checks.finite(args.reg_covar, "--reg-covar", 0, MAX_REG_COVAR, lo_open=True)
    _checks.finite(args.max_distance, "--max-distance", 0, MAX_DISTANCE_M, lo_open=True)
    _checks.out_file(args.out, "--out", (".json",))
    if args.report is not None:
        _checks.out_file(args.report, "--report", (".json",))
        if Path(args.report).resolve() == Path(args.out).resolve():
            raise CLIError(f"--report: {args.report!r} is the --out file; the report would replace it")
    if args.figure is not None:
        _checks.out_file(args.figure, "--figure", FIGURE_SUFFIXES)
    scenes, skipped = _layouts(args.scenes, args.seed, families)
    X = relative_poses(scenes, *classes, max_distance=args.max_distance)
    if len(X) < 2 * args.components:
        raise CLIError(f"only {len(X)} {classes[0]}-{classes[1]} pairs within {args.max_distance} m "
                       f"in {args.scenes} layouts; use more --scenes")
    prior = PairPrior(args.components, args.reg_covar, args.max_distance, classes, random_state=args.seed)
    prior.fit(X)
    with atomic_path(args.out) as tmp:  # a reader never sees half a file
        prior.save(tmp)
    report = {
        "classes": list(classes), "families": list(families), "scenes": args.scenes,
        "seed": args.seed, "pairs": int(len(X)),
        "scenes_skipped_by_generator": skipped,
        "components": args.components, "weights": [round(float(w), 4) for w in prior.weights_],
        "means": [[round(float(v), 3) for v in m] for m in prior.means_],
    }
    if args.heldout > 0:
        hs = args.seed + 1000 if args.heldout_seed is None else args.heldout_seed
        held = relative_poses(_layouts(args.heldout, hs, families)[0], *classes, max_distance=args.max_distance)
        # the family left out of the fit: a missing training family first, else the held-out one
        left = [f for f in (*TRAIN_FAMILIES, HELD_OUT_FAMILY) if f not in families]
        fam = relative_poses(_layouts(max(args.heldout // 4, 50), hs, left[:1])[0],
                             *classes, max_distance=args.max_distance) if left else np.zeros((0, 3))
        single = PairPrior(1, args.reg_covar, args.max_distance, classes, random_state=args.seed).fit(X)
        report["heldout"] = {"seed": hs, "scenes": args.heldout, "pairs": int(len(held))}
        if len(held):
            report["heldout"]["mean_log_likelihood_gmm"] = round(prior.score(held), 4)
            report["heldout"]["mean_log_likelihood_single_gaussian"] = round(single.score(held), 4)
        if len(fam):
            report["heldout_family"] = {
                "family": left[0], "pairs": int(len(fam)),
                "mean_log_likelihood_gmm": round(prior.score(fam), 4),
                "mean_log_likelihood_single_gaussian": round(single.score(fam), 4),
            }
    if args.figure is not None:
        with atomic_path(args.figure) as tmp:
            prior.plot_top_view(tmp)
    print(json.dumps(report, indent=1))
    if args.report is not None:
        write_text(args.report, json.dumps(report, indent=1) + "\n")
    print(f"wrote {args.out} ({prior})")
    return 0
