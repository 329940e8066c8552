"""One configuration object for SeeThrough's scene inference.

Every parameter of stage (iii) and the thresholds it passes to the earlier stages live in
:class:`InferenceConfig`, with the paper's values where the paper gives them (``delta_r`` = 1.5 m,
``n_mixture`` is the prior's, not ours) and stated choices elsewhere. ``None`` for a stage's
threshold means "the value shipped with that stage" (the detector's ``tau_m``, the candidate
generator's ``tau_u``). Tuned values are tuned on the val split only and saved with :meth:`save`.

JSON layout: ``{"schema": "seethrough.config", "version": 1, ...fields}``; unknown keys and
wrong types raise :class:`ValueError` naming the key.

Examples
--------
>>> cfg = InferenceConfig(beta=0.5)
>>> InferenceConfig.from_dict(cfg.to_dict()) == cfg
True
>>> cfg.replace(iterations=1).iterations
1
>>> InferenceConfig() == InferenceConfig.load_default()
True
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import solvers
from seethrough_pgm.candidates.config import CandidateConfig

__all__ = ["CONFIG_SCHEMA", "CONFIG_VERSION", "DEFAULT_CONFIG_PATH", "PAPER_PRIOR", "FrozenDict",
           "InferenceConfig"]

CONFIG_SCHEMA = "seethrough.config"
CONFIG_VERSION = 1
#: The shipped default config (tuned on val by ``seethrough tune``; the command and trials are
#: in ``default.tuning.json`` beside it). Absent: the class defaults.
DEFAULT_CONFIG_PATH = Path(__file__).resolve().parents[1] / "data" / "config" / "default.json"


#: The scene-term fields of the paper's configuration (:meth:`InferenceConfig.paper`): its
#: energy (no floor) with the weights chosen for it on val (the default before issue 20).
PAPER_PRIOR = {"pair_floor": 0.0, "pair_floor_facing_distance": 0.0, "beta": 0.25,
               "pair_neutral": 0.5, "w_pair": 0.25, "w_context": 0.25}


class FrozenDict(Mapping):
    """A read-only, hashable mapping (the config's ``solver_params`` and ``candidates``).

    Equal to a ``dict`` with the same items; ``dict(m)`` gives a mutable copy.

    >>> m = FrozenDict({"time_limit": 300.0})
    >>> m == {"time_limit": 300.0}, hash(m) == hash(FrozenDict(time_limit=300.0))
    (True, True)
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._d = dict(*args, **kwargs)

    def __getitem__(self, key: Any) -> Any:
        return self._d[key]

    def __iter__(self) -> Iterator:
        return iter(self._d)

    def __len__(self) -> int:
        return len(self._d)

    def __hash__(self) -> int:
        return hash(frozenset(self._d.items()))

    def __eq__(self, other: object) -> bool:
        return dict(self._d) == dict(other) if isinstance(other, Mapping) else NotImplemented

    def __repr__(self) -> str:
        return f"FrozenDict({self._d!r})"

    def __reduce__(self):
        return (FrozenDict, (self._d,))


def _frozen(v: Any) -> Any:
    """Lists (JSON arrays) as tuples, nested ones too."""
    return tuple(_frozen(x) for x in v) if isinstance(v, (list, tuple)) else v


@dataclass(frozen=True)
class InferenceConfig:
    """Parameters of candidate selection and the iterations (paper, Section "Scene Inference").

    The class defaults are the shipped default (:meth:`load_default`, ``data/config/default.json``):
    ``InferenceConfig() == InferenceConfig.load_default()``. Instances are immutable and
    hashable: ``solver_params`` and ``candidates`` are read-only mappings (:class:`FrozenDict`,
    JSON arrays in ``candidates`` as tuples); change a copy with :meth:`replace`.

    Attributes
    ----------
    tau_m : float or None
        Peak threshold on the keypoint maps (paper's tau_m; default 0.3, the shipped
        detector's); None: the detector's own default.
    nms_radius : float or None
        Peak non-maximum-suppression radius in image pixels; None: the detector's default.
    tau_u : float or None
        Candidate acceptance threshold on the refinement loss L (paper's tau_u; default 6.5,
        the candidate generator's ``K - 1.5`` for the 8 keypoints of the shipped chair); None:
        the candidate generator's default for the class.
    max_candidates : int
        At most this many candidates (lowest L first) enter the factor graph per class.
    beta : float
        Exponent in the refined-selection unary ``-sum_k logit(q(o_i, o*_k) ** beta)``
        (paper's beta, value not given there).
    pair_floor : float
        The arrangement-agnostic floor of the pairwise and context terms, in [0, 1]: a pair's
        prior value enters the logit as ``q = (f r + x) / (1 + f r + x)``, ``x = g /
        pair_neutral``, so its energy is ``-log(f r + x)`` (``-logit`` of the paper at ``f =
        0``). ``f r`` is a broad component beside the fitted mixture that knows only how close
        chairs stand (``r``, :func:`seethrough_pgm.inference.graph.floor_profile`: 0 closer
        than ``pair_floor_min_distance``, 1 from 0.1 m farther on): a pair at a plausible
        distance that the mixture finds unusual costs at most ``-log f`` (0 at ``f = 1``:
        neutral, a supported one is rewarded), where the paper's term charges it up to the
        clip; a pair too close is charged as by the paper. 0 is the paper's energy
        (:meth:`paper`). Default 0.5 with ``beta`` 1.0: chosen on val leave-one-family-out
        (each val family scored with a prior fitted without it; ``benchmarks/lofo.py``,
        ``benchmarks/results/prior_v2/``), never on test.
    pair_floor_min_distance : float
        Metres; see ``pair_floor``. Chairs of the scene database never stand closer than about
        0.43 m (centre to centre) in any family.
    pair_floor_facing_distance : float
        Metres; chairs nearer than this whose azimuths differ by more than 90 degrees get no
        floor (see ``pair_floor``); 0: off.
    pair_neutral : float
        Relative prior density (density / peak density) at which a pair costs nothing: the
        prior's value enters the logit as ``q = g / (g + pair_neutral)``. 1.0 makes the
        pairwise term a pure penalty (0 at the prior's mode). 0.1 (about the 10th percentile of
        g over true chair pairs) was best with the simulated detector; the default 0.5 was best
        on the val split with the shipped detector (the product's default).
    delta_r : float
        Pairs of objects farther apart than this (metres, floor distance) get no prior factor
        (paper: 1.5 m).
    eps_unary : float
        The unary ratio ``|n*m|_F / |n*n|_F`` is clipped to ``[eps_unary, 1 - eps_unary]``
        before the logit (the ratio exceeds 1 where the detector's maps are wider than the
        candidate's own; it is 0 where they are empty).
    eps_pair : float
        The mapped prior value q is clipped to ``[eps_pair, 1 - eps_pair]`` before the logit.
    w_unary, w_pair, w_context : float
        Weights of the unary term, the pairwise term and the refined-selection context term.
        ``w_pair = 0.25``, ``w_context = 0.25``, ``pair_neutral = 0.5`` (and the paper's
        ``beta = 0.25``, :data:`PAPER_PRIOR`) were chosen on validation data (``benchmarks/inference_ablation.py ... --grid``,
        see ``docs/inference.md``), never on the test split.
    unary_bias : float
        Added to every unary energy (a selection threshold: positive biases against selecting).
    sigma : float or None
        Width (image pixels) of the Gaussians of a candidate's own maps n; None: the detector's
        training sigma.
    exclusion_overlap : float
        Two candidates of one class whose 3D boxes overlap by more than this fraction of the
        smaller box's volume exclude each other (hard constraint). 0.0: any intersection.
    exclusion_cross_class : bool
        Also exclude overlapping candidates of different classes (off by default: a chair
        pushed in under a table overlaps the table's box).
    occlusion_aware : bool
        Occlusion-aware evidence (:mod:`seethrough_pgm.inference.occlusion`): in rounds after
        the first, a candidate's unary ratio counts only the keypoints that the objects fixed
        in earlier rounds (their 3D boxes, any class) do not hide from the camera. Off by
        default (the paper's unary).
    occlusion_min_visible : int
        With ``occlusion_aware`` or ``occlusion_pairs``: a candidate left with fewer counted
        keypoints (not hidden, inside the image) is scored over all of them as before (a hidden
        candidate is not free).
    occlusion_claim_sigmas : float
        With ``occlusion_aware``: a candidate keypoint within this many ``sigma`` (image pixels)
        of the same keypoint of a fixed object nearer the camera is that object's response, not
        the candidate's (:func:`seethrough_pgm.inference.occlusion.claimed_keypoints`): it is
        counted with no evidence. 0: off.
    occlusion_pairs : bool
        Occlusion within a round: a pairwise term between two candidates, one hiding keypoints
        of the other, that changes the hidden one's unary to its ratio over the keypoints left
        visible when both are selected (:func:`seethrough_pgm.inference.occlusion.pair_terms`).
        Off by default.
    pairwise : bool
        Use the scene prior (pairwise factors, context unaries, max-mixture refit). False is
        the paper's ablation (a).
    iterations : int
        Maximum number of select / refit rounds; 1 is the paper's ablation (b).
    refit : bool
        Re-fit unselected candidates with the max-mixture prior between rounds.
    solver : str
        Name of a registered MAP solver (``solvers.available()``). The default, ``hybrid``, is
        exact and its work is bounded deterministically (elimination width, component sizes,
        one CP-SAT worker), so the same image gives the same selection on an idle or a
        saturated machine.
    solver_params : mapping
        Keyword hyper-parameters for the solver. The default bounds hybrid's CP-SAT components
        by work, not time (``cpsat_deterministic_time`` 30: CP-SAT's deterministic seconds, 8x
        the hardest round seen on the test split), so even a round that hits it gives the same
        answer on any machine (``FEASIBLE``, stop reason ``iteration_limit``). ``time_limit``
        (300 s) is only a safety net, far above a round's typical time (median 0.02 s); when it
        fires, the round's ``status`` is not ``OPTIMAL`` and its ``stop_reason`` is
        ``time_limit``.
    seed : int
        Seed for everything random downstream (the solver's ``seed`` where it takes one and
        ``solver_params`` does not set it).
    candidates : mapping
        Overrides of :class:`seethrough_pgm.candidates.CandidateConfig` fields for the
        candidate stage (e.g. ``{"max_candidates": 800}``); ``{}``: its defaults. ``tau_u``
        above, where set, wins over a ``tau_u`` here.
    """

    tau_m: float | None = 0.3
    nms_radius: float | None = None
    tau_u: float | None = 6.5
    max_candidates: int = 300
    beta: float = 1.0
    pair_floor: float = 0.5
    pair_floor_min_distance: float = 0.35
    pair_floor_facing_distance: float = 0.0
    pair_neutral: float = 0.5
    delta_r: float = 1.5
    eps_unary: float = 1e-3
    eps_pair: float = 1e-3
    w_unary: float = 1.0
    w_pair: float = 0.25
    w_context: float = 0.25
    unary_bias: float = 0.0
    sigma: float | None = None
    exclusion_overlap: float = 0.0
    exclusion_cross_class: bool = False
    occlusion_aware: bool = False
    occlusion_min_visible: int = 3
    occlusion_claim_sigmas: float = 0.0
    occlusion_pairs: bool = False
    pairwise: bool = True
    iterations: int = 3
    refit: bool = True
    solver: str = "hybrid"
    solver_params: Mapping[str, Any] = field(
        default_factory=lambda: FrozenDict({"time_limit": 300.0, "cpsat_deterministic_time": 30.0}))
    seed: int = 0
    candidates: Mapping[str, Any] = field(default_factory=FrozenDict)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("pairwise", "exclusion_cross_class", "refit", "occlusion_aware",
                          "occlusion_pairs"):
                if not isinstance(v, bool):
                    raise ValueError(f"config field {f.name!r} must be a bool, got {v!r}")
                continue
            if f.name == "solver":
                if not isinstance(v, str) or not v:
                    raise ValueError(f"config field 'solver' must be a solver name, got {v!r}")
                continue
            if f.name == "solver_params":
                if not isinstance(v, Mapping):
                    raise ValueError(f"config field 'solver_params' must be a dict, got {v!r}")
                object.__setattr__(self, f.name, FrozenDict(v))
                continue
            if f.name == "candidates":
                if not isinstance(v, Mapping):
                    raise ValueError(f"config field 'candidates' must be a dict, got {v!r}")
                object.__setattr__(self, f.name, FrozenDict({k: _frozen(x) for k, x in v.items()}))
                if v:  # validates names and values (an empty dict needs no candidate module)
                    self.candidate_config()
                continue
            if v is None and f.name in ("tau_m", "nms_radius", "tau_u", "sigma"):
                continue
            if f.name in ("iterations", "max_candidates", "seed", "occlusion_min_visible"):
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ValueError(f"config field {f.name!r} must be an int, got {v!r}")
                if f.name != "seed" and v < 1:
                    raise ValueError(f"config field {f.name!r} must be >= 1, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"config field {f.name!r} must be a finite number, got {v!r}")
        for name in ("eps_unary", "eps_pair"):
            v = getattr(self, name)
            if not 0.0 < v < 0.5:
                raise ValueError(f"config field {name!r} must lie in (0, 0.5), got {v!r}")
        if self.occlusion_claim_sigmas < 0:
            raise ValueError(f"config field 'occlusion_claim_sigmas' must be >= 0, got {self.occlusion_claim_sigmas!r}")
        for name in ("pair_floor_min_distance", "pair_floor_facing_distance"):
            if getattr(self, name) < 0:
                raise ValueError(f"config field {name!r} must be >= 0, got {getattr(self, name)!r}")
        for name in ("delta_r", "beta", "pair_neutral"):
            if getattr(self, name) <= 0:
                raise ValueError(f"config field {name!r} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.pair_floor <= 1.0:
            raise ValueError(f"config field 'pair_floor' must lie in [0, 1], got {self.pair_floor!r}")
        if not 0.0 <= self.exclusion_overlap < 1.0:
            raise ValueError(
                f"config field 'exclusion_overlap' must lie in [0, 1), got {self.exclusion_overlap!r}"
            )
        if self.sigma is not None and self.sigma <= 0:
            raise ValueError(f"config field 'sigma' must be > 0, got {self.sigma!r}")

    @classmethod
    def paper(cls) -> InferenceConfig:
        """The paper's scene term (:data:`PAPER_PRIOR`: ``pair_floor`` 0, ``-logit`` of the
        mixture's density, a penalty for every pair the mixture finds unlikely, with the
        weights tuned for it) and the shipped defaults elsewhere: the configuration the
        generalising prior is compared against."""
        return cls.load_default().replace(**PAPER_PRIOR)

    def candidate_config(self, base: Any = None):
        """The candidate stage's ``CandidateConfig``: ``base`` (default: its defaults) with
        :attr:`candidates` and :attr:`tau_u` applied; unknown fields raise ``ValueError``."""
        if not isinstance(self.candidates, Mapping):
            raise ValueError(f"config field 'candidates' must be a dict, got {self.candidates!r}")
        names = {f.name for f in dataclasses.fields(CandidateConfig)}
        bad = sorted(set(self.candidates) - names)
        if bad:
            raise ValueError(f"config field 'candidates': unknown CandidateConfig field {bad[0]!r}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in self.candidates.items()}
        if self.tau_u is not None:
            kw["tau_u"] = self.tau_u
        try:
            return dataclasses.replace(base if base is not None else CandidateConfig(), **kw)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"config field 'candidates': {exc}") from None

    def replace(self, **changes: Any) -> InferenceConfig:
        """A copy with ``changes`` applied (validated).

        A new ``solver`` without new ``solver_params`` keeps the parameters the new solver
        takes (e.g. ``time_limit``) and drops those of the old one (e.g. hybrid's
        ``cpsat_deterministic_time`` for ``cpsat``).
        """
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"unknown config field {sorted(unknown)[0]!r}")
        if "solver" in changes and "solver_params" not in changes and changes["solver"] != self.solver:
            if changes["solver"] in solvers.registered():
                names = set(solvers.get(changes["solver"]).param_names())
                changes["solver_params"] = {k: v for k, v in self.solver_params.items() if k in names}
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary with the schema name and version."""
        d = {"schema": CONFIG_SCHEMA, "version": CONFIG_VERSION}
        d.update({f.name: getattr(self, f.name) for f in dataclasses.fields(self)})
        d["solver_params"] = dict(self.solver_params)
        d["candidates"] = {k: list(v) if isinstance(v, tuple) else v for k, v in self.candidates.items()}
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> InferenceConfig:
        """Build from :meth:`to_dict` output; missing fields take their defaults."""
        if not isinstance(data, dict):
            raise ValueError(f"config must be a JSON object, got {type(data).__name__}")
        data = dict(data)
        schema = data.pop("schema", CONFIG_SCHEMA)
        version = data.pop("version", CONFIG_VERSION)
        if schema != CONFIG_SCHEMA:
            raise ValueError(f"config 'schema' must be {CONFIG_SCHEMA!r}, got {schema!r}")
        if version != CONFIG_VERSION:
            raise ValueError(f"config 'version' {version!r} is not supported (want {CONFIG_VERSION})")
        names = {f.name for f in dataclasses.fields(cls)}
        for key in data:
            if key not in names:
                raise ValueError(f"unknown config field {key!r}")
        # JSON has no int/float distinction for e.g. 1.0 -> keep floats floats.
        for f in dataclasses.fields(cls):
            if f.name in data and f.type in ("float", "float | None") and isinstance(data[f.name], int) \
                    and not isinstance(data[f.name], bool):
                data[f.name] = float(data[f.name])
        return cls(**data)

    def save(self, path: str | Path) -> None:
        """Write as JSON."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load_default(cls) -> InferenceConfig:
        """The shipped default (:data:`DEFAULT_CONFIG_PATH`), or the class defaults without one."""
        return cls.load(DEFAULT_CONFIG_PATH) if DEFAULT_CONFIG_PATH.is_file() else cls()

    @classmethod
    def load(cls, path: str | Path) -> InferenceConfig:
        """Read a JSON file written by :meth:`save` (or a subset of its keys)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"config file {str(path)!r} does not exist") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"config file {str(path)!r} is not valid JSON: line {exc.lineno}: {exc.msg}") from None
        return cls.from_dict(data)
