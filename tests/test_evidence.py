"""Evidence from a second network as unary factors (seethrough_pgm.inference.evidence)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from seethrough_pgm.camera import Camera
from seethrough_pgm.candidates import CandidateConfig
from seethrough_pgm.config import InferenceConfig
from seethrough_pgm.geometry import object_to_world
from seethrough_pgm.inference.evidence import BoxEvidence, FusionWeights, box_support, gather
from seethrough_pgm.keypoints import SimulatedDetector
from seethrough_pgm.objects import ObjectClass
from seethrough_pgm.pipeline import SeeThrough
from seethrough_pgm.world.boxes import box_from_points, box_iou2d, project_boxes

CAM = Camera.look(height_m=1.8, pitch_deg=25, fov_deg=60, width=320, height=240)
FAST = CandidateConfig(n_starts=4, init_iters=15, refine_iters=8)
POSES = np.array([[-0.9, 3.0, 0.0, 1.0], [0.0, 3.0, 0.0, 1.0], [0.9, 3.0, 0.0, 1.0]])


def test_box_support_by_hand():
    rects = np.array([[0, 0, 2, 2.], [10, 10, 12, 12], [np.nan] * 4])
    boxes = np.array([[1, 0, 3, 2.], [0, 0, 2, 2]])
    e = box_support(rects, boxes, np.array([0.9, 0.3]))
    # rect 0: max(0.9 * 1/3, 0.3 * 1) = 0.3; rect 1: no overlap; rect 2: NaN rect
    assert e == pytest.approx([0.3, 0.0, 0.0])
    assert box_support(rects, np.zeros((0, 4)), np.zeros(0)).tolist() == [0, 0, 0]
    with pytest.raises(ValueError, match="2 boxes but 1 scores"):
        box_support(rects, boxes, np.array([0.5]))
    assert box_iou2d(boxes, boxes).diagonal() == pytest.approx([1, 1])


def test_fusion_weights_checked_and_round_trip(tmp_path):
    w = FusionWeights(0.8, -0.5, 0.02, fitted_on="val")
    assert FusionWeights.load(w.save(tmp_path / "f.json")) == w
    with pytest.raises(ValueError, match="weight must be >= 0"):
        FusionWeights(-1.0, 0.0)
    with pytest.raises(ValueError, match=r"floor must be in \(0, 0.5\), got 0.7"):
        FusionWeights(1.0, 0.0, 0.7)
    with pytest.raises(ValueError, match="shift must be finite"):
        FusionWeights(1.0, float("nan"))
    (tmp_path / "bad.json").write_text(json.dumps({"weight": 1, "shift": 0, "gain": 2}))
    with pytest.raises(ValueError, match="unknown key 'gain'"):
        FusionWeights.load(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="scores must lie in"):
        BoxEvidence(np.zeros((1, 4)), np.array([1.5]), w)


class _Maps:
    """Stand-in keypoint network: the same simulated maps for any image."""

    def __init__(self, hm):
        self.hm = hm

    def heatmaps(self, image):
        return self.hm


class _Boxes:
    """Stand-in second network: fixed boxes of class chair."""

    def __init__(self, boxes, scores, weights):
        self.ev = BoxEvidence(boxes, scores, weights, "stand-in")

    def __call__(self, image, camera):
        return {"chair": self.ev}


@pytest.fixture(scope="module")
def scene():
    obj = ObjectClass.load("chair", priors=False)
    kp = np.stack([object_to_world(obj.template.mean_, *p) for p in POSES])
    hm = SimulatedDetector(seed=0, false_positives=0.0).from_points(
        CAM.project(kp), np.zeros((3, 8), int), np.zeros(3), (320, 240), seed=1)
    rects, _ = project_boxes(box_from_points(kp, POSES[:, 2]), CAM)
    return obj, hm, rects


def _xs(m):
    return sorted(round(o.pose.x, 1) for o in m.objects)


def test_evidence_enters_the_unaries(scene):
    obj, hm, rects = scene
    cfg = InferenceConfig(pairwise=False)
    img = np.zeros((240, 320, 3), np.uint8)
    plain = SeeThrough([obj], detector=_Maps(hm), config=cfg, candidate_config=FAST).predict(img, CAM)
    assert len(plain.objects) == 3 and "evidence" not in plain.inference
    # strong evidence for the two left chairs only: the right one pays for having none
    strong = FusionWeights(5.0, 0.0)
    st = SeeThrough([obj], detector=_Maps(hm), config=cfg, candidate_config=FAST,
                    evidence=[_Boxes(rects[:2], np.array([0.9, 0.9]), strong)])
    m = st.predict(img, CAM)
    assert _xs(m) == _xs(plain)[:2]
    rec = m.inference["evidence"]["chair"][0]
    assert rec["name"] == "stand-in" and rec["boxes"] == 2 and rec["weights"]["weight"] == 5.0
    # a weight of 0 and no shift is the paper's unary exactly
    zero = SeeThrough([obj], detector=_Maps(hm), config=cfg, candidate_config=FAST,
                      evidence=[_Boxes(rects[:2], np.array([0.9, 0.9]), FusionWeights(0.0, 0.0))])
    assert [o.pose for o in zero.predict(img, CAM).objects] == [o.pose for o in plain.objects]
    # predict_heatmaps has no image to show a second network: nothing changes there
    assert _xs(st.predict_heatmaps(hm, CAM)) == _xs(plain)


def test_gather_sums_sources_of_one_class(scene):
    obj, hm, rects = scene
    w = FusionWeights(1.0, 0.5)
    a = _Boxes(rects[:1], np.array([0.8]), w)
    ev = gather([a, a], None, CAM)
    st = SeeThrough([obj], detector=_Maps(hm), candidate_config=FAST)
    c = st.propose(hm, CAM)["candidates"]["chair"]
    assert ev["chair"].energies(c, CAM) == pytest.approx(2 * a.ev.energies(c, CAM))
    with pytest.raises(TypeError, match="must return a mapping"):
        gather([lambda img, cam: [1]], None, CAM)


def _cli_inputs(tmp_path):
    from conftest import FAKE_CAM_ARGS
    from PIL import Image

    img = tmp_path / "a.png"
    Image.fromarray(np.full((120, 160, 3), 128, np.uint8)).save(img)
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(Camera.look(**FAKE_CAM_ARGS).to_dict()))
    return img, cam


def test_run_with_detector_evidence_records_it(tmp_path, fake_detector):
    from seethrough_pgm.baselines.evidence import DEFAULT_FUSION
    from seethrough_pgm.cli import main

    img, cam = _cli_inputs(tmp_path)
    assert main(["run", str(img), "--camera", str(cam), "--out", str(tmp_path / "o"),
                 "--evidence", "detector"]) == 0
    d = json.loads((tmp_path / "o" / "mockup.json").read_text())
    rec = d["inference"]["evidence"]["chair"][0]
    assert rec["name"] == "detector" and rec["weights"] == FusionWeights.load(DEFAULT_FUSION).to_dict()
    assert main(["run", str(img), "--camera", str(cam), "--out", str(tmp_path / "p")]) == 0
    plain = json.loads((tmp_path / "p" / "mockup.json").read_text())
    assert "evidence" not in plain["inference"]
    assert plain["inference"]["run_key"] != d["inference"]["run_key"]


@pytest.mark.parametrize("case", ["baseline", "fusion-alone", "fusion-missing", "fusion-bad"])
def test_run_evidence_bad_input_exit_2(tmp_path, capsys, case):
    from seethrough_pgm.cli import main

    img, cam = _cli_inputs(tmp_path)
    argv = ["run", str(img), "--camera", str(cam), "--out", str(tmp_path / "o")]
    if case == "baseline":
        argv += ["--method", "detector", "--evidence", "detector"]
        expect = "has no unaries"
    elif case == "fusion-alone":
        argv += ["--fusion", str(cam)]
        expect = "goes with --evidence detector"
    elif case == "fusion-missing":
        argv += ["--evidence", "detector", "--fusion", str(tmp_path / "nope.json")]
        expect = "nope.json"
    else:
        (tmp_path / "f.json").write_text(json.dumps({"weight": 1, "shift": 0, "gain": 1}))
        argv += ["--evidence", "detector", "--fusion", str(tmp_path / "f.json")]
        expect = "unknown key 'gain'"
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expect in err[0]
    assert not (tmp_path / "o").exists()
