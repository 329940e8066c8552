"""Tests of the fitting kernel's fast paths: the Levenberg-Marquardt active set (``lm_ftol``),
the closed-form regulariser, per-problem gathered templates and the chained Jacobians."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from seethrough_pgm.camera import Camera
from seethrough_pgm.candidates import CandidateConfig, generate_candidates, heatmaps_from_peaks
from seethrough_pgm.candidates.fit import _bilinear, _lm, _Model
from seethrough_pgm.geometry import object_to_world
from seethrough_pgm.objects import ObjectClass


@pytest.fixture(scope="module")
def chair() -> ObjectClass:
    return ObjectClass.load("chair", priors=False)


@pytest.fixture(scope="module")
def cam() -> Camera:
    return Camera.look(pitch_deg=20, fov_deg=60)


def _params(chair, n, seed):
    rng = np.random.default_rng(seed)
    return torch.tensor(np.c_[rng.uniform(-1, 1, n), rng.uniform(2, 4, n), rng.uniform(-3, 3, n),
                              rng.uniform(0.8, 1.2, n), rng.normal(size=(n, chair.n_shape))])


def test_gathered_projection_matches_autograd(chair, cam):
    model = _Model(chair.template, cam, torch.float64)
    params = _params(chair, 4, 2)
    idx = torch.tensor([[0, 5], [2, 3], [7, 1], [4, 4]])
    uv, depth, J, _ = model.project(params, idx, pre=model.gather(idx))
    uv2, _, J2, _ = model.project(params, idx)
    np.testing.assert_array_equal(uv.numpy(), uv2.numpy())
    np.testing.assert_array_equal(J.numpy(), J2.numpy())
    for b in range(4):
        Ja = torch.autograd.functional.jacobian(
            lambda v, b=b: model.project(v[None], idx[b:b + 1], jac=False)[0][0], params[b])
        np.testing.assert_allclose(J[b].numpy(), Ja.numpy(), rtol=1e-7, atol=1e-7)


def test_chained_map_jacobian_matches_autograd(chair, cam):
    """The refinement's Jacobian: map gradients chained through the world points."""
    model = _Model(chair.template, cam, torch.float64)
    rng = np.random.default_rng(3)
    maps = torch.tensor(rng.random((chair.n_keypoints, 60, 80)))
    sc, of = (0.25, 0.25), (0.0, 0.0)
    ch = torch.arange(chair.n_keypoints)
    params = _params(chair, 3, 4)

    def val(p):
        uv, _, _, _ = model.project(p, jac=False)
        return _bilinear(maps, sc, of, uv, ch, grad=False)[0]

    uv, _, ctx, _ = model.project_ctx(params)
    _, g = _bilinear(maps, sc, of, uv, ch)
    duv = ctx["duv"]
    D = g[..., 0, None] * duv[..., 0, :] + g[..., 1, None] * duv[..., 1, :]
    J = model.chain(D[:, :, None, :], ctx)[:, :, 0, :]
    for b in range(3):
        # bilinear sampling is piecewise smooth: compare with central differences in each cell
        Jn = torch.zeros_like(J[b])
        for j in range(model.P):
            e = torch.zeros(model.P, dtype=torch.float64)
            e[j] = 1e-7
            Jn[:, j] = (val((params[b] + e)[None])[0] - val((params[b] - e)[None])[0]) / 2e-7
        np.testing.assert_allclose(J[b].numpy(), Jn.numpy(), rtol=1e-4, atol=1e-5)


def _quadratic_fun(target):
    """Residuals ``params - target`` on a few coordinates (a convex problem LM solves fast)."""

    def fun(params, rows=None, jac=True):
        t = target if rows is None else target[rows]
        r = (params[:, :2] - t) * torch.tensor([1.0, 3.0], dtype=params.dtype)
        J = torch.zeros(len(params), 2, params.shape[1], dtype=params.dtype)
        J[:, 0, 0], J[:, 1, 1] = 1.0, 3.0
        return r, (J if jac else None), torch.ones(len(params), dtype=torch.bool)

    return fun


def test_lm_active_set_stops_converged_problems_only():
    rng = np.random.default_rng(5)
    target = torch.tensor(rng.normal(size=(50, 2)))
    p0 = torch.tensor(rng.normal(size=(50, 3)))
    reg = (torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    full = _lm(_quadratic_fun(target), p0, 40, reg=reg)
    fast = _lm(_quadratic_fun(target), p0, 40, reg=reg, ftol=1e-10)
    for a, b in zip(full, fast, strict=True):
        assert a.shape == b.shape
    np.testing.assert_allclose(fast[0].numpy(), full[0].numpy(), atol=1e-6)
    np.testing.assert_allclose(fast[0][:, :2].numpy(), target.numpy(), atol=1e-6)
    np.testing.assert_allclose(fast[0][:, 2].numpy(), 1.0, atol=1e-6)  # the regulariser's centre
    assert bool(fast[2].all())
    # a locked column (free = 0) stays at its start
    free = torch.ones(50, 3, dtype=torch.float64)
    free[:, 1] = 0.0
    locked = _lm(_quadratic_fun(target), p0, 40, reg=reg, free=free, ftol=1e-10)
    np.testing.assert_array_equal(locked[0][:, 1].numpy(), p0[:, 1].numpy())


def _crowd(chair, cam, seed, n=6):
    rng = np.random.default_rng(seed)
    pts = [[] for _ in range(chair.n_keypoints)]
    poses = []
    for _ in range(n):
        g = (rng.uniform(-1.5, 1.5), rng.uniform(2.5, 5.5), rng.uniform(-np.pi, np.pi))
        poses.append(g)
        uv = cam.project(object_to_world(chair.models[rng.integers(len(chair.models))], *g))
        for k in np.flatnonzero(cam.in_image(uv)):
            pts[k].append(uv[k])
    return [np.asarray(p, float).reshape(-1, 2) for p in pts], poses


def test_active_set_is_deterministic_and_finds_the_same_chairs(chair, cam):
    pk, poses = _crowd(chair, cam, 11)
    hm = heatmaps_from_peaks(pk, chair.channels, cam.size, sigma=4.0, stride=4)
    cfg = CandidateConfig()
    assert cfg.lm_ftol is not None
    a = generate_candidates(chair, cam, pk, hm, cfg)
    b = generate_candidates(chair, cam, pk, hm, cfg)
    for f in ("x", "z", "theta", "scale", "p", "L"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    every = generate_candidates(chair, cam, pk, hm, replace(cfg, lm_ftol=None))

    def found(c):
        out = []
        for x, z, th in poses:
            d = np.hypot(c.x - x, c.z - z)
            e = np.abs((c.theta - th + math.pi) % (2 * math.pi) - math.pi)
            out.append(bool(np.any((d < 0.15) & (e < math.radians(15)))))
        return out

    assert found(a) == found(every)


def test_woodbury_step_equals_the_direct_solve():
    """Fewer residuals than parameters: the R x R Woodbury solve gives the P x P solve's step."""
    from seethrough_pgm.candidates.fit import _damped_step

    rng = np.random.default_rng(8)
    B, P = 64, 13
    params = torch.tensor(rng.normal(size=(B, P)))
    lam = torch.tensor(10.0 ** rng.uniform(-7, 3, B))
    eps = torch.full((P,), 1e-6, dtype=torch.float64)
    w = torch.tensor(np.r_[0, 0, 0, 1, np.ones(P - 4)], dtype=torch.float64)
    c0 = torch.zeros(P, dtype=torch.float64)
    free = torch.ones(B, P, dtype=torch.float64)
    free[::3, 3] = 0.0  # locked scales
    for R in (4, 8, 20):  # Woodbury, Woodbury, direct
        J = torch.tensor(rng.normal(size=(B, R, P))) * free[:, None, :]
        r = torch.tensor(rng.normal(size=(B, R)))
        step, info = _damped_step(J, r, params, lam, eps, w, c0, free)
        wf = w * free
        A = J.transpose(1, 2) @ J
        d0 = torch.diagonal(A, dim1=1, dim2=2) + wf * wf
        A = A + torch.diag_embed(wf * wf + lam[:, None] * (d0 + eps))
        g = (J.transpose(1, 2) @ r[..., None])[..., 0] + wf * wf * (params - c0)
        want = torch.linalg.solve(A, -g)
        assert bool((info == 0).all())
        np.testing.assert_allclose(step.numpy(), want.numpy(), rtol=1e-6, atol=1e-9)
        assert bool((step[::3, 3] == 0).all())  # a locked column does not move


def test_greedy_merge_matches_the_quadratic_loop():
    from seethrough_pgm.candidates.fit import _wrap_period
    from seethrough_pgm.candidates.rank import _greedy_merge

    rng = np.random.default_rng(9)
    for n, period, limit in ((400, 2 * math.pi, 400), (300, math.pi, 40), (1, 2 * math.pi, 5), (0, 2 * math.pi, 5)):
        x, z = rng.uniform(0, 1, n), rng.uniform(0, 1, n)
        th = rng.uniform(-math.pi, math.pi, n)
        got = _greedy_merge(x, z, th, 0.1, math.radians(15), period, limit)
        alive, want = np.ones(n, bool), []
        while alive.any() and len(want) < limit:
            i = int(np.argmax(alive))
            want.append(i)
            alive &= ~((np.hypot(x - x[i], z - z[i]) < 0.1)
                       & (np.abs(_wrap_period(th - th[i], period)) < math.radians(15)))
        np.testing.assert_array_equal(got, np.asarray(want, np.int64))


def test_close_to_cheaper_drops_only_within_a_group():
    from seethrough_pgm.candidates.fit import _close_to_cheaper

    P = np.zeros((6, 5))
    P[:, 0] = [0.0, 0.01, 0.5, 0.0, 0.02, 0.0]
    P[:, 2] = [0.0, 0.0, 0.0, 0.0, 1.0, 0.0]  # row 4: same place, another azimuth
    cost = np.array([1.0, 0.5, 0.1, 2.0, 0.2, np.inf])
    groups = np.array([0, 0, 0, 1, 0, 0])
    drop = _close_to_cheaper(P, cost, groups, 0.05, math.radians(5), 2 * math.pi)
    # row 0 lies next to the cheaper row 1 of its group; row 3 is alone in group 1; row 5's
    # cost is infinite (never dropped, never drops)
    assert drop.tolist() == [True, False, False, False, False, False]


def test_pruned_starts_and_level_merge_keep_the_chairs(chair, cam):
    """The work cuts (pair starts that give up early, near-duplicates dropped between levels)
    find the chairs the full work finds, deterministically."""
    pk, poses = _crowd(chair, cam, 12, n=8)
    hm = heatmaps_from_peaks(pk, chair.channels, cam.size, sigma=4.0, stride=4)
    cfg = CandidateConfig(lm_prune_iter=5, level_merge=0.5)
    assert CandidateConfig().lm_prune_iter is None and CandidateConfig().level_merge is None
    a = generate_candidates(chair, cam, pk, hm, cfg)
    b = generate_candidates(chair, cam, pk, hm, cfg)
    for f in ("x", "z", "theta", "scale", "p", "L"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    full = generate_candidates(chair, cam, pk, hm, replace(cfg, lm_prune_iter=None, level_merge=None))

    def found(c):
        out = []
        for x, z, th in poses:
            d = np.hypot(c.x - x, c.z - z)
            e = np.abs((c.theta - th + math.pi) % (2 * math.pi) - math.pi)
            out.append(bool(np.any((d < 0.15) & (e < math.radians(15)))))
        return out

    assert found(a) == found(full)
    assert sum(found(a)) >= len(poses) - 2


@pytest.mark.parametrize("field, value", [("lm_prune_iter", 0), ("lm_prune_frac", -1.0),
                                          ("level_merge", float("nan"))])
def test_work_cut_knobs_are_validated(field, value):
    with pytest.raises(ValueError, match=field):
        CandidateConfig(**{field: value})


def test_bilinear_framed_maps_give_the_same_samples():
    rng = np.random.default_rng(10)
    maps = torch.tensor(rng.random((3, 7, 9)))
    uv = torch.tensor(rng.uniform(-12, 45, (50, 3, 2)))
    uv[0, 0, 0] = float("nan")
    ch = torch.arange(3)
    a = _bilinear(maps, (0.25, 0.25), (0.0, 0.0), uv, ch)
    b = _bilinear(maps, (0.25, 0.25), (0.0, 0.0), uv, ch,
                  framed=torch.nn.functional.pad(maps, (1, 1, 1, 1)))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.numpy(), y.numpy())
    # a reference sampler: zero outside the map, bilinear inside
    m = maps.numpy()
    mx, my = uv[..., 0].numpy() * 0.25, uv[..., 1].numpy() * 0.25

    def px(c, yy, xx):
        return m[c, yy, xx] if 0 <= yy < 7 and 0 <= xx < 9 else 0.0

    for i in range(50):
        for c in range(3):
            if not (np.isfinite(mx[i, c]) and np.isfinite(my[i, c])):
                assert a[0][i, c] == 0
                continue
            x0, y0 = int(np.floor(mx[i, c])), int(np.floor(my[i, c]))
            fx, fy = mx[i, c] - x0, my[i, c] - y0
            want = ((px(c, y0, x0) * (1 - fx) + px(c, y0, x0 + 1) * fx) * (1 - fy)
                    + (px(c, y0 + 1, x0) * (1 - fx) + px(c, y0 + 1, x0 + 1) * fx) * fy)
            assert abs(float(a[0][i, c]) - want) < 1e-12
