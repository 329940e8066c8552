"""The arrangement-agnostic floor of the scene term (``pair_floor``) and the paper's configuration."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from seethrough_pgm.inference import graph as G
from seethrough_pgm.inference.config import PAPER_PRIOR, InferenceConfig


class Fixed:
    """A pair density with given ``log(g / g_peak)`` per row."""

    def __init__(self, lr):
        self.lr = np.asarray(lr, float)

    def log_ratio(self, a, b):
        return self.lr[: len(a)]


def poses(d, dtheta=0.0):
    """Pairs of chair poses ``d`` metres apart along x, azimuths differing by ``dtheta``."""
    d = np.atleast_1d(np.asarray(d, float))
    a = np.zeros((len(d), 4))
    a[:, 3] = 1.0
    b = a.copy()
    b[:, 0] = d
    b[:, 2] = dtheta
    return a, b


def test_floor_zero_is_the_papers_term_bit_for_bit():
    lr = np.array([3.0, 0.0, -2.0, -40.0])
    a, b = poses([0.8] * 4)
    e, cl = G.pair_energies(Fixed(lr), a, b, 1e-3, beta=1.0, neutral=0.5, floor=0.0)
    q = np.clip(1.0 / (1.0 + np.exp(np.log(0.5) - lr)), 1e-3, 1 - 1e-3)
    np.testing.assert_array_equal(e, np.log1p(-q) - np.log(q))
    np.testing.assert_array_equal(G.log_q(lr, 0.5), -np.logaddexp(0.0, np.log(0.5) - lr))


@pytest.mark.parametrize("floor", [0.1, 0.5, 1.0])
def test_floor_bounds_the_penalty_of_an_unusual_pair(floor):
    lr = np.array([2.0, -1.0, -8.0, -30.0])  # supported ... never seen
    a, b = poses([0.8] * 4)  # a plausible distance: the profile is 1
    e, _ = G.pair_energies(Fixed(lr), a, b, 1e-6, beta=1.0, neutral=0.5, floor=floor)
    x = np.exp(lr) / 0.5
    np.testing.assert_allclose(e, -np.log(floor + x), rtol=1e-9, atol=1e-9)
    assert e.max() <= -math.log(floor) + 1e-9
    assert np.all(np.diff(e) >= 0)  # less support never costs less
    if floor == 1.0:
        assert np.all(e <= 1e-12)  # neutral or a reward: never a penalty


def test_profile_keeps_the_penalty_for_pairs_too_close_or_facing_apart():
    a, b = poses([0.1, 0.3, 0.4, 0.5, 1.0])
    r = G.floor_profile(a, b, min_distance=0.35)
    np.testing.assert_allclose(r, [0.0, 0.0, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(G.floor_profile(b, a, 0.35), r)  # symmetric
    a, b = poses([0.6, 0.6, 2.0], dtheta=np.array([0.0, math.pi, math.pi]))
    np.testing.assert_allclose(G.floor_profile(a, b, 0.35, facing_distance=1.0), [1.0, 0.0, 1.0])
    cfg = InferenceConfig(pair_floor=1.0, pair_floor_min_distance=0.35)
    a, b = poses([0.1, 0.8])
    lr = np.array([-30.0, -30.0])
    e, _ = G.pair_energies(Fixed(lr), a, b, 1e-3, 1.0, 0.5, G._floor(cfg, a, b))
    assert e[0] == pytest.approx(-math.log(1e-3) + math.log(1 - 1e-3))  # the paper's clip
    assert e[1] == pytest.approx(0.0, abs=1e-9)


def test_factor_density_charges_the_same_energy():
    cfg = InferenceConfig(pair_floor=0.4)
    a, b = poses([0.3, 0.9, 1.2])
    lr = np.array([-5.0, -5.0, 1.0])
    m = G._MappedDensity(Fixed(lr), cfg).score_samples(np.concatenate([a, b], 1))
    q = np.exp(m)
    e, _ = G.pair_energies(Fixed(lr), a, b, 1e-9, 1.0, cfg.pair_neutral, G._floor(cfg, a, b))
    np.testing.assert_allclose(np.log1p(-q) - np.log(q), e, rtol=1e-9, atol=1e-9)


def test_config_fields_checked_and_paper_named():
    for bad in ({"pair_floor": -0.1}, {"pair_floor": 1.5}, {"pair_floor_min_distance": -1.0},
                {"pair_floor_facing_distance": -0.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            InferenceConfig(**bad)
    p = InferenceConfig.paper()
    assert {k: getattr(p, k) for k in PAPER_PRIOR} == PAPER_PRIOR
    assert InferenceConfig.from_dict(p.to_dict()) == p and hash(p) == hash(InferenceConfig.paper())
    assert InferenceConfig() == InferenceConfig.load_default()


def test_fit_prior_families(tmp_path, capsys):
    from seethrough_pgm.cli import main
    from seethrough_pgm.objects.prior import PairPrior

    out, rep = tmp_path / "cc.json", tmp_path / "cc.report.json"
    rc = main(["fit-prior", "--scenes", "30", "--seed", "2", "--heldout", "8", "--components", "2",
               "--families", "rows,stacks", "--out", str(out), "--report", str(rep)])
    assert rc == 0 and PairPrior.load(out).n_components == 2
    r = json.loads(rep.read_text())
    assert r["families"] == ["rows", "stacks"] and r["heldout_family"]["family"] == "dining"
    assert main(["fit-prior", "--families", "rows,nowhere", "--out", str(out)]) == 2
    assert "nowhere" in capsys.readouterr().err
