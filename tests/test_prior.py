"""Tests of the pair prior (GMM over relative poses, max-mixture)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from seethrough_pgm.objects import prior as P
from seethrough_pgm.objects.prior import PairPrior, relative_pose, relative_poses, wrap


def _data(n=400, seed=0):
    rng = np.random.default_rng(seed)
    a = np.c_[rng.normal([0.6, 0.0], 0.04, (n, 2)), rng.normal(0.0, 0.05, n)]  # side by side
    b = np.c_[rng.normal([0.0, -1.0], 0.05, (n, 2)), wrap(rng.normal(np.pi, 0.08, n))]  # facing
    return np.concatenate([a, b])


def test_all():
    for name in P.__all__:
        assert hasattr(P, name)


def test_relative_pose_convention():
    # an object at azimuth 90 deg faces -x; its right (+x of its frame) is world -z
    i = np.array([1.0, 2.0, np.pi / 2])
    j = np.array([1.0, 1.0, np.pi / 2 + 0.3])
    np.testing.assert_allclose(relative_pose(i, j), [1.0, 0.0, 0.3], atol=1e-12)
    # inverse relation: j in i, then i in j, composes to identity
    d1, d2 = relative_pose(i, j), relative_pose(j, i)
    assert math.isclose(d1[2], -d2[2]) and math.isclose(np.hypot(*d1[:2]), np.hypot(*d2[:2]))


def test_relative_poses_both_orderings_and_distance():
    scene = {"chair": np.array([[0.0, 0.0, 0.0], [0.6, 0.0, 0.0], [5.0, 0.0, 0.0]]),
             "table": np.array([[0.3, -0.8, 0.0]])}
    X = relative_poses([scene], "chair", "chair", 1.5)
    assert X.shape == (2, 3)  # (0,1) and (1,0); the far chair is out of range
    np.testing.assert_allclose(sorted(X[:, 0]), [-0.6, 0.6])
    assert relative_poses([scene], "chair", "table").shape == (2, 3)
    assert relative_poses([scene], "table", "chair").shape == (2, 3)


def test_density_matches_wrapped_gaussian_reference():
    pr = PairPrior(n_components=2, n_init=1).fit(_data())
    Xq = np.array([[0.6, 0.0, 0.0], [0.0, -1.0, np.pi - 0.01], [0.0, -1.0, -np.pi + 0.01], [0.3, 0.3, 1.0]])
    ref = np.zeros(len(Xq))
    for w, m, S in zip(pr.weights_, pr.means_, pr.covariances_, strict=True):
        d = Xq - m
        d[:, 2] = wrap(d[:, 2])
        ref += w * multivariate_normal(np.zeros(3), S).pdf(d)
    np.testing.assert_allclose(pr.density(Xq), ref, rtol=1e-9)
    # the +-pi mode is one mode: both representatives score alike
    assert abs(pr.score_samples(Xq[1:2])[0] - pr.score_samples(Xq[2:3])[0]) < 0.1
    assert pr.relative_density(Xq).max() <= 1.0


def test_max_mixture_is_min_over_components():
    pr = PairPrior(n_components=3, n_init=1).fit(_data())
    X = _data(20, 1)
    nll, k = pr.max_mixture_nll(X)
    comp = -(pr.component_log_density(X) + np.log(pr.weights_))
    np.testing.assert_allclose(nll, comp.min(1))
    assert np.all(k == comp.argmin(1))
    assert np.all(nll >= pr.nll(X) - 1e-12)  # max-mixture upper-bounds the full NLL
    arr = pr.max_mixture_arrays()
    d = X[:, None] - arr["mean"][None]
    d[..., 2] = wrap(d[..., 2])
    y = np.einsum("nkc,kcd->nkd", d, arr["prec_chol"])
    np.testing.assert_allclose((0.5 * (y**2).sum(-1) - arr["log_const"]).min(1), nll)


def test_gmm_beats_single_gaussian_and_reg_covar():
    X = _data()
    gmm = PairPrior(n_components=5, n_init=1).fit(X)
    one = PairPrior(n_components=1).fit(X)
    held = _data(200, 7)
    assert gmm.score(held) > one.score(held) + 1.0
    # the 0.01 on the diagonal bounds every variance from below
    assert np.all(np.linalg.eigvalsh(gmm.covariances_) >= 0.01 - 1e-9)


def test_save_load_roundtrip(tmp_path):
    pr = PairPrior(n_components=2, n_init=1, classes=("chair", "table")).fit(_data())
    back = PairPrior.load(pr.save(tmp_path / "p.json"))
    X = _data(10, 3)
    np.testing.assert_allclose(back.score_samples(X), pr.score_samples(X), rtol=1e-9)
    assert back.classes == ("chair", "table")


def test_pair_nll_unordered_and_gated():
    pr = PairPrior(n_components=2, n_init=1).fit(_data())
    a = np.array([0.0, 0.0, 0.2, 1.0])
    b = np.array([0.5, 0.3, 0.1, 1.0])
    assert math.isclose(pr.pair_nll(a, b), pr.pair_nll(b, a))
    assert np.isnan(pr.pair_nll(a, np.array([3.0, 0.0, 0.0, 1.0])))


def test_bad_input():
    with pytest.raises(ValueError, match="shape"):
        PairPrior().fit(np.zeros((50, 2)))
    with pytest.raises(ValueError, match="at least"):
        PairPrior(5).fit(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="NaN"):
        PairPrior(1).fit(np.full((10, 3), np.nan))
    with pytest.raises(RuntimeError, match="not fitted"):
        PairPrior().score_samples(np.zeros((1, 3)))


def test_top_view_figure(tmp_path):
    pr = PairPrior(n_components=2, n_init=1).fit(_data())
    g, dens = pr.top_view(n=41, n_theta=24)
    ix = np.argmin(np.abs(g - 0.6))
    iz = np.argmin(np.abs(g - 0.0))
    assert dens[iz, ix] > dens[np.argmin(np.abs(g - 1.2)), np.argmin(np.abs(g + 1.2))]
    assert pr.plot_top_view(tmp_path / "f.png", n=31, n_theta=12).stat().st_size > 1000


def test_fit_prior_cli(tmp_path, capsys):
    from seethrough_pgm.cli import main

    out = tmp_path / "cc.json"
    rc = main(["fit-prior", "--scenes", "40", "--seed", "3", "--heldout", "0", "--components", "2",
               "--out", str(out)])
    assert rc == 0 and PairPrior.load(out).n_components == 2
    assert main(["fit-prior", "--scenes", "0", "--out", str(out)]) == 2
    assert main(["fit-prior", "--classes", "chair", "--out", str(out)]) == 2
    assert "error" in capsys.readouterr().err
