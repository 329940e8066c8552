"""Tests of the PCA deformable template."""

from __future__ import annotations

import numpy as np
import pytest

from seethrough_pgm.objects import template as T
from seethrough_pgm.objects.template import DeformableTemplate, load_keypointnet_chairs


def _models(n=60, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(6, 3))
    modes = rng.normal(size=(3, 6, 3))
    coef = rng.normal(size=(n, 3)) * [1.0, 0.5, 0.05]
    return base + np.einsum("nk,kjc->njc", coef, modes)


def test_all():
    for name in T.__all__:
        assert hasattr(T, name)


def test_variance_rule_and_whitening():
    X = _models()
    tpl = DeformableTemplate(0.85).fit(X)
    ratio = tpl.explained_variance_ratio_
    # fewest components with cumulative ratio > 0.85
    assert ratio.sum() > 0.85 and ratio[:-1].sum() <= 0.85
    p = tpl.transform(X)
    np.testing.assert_allclose(p.mean(0), 0, atol=1e-9)
    np.testing.assert_allclose(p.std(0, ddof=1), 1, rtol=1e-9)
    # T(p) = mean + sum p_i basis_i
    manual = tpl.mean_ + np.einsum("nk,kjc->njc", p, tpl.basis_)
    np.testing.assert_allclose(tpl.inverse_transform(p), manual)


def test_exact_reconstruction_inside_subspace():
    X = _models()
    tpl = DeformableTemplate(0.999).fit(X)
    assert tpl.n_components_ == 3
    assert tpl.reconstruction_error(X).max() < 1e-9


def test_nearest_and_roundtrip(tmp_path):
    X = _models()
    tpl = DeformableTemplate(0.9, keypoint_names=[f"k{i}" for i in range(6)], name="t").fit(X)
    idx, d = tpl.nearest(tpl.database_p_[[4, 7]])
    assert idx.tolist() == [4, 7] and np.allclose(d, 0)
    back = DeformableTemplate.load(tpl.save(tmp_path / "t.json"))
    assert back.n_components_ == tpl.n_components_ and back.keypoint_names == tpl.keypoint_names
    np.testing.assert_allclose(back.inverse_transform(np.ones(tpl.n_components_)),
                               tpl.inverse_transform(np.ones(tpl.n_components_)), atol=1e-5)


def test_bad_input():
    with pytest.raises(ValueError, match="shape"):
        DeformableTemplate().fit(np.zeros((10, 4)))
    X = _models()
    X[3, 2, 1] = np.nan
    with pytest.raises(ValueError, match="model 3, keypoint 2"):
        DeformableTemplate().fit(X)
    with pytest.raises(ValueError, match="variance"):
        DeformableTemplate(1.5).fit(_models())
    with pytest.raises(RuntimeError, match="not fitted"):
        DeformableTemplate().transform(np.zeros((6, 3)))
    with pytest.raises(ValueError, match="schema"):
        DeformableTemplate.from_dict({"schema": "other"})


def test_keypointnet_metric_scaling(shared_dir):
    X, ids = load_keypointnet_chairs(shared_dir / "data/keypointnet/chair.json", split="test")
    assert len(X) == len(ids) > 150
    legs = X[:, 6:10]
    np.testing.assert_allclose(legs[..., 1].min(1), 0.0, atol=1e-12)  # lowest leg on the floor
    np.testing.assert_allclose(X[:, 4:6, 1].mean(1), 0.45, atol=1e-9)  # front seat at 0.45 m
    # left keypoints have x < 0 (own right is +x), front legs z < 0 (faces -z)
    assert np.all(X[:, 0, 0] < X[:, 1, 0]) and np.all(X[:, 6:8, 2] < X[:, 8:10, 2].min(1, keepdims=True) + 0.3)
    assert np.median(X[:, 6:8, 2]) < 0 < np.median(X[:, 8:10, 2])
    assert 0.7 < np.median(X[:, 0, 1]) < 1.2  # back top height


def test_shipped_chair_template_reconstructs_keypointnet(shared_dir):
    from seethrough_pgm.objects import CHAIR_KEYPOINTS, template_path

    tpl = DeformableTemplate.load(template_path("chair"))
    X, _ = load_keypointnet_chairs(shared_dir / "data/keypointnet/chair.json", split="test",
                                   keypoint_names=CHAIR_KEYPOINTS)
    err = tpl.reconstruction_error(X).mean()
    # measured 0.059 m at 85% variance (5 components); a guard against regressions
    assert err < 0.08


def test_fit_template_cli(tmp_path, capsys):
    from seethrough_pgm.cli import main

    out = tmp_path / "t.json"
    assert main(["fit-template", "--cls", "table", "--n", "12", "--out", str(out)]) == 0
    tpl = DeformableTemplate.load(out)
    assert tpl.n_keypoints == 8 and tpl.name == "table"
    assert main(["fit-template", "--variance", "1.5", "--out", str(out)]) == 2
    assert main(["fit-template", "--cls", "table", "--source", "keypointnet", "--out", str(out)]) == 2
    assert "error" in capsys.readouterr().err
