"""Object classes: everything class-specific, as data.

An :class:`ObjectClass` bundles a class's name, its keypoint names (with left/right
symmetry derived from ``_left`` / ``_right`` suffixes), its rotational symmetry about the
vertical, its model database (3D keypoints in the object frame, metres), the fitted
:class:`~seethrough_pgm.objects.template.DeformableTemplate`, the detector channels it reads,
and its pair priors keyed by the other class's name. Candidate generation and the prior code
read only these fields, so a new class is a new ``ObjectClass``, not new code:
:func:`chair_class` and :func:`table_class` both go through :meth:`ObjectClass.from_models` /
:meth:`ObjectClass.load`, with what differs between them (keypoints, the variance the template
keeps, symmetry, default database size, KeypointNet models) one row of data each.

Shipped artefacts (``seethrough_pgm/data/``): ``templates/<name>.json`` (the template, its
database inside) and ``priors/<a>-<b>.json`` (pair priors).
"""

from __future__ import annotations

import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from seethrough_pgm.objects.models import TABLE_KEYPOINTS as _TABLE_KEYPOINTS
from seethrough_pgm.objects.models import model_database
from seethrough_pgm.objects.prior import PairPrior
from seethrough_pgm.objects.template import (
    STANDARD_CHAIR_KEYPOINTS,
    DeformableTemplate,
    load_keypointnet_chairs,
)
from seethrough_pgm.paths import DATA_DIR

__all__ = [
    "AZIMUTH_SYMMETRY",
    "ObjectClass",
    "CHAIR_KEYPOINTS",
    "TABLE_KEYPOINTS",
    "STANDARD_CHAIR_KEYPOINTS",
    "TEMPLATE_VARIANCE",
    "chair_class",
    "procedural_models",
    "table_class",
    "symmetry_pairs",
    "template_path",
    "prior_path",
]

#: The chair class's 8 keypoints: the 10 standard ones without the rear seat corners.
CHAIR_KEYPOINTS: tuple[str, ...] = tuple(n for n in STANDARD_CHAIR_KEYPOINTS if not n.startswith("seat_rear"))
#: The table class's 8 keypoints.
TABLE_KEYPOINTS: tuple[str, ...] = _TABLE_KEYPOINTS


@dataclass(frozen=True)
class _Shipped:
    """What the builders know of a shipped class, as data (a new class adds a row, no branch)."""

    keypoints: tuple[str, ...]  # the class's keypoints, in template order
    variance: float  # variance its shipped template keeps
    azimuth_symmetry: int  # order of its rotational symmetry about the vertical
    n_models: int  # procedural models its template is fitted on by default
    keypointnet: bool = False  # KeypointNet has models of it (``source="keypointnet"``)


#: The shipped classes. The chair's template keeps 97% of the variance, above the paper's 85%
#: floor: 85% reconstructs KeypointNet's real test chairs to 5.9 cm (even a template fitted on
#: real chairs gets 6.9 cm at 85%), 97% to 2.2 cm, at the same candidate recall
#: (docs/candidates.md). A chair has no rotational symmetry; a rectangular table is two-fold
#: (the evaluation makes a square one four-fold).
_SHIPPED: dict[str, _Shipped] = {
    "chair": _Shipped(CHAIR_KEYPOINTS, 0.97, 1, 400, keypointnet=True),
    "table": _Shipped(TABLE_KEYPOINTS, 0.85, 2, 200),
}
#: Rotational symmetry about the vertical of each shipped class: how many equally spaced
#: azimuths look alike (the default of :attr:`ObjectClass.azimuth_symmetry` for a class of that
#: name; ``evaluation.measures`` reads it for ground-truth objects by class name).
AZIMUTH_SYMMETRY: dict[str, int] = {n: c.azimuth_symmetry for n, c in _SHIPPED.items()}
#: Variance kept by each shipped template (``seethrough fit-template`` uses these by default).
TEMPLATE_VARIANCE: dict[str, float] = {n: c.variance for n, c in _SHIPPED.items()}


def symmetry_pairs(names: Sequence[str]) -> tuple[tuple[int, int], ...]:
    """Left/right index pairs from names ending in ``_left`` / ``_right`` (or containing them).

    >>> symmetry_pairs(["a_left", "a_right", "b"])
    ((0, 1),)
    """
    names = list(names)
    out = []
    for i, n in enumerate(names):
        if "left" in n:
            j = names.index(n.replace("left", "right")) if n.replace("left", "right") in names else -1
            if j >= 0:
                out.append((i, j))
    return tuple(out)


def template_path(name: str) -> Path:
    """Where the shipped template of class ``name`` lives."""
    return DATA_DIR / "templates" / f"{name}.json"


def prior_path(a: str, b: str) -> Path:
    """Where the shipped pair prior of classes ``a`` (frame) and ``b`` lives."""
    return DATA_DIR / "priors" / f"{a}-{b}.json"


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class ObjectClass:
    """What candidate generation and the scene prior need to know about one object class.

    Attributes
    ----------
    name : str
        Class name (``"chair"``), also the detector's class label.
    keypoint_names : tuple of str
        The class's keypoints, in template order.
    models : ndarray [M, K, 3]
        Model database: keypoints in the object frame (y up, floor y = 0, front -z, own right
        +x), metres, read-only.
    model_ids : tuple of str
        One id per model (procedural seed/style, or a ShapeNet id).
    template : DeformableTemplate
        PCA template fitted on (a subset of) ``models``; same keypoint order.
    channels : tuple of str
        Detector channel names per keypoint (defaults to ``keypoint_names``).
    symmetry : tuple of (int, int)
        Left/right keypoint index pairs (derived from names where not given).
    pair_priors : mapping str -> PairPrior
        Pair priors with this class as the reference frame, keyed by the other class's name.
    meshes : tuple
        Optional per-model meshes (``(vertices, faces)`` or ``trimesh.Trimesh``), aligned with
        ``models``; empty when the class has none.
    azimuth_symmetry : int
        Order of the class's rotational symmetry about the vertical: how many equally spaced
        azimuths look alike (1: none, a chair; 2: a rectangular table). Not given (``None``):
        the shipped class's of that name (:data:`AZIMUTH_SYMMETRY`), else 1.
    """

    name: str
    keypoint_names: tuple[str, ...]
    models: np.ndarray
    model_ids: tuple[str, ...]
    template: DeformableTemplate
    channels: tuple[str, ...] = ()
    symmetry: tuple[tuple[int, int], ...] = ()
    pair_priors: Mapping[str, Any] = field(default_factory=dict)
    meshes: tuple = ()
    azimuth_symmetry: int | None = None

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.keypoint_names)
        if len(set(names)) != len(names) or len(names) < 2:
            raise ValueError(f"{self.name}: keypoint names must be >= 2 distinct strings, got {names}")
        object.__setattr__(self, "keypoint_names", names)
        m = _readonly(self.models)
        if m.ndim != 3 or m.shape[1:] != (len(names), 3):
            raise ValueError(f"{self.name}: models must have shape [M, {len(names)}, 3], got {m.shape}")
        object.__setattr__(self, "models", m)
        ids = tuple(str(i) for i in self.model_ids)
        if len(ids) != len(m):
            raise ValueError(f"{self.name}: {len(ids)} model ids for {len(m)} models")
        object.__setattr__(self, "model_ids", ids)
        tpl = self.template
        if not isinstance(tpl, DeformableTemplate) or not hasattr(tpl, "mean_"):
            raise ValueError(f"{self.name}: template must be a fitted DeformableTemplate")
        if tpl.n_keypoints != len(names):
            raise ValueError(f"{self.name}: template has {tpl.n_keypoints} keypoints, class has {len(names)}")
        if tpl.keypoint_names and tuple(tpl.keypoint_names) != names:
            raise ValueError(f"{self.name}: template keypoints {tpl.keypoint_names} differ from {names}")
        ch = tuple(str(c) for c in self.channels) or names
        if len(ch) != len(names):
            raise ValueError(f"{self.name}: {len(ch)} channels for {len(names)} keypoints")
        object.__setattr__(self, "channels", ch)
        sym = tuple(tuple(int(i) for i in p) for p in self.symmetry) or symmetry_pairs(names)
        object.__setattr__(self, "symmetry", sym)
        object.__setattr__(self, "pair_priors", types.MappingProxyType(dict(self.pair_priors)))
        if self.meshes and len(self.meshes) != len(m):
            raise ValueError(f"{self.name}: {len(self.meshes)} meshes for {len(m)} models")
        object.__setattr__(self, "meshes", tuple(self.meshes))
        k = AZIMUTH_SYMMETRY.get(self.name, 1) if self.azimuth_symmetry is None else self.azimuth_symmetry
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"{self.name}: azimuth_symmetry must be an integer >= 1, got {k!r}")
        object.__setattr__(self, "azimuth_symmetry", int(k))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_models(
        cls,
        name: str,
        keypoint_names: Sequence[str],
        models: np.ndarray,
        model_ids: Sequence[str] | None = None,
        *,
        variance: float = 0.85,
        channels: Sequence[str] = (),
        pair_priors: Mapping[str, Any] | None = None,
        meshes: Sequence = (),
        azimuth_symmetry: int | None = None,
    ) -> ObjectClass:
        """Define a class from its keypoints and model database, fitting its template.

        Examples
        --------
        >>> rng = np.random.default_rng(0)
        >>> base = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
        >>> models = base + 0.05 * rng.normal(size=(20, 3, 3))
        >>> c = ObjectClass.from_models("thing", ["a_left", "a_right", "top"], models)
        >>> c.n_keypoints, c.symmetry
        (3, ((0, 1),))
        """
        models = np.asarray(models, dtype=np.float64)
        ids = tuple(model_ids) if model_ids is not None else tuple(f"{name}-{i}" for i in range(len(models)))
        tpl = DeformableTemplate(variance, keypoint_names=keypoint_names, name=name).fit(models, ids)
        return cls(
            name=name,
            keypoint_names=tuple(keypoint_names),
            models=models,
            model_ids=ids,
            template=tpl,
            channels=tuple(channels),
            pair_priors=dict(pair_priors or {}),
            meshes=tuple(meshes),
            azimuth_symmetry=azimuth_symmetry,
        )

    @classmethod
    def from_template(
        cls,
        template: DeformableTemplate,
        name: str | None = None,
        *,
        channels: Sequence[str] = (),
        pair_priors: Mapping[str, Any] | None = None,
        azimuth_symmetry: int | None = None,
    ) -> ObjectClass:
        """A class whose model database is the template's own database."""
        if not template.keypoint_names:
            raise ValueError("the template carries no keypoint names")
        return cls(
            name=name or template.name,
            keypoint_names=tuple(template.keypoint_names),
            models=template.database_,
            model_ids=template.database_ids_,
            template=template,
            channels=tuple(channels),
            pair_priors=dict(pair_priors or {}),
            azimuth_symmetry=azimuth_symmetry,
        )

    @classmethod
    def load(cls, name: str, *, priors: bool = True, template: str | Path | None = None,
             azimuth_symmetry: int | None = None) -> ObjectClass:
        """The shipped class ``name``: its template (and database) and its shipped pair priors."""
        path = Path(template) if template is not None else template_path(name)
        if not path.is_file():
            raise FileNotFoundError(
                f"no shipped template for class {name!r} at {path}; "
                f"make one with `seethrough fit-template --cls {name}`"
            )
        tpl = DeformableTemplate.load(path)
        obj = cls.from_template(tpl, name, azimuth_symmetry=azimuth_symmetry)
        if priors:
            found = {}
            for f in sorted((DATA_DIR / "priors").glob(f"{name}-*.json")):
                other = f.stem[len(name) + 1 :]
                if "." in other:  # e.g. chair-chair.report.json
                    continue
                found[other] = PairPrior.load(f)
            obj = replace(obj, pair_priors=found)
        return obj

    # ------------------------------------------------------------------ derived
    @property
    def n_keypoints(self) -> int:
        """Number of keypoints ``K``."""
        return len(self.keypoint_names)

    @property
    def n_shape(self) -> int:
        """Number of template shape parameters ``k``."""
        return int(self.template.n_components_)

    @property
    def flip_permutation(self) -> np.ndarray:
        """Keypoint permutation that swaps left and right (for mirrored images)."""
        perm = np.arange(self.n_keypoints)
        for i, j in self.symmetry:
            perm[i], perm[j] = j, i
        return perm

    @property
    def floor_keypoints(self) -> np.ndarray:
        """Indices of keypoints on the floor in every model (leg bottoms), within 2 cm."""
        return np.flatnonzero(np.all(np.abs(self.models[:, :, 1]) < 0.02, axis=0))

    def index(self, keypoint: str) -> int:
        """Index of a keypoint name."""
        try:
            return self.keypoint_names.index(keypoint)
        except ValueError:
            raise KeyError(f"class {self.name!r} has no keypoint {keypoint!r}; has {self.keypoint_names}") from None

    def prior(self, other: str) -> PairPrior:
        """The pair prior with this class as frame and ``other`` as the second object."""
        if other not in self.pair_priors:
            raise KeyError(f"class {self.name!r} has no pair prior for {other!r}; has {sorted(self.pair_priors)}")
        return self.pair_priors[other]

    def nearest_model(self, p: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
        """The database model nearest to each deformed template in PCA space ("Selecting a 3D
        mesh"): indices ``[...]`` into ``models`` and their ids (procedural ids regenerate the
        mesh with ``seethrough_pgm.objects.models.model_from_id``)."""
        idx, _ = self.template.nearest(np.asarray(p, dtype=np.float64)[..., : self.n_shape])
        flat = np.atleast_1d(idx).ravel()
        return idx, tuple(self.template.database_ids_[i] for i in flat)

    def with_template(self, template: DeformableTemplate) -> ObjectClass:
        """A copy using another fitted template (same keypoints)."""
        return replace(self, template=template)

    def with_prior(self, other: str, prior: PairPrior) -> ObjectClass:
        """A copy with the pair prior for ``other`` set."""
        d = dict(self.pair_priors)
        d[other] = prior
        return replace(self, pair_priors=d)

    def refit_template(self, variance: float = 0.85) -> ObjectClass:
        """A copy with the template refitted on the class's own models."""
        tpl = DeformableTemplate(variance, keypoint_names=self.keypoint_names, name=self.name)
        return replace(self, template=tpl.fit(self.models, self.model_ids))

    def __repr__(self) -> str:
        return (
            f"ObjectClass({self.name!r}, K={self.n_keypoints}, models={len(self.models)}, "
            f"k={self.n_shape}, priors={sorted(self.pair_priors)})"
        )


# ---------------------------------------------------------------------- built-in classes
def procedural_models(cls: str, n: int, seed: int = 0) -> tuple[np.ndarray, tuple[str, ...], tuple]:
    """Keypoints ``[n, K, 3]``, ids and meshes of ``n`` procedural models (:mod:`~seethrough_pgm.objects.models`).

    Meshes are ``(vertices, faces)`` pairs. The class's keypoints are :data:`CHAIR_KEYPOINTS`
    or :data:`TABLE_KEYPOINTS`.
    """
    if cls not in _SHIPPED:
        raise ValueError(f"no procedural keypoint models for class {cls!r}; use "
                         + " or ".join(repr(n) for n in _SHIPPED))
    names = _SHIPPED[cls].keypoints
    models = model_database(cls, n, seed=seed)
    kp = np.stack([m.keypoints_of(names) for m in models])
    return kp, tuple(m.model_id for m in models), tuple((m.vertices, m.faces) for m in models)


def _build(name: str, source: str | DeformableTemplate, priors: bool, n: int, seed: int,
           variance: float | None = None, with_meshes: bool = False) -> ObjectClass:
    spec = _SHIPPED[name]
    sym = spec.azimuth_symmetry
    if isinstance(source, DeformableTemplate):
        return ObjectClass.from_template(source, name, azimuth_symmetry=sym)
    if source == "shipped":
        return ObjectClass.load(name, priors=priors, azimuth_symmetry=sym)
    var = spec.variance if variance is None else variance
    if source == "procedural":
        kp, ids, meshes = procedural_models(name, n, seed)
        return ObjectClass.from_models(name, spec.keypoints, kp, ids, variance=var,
                                       meshes=meshes if with_meshes else (), azimuth_symmetry=sym)
    if source == "keypointnet":
        if not spec.keypointnet:
            raise ValueError(f"KeypointNet has no {name!r} models here, only chairs")
        kp, ids = load_keypointnet_chairs(split="train", keypoint_names=spec.keypoints)
        return ObjectClass.from_models(name, spec.keypoints, kp, ids, variance=var, azimuth_symmetry=sym)
    raise ValueError(f"unknown template source {source!r}; use 'shipped', 'procedural' or 'keypointnet'")


def chair_class(source: str | DeformableTemplate = "shipped", *, priors: bool = True,
                n: int = _SHIPPED["chair"].n_models, seed: int = 0,
                variance: float | None = None) -> ObjectClass:
    """The chair class (8 keypoints, :data:`CHAIR_KEYPOINTS`).

    Parameters
    ----------
    source : {"shipped", "procedural", "keypointnet"} or DeformableTemplate
        ``"shipped"`` loads ``data/templates/chair.json`` and the shipped chair priors;
        ``"procedural"`` fits a template on ``n`` procedural chairs (seed ``seed``);
        ``"keypointnet"`` on KeypointNet's train split (needs ``../shared``).
    priors : bool
        Load the shipped pair priors (``"shipped"`` only).
    variance : float, optional
        Variance the refit template keeps (``"procedural"``, ``"keypointnet"``); default
        ``TEMPLATE_VARIANCE["chair"]`` (0.97), the shipped template's.
    """
    return _build("chair", source, priors, n, seed, variance)


def table_class(source: str | DeformableTemplate = "shipped", *, priors: bool = True,
                n: int = _SHIPPED["table"].n_models, seed: int = 0,
                variance: float | None = None) -> ObjectClass:
    """The table class (8 keypoints, :data:`TABLE_KEYPOINTS`); same code path as :func:`chair_class`
    (``variance`` default ``TEMPLATE_VARIANCE["table"]``, 0.85)."""
    return _build("table", source, priors, n, seed, variance)
