"""Occlusion-aware evidence: the box ray test, masked unary ratios, and the rounds using them."""

from __future__ import annotations

import numpy as np
import pytest

from seethrough_pgm.candidates import CandidateBlock
from seethrough_pgm.geometry import object_to_world
from seethrough_pgm.inference import infer, unary_ratios
from seethrough_pgm.inference.config import InferenceConfig
from seethrough_pgm.inference.occlusion import hidden_by_boxes, visible_mask
from seethrough_pgm.keypoints import Heatmaps, keypoint_maps
from seethrough_pgm.world.camera import Camera

SIGMA = 3.0
CHAIR = np.array([[-0.2, 0.9, 0.2], [0.2, 0.9, 0.2], [-0.2, 0.45, -0.2], [0.2, 0.45, -0.2],
                  [-0.2, 0.0, -0.2], [0.2, 0.0, -0.2], [-0.2, 0.0, 0.2], [0.2, 0.0, 0.2]])
CAM = Camera.look(height_m=1.8, pitch_deg=25, fov_deg=60, width=320, height=240)
FRONT = [0.0, 2.5, 0.0, 1.0]
BACK = [0.3, 3.6, 0.0, 1.0]


def block(poses):
    poses = np.asarray(poses, float).reshape(-1, 4)
    kp = np.stack([object_to_world(CHAIR, *p) for p in poses])
    return CandidateBlock("chair", poses, np.zeros((len(poses), 2)), kp, np.zeros(len(poses)))


def maps(parts, shape=(240, 320)):
    """Detector maps: max over (block, gain, shown keypoints [n, K] bool or None)."""
    m = np.zeros((len(CHAIR),) + shape, np.float32)
    for b, gain, shown in parts:
        uv = CAM.project(b.keypoints)
        if shown is not None:
            uv = np.where(shown[..., None], uv, np.nan)
        m = np.maximum(m, (gain * keypoint_maps(uv, shape, SIGMA)).max(0))
    return Heatmaps(m, tuple(f"k{i}" for i in range(len(CHAIR))), (shape[1], shape[0]))


def occluded_scene(back_gain=0.55):
    """A strong chair in front; one behind it, partly hidden, showing only its visible keypoints."""
    front, back = block([FRONT]), block([BACK])
    hidden = hidden_by_boxes(back.keypoints, CAM.center, front.boxes)
    return front, back, hidden, maps([(front, 0.95, None), (back, back_gain, ~hidden)])


def test_box_ray_test():
    box = np.array([[0.0, 2.0, 0.3, 0.3, 0.0, 0.0, 1.0]])
    C = np.array([0.0, 0.5, 0.0])
    pts = np.array([[0.0, 0.5, 4.0],     # behind: hidden
                    [1.5, 0.5, 4.0],     # beside
                    [0.0, 0.5, 1.0],     # in front of the box
                    [0.0, 0.5, 2.0],     # inside the box: not hidden by it
                    [0.0, 2.0, 4.0],     # above the ray's reach of the box
                    [np.nan, 0.0, 4.0]])
    assert hidden_by_boxes(pts, C, box).tolist() == [True, False, False, False, False, False]
    # a yawed box: the same test in its own frame
    rot = np.array([[0.0, 2.0, 0.05, 0.6, np.pi / 2, 0.0, 1.0]])  # long along world x
    assert hidden_by_boxes(np.array([[1.0, 0.5, 4.0]]), C, rot).tolist() == [True]
    assert hidden_by_boxes(np.array([[1.0, 0.5, 4.0]]), C, box).tolist() == [False]
    assert hidden_by_boxes(pts, C, np.zeros((0, 7))).shape == (6,)
    assert hidden_by_boxes(np.zeros((0, 8, 3)), C, box).shape == (0, 8)


def test_scene_geometry_hides_part_of_the_back_chair():
    _, back, hidden, _ = occluded_scene()
    assert 2 <= hidden.sum() <= 5
    assert not hidden[0, :2].any()  # the back's top shows over the front chair


def test_masked_ratio_counts_only_the_kept_windows():
    _, back, hidden, hm = occluded_scene()
    uv = CAM.project(back.keypoints)
    full = unary_ratios(uv, hm, SIGMA)[0]
    vis = unary_ratios(uv, hm, SIGMA, ~hidden)[0]
    # the hidden keypoints show nothing: they only dilute the full ratio
    assert full == pytest.approx(0.55 * np.sqrt((~hidden).sum() / 8), rel=0.03)
    assert vis == pytest.approx(0.55, rel=0.03)
    # a mask is the same as dropping the keypoints (NaN)
    assert vis == pytest.approx(unary_ratios(np.where(hidden[..., None], np.nan, uv), hm, SIGMA)[0])
    assert unary_ratios(uv, hm, SIGMA, np.ones_like(hidden))[0] == pytest.approx(full)
    with pytest.raises(ValueError, match="mask"):
        unary_ratios(uv, hm, SIGMA, hidden[:, :3])


def test_too_few_visible_keypoints_fall_back_to_all():
    front, back, hidden, _ = occluded_scene()
    uv = CAM.project(back.keypoints)
    n_vis = int((~hidden).sum())
    mask, h = visible_mask(back.keypoints, uv, CAM, front.boxes, n_vis)
    assert (mask == ~hidden).all() and (h == hidden).all()
    mask, _ = visible_mask(back.keypoints, uv, CAM, front.boxes, n_vis + 1)
    assert mask.all()  # not free: scored over every keypoint, as without occlusion


def _run(cfg, hm, cands):
    return infer({"chair": cands}, {"chair": hm}, CAM, {}, cfg, sigma=SIGMA)


def test_later_round_recovers_the_occluded_chair():
    _, _, _, hm = occluded_scene()
    cands = block([FRONT, BACK, [1.8, 5.0, 0.0, 1.0]])  # the last one: a phantom
    base = InferenceConfig(solver="bruteforce", solver_params={}, pairwise=False)
    off = _run(base, hm, cands)
    on = _run(base.replace(occlusion_aware=True), hm, cands)
    assert len(off.selected[0]) == 1  # only the front chair: the back one is charged for hiding
    assert "hidden_keypoints" not in off.stats[0]
    assert len(on.selected[0]) == 2
    assert on.iteration[0].tolist() == [1, 2]
    assert on.selected[0].poses[1].tolist() == pytest.approx(BACK)
    assert on.scores[0][1] == pytest.approx(0.55, rel=0.03)
    assert on.stats[0]["hidden_keypoints"] == 0 and on.stats[1]["hidden_keypoints"] > 0
    # round 1 is the paper's: the same selection and energies either way
    assert on.stats[0]["energy"] == pytest.approx(off.stats[0]["energy"])
    # deterministic
    again = _run(base.replace(occlusion_aware=True), hm, cands)
    assert again.selected[0].poses.tolist() == on.selected[0].poses.tolist()
    assert [s["energy"] for s in again.stats] == [s["energy"] for s in on.stats]


def test_hidden_candidate_is_not_free_and_phantoms_stay_out():
    # the back chair shows nothing at all: hiding part of it must not select it
    front = block([FRONT])
    hm = maps([(front, 0.95, None)])
    cands = block([FRONT, BACK])
    cfg = InferenceConfig(solver="bruteforce", solver_params={}, pairwise=False, occlusion_aware=True)
    r = _run(cfg, hm, cands)
    assert len(r.selected[0]) == 1
    # nothing visible left (min_visible above the keypoint count): the ordinary ratio
    r2 = _run(cfg.replace(occlusion_min_visible=9), occluded_scene()[3], block([FRONT, BACK]))
    assert len(r2.selected[0]) == 1


def test_config_fields():
    assert InferenceConfig().occlusion_aware is False
    cfg = InferenceConfig(occlusion_aware=True, occlusion_min_visible=4)
    assert InferenceConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="occlusion_aware"):
        InferenceConfig(occlusion_aware=1)
    with pytest.raises(ValueError, match="occlusion_min_visible"):
        InferenceConfig(occlusion_min_visible=0)
    with pytest.raises(ValueError, match="occlusion_min_visible"):
        InferenceConfig(occlusion_min_visible=2.5)


def test_within_round_pair_term():
    from seethrough_pgm.inference.graph import neg_logit, unary_terms
    from seethrough_pgm.inference.occlusion import pair_terms

    _, _, hidden, hm = occluded_scene()
    cands = block([FRONT, BACK, [1.8, 5.0, 0.0, 1.0]])
    cfg = InferenceConfig(solver="bruteforce", solver_params={}, pairwise=False, iterations=1,
                          occlusion_pairs=True)
    uv = CAM.project(cands.keypoints)
    edges, e = pair_terms([cands], [unary_terms(uv, hm, SIGMA)], [np.ones((3, 8), bool)], [uv],
                          CAM, cfg)
    assert edges.tolist() == [[1, 0]]  # the back chair, behind the front one
    x0 = unary_ratios(uv[1:2], hm, SIGMA)[0]
    x1 = unary_ratios(uv[1:2], hm, SIGMA, ~hidden)[0]
    assert e[0] == pytest.approx(neg_logit(x1) - neg_logit(x0), rel=1e-6)
    assert e[0] < 0
    # one round: both together (the pair term pays the back chair's hidden keypoints back)
    on = _run(cfg, hm, cands)
    assert on.iteration[0].tolist() == [1, 1] and on.stats[0]["occlusion_pairs"] == 1
    assert len(_run(cfg.replace(occlusion_pairs=False), hm, cands).selected[0]) == 1
    # nothing to gain for a back chair that shows nothing
    front = block([FRONT])
    r = _run(cfg, maps([(front, 0.95, None)]), block([FRONT, BACK]))
    assert len(r.selected[0]) == 1


def test_claimed_keypoints_are_the_nearer_objects_response():
    from seethrough_pgm.inference.occlusion import claimed_keypoints, masked_ratio

    uv = np.array([[[10.0, 10.0], [50.0, 50.0]]])
    fixed = np.array([[[11.0, 10.0], [90.0, 90.0]]])
    got = claimed_keypoints(uv, np.array([[5.0, 5.0]]), fixed, np.array([[3.0, 3.0]]), 4.0)
    assert got.tolist() == [[True, False]]
    # behind the candidate, or too far in the image: not claimed
    assert not claimed_keypoints(uv, np.array([[5.0, 5.0]]), fixed, np.array([[6.0, 3.0]]), 4.0).any()
    assert not claimed_keypoints(uv, np.array([[5.0, 5.0]]), fixed, np.array([[3.0, 3.0]]), 0.5).any()
    assert claimed_keypoints(uv[:0], np.zeros((0, 2)), fixed, np.ones((1, 2)), 4.0).shape == (0, 2)
    a, b = np.array([[0.25, 1.0, 0.0]]), np.array([[1.0, 1.0, 1.0]])
    assert masked_ratio(a, b, np.array([[True, True, False]]))[0] == pytest.approx(np.sqrt(1.25 / 2))
    assert masked_ratio(a, b, np.zeros((1, 3), bool))[0] == 0.0


class Apart:
    """Stand-in prior that finds every pair implausible (so round 1 keeps one of two)."""

    def log_ratio(self, a, b):
        return np.full(len(a), -50.0)


def test_claiming_keeps_the_occluded_chair_and_drops_a_duplicate():
    _, _, _, hm = occluded_scene()
    base = InferenceConfig(solver="bruteforce", solver_params={}, pairwise=False,
                           occlusion_aware=True, occlusion_claim_sigmas=2.0)
    r = _run(base, hm, block([FRONT, BACK]))
    assert r.iteration[0].tolist() == [1, 2]
    # a copy of the front chair 1.2 m deeper along its rays (2 px aside): every keypoint it
    # would show lies on the front chair's own, so once that is fixed it has no evidence left
    front = block([FRONT])
    uv_f = CAM.project(front.keypoints)[0] + np.array([2.0, 0.0])
    kp = CAM.center + CAM.rays(uv_f) * (CAM.depth(front.keypoints[0]) + 1.2)[:, None]
    dup = CandidateBlock("chair", [[0.0, 3.7, 0.0, 1.0]], np.zeros((1, 2)), kp[None], np.zeros(1))
    cands = CandidateBlock.concat([front, dup])
    hm2 = maps([(front, 0.95, None)])
    prior = {("chair", "chair"): Apart()}
    # the paper's scene term (PAPER_PRIOR): its penalty on the duplicate's pose is what claims beat
    cfg = base.replace(pairwise=True, refit=False, w_pair=1.0, pair_floor=0.0, beta=0.25)
    off = infer({"chair": cands}, {"chair": hm2}, CAM, prior, cfg.replace(occlusion_aware=False), sigma=SIGMA)
    on = infer({"chair": cands}, {"chair": hm2}, CAM, prior, cfg, sigma=SIGMA)
    assert off.iteration[0].tolist() == [1, 2]  # the duplicate reads the front chair's evidence
    assert on.iteration[0].tolist() == [1]
    assert on.selected[0].poses[0].tolist() == pytest.approx(FRONT)
