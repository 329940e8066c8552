"""Tests of candidate generation: projection Jacobians, map sampling, pair fits, refinement."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from seethrough_pgm import candidates as C
from seethrough_pgm.camera import Camera
from seethrough_pgm.candidates import (
    CandidateConfig,
    Candidates,
    generate_candidates,
    heatmaps_from_peaks,
    pair_index,
    pair_problems,
    propose_pairs,
    reference_pair_fit,
    refine_candidates,
    solve_pairs,
)
from seethrough_pgm.geometry import object_to_world, wrap_angle
from seethrough_pgm.objects import ObjectClass
from seethrough_pgm.prior import PairPrior


@pytest.fixture(scope="module")
def chair() -> ObjectClass:
    return ObjectClass.load("chair", priors=False)


@pytest.fixture(scope="module")
def cam() -> Camera:
    return Camera.look(pitch_deg=20, fov_deg=60)


def _scene(obj, cam, n, seed):
    rng = np.random.default_rng(seed)
    gts, pts = [], [[] for _ in range(obj.n_keypoints)]
    for _ in range(n):
        m = obj.models[rng.integers(len(obj.models))]
        g = (rng.uniform(-1.2, 1.2), rng.uniform(2.5, 5.0), rng.uniform(-np.pi, np.pi))
        uv = cam.project(object_to_world(m, *g))
        inside = cam.in_image(uv)
        if inside.sum() < 2:
            continue
        gts.append(g)
        for k in np.flatnonzero(inside):
            pts[k].append(uv[k])
    return gts, [np.asarray(p, float).reshape(-1, 2) for p in pts]


def _hit(c: Candidates, g, dm=0.15, ddeg=15.0):
    d = np.hypot(c.x - g[0], c.z - g[1])
    a = np.abs(wrap_angle(c.theta - g[2]))
    return bool(np.any((d < dm) & (a < math.radians(ddeg))))


def test_all():
    for name in C.__all__:
        assert hasattr(C, name)


def test_projection_jacobian_matches_autograd(chair, cam):
    model = C._Model(chair.template, cam, torch.float64)
    rng = np.random.default_rng(1)
    P = np.c_[rng.uniform(-1, 1, 3), rng.uniform(2, 4, 3), rng.uniform(-3, 3, 3),
              rng.uniform(0.8, 1.2, 3), rng.normal(size=(3, chair.n_shape))]
    params = torch.tensor(P)
    uv, depth, J, Xw = model.project(params)
    # world points agree with the numpy pose convention
    for b in range(3):
        k3 = chair.template.inverse_transform(P[b, 4:])
        np.testing.assert_allclose(Xw[b].numpy(), object_to_world(k3, *P[b, :4]), atol=1e-12)
        np.testing.assert_allclose(uv[b].numpy(), cam.project(Xw[b].numpy()), atol=1e-9)
    for b in range(3):
        Ja = torch.autograd.functional.jacobian(lambda v: model.project(v[None], jac=False)[0][0], params[b])
        np.testing.assert_allclose(J[b].numpy(), Ja.numpy(), rtol=1e-7, atol=1e-7)


def test_bilinear_matches_heatmaps_sample(cam):
    rng = np.random.default_rng(2)
    pk = [rng.uniform([0, 0], [320, 240], (3, 2)) for _ in range(2)]
    hm = heatmaps_from_peaks(pk, ("a", "b"), cam.size, sigma=4.0, stride=4)
    xy = rng.uniform([-5, -5], [325, 245], (50, 2, 2))
    v_ref, g_ref = hm.sample(xy, gradient=True)
    v, g = C._bilinear(torch.tensor(hm.maps, dtype=torch.float64), hm.scale, hm.offset,
                       torch.tensor(xy), torch.arange(2))
    np.testing.assert_allclose(v.numpy(), v_ref, atol=1e-6)
    np.testing.assert_allclose(g.numpy(), g_ref, atol=1e-6)


def test_pair_index():
    p = pair_index([2, 0, 3])
    assert p.shape == (6, 2, 2)
    assert np.all(p[:, 0, 0] != p[:, 1, 0])
    assert pair_index([5]).shape == (0, 2, 2)


def test_single_chair_recovered_exactly(chair, cam):
    g = (0.3, 3.2, 0.7)
    uv = cam.project(object_to_world(chair.template.mean_, *g))
    pk = [uv[k : k + 1] for k in range(8)]
    c = generate_candidates(chair, cam, pk)
    assert len(c) >= 1
    best = c.select([0])
    assert abs(best.x[0] - g[0]) < 0.02 and abs(best.z[0] - g[1]) < 0.02
    assert abs(wrap_angle(best.theta[0] - g[2])) < math.radians(2)
    assert best.L[0] < 0.05
    assert np.all(np.diff(c.L) >= 0)  # sorted by L
    # projected keypoints of the record are consistent with its pose
    np.testing.assert_allclose(best.keypoints_2d[0], uv, atol=1.5)


def test_two_keypoints_suffice(chair, cam):
    g = (-0.4, 3.0, -2.0)
    uv = cam.project(object_to_world(chair.template.mean_, *g))
    for a, b in [(0, 6), (2, 5), (6, 7), (1, 3)]:
        pk = {chair.keypoint_names[a]: uv[a : a + 1], chair.keypoint_names[b]: uv[b : b + 1]}
        props = propose_pairs(chair, cam, pk)
        assert len(props) >= 1
        assert _hit(props, g), (a, b)  # among the distinct minima of the pair
        assert np.all(props.source[:, :, 0] == [a, b])


def test_recall_on_random_scenes(chair, cam):
    found = total = 0
    for seed in range(2):
        gts, pk = _scene(chair, cam, 6, seed)
        c = generate_candidates(chair, cam, pk)
        assert len(c) <= CandidateConfig().max_candidates
        found += sum(_hit(c, g) for g in gts)
        total += len(gts)
    assert total >= 8 and found / total >= 0.9


def test_batched_matches_scipy_reference(chair, cam):
    gts, pk = _scene(chair, cam, 3, 5)
    prob = pair_problems(chair, cam, pk, CandidateConfig(vertical_pair_m=None))  # every start active
    assert prob["active"].all()
    rng = np.random.default_rng(0)
    Np, S = prob["starts"].shape[:2]
    pick = rng.choice(Np * S, 12, replace=False)
    q = np.repeat(prob["q"], S, 0)[pick]
    kp = np.repeat(prob["kp"], S, 0)[pick]
    starts = prob["starts"].reshape(Np * S, -1)[pick]
    cfg = CandidateConfig(init_iters=60)
    P, cost = solve_pairs(chair, cam, q, kp, starts, cfg)
    for i in range(len(pick)):
        Pr, cr = reference_pair_fit(chair, cam, q[i], kp[i], starts[i], cfg)
        assert cost[i] <= cr + 1e-6
        if abs(cost[i] - cr) < 1e-6 * max(1.0, cr):
            np.testing.assert_allclose(P[i, :2], Pr[:2], atol=1e-2)  # flat valleys: 1 cm


def test_refine_with_prior_pulls_toward_mode(chair, cam):
    rng = np.random.default_rng(0)
    X = np.c_[rng.normal([0.6, 0.0], 0.02, (300, 2)), rng.normal(0, 0.03, 300)]
    pr = PairPrior(n_components=2, n_init=1).fit(X)
    fixed_pose = (0.0, 3.0, 0.0)
    uv = cam.project(object_to_world(chair.template.mean_, *fixed_pose))
    pk = [uv[k : k + 1] for k in range(8)]
    hm = heatmaps_from_peaks(pk, chair.channels, cam.size, sigma=3)
    fixed = generate_candidates(chair, cam, pk, hm).select([0])
    # a candidate 0.8 m to the fixed chair's left, on empty maps: only the prior acts
    empty = heatmaps_from_peaks([np.zeros((0, 2))] * 8, chair.channels, cam.size)
    start = Candidates.concatenate([fixed])
    start = Candidates(**{**{f: getattr(start, f) for f in start.__dataclass_fields__},
                          "x": [-0.8], "z": [3.05], "theta": [0.1]})
    out = refine_candidates(chair, cam, empty, start, fixed=fixed, priors={"chair": pr}, filter=False)
    # the fixed chair, seen from the candidate, should sit at the prior's mode (0.6, 0, 0)
    from seethrough_pgm.prior import relative_pose

    d = relative_pose(out.poses[0], fixed.poses[0])
    assert abs(d[0] - 0.6) < 0.05 and abs(d[1]) < 0.05 and abs(d[2]) < 0.05
    # without the prior nothing moves
    same = refine_candidates(chair, cam, empty, start, filter=False)
    np.testing.assert_allclose(same.poses[0, :3], start.poses[0, :3], atol=1e-9)
    # a fixed object of a class without a prior adds no term
    sofa = Candidates(**{**{f: getattr(fixed, f) for f in fixed.__dataclass_fields__}, "cls": ["sofa"]})
    other = refine_candidates(chair, cam, empty, start, fixed=sofa, priors={"chair": pr}, filter=False)
    np.testing.assert_allclose(other.poses[0, :3], start.poses[0, :3], atol=1e-9)


def test_bad_input(chair, cam):
    empty = [np.zeros((0, 3))] * 8
    assert len(generate_candidates(chair, cam, empty)) == 0
    one = [np.zeros((0, 3))] * 8
    one[2] = np.array([[100.0, 120.0, 0.9]])
    assert len(generate_candidates(chair, cam, one)) == 0
    two_same = list(empty)
    two_same[0] = np.array([[100.0, 120.0, 0.9], [200.0, 100.0, 0.8]])
    assert len(generate_candidates(chair, cam, two_same)) == 0
    # a camera looking at the sky: every ray misses the floor plane below it
    sky = Camera.look(pitch_deg=-60, fov_deg=40)
    pk = [np.array([[160.0, 60.0 + 10 * k]]) for k in range(8)]
    assert len(generate_candidates(chair, sky, pk)) == 0
    hm = heatmaps_from_peaks(pk, chair.channels, cam.size)
    bad = hm.maps.copy()
    bad[3, 5, 5] = np.nan
    from seethrough_pgm.keypoints import Heatmaps

    with pytest.raises(ValueError, match="NaN"):
        generate_candidates(chair, cam, pk, Heatmaps(bad, hm.channels, hm.image_size))
    with pytest.raises(ValueError, match="no channel"):
        generate_candidates(chair, cam, pk, hm.select(hm.channels[:4]))
    with pytest.raises(ValueError, match="shape"):
        generate_candidates(chair, cam, [np.zeros((2, 5))] * 8)
    with pytest.raises(ValueError, match="max_candidates"):
        CandidateConfig(max_candidates=0)


def test_candidates_record(chair, cam):
    gts, pk = _scene(chair, cam, 2, 3)
    c = generate_candidates(chair, cam, pk)
    assert c.keypoints_2d.shape == (len(c), 8, 2) and c.p.shape == (len(c), chair.n_shape)
    with pytest.raises(ValueError):
        c.x[0] = 1.0
    both = Candidates.concatenate([c, c.select([0])])
    assert len(both) == len(c) + 1
    assert np.all(np.abs(c.theta) <= np.pi)
    # source indexes the caller's peak lists
    for (ka, ia), (kb, ib) in c.source[:5]:
        assert ka != kb and ia < len(pk[ka]) and ib < len(pk[kb])
    # what inference reads: the loss, boxes around the fitted keypoints, the class
    from seethrough_pgm.world.boxes import box_from_points

    np.testing.assert_array_equal(c.loss, np.where(np.isfinite(c.L), c.L, c.L_init))
    np.testing.assert_array_equal(c.boxes, box_from_points(c.keypoints_3d, c.theta))
    np.testing.assert_array_equal(c.select([2, 0]).boxes, c.boxes[[2, 0]])
    assert c.name == "chair" and Candidates.empty("chair", 8, 2).name == ""
    assert not c.boxes.flags.writeable


def test_package_keeps_the_old_module_names():
    import importlib

    for mod, names in {
        "seethrough_pgm.candidates.config": ["CandidateConfig"],
        "seethrough_pgm.candidates.record": ["Candidates", "CandidateBlock"],
        "seethrough_pgm.candidates.fit": ["solve_pairs", "reference_pair_fit", "_lm", "_Model", "_bilinear"],
        "seethrough_pgm.candidates.proposals": ["propose_pairs", "pair_problems", "pair_index",
                                                "heatmaps_from_peaks", "_class_peaks", "_depth_factors"],
        "seethrough_pgm.candidates.refine": ["refine_candidates", "_prior_arrays"],
        "seethrough_pgm.candidates.rank": ["_merge", "_coverage_rank", "_explained_away"],
        "seethrough_pgm.candidates.generate": ["generate_candidates"],
    }.items():
        m = importlib.import_module(mod)
        for n in names:
            assert getattr(C, n) is getattr(m, n), (mod, n)


def test_deterministic(chair, cam):
    gts, pk = _scene(chair, cam, 3, 9)
    a = generate_candidates(chair, cam, pk)
    b = generate_candidates(chair, cam, pk)
    assert len(a) == len(b) and np.array_equal(a.poses, b.poses) and np.array_equal(a.L, b.L)


def test_depth_hypotheses_recover_a_taller_chair(chair, cam):
    # only the two back-top corners of a chair 12% larger than the template: the free fit keeps
    # the mean height (wrong depth); a scale-locked hypothesis near 1.12 lands on it
    g = (0.2, 4.0, 0.3)
    uv = cam.project(object_to_world(chair.template.mean_, *g, 1.12))
    pk = {chair.keypoint_names[0]: uv[0:1], chair.keypoint_names[1]: uv[1:2]}
    plain = generate_candidates(chair, cam, pk, config=CandidateConfig(depth_scales=()))
    assert not _hit(plain, g)
    cfg = CandidateConfig(depth_scales=(0.9, 1.1))
    props = propose_pairs(chair, cam, pk, cfg)
    locked = props.locked[:, 0]
    assert locked.sum() >= 1 and np.all(props.source[:, :, 0] == [0, 1])
    # locked scales stay at their hypotheses through the refinement, and stay marked (a later
    # refit, e.g. the pipeline's, keeps them too); a copy without the marks lets them move
    hm = heatmaps_from_peaks([uv[k : k + 1] if k < 2 else np.zeros((0, 2)) for k in range(8)],
                             chair.channels, cam.size)
    ref = refine_candidates(chair, cam, hm, props, cfg, filter=False)
    np.testing.assert_allclose(ref.scale[locked], props.scale[locked], atol=1e-12)
    assert np.array_equal(ref.locked, props.locked)
    again = refine_candidates(chair, cam, hm, ref, cfg, filter=False)
    np.testing.assert_allclose(again.scale[locked], props.scale[locked], atol=1e-12)
    free = Candidates(**{**{f: getattr(props, f) for f in props.__dataclass_fields__}, "locked": None})
    assert not free.locked.any()
    moved = refine_candidates(chair, cam, hm, free, cfg, filter=False)
    assert np.abs(moved.scale[locked] - props.scale[locked]).max() > 1e-6
    assert _hit(generate_candidates(chair, cam, pk, config=cfg), g)
    # a floor-contact pair gets no hypotheses
    pk2 = {chair.keypoint_names[0]: uv[0:1], chair.keypoint_names[6]: uv[6:7]}
    assert not propose_pairs(chair, cam, pk2, cfg).locked.any()
    with pytest.raises(ValueError, match="depth_scales"):
        CandidateConfig(depth_scales=(0.0,))


def test_explained_away():
    peaks = [np.array([[10.0, 10.0]]), np.array([[50.0, 50.0]]), np.array([[90.0, 90.0]])]
    uv = np.array([
        [[10, 10], [50, 50], [90, 90]],  # matches all three
        [[11, 10], [50, 51], [0, 0]],  # a strict subset of row 0: explained away
        [[10, 10], [50, 50], [90, 90]],  # the same set: kept
        [[200, 0], [0, 0], [91, 90]],  # a subset, but of row 0 only: explained away
        [[200, 0], [0, 0], [0, 0]],  # matches nothing: the empty set is a subset
    ], float)
    np.testing.assert_array_equal(C._explained_away(uv, peaks, 3.0), [False, True, False, True, True])
    # a better candidate explains a later one, never the reverse
    np.testing.assert_array_equal(C._explained_away(uv[[1, 0]], peaks, 3.0), [False, False])


def test_cap_explain_ranks_by_L_among_the_kept(chair, cam):
    gts, pk = _scene(chair, cam, 6, 4)
    cap = 4
    full = generate_candidates(chair, cam, pk, config=CandidateConfig(max_candidates=1000, cap_explain_px=None))
    plain = generate_candidates(chair, cam, pk, config=CandidateConfig(max_candidates=cap, cap_explain_px=None))
    np.testing.assert_array_equal(plain.L, full.L[:cap])  # the paper's cap: lowest L
    c = generate_candidates(chair, cam, pk, config=CandidateConfig(max_candidates=cap, cap_explain_px=6.0))
    assert len(c) == cap and np.all(np.diff(c.L) >= 0)
    assert all(np.any(full.L == v) for v in c.L)  # picks among the same merge's survivors
    with pytest.raises(ValueError, match="cap_explain_px"):
        CandidateConfig(cap_explain_px=0.0)


def test_depth_factors_dense_where_depth_is_sensitive():
    cfg = CandidateConfig(depth_scales=(0.8, 0.9, 1.1, 1.2), depth_step_m=0.15, depth_max_hypotheses=30)
    # back top (0.85 m) at 4 m from a 1.5 m camera: 5% of scale moves it 0.26 m, so the grid
    # must be finer than the given factors; a seat pair (0.45 m) at 1 m keeps the given ones
    f, n = C._depth_factors(cfg, np.array([0.85, 0.45]), np.array([4.0, 1.0]), 1.5)
    assert n[1] == 4 and n[0] > 4 and len(f) == n.sum()
    fb = f[: n[0]]
    assert fb.min() >= 0.8 - 1e-12 and fb.max() <= 1.2 + 1e-12 and not np.any(np.isclose(fb, 1.0))
    step_m = np.diff(np.sort(np.r_[fb, 1.0])) * 4.0 * 0.85 / (1.5 - 0.85)
    assert step_m.max() <= 0.15 + 1e-9
    np.testing.assert_array_equal(f[n[0]:], [0.8, 0.9, 1.1, 1.2])
    assert set([0.8, 0.9, 1.1, 1.2]) <= set(fb.tolist())
    # without a step: the given factors, for every minimum
    f0, n0 = C._depth_factors(CandidateConfig(depth_scales=(0.9, 1.1), depth_step_m=None), np.array([0.85]), np.array([4.0]), 1.5)
    np.testing.assert_array_equal(f0, [0.9, 1.1])
    # the count is bounded whatever the geometry (camera at the keypoints' height: infinitely sensitive)
    f1, n1 = C._depth_factors(cfg, np.array([0.85]), np.array([40.0]), 0.86)
    assert n1[0] <= 30


def test_coverage_rank():
    peaks = [np.array([[10.0, 10.0], [100.0, 100.0]]), np.array([[50.0, 50.0]])]
    uv = np.array([
        [[10, 10], [50, 50]],  # best of peaks 0 and 2
        [[10, 11], [50, 50]],  # second of both
        [[100, 100], [50, 51]],  # best of peak 1 (third of peak 2)
        [[10, 10], [0, 0]],  # third of peak 0 only
        [[300, 0], [0, 0]],  # matches nothing: last
    ], float)
    np.testing.assert_array_equal(C._coverage_rank(uv, peaks, 3.0)[:4], [0, 1, 0, 2])
    assert C._coverage_rank(uv, peaks, 3.0)[4] > 10**6


def test_vertical_pair_gets_more_azimuth_starts(chair, cam):
    # a seat corner and the leg below it: the azimuth is nearly free (only the template's 2 cm
    # offset and the shape prior pin it), so the minima stay near their starts
    g = (0.1, 3.5, math.radians(22.0))
    uv = cam.project(object_to_world(chair.template.mean_, *g, 1.0))
    pk = {chair.keypoint_names[2]: uv[2:3], chair.keypoint_names[4]: uv[4:5]}
    prob = pair_problems(chair, cam, pk, CandidateConfig())
    assert prob["starts"].shape[1] == 24 and prob["active"].all()
    few = propose_pairs(chair, cam, pk, CandidateConfig(vertical_pair_m=None))
    many = propose_pairs(chair, cam, pk, CandidateConfig())
    assert _hit(many, g) and len(many) > len(few)  # more distinct azimuth minima kept
    # a non-vertical pair keeps n_starts active starts
    pk2 = {chair.keypoint_names[2]: uv[2:3], chair.keypoint_names[3]: uv[3:4]}
    assert pair_problems(chair, cam, pk2, CandidateConfig())["active"].sum() == 8
    with pytest.raises(ValueError, match="cap_rule"):
        CandidateConfig(cap_rule="best")


def test_azimuth_hypotheses_recover_a_narrow_chair(chair, cam):
    # only the two back-top corners of a chair 15% narrower than the template: with the width
    # free, the fit keeps the mean width and turns the chair to foreshorten it; the rays fix the
    # azimuth (two points at one height), and the azimuth-locked hypotheses land on it
    g = (0.3, 3.5, math.radians(20.0))
    k = chair.template.mean_.copy()
    k[:, 0] *= 0.85
    uv = cam.project(object_to_world(k, *g, 1.0))
    pk = {chair.keypoint_names[0]: uv[0:1], chair.keypoint_names[1]: uv[1:2]}
    th, _, ok = C._geometric_azimuth(chair, cam, uv[None, :2], np.array([[0, 1]]), np.array([0.6]))
    assert ok.all() and abs(wrap_angle(th[0] - g[2])) < 1e-9  # exact whatever the height
    assert not _hit(generate_candidates(chair, cam, pk), g)  # shipped defaults miss it
    cfg = CandidateConfig(azimuth_offsets_deg=(0.0, -10.0, 10.0))
    props = propose_pairs(chair, cam, pk, cfg)
    locked, th_locked = props.locked[:, 0], props.locked[:, 1]
    assert th_locked.any() and not th_locked[: int((~th_locked).sum())].any()  # appended after the others
    offs = np.degrees(wrap_angle(props.theta[th_locked] - g[2]))
    assert np.all(np.min(np.abs(offs[:, None] - [0.0, -10.0, 10.0]), 1) < 1e-6)  # exactly at the locks
    assert locked[th_locked].any() and (~locked[th_locked]).any()  # free minima and depth hypotheses both
    hm = heatmaps_from_peaks([uv[j : j + 1] if j < 2 else np.zeros((0, 2)) for j in range(8)], chair.channels, cam.size)
    ref = refine_candidates(chair, cam, hm, props, cfg, filter=False)
    np.testing.assert_allclose(ref.theta[th_locked], props.theta[th_locked], atol=1e-12)
    assert _hit(generate_candidates(chair, cam, pk, config=cfg), g)
    # pairs at different heights (back top and seat corner) or on the floor get none
    pk2 = {chair.keypoint_names[0]: uv[0:1], chair.keypoint_names[3]: uv[3:4]}
    assert not propose_pairs(chair, cam, pk2, cfg).locked[:, 1].any()
    pk3 = {chair.keypoint_names[4]: uv[4:5], chair.keypoint_names[5]: uv[5:6]}
    assert not propose_pairs(chair, cam, pk3, cfg).locked[:, 1].any()
    with pytest.raises(ValueError, match="azimuth_offsets_deg"):
        CandidateConfig(azimuth_offsets_deg=(float("nan"),))


def test_high_recall_preset():
    hr = CandidateConfig.high_recall()
    d = CandidateConfig()
    assert (hr.azimuth_offsets_deg, hr.tau_u, hr.keep_unrefined, hr.max_candidates) == ((0.0,), 7.5, True, 600)
    assert hr.depth_scales == d.depth_scales and hr.cap_rule == d.cap_rule  # the rest: the defaults
    assert CandidateConfig.high_recall(max_candidates=50).max_candidates == 50
    with pytest.raises(ValueError, match="max_candidates"):
        CandidateConfig.high_recall(max_candidates=0)


def test_all_sizes_preset_recovers_small_and_large_chairs(chair, cam):
    # only the two back-top corners of a chair 0.7x (a child's chair) or 1.3x the template: the
    # free pair fit keeps the scale near 1 (alpha1 (s-1)^2 outweighs the image residual), so the
    # chair must come from a depth hypothesis, and the defaults' 0.75-1.3 do not reach it
    g = (0.2, 3.5, 0.3)
    for s in (0.7, 1.3):
        uv = cam.project(object_to_world(chair.template.mean_, *g, s))
        pk = {chair.keypoint_names[0]: uv[0:1], chair.keypoint_names[1]: uv[1:2]}
        assert not _hit(generate_candidates(chair, cam, pk), g), s
        assert _hit(generate_candidates(chair, cam, pk, config=CandidateConfig.all_sizes()), g), s
    a, d = CandidateConfig.all_sizes(), CandidateConfig()
    assert (a.alpha1, a.depth_scales) == (0.1, CandidateConfig.ALL_SIZES_DEPTH_SCALES)
    assert min(a.depth_scales) <= 0.6 and max(a.depth_scales) >= 1.45
    assert (a.tau_u, a.max_candidates, a.scale_range) == (d.tau_u, d.max_candidates, d.scale_range)
    assert (d.alpha1, d.depth_scales) == (1.0, (0.75, 0.85, 0.9, 0.95, 1.05, 1.1, 1.15, 1.3))  # unchanged
    assert CandidateConfig.all_sizes(max_candidates=50).max_candidates == 50
    with pytest.raises(ValueError, match="depth_scales"):
        CandidateConfig.all_sizes(depth_scales=(0.0,))
