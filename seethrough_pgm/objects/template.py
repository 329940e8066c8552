"""The deformable object template (paper: "Object template"): PCA over 3D keypoints.

A database of consistently aligned models (keypoints ``[M, K, 3]`` in metres, object frame:
y up, floor at y = 0, front facing -z, own right side +x) is flattened to ``[M, 3K]`` and
reduced by PCA (scikit-learn), keeping the fewest components that explain more than
``variance`` (default 0.85) of the variance. The template is::

    T(p) = mean_ + sum_i p_i * basis_[i],   basis_[i] = sqrt(explained_variance_[i]) * component_i

so the shape parameters ``p`` are *whitened* coefficients: a database model has ``p`` of unit
variance per component and ``alpha_2 |p|^2`` is a prior measured in standard deviations.

KeypointNet chairs (``../shared/data/keypointnet/chair.json``) are read with
:func:`load_keypointnet_chairs`, which metric-scales them (lowest leg keypoint on the floor,
front seat corners at ``seat_height`` = 0.45 m) and centres them on the mean of their leg bottoms.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment
from sklearn.decomposition import PCA

from seethrough_pgm.objects.models import CHAIR_KEYPOINTS
from seethrough_pgm.paths import shared_dir

__all__ = [
    "DeformableTemplate",
    "STANDARD_CHAIR_KEYPOINTS",
    "load_keypointnet_chairs",
    "keypointnet_split",
]

#: The 10 standard chair keypoints, in the project's order (defined by the synthetic world).
STANDARD_CHAIR_KEYPOINTS: tuple[str, ...] = CHAIR_KEYPOINTS

_SCHEMA = "seethrough.template"


class DeformableTemplate:
    """PCA deformable template over 3D keypoints, scikit-learn style.

    Parameters
    ----------
    variance : float
        Keep the fewest components whose explained-variance ratio sums to more than this,
        in (0, 1). The paper's value is 0.85.
    keypoint_names : sequence of str, optional
        Names of the ``K`` keypoints (kept with the fitted template).
    name : str
        Label (e.g. ``"chair"``), informative.

    Attributes
    ----------
    mean_ : ndarray [K, 3]
    components_ : ndarray [k, K, 3]
        Unit-norm principal directions.
    explained_variance_ : ndarray [k]
    explained_variance_ratio_ : ndarray [k]
    basis_ : ndarray [k, K, 3]
        ``sqrt(explained_variance_) * components_``: ``T(p) = mean_ + p @ basis_``.
    n_components_ : int
    database_ : ndarray [M, K, 3]
        The models the template was fitted on (for :meth:`nearest`).
    database_ids_ : tuple of str
    database_p_ : ndarray [M, k]
        Their whitened coefficients.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> models = rng.normal(size=(50, 4, 3)) * [1.0, 0.1, 0.01]
    >>> tpl = DeformableTemplate(variance=0.85).fit(models)
    >>> p = tpl.transform(models)
    >>> bool(np.allclose(p.std(axis=0, ddof=1), 1.0))
    True
    """

    def __init__(
        self,
        variance: float = 0.85,
        keypoint_names: Sequence[str] | None = None,
        name: str = "",
    ) -> None:
        self.variance = variance
        self.keypoint_names = None if keypoint_names is None else tuple(keypoint_names)
        self.name = name

    # ------------------------------------------------------------------ fitting
    def fit(self, models: np.ndarray, model_ids: Sequence[str] | None = None) -> DeformableTemplate:
        """Fit the PCA on database keypoints ``models [M, K, 3]`` (metres, object frame)."""
        X = np.asarray(models, dtype=np.float64)
        if X.ndim != 3 or X.shape[-1] != 3:
            raise ValueError(f"models must have shape [M, K, 3], got {X.shape}")
        M, K, _ = X.shape
        if M < 3:
            raise ValueError(f"need at least 3 models to fit a template, got {M}")
        if not np.all(np.isfinite(X)):
            bad = np.argwhere(~np.isfinite(X).all(-1))[0]
            raise ValueError(f"models contain a non-finite keypoint (model {bad[0]}, keypoint {bad[1]})")
        v = float(self.variance)
        if not 0.0 < v < 1.0:
            raise ValueError(f"variance must be in (0, 1), got {self.variance}")
        if self.keypoint_names is not None and len(self.keypoint_names) != K:
            raise ValueError(f"{len(self.keypoint_names)} keypoint names for {K} keypoints")
        flat = X.reshape(M, 3 * K)
        full = PCA(svd_solver="full").fit(flat)
        cum = np.cumsum(full.explained_variance_ratio_)
        k = int(np.searchsorted(cum, v, side="right") + 1)  # first k with cum[k-1] > v
        k = min(k, len(cum))
        self.mean_ = full.mean_.reshape(K, 3)
        self.components_ = full.components_[:k].reshape(k, K, 3)
        self.explained_variance_ = full.explained_variance_[:k].copy()
        self.explained_variance_ratio_ = full.explained_variance_ratio_[:k].copy()
        self.basis_ = np.sqrt(self.explained_variance_)[:, None, None] * self.components_
        self.n_components_ = k
        self.database_ = X.copy()
        ids = [str(i) for i in range(M)] if model_ids is None else [str(i) for i in model_ids]
        if len(ids) != M:
            raise ValueError(f"{len(ids)} model ids for {M} models")
        self.database_ids_ = tuple(ids)
        self.database_p_ = self.transform(X)
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "mean_"):
            raise RuntimeError("this DeformableTemplate is not fitted yet; call fit() or load()")

    @property
    def n_keypoints(self) -> int:
        """Number of keypoints ``K``."""
        self._check_fitted()
        return int(self.mean_.shape[0])

    # ------------------------------------------------------------------ mapping
    def transform(self, models: np.ndarray) -> np.ndarray:
        """Whitened coefficients ``p [..., k]`` of keypoints ``[..., K, 3]`` (orthogonal projection)."""
        self._check_fitted()
        X = np.asarray(models, dtype=np.float64)
        if X.shape[-2:] != self.mean_.shape:
            raise ValueError(f"keypoints must have shape [..., {self.n_keypoints}, 3], got {X.shape}")
        d = (X - self.mean_).reshape(X.shape[:-2] + (-1,))
        comp = self.components_.reshape(self.n_components_, -1)
        return (d @ comp.T) / np.sqrt(self.explained_variance_)

    def inverse_transform(self, p: np.ndarray) -> np.ndarray:
        """Template keypoints ``T(p) [..., K, 3]`` from whitened coefficients ``p [..., k]``."""
        self._check_fitted()
        p = np.asarray(p, dtype=np.float64)
        if p.shape[-1] != self.n_components_:
            raise ValueError(f"p must have {self.n_components_} coefficients, got shape {p.shape}")
        return self.mean_ + np.tensordot(p, self.basis_, axes=(-1, 0))

    __call__ = inverse_transform

    def reconstruction_error(self, models: np.ndarray, fit_scale: bool = False) -> np.ndarray:
        """Per-keypoint Euclidean error ``[M, K]`` (metres) of models projected on the template.

        With ``fit_scale`` each model is first divided by the scale ``s`` that best explains it
        as ``s * T(p)`` (alternating least squares), as candidate fitting allows.
        """
        X = np.asarray(models, dtype=np.float64)
        if not fit_scale:
            return np.linalg.norm(self.inverse_transform(self.transform(X)) - X, axis=-1)
        s = np.ones(X.shape[:-2] + (1, 1))
        for _ in range(20):
            T = self.inverse_transform(self.transform(X / s))
            s = (np.sum(T * X, axis=(-1, -2)) / np.sum(T * T, axis=(-1, -2)))[..., None, None]
        return np.linalg.norm(s * self.inverse_transform(self.transform(X / s)) - X, axis=-1)

    def nearest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest database model(s) in PCA space ("Selecting a 3D mesh").

        Parameters
        ----------
        p : ndarray [..., k]
            Whitened coefficients of deformed templates.

        Returns
        -------
        index : ndarray [...] of int
            Row of ``database_`` (and ``database_ids_``).
        distance : ndarray [...]
            Euclidean distance in whitened PCA space.
        """
        self._check_fitted()
        p = np.asarray(p, dtype=np.float64)
        d = np.linalg.norm(p[..., None, :] - self.database_p_, axis=-1)
        idx = np.argmin(d, axis=-1)
        return idx, np.take_along_axis(d, idx[..., None], -1)[..., 0]

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        """JSON-ready dict (schema ``seethrough.template``, version 1)."""
        self._check_fitted()
        return {
            "schema": _SCHEMA,
            "version": 1,
            "name": self.name,
            "variance": float(self.variance),
            "keypoint_names": list(self.keypoint_names or []),
            "mean": self.mean_.round(6).tolist(),
            "components": self.components_.round(8).tolist(),
            "explained_variance": self.explained_variance_.tolist(),
            "explained_variance_ratio": self.explained_variance_ratio_.tolist(),
            "database_ids": list(self.database_ids_),
            "database": self.database_.round(5).tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> DeformableTemplate:
        """Inverse of :meth:`to_dict`; raises ``ValueError`` naming a missing or bad field."""
        if not isinstance(d, dict) or d.get("schema") != _SCHEMA:
            raise ValueError(f"not a {_SCHEMA} document (schema={d.get('schema') if isinstance(d, dict) else None!r})")
        for key in ("mean", "components", "explained_variance", "database"):
            if key not in d:
                raise ValueError(f"template document lacks field {key!r}")
        names = d.get("keypoint_names") or None
        tpl = cls(variance=float(d.get("variance", 0.85)), keypoint_names=names, name=d.get("name", ""))
        tpl.mean_ = np.asarray(d["mean"], dtype=np.float64)
        tpl.components_ = np.asarray(d["components"], dtype=np.float64)
        tpl.explained_variance_ = np.asarray(d["explained_variance"], dtype=np.float64)
        tpl.explained_variance_ratio_ = np.asarray(d.get("explained_variance_ratio", []), dtype=np.float64)
        K = tpl.mean_.shape[0]
        if tpl.mean_.shape != (K, 3) or tpl.components_.shape[1:] != (K, 3):
            raise ValueError(f"template field 'components' has shape {tpl.components_.shape}, expected [k, {K}, 3]")
        tpl.n_components_ = int(tpl.components_.shape[0])
        tpl.basis_ = np.sqrt(tpl.explained_variance_)[:, None, None] * tpl.components_
        tpl.database_ = np.asarray(d["database"], dtype=np.float64).reshape(-1, K, 3)
        tpl.database_ids_ = tuple(d.get("database_ids") or [str(i) for i in range(len(tpl.database_))])
        tpl.database_p_ = tpl.transform(tpl.database_)
        return tpl

    def save(self, path: str | Path) -> Path:
        """Write the fitted template as JSON."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), separators=(",", ":")))
        return path

    @classmethod
    def load(cls, path: str | Path) -> DeformableTemplate:
        """Read a template written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no template file at {path}")
        return cls.from_dict(json.loads(path.read_text()))

    def __repr__(self) -> str:
        if not hasattr(self, "mean_"):
            return f"DeformableTemplate(variance={self.variance}, unfitted)"
        return (
            f"DeformableTemplate({self.name!r}, K={self.n_keypoints}, k={self.n_components_}, "
            f"variance={self.explained_variance_ratio_.sum():.3f}, models={len(self.database_)})"
        )


# ---------------------------------------------------------------------- KeypointNet
_KPN_SEAT_FRONT = (4, 5)
_KPN_BACK_TOP = (0, 1)
_KPN_SEAT_REAR = (2, 3)
_KPN_LEGS = (17, 18, 19, 20)
_KPN_SPOKES = (10, 11, 12, 13, 14)


def keypointnet_split(split: str, shared: Path | None = None) -> set[str]:
    """Chair model ids of a KeypointNet split (``train``, ``val``, ``test``)."""
    root = Path(shared) if shared is not None else shared_dir()
    if root is None:
        raise FileNotFoundError("the shared data folder is absent; KeypointNet splits unavailable")
    f = root / "data" / "keypointnet" / "splits" / f"{split}.txt"
    if not f.is_file():
        raise FileNotFoundError(f"no KeypointNet split file {f}")
    return {ln.strip().split("-", 1)[1] for ln in f.read_text().split() if ln.startswith("03001627-")}


def load_keypointnet_chairs(
    path: str | Path | None = None,
    split: str | None = None,
    seat_height: float = 0.45,
    keypoint_names: Sequence[str] = STANDARD_CHAIR_KEYPOINTS,
    swivel: bool = True,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Metric-scaled KeypointNet chairs as keypoints ``[M, K, 3]`` in the project's names.

    Left/right are assigned by the sign of x (the chair's own right is +x, it faces -z), front
    and rear legs by the sign of z. Each chair is shifted so its lowest leg keypoint is on the
    floor, scaled so its front seat corners sit at ``seat_height``, and centred in x, z on the
    mean of its four leg bottoms. Swivel chairs (no leg bottoms, ids 10-14 spoke ends) use the
    four spoke ends nearest the four leg directions when ``swivel``; chairs lacking a keypoint
    of the chosen set are skipped.

    Parameters
    ----------
    path : path, optional
        ``chair.json``; default ``<shared>/data/keypointnet/chair.json``.
    split : {"train", "val", "test"}, optional
        Keep only the models of that split.
    seat_height : float
        Height of the front seat corners in metres.
    keypoint_names : sequence of str
        Which of the 10 standard keypoints to return, in this order.
    swivel : bool
        Include swivel chairs via their spoke ends.

    Returns
    -------
    models : ndarray [M, K, 3]
    model_ids : tuple of str
    """
    if path is None:
        root = shared_dir()
        if root is None:
            raise FileNotFoundError("the shared data folder is absent; pass the path to chair.json")
        path = root / "data" / "keypointnet" / "chair.json"
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no KeypointNet file at {path}")
    unknown = [n for n in keypoint_names if n not in STANDARD_CHAIR_KEYPOINTS]
    if unknown:
        raise ValueError(f"unknown chair keypoint names {unknown}; known: {STANDARD_CHAIR_KEYPOINTS}")
    keep = keypointnet_split(split, path.parents[2]) if split is not None else None
    data = json.loads(path.read_text())
    order = [STANDARD_CHAIR_KEYPOINTS.index(n) for n in keypoint_names]
    # leg slots: front_left, front_right, rear_left, rear_right as (sign x, sign z)
    leg_dirs = np.array([[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]]) / np.sqrt(2)
    out, ids = [], []
    for m in data:
        if keep is not None and m["model_id"] not in keep:
            continue
        kp = {k["semantic_id"]: np.asarray(k["xyz"], dtype=np.float64) for k in m["keypoints"]}
        if not all(i in kp for i in _KPN_BACK_TOP + _KPN_SEAT_REAR + _KPN_SEAT_FRONT):
            continue
        if all(i in kp for i in _KPN_LEGS):
            legs = np.stack([kp[i] for i in _KPN_LEGS])
        elif swivel and all(i in kp for i in _KPN_SPOKES):
            sp = np.stack([kp[i] for i in _KPN_SPOKES])
            c = sp[:, [0, 2]] - sp[:, [0, 2]].mean(0)
            c /= np.linalg.norm(c, axis=1, keepdims=True) + 1e-12
            r, col = linear_sum_assignment(-(leg_dirs @ c.T))
            legs = sp[col[np.argsort(r)]]
        else:
            continue

        def lr(a, b, kp=kp):  # (left, right) by sign of x
            pa, pb = kp[a], kp[b]
            return (pa, pb) if pa[0] < pb[0] else (pb, pa)

        if all(i in kp for i in _KPN_LEGS):
            # front (z < 0) / rear, then left / right
            fr = legs[np.argsort(legs[:, 2])]
            front = fr[:2][np.argsort(fr[:2, 0])]
            rear = fr[2:][np.argsort(fr[2:, 0])]
            legs = np.concatenate([front, rear])
        pts = np.stack(
            [*lr(*_KPN_BACK_TOP), *lr(*_KPN_SEAT_REAR), *lr(*_KPN_SEAT_FRONT), *legs]
        )
        pts[:, 1] -= legs[:, 1].min()
        h = pts[4:6, 1].mean()
        if not h > 1e-6:
            continue
        pts *= seat_height / h
        cxz = pts[6:10][:, [0, 2]].mean(0)
        pts[:, 0] -= cxz[0]
        pts[:, 2] -= cxz[1]
        out.append(pts[order])
        ids.append(str(m["model_id"]))
    if not out:
        raise ValueError(f"no usable chairs in {path}" + (f" for split {split!r}" if split else ""))
    return np.stack(out), tuple(ids)
