"""``seethrough demo``: render a built-in occluded scene and find its chairs.

Renders one synthetic image (``seethrough_pgm.synth.render.sample_image`` with the seed, by
default a dining set whose chairs are pushed in under the table), runs the whole pipeline with
the shipped detector weights, template and pair prior, and writes into ``--out`` (default
``seethrough-demo``) the files of ``seethrough run`` (``mockup.json``, ``overlay.png``,
``topview.png``, ``mockup.obj``) plus ``image.png`` and ``ground_truth.json`` (the
annotation). Prints chairs found / in the ground truth / correct (LocAng: 3D IoU > 0.25 and
azimuth within 30 degrees).
"""

from __future__ import annotations

import argparse
import shutil
import time

from seethrough_pgm.cli import CLIError, _checks, keypoint_detector_arg

NAME = "demo"
HELP = "render a built-in occluded scene, find its chairs, write the pictures and the mockup"

#: The built-in scene: a layout family and a seed that give a heavily occluded dining set.
DEMO_FAMILY = "dining"
DEMO_SEED = 4


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="seethrough-demo", metavar="DIR",
                        help="output folder (default ./seethrough-demo)")
    parser.add_argument("--seed", type=int, default=DEMO_SEED,
                        help=f"scene seed (default {DEMO_SEED}, the built-in scene)")
    parser.add_argument("--family", default=DEMO_FAMILY,
                        help=f"layout family (default {DEMO_FAMILY})")
    parser.add_argument("--solver", metavar="NAME", help="MAP solver (default: the config's, hybrid)")
    parser.add_argument("--weights", metavar="FILE", help="keypoint detector weights (default: shipped)")


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    from PIL import Image

    from seethrough_pgm.cli.run import publish, staging_dir, write_outputs
    from seethrough_pgm.evaluation import SceneObjects, scene_measures
    from seethrough_pgm.inference.config import InferenceConfig
    from seethrough_pgm.objects import ObjectClass
    from seethrough_pgm.pipeline import SeeThrough
    from seethrough_pgm.synth.render import sample_image
    from seethrough_pgm.synth.scenes import FAMILIES
    from seethrough_pgm.world.schema import Scene, save_json

    if args.family not in FAMILIES:
        raise CLIError(f"--family: unknown layout family {args.family!r}; known: {', '.join(FAMILIES)}")
    out = _checks.out_folder(args.out)
    _checks.int_in(args.seed, "--seed", 0, 2**63 - 1)
    cfg = InferenceConfig.load_default()
    if args.solver is not None:
        import solvers

        if args.solver not in solvers.registered():
            raise CLIError(f"--solver: unknown solver {args.solver!r}; registered: {', '.join(solvers.registered())}")
        if args.solver not in solvers.available():
            raise CLIError(f"--solver: {args.solver!r} is not available here; available: "
                           f"{', '.join(solvers.available())}")
        cfg = cfg.replace(solver=args.solver)
    detector = keypoint_detector_arg(args.weights, "--weights")
    try:
        st = SeeThrough([ObjectClass.load("chair")], detector=detector, config=cfg)
    except FileNotFoundError as exc:
        raise CLIError(str(exc)) from None
    res = sample_image(args.seed, family=args.family)
    img, ann = res.image, res.annotation
    t1 = time.perf_counter()
    mockup = st.predict(img, ann.camera)
    t_pred = time.perf_counter() - t1
    from dataclasses import replace

    mockup = replace(mockup, image="image.png",
                     inference={**mockup.inference, "camera_source": "ground truth (rendered)"})
    chairs = Scene(ann.scene.of_class("chair"))
    m = scene_measures(mockup.scene_objects(), SceneObjects.from_scene(chairs))
    tmp = staging_dir(out)
    try:
        Image.fromarray(img).save(tmp / "image.png")
        save_json(ann, tmp / "ground_truth.json")
        write_outputs(tmp, img, mockup, ann.camera, st.object_classes, truth=chairs)
        publish(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    n_gt = len(chairs.objects)
    correct = round(m["locang"]["recall"] * n_gt) if n_gt else 0
    heavy = sum(a.occlusion_bin == "heavy" for a in ann.for_class("chair"))
    print(f"chairs found: {len(mockup.of_class('chair'))}, in ground truth: {n_gt} "
          f"({heavy} heavily occluded), correct (LocAng): {correct}; "
          f"pipeline {t_pred:.1f} s, total {time.perf_counter() - t0:.1f} s -> {out}/")
    return 0
