"""``seethrough render SCENE.json CAMERA.json --out IMAGE.png``: render a given layout.

SCENE.json may be a scene, a mockup (scores are ignored) or an annotation (its scene);
CAMERA.json a camera or an annotation (its camera). Optional outputs: the annotation
(``--annotation``), 16-bit depth in millimetres (``--depth``), the instance mask (``--mask``)
and a copy with keypoints drawn (``--keypoints``).
"""

from __future__ import annotations

import argparse

from seethrough_pgm.cli import CLIError, _checks

#: Extensions ``--out`` and ``--keypoints`` write (8-bit RGB); depth and mask are 16-bit.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
SIXTEEN_BIT_SUFFIXES = (".png", ".tif", ".tiff")

NAME = "render"
HELP = "render a scene (or mockup) JSON from a camera JSON to a PNG, with ground truth"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", metavar="SCENE.json", help="scene, mockup or annotation JSON")
    parser.add_argument("camera", metavar="CAMERA.json", help="camera (or annotation) JSON")
    parser.add_argument("--out", required=True, metavar="IMAGE.png", help="output image")
    parser.add_argument("--size", metavar="WxH", help="render size (default: the camera's)")
    parser.add_argument("--seed", type=int,
                        help="appearance seed (default: the annotation's render_seed, which "
                             "re-renders a dataset image; else 0)")
    parser.add_argument("--plain", action="store_true", help="no domain randomisation")
    parser.add_argument("--annotation", metavar="OUT.json", help="also write the annotation")
    parser.add_argument("--depth", metavar="DEPTH.png", help="also write depth (16-bit, mm)")
    parser.add_argument("--mask", metavar="MASK.png", help="also write the instance mask (16-bit)")
    parser.add_argument("--keypoints", metavar="KP.png", help="also write the image with keypoints drawn")


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    import numpy as np
    from PIL import Image

    from seethrough_pgm.cli.synth import parse_size
    from seethrough_pgm.synth.render import MAX_RENDER_PIXELS, draw_keypoints, render_scene
    from seethrough_pgm.world.schema import (
        Annotation,
        Scene,
        SchemaError,
        load_camera,
        load_json,
        load_scene,
    )

    # Outputs and numbers first: nothing is rendered for a run that cannot finish.
    out = _checks.out_file(args.out, "--out", IMAGE_SUFFIXES)
    for flag, value, suffixes in (("--annotation", args.annotation, (".json",)),
                                  ("--depth", args.depth, SIXTEEN_BIT_SUFFIXES),
                                  ("--mask", args.mask, SIXTEEN_BIT_SUFFIXES),
                                  ("--keypoints", args.keypoints, IMAGE_SUFFIXES)):
        if value:
            _checks.out_file(value, flag, suffixes)
    if args.seed is not None:
        _checks.int_in(args.seed, "--seed", 0, 2**63 - 1)
    try:
        scene = load_scene(args.scene)
    except SchemaError as exc:
        raise CLIError(f"SCENE.json: {exc}") from None
    try:
        camera = load_camera(args.camera)
    except SchemaError as exc:
        raise CLIError(f"CAMERA.json: {exc}") from None
    if type(scene) is not Scene:  # a mockup renders as its scene
        scene = scene.to_scene()
    for i, o in enumerate(scene.objects):
        err = _model_error(o.model_id)
        if err:
            raise CLIError(f"scene.objects[{i}].model_id: {err}")
    size = parse_size(args.size) if args.size is not None else None
    W, H = size or camera.size
    if W * H > MAX_RENDER_PIXELS:
        raise CLIError(f"{'--size' if size else 'CAMERA.json'}: {W}x{H} is {W * H / 1e6:.1f} Mpx; "
                       f"renders may have at most {MAX_RENDER_PIXELS / 1e6:.1f} Mpx (3840x2160)")
    seed = args.seed
    if seed is None:
        doc = load_json(args.scene)
        seed = doc.get("render_seed", 0) if isinstance(doc, dict) else 0
        if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
            raise CLIError(f"{args.scene}: render_seed must be a non-negative integer, got {seed!r}")
    try:
        res = render_scene(scene, camera, rng=seed, size=size, randomize=not args.plain)
    except ValueError as exc:  # the renderer's caps (fragments), checked before it rasterises
        raise CLIError(f"SCENE.json: {exc}") from None
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(res.image).save(out)
    if args.depth:
        d = np.clip(np.round(res.depth * 1000), 0, 65535).astype(np.uint16)
        Image.fromarray(d).save(args.depth)
    if args.mask:
        Image.fromarray(res.instance.astype(np.uint16)).save(args.mask)
    if args.annotation:
        a = res.annotation
        doc = Annotation(a.scene, a.camera, a.objects, str(out), None).to_dict()
        Path(args.annotation).write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    if args.keypoints:
        draw_keypoints(res).save(args.keypoints)
    n_vis = sum(f == "visible" for a in res.annotation.objects for f in a.visibility)
    print(f"wrote {out} ({res.camera.width}x{res.camera.height}, {len(scene.objects)} objects, "
          f"{n_vis} visible keypoints, {res.timings['total'] * 1000:.0f} ms)")
    return 0


def _model_error(model_id: str) -> str | None:
    from seethrough_pgm.objects.models import model_from_id

    try:
        model_from_id(model_id)
    except ValueError as exc:
        return str(exc)
    return None
