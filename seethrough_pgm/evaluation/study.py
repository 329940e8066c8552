"""The evaluation study: run methods over a dataset folder, cache every result, resume, score.

Methods (names are public, ``seethrough evaluate --methods``):

- ``seethrough``: the full method (``pipeline.SeeThrough`` with the default config);
- ``no-pairwise``: the paper's ablation (a), ``pairwise=False``;
- ``single-iteration``: the paper's ablation (b), ``iterations=1``;
- ``detector``, ``exemplar``: the two baselines (``seethrough_pgm.baselines.make_method``).

The three SeeThrough variants share one keypoint detection and one candidate set per image
(``SeeThrough.propose``), then each runs its own inference (``SeeThrough.select``); each
variant's recorded time includes the shared stages, as a user running it alone would pay.

Cache layout under ``OUT``::

    cache/<method>/<key>/method.json   what the results depend on: the dataset's content key
                                       (its manifest's sha256, or the files' where there is no
                                       manifest) and the method's full configuration
    cache/<method>/<key>/<stem>.json   the method's SceneMockup of image <stem> (seethrough.mockup)
    cache/<method>/<key>/<stem>.error  the one-line error where the method failed on that image

``<key>`` is a hash of ``method.json``, so a regenerated dataset or another configuration gets a
fresh folder and never reuses old predictions. A result is written atomically; a rerun skips
every (method, image) with a result and retries every failed one; failed images are reported
and left out of the scores (never scored as "no detections"). Images are visited in a fixed
pseudo-random order (``order_seed``), so a run stopped early is a random sample of the split,
not its first images.

A dataset with a ``manifest.json`` must agree with it (the annotation files it lists, and no
others); one that does not, or whose ``seethrough synth`` run has not finished, is refused.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from seethrough_pgm import baselines
from seethrough_pgm.atomic import write_json
from seethrough_pgm.baselines import detector as detector_baseline
from seethrough_pgm.baselines import exemplar as exemplar_baseline
from seethrough_pgm.evaluation.distributed import run_study
from seethrough_pgm.evaluation.measures import ObjectTable, object_rows, symmetry_order
from seethrough_pgm.evaluation.metrics import SceneObjects
from seethrough_pgm.images import image_size
from seethrough_pgm.inference.config import InferenceConfig
from seethrough_pgm.keypoints import KeypointDetector, SimulatedDetector
from seethrough_pgm.keypoints import detector as keypoint_detector
from seethrough_pgm.keypoints.detector import load_image
from seethrough_pgm.paths import DATA_DIR
from seethrough_pgm.pipeline import SeeThrough
from seethrough_pgm.synth import scenes as synth_scenes
from seethrough_pgm.synth.dataset import JOURNAL
from seethrough_pgm.synth.occlusion import box_corners, occlusion_bins, occlusion_of_boxes
from seethrough_pgm.world.boxes import box_corners_3d
from seethrough_pgm.world.mockup import SceneMockup
from seethrough_pgm.world.schema import Scene, load_annotation

__all__ = [
    "BASELINES",
    "METHODS",
    "SEETHROUGH_VARIANTS",
    "Study",
    "StudyItem",
    "check_dataset",
    "dataset_key",
    "evaluate_study",
    "held_out_family",
    "load_items",
    "shipped_data_digest",
]

#: The SeeThrough variants and their config changes.
SEETHROUGH_VARIANTS: dict[str, dict] = {
    "seethrough": {},
    "no-pairwise": {"pairwise": False},
    "single-iteration": {"iterations": 1},
}
#: Baseline method names (``seethrough_pgm.baselines``).
BASELINES: tuple[str, ...] = ("detector", "exemplar")
#: Every method the study knows, in report order.
METHODS: tuple[str, ...] = tuple(SEETHROUGH_VARIANTS) + BASELINES


@dataclass(frozen=True)
class StudyItem:
    """One image of a dataset folder: its stem, image path and annotation path."""

    stem: str
    image: Path
    annotation: Path


def load_items(data: str | Path, limit: int | None = None, order_seed: int | None = 0) -> list[StudyItem]:
    """The images of a ``seethrough synth`` folder (``images/``, ``annotations/``).

    Parameters
    ----------
    data : path
    limit : int, optional
        At most this many images (after ordering).
    order_seed : int or None
        Visit images in the permutation ``default_rng(order_seed).permutation(n)``; None keeps
        the file order.

    Raises
    ------
    FileNotFoundError
        Where the folder, its ``annotations/`` or an annotation's image is missing.
    ValueError
        Where the folder disagrees with its manifest (:func:`check_dataset`), or an image
        returned is outside the caps of :mod:`seethrough_pgm.images` (a decompression bomb, a
        file that is no image, a grey or tiny one), checked from its header alone.
    """
    root = Path(data)
    ann_dir = root / "annotations"
    if not ann_dir.is_dir():
        raise FileNotFoundError(f"{root}: no annotations/ folder (not a `seethrough synth` dataset)")
    anns = sorted(ann_dir.glob("*.json"))
    if not anns:
        raise FileNotFoundError(f"{ann_dir}: no annotation files")
    check_dataset(root, anns)
    items = []
    for a in anns:
        img = root / "images" / (a.stem + ".png")
        if not img.is_file():
            raise FileNotFoundError(f"{img}: image of annotation {a.name} is missing")
        items.append(StudyItem(a.stem, img, a))
    if order_seed is not None:
        perm = np.random.default_rng(order_seed).permutation(len(items))
        items = [items[i] for i in perm]
    if limit is not None:
        if limit < 0:
            raise ValueError(f"limit must be >= 0, got {limit}")
        items = items[:limit]
    for it in items:  # headers only: what run_item decodes is within the caps
        image_size(it.image)
    return items


def _manifest(root: Path) -> dict | None:
    mf = root / "manifest.json"
    if not mf.is_file():
        return None
    try:
        d = json.loads(mf.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{mf}: not a readable manifest ({exc})") from None
    if not isinstance(d, dict) or not isinstance(d.get("files"), list):
        raise ValueError(f"{mf}: not a dataset manifest (no 'files' list)")
    return d


def check_dataset(data: str | Path, anns: Sequence[Path] | None = None) -> dict | None:
    """Refuse a dataset folder that disagrees with its manifest; returns the manifest (None
    where there is none).

    Raises
    ------
    ValueError
        Where a ``seethrough synth`` run into the folder has not finished (its journal is
        there), or the annotation files differ from those the manifest lists (naming the first
        difference), or a listed image is missing.
    """
    root = Path(data)
    if (root / JOURNAL).is_file():
        raise ValueError(f"{root}: a `seethrough synth` run into this folder has not finished "
                         f"({JOURNAL} is there); rerun the same synth command to complete it")
    man = _manifest(root)
    if man is None:
        return None
    anns = sorted((root / "annotations").glob("*.json")) if anns is None else anns
    listed = {Path(str(f.get("annotation", ""))).name for f in man["files"] if isinstance(f, dict)}
    present = {a.name for a in anns}
    if listed != present:
        extra, missing = sorted(present - listed), sorted(listed - present)
        what = (f"annotations/{extra[0]} is not in it" if extra
                else f"its annotations/{missing[0]} is missing")
        raise ValueError(f"{root}: the folder disagrees with its manifest.json (manifest lists "
                         f"{len(listed)} images, annotations/ holds {len(present)}; {what})")
    for f in man["files"]:
        img = root / str(f.get("image", ""))
        if not img.is_file():
            raise ValueError(f"{root}: the folder disagrees with its manifest.json ({img} is missing)")
    return man


def dataset_key(data: str | Path) -> dict:
    """What a dataset's results depend on: ``{"manifest": sha256}`` of its manifest, or
    ``{"files": sha256}`` over the names and bytes of its annotations and images where there is
    no manifest; plus the held-out family the manifest names (None without one)."""
    root = Path(data)
    man = check_dataset(root)
    if man is not None:
        return {"manifest": hashlib.sha256((root / "manifest.json").read_bytes()).hexdigest(),
                "held_out_family": man.get("held_out_family")}
    h = hashlib.sha256()
    for sub, pat in (("annotations", "*.json"), ("images", "*.png")):
        for f in sorted((root / sub).glob(pat)):
            h.update(f"{sub}/{f.name}\0".encode())
            h.update(hashlib.sha256(f.read_bytes()).digest())
    return {"files": h.hexdigest(), "held_out_family": None}


def held_out_family(data: str | Path) -> str:
    """The held-out layout family of a dataset: its manifest's ``held_out_family``; the
    package's :data:`~seethrough_pgm.synth.scenes.HELD_OUT_FAMILY` for a manifest without one
    (or no manifest)."""
    man = _manifest(Path(data))
    fam = man.get("held_out_family") if man else None
    if not fam:
        fam = synth_scenes.HELD_OUT_FAMILY
    return str(fam)


def shipped_data_digest() -> str:
    """sha256 (16 hex) of the shipped templates and pair priors every method builds on (part of
    a method's configuration: refitting either must not reuse old results)."""
    h = hashlib.sha256()
    for sub in ("templates", "priors"):
        for f in sorted((DATA_DIR / sub).glob("*.json")):
            if not f.name.endswith(".report.json"):
                h.update(f"{sub}/{f.name}\0".encode())
                h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()[:16]


def _write_cache(path: Path, text: str) -> None:
    """Atomic write of a cache file; the temporary is named after this host and process
    (``.<name>.<host>.<pid>.tmp``) so a later run can remove a killed writer's leftovers."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{socket.gethostname()}.{os.getpid()}.tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def clean_stale_temporaries(folder: Path) -> list[Path]:
    """Remove the temporaries of dead writers on this host in ``folder``; returns them."""
    host = socket.gethostname()
    gone = []
    if not folder.is_dir():
        return gone
    for f in folder.glob(".*.tmp"):
        parts = f.name.rsplit(".", 3)  # [.name, host, pid, tmp]
        if len(parts) != 4 or parts[1] != host or not parts[2].isdigit():
            continue
        pid = int(parts[2])
        try:
            os.kill(pid, 0)
            continue  # a live writer
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        f.unlink(missing_ok=True)
        gone.append(f)
    return gone


def _plain_params(obj) -> dict:
    """A method object's scalar settings (its full configuration where it has no
    ``get_params``): public attributes that are numbers, strings or booleans."""
    if hasattr(obj, "get_params"):
        return json.loads(json.dumps(obj.get_params(), default=str, sort_keys=True))
    return {k: v for k, v in sorted(vars(obj).items())
            if not k.startswith("_") and isinstance(v, (bool, int, float, str))}


class Study:
    """Runs methods over dataset images with a cache (see the module docstring).

    Parameters
    ----------
    data : path
        A ``seethrough synth`` folder.
    out : path
        Output folder (cache and study record).
    methods : sequence of str
        Names from :data:`METHODS`.
    detector : {"shipped", "simulated"}, path or object
        Keypoint maps for the SeeThrough variants: the shipped CNN reading the images, the
        simulated detector rendering maps from the annotations (tests, development), a keypoint
        weights file, or any object with ``heatmaps(image)``. The cache records which (with
        the weights' sha256).
    config : InferenceConfig, optional
        Base config of the SeeThrough variants (default: the shipped default config).
    method_factory : callable, optional
        ``name -> object with predict(image, camera)`` for the baselines (default:
        ``seethrough_pgm.baselines.make_method``).
    baseline_weights : dict, optional
        ``{"detector": path, "exemplar": path}``: weights / exemplar bank files to load instead
        of the shipped ones (``CenterNetDetector.load`` / ``ExemplarDetector.load``).
    """

    def __init__(self, data: str | Path, out: str | Path, methods: Sequence[str] = METHODS,
                 detector: Any = "shipped", config=None,
                 method_factory: Callable[[str], Any] | None = None,
                 baseline_weights: dict[str, str | Path] | None = None) -> None:
        bad = [m for m in methods if m not in METHODS]
        if bad:
            raise ValueError(f"unknown method {bad[0]!r}; known: {', '.join(METHODS)}")
        if len(set(methods)) != len(methods):
            raise ValueError(f"methods repeat a name: {list(methods)}")
        if not methods:
            raise ValueError("no methods given")
        self.data = Path(data)
        self.out = Path(out)
        self.methods = tuple(methods)
        if isinstance(detector, Path) or (isinstance(detector, str)
                                          and detector not in ("shipped", "simulated")):
            if not Path(detector).is_file():
                raise ValueError(f"detector must be 'shipped', 'simulated' or a keypoint weights "
                                 f"file, got {str(detector)!r}")
            self.detector_name = f"weights {Path(detector)} sha256 {_sha(Path(detector))}"
            detector = Path(detector)
        elif detector == "shipped":
            weights = keypoint_detector.DEFAULT_WEIGHTS
            self.detector_name = "shipped" + (f" sha256 {_sha(weights)}"
                                              if weights.is_file() else "")
        else:
            self.detector_name = detector if isinstance(detector, str) else type(detector).__name__
        self._detector = detector
        if config is None:
            config = _default_config(InferenceConfig)
        self.config = config
        self._factory = method_factory
        self.baseline_weights = {}
        for k, v in (baseline_weights or {}).items():
            if k not in BASELINES:
                raise ValueError(f"baseline_weights: unknown baseline {k!r}; known: {', '.join(BASELINES)}")
            if not Path(v).is_file():
                raise ValueError(f"baseline_weights: {k} file {str(v)!r} does not exist")
            self.baseline_weights[k] = Path(v)
        self._pipeline = None
        self._baselines: dict[str, Any] = {}
        self._data_key: dict | None = None
        #: (stem, error) of images whose cluster task was lost in the last run (not cached)
        self.lost: list[tuple[str, str]] = []
        self._keys: dict[str, str] = {}

    def spec(self) -> dict:
        """The constructor's arguments (what a Dask worker rebuilds this study from)."""
        return {"data": self.data, "out": self.out, "methods": self.methods,
                "detector": self._detector, "config": self.config,
                "method_factory": self._factory, "baseline_weights": dict(self.baseline_weights)}

    # ------------------------------------------------------------------ record
    def record(self, method: str) -> dict:
        """What a method's results depend on: the dataset's content (:func:`dataset_key`) and the
        method's full configuration (the SeeThrough variants: keypoint detector and inference
        config; the baselines: their weights' sha256 and settings)."""
        if self._data_key is None:
            self._data_key = dataset_key(self.data)
        rec = {"schema": "seethrough.study", "version": 2, "method": method,
               "dataset": self._data_key, "data": str(self.data.resolve()),
               "shipped_data": shipped_data_digest()}
        if method in SEETHROUGH_VARIANTS:
            rec["detector"] = self.detector_name
            rec["config"] = self.config.replace(**SEETHROUGH_VARIANTS[method]).to_dict()
        elif method in self.baseline_weights:
            w = self.baseline_weights[method]
            rec["weights"] = f"{w} sha256 {_sha(w)}" + "".join(
                f", {q.name} sha256 {_sha(q)}" for q in _companions(method, w))
        elif self._factory is None:
            rec["weights"] = _shipped_weights(method)
        else:  # a caller's method object: its type and settings
            obj = self._baseline(method)
            rec["method_object"] = {"type": f"{type(obj).__module__}.{type(obj).__qualname__}",
                                    "params": _plain_params(obj)}
        return rec

    def key(self, method: str) -> str:
        """The cache folder name of ``method``: a hash of its record (without the data path,
        so a moved dataset keeps its cache)."""
        if method not in self._keys:
            rec = {k: v for k, v in self.record(method).items() if k != "data"}
            self._keys[method] = hashlib.sha256(
                json.dumps(rec, sort_keys=True, default=str).encode()).hexdigest()[:16]
        return self._keys[method]

    def method_dir(self, method: str) -> Path:
        """``OUT/cache/<method>/<key>``: the results of this method on this dataset."""
        return self.out / "cache" / method / self.key(method)

    @property
    def dirs(self) -> dict[str, Path]:
        """method -> its cache folder (what :func:`evaluate_study` and the report read)."""
        return {m: self.method_dir(m) for m in self.methods}

    def _check_record(self) -> None:
        """Write each method's record into its cache folder (once)."""
        for m in self.methods:
            path = self.method_dir(m) / "method.json"
            if not path.is_file():
                write_json(path, self.record(m), sort_keys=True)

    def cache_path(self, method: str, stem: str) -> Path:
        return self.method_dir(method) / f"{stem}.json"

    def done(self, method: str, stem: str) -> bool:
        """A result is cached (a recorded failure is not done: it is retried)."""
        return self.cache_path(method, stem).is_file()

    def failed(self, method: str, stem: str) -> bool:
        return not self.done(method, stem) and self.cache_path(method, stem).with_suffix(".error").is_file()

    # ------------------------------------------------------------------ methods
    def prepare(self) -> None:
        """Load every method now (weights, banks), so a bad file is refused before any image
        is run; raises ValueError / FileNotFoundError naming it."""
        if any(m in SEETHROUGH_VARIANTS for m in self.methods):
            self._seethrough()
        for m in self.methods:
            if m in BASELINES:
                self._baseline(m)

    def _seethrough(self):
        if self._pipeline is None:
            det = self._detector
            if isinstance(det, Path):
                det = KeypointDetector.load(det)
            elif det == "shipped":
                det = KeypointDetector.load_default()
            elif det == "simulated":
                det = SimulatedDetector(seed=1)
            self._pipeline = SeeThrough(["chair"], detector=det, config=self.config)
        return self._pipeline

    def _baseline(self, name: str):
        if name not in self._baselines:
            factory = self._factory
            if name in self.baseline_weights:
                path = self.baseline_weights[name]
                if name == "detector":
                    self._baselines[name] = detector_baseline.CenterNetDetector.load(path)
                else:
                    self._baselines[name] = exemplar_baseline.ExemplarDetector.load(path)
                return self._baselines[name]
            if factory is None:
                factory = baselines.make_method
            self._baselines[name] = factory(name)
        return self._baselines[name]

    def _heatmaps(self, st, image, ann):
        if isinstance(st.detector, SimulatedDetector):
            return st.detector.heatmaps(ann)
        return st.detector.heatmaps(image)

    def run_item(self, item: StudyItem) -> dict[str, float]:
        """Run every method without a result on one image (failed ones again); returns
        method -> seconds of those that succeeded. Failures are recorded as ``<stem>.error``."""
        todo = [m for m in self.methods if not self.done(m, item.stem)]
        if not todo:
            return {}
        try:
            image = load_image(item.image)
            ann = load_annotation(item.annotation)
        except Exception as exc:  # noqa: BLE001 - a bad image is this image's failure
            for m in todo:
                self._save_error(m, item.stem, exc)
            return {}
        cam = ann.camera
        secs: dict[str, float] = {}
        variants = [m for m in todo if m in SEETHROUGH_VARIANTS]
        if variants:
            st = self._seethrough()
            try:
                t0 = time.perf_counter()
                hm = self._heatmaps(st, image, ann)
                stage = st.propose(hm, cam)
                t_shared = time.perf_counter() - t0
            except Exception as exc:  # noqa: BLE001 - recorded per image, the study goes on
                for m in variants:
                    self._save_error(m, item.stem, exc)
                variants = []
            for m in variants:
                try:
                    t0 = time.perf_counter()
                    mk = st.select(stage, cam, config=self.config.replace(**SEETHROUGH_VARIANTS[m]))
                    secs[m] = t_shared + time.perf_counter() - t0
                    self._save(m, item, mk, secs[m])
                except Exception as exc:  # noqa: BLE001
                    self._save_error(m, item.stem, exc)
        for m in todo:
            if m in SEETHROUGH_VARIANTS:
                continue
            try:
                meth = self._baseline(m)
                t0 = time.perf_counter()
                mk = meth.predict(image, cam)
                secs[m] = time.perf_counter() - t0
                self._save(m, item, mk, secs[m])
            except Exception as exc:  # noqa: BLE001
                self._save_error(m, item.stem, exc)
        return secs

    def _save(self, method: str, item: StudyItem, mockup, seconds: float) -> None:
        inf = dict(mockup.inference)
        inf["study"] = {"method": method, "seconds": round(float(seconds), 4),
                        "detector": self.detector_name}
        mk = replace(mockup, inference=inf, image=str(item.image.name))
        p = self.cache_path(method, item.stem)
        _write_cache(p, json.dumps(mk.to_dict(), indent=1, sort_keys=True, allow_nan=False,
                                   default=_json_default) + "\n")
        with contextlib.suppress(FileNotFoundError):  # an earlier failure, now retried
            p.with_suffix(".error").unlink()

    def _save_error(self, method: str, stem: str, exc: BaseException) -> None:
        p = self.cache_path(method, stem).with_suffix(".error")
        line = f"{type(exc).__name__}: {exc}".splitlines()[0] if str(exc) else type(exc).__name__
        _write_cache(p, line + "\n")

    def items(self, limit: int | None = None, order_seed: int | None = 0) -> list[StudyItem]:
        return load_items(self.data, limit, order_seed)

    def run(self, limit: int | None = None, order_seed: int | None = 0, progress: bool = True,
            deadline: float | None = None, shard: tuple[int, int] = (0, 1),
            scheduler: str | None = None) -> dict:
        """Run over the folder (resuming, retrying failures); returns per method the images
        ``done``, ``failed`` and the ``errors`` (stem -> line) of those still failing.

        ``deadline``: a ``time.time()`` after which no new image is started. ``shard = (i, n)``:
        only every n-th image from the i-th on (of the ordered list), so n processes can share
        one cache (each result file is written atomically). ``scheduler``: a Dask distributed
        address; the images then run on its workers (one task per image, same cache).
        """
        i, n = shard
        if not (n >= 1 and 0 <= i < n):
            raise ValueError(f"shard must be (i, n) with 0 <= i < n, got {shard}")
        items = self.items(limit, order_seed)
        self.prepare()
        self._check_record()
        for m in self.methods:  # what a killed run was writing
            clean_stale_temporaries(self.method_dir(m))
        mine = items[i::n]
        if scheduler is not None:
            res = run_study(self, mine, scheduler, progress=progress, deadline=deadline)
            for m in self.methods:  # what a worker killed on this host was writing
                clean_stale_temporaries(self.method_dir(m))
            self.lost = [(it.stem, err) for it, err in ((a[1], e) for a, e in res["lost"])]
            return self.status(items)
        bar = tqdm(mine, desc="evaluate", unit="img", disable=not progress)
        for it in bar:
            if deadline is not None and time.time() > deadline:
                break
            secs = self.run_item(it)
            if secs:
                bar.set_postfix({m[:6]: f"{s:.1f}s" for m, s in secs.items()})
        bar.close()
        return self.status(items)

    def status(self, items: Sequence[StudyItem] | None = None) -> dict:
        """Per method: images with a result (``done``), failing (``failed``), and the failing
        images' errors (``errors``: stem -> the recorded line)."""
        items = load_items(self.data, None, None) if items is None else items
        out = {}
        for m in self.methods:
            ok = sum(self.done(m, it.stem) for it in items)
            errs = {it.stem: self.cache_path(m, it.stem).with_suffix(".error").read_text().strip()
                    for it in items if self.failed(m, it.stem)}
            out[m] = {"done": ok, "failed": len(errs), "errors": errs}
        return out


def _companions(method: str, path: Path) -> list[Path]:
    """Files a baseline's weights file brings along (read by its loader)."""
    out = [path.with_suffix(".json")]
    if method == "exemplar":
        v = path.with_name("exemplar_views.npz")
        out += [v, v.with_suffix(".json")]
    return [q for q in out if q.is_file() and q != path]


def _shipped_weights(method: str) -> str:
    """``shipped sha256 ...`` of a baseline's shipped files."""
    if method == "detector":
        w = detector_baseline.DEFAULT_WEIGHTS
    else:
        w = exemplar_baseline.DEFAULT_BANK
    if not Path(w).is_file():
        return "shipped (missing)"
    return f"shipped sha256 {_sha(Path(w))}" + "".join(
        f", {q.name} sha256 {_sha(q)}" for q in _companions(method, Path(w)))


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _default_config(cls):
    """The shipped default config where the config module offers one, else the class defaults."""
    loader = getattr(cls, "load_default", None)
    return loader() if loader is not None else cls()


def _family(layout: str, held_out: str | None = None) -> str:
    """``"held_out"`` for the dataset's held-out family (default: the package's), else
    ``"in_family"``."""
    if held_out is None:
        held_out = synth_scenes.HELD_OUT_FAMILY
    return "held_out" if layout == held_out else "in_family"


def cache_dirs(data: str | Path, out: str | Path, methods: Sequence[str]) -> dict[str, Path]:
    """method -> the cache folder under ``out`` made on this dataset (by its content key).

    Raises ValueError where one method has several (made with different configurations): pass
    ``Study.dirs`` to say which."""
    key = dataset_key(data)
    dirs = {}
    for m in methods:
        found = []
        for rp in sorted((Path(out) / "cache" / m).glob("*/method.json")):
            try:
                rec = json.loads(rp.read_text())
            except (OSError, json.JSONDecodeError):
                continue
            if rec.get("dataset") == key:
                found.append(rp.parent)
        if len(found) > 1:
            raise ValueError(f"{Path(out) / 'cache' / m}: {len(found)} caches of {m!r} for this "
                             "dataset (other configurations); choose one with the same options "
                             "as the run that made it")
        dirs[m] = found[0] if found else Path(out) / "cache" / m / "none"
    return dirs


def unproven_rounds(mockup) -> tuple[int, int]:
    """``(rounds, unproven)`` of a mockup: selection rounds recorded in
    ``inference["rounds"]`` and those whose ``status`` is neither OPTIMAL nor EMPTY."""
    rounds = mockup.inference.get("rounds") or []
    rounds = [r for r in rounds if isinstance(r, dict) and "status" in r]
    return len(rounds), sum(str(r["status"]) not in ("OPTIMAL", "EMPTY") for r in rounds)


def evaluate_study(data: str | Path, out: str | Path, methods: Sequence[str],
                   classes: Sequence[str] = ("chair",), common: bool = True,
                   progress: bool = False, dirs: dict[str, Path] | None = None) -> dict:
    """Score the cached results: one :class:`~seethrough_pgm.evaluation.measures.ObjectTable`
    per method, over the images every method has a result for (``common=True``) or each
    method's own images. A failed image is not a result: it is listed, never scored as empty.

    ``dirs``: method -> cache folder (``Study.dirs``); default: the one under ``out`` made on
    this dataset (:func:`cache_dirs`).

    Returns
    -------
    dict with ``tables`` (method -> ObjectTable), ``stems`` (the image stems, table image index
    = position), ``seconds`` (method -> per-image seconds), ``failed`` (method -> stems whose
    run failed and have no result), ``errors`` (method -> stem -> error line), ``layouts``
    (stem -> layout family), ``stale`` (method -> stems whose result was made with another
    config than the cache's record: left out), ``rounds`` (method -> ``{"rounds", "unproven",
    "images"}``: selection rounds and those that ended unproven, over the scored images) and
    ``held_out_family``.
    """
    out = Path(out)
    items = sorted(load_items(data, None, None), key=lambda it: it.stem)
    dirs = cache_dirs(data, out, methods) if dirs is None else dict(dirs)
    held = held_out_family(data)
    have = {}
    stale: dict[str, list] = {m: [] for m in methods}
    failed: dict[str, list] = {m: [] for m in methods}
    errors: dict[str, dict] = {m: {} for m in methods}
    for m in methods:
        rec_path = dirs[m] / "method.json"
        want = json.loads(rec_path.read_text()).get("config") if rec_path.is_file() else None
        have[m] = set()
        for it in items:
            p = dirs[m] / f"{it.stem}.json"
            if p.is_file():
                if want is not None and json.loads(p.read_text()).get("inference", {}).get("config") != want:
                    stale[m].append(it.stem)  # made with another config than the cache's record
                    continue
                have[m].add(it.stem)
            elif p.with_suffix(".error").is_file():
                failed[m].append(it.stem)
                errors[m][it.stem] = p.with_suffix(".error").read_text().strip()
    if common:
        keep = set.intersection(*have.values()) if have else set()
        use = {m: keep for m in methods}
    else:
        use = have
    stems = sorted(set().union(*use.values())) if use else []
    index = {s: i for i, s in enumerate(stems)}
    tables = {m: ObjectTable() for m in methods}
    seconds: dict[str, list] = {m: [] for m in methods}
    rounds = {m: {"rounds": 0, "unproven": 0, "images": 0} for m in methods}
    layouts = {}
    by_stem = {it.stem: it for it in items}
    for s in tqdm(stems, desc="score", unit="img", disable=not progress):
        ann = load_annotation(by_stem[s].annotation)
        cam = ann.camera
        scene = ann.scene
        layouts[s] = scene.layout
        fam = _family(scene.layout, held)
        keep_idx = [a.index for a in ann.objects if scene.objects[a.index].cls in classes]
        bins_of = {a.index: a.occlusion_bin for a in ann.objects}
        gt = SceneObjects.from_scene(Scene(tuple(scene.objects[j] for j in keep_idx)))
        gt_bins = [bins_of[j] for j in keep_idx]
        dims = [scene.objects[j].dims for j in keep_idx]
        orders = [symmetry_order(c, d) for c, d in zip(gt.classes, dims, strict=True)]
        corners = box_corners(scene.objects)
        for m in methods:
            if s not in use[m]:
                continue
            mk = SceneMockup.load(dirs[m] / f"{s}.json")
            res = mk.scene_objects()._keep(tuple(classes))
            seconds[m].append(float(mk.inference.get("study", {}).get("seconds", np.nan)))
            nr, nu = unproven_rounds(mk)
            rounds[m]["rounds"] += nr
            rounds[m]["unproven"] += nu
            rounds[m]["images"] += bool(nu)
            own = occlusion_bins(occlusion_of_boxes(cam, box_corners_3d(res.boxes), corners)) \
                if len(res) else []
            rows = object_rows(res, gt, cam, truth_orders=orders)
            tables[m].add_image(index[s], rows, res.classes, gt.classes, gt_bins, own, fam)
    return {"tables": tables, "stems": stems, "seconds": seconds, "failed": failed,
            "errors": errors, "layouts": layouts, "stale": stale, "rounds": rounds,
            "held_out_family": held, "dirs": {m: str(d) for m, d in dirs.items()}}
