"""``seethrough tune``: TPE search of the inference hyper-parameters on val scenes (never test).

Example (the command that made the shipped default config)::

    seethrough tune --data data/val --scenes 10 --trials 40 --seed 0 \\
        --out seethrough_pgm/data/config/default.json

Writes the tuned ``InferenceConfig`` to ``--out`` and the search record (command, scenes,
every trial, base and best LocAng F1) beside it as ``<stem>.tuning.json``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from seethrough_pgm.cli import CLIError, _checks, config_arg, keypoint_detector_arg

NAME = "tune"
HELP = "tune the inference hyper-parameters by TPE on LocAng F1 over val scenes"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, metavar="DIR", help="a val folder (`seethrough synth --split val`)")
    parser.add_argument("--scenes", type=int, default=10, metavar="N", help="tuning scenes (default 10)")
    parser.add_argument("--trials", type=int, default=40, metavar="N", help="TPE trials (default 40)")
    parser.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    parser.add_argument("--detector", default="shipped", choices=["shipped", "simulated"],
                        help="keypoint maps: the shipped CNN, or simulated from the annotations")
    parser.add_argument("--keypoints", metavar="WEIGHTS",
                        help="keypoint weights file instead of the shipped ones")
    parser.add_argument("--config", metavar="FILE", help="base config (untuned fields keep its values)")
    parser.add_argument("--params", metavar="A,B",
                        help="searched parameters, a subset of tau_m,tau_u,beta,w_pair,w_context,"
                             "unary_bias (default: all; tau_m and tau_u re-run candidate generation)")
    parser.add_argument("--minutes", type=float, metavar="M", help="start no trial after M minutes")
    parser.add_argument("--out", required=True, metavar="FILE", help="tuned config JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from seethrough_pgm.evaluation.study import load_items
    from seethrough_pgm.evaluation.tuning import SPACE, check_split, tune
    from seethrough_pgm.inference.config import InferenceConfig

    # Every number and output path is checked before the first scene is read.
    _checks.int_in(args.scenes, "--scenes", 1)
    _checks.int_in(args.trials, "--trials", 1)
    _checks.int_in(args.seed, "--seed", 0, 2**32 - 1)  # the sampler's numpy RandomState range
    if args.minutes is not None:
        _checks.finite(args.minutes, "--minutes", 0, lo_open=True)
    out = _checks.out_file(args.out, "--out", (".json",))
    _checks.out_file(str(out.with_name(out.stem + ".tuning.json")), "--out (its .tuning.json)")
    data = Path(args.data)
    if not (data / "annotations").is_dir():
        raise CLIError(f"--data: {args.data!r} has no annotations/ folder (not a `seethrough synth` dataset)")
    try:  # the manifest, and the headers of the images tuned on (a decompression bomb is refused)
        load_items(data, args.scenes, order_seed=None)
        check_split(data)
    except (FileNotFoundError, ValueError) as exc:
        raise CLIError(f"--data: {exc}") from None
    space = None
    if args.params:
        names = [n.strip() for n in args.params.split(",") if n.strip()]
        bad = [n for n in names if n not in SPACE]
        if bad or not names:
            raise CLIError(f"--params: unknown parameter {bad[0] if bad else args.params!r}; "
                           f"known: {', '.join(SPACE)}")
        space = {n: SPACE[n] for n in names}
    base = config_arg(args.config)
    import torch

    torch.set_num_threads(1)
    detector = keypoint_detector_arg(args.keypoints, "--keypoints") if args.keypoints else args.detector
    try:
        res = tune(data, args.scenes, args.trials, args.seed, detector=detector, base_config=base, space=space,
                   progress=not args.quiet,
                   time_budget_s=60 * args.minutes if args.minutes else None)
    except ImportError as exc:  # optuna, an optional extra: tune() says how to install it
        raise CLIError(str(exc)) from None
    cfg = (base or InferenceConfig()).replace(**res["best"])
    from seethrough_pgm.atomic import atomic_path, write_text

    with atomic_path(out) as tmp:  # a reader never sees half a config
        cfg.save(tmp)
    record = dict(res)
    record["command"] = "seethrough " + " ".join(shlex.quote(a) for a in sys.argv[1:]) \
        if Path(sys.argv[0]).name in ("seethrough", "__main__.py") else None
    record["config"] = cfg.to_dict()
    if args.keypoints:
        import hashlib

        record["detector"] = (f"weights {args.keypoints} sha256 "
                              f"{hashlib.sha256(Path(args.keypoints).read_bytes()).hexdigest()[:16]}")
    write_text(out.with_name(out.stem + ".tuning.json"), json.dumps(record, indent=1, default=float) + "\n")
    print(f"LocAng F1 on {len(res['scenes'])} val scenes: {res['baseline_f1']:.3f} (base) -> "
          f"{res['best_f1']:.3f} (tuned, {res['n_trials']} trials); wrote {out}")
    return 0
