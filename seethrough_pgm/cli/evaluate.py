"""``seethrough evaluate``: run methods over a dataset folder and write the evaluation report.

Example::

    seethrough evaluate --data data/test \\
        --methods seethrough,no-pairwise,single-iteration,detector,exemplar --out reports/test

Writes ``REPORT_DIR/metrics.json``, ``table.md``, ``measures.png``, ``occlusion.png``,
``thresholds.png`` and ``gallery.png``; per-image results are cached under
``REPORT_DIR/cache/<method>/<key>/`` (or ``--cache DIR``; the key hashes the dataset's content
and the method's configuration) and a rerun resumes where it stopped, retrying failed images.
``--report-only`` scores what is cached without running anything. Failed images are reported
(stderr, ``metrics.json``) and left out of the scores; the exit code is 1 while any remain.
``--scheduler ADDRESS`` runs the images on a Dask cluster, with the same cache.

A folder of photo folders (``img.jpg``, ``detections.json`` with 2D boxes, optional
``cam_K.txt``), such as ``../shared/data/real``, is the real-photo benchmark instead: read in
place, each photo run as ``seethrough run`` runs it, scored by 2D IoU of chair boxes (see
:mod:`seethrough_pgm.cli.photos`).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from seethrough_pgm.cli import CLIError, _checks, config_arg

#: Most images ``--gallery`` draws.
MAX_GALLERY = 100

NAME = "evaluate"
HELP = "run methods over a dataset folder (cached, resumable) and write metrics, tables and plots"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, metavar="DIR", help="a `seethrough synth` folder, or a folder of photo folders (img.jpg, "
                             "detections.json, optional cam_K.txt: the real-photo benchmark)")
    parser.add_argument("--methods", default="seethrough,no-pairwise,single-iteration,detector,exemplar",
                        metavar="A,B", help="comma-separated methods (default: all five)")
    parser.add_argument("--out", required=True, metavar="REPORT_DIR", help="report folder")
    parser.add_argument("--cache", metavar="DIR", help="result cache folder (default REPORT_DIR)")
    parser.add_argument("--detector", default="shipped", choices=["shipped", "simulated"],
                        help="keypoint maps of the SeeThrough variants: the shipped CNN, or "
                             "maps simulated from the annotations (development only)")
    parser.add_argument("--keypoints", metavar="WEIGHTS",
                        help="keypoint weights file for the SeeThrough variants instead of the shipped ones")
    parser.add_argument("--baseline-weights", action="append", default=[], metavar="NAME=FILE",
                        help="weights of a baseline instead of the shipped ones "
                             "(detector=FILE.pt, exemplar=BANK.npz); repeatable")
    parser.add_argument("--config", metavar="FILE", help="inference config JSON (default: the shipped one)")
    parser.add_argument("--evidence", default="none", choices=["none", "detector"],
                        help="photo folders: more evidence in the SeeThrough variants' unaries "
                             "(as `seethrough run --evidence`; default none)")
    parser.add_argument("--fusion", metavar="FILE", help="with --evidence detector: fusion weights JSON")
    parser.add_argument("--limit", type=int, metavar="N", help="at most N images (a random sample)")
    parser.add_argument("--order-seed", type=int, default=0, help="seed of the image order (default 0)")
    parser.add_argument("--minutes", type=float, metavar="M",
                        help="start no new image after M minutes, then write the report")
    parser.add_argument("--shard", default="0/1", metavar="I/N",
                        help="run only every N-th image from the I-th on (N processes, one cache)")
    parser.add_argument("--report-only", action="store_true", help="score the cache, run nothing")
    parser.add_argument("--gallery", type=int, default=6, metavar="N", help="gallery images (0: none)")
    parser.add_argument("--tau-j", type=float, default=0.25, help="IoU3D threshold (default 0.25)")
    parser.add_argument("--tau-theta", type=float, default=30.0, help="angle threshold, degrees (default 30)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="Dask distributed scheduler (e.g. tcp://host:8786): one task per "
                             "image on its workers, same cache and report (needs the "
                             "'distributed' extra)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from seethrough_pgm.evaluation.study import METHODS, Study, load_items

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise CLIError(f"--methods: unknown method {bad[0]!r}; known: {', '.join(METHODS)}")
    if not methods:
        raise CLIError("--methods: no method given")
    # Every number and output folder is checked before the dataset is hashed or a model loaded.
    if args.limit is not None:
        _checks.int_in(args.limit, "--limit", 1)
    _checks.int_in(args.order_seed, "--order-seed", 0, 2**63 - 1)
    if args.minutes is not None:
        _checks.finite(args.minutes, "--minutes", 0, lo_open=True)
    from seethrough_pgm.cli import photos

    if photos.is_photo_folder(args.data):  # real photos with 2D boxes, read in place
        return photos.evaluate_photos(args, methods)
    if args.evidence != "none" or args.fusion:
        raise CLIError(f"--evidence {args.evidence}: runs on photo folders only; on renders measure it "
                       "with benchmarks/evidence_fusion.py eval")
    _checks.int_in(args.gallery, "--gallery", 0, MAX_GALLERY)
    _checks.finite(args.tau_j, "--tau-j", 0, 1, hi_open=True)
    _checks.finite(args.tau_theta, "--tau-theta", 0, 180, lo_open=True)
    try:
        shard = tuple(int(v) for v in args.shard.split("/"))
        if len(shard) != 2 or not 0 <= shard[0] < shard[1]:
            raise ValueError
    except ValueError:
        raise CLIError(f"--shard: expected I/N with 0 <= I < N, got {args.shard!r}") from None
    out = _checks.out_folder(args.out)
    cache = _checks.out_folder(args.cache, "--cache") if args.cache else out
    data = Path(args.data)
    try:  # every image's header too: a decompression bomb is refused here, not per image
        load_items(data, args.limit, args.order_seed)
    except (FileNotFoundError, ValueError) as exc:
        raise CLIError(f"--data: {exc}") from None
    if args.scheduler is not None and not args.report_only:
        from seethrough_pgm.evaluation.distributed import check_scheduler

        try:
            check_scheduler(args.scheduler)
        except (ImportError, ValueError) as exc:
            raise CLIError(f"--scheduler: {exc}") from None
    config = config_arg(args.config)
    bw = {}
    for item in args.baseline_weights:
        name, sep, path = item.partition("=")
        if not sep or not path:
            raise CLIError(f"--baseline-weights: expected NAME=FILE, got {item!r}")
        bw[name] = path
    detector = args.detector
    if args.keypoints:
        if not Path(args.keypoints).is_file():
            raise CLIError(f"--keypoints: no weights file {args.keypoints!r}")
        detector = args.keypoints
    try:
        study = Study(data, cache, methods, detector=detector, config=config, baseline_weights=bw)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    try:
        dirs = study.dirs  # hashes the dataset; a baseline factory is loaded here
    except (ValueError, FileNotFoundError) as exc:
        raise CLIError(str(exc)) from None
    if not args.report_only:
        import torch

        torch.set_num_threads(1)
        deadline = time.time() + 60 * args.minutes if args.minutes else None
        try:
            status = study.run(limit=args.limit, order_seed=args.order_seed,
                               progress=not args.quiet, deadline=deadline, shard=shard,
                               scheduler=args.scheduler)
        except (ValueError, FileNotFoundError, ImportError) as exc:
            raise CLIError(str(exc)) from None
        print("cached: " + ", ".join(f"{m} {s['done']} ok / {s['failed']} failed" for m, s in status.items()))
    else:
        status = study.status()
    failing = [(m, stem, err) for m, s in status.items() for stem, err in s["errors"].items()]
    failing += [("cluster", stem, err) for stem, err in study.lost]
    from seethrough_pgm.evaluation.report import write_report

    try:
        doc = write_report(data, cache, out, methods, gallery=args.gallery, tau_j=args.tau_j,
                           tau_theta_deg=args.tau_theta, progress=not args.quiet, dirs=dirs,
                           info={"detector": study.detector_name,
                                 "config": study.config.to_dict(), "code": _code_version(),
                                 "baseline_weights": {k: str(v) for k, v in study.baseline_weights.items()}})
    except ValueError as exc:
        if not failing:
            raise CLIError(str(exc)) from None
        doc = None
    if doc is not None:
        line = ", ".join(f"{m} {doc['overall'][m]['locang']['f1']:.3f}" for m in methods
                         if doc["overall"][m]["locang"]["f1"] is not None)
        print(f"{doc['info']['n_images']} images; LocAng F1: {line}; report in {out}")
    if failing:
        m, stem, err = failing[0]
        print(f"seethrough evaluate: {len(failing)} image result(s) failed and are left out of "
              f"the scores (first: {m} on {stem}: {err}); rerun to retry them", file=sys.stderr)
        return 1
    return 0


def _code_version() -> str | None:
    """The checkout's commit (with ``-dirty``) where the package runs from a git work tree."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True,
                             text=True, timeout=10, cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None
