"""``seethrough fit-template``: fit a class's PCA deformable template and write it as JSON."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

#: Most procedural models ``--n`` accepts (the shipped templates use 400).
MAX_MODELS = 100_000

NAME = "fit-template"
HELP = "fit a class's PCA deformable template (procedural models or KeypointNet chairs)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cls", default="chair", choices=("chair", "table"), help="object class")
    parser.add_argument("--source", default="procedural", choices=("procedural", "keypointnet"),
                        help="model database: procedural models (default) or KeypointNet's train split")
    parser.add_argument("--n", type=int, default=400, help="number of procedural models")
    parser.add_argument("--seed", type=int, default=0, help="seed of the procedural models")
    parser.add_argument("--variance", type=float, default=None,
                        help="keep the fewest components explaining more than this fraction of the "
                             "variance (default: the shipped template's, chair 0.97, table 0.85)")
    parser.add_argument("--keypointnet", type=Path, default=None,
                        help="path to KeypointNet chair.json (default: ../shared/data/keypointnet/chair.json)")
    parser.add_argument("--out", required=True, help="output template JSON")
    parser.add_argument("--report", default=None,
                        help="also write a JSON report (components, reconstruction of KeypointNet test chairs)")


def run(args: argparse.Namespace) -> int:
    from seethrough_pgm.atomic import atomic_path, write_text
    from seethrough_pgm.cli import CLIError, _checks
    from seethrough_pgm.objects import (
        CHAIR_KEYPOINTS,
        TABLE_KEYPOINTS,
        TEMPLATE_VARIANCE,
        procedural_models,
    )
    from seethrough_pgm.objects.template import DeformableTemplate, load_keypointnet_chairs

    # Every argument and output path is checked before the first model is built.
    if args.variance is None:
        args.variance = TEMPLATE_VARIANCE[args.cls]
    _checks.finite(args.variance, "--variance", 0.0, 1.0, lo_open=True, hi_open=True)
    _checks.int_in(args.n, "--n", 3, MAX_MODELS)
    _checks.int_in(args.seed, "--seed", 0, 2**63 - 1)
    _checks.out_file(args.out, "--out", (".json",))
    if args.report is not None:
        _checks.out_file(args.report, "--report", (".json",))
        if Path(args.report).resolve() == Path(args.out).resolve():
            raise CLIError(f"--report: {args.report!r} is the --out file; the report would replace it")
    names = CHAIR_KEYPOINTS if args.cls == "chair" else TABLE_KEYPOINTS

    def keypointnet(split: str):
        """KeypointNet chairs of a split; None where the (default) file is absent."""
        try:
            return load_keypointnet_chairs(args.keypointnet, split=split, keypoint_names=names)[0]
        except FileNotFoundError:
            return None
        except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:  # not KeypointNet's JSON
            if args.keypointnet is None:
                return None  # the shared copy: only the report's test figures needed it
            raise CLIError(f"--keypointnet: {args.keypointnet or 'the shared chair.json'} is not a "
                           f"KeypointNet annotation file ({type(exc).__name__}: {exc})") from None

    if args.source == "keypointnet":
        if args.cls != "chair":
            raise CLIError("KeypointNet provides chairs only; use --source procedural for tables")
        try:
            models, ids = load_keypointnet_chairs(args.keypointnet, split="train", keypoint_names=names)
        except FileNotFoundError as exc:
            raise CLIError(str(exc)) from None
        except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
            raise CLIError(f"--keypointnet: {args.keypointnet or 'the shared chair.json'} is not a "
                           f"KeypointNet annotation file ({type(exc).__name__}: {exc})") from None
        if len(models) < 3:
            raise CLIError(f"--keypointnet: {len(models)} usable train chairs; at least 3 are needed")
    else:
        models, ids, _ = procedural_models(args.cls, args.n, args.seed)
    test = keypointnet("test") if args.cls == "chair" else None
    tpl = DeformableTemplate(args.variance, keypoint_names=names, name=args.cls).fit(models, ids)
    with atomic_path(args.out) as tmp:  # a reader never sees half a file
        tpl.save(tmp)
    report = {
        "cls": args.cls, "source": args.source, "n_models": len(models), "seed": args.seed,
        "variance": args.variance, "n_components": tpl.n_components_,
        "explained_variance_ratio": [round(float(v), 4) for v in tpl.explained_variance_ratio_],
    }
    if test is not None and len(test):
        err = tpl.reconstruction_error(test)
        err_s = tpl.reconstruction_error(test, fit_scale=True)
        report["keypointnet_test"] = {
            "n_chairs": int(len(test)),
            "mean_keypoint_error_m": round(float(err.mean()), 4),
            "mean_keypoint_error_free_scale_m": round(float(err_s.mean()), 4),
            "per_keypoint_error_m": dict(zip(names, [round(float(v), 4) for v in err.mean(0)], strict=True)),
        }
    print(json.dumps(report, indent=1))
    if args.report is not None:
        write_text(args.report, json.dumps(report, indent=1) + "\n")
    print(f"wrote {args.out} ({tpl})")
    return 0
