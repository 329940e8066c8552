"""``seethrough train-detector``: train the CenterNet baseline on rendered data (resumable)."""

from __future__ import annotations

import argparse
import shlex
import sys

from seethrough_pgm.cli import CLIError, _checks

#: Most torch threads ``--threads`` accepts.
MAX_THREADS = 256

NAME = "train-detector"
HELP = "train the direct-detection baseline (CenterNet) on rendered data (resumes its checkpoint)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, nargs="+", metavar="DIR",
                        help="dataset folder(s) (images/, annotations/) or root(s) with train/ and val/")
    parser.add_argument("--out", required=True, help="weights file to write (.pt; .json beside it)")
    parser.add_argument("--val", nargs="+", metavar="DIR",
                        help="validation dataset folder(s) (default: DATA/val or 10%% of DATA)")
    parser.add_argument("--total-images", type=int, default=60000,
                        help="training budget in images seen over the whole (resumed) run "
                             "(default 60000; the learning-rate schedule spans it)")
    parser.add_argument("--minutes", type=float, help="stop this invocation after so many minutes")
    parser.add_argument("--eval-every", type=int, default=3000, metavar="IMAGES",
                        help="validate (and keep the best weights) every so many images (default 3000)")
    parser.add_argument("--checkpoint", help="resumable state (default: OUT.ckpt)")
    parser.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    parser.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--cache", help="folder for the decoded-dataset cache (default: beside the checkpoint)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from seethrough_pgm.baselines.detector import DetectorTrainConfig, train_detector

    for d in args.data + (args.val or []):
        if not Path(d).is_dir():
            raise CLIError(f"--data/--val {d}: no such folder")
    # Every number and output path is checked before the dataset is read.
    _checks.int_in(args.total_images, "--total-images", 1)
    _checks.int_in(args.threads, "--threads", 1, MAX_THREADS)
    _checks.int_in(args.eval_every, "--eval-every", 1)
    _checks.training_args(args)
    cfg = DetectorTrainConfig(total_images=args.total_images, minutes=args.minutes,
                              batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                              threads=args.threads, eval_every=args.eval_every)
    out = Path(args.out)
    ckpt = Path(args.checkpoint) if args.checkpoint else None
    cache = args.cache or str((ckpt or out.with_name(out.name + ".ckpt")).parent)
    argv = [a for a in sys.argv[1:]]
    command = "seethrough " + " ".join(shlex.quote(a) for a in argv) if NAME in argv else \
        f"seethrough {NAME} --data {' '.join(args.data)} --out {args.out} --seed {args.seed}"
    try:
        res = train_detector(args.data, out, cfg, val=args.val, checkpoint=ckpt, cache_dir=cache,
                             fresh=args.fresh, command=command, progress=not args.no_progress)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    b = res["best"]
    print(f"best: val box+angle F1 {b.get('f1', 0):.3f} at {b.get('seen')} images "
          f"(threshold {b.get('threshold')}); {res['seen']} images seen; weights {res['out']}; "
          f"checkpoint {res['checkpoint']}")
    return 0
