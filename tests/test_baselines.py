"""Baselines: lifting geometry, CenterNet targets/decoding/training, exemplar bank, registry.

The end-to-end tests run each shipped baseline on a scene with one unoccluded chair rendered
here and check the chair is found at the right place and azimuth (LocAng).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

from seethrough_pgm.baselines import METHODS, make_method
from seethrough_pgm.baselines.lift import (
    box_iou2d,
    fit_box,
    hull_points,
    nms,
    observation_angle,
    projected_box,
    world_azimuth,
)
from seethrough_pgm.camera import Camera
from seethrough_pgm.paths import DATA_DIR


@pytest.fixture(scope="module")
def camera():
    return Camera.look(height_m=1.8, pitch_deg=20.0, fov_deg=60.0, width=320, height=240)


@pytest.fixture(scope="module")
def chair_model():
    from seethrough_pgm.synth.models import model_from_id

    return model_from_id("chair/four_leg_solid/1367864806")


# ------------------------------------------------------------------ lift
def test_angles_round_trip(camera):
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [320, 240], (50, 2))
    th = rng.uniform(-np.pi, np.pi, 50)
    a = observation_angle(camera, uv, th)
    back = world_azimuth(camera, uv, a)
    assert np.allclose(np.mod(back - th + np.pi, 2 * np.pi) - np.pi, 0, atol=1e-9)
    assert np.all((a >= -np.pi) & (a < np.pi))


def test_observation_angle_conventions(camera):
    # the camera looks along +z: a chair ahead at azimuth pi faces +z, away from the camera
    centre = camera.project(np.array([0.0, 0.45, 4.0]))
    assert abs(observation_angle(camera, centre, np.pi)) < 1e-6
    # azimuth 0 faces -z, towards the camera
    assert abs(abs(observation_angle(camera, centre, 0.0)) - np.pi) < 1e-6


@pytest.mark.parametrize("fit_scale", [False, True])
def test_fit_box_recovers_pose(camera, chair_model, fit_scale):
    hull = hull_points(chair_model.vertices)
    x, z, th, s = 0.4, 3.5, 0.7, 1.0
    box = projected_box(camera, hull, x, z, th, s)
    f = fit_box(camera, hull, th, box, fit_scale=fit_scale)
    assert f.ok
    assert math.hypot(f.x - x, f.z - z) < 0.03
    assert f.rms_px < 0.5
    assert abs(f.s - s) < 0.03


def test_fit_box_rejects_bad_box(camera, chair_model):
    with pytest.raises(ValueError, match="x1 > x0"):
        fit_box(camera, chair_model.vertices, 0.0, [10, 10, 5, 20])


def test_fit_box_above_horizon_not_ok(chair_model):
    cam = Camera.look(height_m=1.8, pitch_deg=-10.0, fov_deg=60.0, width=320, height=240)
    f = fit_box(cam, chair_model.vertices, 0.0, [100, 5, 120, 30])
    assert not f.ok


def test_lift_drops_fits_that_run_off_towards_the_horizon(camera, chair_model):
    from seethrough_pgm.baselines.lift import MAX_LIFT_DISTANCE_M, lift_detections
    from seethrough_pgm.objects import ObjectClass

    hull = hull_points(chair_model.vertices)
    f = camera.R[2] * np.array([1.0, 0.0, 1.0])
    f /= np.linalg.norm(f)
    c = np.asarray(camera.center, float)
    chair = ObjectClass.load("chair")
    for dist, kept in ((4.0, 1), (1.5 * MAX_LIFT_DISTANCE_M, 0)):
        p = c + dist * f
        box = projected_box(camera, hull, p[0], p[2], 0.3, 1.0)
        m = lift_detections([(box, 0.9, 0.3, chair_model, hull)], camera, chair, method="t",
                            fit_scale=False)
        assert len(m.objects) == kept and m.inference["dropped"] == 1 - kept, dist
        far = lift_detections([(box, 0.9, 0.3, chair_model, hull)], camera, chair, method="t",
                              fit_scale=False, max_distance_m=1e4)
        assert len(far.objects) == 1  # the fit itself is fine; the cap drops it
        m.save(Path(tempfile.mkdtemp()) / "mockup.json")  # what is kept reads back


def test_nms_and_iou():
    b = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], float)
    J = box_iou2d(b, b)
    assert np.allclose(np.diag(J), 1)
    assert J[0, 2] == 0
    keep = nms(b, np.array([0.5, 0.9, 0.1]), iou=0.5)
    assert keep.tolist() == [1, 2]


# ------------------------------------------------------------------ CenterNet pieces
def test_targets_decode_round_trip():
    from seethrough_pgm.baselines.detector import decode, detection_targets

    boxes = np.array([[[10, 20, 50, 90], [100, 30, 130, 60], [np.nan] * 4]], float)
    alpha = np.array([[0.3, -2.9, np.nan]])
    t = detection_targets(boxes, alpha, (30, 40), 12)
    assert len(t["b"]) == 2 and float(t["heat"].max()) == 1.0
    h, w = 30, 40
    out = {"heat": torch.logit(t["heat"].clamp(1e-4, 1 - 1e-4)), "size": torch.zeros(1, 2, h, w),
           "offset": torch.zeros(1, 2, h, w), "bins": torch.zeros(1, 12, h, w),
           "resid": torch.zeros(1, 12, h, w)}
    for i in range(len(t["b"])):
        c = int(t["cell"][i])
        y, x = c // w, c % w
        out["size"][0, :, y, x] = t["size"][i]
        out["offset"][0, :, y, x] = t["offset"][i]
        out["bins"][0, t["bin"][i], y, x] = 10.0
        out["resid"][0, t["bin"][i], y, x] = t["resid"][i]
    (bx, sc, al), = decode(out, threshold=0.9)
    order = np.argsort(bx[:, 0])
    assert np.allclose(bx[order], boxes[0, :2], atol=1e-3)
    assert np.allclose(al[order], alpha[0, :2], atol=1e-5)


def test_training_resumes(tmp_path):
    from seethrough_pgm.baselines.detector import (
        CenterNetDetector,
        DetectorConfig,
        DetectorTrainConfig,
        train_detector,
    )
    from seethrough_pgm.synth.dataset import write_dataset

    data = tmp_path / "data"
    write_dataset(data, 3, seed=5, size=(160, 120), progress=False)
    small = DetectorConfig(widths=(8, 8, 16, 16, 16), blocks=(1, 1, 1, 1), decoder=16, head=16,
                           input_size=(80, 60))
    out = tmp_path / "det.pt"
    cfg = DetectorTrainConfig(total_images=4, batch_size=2, eval_every=2, val_fraction=0.34)
    r1 = train_detector(data, out, cfg, small, progress=False, log=lambda s: None)
    assert r1["seen"] == 4 and out.is_file() and out.with_suffix(".json").is_file()
    cfg2 = DetectorTrainConfig(total_images=6, batch_size=2, eval_every=2, val_fraction=0.34)
    r2 = train_detector(data, out, cfg2, progress=False, log=lambda s: None)
    assert r2["seen"] == 6
    assert len(r2["history"]) > len(r1["history"])
    det = CenterNetDetector.load(out)
    assert det.config == small


# ------------------------------------------------------------------ exemplar pieces
def test_hog_blocks_shape():
    from seethrough_pgm.baselines.exemplar import TEMPLATE_BLOCKS, hog_blocks

    R, C = TEMPLATE_BLOCKS
    f = hog_blocks(np.random.default_rng(0).integers(0, 255, ((R + 1) * 8, (C + 1) * 8, 3), dtype=np.uint8))
    assert f.shape == (R, C, 36)


def test_bank_file_errors(tmp_path):
    from seethrough_pgm.baselines.exemplar import ExemplarBank

    with pytest.raises(FileNotFoundError):
        ExemplarBank.load(tmp_path / "none.npz")
    bad = tmp_path / "bad.npz"
    bad.write_text("not a bank")
    with pytest.raises(ValueError, match="not an exemplar bank"):
        ExemplarBank.load(bad)


def _tiny_bank(mu):
    from seethrough_pgm.baselines.exemplar import TEMPLATE_BLOCKS, ExemplarBank

    R, C = TEMPLATE_BLOCKS
    rng = np.random.default_rng(0)
    return ExemplarBank(rng.normal(size=(1, R, C, 36)).astype(np.float32), np.zeros(1, np.float32),
                        np.ones(1, np.float32), ("chair/office/161576974",), np.zeros(1, np.float32),
                        np.full(1, 15.0, np.float32), np.array([[4, 4, 52, 68]], np.float32),
                        np.zeros(1, np.float32), np.ones(1, np.float32), 1.0, {}, mu=mu)


def test_bank_keeps_mu_and_pads_the_border(tmp_path):
    from seethrough_pgm.baselines.exemplar import ExemplarBank, ExemplarDetector

    mu = np.linspace(0.0, 0.3, 36).astype(np.float32)
    _tiny_bank(mu).save(tmp_path / "b.npz")
    back = ExemplarBank.load(tmp_path / "b.npz")
    assert np.allclose(back.mu, mu)
    img = np.random.default_rng(1).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    flat = ExemplarDetector(back, pad=0.0, scales=[1.0], object_class=False)
    b0, *_ = flat.scores(img, min_score=-np.inf)
    padded = ExemplarDetector(back, pad=0.4, scales=[1.0], object_class=False)
    assert padded.pad == (3, 2)
    b1, z1, _, where = padded.scores(img, min_score=-np.inf)
    # windows inside the image are the unpadded ones, the padded grid adds windows past the border
    assert b0.min() >= -0.5 and b0[:, 2].max() <= 128 and len(b1) > len(b0)
    assert b1[:, 0].min() < -8 and b1[:, 3].max() > 96 + 8
    inside = (where[:, 1] >= 3) & (where[:, 2] >= 2)
    inside &= (where[:, 1] < 3 + 11 - 8 + 1) & (where[:, 2] < 2 + 15 - 6 + 1)
    z0 = flat.scores(img, min_score=-np.inf)[1]
    assert np.allclose(np.sort(z1[inside]), np.sort(z0), atol=1e-4)
    # a bank without mu cannot pad
    assert ExemplarDetector(_tiny_bank(None), pad=0.4, scales=[1.0], object_class=False).pad == (0, 0)
    with pytest.raises(ValueError, match="pad must lie"):
        ExemplarDetector(back, pad=1.5, object_class=False)

def test_build_bank_pools_all_models_but_keeps_few():
    from seethrough_pgm.baselines.exemplar import build_bank, render_view

    plain, _ = render_view("chair/office/161576974", 0.5, 20.0)
    again, _ = render_view("chair/office/161576974", 0.5, 20.0, look_seed=3)
    assert not np.array_equal(plain, again)  # the random look is another look
    few, views = build_bank(models_per_style=2, n_azimuth=2, elevations=(20.0,), n_negatives=1,
                            progress=False, look="random", keep_models_per_style=1)
    assert len(few) == 7 * 1 * 2 and len(views) == 2 and len(few.meta["models"]) == 14
    assert set(few.model_ids) == set(few.meta["kept_models"]) and len(set(few.model_ids)) == 7
    # the views pool all 14 models, not only the 7 kept: their mean is another classifier
    for v in range(2):
        kept_mean = few.weights[few.view == v].mean(0)
        assert kept_mean.shape == views.weights[v].shape
        assert not np.allclose(kept_mean, views.weights[v], atol=1e-3)
    assert np.all(few.cal_q > few.cal_mu) and np.all(views.cal_q > views.cal_mu)
    with pytest.raises(ValueError, match="look must be"):
        build_bank(look="shiny")


# ------------------------------------------------------------------ registry
def test_registry_names():
    assert METHODS == ("seethrough", "no-pairwise", "single-iteration", "detector", "exemplar")
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        make_method("nope")


# ------------------------------------------------------------------ end to end
@pytest.fixture(scope="module")
def one_chair():
    """A room with one unoccluded chair 2.4 m ahead, seen from its front right.

    (On ten such hand-made scenes, docs/baselines.md, the shipped detector places 8 and the
    exemplars 7 correctly; this is one both get.)
    """
    from seethrough_pgm.schema import Pose, Room, Scene, SceneObject
    from seethrough_pgm.synth.models import model_from_id
    from seethrough_pgm.synth.render import render_scene

    cam = Camera.look(height_m=1.8, pitch_deg=22.0, fov_deg=60.0, width=320, height=240)
    m = model_from_id("chair/four_leg_open/1826701614")
    obj = SceneObject("chair", Pose(0.0, 2.4, math.radians(120), 1.0), m.dims, m.model_id, m.style)
    scene = Scene((obj,), Room(-3.0, 3.0, -1.0, 7.0))
    res = render_scene(scene, cam, rng=3)
    assert res.annotation.objects[0].occlusion_bin == "low"
    return res


@pytest.mark.parametrize("name,path", [("detector", "detector.pt"), ("exemplar", "exemplars.npz")])
def test_baseline_finds_the_chair(one_chair, name, path):
    if not (DATA_DIR / "baselines" / path).is_file():
        pytest.fail(f"shipped {name} artefact missing: seethrough_pgm/data/baselines/{path}")
    from seethrough_pgm.evaluation import SceneObjects, scene_measures

    method = make_method(name)
    mockup = method.predict(one_chair.image, one_chair.camera)
    assert mockup.inference["method"] == name
    m = scene_measures(mockup.scene_objects(), SceneObjects.from_scene(one_chair.scene))
    assert m["locang"]["recall"] == 1.0, (name, mockup.poses, one_chair.scene.poses())
    assert m["locang"]["precision"] >= 0.5
    with pytest.raises(ValueError, match="camera"):
        method.predict(one_chair.image[:100], one_chair.camera)


def test_detector_lift_model():
    from seethrough_pgm.baselines.detector import (
        DEFAULT_WEIGHTS,
        SHIPPED_LIFT_MODEL,
        CenterNet,
        CenterNetDetector,
        DetectorConfig,
    )
    from seethrough_pgm.objects import chair_class

    if not DEFAULT_WEIGHTS.is_file():
        pytest.fail("shipped detector weights missing: seethrough_pgm/data/baselines/detector.pt")
    # the shipped weights keep the model they were evaluated with, whatever the template
    assert CenterNetDetector.load_default().model_id == SHIPPED_LIFT_MODEL
    # otherwise: the database model whose keypoints lie nearest the template mean
    net = CenterNet(DetectorConfig())
    chair = chair_class(priors=False)
    d = CenterNetDetector(net, object_class=chair)
    t = chair.template
    i = int(np.argmin(np.linalg.norm((t.database_ - t.mean_).reshape(len(t.database_), -1), axis=1)))
    assert d.model_id == t.database_ids_[i]
    assert CenterNetDetector(net, object_class=chair, lift_model="chair/armchair/1571971334").model_id \
        == "chair/armchair/1571971334"
