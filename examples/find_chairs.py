"""Find chairs in one image with the Python API, print the mockup and save the pictures.

    python examples/find_chairs.py                      # a rendered scene (ground truth known)
    python examples/find_chairs.py photo.jpg --pitch 15 # your photo (60-degree lens assumed)
    python examples/find_chairs.py --quick              # one round of selection, quicker

Writes ``overlay.png``, ``topview.png``, ``mockup.json`` and ``mockup.obj`` into ``--out``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from seethrough_pgm.export import export_mesh
from seethrough_pgm.inference.config import InferenceConfig
from seethrough_pgm.keypoints.detector import load_image
from seethrough_pgm.objects import ObjectClass
from seethrough_pgm.pipeline import SeeThrough
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.visualize import overlay_png, topview_png


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("image", nargs="?", help="an image (default: render a built-in scene)")
    ap.add_argument("--pitch", type=float, default=15.0, help="camera pitch for a photo (deg)")
    ap.add_argument("--fov", type=float, default=60.0, help="horizontal field of view for a photo (deg)")
    ap.add_argument("--out", type=Path, default=Path("find_chairs_out"))
    ap.add_argument("--quick", action="store_true", help="a single round of selection")
    ap.add_argument("--weights", help="keypoint detector weights (default: the shipped ones)")
    args = ap.parse_args()

    truth = None
    if args.image:
        image = load_image(args.image)
        h, w = image.shape[:2]
        camera = Camera.look(height_m=1.8, pitch_deg=args.pitch, fov_deg=args.fov, width=w, height=h)
    else:
        from seethrough_pgm.synth.render import sample_image
        from seethrough_pgm.world.schema import Scene

        rendered = sample_image(4, family="dining")
        image, camera = rendered.image, rendered.annotation.camera
        truth = Scene(rendered.annotation.scene.of_class("chair"))

    chair = ObjectClass.load("chair")  # shipped template, model database and pair prior
    config = InferenceConfig(iterations=1) if args.quick else InferenceConfig()
    detector = None
    if args.weights:
        from seethrough_pgm.keypoints import KeypointDetector

        detector = KeypointDetector.load(args.weights)
    # detector=None: the shipped weights
    finder = SeeThrough(object_classes=[chair], detector=detector, config=config)
    mockup = finder.predict(image, camera)

    print(mockup.summary())
    for o in mockup.objects:
        p = o.pose
        print(f"  {o.cls} at x={p.x:+.2f} m, z={p.z:.2f} m, azimuth {p.theta:+.2f} rad, "
              f"scale {p.s:.2f}, score {o.score:.2f}, round {o.iteration}, model {o.model_id}")
    if truth is not None:
        from seethrough_pgm.evaluation import SceneObjects, scene_measures

        m = scene_measures(mockup.scene_objects(), SceneObjects.from_scene(truth))
        print(f"LocAng precision {m['locang']['precision']:.2f}, recall {m['locang']['recall']:.2f} "
              f"against {len(truth.objects)} chairs in the ground truth")
    args.out.mkdir(parents=True, exist_ok=True)
    names = {"chair": chair.keypoint_names}
    overlay_png(image, mockup, camera, args.out / "overlay.png", names, truth=truth)
    topview_png(mockup, args.out / "topview.png", camera=camera, truth=truth)
    mockup.save(args.out / "mockup.json")
    export_mesh(mockup, args.out / "mockup.obj", names)
    print(f"pictures and mockup in {args.out}/")


if __name__ == "__main__":
    main()
