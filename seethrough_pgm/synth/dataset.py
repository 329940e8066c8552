"""Writing synthetic datasets and splits, and reading them back.

A dataset folder holds::

    images/NNNNN.png        RGB
    annotations/NNNNN.json  seethrough.annotation v1 (scene, camera, keypoints, boxes, occlusion)
    depth/NNNNN.png         16-bit, millimetres (0 = nothing hit)
    masks/NNNNN.png         16-bit object ids: i + 1 for scene.objects[i], 0 for the room
    manifest.json           files, seeds, generator version, families, the held-out family,
                            occlusion counts; written last, when every image is in place

Writing is crash-safe: every file is renamed into place whole, and ``.synth-journal.jsonl``
records each finished image; a run killed midway and started again with the same arguments
resumes there and gives the same bytes as an uninterrupted run. Started with other arguments
(``--n 5`` into a 20-image folder), it removes what an earlier ``seethrough synth`` wrote there
(its manifest, journal and ``images|annotations|depth|masks/NNNNN.*`` files) and writes the new
dataset; a folder holding such files without a manifest or journal is refused.

Image ``i`` of a dataset with seed ``S`` and split ``k`` is ``sample_image(image_seed(S, k, i))``;
splits use disjoint image seeds (:func:`image_seed`) and their own model pools, so the test
models are unseen in training. The test split draws from every family, including
:data:`~seethrough_pgm.synth.scenes.HELD_OUT_FAMILY`, and is stratified: candidate images are
accepted while they add chairs to an occlusion bin still short of its quota. Same arguments,
same bytes.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from tqdm import tqdm

from seethrough_pgm import __version__
from seethrough_pgm.atomic import atomic_path, write_text
from seethrough_pgm.images import image_size, read_image
from seethrough_pgm.objects.models import model_from_id
from seethrough_pgm.synth.looks import sampler
from seethrough_pgm.synth.occlusion import BIN_EDGES, BINS
from seethrough_pgm.synth.render import MAX_RENDER_PIXELS, RenderResult, render_image, sample_image
from seethrough_pgm.synth.scenes import (
    FAMILIES,
    HELD_OUT_FAMILY,
    TRAIN_FAMILIES,
    LayoutError,
    ModelPool,
    save_scene_database,
    scene_database,
)
from seethrough_pgm.synth.seeds import _SEED_STRIDE, SPLITS, image_seed
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.schema import (
    Annotation,
    Mockup,
    Scene,
    SchemaError,
    load_annotation,
    load_camera,
    load_scene,
)

__all__ = [
    "GENERATOR_VERSION",
    "JOURNAL",
    "SPLITS",
    "image_seed",
    "write_result",
    "write_dataset",
    "write_layouts",
    "write_scenes",
    "scene_pairs",
    "load_scenes",
    "SynthDataset",
]

#: Bumped whenever the same seed would give different data.
GENERATOR_VERSION = "synth-1"
#: The progress record of an unfinished ``write_dataset`` (removed when the manifest is written).
JOURNAL = ".synth-journal.jsonl"
#: Sub-folders whose ``NNNNN.*`` files a dataset owns.
_OWNED = ("images", "annotations", "depth", "masks")


def _png(arr: np.ndarray, path: Path) -> None:
    # PIL writes no timestamps: identical arrays give identical files.
    # uint16 arrays become 16-bit greyscale PNGs ("I;16"). Renamed into place whole.
    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(arr)).save(tmp, format="PNG", optimize=False)


def write_result(res: RenderResult, out: str | Path, stem: str) -> dict[str, str]:
    """Write one rendered image and its ground truth under ``out``; returns the relative paths."""
    out = Path(out)
    rel = {
        "image": f"images/{stem}.png",
        "annotation": f"annotations/{stem}.json",
        "depth": f"depth/{stem}.png",
        "mask": f"masks/{stem}.png",
    }
    for r in rel.values():
        (out / r).parent.mkdir(parents=True, exist_ok=True)
    _png(res.image, out / rel["image"])
    depth_mm = np.clip(np.round(res.depth * 1000.0), 0, 65535).astype(np.uint16)
    _png(depth_mm, out / rel["depth"])
    _png(res.instance.astype(np.uint16), out / rel["mask"])
    ann = res.annotation
    doc = Annotation(ann.scene, ann.camera, ann.objects, rel["image"], ann.seed,
                     {**ann.extras, "depth": rel["depth"], "mask": rel["mask"]}).to_dict()
    write_text(out / rel["annotation"], json.dumps(doc, indent=1, sort_keys=True) + "\n")
    return rel


def _bin_counts(res: RenderResult, cls: str = "chair") -> Counter:
    return Counter(a.occlusion_bin for a in res.annotation.for_class(cls))


def write_dataset(out: str | Path, n: int, seed: int = 0, size: tuple[int, int] = (320, 240),
                  families: Sequence[str] | None = None, split: str = "none",
                  stratify: bool | None = None, bin_quota: int | None = None,
                  randomize: bool = True, progress: bool = True,
                  log: Callable[[str], None] | None = None,
                  generator: str = GENERATOR_VERSION) -> dict[str, Any]:
    """Write ``n`` annotated images to ``out`` and return the manifest (resuming an unfinished
    run with the same arguments; see the module docstring for what a rerun does).

    Parameters
    ----------
    out : path
    n : int
        Number of images.
    seed : int
        Dataset seed (image seeds follow :func:`image_seed`).
    size : (width, height)
    families : sequence of str, optional
        Layout families; default :data:`TRAIN_FAMILIES`, or :data:`FAMILIES` for ``split="test"``.
    split : {"none", "train", "val", "test"}
    stratify : bool, optional
        Balance chairs over occlusion bins (default: True for the test split).
    bin_quota : int, optional
        Chairs wanted per bin when stratifying (default ``2 * n``).
    randomize : bool
        Domain randomisation of appearance.
    log : callable, optional
        Told (one line) when an earlier dataset in ``out`` is replaced.
    generator : {"synth-1", "synth-2"}
        Generator version (default ``synth-1``, the benchmark's); ``synth-2`` is
        :func:`seethrough_pgm.synth.looks.sample_image_v2`. Recorded in the manifest.

    Raises
    ------
    FileExistsError
        Where ``out`` holds dataset-named files that no ``seethrough synth`` manifest or journal
        accounts for.
    """
    log = log or (lambda line: None)
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; known: {list(SPLITS)}")
    if families is None:
        families = FAMILIES if split == "test" else TRAIN_FAMILIES
    families = tuple(families)
    for f in families:
        if f not in FAMILIES:
            raise ValueError(f"unknown layout family {f!r}; known: {list(FAMILIES)}")
    if split in ("train", "val") and HELD_OUT_FAMILY in families:
        raise ValueError(f"the held-out family {HELD_OUT_FAMILY!r} must not appear in {split}")
    stratify = (split == "test") if stratify is None else stratify
    quota = 2 * n if bin_quota is None else int(bin_quota)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if generator == GENERATOR_VERSION:
        sample = sample_image
    else:
        sample = sampler(generator)  # ValueError naming the known versions
    params = {"generator_version": generator, "seed": int(seed), "split": split, "n": n,
              "size": list(size), "families": list(families), "stratified": bool(stratify),
              "bin_quota": quota if stratify else None, "randomize": bool(randomize)}
    done = _prepare_folder(out, params, log)
    if isinstance(done, dict):  # already complete with these arguments
        return done
    pool = ModelPool(seed=4 * int(seed) + SPLITS[split])
    max_cand = 6 * n + 20

    def draw(cand: int) -> tuple[int, RenderResult, dict]:
        s = image_seed(seed, split, cand)
        return s, sample(s, size=size, families=families, pool=pool, randomize=randomize), {}

    def accept(res: RenderResult, counts: Counter, cand: int) -> bool:
        if stratify and cand <= max_cand:
            c = _bin_counts(res)
            short = [b for b in BINS if counts[b] < quota]
            if short and not any(c[b] > 0 for b in short):
                return False
        return True

    files, counts, layouts, cand = _write_images(out, done, n, draw, accept, f"synth {split}",
                                                 progress)
    return _write_manifest(out, params, files, counts, layouts, cand)


def _write_images(out: Path, done: list[dict], n: int,
                  draw: Callable[[int], tuple[int, RenderResult, dict]],
                  accept: Callable[[RenderResult, Counter, int], bool], desc: str,
                  progress: bool) -> tuple[list[dict], Counter, Counter, int]:
    """Every dataset's writing loop: candidate ``cand`` is ``draw(cand) -> (seed, result,
    extra manifest keys)``, written as image ``len(files)`` where ``accept(result, counts,
    cand + 1)``, until there are ``n``; each finished image is journalled. ``done`` are the
    journal's entries to resume from. Returns ``(files, chairs per bin, images per layout,
    candidates drawn)``."""
    counts: Counter = Counter()
    layouts: Counter = Counter()
    files = []
    cand = 0
    for e in done:  # resumed: the journal's images, in order
        cand = int(e.pop("_cand"))
        files.append(e)
        counts.update({b: e[f"chairs_{b}"] for b in BINS})
        layouts[e["layout"]] += 1
    bar = tqdm(total=n, initial=len(files), desc=desc, unit="img", disable=not progress)
    with open(out / JOURNAL, "a") as journal:
        while len(files) < n:
            if cand >= _SEED_STRIDE:
                raise RuntimeError("ran out of image seeds")
            try:
                s, res, extra = draw(cand)
            except LayoutError:  # this seed's layout placed nothing: the next seed
                cand += 1
                continue
            cand += 1
            if not accept(res, counts, cand):
                continue
            stem = f"{len(files):05d}"
            rel = write_result(res, out, stem)
            c = _bin_counts(res)
            counts.update(c)
            layouts[res.scene.layout] += 1
            entry = {**rel, "seed": s, "layout": res.scene.layout,
                     "chairs": int(sum(c.values())), **{f"chairs_{b}": int(c[b]) for b in BINS},
                     **extra}
            files.append(entry)
            # the image's files are in place: record it (one line, flushed to disk)
            journal.write(json.dumps({**entry, "_cand": cand}, sort_keys=True) + "\n")
            journal.flush()
            os.fsync(journal.fileno())
            bar.update(1)
    bar.close()
    return files, counts, layouts, cand


def _write_manifest(out: Path, params: dict, files: list[dict], counts: Counter, layouts: Counter,
                    cand: int, **extra: Any) -> dict[str, Any]:
    """The manifest of a finished dataset (``params`` as :func:`_prepare_folder` took them),
    written last; the journal goes."""
    stratify = params["stratified"]
    manifest = {
        "schema": "seethrough.dataset",
        "version": 1,
        "generator_version": params["generator_version"],
        "package_version": __version__,
        "seed": params["seed"],
        "split": params["split"],
        "n": params["n"],
        "size": params["size"],
        "families": params["families"],
        "held_out_family": HELD_OUT_FAMILY,
        "stratified": stratify,
        "bin_quota": params["bin_quota"] if stratify else None,
        "candidates_rendered": cand,
        "occlusion_bins": {"names": list(BINS), "edges": list(BIN_EDGES)},
        "chairs_per_bin": {b: int(counts[b]) for b in BINS},
        "images_per_layout": dict(sorted(layouts.items())),
        "randomize": params["randomize"],
        "files": files,
        **extra,
    }
    write_text(out / "manifest.json", json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    (out / JOURNAL).unlink()
    return manifest


#: The two files of one scene of a ``seethrough synth --scenes`` folder: ``NAME`` + these.
SCENE_SUFFIX = ".scene.json"
CAMERA_SUFFIX = ".camera.json"


def scene_pairs(folder: str | Path) -> list[tuple[str, Path, Path]]:
    """``(NAME, NAME.scene.json, NAME.camera.json)`` of every scene in ``folder``, by name.

    Raises
    ------
    ValueError
        Where ``folder`` is not a folder, holds no scene, or a scene or camera file lacks its
        partner (naming it).
    """
    d = Path(folder)
    if not d.is_dir():
        raise ValueError(f"{d}: not a folder")
    scenes = {f.name[: -len(SCENE_SUFFIX)]: f for f in d.glob(f"*{SCENE_SUFFIX}") if f.is_file()}
    cams = {f.name[: -len(CAMERA_SUFFIX)]: f for f in d.glob(f"*{CAMERA_SUFFIX}") if f.is_file()}
    for a, b, other in ((scenes, cams, CAMERA_SUFFIX), (cams, scenes, SCENE_SUFFIX)):
        lone = sorted(set(a) - set(b))
        if lone:
            raise ValueError(f"{a[lone[0]]}: no {lone[0]}{other} beside it (each scene needs "
                             f"NAME{SCENE_SUFFIX} and NAME{CAMERA_SUFFIX})")
    if not scenes:
        raise ValueError(f"{d}: no scenes (NAME{SCENE_SUFFIX} with NAME{CAMERA_SUFFIX})")
    return [(n, scenes[n], cams[n]) for n in sorted(scenes)]


def load_scenes(folder: str | Path) -> list[tuple[str, Scene, Camera]]:
    """The scenes and cameras of a ``--scenes`` folder (:func:`scene_pairs`), validated.

    Both files are the documented schema (``seethrough.scene``, ``seethrough.camera``;
    :func:`~seethrough_pgm.world.schema.load_scene` and ``load_camera``, so a mockup or an
    annotation is accepted too); every object's ``model_id`` must rebuild a model.

    Raises
    ------
    ValueError
        From :func:`scene_pairs`; :class:`~seethrough_pgm.world.schema.SchemaError` (a
        ``ValueError``) naming the file and the offending field or value.
    """
    out = []
    for name, sp, cp in scene_pairs(folder):
        scene = _named(sp, load_scene)
        if isinstance(scene, Mockup):  # a mockup renders as its scene
            scene = scene.to_scene()
        for i, o in enumerate(scene.objects):
            try:
                model_from_id(o.model_id)
            except ValueError as exc:
                raise SchemaError(f"{sp}: scene.objects[{i}].model_id: {exc}") from None
        out.append((name, scene, _named(cp, load_camera)))
    return out


def _named(path: Path, load: Callable[[Path], Any]) -> Any:
    """``load(path)``, its SchemaError naming ``path``."""
    try:
        return load(path)
    except SchemaError as exc:
        msg = str(exc)
        raise SchemaError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None


def write_scenes(out: str | Path, folder: str | Path, seed: int = 0,
                 size: tuple[int, int] | None = None, randomize: bool = True, progress: bool = True,
                 log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Render the scenes of ``folder`` (``NAME.scene.json`` + ``NAME.camera.json`` pairs) into a
    dataset at ``out``: the images, annotations, depth, masks and manifest
    :func:`write_dataset` writes, by the same code (crash-safe, resumable, same bytes for the
    same inputs), so ``seethrough evaluate`` scores it.

    Scene ``k`` (by name) is image ``k``, rendered with the appearance seed
    ``image_seed(seed, "none", k)`` (:func:`~seethrough_pgm.synth.render.render_image`:
    objects entirely out of view leave the annotation); the manifest lists each image's
    ``scene`` name and records the folder, the names and a digest of the input files.

    Parameters
    ----------
    out : path
    folder : path
        The scenes (see :func:`load_scenes`).
    seed : int
        Appearance seed of the dataset.
    size : (width, height), optional
        Render every scene at this size (each camera resized to it); default each camera's own.
    randomize : bool
        Domain randomisation of appearance.
    log : callable, optional
        Told (one line) when an earlier dataset in ``out`` is replaced.

    Raises
    ------
    ValueError
        For a bad folder or file (:func:`load_scenes`), or a scene beyond the renderer's caps.
    FileExistsError
        As :func:`write_dataset`.
    """
    log = log or (lambda line: None)
    pairs = scene_pairs(folder)
    scenes = load_scenes(folder)
    n = len(scenes)
    if n > _SEED_STRIDE:
        raise ValueError(f"{folder}: {n} scenes; at most {_SEED_STRIDE} per dataset")
    for (_, _, cp), (_, _, cam) in zip(pairs, scenes, strict=True):
        W, H = size or cam.size
        if W * H > MAX_RENDER_PIXELS:
            raise ValueError(f"{cp}: {W}x{H} is {W * H / 1e6:.1f} Mpx; renders may have at most "
                             f"{MAX_RENDER_PIXELS / 1e6:.1f} Mpx (3840x2160)")
    digest = hashlib.sha256()
    for _, sp, cp in pairs:
        for f in (sp, cp):
            digest.update(f"{f.name}\0".encode())
            digest.update(hashlib.sha256(f.read_bytes()).digest())
    sizes = {tuple(size) if size is not None else tuple(cam.size) for _, _, cam in scenes}
    layouts = sorted({sc.layout for _, sc, _ in scenes if sc.layout})
    params = {"generator_version": GENERATOR_VERSION, "seed": int(seed), "split": "none", "n": n,
              "size": list(sizes.pop()) if len(sizes) == 1 else None, "families": layouts,
              "stratified": False, "bin_quota": None, "randomize": bool(randomize),
              "scenes_sha256": digest.hexdigest()}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    done = _prepare_folder(out, params, log)
    if isinstance(done, dict):  # already complete with these arguments
        return done

    def draw(k: int) -> tuple[int, RenderResult, dict]:
        name, scene, camera = scenes[k]
        s = image_seed(seed, "none", k)
        try:
            res = render_image(scene, camera, s, size=size, randomize=randomize)
        except ValueError as exc:  # the renderer's caps (fragments), before it rasterises
            raise ValueError(f"{pairs[k][1]}: {exc}") from None
        return s, res, {"scene": name}

    files, counts, per_layout, cand = _write_images(out, done, n, draw, lambda *a: True,
                                                    "synth scenes", progress)
    return _write_manifest(out, params, files, counts, per_layout, cand,
                           scenes={"folder": str(folder), "names": [s[0] for s in scenes]},
                           scenes_sha256=params["scenes_sha256"])


def _owned_files(out: Path) -> list[Path]:
    """The files of ``out`` a dataset writes: ``<sub>/NNNNN.{png,json}`` and stale temporaries."""
    found = []
    for sub in _OWNED:
        d = out / sub
        if d.is_dir():
            found += [f for f in d.iterdir() if f.is_file() and (
                _STEM.fullmatch(f.name) or f.name.startswith(".") and ".tmp-" in f.name)]
    return sorted(found)


_STEM = re.compile(r"\d{5}\.(png|json)")


def _read_journal(path: Path) -> tuple[dict | None, list[dict]]:
    """``(header params, finished entries)``; a torn last line (a kill mid-write) is dropped."""
    header, entries = None, []
    with open(path) as fh:
        for k, line in enumerate(fh):
            try:
                d = json.loads(line)
            except json.JSONDecodeError:
                break
            if k == 0:
                header = d.get("params") if isinstance(d, dict) else None
                if header is None:
                    break
            elif isinstance(d, dict) and "_cand" in d:
                entries.append(d)
            else:
                break
    return header, entries


def _manifest_params(m: dict) -> dict:
    keys = ("generator_version", "seed", "split", "n", "size", "families", "stratified",
            "bin_quota", "randomize") + (("scenes_sha256",) if "scenes_sha256" in m else ())
    return {k: m.get(k) for k in keys}


def _prepare_folder(out: Path, params: dict, log) -> dict | list[dict]:
    """Get ``out`` ready for ``params``: the manifest where it is already complete, else the
    journal entries to resume from (a fresh journal where there are none)."""
    mf, jn = out / "manifest.json", out / JOURNAL
    header, entries = _read_journal(jn) if jn.is_file() else (None, [])
    old = None
    if mf.is_file():
        try:
            old = json.loads(mf.read_text())
        except (OSError, json.JSONDecodeError):
            old = {}
    if header is None and old is not None and not jn.is_file() and \
            _manifest_params(old) == params and _complete(out, old):
        return old
    if header == params:
        keep = []
        for e in entries:  # an image counts once all its files are there
            if not all((out / e[k]).is_file() for k in ("image", "annotation", "depth", "mask")):
                break
            keep.append(e)
        entries = keep
    else:
        owned = _owned_files(out)
        if owned and header is None and old is None:
            raise FileExistsError(
                f"{out}: holds dataset files ({owned[0].relative_to(out)}, ...) but no manifest "
                f"or {JOURNAL} of `seethrough synth`; choose an empty folder or remove them")
        if old is not None or header is not None:
            what = f"n={old.get('n')}, seed={old.get('seed')}" if old else "an unfinished run"
            log(f"{out}: replacing the dataset written there before ({what}; "
                f"{sum(f.parent.name == 'images' for f in owned)} images)")
        entries = []
    # from here on the journal says what the folder is; then clear what it does not list
    if header != params:
        write_text(jn, json.dumps({"params": params}, sort_keys=True) + "\n")
    else:
        _rewrite_journal(jn, params, entries)
    if mf.is_file():
        mf.unlink()
    listed = {str(out / e[k]) for e in entries for k in ("image", "annotation", "depth", "mask")}
    for f in _owned_files(out):
        if str(f) not in listed:
            f.unlink()
    return [dict(e) for e in entries]


def _rewrite_journal(jn: Path, params: dict, entries: list[dict]) -> None:
    """The journal without a torn tail (so appends start on a fresh line)."""
    lines = [json.dumps({"params": params}, sort_keys=True)] + \
        [json.dumps(e, sort_keys=True) for e in entries]
    write_text(jn, "\n".join(lines) + "\n")


def _complete(out: Path, man: dict) -> bool:
    files = man.get("files") or []
    return len(files) == man.get("n") and all(
        (out / f[k]).is_file() for f in files for k in ("image", "annotation", "depth", "mask")) \
        and {Path(f["annotation"]).name for f in files} == \
        {a.name for a in (out / "annotations").glob("*.json")}


def write_layouts(out: str | Path, n: int, seed: int = 0, families: Sequence[str] | None = None,
                  progress: bool = True) -> dict[str, Any]:
    """The layout-only database: ``out/scenes.jsonl`` (one scene per line) and a manifest."""
    families = tuple(families or TRAIN_FAMILIES)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scenes = scene_database(n, seed=seed, families=families, progress=progress)
    with atomic_path(out / "scenes.jsonl") as tmp:
        save_scene_database(scenes, tmp)
    digest = hashlib.sha256((out / "scenes.jsonl").read_bytes()).hexdigest()
    manifest = {
        "schema": "seethrough.scene_database",
        "version": 1,
        "generator_version": GENERATOR_VERSION,
        "package_version": __version__,
        "seed": int(seed),
        "n": n,
        "families": list(families),
        "held_out_family": HELD_OUT_FAMILY,
        "files": ["scenes.jsonl"],
        "sha256": digest,
        "scenes_per_layout": dict(sorted(Counter(s.layout for s in scenes).items())),
    }
    write_text(out / "manifest.json", json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return manifest


class SynthDataset:
    """Read a folder written by :func:`write_dataset`.

    Examples
    --------
    ``ds = SynthDataset("data/train"); img = ds.image(0); ann = ds.annotation(0)``
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        mf = self.root / "manifest.json"
        if not mf.is_file():
            raise FileNotFoundError(f"{mf}: no manifest (not a dataset written by seethrough synth)")
        self.manifest = json.loads(mf.read_text())
        if self.manifest.get("schema") != "seethrough.dataset":
            raise SchemaError(f"{mf}.schema: expected 'seethrough.dataset', got {self.manifest.get('schema')!r}")
        self.files = self.manifest["files"]

    def __len__(self) -> int:
        return len(self.files)

    def image(self, i: int) -> np.ndarray:
        """RGB uint8 [H, W, 3] (the caps of :mod:`seethrough_pgm.images` apply: a file outside
        them, a decompression bomb say, is an :class:`~seethrough_pgm.images.ImageError`)."""
        return read_image(self.root / self.files[i]["image"])[0]

    def _open(self, i: int, key: str):
        """The PIL image of file ``key`` of image ``i``, its header checked against the caps."""
        p = self.root / self.files[i][key]
        image_size(p, colour=False)
        return Image.open(p)

    def depth(self, i: int) -> np.ndarray:
        """Depth in metres, float32 [H, W] (0 = nothing hit)."""
        with self._open(i, "depth") as im:
            return np.asarray(im, np.float32) / 1000.0

    def mask(self, i: int) -> np.ndarray:
        """Object ids int32 [H, W]: i + 1 for scene.objects[i], 0 for the room."""
        with self._open(i, "mask") as im:
            return np.asarray(im, np.int32)

    def annotation(self, i: int) -> Annotation:
        """The validated annotation of image ``i``."""
        return load_annotation(self.root / self.files[i]["annotation"])

    def __iter__(self):
        for i in range(len(self)):
            yield self.image(i), self.annotation(i)
