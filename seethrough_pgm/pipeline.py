"""The SeeThrough pipeline: image + camera -> keypoint maps -> candidates -> scene mockup.

>>> st = SeeThrough()                                   # doctest: +SKIP
>>> mockup = st.predict(image, camera)                 # doctest: +SKIP
>>> print(mockup.summary())                            # doctest: +SKIP

Stages (each timed, times in ``mockup.inference["timings"]``):

1. ``detect``: the detector's keypoint maps of every class (one forward pass);
2. ``peaks``: local maxima above ``tau_m`` per channel;
3. ``candidates``: ``seethrough_pgm.candidates.generate_candidates`` per class;
4. ``inference``: ``seethrough_pgm.inference.infer`` (rounds of MAP selection and refit);
5. ``mockup``: nearest database model per object, boxes, the :class:`SceneMockup`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

import solvers
from seethrough_pgm.candidates import (
    CandidateConfig,
    Candidates,
    generate_candidates,
    refine_candidates,
)
from seethrough_pgm.inference import InferenceConfig, InferenceResult, infer
from seethrough_pgm.inference.evidence import describe, gather
from seethrough_pgm.keypoints import Heatmaps, peaks
from seethrough_pgm.keypoints.detector import KeypointDetector, as_rgb_uint8
from seethrough_pgm.keypoints.protocol import Detector, detector_sigma
from seethrough_pgm.objects import ObjectClass
from seethrough_pgm.objects.prior import relative_pose
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.mockup import MockupObject, SceneMockup
from seethrough_pgm.world.schema import Pose

__all__ = ["PriorDensity", "SeeThrough", "block_from_candidates", "scaled_camera",
           "scaled_candidates", "scaled_stage", "stack_heatmaps"]


def block_from_candidates(c: Candidates) -> Candidates:
    """The candidates themselves: inference takes :class:`~seethrough_pgm.candidates.Candidates`
    as they are (the old ``CandidateBlock`` view is gone; kept for users' code)."""
    return c


class PriorDensity:
    """Adapts a ``prior.PairPrior`` to inference's ``log_ratio`` (see ``inference.PairDensity``).

    ``log_ratio(a, b) = log(g(a, b) / g_peak)``: the prior's density of the pair's relative
    pose over the mixture's peak density, symmetrised as the mean of the two directions'
    log-ratios (the prior is fitted on both orderings of every pair). Where the reverse prior
    (b's class as frame) is given it scores the reverse direction.
    """

    def __init__(self, prior, reverse=None) -> None:
        self.prior = prior
        self.reverse = reverse if reverse is not None else prior
        self._peak = _log_peak(prior)
        self._peak_rev = _log_peak(self.reverse)

    def log_ratio(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        fwd = _pair_log_density(self.prior, a, b) - self._peak
        rev = _pair_log_density(self.reverse, b, a) - self._peak_rev
        return 0.5 * (fwd + rev)


def _pair_log_density(prior, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """log density of object b's pose relative to object a (poses ``(x, z, theta, s)``)."""
    return np.asarray(prior.score_samples(relative_pose(a, b)), float)


def _log_peak(prior) -> float:
    """Log of the mixture's peak density (the prior's ``peak_log_density_``)."""
    return float(prior.peak_log_density_)


class SeeThrough:
    """Find objects (chairs by default) in one image.

    Parameters
    ----------
    object_classes : sequence of ObjectClass or str
        Classes to find (default: the shipped chair class).
    detector : Detector, optional
        Anything with ``heatmaps(image) -> Heatmaps``
        (:class:`seethrough_pgm.keypoints.protocol.Detector`; its optional ``peaks`` and
        ``sigma`` / ``sigma_map`` are documented there); default: the shipped
        ``KeypointDetector``, loaded on first use (not by the constructor: a pipeline fed
        heatmaps with ``config.sigma``, ``tau_m`` and ``nms_radius`` set never loads it).
    priors : mapping, optional
        ``(class_a, class_b) -> PairPrior`` (prior with class_a as frame); default: the classes'
        own ``pair_priors``.
    solver : str or solvers.Solver, optional
        The MAP solver: a registered name (its parameters from ``solver_params``, else the
        config's where the solver takes them) or a configured ``solvers.Solver`` object, used
        as it is; either overrides ``config.solver`` (the config records the object's name and
        ``get_params()``).
    solver_params : mapping, optional
        With a solver name: its keyword hyper-parameters (replace ``config.solver_params``).
    config : InferenceConfig, optional
    candidate_config : candidates.CandidateConfig, optional
        Base of the candidate stage's config (default its defaults); ``config.candidates``
        and ``config.tau_u`` are applied on top.
    evidence : sequence of EvidenceSource, optional
        More networks whose verdict enters the unaries (:mod:`seethrough_pgm.inference.evidence`;
        e.g. :class:`seethrough_pgm.baselines.evidence.DetectorEvidence`), run by
        :meth:`predict` on the image (not by :meth:`predict_heatmaps`, which has no image).
    """

    def __init__(
        self,
        object_classes: Sequence[Any] | None = None,
        detector: Any = None,
        priors: Mapping | None = None,
        solver: str | solvers.Solver | None = None,
        config: InferenceConfig | None = None,
        candidate_config: CandidateConfig | None = None,
        solver_params: Mapping[str, Any] | None = None,
        evidence: Sequence[Any] | None = None,
    ) -> None:
        config = config or InferenceConfig.load_default()
        self.solver: solvers.Solver | None = None
        if isinstance(solver, solvers.Solver):
            if solver_params is not None:
                raise ValueError("solver_params go with a solver name, not a Solver object")
            self.solver = solver
            config = config.replace(solver=solver.name or type(solver).__name__,
                                    solver_params=solver.get_params())
        elif solver is not None or solver_params is not None:
            ch: dict[str, Any] = {}
            if solver is not None:
                ch["solver"] = solver
            if solver_params is not None:
                ch["solver_params"] = dict(solver_params)
            config = config.replace(**ch)
        if self.solver is None and config.solver not in solvers.registered():
            raise ValueError(f"unknown solver {config.solver!r}; registered: {solvers.registered()}")
        self.config = config
        classes = []
        for c in object_classes or ["chair"]:
            classes.append(c if isinstance(c, ObjectClass) else ObjectClass.load(str(c)))
        if len({c.name for c in classes}) != len(classes):
            raise ValueError(f"object classes repeat a name: {[c.name for c in classes]}")
        self.object_classes = tuple(classes)
        self._detector = detector
        self.evidence = tuple(evidence or ())
        raw = {}
        if priors is None:
            names = {c.name for c in classes}
            for c in classes:
                for other, p in c.pair_priors.items():
                    if other in names:
                        raw[(c.name, other)] = p
        else:
            for k, p in priors.items():
                a, b = k if isinstance(k, tuple) else str(k).split("-", 1)
                raw[(a, b)] = p
        self.raw_priors = raw
        self.priors = {}
        for (a, b), p in raw.items():
            if (b, a) in self.priors:
                continue
            self.priors[(a, b)] = PriorDensity(p, raw.get((b, a)) if a != b else None) \
                if a == b or (b, a) in raw else _OneWay(p)
        self.candidate_config = config.candidate_config(candidate_config or CandidateConfig())

    @property
    def detector(self) -> Detector:
        """The detector (the shipped ``KeypointDetector`` is loaded here, on first use)."""
        if self._detector is None:
            self._detector = KeypointDetector.load_default()
        return self._detector

    @detector.setter
    def detector(self, value: Detector) -> None:
        self._detector = value

    # ------------------------------------------------------------------ stages
    def _channels(self, hm, obj):
        if hm.classes:
            return hm.select(obj.channels, cls=obj.name)
        return hm.select(obj.channels)

    def _sigma(self, hm) -> float:
        if self.config.sigma is not None:
            return float(self.config.sigma)
        return detector_sigma(self.detector, hm)

    def _peaks(self, hm):
        kw = {}
        if self.config.tau_m is not None:
            kw["threshold"] = self.config.tau_m
        if self.config.nms_radius is not None:
            kw["nms_radius"] = self.config.nms_radius
        if self._detector is None and len(kw) == 2:
            # the shipped detector's peaks with both given are these: no need to load it
            return peaks(hm, kw["threshold"], kw["nms_radius"])
        if hasattr(self.detector, "peaks"):
            return self.detector.peaks(hm, **kw)
        return peaks(hm, kw.get("threshold", 0.3), kw.get("nms_radius", 8.0 * hm.image_size[0] / 320))

    def predict(self, image, camera, *, return_details: bool = False,
                estimate_height: bool = False):
        """The scene mockup of one image.

        Parameters
        ----------
        image : array [H, W, 3] uint8 (or float in [0, 1]) or path
        camera : Camera
            Its ``width`` x ``height`` must equal the image's size.
        return_details : bool
            Also return a dict with heatmaps, peaks, candidates and the InferenceResult.
        estimate_height : bool
            Treat the camera's eye height as a guess and estimate it with the selection
            (see :meth:`select`).

        Raises
        ------
        ValueError
            For a bad image, or image and camera sizes that disagree.
        """
        img = as_rgb_uint8(image)
        H, W = img.shape[:2]
        if (W, H) != tuple(camera.size):
            raise ValueError(f"image is {W}x{H} but the camera is {camera.width}x{camera.height}")
        t = time.perf_counter()
        hm_all = self.detector.heatmaps(img)
        t_det = time.perf_counter() - t
        ev = None
        if self.evidence:
            t = time.perf_counter()
            ev = gather(self.evidence, img, camera)
            t_det += time.perf_counter() - t
        return self.predict_heatmaps(hm_all, camera, return_details=return_details,
                                     estimate_height=estimate_height, _t_detect=t_det, _evidence=ev)

    def predict_heatmaps(self, heatmaps, camera, *, return_details: bool = False,
                         estimate_height: bool = False, _t_detect: float = 0.0, _evidence=None):
        """The scene mockup from keypoint maps already computed (e.g. by a simulated detector).

        ``heatmaps`` holds the channels of every class (see :func:`stack_heatmaps` to combine
        per-class maps); its ``image_size`` must equal the camera's.
        """
        stage = self.propose(heatmaps, camera)
        stage["timings"]["detect"] = _t_detect
        if _evidence:
            stage["evidence"] = _evidence
        if not estimate_height:
            return self.select(stage, camera, return_details=return_details)
        out = self.select(stage, camera, return_details=return_details, estimate_height=True)
        mk = out[0] if return_details else out
        h0, h1 = float(camera.center[1]), float(mk.inference["eye_height"]["value"])
        if abs(h1 / h0 - 1.0) <= self.height_repropose:
            return out
        # the candidates were fitted at the wrong height, their scales pulled towards 1 by the
        # fit's regulariser: fit them again from the estimate, and estimate once more
        cam1 = scaled_camera(camera, h1 / h0)
        stage1 = self.propose(heatmaps, cam1)
        stage1["timings"]["detect"] = _t_detect
        if _evidence:
            stage1["evidence"] = _evidence
        stage1["timings"]["candidates_first_height"] = stage["timings"]["candidates"]
        out1 = self.select(stage1, cam1, return_details=return_details, estimate_height=True)
        mk1 = out1[0] if return_details else out1
        eh = mk1.inference["eye_height"]
        eh["first_estimate"] = {k: v for k, v in mk.inference["eye_height"].items()}
        eh["initial"] = round(h0, 4)
        return out1

    def propose(self, heatmaps, camera) -> dict:
        """Stages 2-3: per-class maps, peaks and candidates (reusable across configs).

        Returns a dict with ``heatmaps``, ``peaks``, ``candidates`` (class -> value) and
        ``timings``.
        """
        hm_all = heatmaps
        if tuple(hm_all.image_size) != tuple(camera.size):
            raise ValueError(f"heatmaps are for a {hm_all.image_size[0]}x{hm_all.image_size[1]} image "
                             f"but the camera is {camera.width}x{camera.height}")
        tm: dict[str, float] = {"detect": 0.0}
        hms, pks, cands = {}, {}, {}
        t = time.perf_counter()
        for obj in self.object_classes:
            hms[obj.name] = self._channels(hm_all, obj)
            pks[obj.name] = self._peaks(hms[obj.name])
        tm["peaks"] = time.perf_counter() - t
        t = time.perf_counter()
        for obj in self.object_classes:
            cands[obj.name] = generate_candidates(obj, camera, pks[obj.name], hms[obj.name],
                                                  self.candidate_config)
        tm["candidates"] = time.perf_counter() - t
        return {"heatmaps": hms, "peaks": pks, "candidates": cands, "timings": tm}

    def select(self, stage: dict, camera, *, config: InferenceConfig | None = None,
               return_details: bool = False, estimate_height: bool = False):
        """Stage 4-5: inference over the candidates of :meth:`propose`, and the mockup.

        ``config`` overrides the pipeline's inference config for this call (ablations on the
        same candidates). With ``return_details`` the details' ``result.graphs`` hold each
        round's factor graph (:class:`seethrough_pgm.inference.RoundGraph`).

        ``estimate_height``: the camera's eye height is a guess (e.g. the paper's 1.8 m) to be
        estimated with the selection: a scene seen from eye height ``k h`` with objects ``k``
        times larger gives the same image, so the candidates and the camera are rescaled by
        ``k`` until the selected objects' median scale is the class's typical size (scale 1:
        the template's mean model), selection and estimate alternating (at most
        :attr:`height_rounds` times). The mockup's camera is the rescaled one, and
        ``inference.eye_height`` records the value, its source and the rounds.
        """
        cfg = config or self.config
        tm = dict(stage["timings"])
        t = time.perf_counter()
        if not estimate_height:
            res = self._infer(stage, camera, cfg, return_details)
            height = {"value": round(float(camera.center[1]), 4), "source": "given"}
        else:
            res, camera, height = self._infer_with_height(stage, camera, cfg, return_details)
        tm["inference"] = time.perf_counter() - t
        t = time.perf_counter()
        mockup = self._mockup(res, camera, cfg, {n: len(c) for n, c in stage["candidates"].items()})
        mockup.inference["eye_height"] = height
        if stage.get("evidence"):
            mockup.inference["evidence"] = describe(stage["evidence"])
        tm["mockup"] = time.perf_counter() - t
        mockup.inference["timings"] = {k: round(v, 4) for k, v in tm.items()}
        if return_details:
            return mockup, {"heatmaps": stage["heatmaps"], "peaks": stage["peaks"],
                            "candidates": stage["candidates"], "result": res, "camera": camera}
        return mockup

    #: Bounds (metres) of an estimated eye height; an estimate outside is clipped and flagged.
    height_bounds: tuple[float, float] = (0.8, 2.5)
    #: Most selection rounds when estimating the eye height.
    height_rounds: int = 3
    #: Where the first estimate moves the eye height by more than this fraction, the
    #: candidates are fitted again from it (:meth:`predict_heatmaps`).
    height_repropose: float = 0.05

    def _infer_with_height(self, stage: dict, camera, cfg, keep_graphs: bool):
        h0 = float(camera.center[1])
        lo, hi = self.height_bounds
        k, clipped, tries = 1.0, False, []
        for _ in range(self.height_rounds):
            cam_k = scaled_camera(camera, k)
            res = self._infer(scaled_stage(stage, k), cam_k, cfg, keep_graphs)
            scales = np.concatenate([b.poses[:, 3] for b in res.selected])
            tries.append({"height": round(h0 * k, 4), "selected": int(len(scales)),
                          "median_scale": round(float(np.median(scales)), 4) if len(scales) else None})
            if not len(scales):
                break
            # at world scale k the objects have scale k * s0; scale 1 (the class's typical
            # size) wants the world scaled by k / median
            raw = h0 * k / float(np.median(scales))
            clipped = not lo <= raw <= hi
            k_new = float(np.clip(raw, lo, hi)) / h0
            if abs(k_new / k - 1.0) < 0.01:
                break
            k = k_new
        measured = bool(tries[-1]["selected"])
        height = {
            "value": round(float(cam_k.center[1]), 4),
            "source": "estimated" if measured else "default: nothing selected to measure",
            "initial": round(h0, 4),
            "bounds": list(self.height_bounds),
            "clipped": bool(measured and clipped),
            "rounds": tries,
        }
        return res, cam_k, height

    def _infer(self, stage: dict, camera, cfg, keep_graphs: bool) -> InferenceResult:
        hms, cands = stage["heatmaps"], stage["candidates"]

        def make_refit(obj):
            def refit(rows: Candidates, fixed: Sequence[Candidates]) -> Candidates:
                fx = [f for f in fixed if len(f) and f.name in obj.pair_priors]
                if not fx:
                    return rows
                return refine_candidates(obj, camera, hms[obj.name], rows, self.candidate_config,
                                         fixed=Candidates.concatenate(fx), priors=obj.pair_priors,
                                         filter=False)
            return refit

        sig = {n: self._sigma(hms[n]) for n in hms}
        # a configured Solver object solves as it is, unless a call's config names another
        solver = self.solver if self.solver is not None and cfg.solver == self.config.solver \
            and cfg.solver_params == self.config.solver_params else None
        return infer({o.name: cands[o.name] for o in self.object_classes}, hms, camera, self.priors,
                     cfg, sigma=sig, refit={o.name: make_refit(o) for o in self.object_classes},
                     keep_graphs=keep_graphs, solver=solver, evidence=stage.get("evidence"))

    def _mockup(self, res: InferenceResult, camera, cfg, n_cands) -> SceneMockup:
        objs = []
        for ci, name in enumerate(res.classes):
            obj = next(o for o in self.object_classes if o.name == name)
            b = res.selected[ci]
            if len(b) == 0:
                continue
            tpl = obj.template
            idx, _ = tpl.nearest(b.p[:, : obj.n_shape])
            ids = tpl.database_ids_ if getattr(tpl, "database_ids_", None) else obj.model_ids
            for i in range(len(b)):
                x, z, th, s = b.poses[i]
                box = b.boxes[i]
                dims = (2 * box[2] / s, (box[6] - box[5]) / s, 2 * box[3] / s)
                objs.append(MockupObject(
                    cls=name, pose=_pose(x, z, th, s), dims=dims, model_id=str(ids[int(idx[i])]),
                    score=float(res.scores[ci][i]), shape=tuple(b.p[i, : obj.n_shape]),
                    box=box, iteration=int(res.iteration[ci][i]), keypoints_3d=b.keypoints_3d[i],
                    energy=float(res.energies[ci][i]),
                ))
        info = {
            "config": cfg.to_dict(),
            "classes": list(res.classes),
            "candidates": n_cands,
            "rounds": res.stats,
        }
        return SceneMockup(tuple(objs), camera=camera, inference=info)


class _OneWay:
    """Cross-class prior given in one direction only (frame class a)."""

    def __init__(self, prior) -> None:
        self.prior = prior
        self._peak = _log_peak(prior)

    def log_ratio(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return _pair_log_density(self.prior, a, b) - self._peak


def scaled_camera(camera, k: float):
    """The camera of the world scaled by ``k`` about its origin: same image of a ``k``-times
    larger scene, eye height ``k`` times the camera's."""
    if k == 1.0:
        return camera
    return Camera(camera.width, camera.height, camera.K, camera.R, np.asarray(camera.t) * k)


def scaled_candidates(c, k: float):
    """``candidates.Candidates`` of the world scaled by ``k``: positions, scales and 3D
    keypoints times ``k``; projections, shapes and losses unchanged."""
    if k == 1.0 or not len(c):
        return c
    return dataclasses.replace(c, x=c.x * k, z=c.z * k, scale=c.scale * k,
                               keypoints_3d=c.keypoints_3d * k)


def scaled_stage(stage: dict, k: float) -> dict:
    """A :meth:`SeeThrough.propose` stage with its candidates in the world scaled by ``k``."""
    if k == 1.0:
        return stage
    return {**stage, "candidates": {n: scaled_candidates(c, k) for n, c in stage["candidates"].items()}}


def _pose(x, z, th, s):
    return Pose(float(x), float(z), float(th), float(s))


def stack_heatmaps(items: Sequence[Any]):
    """One ``Heatmaps`` from several (same image and transform), channels concatenated.

    Each item's channels keep their class (``classes``; an item without classes must name
    its class through a ``cls`` attribute of the producer, passed as ``(heatmaps, cls)``).
    """
    maps, chans, classes = [], [], []
    first = None
    for it in items:
        hm, cls = it if isinstance(it, tuple) else (it, None)
        if first is None:
            first = hm
        if hm.maps.shape[1:] != first.maps.shape[1:] or hm.scale != first.scale or \
                hm.offset != first.offset or hm.image_size != first.image_size:
            raise ValueError("stack_heatmaps needs maps of one image with one transform")
        maps.append(hm.maps)
        chans.extend(hm.channels)
        if hm.classes:
            classes.extend(hm.classes)
        elif cls is not None:
            classes.extend([cls] * len(hm.channels))
        else:
            raise ValueError("stack_heatmaps: maps without classes need (heatmaps, cls)")
    return Heatmaps(np.concatenate(maps).astype(np.float32), tuple(chans), first.image_size,
                    stride=first.stride, scale=first.scale, offset=first.offset,
                    classes=tuple(classes))
