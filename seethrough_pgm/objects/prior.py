"""The pair prior (paper: "Learning scene model"): a GMM over relative poses of object pairs.

For an ordered pair (i, j) of objects within ``max_distance`` (delta_r = 1.5 m) of each other,
the feature is the pose of j in i's frame::

    (dx, dz) = R_y(theta_i)^T (t_j - t_i)   (metres, i's own axes: +x its right, -z its front)
    dtheta   = theta_j - theta_i             (radians, an angle)

A Gaussian mixture with ``n_components`` (N_m = 5) full-covariance components is fitted by EM
(scikit-learn), with 0.01 added to the covariance diagonal (``reg_covar``) because layouts are
axis-aligned and otherwise give degenerate components. For a same-class prior (chair-chair) both
orderings of every pair enter the data, so the density is the same whichever object is the frame;
the factor between two candidates is unordered and :meth:`PairPrior.pair_nll` scores it as the
mean of the two directions' negative log-densities.

Angles. ``dtheta`` is kept as one angle, not (cos, sin): the max-mixture term of the refined
fitting is then a plain 3-D Mahalanobis distance. Wrapping is handled twice: (1) before EM the
angles are unwrapped onto the 2-pi interval starting at the *emptiest* angle of the data (a
72-bin histogram), so no mode is split at the interval's ends; (2) every component is evaluated
with the angle difference ``dtheta - mu_theta`` wrapped to [-pi, pi) (a wrapped Gaussian cut at
its antipode), so a density is correct for any representative of the angle.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import logsumexp
from sklearn.mixture import GaussianMixture

__all__ = ["PairPrior", "relative_poses", "relative_pose", "wrap"]

_SCHEMA = "seethrough.pair_prior"
_LOG2PI = math.log(2 * math.pi)


def wrap(a: Any) -> np.ndarray:
    """Angles wrapped to ``[-pi, pi)``."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def relative_pose(pose_i: np.ndarray, pose_j: np.ndarray) -> np.ndarray:
    """Pose of j in i's frame, ``(dx, dz, dtheta)``; poses ``[..., >=3]`` as ``(x, z, theta, ...)``.

    Examples
    --------
    >>> relative_pose([0.0, 0.0, np.pi / 2], [0.0, -1.0, np.pi / 2]).round(6).tolist()
    [1.0, -0.0, 0.0]
    """
    a = np.asarray(pose_i, dtype=np.float64)
    b = np.asarray(pose_j, dtype=np.float64)
    dx, dz = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([c * dx - s * dz, s * dx + c * dz, wrap(b[..., 2] - a[..., 2])], -1)


def _scene_poses(scene: Any, cls: str) -> np.ndarray:
    if hasattr(scene, "poses"):
        return np.asarray(scene.poses(cls), dtype=np.float64).reshape(-1, 4)[:, :3]
    if isinstance(scene, Mapping):
        return np.asarray(scene.get(cls, np.zeros((0, 3))), dtype=np.float64).reshape(-1, np.shape(scene.get(cls, np.zeros((0, 3))))[-1])[:, :3]
    raise TypeError(f"a scene must have .poses(cls) or be a mapping class -> poses, got {type(scene).__name__}")


def relative_poses(
    scenes: Iterable[Any], frame: str = "chair", other: str = "chair", max_distance: float = 1.5
) -> np.ndarray:
    """Relative poses ``[N, 3]`` of every ``other`` object in the frame of every ``frame`` object.

    Parameters
    ----------
    scenes : iterable
        :class:`seethrough_pgm.schema.Scene` objects (anything with ``poses(cls)``), or mappings
        class -> ``[n, >=3]`` arrays of ``(x, z, theta, ...)``.
    frame, other : str
        Classes; when equal, every ordered pair of distinct objects (both orderings).
    max_distance : float
        Keep pairs whose floor positions are closer than this (delta_r).
    """
    out = []
    for sc in scenes:
        A = _scene_poses(sc, frame)
        B = A if other == frame else _scene_poses(sc, other)
        if len(A) == 0 or len(B) == 0:
            continue
        d = relative_pose(A[:, None], B[None])  # [nA, nB, 3]
        dist = np.hypot(B[None, :, 0] - A[:, None, 0], B[None, :, 1] - A[:, None, 1])
        m = dist < max_distance
        if other == frame:
            np.fill_diagonal(m, False)
        out.append(d[m])
    return np.concatenate(out) if out else np.zeros((0, 3))


class PairPrior:
    """GMM over ``(dx, dz, dtheta)`` of a pair, scikit-learn style.

    Parameters
    ----------
    n_components : int
        Mixture components (paper: 5).
    reg_covar : float
        Added to the covariance diagonal (paper: 0.01; units m^2 and rad^2).
    max_distance : float
        delta_r: pairs farther apart than this have no factor (metres).
    classes : (str, str)
        ``(frame class, other class)``.
    random_state : int
        EM initialisation seed.
    n_init : int
        EM restarts (the best likelihood is kept).

    Attributes
    ----------
    weights_ : ndarray [k]
    means_ : ndarray [k, 3]  (mean angle wrapped to [-pi, pi))
    covariances_ : ndarray [k, 3, 3]
    precisions_cholesky_ : ndarray [k, 3, 3]
        ``U`` with ``Sigma^-1 = U U^T`` (scikit-learn's convention).
    angle_cut_ : float
        Start of the 2-pi interval the angles were unwrapped to before EM.
    peak_log_density_ : float
        Highest log-density found (for :meth:`relative_density`).
    n_samples_ : int

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> X = np.c_[rng.normal([0.6, 0.0], 0.05, (200, 2)), wrap(rng.normal(np.pi, 0.1, 200))]
    >>> pr = PairPrior(n_components=2).fit(X)
    >>> bool(pr.score_samples([[0.6, 0.0, -np.pi + 0.01]])[0] > pr.score_samples([[0.0, 0.6, 0.0]])[0])
    True
    """

    def __init__(
        self,
        n_components: int = 5,
        reg_covar: float = 0.01,
        max_distance: float = 1.5,
        classes: tuple[str, str] = ("chair", "chair"),
        random_state: int = 0,
        n_init: int = 3,
    ) -> None:
        self.n_components = n_components
        self.reg_covar = reg_covar
        self.max_distance = max_distance
        self.classes = tuple(classes)
        self.random_state = random_state
        self.n_init = n_init

    # ------------------------------------------------------------------ fit
    def fit(self, X: np.ndarray) -> PairPrior:
        """Fit on relative poses ``X [N, 3]`` (e.g. from :func:`relative_poses`)."""
        X = self._check_X(X)
        k = int(self.n_components)
        if k < 1:
            raise ValueError(f"n_components must be >= 1, got {self.n_components}")
        if len(X) < 2 * k:
            raise ValueError(f"need at least {2 * k} relative poses to fit {k} components, got {len(X)}")
        hist, edges = np.histogram(wrap(X[:, 2]), bins=72, range=(-np.pi, np.pi))
        empt = np.flatnonzero(hist == hist.min())
        centres = 0.5 * (edges[:-1] + edges[1:])
        # among equally empty bins prefer the one nearest +-pi (keeps 0 mid-interval)
        cut = float(centres[empt[np.argmax(np.abs(centres[empt]))]])
        Xu = X.copy()
        Xu[:, 2] = cut + np.mod(X[:, 2] - cut, 2 * np.pi)
        gm = GaussianMixture(
            n_components=k, covariance_type="full", reg_covar=float(self.reg_covar),
            random_state=self.random_state, n_init=int(self.n_init), max_iter=300,
        ).fit(Xu)
        self.weights_ = gm.weights_.copy()
        self.means_ = gm.means_.copy()
        self.means_[:, 2] = wrap(self.means_[:, 2])
        self.covariances_ = gm.covariances_.copy()
        self.precisions_cholesky_ = gm.precisions_cholesky_.copy()
        self.angle_cut_ = cut
        self.n_samples_ = int(len(X))
        self._set_peak()
        return self

    def fit_scenes(self, scenes: Iterable[Any]) -> PairPrior:
        """Fit on the relative poses of ``self.classes`` in a scene database."""
        return self.fit(relative_poses(scenes, *self.classes, max_distance=self.max_distance))

    def _set_peak(self) -> None:
        cand = self.means_.copy()
        self.peak_log_density_ = float(self.score_samples(cand).max())

    def _check_fitted(self) -> None:
        if not hasattr(self, "means_"):
            raise RuntimeError("this PairPrior is not fitted yet; call fit() or load()")

    @staticmethod
    def _check_X(X: Any) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1 and X.shape[0] == 3:
            X = X[None]
        if X.ndim != 2 or X.shape[1] != 3:
            raise ValueError(f"relative poses must have shape [N, 3] (dx, dz, dtheta), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("relative poses contain NaN or inf")
        return X

    # ------------------------------------------------------------------ densities
    def component_log_density(self, X: np.ndarray) -> np.ndarray:
        """``log N_k(X)`` for every component, ``[N, k]`` (angle difference wrapped)."""
        self._check_fitted()
        X = self._check_X(X)
        d = X[:, None, :] - self.means_[None]
        d[..., 2] = wrap(d[..., 2])
        y = np.einsum("nkc,kcd->nkd", d, self.precisions_cholesky_)
        logdet = np.log(np.abs(np.diagonal(self.precisions_cholesky_, axis1=1, axis2=2))).sum(-1)
        return -0.5 * (y * y).sum(-1) + logdet - 1.5 * _LOG2PI

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        """Log-density ``[N]`` (per m^2 rad)."""
        return logsumexp(self.component_log_density(X) + np.log(self.weights_), axis=1)

    def score(self, X: np.ndarray) -> float:
        """Mean log-density (scikit-learn's ``score``)."""
        return float(np.mean(self.score_samples(X)))

    def density(self, X: np.ndarray) -> np.ndarray:
        """Density ``[N]`` (not a probability: it can exceed 1)."""
        return np.exp(self.score_samples(X))

    def nll(self, X: np.ndarray) -> np.ndarray:
        """Negative log-density ``[N]``."""
        return -self.score_samples(X)

    def relative_density(self, X: np.ndarray) -> np.ndarray:
        """Density divided by the mixture's peak density, in (0, 1] (for the paper's -logit)."""
        return np.minimum(np.exp(self.score_samples(X) - self.peak_log_density_), 1.0)

    def max_mixture_nll(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Max-mixture NLL ``min_k 1/2 |delta - mu_k|^2_{Sigma_k^-1} - log(w_k eta_k)`` and its ``k*``.

        Returns
        -------
        nll : ndarray [N]
        k_star : ndarray [N] of int
        """
        terms = -(self.component_log_density(X) + np.log(self.weights_))
        k = np.argmin(terms, axis=1)
        return terms[np.arange(len(k)), k], k

    def max_mixture_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for a least-squares max-mixture term: ``mean [k,3]``, ``prec_chol [k,3,3]``
        and ``log_const [k] = log w_k + log eta_k`` (``eta_k`` the Gaussian normaliser)."""
        self._check_fitted()
        logdet = np.log(np.abs(np.diagonal(self.precisions_cholesky_, axis1=1, axis2=2))).sum(-1)
        return {
            "mean": self.means_.copy(),
            "prec_chol": self.precisions_cholesky_.copy(),
            "log_const": np.log(self.weights_) + logdet - 1.5 * _LOG2PI,
        }

    def pair_nll(self, pose_i: np.ndarray, pose_j: np.ndarray) -> np.ndarray:
        """Unordered pair score: mean of the NLL of j in i's frame and of i in j's frame.

        Poses ``[..., >=3]`` ``(x, z, theta, ...)``; broadcasting. Pairs farther than
        ``max_distance`` get NaN (no factor). For a cross-class prior use one direction,
        :meth:`nll` of :func:`relative_pose`.
        """
        a = np.asarray(pose_i, dtype=np.float64)
        b = np.asarray(pose_j, dtype=np.float64)
        a, b = np.broadcast_arrays(a, b)
        shape = a.shape[:-1]
        a2, b2 = a.reshape(-1, a.shape[-1]), b.reshape(-1, b.shape[-1])
        dist = np.hypot(b2[:, 0] - a2[:, 0], b2[:, 1] - a2[:, 1])
        v = 0.5 * (self.nll(relative_pose(a2, b2)) + self.nll(relative_pose(b2, a2)))
        return np.where(dist < self.max_distance, v, np.nan).reshape(shape)

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        """JSON-ready dict (schema ``seethrough.pair_prior``, version 1)."""
        self._check_fitted()
        return {
            "schema": _SCHEMA,
            "version": 1,
            "classes": list(self.classes),
            "n_components": int(self.n_components),
            "reg_covar": float(self.reg_covar),
            "max_distance": float(self.max_distance),
            "angle_cut": self.angle_cut_,
            "n_samples": self.n_samples_,
            "weights": self.weights_.tolist(),
            "means": self.means_.tolist(),
            "covariances": self.covariances_.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> PairPrior:
        """Inverse of :meth:`to_dict`; raises ``ValueError`` naming a bad field."""
        if not isinstance(d, dict) or d.get("schema") != _SCHEMA:
            raise ValueError(f"not a {_SCHEMA} document")
        for key in ("weights", "means", "covariances"):
            if key not in d:
                raise ValueError(f"pair prior document lacks field {key!r}")
        pr = cls(
            n_components=int(d.get("n_components", len(d["weights"]))),
            reg_covar=float(d.get("reg_covar", 0.01)),
            max_distance=float(d.get("max_distance", 1.5)),
            classes=tuple(d.get("classes", ("chair", "chair"))),
        )
        pr.weights_ = np.asarray(d["weights"], dtype=np.float64)
        pr.means_ = np.asarray(d["means"], dtype=np.float64)
        pr.covariances_ = np.asarray(d["covariances"], dtype=np.float64)
        k = len(pr.weights_)
        if pr.means_.shape != (k, 3) or pr.covariances_.shape != (k, 3, 3):
            raise ValueError(f"pair prior field 'means'/'covariances' have shapes {pr.means_.shape}, {pr.covariances_.shape}; expected ({k}, 3), ({k}, 3, 3)")
        try:
            L = np.linalg.cholesky(pr.covariances_)
        except np.linalg.LinAlgError:
            raise ValueError("pair prior field 'covariances' is not positive definite") from None
        eye = np.broadcast_to(np.eye(3), L.shape)
        pr.precisions_cholesky_ = np.swapaxes(np.linalg.solve(L, eye), 1, 2)
        pr.angle_cut_ = float(d.get("angle_cut", -np.pi))
        pr.n_samples_ = int(d.get("n_samples", 0))
        pr._set_peak()
        return pr

    def save(self, path: str | Path) -> Path:
        """Write as JSON."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path

    @classmethod
    def load(cls, path: str | Path) -> PairPrior:
        """Read a prior written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no pair prior file at {path}")
        return cls.from_dict(json.loads(path.read_text()))

    # ------------------------------------------------------------------ figure
    def top_view(self, extent: float | None = None, n: int = 121, n_theta: int = 72) -> tuple[np.ndarray, np.ndarray]:
        """Density of the second object's floor position, marginalised over dtheta.

        Returns ``(grid [n], density [n, n])`` with ``density[iz, ix]`` at ``(grid[ix], grid[iz])``.
        """
        e = float(extent or self.max_distance)
        g = np.linspace(-e, e, n)
        th = np.linspace(-np.pi, np.pi, n_theta, endpoint=False)
        Z, X, T = np.meshgrid(g, g, th, indexing="ij")
        pts = np.stack([X.ravel(), Z.ravel(), T.ravel()], -1)
        dens = self.density(pts).reshape(n, n, n_theta).mean(-1) * 2 * np.pi
        return g, dens

    def plot_top_view(self, path: str | Path, title: str | None = None, n: int = 121, n_theta: int = 72) -> Path:
        """Save a top-view figure: where the second object is likely, given one at the origin."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        g, dens = self.top_view(n=n, n_theta=n_theta)
        fig, ax = plt.subplots(figsize=(5.2, 4.6))
        im = ax.imshow(dens, origin="lower", extent=(g[0], g[-1], g[0], g[-1]), cmap="magma")
        fig.colorbar(im, ax=ax, label="density of (dx, dz), per m$^2$")
        # the reference object: a 0.5 m square facing -z, arrow to its front
        ax.add_patch(plt.Rectangle((-0.25, -0.25), 0.5, 0.5, fill=False, ec="cyan", lw=1.5))
        ax.arrow(0, 0, 0, -0.35, color="cyan", width=0.015)
        for w, m in zip(self.weights_, self.means_, strict=True):
            ax.arrow(m[0], m[1], -0.2 * math.sin(m[2]), -0.2 * math.cos(m[2]), color="lime",
                     width=0.01, alpha=min(1.0, 0.3 + 2 * w))
        ax.set_xlabel("dx (m, reference object's right)")
        ax.set_ylabel("dz (m, reference object's back; front is -z)")
        ax.set_title(title or f"{self.classes[1]} relative to a {self.classes[0]} at the origin")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path

    def __repr__(self) -> str:
        fitted = f", fitted on {self.n_samples_}" if hasattr(self, "means_") else ", unfitted"
        return f"PairPrior({self.classes[0]}-{self.classes[1]}, k={self.n_components}{fitted})"
