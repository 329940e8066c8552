"""SceneMockup JSON round trip, schema compatibility, and config load/save."""

from __future__ import annotations

import json

import numpy as np
import pytest

from seethrough_pgm.config import InferenceConfig
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.mockup import MockupObject, SceneMockup
from seethrough_pgm.world.schema import Pose, SchemaError, load_mockup


def _mockup():
    objs = (
        MockupObject("chair", Pose(0.5, 3.0, 0.1, 1.05), (0.5, 0.9, 0.5), "four_leg-3", 0.91,
                     shape=(0.1, -0.2), box=np.array([0.5, 3.0, 0.25, 0.25, 0.1, 0.0, 0.9]),
                     iteration=1, keypoints_3d=np.ones((8, 3)), energy=-2.3),
        MockupObject("table", Pose(-0.5, 3.5, 0.0, 1.0), (1.2, 0.75, 0.8), "dining-1", 0.6,
                     box=np.array([-0.5, 3.5, 0.6, 0.4, 0.0, 0.0, 0.75]), iteration=2),
    )
    return SceneMockup(objs, camera=Camera.look(pitch_deg=15, fov_deg=60), image="x.png",
                       inference={"iterations": [{"selected": 1}, {"selected": 1}]})


def test_round_trip_file(tmp_path):
    m = _mockup()
    p = tmp_path / "mockup.json"
    m.save(p)
    back = SceneMockup.load(p)
    assert back == m
    assert back.camera == m.camera
    assert back.objects[0].keypoints_3d.shape == (8, 3)
    assert back.objects[1].iteration == 2
    assert m.summary() == "1 chair (1 in round 1); 1 table (1 in round 2)"


def test_save_refuses_what_load_would(tmp_path):
    far = MockupObject("chair", Pose(2.0e6, 3.0, 0.0), (0.5, 0.9, 0.5), "m", 0.4)
    p = tmp_path / "mockup.json"
    with pytest.raises(SchemaError, match=r"objects\[0\]\.pose\.x"):
        SceneMockup((far,)).save(p)
    assert not p.exists()


def test_loads_as_plain_schema_mockup(tmp_path):
    p = tmp_path / "mockup.json"
    _mockup().save(p)
    plain = load_mockup(p)
    assert [o.cls for o in plain.objects] == ["chair", "table"]
    assert plain.scores.tolist() == pytest.approx([0.91, 0.6])
    so = _mockup().scene_objects()
    assert so.boxes.shape == (2, 7) and so.classes == ("chair", "table")


def test_bad_documents_name_the_field(tmp_path):
    d = _mockup().to_dict()
    del d["objects"][0]["box"]
    with pytest.raises(SchemaError, match=r"objects\[0\]\.box"):
        SceneMockup.from_dict(d)
    d = _mockup().to_dict()
    d["objects"][1]["iteration"] = 0
    with pytest.raises(SchemaError, match=r"objects\[1\]\.iteration"):
        SceneMockup.from_dict(d)
    d = _mockup().to_dict()
    d["schema"] = "seethrough.scene"
    with pytest.raises(SchemaError, match="schema"):
        SceneMockup.from_dict(d)
    d = _mockup().to_dict()
    d["camera"]["K"] = [[1, 0], [0, 1]]
    with pytest.raises(SchemaError, match=r"camera\.K"):
        SceneMockup.from_dict(d)


def test_empty_mockup():
    m = SceneMockup()
    assert SceneMockup.from_dict(json.loads(json.dumps(m.to_dict()))) == m
    assert m.boxes.shape == (0, 7) and m.summary() == "0 objects"


def test_config_defaults_and_file(tmp_path):
    c = InferenceConfig()
    import solvers

    # the default solver is the config module's choice (issue 15 made it exact); any registered one
    assert c.delta_r == 1.5 and c.solver in solvers.registered() and c.pairwise and c.iterations >= 2
    p = tmp_path / "cfg.json"
    c.replace(beta=0.5, iterations=1).save(p)
    back = InferenceConfig.load(p)
    assert back.beta == 0.5 and back.iterations == 1
    p.write_text(json.dumps({"beta": 2}))
    assert InferenceConfig.load(p).beta == 2.0


@pytest.mark.parametrize(
    "bad, match",
    [({"betta": 1.0}, "betta"), ({"eps_unary": 0.7}, "eps_unary"), ({"iterations": 0}, "iterations"),
     ({"pairwise": "yes"}, "pairwise"), ({"delta_r": float("nan")}, "delta_r"),
     ({"version": 9}, "version"), ({"candidates": {"max_candidate": 5}}, "max_candidate"),
     ({"candidates": {"max_candidates": 0}}, "max_candidates"), ({"candidates": [1]}, "candidates")],
)
def test_config_rejects(bad, match):
    with pytest.raises(ValueError, match=match):
        InferenceConfig.from_dict(bad)


def test_config_candidate_overrides(tmp_path):
    from seethrough_pgm.candidates import CandidateConfig

    c = InferenceConfig(tau_u=7.0, candidates={"max_candidates": 40, "azimuth_offsets_deg": [0.0]})
    cc = c.candidate_config()
    assert cc.max_candidates == 40 and cc.azimuth_offsets_deg == (0.0,) and cc.tau_u == 7.0
    # applied on top of a given base; untouched fields keep the base's values
    base = CandidateConfig(n_starts=4)
    assert c.candidate_config(base).n_starts == 4 and c.candidate_config(base).max_candidates == 40
    # no candidate override: the candidate defaults, except the shipped default's tau_u
    assert InferenceConfig(tau_u=None).candidate_config() == CandidateConfig()
    assert InferenceConfig().candidate_config() == CandidateConfig(tau_u=InferenceConfig().tau_u)
    p = tmp_path / "cfg.json"
    c.save(p)
    assert InferenceConfig.load(p).candidate_config() == cc


def test_config_file_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        InferenceConfig.load(tmp_path / "nope.json")
    (tmp_path / "b.json").write_text("{oops")
    with pytest.raises(ValueError, match="not valid JSON"):
        InferenceConfig.load(tmp_path / "b.json")


def test_export_mesh_places_deformed_models(tmp_path):
    import trimesh

    from seethrough_pgm.export import deform_to_keypoints, export_mesh
    from seethrough_pgm.objects import CHAIR_KEYPOINTS
    from seethrough_pgm.objects.models import generate_model
    from seethrough_pgm.world.boxes import box_from_points
    from seethrough_pgm.world.geometry import object_to_world

    m = generate_model("chair", 5, style="four_leg_open")
    kp = m.keypoints_of(CHAIR_KEYPOINTS)
    # a per-axis stretch of the keypoints is recovered exactly on the vertices
    V = deform_to_keypoints(m.vertices, kp, kp * [1.2, 0.9, 1.1] + [0.0, 0.0, 0.05])
    assert np.allclose(V, m.vertices * [1.2, 0.9, 1.1] + [0.0, 0.0, 0.05])
    world = object_to_world(kp * [1.1, 1.0, 1.0], 1.0, 3.0, 0.4, 1.0)
    o = MockupObject("chair", Pose(1.0, 3.0, 0.4, 1.0), m.dims, m.model_id, 0.8,
                     box=box_from_points(world[None], 0.4)[0], keypoints_3d=world)
    box_only = MockupObject("chair", Pose(-1.0, 3.0, 0.0, 1.0), (0.5, 0.9, 0.5), "shapenet-123", 0.5,
                            box=np.array([-1.0, 3.0, 0.25, 0.25, 0.0, 0.0, 0.9]))
    p = export_mesh(SceneMockup((o, box_only)), tmp_path / "m.obj", {"chair": CHAIR_KEYPOINTS})
    mesh = trimesh.load(p, force="mesh")
    lo, hi = mesh.bounds
    assert lo[1] == pytest.approx(0.0, abs=0.02) and hi[1] == pytest.approx(0.9, abs=0.15)
    assert lo[0] == pytest.approx(-1.25, abs=0.01) and 1.1 < hi[0] < 1.6
    with pytest.raises(ValueError, match="obj or .glb"):
        export_mesh(SceneMockup(), tmp_path / "m.stl")
    export_mesh(SceneMockup(), tmp_path / "empty.glb")
    assert (tmp_path / "empty.glb").exists()


def test_pose_and_dims_describe_the_box():
    """The schema box of pose/dims is the mockup's box (the pipeline's keypoint box is not
    centred on the template origin; that origin is kept as template_pose)."""
    from seethrough_pgm.world.boxes import box_from_points
    from seethrough_pgm.world.scene_objects import SceneObjects

    box = np.array([0.512, 3.011, 0.24, 0.26, 0.3, 0.0, 0.91])
    o = MockupObject("chair", Pose(0.5, 3.0, 0.3, 1.05), (0.5, 0.9, 0.5), "m", 0.9, box=box)
    assert o.template_pose == Pose(0.5, 3.0, 0.3, 1.05)
    assert (o.pose.x, o.pose.z, o.pose.theta, o.pose.s) == (0.512, 3.011, 0.3, 1.05)
    sb = box_from_points(o.to_scene_object().box3d()[None], np.array([o.pose.theta]))[0]
    assert np.allclose(sb, box, atol=1e-9)
    so = SceneObjects.from_scene(SceneMockup((o,)).to_schema())
    assert np.allclose(so.boxes[0], box, atol=1e-9)
    # saved and reloaded: the same, template_pose included
    m = SceneMockup((o,))
    back = SceneMockup.from_dict(json.loads(json.dumps(m.to_dict())))
    assert back == m and back.objects[0].template_pose == o.template_pose
    # a version-1 file written before this (pose = template origin, dims off) loads consistent
    d = m.to_dict()
    d["objects"][0]["pose"] = {"x": 0.5, "z": 3.0, "theta": 0.3, "s": 1.05}
    d["objects"][0]["dims"] = [0.5, 0.9, 0.5]
    del d["objects"][0]["template_pose"]
    old = SceneMockup.from_dict(d).objects[0]
    assert old.pose == o.pose and np.allclose(old.dims, o.dims) and old.template_pose == o.template_pose
    # no box given: the box of pose and dims
    p = MockupObject("chair", Pose(1.0, 2.0, 0.1, 2.0), (0.5, 0.8, 0.4), "m", 0.5)
    assert np.allclose(p.box, [1.0, 2.0, 0.5, 0.4, 0.1, 0.0, 1.6]) and p.template_pose is None


def test_pipeline_mockups_pose_box_agree(tmp_path):
    """Whoever builds them (pipeline, detector baseline), mockup objects' schema boxes are
    their boxes."""
    from seethrough_pgm.evaluation.study import Study
    from seethrough_pgm.synth.dataset import write_dataset
    from seethrough_pgm.world.boxes import box_from_points

    write_dataset(tmp_path / "d", 2, seed=3, size=(160, 120), split="test", progress=False)
    st = Study(tmp_path / "d", tmp_path / "r", ["single-iteration"], detector="simulated")
    st.run(progress=False)
    n = 0
    for f in st.method_dir("single-iteration").glob("0*.json"):
        for o in SceneMockup.load(f).objects:
            sb = box_from_points(o.to_scene_object().box3d()[None], np.array([o.pose.theta]))[0]
            assert np.allclose(sb, o.box, atol=2e-5)
            n += 1
    assert n > 0
