"""``seethrough camera IMAGE``: estimate the camera of a photo from its vanishing points.

Prints the camera in the Camera JSON schema (``seethrough_pgm.camera.Camera.to_dict``) on
stdout and a one-line summary (plus any fallback warning) on stderr; ``--out`` writes the same
JSON, which ``seethrough run --camera`` and :meth:`Camera.from_dict` read.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from seethrough_pgm.cli import CLIError, _checks

NAME = "camera"
HELP = "estimate the camera (focal, pitch, roll; eye height 1.8 m) of a photo from its vanishing points"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image", metavar="IMAGE", help="photo (PNG, JPEG, ...)")
    parser.add_argument("--out", metavar="CAMERA.json", help="write the camera JSON here")
    parser.add_argument("--K", "--intrinsics", dest="K", metavar="cam_K.txt",
                        help="known 3x3 intrinsics (text, whitespace separated): estimate the rotation only")
    parser.add_argument("--height-m", type=float, default=1.8,
                        help="eye height above the floor in metres (default 1.8)")
    parser.add_argument("--fov-deg", type=float, default=60.0,
                        help="horizontal field of view used where the focal cannot be estimated (default 60)")
    parser.add_argument("--seed", type=int, default=0, help="RANSAC seed (default 0)")
    parser.add_argument("--report", metavar="REPORT.json",
                        help="also write the estimate's details (pitch, roll, confidence, fallback, ...)")
    parser.add_argument("--figure", metavar="FIG.png",
                        help="also draw the segments coloured by vanishing direction and the horizon")


def run(args: argparse.Namespace) -> int:
    import warnings

    from seethrough_pgm import images as _im
    from seethrough_pgm.camera_estimation import (
        CameraEstimationWarning,
        estimate_camera,
        plot_estimate,
    )

    # Every argument and output path is checked before the image decodes.
    path = Path(args.image)
    W, H = _checks.check_image(path, colour=False)
    _checks.finite(args.height_m, "--height-m", 0, _checks.MAX_HEIGHT_M, lo_open=True)
    _checks.finite(args.fov_deg, "--fov-deg", 0, 180, lo_open=True, hi_open=True)
    _checks.int_in(args.seed, "--seed", 0, 2**32 - 1)
    K = _checks.intrinsics_file(args.K, "--K") if args.K else None
    for flag, value, suffixes in (("--out", args.out, (".json",)), ("--report", args.report, (".json",)),
                                  ("--figure", args.figure, (".png", ".pdf", ".svg", ".jpg", ".jpeg"))):
        if value:
            _checks.out_file(value, flag, suffixes)
    img, _ = _checks.read_image(path, max_side=_im.WORKING_MAX_SIDE, colour=False)
    h, w = img.shape[:2]
    K_work = None
    if K is not None:  # K is in the input's pixels; the estimate runs in the working image's
        from seethrough_pgm.world.camera import Camera

        K_work = Camera.from_intrinsics(K, W, H).resized(w, h).K if (w, h) != (W, H) else K
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CameraEstimationWarning)
            est = estimate_camera(img, K=K_work, height_m=args.height_m, fov_deg=args.fov_deg,
                                  seed=args.seed)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    camera = est.camera if (w, h) == (W, H) else est.camera.resized(W, H)

    cam_json = json.dumps(camera.to_dict(), indent=2)
    print(cam_json)
    status = "FALLBACK: level camera" if est.fallback else f"focal from {est.focal_source}"
    print(f"{path.name}: pitch {est.pitch_deg:.2f} deg, roll {est.roll_deg:.2f} deg, "
          f"focal {camera.K[0, 0]:.1f} px (hfov {est.fov_deg:.1f} deg), confidence "
          f"{est.confidence:.2f}, {len(est.segments)} segments [{status}]", file=sys.stderr)
    for msg in est.warnings:
        print(f"warning: {msg}", file=sys.stderr)
    if args.out:
        Path(args.out).write_text(cam_json + "\n")
    if args.report:
        Path(args.report).write_text(json.dumps(
            {"image": str(path), "camera": camera.to_dict(), "estimate": est.summary(),
             "working_size": [w, h]},
            indent=2) + "\n")
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 6.4 * img.shape[0] / img.shape[1]))
        plot_estimate(img, est, ax)
        fig.tight_layout()
        fig.savefig(args.figure, dpi=120)
        plt.close(fig)
    return 0
