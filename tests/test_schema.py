"""Tests for seethrough_pgm.world.schema: round trips and errors naming the field."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from seethrough_pgm.synth.render import sample_image
from seethrough_pgm.world import schema
from seethrough_pgm.world.schema import (
    Annotation,
    Mockup,
    Pose,
    Room,
    Scene,
    SceneObject,
    SchemaError,
    load_annotation,
    load_camera,
    load_json,
    load_mockup,
    load_scene,
    save_json,
)


def _scene() -> Scene:
    objs = (
        SceneObject("chair", Pose(0.5, 2.0, 0.3, 1.02), (0.5, 0.9, 0.52), "chair/office/12", "office"),
        SceneObject("table", Pose(-0.4, 2.5, -1.2), (1.4, 0.74, 0.8), "table/dining/3", "dining"),
    )
    return Scene(objs, Room(-3, 3, -1, 5, 2.8), "dining", 7)


@pytest.fixture(scope="module")
def annotation() -> Annotation:
    return sample_image(3, size=(96, 72)).annotation


def test_all_exports():
    for name in schema.__all__:
        assert hasattr(schema, name)


def test_scene_roundtrip(tmp_path):
    sc = _scene()
    d = json.loads(json.dumps(sc.to_dict()))
    assert d["schema"] == "seethrough.scene" and d["version"] == 1
    assert Scene.from_dict(d) == sc
    save_json(sc, tmp_path / "s.json")
    assert load_scene(tmp_path / "s.json") == sc
    assert sc.poses("chair").shape == (1, 4)
    box = sc.objects[0].box3d()
    assert box.shape == (8, 3) and np.isclose(box[:, 1].max(), 0.9 * 1.02)


def test_mockup_roundtrip(tmp_path):
    m = Mockup.from_scene(_scene(), [0.9, 0.4])
    save_json(m, tmp_path / "m.json")
    m2 = load_mockup(tmp_path / "m.json")
    assert m2 == m and np.allclose(m2.scores, [0.9, 0.4])
    assert load_scene(tmp_path / "m.json") == m  # a mockup loads (and renders) as a scene
    assert m.to_scene() == _scene()
    d = m.to_dict()
    del d["objects"][1]["score"]
    with pytest.raises(SchemaError, match=r"^mockup\.objects\[1\]\.score: missing"):
        Mockup.from_dict(d)
    with pytest.raises(ValueError, match="scores"):
        Mockup.from_scene(_scene(), [1.0])


def test_annotation_roundtrip(annotation, tmp_path):
    d = json.loads(json.dumps(annotation.to_dict()))
    a2 = Annotation.from_dict(d)
    assert a2.to_dict() == annotation.to_dict()
    assert a2.camera == annotation.camera
    path = tmp_path / "a.json"
    save_json(annotation, path)
    assert load_annotation(path).to_dict() == annotation.to_dict()
    assert load_camera(path) == annotation.camera
    assert load_scene(path) == annotation.scene
    for o in a2.objects:
        assert "pixels_alone" in o.extras


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d.pop("objects"), "scene.objects: missing"),
        (lambda d: d.update(version=2), "scene.version"),
        (lambda d: d.update(schema="seethrough.camera"), "scene.schema"),
        (lambda d: d["objects"][1]["pose"].update(theta="north"), "scene.objects[1].pose.theta"),
        (lambda d: d["objects"][0]["pose"].update(s=0), "scene.objects[0].pose.s"),
        (lambda d: d["objects"][0].update(dims=[0.5, 0.9]), "scene.objects[0].dims"),
        (lambda d: d["objects"][0].update(dims=[0.5, -0.9, 0.5]), "scene.objects[0].dims"),
        (lambda d: d["objects"][0].pop("class"), "scene.objects[0].class"),
        (lambda d: d["objects"][0].update(model_id=5), "scene.objects[0].model_id"),
        (lambda d: d["room"].update(x_max=-5), "scene.room.x_max"),
        (lambda d: d["objects"][0]["pose"].update(x=float("nan")), "scene.objects[0].pose.x"),
    ],
)
def test_bad_scene_names_field(mutate, field):
    d = copy.deepcopy(_scene().to_dict())
    mutate(d)
    with pytest.raises(SchemaError) as err:
        Scene.from_dict(d)
    assert str(err.value).startswith(field), str(err.value)


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d["objects"][0].update(visibility=["seen"] * len(d["objects"][0]["visibility"])),
         "annotation.objects[0].visibility[0]"),
        (lambda d: d["objects"][0].update(occlusion_bin="extreme"), "annotation.objects[0].occlusion_bin"),
        (lambda d: d["objects"][0].update(index=999), "annotation.objects[0].index"),
        (lambda d: d["camera"].update(R=[[1, 0, 0], [0, 1, 0]]), "annotation.camera.R"),
        (lambda d: d["scene"]["objects"][0]["pose"].pop("x"), "annotation.scene.objects[0].pose.x"),
        (lambda d: d["objects"][0].update(keypoints_2d=[[1, 2]]), "annotation.objects[0].keypoints_2d"),
    ],
)
def test_bad_annotation_names_field(annotation, mutate, field):
    d = copy.deepcopy(annotation.to_dict())
    mutate(d)
    with pytest.raises(SchemaError) as err:
        Annotation.from_dict(d)
    assert str(err.value).startswith(field), str(err.value)


def test_bad_json_file_names_line(tmp_path):
    p = tmp_path / "broken.json"
    p.write_text('{"schema": "seethrough.scene",\n "version": 1,\n "objects": [}\n')
    with pytest.raises(SchemaError, match="line 3"):
        load_json(p)
    with pytest.raises(SchemaError, match="cannot read"):
        load_scene(tmp_path / "missing.json")


# ---------------------------------------------------------------- caps and wrong kinds
def _scene_doc(n):
    return {"schema": "seethrough.scene", "version": 1, "objects": [
        {"class": "chair", "model_id": "chair/four_leg_solid/1", "pose": {"x": 0.0, "z": 3.0 + i, "theta": 0.0},
         "dims": [0.5, 0.9, 0.5]} for i in range(n)]}


def test_scene_object_cap():
    Scene.from_dict(_scene_doc(schema.MAX_SCENE_OBJECTS))
    with pytest.raises(SchemaError, match=f"at most {schema.MAX_SCENE_OBJECTS}"):
        Scene.from_dict(_scene_doc(schema.MAX_SCENE_OBJECTS + 1))


@pytest.mark.parametrize("field, value, needle", [
    ("x", 1e308, "must lie in"), ("z", -1e6, "must lie in"), ("s", 1e6, "must lie in"),
    ("s", 10**400, "finite number"), ("theta", float("inf"), "finite number"),
])
def test_pose_ranges(field, value, needle):
    d = _scene_doc(1)
    d["objects"][0]["pose"][field] = value
    with pytest.raises(SchemaError, match=needle):
        Scene.from_dict(d)


def test_dims_range():
    d = _scene_doc(1)
    d["objects"][0]["dims"] = [0.5, 1e308, 0.5]
    with pytest.raises(SchemaError, match=r"dims: entries must lie in"):
        Scene.from_dict(d)
    d["objects"][0]["dims"] = [0.5, 10**400, 0.5]
    with pytest.raises(SchemaError, match="dims"):
        Scene.from_dict(d)


def test_load_json_refuses_files_of_the_wrong_kind(tmp_path):
    from PIL import Image

    Image.new("RGB", (8, 8)).save(tmp_path / "scene.json", format="PNG")
    with pytest.raises(SchemaError, match="is a PNG image, not a JSON document"):
        schema.load_scene(tmp_path / "scene.json")
    (tmp_path / "bin.json").write_bytes(bytes(range(128, 256)))
    with pytest.raises(SchemaError, match="not a JSON text file"):
        schema.load_json(tmp_path / "bin.json")
    (tmp_path / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(SchemaError, match="nested too deeply"):
        schema.load_json(tmp_path / "deep.json")
    (tmp_path / "digits.json").write_text("9" * 5000)
    with pytest.raises(SchemaError, match="invalid JSON"):
        schema.load_json(tmp_path / "digits.json")
    with pytest.raises(SchemaError, match="is a folder"):
        schema.load_json(tmp_path)


def test_load_json_size_cap(tmp_path, monkeypatch):
    monkeypatch.setattr(schema, "MAX_JSON_BYTES", 100)
    (tmp_path / "big.json").write_text(json.dumps(_scene_doc(5)))
    with pytest.raises(SchemaError, match="JSON documents may be at most"):
        schema.load_json(tmp_path / "big.json")


def test_field_readers_are_shared_with_the_camera():
    from seethrough_pgm.world import camera, readers

    for n in readers.__all__:
        assert getattr(schema, n) is getattr(readers, n)
    assert camera.SchemaError is SchemaError
    with pytest.raises(SchemaError, match=r"camera\.width"):
        camera.Camera.from_dict({"width": "a", "height": 2, "K": [], "R": [], "t": []})
