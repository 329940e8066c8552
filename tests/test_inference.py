"""Scene inference on hand-made candidates: unaries, pairwise, exclusions, rounds, ablations."""

from __future__ import annotations

import numpy as np
import pytest

from seethrough_pgm.camera import Camera
from seethrough_pgm.candidates import Candidates
from seethrough_pgm.config import InferenceConfig
from seethrough_pgm.geometry import object_to_world
from seethrough_pgm.inference import (
    CandidateBlock,
    build_graph,
    clip_unit,
    infer,
    neg_logit,
    unary_ratios,
)
from seethrough_pgm.keypoints import Heatmaps, keypoint_maps

SIGMA = 3.0
CHAIR = np.array([[-0.2, 0.9, 0.2], [0.2, 0.9, 0.2], [-0.2, 0.45, -0.2], [0.2, 0.45, -0.2],
                  [-0.2, 0.0, -0.2], [0.2, 0.0, -0.2], [-0.2, 0.0, 0.2], [0.2, 0.0, 0.2]])
TABLE = np.array([[x, y, z] for y in (0.75, 0.0) for z in (-0.4, 0.4) for x in (-0.6, 0.6)])
CAM = Camera.look(height_m=1.8, pitch_deg=25, fov_deg=60, width=320, height=240)


def block(cls, poses, model=CHAIR, losses=None):
    poses = np.asarray(poses, float).reshape(-1, 4)
    kp = np.stack([object_to_world(model, *p) for p in poses]) if len(poses) else np.zeros((0, len(model), 3))
    return CandidateBlock(cls, poses, np.zeros((len(poses), 2)), kp,
                          np.zeros(len(poses)) if losses is None else losses)


def maps_for(blocks_and_gains, shape=(240, 320)):
    """Detector maps: max over objects of gain * their Gaussian maps (stride 1)."""
    m = np.zeros((blocks_and_gains[0][0].keypoints.shape[1],) + shape, np.float32)
    for b, gain in blocks_and_gains:
        uv = CAM.project(b.keypoints)
        m = np.maximum(m, (gain * keypoint_maps(uv, shape, SIGMA)).max(0))
    names = tuple(f"k{i}" for i in range(m.shape[0]))
    return Heatmaps(m, names, (shape[1], shape[0]))


class GaussPrior:
    """Stand-in pair density: log(g / g_peak) of side-by-side objects at 0.6 m, same azimuth."""

    def __init__(self, d0=0.6, sd=0.08, scale=1.0):
        self.d0, self.sd, self.scale = d0, sd, scale

    def log_ratio(self, a, b):
        d = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])
        dt = np.angle(np.exp(1j * (a[:, 2] - b[:, 2])))
        return -0.5 * self.scale * (((d - self.d0) / self.sd) ** 2 + (dt / 0.3) ** 2)


def test_neg_logit_and_clip():
    assert neg_logit(0.5) == pytest.approx(0)
    assert neg_logit(0.9) == pytest.approx(-np.log(9))
    x, c = clip_unit(np.array([-0.1, 0.3, 1.7, np.nan]), 1e-3)
    assert x.tolist() == pytest.approx([1e-3, 0.3, 1 - 1e-3, 1e-3])
    assert c.tolist() == [True, False, True, True]


def test_unary_window_equals_full_image_reference():
    gt = block("chair", [[0.0, 3.0, 0.3, 1.0]])
    rng = np.random.default_rng(0)
    hm = maps_for([(gt, 0.8)])
    noisy = Heatmaps(np.clip(hm.maps + 0.2 * rng.random(hm.maps.shape, dtype=np.float32), 0, 1),
                     hm.channels, hm.image_size)
    cands = block("chair", [[0.0, 3.0, 0.3, 1.0], [0.1, 3.1, 0.0, 1.0], [1.2, 3.0, 0.0, 1.0]])
    uv = CAM.project(cands.keypoints)
    got = unary_ratios(uv, noisy, SIGMA)
    n = keypoint_maps(uv, (240, 320), SIGMA).astype(float)  # full-size reference
    ref = np.sqrt(((n * noisy.maps) ** 2).sum((1, 2, 3))) / np.sqrt((n ** 4).sum((1, 2, 3)))
    # the window keeps 3 sigma: everything but the Gaussian's far tail
    assert got == pytest.approx(ref, rel=2e-3, abs=1e-4)
    assert got[0] > got[1] > 0
    # exactly the candidate's own maps at gain g give ratio g
    assert unary_ratios(uv[:1], hm, SIGMA)[0] == pytest.approx(0.8, rel=1e-3)


def test_unary_with_strided_maps_and_missing_points():
    gt = block("chair", [[0.0, 3.0, 0.0, 1.0]])
    uv = CAM.project(gt.keypoints)
    # a stride-4 map made at the stride's coordinates
    from seethrough_pgm.keypoints import stride_transform

    scale, offset = stride_transform(4, (320, 240))
    hm = Heatmaps(keypoint_maps(uv * scale + offset, (60, 80), SIGMA / 4)[0], tuple("abcdefgh"),
                  (320, 240), stride=4, scale=scale, offset=offset)
    assert unary_ratios(uv, hm, SIGMA)[0] == pytest.approx(1.0, abs=0.02)
    nan = uv.copy()
    nan[0, :4] = np.nan
    assert unary_ratios(nan, hm, SIGMA)[0] == pytest.approx(1.0, abs=0.02)
    assert unary_ratios(np.full_like(uv, np.nan), hm, SIGMA)[0] == 0.0
    with pytest.raises(ValueError, match="shape"):
        unary_ratios(uv[:, :3], hm, SIGMA)


def test_exclusion_and_false_positive():
    gt = block("chair", [[-0.6, 3.0, 0.0, 1.0], [0.6, 3.0, 0.0, 1.0]])
    hm = maps_for([(gt, 0.9)])
    cands = block("chair", [[-0.6, 3.0, 0.0, 1.0], [0.6, 3.0, 0.0, 1.0], [-0.55, 3.05, 0.1, 1.0],
                            [2.0, 5.0, 0.0, 1.0]])
    cfg = InferenceConfig(solver="bruteforce", solver_params={}, pairwise=False, iterations=1)
    r = infer({"chair": cands}, {"chair": hm}, CAM, {}, cfg, sigma=SIGMA)
    sel = r.selected[0].poses
    assert len(sel) == 2
    assert sorted(sel[:, 0].round(2).tolist()) == [-0.6, 0.6]
    st = r.stats[0]
    assert st["exclusions"] >= 1 and st["pairwise_factors"] == 0
    assert r.iteration[0].tolist() == [1, 1]
    assert np.all(r.scores[0] > 0.85)


def _weak_scene():
    strong = block("chair", [[0.0, 3.0, 0.0, 1.0]])
    weak = block("chair", [[0.6, 3.0, 0.0, 1.0]])
    hm = maps_for([(strong, 0.95), (weak, 0.35)])
    cands = block("chair", [[0.0, 3.0, 0.0, 1.0], [0.6, 3.0, 0.0, 1.0], [1.5, 4.5, 1.0, 1.0]])
    return cands, hm


def test_pairwise_rescues_weak_object_and_ablation():
    cands, hm = _weak_scene()
    prior = {("chair", "chair"): GaussPrior()}
    # a rewarding prior (neutral level 2% of the peak density) lifts the weak neighbour
    base = InferenceConfig(solver="bruteforce", solver_params={}, iterations=1, pair_neutral=0.02)
    full = infer({"chair": cands}, {"chair": hm}, CAM, prior, base, sigma=SIGMA)
    nopair = infer({"chair": cands}, {"chair": hm}, CAM, prior, base.replace(pairwise=False),
                   sigma=SIGMA)
    assert len(full.selected[0]) == 2
    assert len(nopair.selected[0]) == 1
    assert full.stats[0]["pairwise_factors"] > 0


def test_pairwise_prunes_implausible_pair():
    a = block("chair", [[0.0, 3.0, 0.0, 1.0]])
    b = block("chair", [[0.65, 3.0, 1.2, 1.0]])  # turned by 70 degrees: the prior dislikes it
    hm = maps_for([(a, 0.95), (b, 0.8)])
    cands = CandidateBlock.concat([a, b])
    prior = {("chair", "chair"): GaussPrior()}
    # the paper's term (no floor) charges the unlikely pair and drops the weaker chair
    cfg = InferenceConfig(solver="bruteforce", solver_params={}, iterations=1, pair_floor=0.0, beta=0.25)
    assert len(infer({"chair": cands}, {"chair": hm}, CAM, prior, cfg, sigma=SIGMA).selected[0]) == 1
    nop = infer({"chair": cands}, {"chair": hm}, CAM, prior, cfg.replace(pairwise=False), sigma=SIGMA)
    assert len(nop.selected[0]) == 2
    # with the full floor an unusual pair at a plausible distance is neutral: both stay
    fl = infer({"chair": cands}, {"chair": hm}, CAM, prior, cfg.replace(pair_floor=1.0), sigma=SIGMA)
    assert len(fl.selected[0]) == 2


def test_second_round_context_unary():
    cands, hm = _weak_scene()
    # a broad prior: in round 1 the pair's density is low (P > 0); raised to beta = 0.2 it
    # becomes a reward in round 2 (context unary), so the weak chair is selected then.
    prior = {("chair", "chair"): GaussPrior(scale=0.5, sd=0.3, d0=1.2)}
    cfg = InferenceConfig(solver="bruteforce", solver_params={}, beta=0.2, iterations=3, w_pair=1.0, pair_neutral=1.0,
                          w_context=1.0)
    r = infer({"chair": cands}, {"chair": hm}, CAM, prior, cfg, sigma=SIGMA)
    assert sorted(r.iteration[0].tolist()) == [1, 2]
    assert [s["selected"] for s in r.stats] == [1, 1, 0]
    one = infer({"chair": cands}, {"chair": hm}, CAM, prior, cfg.replace(iterations=1), sigma=SIGMA)
    assert len(one.selected[0]) == 1 and len(one.stats) == 1


def test_refit_is_called_with_fixed_objects():
    cands, hm = _weak_scene()
    prior = {("chair", "chair"): GaussPrior(scale=0.5, sd=0.3, d0=1.2)}
    calls = []

    def refit(block, fixed):
        calls.append((len(block), [len(f) for f in fixed]))
        # the candidate stage's own record is what inference hands to the refit
        assert isinstance(block, Candidates) and isinstance(block, CandidateBlock)
        assert all(isinstance(f, Candidates) and f.name == "chair" for f in fixed)
        return block

    cfg = InferenceConfig(solver="bruteforce", solver_params={}, beta=0.2, iterations=2, w_pair=1.0, pair_neutral=1.0,
                          w_context=1.0)
    infer({"chair": cands}, {"chair": hm}, CAM, prior, cfg, sigma=SIGMA, refit=refit)
    assert calls == [(2, [1])]
    infer({"chair": cands}, {"chair": hm}, CAM, prior, cfg.replace(pairwise=False), sigma=SIGMA,
          refit=refit)
    assert len(calls) == 1  # no prior, no prior refit


def test_multi_class_cross_factors():
    chairs = block("chair", [[0.0, 3.0, 0.0, 1.0], [0.9, 3.0, 0.0, 1.0]])
    tables = block("table", [[0.0, 3.5, 0.0, 1.0]], model=TABLE)
    hmc = maps_for([(chairs, 0.9)])
    hmt = maps_for([(tables, 0.9)])
    priors = {("chair", "chair"): GaussPrior(d0=0.9), ("chair", "table"): GaussPrior(d0=0.6, sd=0.5)}
    cfg = InferenceConfig(solver="bruteforce", solver_params={}, iterations=1)
    r = infer({"chair": chairs, "table": tables}, {"chair": hmc, "table": hmt}, CAM, priors, cfg,
              sigma=SIGMA)
    assert r.classes == ("chair", "table")
    assert [len(b) for b in r.selected] == [2, 1]
    blocks = [chairs, tables]
    U = [np.zeros(2), np.zeros(1)]
    g, info = build_graph(blocks, U, U, priors, cfg)
    assert info.n_pairwise == 3 and info.n_exclusions == 0  # 1 chair-chair + 2 chair-table
    g2, info2 = build_graph(blocks, U, U, priors, cfg.replace(exclusion_cross_class=True))
    assert info2.n_exclusions >= 1


def test_unknown_solver():
    cands, hm = _weak_scene()
    with pytest.raises(ValueError, match="unknown solver 'nope'"):
        infer({"chair": cands}, {"chair": hm}, CAM, {}, InferenceConfig(solver="nope"), sigma=SIGMA)


def test_default_selection_is_exact_and_not_clock_bound():
    import solvers

    for cfg in (InferenceConfig(), InferenceConfig.load_default()):
        assert solvers.get(cfg.solver).exact, cfg.solver
        # a wall-clock limit only as a safety net, far above a round's time (milliseconds)
        assert cfg.solver_params.get("time_limit", float("inf")) >= 60.0
    cands, hm = _weak_scene()
    r = infer({"chair": cands}, {"chair": hm}, CAM, {("chair", "chair"): GaussPrior()},
              InferenceConfig.load_default(), sigma=SIGMA)
    assert all(s["status"] in ("OPTIMAL", "EMPTY") for s in r.stats)
    assert r.stats[0]["stop_reason"] == "completed" and not r.stats[0]["empty_fallback"]


def test_worse_than_empty_labeling_is_never_kept():
    import solvers
    from solvers.base import Outcome, Solver, Status

    @solvers.register
    class _AllOn(Solver):  # selects everything, unproven: worse than selecting nothing here
        name = "test_all_on"

        def __init__(self, *, time_limit=None, seed=0):
            self.time_limit, self.seed = time_limit, seed

        def _solve(self, graph, init, run):
            return Outcome(np.ones(graph.n_variables, np.int64), status=Status.FEASIBLE)

    try:
        a = block("chair", [[0.0, 3.0, 0.0, 1.0]])
        far = block("chair", [[2.0, 6.0, 0.0, 1.0]])  # no evidence: positive unary
        hm = maps_for([(a, 0.95)])
        cfg = InferenceConfig(solver="test_all_on", solver_params={}, iterations=1, pairwise=False)
        r = infer({"chair": far}, {"chair": hm}, CAM, {}, cfg, sigma=SIGMA)
        st = r.stats[0]
        assert st["empty_fallback"] and st["selected"] == 0 and len(r.selected[0]) == 0
        assert st["energy"] == 0.0 and st["status"] == "FEASIBLE"
    finally:
        solvers.base._REGISTRY.pop("test_all_on", None)


def test_round_graphs_are_what_the_solver_minimised():
    cands, hm = _weak_scene()
    cfg = InferenceConfig(solver="bruteforce", solver_params={}, iterations=3, pair_neutral=0.02)
    prior = {("chair", "chair"): GaussPrior()}
    r = infer({"chair": cands}, {"chair": hm}, CAM, prior, cfg, sigma=SIGMA, keep_graphs=True)
    assert [g.iteration for g in r.graphs] == [s["iteration"] for s in r.stats]
    g0 = r.graphs[0]
    assert g0.candidate_ids.tolist() == [0, 1, 2] and g0.classes == ("chair",) * 3
    sel = np.zeros(3, int)
    sel[[int(i) for i in range(3) if np.any(np.all(np.isclose(cands.poses[i], r.selected[0].poses[r.iteration[0] == 1]), 1))]] = 1
    assert float(g0.graph.compile().energy(sel)) == pytest.approx(r.stats[0]["energy"])
    if len(r.graphs) > 1:  # later rounds hold only the unselected candidates
        assert set(r.graphs[1].candidate_ids.tolist()).isdisjoint(np.flatnonzero(sel).tolist())
    assert g0.sidecar()["candidate_ids"] == [0, 1, 2]
    assert not infer({"chair": cands}, {"chair": hm}, CAM, prior, cfg, sigma=SIGMA).graphs


def test_another_solver_keeps_only_the_parameters_it_takes():
    cfg = InferenceConfig.load_default()
    assert "cpsat_deterministic_time" in cfg.solver_params
    c2 = cfg.replace(solver="cpsat")
    assert c2.solver_params == {"time_limit": cfg.solver_params["time_limit"]}
    assert cfg.replace(solver="cpsat", solver_params={"num_workers": 2}).solver_params == {"num_workers": 2}
    assert cfg.replace(pairwise=False).solver_params == cfg.solver_params


# ---------------------------------------------------------------- issue 17: one record, one config
def test_one_candidate_record_with_the_old_block_names():
    b = block("chair", [[0.0, 3.0, 0.1, 1.0], [1.0, 4.0, -0.2, 1.1]], losses=np.array([1.5, 0.5]))
    assert isinstance(b, Candidates) and isinstance(b, CandidateBlock)
    assert b.name == "chair" and b.cls.tolist() == ["chair", "chair"]
    np.testing.assert_array_equal(b.shapes, b.p)
    np.testing.assert_array_equal(b.keypoints, b.keypoints_3d)
    np.testing.assert_array_equal(b.losses, b.loss)
    assert b.boxes.shape == (2, 7) and not b.boxes.flags.writeable
    t = b.take([1])
    assert len(t) == 1 and t.loss.tolist() == [0.5]
    np.testing.assert_array_equal(t.boxes, b.boxes[[1]])
    c = CandidateBlock.concat([b, t])
    assert len(c) == 3 and c.name == "chair"
    with pytest.raises(ValueError):
        CandidateBlock.concat([])
    # explicit boxes travel with the rows
    bx = np.arange(14.0).reshape(2, 7)
    e = CandidateBlock("chair", b.poses, b.p, b.keypoints_3d, b.loss, boxes=bx)
    np.testing.assert_array_equal(e.select([1]).boxes, bx[[1]])
    np.testing.assert_array_equal(Candidates.concatenate([e, e]).boxes, np.concatenate([bx, bx]))


def test_loss_is_L_where_refined_else_L_init():
    b = block("chair", [[0.0, 3.0, 0.0, 1.0], [1.0, 4.0, 0.0, 1.0]])
    import dataclasses

    c = dataclasses.replace(b, L=np.array([np.nan, 2.0]), L_init=np.array([0.25, 9.0]))
    assert c.loss.tolist() == [0.25, 2.0]


def test_neg_logit_is_the_factors_one():
    import factors

    assert neg_logit is factors.neg_logit
    x = np.array([1e-3, 0.2, 0.5, 0.999])
    np.testing.assert_array_equal(neg_logit(x, 1e-3), np.log1p(-x) - np.log(x))  # a no-op clip


def test_pair_energies_clip_q_before_the_power_only():
    from seethrough_pgm.inference import pair_energies

    class Fixed:
        def __init__(self, lr):
            self.lr = np.asarray(lr, float)

        def log_ratio(self, a, b):
            return self.lr

    p = np.zeros((3, 4))
    for beta in (0.25, 1.0, 3.0):
        e, cl = pair_energies(Fixed([50.0, 0.0, -50.0]), p, p, 1e-3, beta=beta, neutral=0.5)
        q = 1.0 / (1.0 + np.exp(np.log(0.5) - np.array([50.0, 0.0, -50.0])))
        qc = np.clip(q, 1e-3, 1 - 1e-3) ** beta
        np.testing.assert_array_equal(e, np.log1p(-qc) - np.log(qc))
        assert cl.tolist() == [True, False, True]


def test_one_default_config_immutable_and_hashable():
    cfg = InferenceConfig()
    assert cfg == InferenceConfig.load_default()
    assert (cfg.tau_m, cfg.tau_u) == (0.3, 6.5)
    assert hash(cfg) == hash(InferenceConfig.load_default())
    assert len({cfg, InferenceConfig.load_default(), cfg.replace(beta=0.5)}) == 2
    with pytest.raises(TypeError):
        cfg.solver_params["time_limit"] = 1.0
    c = InferenceConfig(candidates={"azimuth_offsets_deg": [0.0, 10.0]})
    assert c.candidates["azimuth_offsets_deg"] == (0.0, 10.0)
    assert hash(c) == hash(InferenceConfig.from_dict(c.to_dict()))
    assert c.to_dict()["candidates"] == {"azimuth_offsets_deg": [0.0, 10.0]}
    assert isinstance(c.to_dict()["solver_params"], dict)
    assert cfg.replace(iterations=1).iterations == 1
    import pickle

    assert pickle.loads(pickle.dumps(c)) == c


def test_seed_is_passed_to_a_solver_that_takes_one():
    import solvers
    from solvers.base import Outcome, Solver, Status

    seen = []

    @solvers.register
    class _Seeded(Solver):
        name = "test_seeded"

        def __init__(self, *, seed=0):
            self.seed = seed
            seen.append(seed)

        def _solve(self, graph, init, run):
            return Outcome(np.zeros(graph.n_variables, np.int64), status=Status.FEASIBLE)

    try:
        cands, hm = _weak_scene()
        cfg = InferenceConfig(solver="test_seeded", solver_params={}, iterations=1, seed=7)
        infer({"chair": cands}, {"chair": hm}, CAM, {}, cfg, sigma=SIGMA)
        assert seen == [7]
        # a configured Solver object is used as it is
        obj = _Seeded(seed=3)
        seen.clear()
        r = infer({"chair": cands}, {"chair": hm}, CAM, {}, cfg, sigma=SIGMA, solver=obj)
        assert seen == [] and r.stats[0]["candidates"] == len(cands)
    finally:
        solvers.base._REGISTRY.pop("test_seeded", None)
