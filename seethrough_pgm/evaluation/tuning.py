"""Hyper-parameter tuning of SeeThrough by TPE (optuna), on LocAng F1 of val scenes, never test.

The paper tuned its parameters with HyperOpt's Tree of Parzen Estimators on LocAng over 10
annotated scenes kept for the purpose. Here: :func:`tune` runs optuna's ``TPESampler`` (seeded)
over :data:`SPACE` (tau_m, tau_u, beta and the term weights) on the first ``n_scenes`` images
of a **val** folder (``seethrough synth --split val``; a folder whose manifest says
``test`` is refused), maximising the full method's pooled LocAng F1. Keypoint maps are computed
once per scene; candidates once per distinct ``(tau_m, tau_u)`` (both on a grid, so trials
share them); each trial then runs only the inference.

Example::

    seethrough tune --data data/val --scenes 10 --trials 40 --seed 0 \\
        --out seethrough_pgm/data/config/default.json
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from seethrough_pgm.evaluation.measures import ObjectTable, object_rows
from seethrough_pgm.evaluation.metrics import SceneObjects
from seethrough_pgm.evaluation.study import load_items
from seethrough_pgm.inference.config import InferenceConfig
from seethrough_pgm.keypoints import KeypointDetector, SimulatedDetector
from seethrough_pgm.keypoints.detector import load_image
from seethrough_pgm.objects import ObjectClass
from seethrough_pgm.pipeline import SeeThrough
from seethrough_pgm.world.schema import Scene, load_annotation

__all__ = ["SPACE", "TuningResult", "check_split", "tune"]

#: name -> (kind, low, high, step): "float" uniform on a grid of ``step`` (None: continuous),
#: "log" log-uniform.
SPACE: dict[str, tuple] = {
    "tau_m": ("float", 0.2, 0.6, 0.1),
    "tau_u": ("float", 4.5, 7.5, 1.0),
    "beta": ("log", 0.1, 3.0, None),
    "w_pair": ("log", 0.25, 4.0, None),
    "w_context": ("log", 0.25, 4.0, None),
    "unary_bias": ("float", -3.0, 1.0, None),
}


class TuningResult(dict):
    """``best`` (config changes), ``best_f1``, ``baseline_f1`` (the untuned config), ``trials``
    (list of ``{"params", "f1", "seconds"}``), ``scenes`` (image stems), ``data``."""


def check_split(data: str | Path) -> str:
    """The split named by ``data/manifest.json``; raises ValueError for the test split."""
    mf = Path(data) / "manifest.json"
    split = "unknown"
    if mf.is_file():
        split = json.loads(mf.read_text()).get("split", "unknown")
    if split == "test":
        raise ValueError(f"{data}: this is the test split; tune on the val split only")
    return split


def _suggest(trial, space: Mapping[str, tuple]) -> dict[str, float]:
    out = {}
    for name, (kind, lo, hi, step) in space.items():
        if kind == "log":
            out[name] = trial.suggest_float(name, lo, hi, log=True)
        elif kind == "float":
            out[name] = trial.suggest_float(name, lo, hi, step=step)
        else:
            raise ValueError(f"SPACE[{name!r}]: unknown kind {kind!r}")
    return out


def tune(data: str | Path, n_scenes: int = 10, n_trials: int = 40, seed: int = 0,
         detector: Any = "shipped", base_config=None, space: Mapping[str, tuple] | None = None,
         progress: bool = True, time_budget_s: float | None = None) -> TuningResult:
    """TPE search of ``space`` maximising LocAng F1 of the full method on ``n_scenes`` val images.

    Parameters
    ----------
    data : path
        A val folder of ``seethrough synth``.
    n_scenes : int
        The first ``n_scenes`` images (file order) are the tuning scenes.
    n_trials : int
        TPE trials (the first is the base config itself, so the result never loses to it).
    seed : int
        Sampler seed.
    detector : "shipped", "simulated" or an object with ``heatmaps``
    base_config : InferenceConfig, optional
        Fields not searched keep these values (default: the class defaults).
    time_budget_s : float, optional
        Stop starting trials after this many seconds.
    """
    try:
        import optuna
    except ImportError as exc:  # optional extra
        raise ImportError(
            "tuning needs optuna, an optional extra: pip install 'seethrough-pgm[tune]'"
        ) from exc

    split = check_split(data)
    if n_scenes < 1 or n_trials < 1:
        raise ValueError(f"n_scenes and n_trials must be >= 1, got {n_scenes}, {n_trials}")
    space = dict(SPACE if space is None else space)
    base = base_config or InferenceConfig()
    items = load_items(data, n_scenes, order_seed=None)
    chair = ObjectClass.load("chair")
    if detector == "shipped":
        det = KeypointDetector.load_default()
    elif detector == "simulated":
        det = SimulatedDetector(seed=1)
    else:
        det = detector
    scenes = []
    for it in items:
        ann = load_annotation(it.annotation)
        hm = det.heatmaps(ann) if isinstance(det, SimulatedDetector) else det.heatmaps(load_image(it.image))
        sc = ann.scene
        keep = [a.index for a in ann.objects if sc.objects[a.index].cls == "chair"]
        gt = SceneObjects.from_scene(Scene(tuple(sc.objects[j] for j in keep)))
        scenes.append((ann.camera, hm, gt))
    stages: dict[tuple, list] = {}

    def score(cfg) -> float:
        key = (cfg.tau_m, cfg.tau_u)
        st = SeeThrough([chair], detector=det, config=cfg)
        if key not in stages:
            stages[key] = [st.propose(hm, cam) for cam, hm, _ in scenes]
        tb = ObjectTable()
        for i, ((cam, _, gt), stage) in enumerate(zip(scenes, stages[key], strict=True)):
            res = st.select(stage, cam, config=cfg).scene_objects()
            tb.add_image(i, object_rows(res, gt, cam), res.classes, gt.classes, [None] * len(gt),
                         [None] * len(res), "in_family")
        f = tb.measures()["locang"]["f1"]
        return float(np.nan_to_num(f))

    trials = []
    t_start = time.time()

    def objective(trial) -> float:
        params = _suggest(trial, space)
        t0 = time.perf_counter()
        f = score(base.replace(**params))
        trials.append({"params": params, "f1": f, "seconds": round(time.perf_counter() - t0, 2)})
        return f

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=seed))
    # the first trial is the base config (rounded onto the grid), so tuning never loses to it
    first = {}
    for name, (_kind, lo, hi, step) in space.items():
        v = getattr(base, name)
        if v is None:
            v = {"tau_m": 0.3, "tau_u": chair.n_keypoints - 1.5}.get(name, lo)
        v = float(np.clip(v, lo, hi))
        if step:
            v = lo + round((v - lo) / step) * step
        first[name] = v
    study.enqueue_trial(first)
    baseline_f1 = None
    bar = tqdm(total=n_trials, desc="tune", unit="trial", disable=not progress)
    for _ in range(n_trials):
        if time_budget_s is not None and time.time() - t_start > time_budget_s and trials:
            break
        study.optimize(objective, n_trials=1)
        if baseline_f1 is None:
            baseline_f1 = trials[0]["f1"]
        bar.update(1)
        bar.set_postfix(best=f"{study.best_value:.3f}")
    bar.close()
    best = dict(study.best_params)
    for name, spec in space.items():
        if spec[3]:
            best[name] = round(best[name], 6)
    return TuningResult(best=best, best_f1=float(study.best_value), baseline_f1=baseline_f1,
                        trials=trials, scenes=[it.stem for it in items], data=str(data),
                        split=split, seed=seed, n_trials=len(trials),
                        detector=detector if isinstance(detector, str) else type(detector).__name__)
