"""Tests for seethrough_pgm.camera and seethrough_pgm.geometry."""

from __future__ import annotations

import json

import numpy as np
import pytest

from seethrough_pgm.world import camera as camera_mod
from seethrough_pgm.world import geometry
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.schema import SchemaError


def test_all_exports():
    for mod in (camera_mod, geometry):
        for name in mod.__all__:
            assert hasattr(mod, name)


def test_rot_y_convention():
    # Counter-clockwise seen from above: +z turns toward +x.
    assert np.allclose(geometry.rot_y(np.pi / 2) @ [0, 0, 1], [1, 0, 0])
    R = geometry.rot_y(np.array([0.3, -1.2]))
    assert R.shape == (2, 3, 3)
    assert np.allclose(R[0] @ R[0].T, np.eye(3))
    assert np.allclose(geometry.front_direction(0.0), [0, 0, -1])


def test_object_world_roundtrip():
    rng = np.random.default_rng(0)
    k = rng.normal(size=(10, 3))
    X = geometry.object_to_world(k, 1.0, -2.0, 0.7, 1.3)
    assert np.allclose(geometry.world_to_object(X, 1.0, -2.0, 0.7, 1.3), k)
    # Contract: X = R_y(theta) @ (s k) + [x, 0, z].
    assert np.allclose(X[0], geometry.rot_y(0.7) @ (1.3 * k[0]) + [1.0, 0, -2.0])


def test_look_defaults_and_angles():
    cam = Camera.look()
    assert (cam.width, cam.height) == (320, 240)
    assert np.allclose(cam.center, [0, 1.8, 0])
    a = Camera.look(height_m=1.5, pitch_deg=25, roll_deg=-4, yaw_deg=40, fov_deg=55).angles()
    assert a["pitch_deg"] == pytest.approx(25)
    assert a["roll_deg"] == pytest.approx(-4)
    assert a["yaw_deg"] == pytest.approx(40)
    assert a["height_m"] == pytest.approx(1.5)


def test_axes_and_pitch_sense():
    cam = Camera.look(pitch_deg=0.0, fov_deg=90, width=321, height=241)
    # Straight ahead (world +z at eye height) projects to the principal point.
    assert np.allclose(cam.project([0, 1.8, 5]), [160, 120])
    # World -x is image right (camera looks along +z, y up), floor is below the centre.
    assert cam.project([-1, 1.8, 5])[0] > 160
    assert cam.project([0, 0.0, 5])[1] > 120
    # Pitch down moves the horizon up in the image.
    down = Camera.look(pitch_deg=20, fov_deg=90, width=321, height=241)
    assert down.project([0, 1.8, 1e4])[1] < 120


def test_ground_points_inverse_and_nan():
    cam = Camera.look(pitch_deg=18, roll_deg=3, yaw_deg=-25)
    rng = np.random.default_rng(1)
    X = np.c_[rng.uniform(-2, 2, 50), np.zeros(50), rng.uniform(2, 8, 50)]
    X = X @ geometry.rot_y(np.radians(-25)).T
    uv = cam.project(X)
    assert np.allclose(cam.ground_points(uv), X, atol=1e-9)
    # A pixel above the horizon misses the floor.
    assert np.all(np.isnan(cam.ground_points([[160.0, -400.0]])))
    # Points behind the camera project to NaN.
    assert np.all(np.isnan(cam.project([0.0, 0.0, -3.0])))


def test_from_intrinsics_matches_look():
    a = Camera.look(pitch_deg=12, fov_deg=50, width=640, height=480)
    b = Camera.from_intrinsics(a.K, 640, 480, pitch_deg=12)
    assert a == b
    assert b.fov_deg == pytest.approx(50)


def test_resized_keeps_projection():
    cam = Camera.look(pitch_deg=15)
    X = np.array([[0.3, 0.2, 3.0], [-1.0, 0.9, 5.0]])
    big = cam.resized(640, 480)
    assert np.allclose(big.project(X), (cam.project(X) + 0.5) * 2 - 0.5)


def test_dict_roundtrip_json():
    cam = Camera.look(pitch_deg=22, yaw_deg=10, x=0.5, z=-1.0)
    d = json.loads(json.dumps(cam.to_dict()))
    assert set(d) >= {"width", "height", "K", "R", "t"}
    assert Camera.from_dict(d) == cam


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d.pop("K"), "camera.K"),
        (lambda d: d.update(K=[[1, 0], [0, 1]]), "camera.K"),
        (lambda d: d.update(R=np.eye(3).tolist() * 0 + [[2, 0, 0], [0, 1, 0], [0, 0, 1]]), "camera.R"),
        (lambda d: d.update(t=[0, 1]), "camera.t"),
        (lambda d: d.update(width="wide"), "camera.width"),
        (lambda d: d.update(height=0), "camera.height"),
        (lambda d: d.update(schema="seethrough.scene"), "camera.schema"),
    ],
)
def test_bad_camera_json_names_field(mutate, field):
    d = Camera.look().to_dict()
    mutate(d)
    with pytest.raises(SchemaError) as err:
        Camera.from_dict(d)
    assert str(err.value).startswith(field)


def test_image_height_is_not_eye_height():
    with pytest.raises(ValueError, match="height_m"):
        Camera.look(height=1.8)


def test_roll_sense():
    # Positive roll turns the camera clockwise: image content turns counter-clockwise, so a
    # point on the image's right side moves up.
    cam = Camera.look(pitch_deg=0.0, roll_deg=10.0)
    right, left = cam.project(np.array([[-1.0, 1.8, 5.0], [1.0, 1.8, 5.0]]))
    assert right[0] > left[0] and right[1] < cam.K[1, 2] < left[1]


# ---------------------------------------------------------------- validation (caps, singular K)
def test_size_caps():
    from seethrough_pgm.images import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE

    K = np.array([[200.0, 0, 80], [0, 200, 60], [0, 0, 1]])
    with pytest.raises(ValueError, match="largest image side"):
        Camera(width=MAX_IMAGE_SIDE + 1, height=10, K=K, R=np.eye(3), t=np.zeros(3))
    side = int(MAX_IMAGE_PIXELS ** 0.5) + 1
    with pytest.raises(ValueError, match="largest image"):
        Camera(width=side, height=side, K=K, R=np.eye(3), t=np.zeros(3))
    with pytest.raises(ValueError, match="1e[+]308 exceeds"):
        Camera(width=1e308, height=10, K=K, R=np.eye(3), t=np.zeros(3))
    for bad in (float("nan"), "wide", 0, True, 2.5):
        with pytest.raises(ValueError, match="positive integer"):
            Camera(width=bad, height=10, K=K, R=np.eye(3), t=np.zeros(3))
    Camera.look(width=8660, height=5780)  # 50 Mpx


def test_singular_intrinsics_refused():
    K = np.array([[1e-300, 0, 80], [0, 1e-300, 60], [0, 0, 1]])
    with pytest.raises(ValueError, match="singular"):
        Camera(width=160, height=120, K=K, R=np.eye(3), t=np.zeros(3))
    d = Camera.look().to_dict()
    d["K"][1][1] = 1e-300
    with pytest.raises(SchemaError, match=r"camera\.K: .*singular"):
        Camera.from_dict(d)


@pytest.mark.parametrize("name", ["pitch_deg", "roll_deg", "yaw_deg", "height_m", "x", "z"])
def test_non_finite_angles_and_positions_refused(name):
    with pytest.raises(ValueError, match=f"{name} must be finite"):
        Camera.look(**{name: float("nan")})
    K = Camera.look().K
    if name != "height_m":
        with pytest.raises(ValueError, match=f"{name} must be finite"):
            Camera.from_intrinsics(K, 320, 240, **{name: float("inf")})


@pytest.mark.parametrize("old, new", [
    ("seethrough_pgm.camera", "seethrough_pgm.world.camera"),
    ("seethrough_pgm.geometry", "seethrough_pgm.world.geometry"),
    ("seethrough_pgm.schema", "seethrough_pgm.world.schema"),
    ("seethrough_pgm.mockup", "seethrough_pgm.world.mockup"),
    ("seethrough_pgm.visualize", "seethrough_pgm.world.visualize"),
    ("seethrough_pgm.evaluation.boxes", "seethrough_pgm.world.boxes"),
])
def test_old_world_paths_are_the_new_modules(old, new):
    import importlib

    mod = importlib.import_module(old)
    assert mod is importlib.import_module(new)
    assert all(hasattr(mod, n) for n in mod.__all__)
