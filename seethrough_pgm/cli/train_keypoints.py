"""``seethrough train-keypoints``: train the keypoint CNN on a synthetic dataset (resumable)."""

from __future__ import annotations

import argparse
import shlex
import sys

from seethrough_pgm.cli import CLIError, _checks

NAME = "train-keypoints"
HELP = "train the keypoint network on rendered data (resumes from its checkpoint)"


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, got {text!r}") from None
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="DIR",
        help="dataset folder(s) (images/, annotations/) or root(s) with train/ and val/",
    )
    parser.add_argument("--out", required=True, help="weights file to write (.pt; .json beside it)")
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--epochs", type=int, help="epochs to train in this run")
    budget.add_argument("--minutes", type=float, help="wall-clock minutes to train in this run")
    parser.add_argument(
        "--val", help="validation dataset folder (default: DATA/val or 10%% of DATA)"
    )
    parser.add_argument("--checkpoint", help="resumable state (default: OUT.ckpt)")
    parser.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    parser.add_argument(
        "--init",
        metavar="WEIGHTS",
        help="start from these weights (e.g. the shipped ones) when there is no "
        "checkpoint; their architecture and classes are used",
    )
    parser.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument(
        "--threads",
        type=int,
        choices=(1, 2),
        help="torch threads (default: time 1 and 2, take the faster)",
    )
    parser.add_argument(
        "--input-size",
        type=_size,
        default=(160, 120),
        help="network input WxH (default 160x120; multiples of 4)",
    )
    parser.add_argument(
        "--classes", default="chair", help="comma-separated object classes to serve (default chair)"
    )
    parser.add_argument(
        "--cache",
        default=None,
        help="folder for the decoded-dataset cache (default: beside the checkpoint)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from seethrough_pgm.keypoints.model import CHAIR_KEYPOINTS, TABLE_KEYPOINTS, ModelConfig
    from seethrough_pgm.keypoints.train import TrainConfig, train

    known = {"chair": CHAIR_KEYPOINTS, "table": TABLE_KEYPOINTS}
    classes = [c.strip() for c in args.classes.split(",") if c.strip()]
    for c in classes:
        if c not in known:
            raise CLIError(f"--classes: unknown class {c!r} (known: {', '.join(known)})")
    # Every number and output path is checked before the dataset is read.
    if args.epochs is not None:
        _checks.int_in(args.epochs, "--epochs", 1)
    _checks.training_args(args)
    for d in args.data:
        if not Path(d).is_dir():
            raise CLIError(f"--data {d}: no such folder")
    if args.init and not Path(args.init).is_file():
        raise CLIError(f"--init {args.init}: no such weights file")
    try:
        mcfg = ModelConfig(
            classes=tuple((c, known[c]) for c in classes), input_size=args.input_size
        )
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    if args.init:
        from seethrough_pgm.keypoints.detector import safe_torch_load

        try:  # weights_only: a crafted file cannot run code
            blob = safe_torch_load(args.init, "keypoint weights file")
            mcfg = ModelConfig.from_dict(blob["config"])
        except ValueError as exc:
            raise CLIError(f"--init: {exc}") from None
        except Exception as exc:  # noqa: BLE001 - readable, but not keypoint weights
            raise CLIError(f"--init {args.init}: not a keypoint weights file ({exc})") from None
    tcfg = TrainConfig(
        epochs=args.epochs,
        minutes=args.minutes,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        threads=args.threads,
    )
    out = Path(args.out)
    ckpt = Path(args.checkpoint) if args.checkpoint else None
    cache = args.cache or str((ckpt or out.with_name(out.name + ".ckpt")).parent)
    command = (
        "seethrough " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else None
    )
    if command is None or NAME not in command:
        command = f"seethrough {NAME} --data {' '.join(args.data)} --out {args.out}"
    try:
        res = train(
            args.data,
            out,
            tcfg,
            mcfg,
            checkpoint=ckpt,
            val=args.val,
            cache_dir=cache,
            fresh=args.fresh,
            init=args.init,
            command=command,
            progress=not args.no_progress,
        )
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    best = res["best"]
    print(
        f"best: epoch {best.get('epoch')}, threshold {best.get('threshold')}, "
        f"score {best.get('score', 0):.3f}; weights {res['out']}; checkpoint {res['checkpoint']}"
    )
    return 0
