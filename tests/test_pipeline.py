"""The SeeThrough API end to end with the SIMULATED detector: one class, two classes, ablations."""

from __future__ import annotations

import numpy as np
import pytest

from seethrough_pgm.camera import Camera
from seethrough_pgm.candidates import CandidateConfig
from seethrough_pgm.config import InferenceConfig
from seethrough_pgm.evaluation import SceneObjects, box_from_points, scene_measures
from seethrough_pgm.geometry import object_to_world
from seethrough_pgm.keypoints import Heatmaps, SimulatedDetector
from seethrough_pgm.mockup import SceneMockup
from seethrough_pgm.objects import TABLE_KEYPOINTS, ObjectClass
from seethrough_pgm.pipeline import SeeThrough, stack_heatmaps
from seethrough_pgm.prior import PairPrior, wrap

CAM = Camera.look(height_m=1.8, pitch_deg=25, fov_deg=60, width=320, height=240)
FAST = CandidateConfig(n_starts=4, init_iters=15, refine_iters=8)


@pytest.fixture(scope="module")
def chair():
    rng = np.random.default_rng(0)
    # a row prior: neighbours 0.6 m to either side, same azimuth
    X = np.c_[rng.choice([-0.6, 0.6], 300) + rng.normal(0, 0.04, 300),
              rng.normal(0, 0.04, 300), rng.normal(0, 0.08, 300)]
    obj = ObjectClass.load("chair", priors=False)
    return obj.with_prior("chair", PairPrior(n_components=2).fit(X))


def _truth(obj, poses):
    kp = np.stack([object_to_world(obj.template.mean_, *p) for p in poses])
    return kp, SceneObjects(box_from_points(kp, poses[:, 2]), poses[:, 2], (obj.name,) * len(poses))


def test_row_of_chairs_and_ablations(chair):
    poses = np.array([[-0.6, 3.0, 0.0, 1.0], [0.0, 3.0, 0.0, 1.0], [0.6, 3.0, 0.0, 1.0]])
    kp, gt = _truth(chair, poses)
    sim = SimulatedDetector(seed=0, false_positives=0.2)
    hm = sim.from_points(CAM.project(kp), np.zeros((3, 8), int), np.zeros(3), (320, 240), seed=1)
    results = {}
    for name, cfg in {"full": InferenceConfig(), "no_pairwise": InferenceConfig(pairwise=False),
                      "one_round": InferenceConfig(iterations=1)}.items():
        st = SeeThrough([chair], detector=sim, config=cfg, candidate_config=FAST)
        m = st.predict_heatmaps(hm, CAM)
        results[name] = m
        assert m.inference["config"]["pairwise"] == cfg.pairwise
        assert len(m.inference["rounds"]) <= cfg.iterations
        assert SceneMockup.from_dict(m.to_dict()) == m
    m = results["full"]
    meas = scene_measures(m.scene_objects(), gt)
    assert meas["locang"]["recall"] >= 2 / 3 and meas["locang"]["precision"] >= 2 / 3
    assert all(o.model_id for o in m.objects) and all(len(o.shape) == chair.n_shape for o in m.objects)
    assert set(m.inference["timings"]) >= {"detect", "peaks", "candidates", "inference", "mockup"}
    assert results["no_pairwise"].inference["rounds"][0]["pairwise_factors"] == 0
    assert results["full"].inference["rounds"][0]["pairwise_factors"] > 0


def test_two_classes_cross_factors(chair):
    table = ObjectClass.load("table", priors=False)
    rng = np.random.default_rng(1)
    # chairs 0.55 m in front of a table, facing it (in the chair's frame the table is at -z,
    # turned by pi)
    Xct = np.c_[rng.normal(0, 0.05, 200), rng.normal(-0.55, 0.05, 200),
                wrap(rng.normal(np.pi, 0.1, 200))]
    chair2 = chair.with_prior("table", PairPrior(n_components=1, classes=("chair", "table")).fit(Xct))
    chairs = np.array([[0.0, 2.6, np.pi, 1.0]])  # facing +z, toward the table behind it
    tables = np.array([[0.0, 3.15, 0.0, 1.0]])
    kc = np.stack([object_to_world(chair.template.mean_, *p) for p in chairs])
    kt = np.stack([object_to_world(table.template.mean_, *p) for p in tables])
    simc = SimulatedDetector(seed=2, false_positives=0.0)
    simt = SimulatedDetector(channels=TABLE_KEYPOINTS, cls="table", seed=3, false_positives=0.0)
    hm = stack_heatmaps([
        (simc.from_points(CAM.project(kc), np.zeros((1, 8), int), np.zeros(1), (320, 240)), "chair"),
        (simt.from_points(CAM.project(kt), np.zeros((1, 8), int), np.zeros(1), (320, 240)), "table"),
    ])
    assert hm.classes.count("table") == 8
    st = SeeThrough([chair2, table], detector=simc, config=InferenceConfig(iterations=2),
                    candidate_config=FAST)
    assert ("chair", "table") in st.priors
    m = st.predict_heatmaps(hm, CAM)
    assert m.count("chair") >= 1 and m.count("table") >= 1
    assert m.inference["classes"] == ["chair", "table"]
    r1 = m.inference["rounds"][0]
    assert r1["pair_terms"] > 0
    best = {c: m.of_class(c)[0].pose for c in ("chair", "table")}
    assert np.hypot(best["table"].x - 0.0, best["table"].z - 3.15) < 0.2
    assert np.hypot(best["chair"].x - 0.0, best["chair"].z - 2.6) < 0.2


def test_predict_rejects_bad_input(chair):
    sim = SimulatedDetector(seed=0)
    with pytest.raises(ValueError, match="unknown solver 'nope'"):
        SeeThrough([chair], detector=sim, solver="nope")
    st = SeeThrough([chair], detector=sim, candidate_config=FAST)
    with pytest.raises(ValueError, match="320x240"):
        st.predict(np.zeros((100, 100, 3), np.uint8), CAM)
    hm = sim.from_points(np.full((0, 8, 2), np.nan), np.zeros((0, 8), int), np.zeros(0), (160, 120))
    with pytest.raises(ValueError, match="160x120"):
        st.predict_heatmaps(hm, CAM)
    # nothing detected: an empty mockup, not an error
    empty = sim.from_points(np.full((0, 8, 2), np.nan), np.zeros((0, 8), int), np.zeros(0), (320, 240))
    assert len(SeeThrough([chair], detector=SimulatedDetector(false_positives=0.0),
                          candidate_config=FAST).predict_heatmaps(empty, CAM)) == 0


def test_config_candidates_reach_the_candidate_stage(chair):
    cfg = InferenceConfig.load_default().replace(tau_u=7.0, candidates={"max_candidates": 3, "n_starts": 6})
    st = SeeThrough([chair], detector=SimulatedDetector(seed=0), config=cfg, candidate_config=FAST)
    cc = st.candidate_config
    assert (cc.max_candidates, cc.n_starts, cc.tau_u, cc.refine_iters) == (3, 6, 7.0, FAST.refine_iters)


def test_scaled_world_projects_the_same():
    from seethrough_pgm.pipeline import scaled_camera

    rng = np.random.default_rng(3)
    X = np.c_[rng.uniform(-1, 1, 20), rng.uniform(0, 1, 20), rng.uniform(2, 5, 20)]
    for k in (0.6, 1.0, 1.4):
        cam = scaled_camera(CAM, k)
        assert cam.center[1] == pytest.approx(1.8 * k)
        np.testing.assert_allclose(cam.project(X * k), CAM.project(X), atol=1e-9)


def test_eye_height_estimated_from_the_selected_chairs(chair):
    # chairs of the template's size seen from 1.2 m; the pipeline is told 1.8 m
    from seethrough_pgm.pipeline import scaled_camera

    true_h = 1.2
    poses = np.array([[-0.6, 3.0, 0.0, 1.0], [0.0, 3.0, 0.0, 1.0], [0.6, 3.0, 0.0, 1.0],
                      [0.0, 4.2, np.pi, 1.0]])
    kp, _ = _truth(chair, poses)
    true_cam = scaled_camera(CAM, true_h / 1.8)
    sim = SimulatedDetector(seed=0, false_positives=0.0)
    hm = sim.from_points(true_cam.project(kp), np.zeros((4, 8), int), np.zeros(4), (320, 240), seed=1)
    st = SeeThrough([chair], detector=sim, config=InferenceConfig(pairwise=False),
                    candidate_config=FAST)
    guess = scaled_camera(true_cam, 1.8 / true_h)
    m = st.predict_heatmaps(hm, guess, estimate_height=True)
    eh = m.inference["eye_height"]
    assert eh["source"] == "estimated" and eh["initial"] == pytest.approx(1.8)
    assert eh["value"] == pytest.approx(true_h, rel=0.08)
    assert m.camera.center[1] == pytest.approx(eh["value"], abs=1e-3)
    assert np.median([o.pose.s for o in m.objects]) == pytest.approx(1.0, rel=0.1)
    fixed = st.predict_heatmaps(hm, guess)
    assert fixed.inference["eye_height"] == {"value": 1.8, "source": "given"}


# ---------------------------------------------------------------- issue 17: the public API
def _row(chair):
    poses = np.array([[-0.6, 3.0, 0.0, 1.0], [0.0, 3.0, 0.0, 1.0], [0.6, 3.0, 0.0, 1.0]])
    kp, _ = _truth(chair, poses)
    sim = SimulatedDetector(seed=0, false_positives=0.2)
    return sim, sim.from_points(CAM.project(kp), np.zeros((3, 8), int), np.zeros(3), (320, 240), seed=1)


def test_no_detector_io_in_the_constructor(chair, monkeypatch):
    import seethrough_pgm.pipeline as P

    loads = []

    def fake_load(*a, **k):
        loads.append(1)
        return SimulatedDetector(seed=0)

    monkeypatch.setattr(P.KeypointDetector, "load_default", staticmethod(fake_load))
    st = SeeThrough([chair], candidate_config=FAST)
    assert loads == []
    # heatmaps given, sigma, tau_m and nms_radius in the config: the detector is never needed
    _, hm = _row(chair)
    st2 = SeeThrough([chair], candidate_config=FAST,
                     config=InferenceConfig(sigma=4.0, nms_radius=8.0, iterations=1))
    assert len(st2.predict_heatmaps(hm, CAM)) >= 1 and loads == []
    assert isinstance(st.detector, SimulatedDetector) and loads == [1]  # loaded on first use
    st.detector  # noqa: B018  (once)
    assert loads == [1]


def test_solver_as_a_name_or_a_configured_object(chair):
    import solvers

    sim, hm = _row(chair)
    cfg = InferenceConfig(iterations=1)
    by_name = SeeThrough([chair], detector=sim, config=cfg, candidate_config=FAST, solver="cpsat",
                         solver_params={"time_limit": 60.0, "num_workers": 1})
    assert dict(by_name.config.solver_params) == {"time_limit": 60.0, "num_workers": 1}
    obj = solvers.get("cpsat")(time_limit=60.0, num_workers=1)
    by_obj = SeeThrough([chair], detector=sim, config=cfg, candidate_config=FAST, solver=obj)
    assert by_obj.solver is obj and by_obj.config.solver == "cpsat"
    assert by_obj.config.solver_params == obj.get_params()
    a, b = by_name.predict_heatmaps(hm, CAM), by_obj.predict_heatmaps(hm, CAM)
    assert [o.pose for o in a.objects] == [o.pose for o in b.objects]
    assert a.inference["rounds"][0]["status"] == b.inference["rounds"][0]["status"] == "OPTIMAL"
    with pytest.raises(ValueError, match="solver_params"):
        SeeThrough([chair], detector=sim, solver=obj, solver_params={"time_limit": 1.0})


def test_detector_protocol_and_sigma():
    from seethrough_pgm.keypoints.protocol import DEFAULT_SIGMA_MAP, Detector, detector_sigma

    sim = SimulatedDetector(seed=0, sigma=3.5)
    assert isinstance(sim, Detector) and not isinstance(object(), Detector)
    hm = sim.from_points(np.full((0, 8, 2), np.nan), np.zeros((0, 8), int), np.zeros(0), (320, 240))
    assert detector_sigma(sim, hm) == 3.5  # image pixels, as stated

    class MapSigma:
        sigma_map = 2.0

        def heatmaps(self, image): ...

    class Nothing:
        def heatmaps(self, image): ...

    half = Heatmaps(np.zeros((1, 120, 160), np.float32), ("a",), (320, 240), stride=2,
                    scale=(0.5, 0.5), offset=(0.0, 0.0))
    assert detector_sigma(MapSigma(), half) == 4.0
    assert detector_sigma(Nothing(), half) == DEFAULT_SIGMA_MAP / 0.5


def test_pipeline_hands_candidates_to_inference_as_they_are(chair):
    from seethrough_pgm.candidates import Candidates
    from seethrough_pgm.pipeline import block_from_candidates

    sim, hm = _row(chair)
    st = SeeThrough([chair], detector=sim, config=InferenceConfig(iterations=2), candidate_config=FAST)
    m, det = st.predict_heatmaps(hm, CAM, return_details=True)
    c = det["candidates"]["chair"]
    assert block_from_candidates(c) is c
    sel = det["result"].selected[0]
    assert isinstance(sel, Candidates) and len(sel) == len(m.objects)
    np.testing.assert_array_equal(np.array([o.box for o in m.objects]), sel.boxes)
