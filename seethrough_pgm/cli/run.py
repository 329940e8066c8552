"""``seethrough run IMAGE...``: find chairs in photos and write the scene mockup.

For each image: ``mockup.json`` (``seethrough.mockup`` schema, see ``docs/inference.md``),
``overlay.png`` (projected objects, colour = selection round), ``topview.png`` and
``mockup.obj`` (the mockup as one mesh). One image writes into ``--out``; several images (or a
folder) write ``--out/<image stem>/`` each. Every folder is written under a temporary name and
renamed when complete, so an interrupted or failed run never leaves a folder that looks done;
a later run removes the temporary folders a killed run left. A rerun resumes: an image whose
folder is complete and was made with the same inputs (``inference.run_key``: the image's bytes,
method, configuration, weights and camera options) is skipped. ``--scheduler ADDRESS`` runs the
images on a Dask cluster, one task per image, with the same layout and resume.

Camera: ``--camera CAMERA.json`` (``seethrough camera`` writes one), or ``--intrinsics
cam_K.txt`` with the rotation from ``--pitch`` or, without it, from
``seethrough_pgm.camera_estimation.estimate_camera`` with those intrinsics (the default pitch
of 15 degrees where the estimate falls back); with neither option the whole camera is
estimated. Eye height: ``--height-m`` fixes it; without it (and without ``--camera``, whose
height is used as given) the SeeThrough methods start from the paper's 1.8 m and estimate it
with the selection (objects of a class have a typical size), the mockup's camera at the
estimate and ``inference.eye_height`` saying which it was. ``--dump-graphs DIR`` writes each
round's factor graph as ``DIR/<image stem>/round<k>.uai`` with a ``round<k>.json`` sidecar
(image, round, class and candidate id of every variable, status, energy), what
``seethrough bench-solvers --family scenes:DIR`` reads.

Images are checked from their headers before any model loads, then read one at a time (a
folder of 10,000 photos holds one in memory); photos with a side over
:data:`seethrough_pgm.images.WORKING_MAX_SIDE` are reduced as they are read, and the mockup's
camera and the overlay stay in the input image's pixels.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import hashlib
import json
import os
import pickle
import shutil
import sys
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
from PIL import Image

from seethrough_pgm import images as _im
from seethrough_pgm.cli import CLIError, _checks, keypoint_detector_arg

NAME = "run"
HELP = "find chairs in images: writes mockup.json, overlay.png, topview.png, mockup.obj"

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
OUTPUTS = ("mockup.json", "overlay.png", "topview.png", "mockup.obj")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="image file(s) or a folder of images")
    cam = parser.add_mutually_exclusive_group()
    cam.add_argument("--camera", metavar="CAMERA.json", help="camera JSON (width, height, K, R, t)")
    cam.add_argument("--intrinsics", metavar="cam_K.txt", help="3x3 intrinsics matrix (text)")
    parser.add_argument("--pitch", type=float, metavar="DEG",
                        help="with --intrinsics: camera pitch in degrees, positive looking down "
                             "(default: estimated from the image, else 15)")
    parser.add_argument("--height-m", type=float, default=None,
                        help="eye height in metres (default: estimated with the selection, from "
                             "1.8; with --camera, the camera's)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--solver", metavar="NAME", help="MAP solver (default: the config's, hybrid: exact, deterministic)")
    parser.add_argument("--no-pairwise", action="store_true", help="ablation: no scene prior")
    parser.add_argument("--iterations", type=int, metavar="K", help="maximum selection rounds (1: ablation)")
    parser.add_argument("--config", metavar="FILE", help="inference config JSON (InferenceConfig)")
    parser.add_argument("--weights", metavar="FILE",
                        help="keypoint detector weights (default: the shipped ones)")
    parser.add_argument("--classes", default="chair", metavar="A,B",
                        help="object classes to find, comma separated (default chair)")
    parser.add_argument("--method", default="seethrough", metavar="NAME",
                        help="seethrough (default), no-pairwise, single-iteration, or a baseline: "
                             "detector, exemplar (see docs/baselines.md)")
    parser.add_argument("--evidence", default="none", choices=["none", "detector"],
                        help="more evidence in the unaries of the SeeThrough methods: 'detector' adds "
                             "the box detector's support with learnt weights (default none)")
    parser.add_argument("--fusion", metavar="FILE",
                        help="with --evidence detector: fusion weights JSON (default: the shipped "
                             "seethrough_pgm/data/baselines/fusion.json)")
    parser.add_argument("--dump-graphs", metavar="DIR",
                        help="write each selection round's factor graph: DIR/<image stem>/"
                             "round<k>.uai and round<k>.json (for bench-solvers --family scenes:DIR)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="Dask distributed scheduler (e.g. tcp://host:8786): one task per image "
                             "on its workers, same output layout and resume (needs the "
                             "'distributed' extra; OUT must be shared with the workers)")


def _images(items: list[str]) -> list[Path]:
    """The image files named (folders expanded), each checked from its header."""
    out: list[Path] = []
    for it in items:
        p = Path(it)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise CLIError(f"IMAGE: folder {it!r} holds no images ({', '.join(IMAGE_SUFFIXES)})")
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise CLIError(f"IMAGE: no such file or folder {it!r}")
    stems = [p.stem for p in out]
    if len(set(stems)) != len(stems):
        dup = next(s for s in stems if stems.count(s) > 1)
        raise CLIError(f"IMAGE: two images share the name {dup!r}; their output folders would clash")
    return out


def _read_images(images: list[Path]):
    """Yield ``(path, working image, input (W, H))`` one at a time: nothing accumulates."""
    for p in images:
        img, size = _checks.read_image(p, "IMAGE", max_side=_im.WORKING_MAX_SIDE)
        yield p, img, size


def _camera_for(args, img, size, fixed_camera, K):
    """(camera of the input image, camera of the working image ``img``, how it was obtained).

    ``size`` is the input's (W, H); ``img`` may be reduced from it. Both cameras share R and
    t, so 3D results are the same in either; the input's camera goes into the mockup.
    """
    from seethrough_pgm.world.camera import DEFAULT_EYE_HEIGHT, DEFAULT_PITCH_DEG, Camera

    h_m = DEFAULT_EYE_HEIGHT if args.height_m is None else args.height_m  # a start when estimated

    W, H = size
    h, w = img.shape[:2]

    def both(cam_input):
        return cam_input, (cam_input if (w, h) == (W, H) else cam_input.resized(w, h))

    if fixed_camera is not None:
        if fixed_camera.size != (W, H):
            raise CLIError(f"--camera: the camera is {fixed_camera.width}x{fixed_camera.height} "
                           f"but the image is {W}x{H}")
        return (*both(fixed_camera), "camera file")
    if K is not None and args.pitch is not None:
        return (*both(Camera.from_intrinsics(K, W, H, pitch_deg=args.pitch, height_m=h_m)),
                f"intrinsics, pitch {args.pitch:g} deg (given)")
    try:
        from seethrough_pgm.camera_estimation import estimate_camera
    except ImportError:
        estimate_camera = None
    if estimate_camera is not None:
        # the estimate runs on the working image, with K brought to its pixels
        K_work = None if K is None else both(Camera.from_intrinsics(K, W, H))[1].K
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            est = estimate_camera(img, K=K_work, height_m=h_m)
        cam_in = est.camera if (w, h) == (W, H) else est.camera.resized(W, H)
        if not est.fallback:
            how = "intrinsics, rotation estimated" if K is not None else "estimated"
            return cam_in, est.camera, f"{how} (pitch {est.pitch_deg:.1f} deg, roll {est.roll_deg:.1f} deg)"
        if K is None:
            return cam_in, est.camera, "estimate fell back to a level camera"
    if K is None:
        return (*both(Camera.look(height_m=h_m, width=W, height=H)),
                f"default (pitch {DEFAULT_PITCH_DEG:g} deg)")
    return (*both(Camera.from_intrinsics(K, W, H, pitch_deg=DEFAULT_PITCH_DEG, height_m=h_m)),
            f"intrinsics, default pitch {DEFAULT_PITCH_DEG:g} deg (estimate fell back)")


def _config(args):
    import solvers
    from seethrough_pgm.inference.config import InferenceConfig

    try:
        cfg = InferenceConfig.load(args.config) if args.config else InferenceConfig.load_default()
    except (OSError, ValueError) as exc:  # a folder, unreadable, not text, not a config
        raise CLIError(f"--config: {exc}") from None
    changes = {}
    if args.solver is not None:
        if args.solver not in solvers.registered():
            raise CLIError(f"--solver: unknown solver {args.solver!r}; registered: "
                           f"{', '.join(solvers.registered())}")
        changes["solver"] = args.solver
    if args.no_pairwise:
        changes["pairwise"] = False
    if args.iterations is not None:
        changes["iterations"] = _checks.int_in(args.iterations, "--iterations", 1, _checks.MAX_ITERATIONS)
    cfg = cfg.replace(**changes) if changes else cfg
    if cfg.solver not in solvers.available():
        raise CLIError(f"solver {cfg.solver!r} is not available here; available: "
                       f"{', '.join(solvers.available())}")
    return cfg


def _input_size(img, size):
    """The working image brought back to the input's size (for pictures drawn in its pixels)."""
    return np.asarray(Image.fromarray(img).resize(tuple(size), Image.BILINEAR))


def write_outputs(folder: Path, image, mockup, camera, object_classes, truth=None) -> None:
    """Write the four output files (and nothing else) into ``folder``."""
    from seethrough_pgm.export import export_mesh
    from seethrough_pgm.world.visualize import overlay_png, topview_png

    names = {o.name: o.keypoint_names for o in object_classes}
    mockup.save(folder / "mockup.json")
    scale = 2 if image.shape[1] < 500 else 1
    overlay_png(image, mockup, camera, folder / "overlay.png", names, truth=truth, scale=scale)
    topview_png(mockup, folder / "topview.png", camera=camera, truth=truth)
    export_mesh(mockup, folder / "mockup.obj", names)


def publish(tmp: Path, final: Path) -> None:
    """Move a completed temporary folder to ``final`` (replacing an earlier complete result)."""
    if final.exists():
        if not final.is_dir():
            raise CLIError(f"--out: {str(final)!r} exists and is not a folder")
        extra = [p.name for p in final.iterdir() if p.name not in OUTPUTS + ("ground_truth.json", "image.png")]
        if extra:
            raise CLIError(f"--out: {str(final)!r} holds other files ({extra[0]}, ...); "
                           "choose an empty or new folder")
        shutil.rmtree(final)
    tmp.rename(final)


_PARTIAL = ".partial-"


def staging_dir(final: Path) -> Path:
    """A fresh hidden folder beside ``final``, named after this process (``.<name>.partial-<pid>-*``)
    so a later run can tell a dead run's leftovers from a live one's."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}{_PARTIAL}{os.getpid()}-", dir=final.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)  # mkdtemp makes it private; the result is an ordinary folder
    return tmp


def clean_stale_staging(folder: Path) -> list[Path]:
    """Remove the staging folders a killed run left in ``folder`` (those of processes no longer
    alive, and unnamed ones of older versions); returns what was removed."""
    removed = []
    if not folder.is_dir():
        return removed
    for d in folder.iterdir():
        if not (d.is_dir() and d.name.startswith(".") and _PARTIAL in d.name):
            continue
        pid = d.name.rsplit(_PARTIAL, 1)[1].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and _alive(int(pid)):
            continue  # another run working now
        shutil.rmtree(d, ignore_errors=True)
        removed.append(d)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _sha_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def run_key(args, cfg, image: Path) -> str:
    """What one image's result depends on: its bytes, the method and its configuration, the
    weights and the camera options. Stored as ``inference["run_key"]``; a rerun skips an image
    whose complete output folder carries the same key."""
    from seethrough_pgm.keypoints.detector import DEFAULT_WEIGHTS

    weights = args.weights or (DEFAULT_WEIGHTS if DEFAULT_WEIGHTS.is_file() else None)
    rec = {
        "image": _sha_file(image), "method": args.method, "classes": args.classes,
        "config": cfg.to_dict() if args.method not in ("detector", "exemplar") else None,
        "weights": _sha_file(weights) if weights and args.method not in ("detector", "exemplar") else None,
        "camera": _sha_file(args.camera) if args.camera else None,
        "intrinsics": _sha_file(args.intrinsics) if args.intrinsics else None,
        "pitch": args.pitch, "height_m": args.height_m, "shipped_data": _shipped_data(),
    }
    ev = getattr(args, "evidence", "none")
    if ev != "none" and args.method not in ("detector", "exemplar"):  # keys of earlier runs unchanged
        from seethrough_pgm.baselines.evidence import DEFAULT_FUSION

        rec["evidence"] = {"sources": ev, "fusion": _sha_file(args.fusion or DEFAULT_FUSION)}
    return hashlib.sha256(json.dumps(rec, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _shipped_data() -> str:
    from seethrough_pgm.evaluation.study import shipped_data_digest

    return shipped_data_digest()


def already_done(final: Path, key: str) -> bool:
    """``final`` holds every output and its mockup was made with ``key``."""
    if not all((final / f).is_file() for f in OUTPUTS):
        return False
    try:
        return json.loads((final / "mockup.json").read_text()).get("inference", {}).get("run_key") == key
    except (OSError, ValueError):
        return False


def _setup(args):
    """Everything checkable: ``(context without the method, images, sizes)``."""
    out = _checks.out_folder(args.out)
    if args.pitch is not None:
        _checks.finite(args.pitch, "--pitch", -90, 90, lo_open=True, hi_open=True)
    if args.height_m is not None:
        _checks.finite(args.height_m, "--height-m", 0, _checks.MAX_HEIGHT_M, lo_open=True)
    if getattr(args, "dump_graphs", None):
        _checks.out_folder(args.dump_graphs, "--dump-graphs")
        if args.method in ("detector", "exemplar"):
            raise CLIError(f"--dump-graphs: method {args.method!r} solves no factor graph")
    images = _images(args.images)
    sizes = [_checks.check_image(p) for p in images]  # headers only
    if args.weights and not Path(args.weights).is_file():  # its bytes enter run_key below
        raise CLIError(f"--weights: no such file {args.weights!r}")
    ctx = _models(args, out, sizes, images, load=False)
    return ctx, images, sizes


def _models(args, out, sizes=None, images=None, load: bool = True) -> dict:
    """The checked options and (``load``) the method object (what a Dask worker rebuilds
    too); ``ctx["load"]()`` builds the method later."""
    cfg = _config(args)
    fixed_camera = _checks.camera_file(args.camera, "--camera") if args.camera else None
    K = _checks.intrinsics_file(args.intrinsics, "--intrinsics") if args.intrinsics else None
    if args.pitch is not None and K is None:
        raise CLIError("--pitch needs --intrinsics")
    classes = [c.strip() for c in args.classes.split(",") if c.strip()]
    if not classes:
        raise CLIError(f"--classes: no class named in {args.classes!r}")
    if fixed_camera is not None and sizes is not None:
        for p, (W, H) in zip(images, sizes, strict=True):
            if fixed_camera.size != (W, H):
                raise CLIError(f"--camera: the camera is {fixed_camera.width}x{fixed_camera.height} "
                               f"but {p.name} is {W}x{H}")
    if getattr(args, "scheduler", None):
        from seethrough_pgm.evaluation.distributed import check_scheduler

        try:
            check_scheduler(args.scheduler)
        except (ImportError, ValueError) as exc:
            raise CLIError(f"--scheduler: {exc}") from None
    from seethrough_pgm.baselines import METHODS

    if args.method not in METHODS:
        raise CLIError(f"--method: unknown method {args.method!r}; known: {', '.join(METHODS)}")
    if getattr(args, "evidence", "none") == "none" and getattr(args, "fusion", None):
        raise CLIError("--fusion: goes with --evidence detector")
    if args.fusion and not Path(args.fusion).is_file():
        raise CLIError(f"--fusion: no fusion weights file {args.fusion!r}")
    if args.method in ("detector", "exemplar") and args.evidence != "none":
        raise CLIError(f"--evidence {args.evidence}: method {args.method!r} has no unaries to add it to")
    if args.method not in ("detector", "exemplar"):
        cfg = {"no-pairwise": lambda c: c.replace(pairwise=False),
               "single-iteration": lambda c: c.replace(iterations=1)}.get(args.method, lambda c: c)(cfg)
    ctx = {"args": args, "out": out, "cfg": cfg, "fixed_camera": fixed_camera, "K": K,
           "many": task_many(args)}
    ctx["load"] = lambda: ctx.update(_method(args, cfg, classes))
    if load:
        ctx["load"]()
    return ctx


def _method(args, cfg, classes) -> dict:
    """``{"objs": object classes, "st": the method}``; bad weights or classes are CLIErrors."""
    from seethrough_pgm.objects import ObjectClass
    from seethrough_pgm.pipeline import SeeThrough

    try:
        objs = [ObjectClass.load(c) for c in classes]
    except (FileNotFoundError, ValueError) as exc:
        raise CLIError(f"--classes: {exc}") from None
    from seethrough_pgm.baselines import make_method

    detector = keypoint_detector_arg(args.weights, "--weights")
    try:
        if args.method in ("detector", "exemplar"):
            st = make_method(args.method)
        else:
            st = SeeThrough(objs, detector=detector, config=cfg, evidence=_evidence(args))
    except FileNotFoundError as exc:
        raise CLIError(str(exc)) from None
    except ValueError as exc:  # a fusion file of the wrong content
        raise CLIError(f"--fusion: {exc}") from None
    return {"objs": objs, "st": st}


def _evidence(args) -> list:
    """The evidence sources ``--evidence`` names."""
    if getattr(args, "evidence", "none") == "none":
        return []
    from seethrough_pgm.baselines.evidence import DetectorEvidence

    return [DetectorEvidence.load_default(fusion=args.fusion)]


def process_image(ctx: dict, p: Path, key: str) -> str:
    """Find the objects in one image and publish its output folder; returns the report line."""
    args, objs, st = ctx["args"], ctx["objs"], ctx["st"]
    final = ctx["out"] / p.stem if ctx["many"] else ctx["out"]
    _, img, size = next(_read_images([p]))
    t0 = time.perf_counter()
    camera, cam_work, how = _camera_for(args, img, size, ctx["fixed_camera"], ctx["K"])
    t_cam = time.perf_counter() - t0
    kw = {}
    if args.method not in ("detector", "exemplar"):
        kw["estimate_height"] = _estimates_height(args)
        kw["return_details"] = bool(getattr(args, "dump_graphs", None))
    mockup = st.predict(img, cam_work, **kw)
    if kw.get("return_details"):
        mockup, details = mockup
        dump_graphs(Path(args.dump_graphs) / p.stem, p, details["result"], mockup.inference["rounds"])
    if kw.get("estimate_height"):  # the input's camera at the estimated height too
        from seethrough_pgm.pipeline import scaled_camera

        camera = scaled_camera(camera, float(mockup.camera.center[1]) / float(cam_work.center[1]))
    info = dict(mockup.inference)
    info["camera_source"] = how
    info["timings"] = {"camera": round(t_cam, 4), **info.get("timings", {})}
    info["run_key"] = key
    if cam_work is not camera:
        info["working_size"] = [img.shape[1], img.shape[0]]
        img = _input_size(img, size)  # the overlay is drawn in the input's pixels
    mockup = replace(mockup, image=str(p), inference=info, camera=camera)
    tmp = staging_dir(final)
    try:
        write_outputs(tmp, img, mockup, camera, objs)
        publish(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    dt = time.perf_counter() - t0
    ncand = sum(info.get("candidates", {}).values())
    eh = info.get("eye_height") or {}
    height = f", eye height {eh['value']:.2f} m ({eh['source'].split(':')[0]})" if eh else ""
    line = (f"{p.name}: {mockup.summary()} from {ncand} candidates, camera {how}{height}, "
            f"{dt:.2f} s -> {final}")
    del img, mockup
    _release_memory()
    return line


_LIBC: list = []


def _estimates_height(args) -> bool:
    """No eye height given (``--height-m``, or a camera file's): estimate it."""
    return args.height_m is None and not args.camera


def dump_graphs(folder: Path, image: Path, result, rounds) -> None:
    """Each round's graph as ``round<k>.uai`` and its sidecar ``round<k>.json`` (atomically)."""
    import factors
    from seethrough_pgm.atomic import atomic_path, write_json

    folder.mkdir(parents=True, exist_ok=True)
    by_round = {int(r["iteration"]): r for r in rounds}
    for rg in result.graphs:
        if rg.graph.n_variables == 0:
            continue
        try:
            with atomic_path(folder / f"round{rg.iteration}.uai") as tmp:
                factors.write_uai(rg.graph, tmp)
        except factors.FactorError as exc:
            raise CLIError(f"--dump-graphs: {image.name} round {rg.iteration}: {exc}") from None
        r = by_round.get(int(rg.iteration), {})
        write_json(folder / f"round{rg.iteration}.json", {
            "image": str(image), **rg.sidecar(),
            **{k: r.get(k) for k in ("solver", "status", "stop_reason", "energy", "bound", "selected")},
        })


def _release_memory() -> None:
    """Free one image's garbage now and hand the heap back to the OS. Without this a long folder's
    peak memory crept up by about 1 MB per 1280x960 image: reference cycles (matplotlib's
    figures) wait for a full collection, and glibc keeps freed heap."""
    gc.collect()
    if not _LIBC:
        try:
            _LIBC.append(ctypes.CDLL("libc.so.6").malloc_trim)
        except (OSError, AttributeError):  # not glibc: nothing to do
            _LIBC.append(None)
    if _LIBC[0] is not None:
        _LIBC[0](0)


_WORKER: dict = {}


def _worker_task(task):
    """Dask worker side: one image (the method is built once per worker process)."""
    args, p, key = task
    tag = pickle.dumps(vars(args), protocol=4)
    if _WORKER.get("tag") != tag:
        import torch

        torch.set_num_threads(1)
        _WORKER.clear()
        _WORKER.update(tag=tag, ctx=_models(args, _checks.out_folder(args.out)))
    return process_image(_WORKER["ctx"], p, key)


def task_many(args) -> bool:
    """Several images (or a folder): one sub-folder per image."""
    return len(args.images) > 1 or any(Path(i).is_dir() for i in args.images)


def run(args: argparse.Namespace) -> int:
    # Everything checkable is checked here, before a model loads or an image decodes.
    ctx, images, sizes = _setup(args)
    from tqdm import tqdm

    out, many = ctx["out"], ctx["many"]
    clean_stale_staging(out if many else out.parent)
    todo = []
    for p in images:
        final = out / p.stem if many else out
        key = run_key(args, ctx["cfg"], p)
        if already_done(final, key):  # a rerun resumes: this one is complete and current
            print(f"{p.name}: done already -> {final}")
        else:
            todo.append((p, key))
    if not todo:
        return 0
    if args.weights:  # bad weights are refused even where the cluster would load them
        keypoint_detector_arg(args.weights, "--weights")
    if getattr(args, "scheduler", None):
        from seethrough_pgm.evaluation.distributed import map_tasks

        args_plain = argparse.Namespace(**{k: v for k, v in vars(args).items() if k != "_run"})
        args_plain.images = [str(i) for i in args.images]
        try:
            res = map_tasks(args.scheduler, _worker_task, [(args_plain, p, k) for p, k in todo],
                            progress=many, desc="seethrough run",
                            on_done=lambda task, line: tqdm.write(line, file=sys.stdout))
        except ValueError as exc:
            raise CLIError(f"--scheduler: {exc}") from None
        clean_stale_staging(out if many else out.parent)  # a killed worker's, on this host
        if res["lost"]:
            task, err = res["lost"][0]
            print(f"seethrough run: {len(res['lost'])} image(s) failed on the cluster (first: "
                  f"{task[1].name}: {err}); rerun to retry them", file=sys.stderr)
            return 1
        return 0
    ctx["load"]()
    bar = tqdm(todo, desc="seethrough run", unit="image", disable=not many, file=sys.stderr)
    for p, key in bar:
        line = process_image(ctx, p, key)
        if many:
            tqdm.write(line, file=sys.stdout)
        else:
            print(line)
    return 0
