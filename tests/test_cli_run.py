"""``seethrough run``: outputs, several images, and bad input (exit 2, one line, no folder)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import FAKE_CAM_ARGS, FAKE_POSES
from PIL import Image

from seethrough_pgm.camera import Camera
from seethrough_pgm.cli import main

CAM = Camera.look(**FAKE_CAM_ARGS)
POSES = np.array(FAKE_POSES)


def _image(path, size=(160, 120)):
    Image.fromarray(np.full((size[1], size[0], 3), 128, np.uint8)).save(path)
    return path


def _camera_json(path, cam=CAM):
    path.write_text(json.dumps(cam.to_dict()))
    return path


def test_run_writes_outputs(tmp_path, fake_detector, capsys):
    img = _image(tmp_path / "a.png")
    cam = _camera_json(tmp_path / "cam.json")
    out = tmp_path / "out"
    assert main(["run", str(img), "--camera", str(cam), "--out", str(out)]) == 0
    for f in ("mockup.json", "overlay.png", "topview.png", "mockup.obj"):
        assert (out / f).stat().st_size > 0
    d = json.loads((out / "mockup.json").read_text())
    assert d["schema"] == "seethrough.mockup" and d["inference"]["camera_source"] == "camera file"
    xs = sorted(o["pose"]["x"] for o in d["objects"])
    assert len(xs) == 2 and xs == pytest.approx([-0.35, 0.35], abs=0.08)
    line = capsys.readouterr().out.strip().splitlines()
    assert len(line) == 1 and "2 chairs" in line[0]
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]
    # rerun into the same folder replaces the result
    assert main(["run", str(img), "--camera", str(cam), "--out", str(out), "--iterations", "1",
                 "--no-pairwise", "--solver", "cpsat"]) == 0
    d2 = json.loads((out / "mockup.json").read_text())
    assert d2["inference"]["config"]["pairwise"] is False and len(d2["inference"]["rounds"]) == 1


def test_run_folder_and_intrinsics(tmp_path, fake_detector, capsys):
    folder = tmp_path / "imgs"
    folder.mkdir()
    _image(folder / "one.png")
    _image(folder / "two.jpg")
    K = tmp_path / "cam_K.txt"
    np.savetxt(K, CAM.K)
    out = tmp_path / "out"
    assert main(["run", str(folder), "--intrinsics", str(K), "--pitch", "25", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["one", "two"]
    assert (out / "two" / "mockup.obj").is_file()
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    assert len(lines) == 2 and "pitch 25 deg (given)" in lines[0]


def test_run_estimates_eye_height_and_dumps_graphs(tmp_path, fake_detector, capsys):
    import factors

    img = _image(tmp_path / "a.png")
    K = tmp_path / "cam_K.txt"
    np.savetxt(K, CAM.K)
    out, graphs = tmp_path / "out", tmp_path / "graphs"
    assert main(["run", str(img), "--intrinsics", str(K), "--pitch", "25", "--out", str(out),
                 "--dump-graphs", str(graphs)]) == 0
    d = json.loads((out / "mockup.json").read_text())
    eh = d["inference"]["eye_height"]
    assert eh["source"] == "estimated" and eh["initial"] == 1.8
    assert eh["value"] == pytest.approx(1.8, rel=0.1)  # the maps are of chairs seen from 1.8 m
    assert Camera.from_dict(d["camera"]).center[1] == pytest.approx(eh["value"], abs=1e-3)
    assert "(estimated)" in capsys.readouterr().out
    side = json.loads((graphs / "a" / "round1.json").read_text())
    g = factors.read_uai(graphs / "a" / "round1.uai")
    assert g.compile().n_variables == side["variables"] == len(side["candidate_ids"]) > 0
    assert side["status"] == d["inference"]["rounds"][0]["status"] == "OPTIMAL"
    assert float(g.compile().energy(np.zeros(side["variables"], int))) == pytest.approx(0.0, abs=1e-9)
    # the dumped graphs are a solver-study family
    study = tmp_path / "study"
    assert main(["bench-solvers", "--family", f"scenes:{graphs}", "--solvers", "hybrid",
                 "--time-limit", "10", "--out", str(study), "--no-plots"]) == 0
    recs = [json.loads(ln) for ln in (study / "results.jsonl").read_text().splitlines()]
    assert recs and all(r["status"] == "OPTIMAL" for r in recs)
    first = next(r for r in recs if r["instance"].endswith("round1.uai"))
    assert first["energy"] == pytest.approx(d["inference"]["rounds"][0]["energy"], abs=1e-6)
    # a height given (here through the camera file) is kept
    cam = _camera_json(tmp_path / "cam.json")
    assert main(["run", str(img), "--camera", str(cam), "--out", str(tmp_path / "o2")]) == 0
    d2 = json.loads((tmp_path / "o2" / "mockup.json").read_text())
    assert d2["inference"]["eye_height"] == {"value": 1.8, "source": "given"}


@pytest.mark.parametrize("case", ["missing", "unreadable", "size", "fields", "solver", "config", "K"])
def test_bad_input_exit_2(tmp_path, capsys, case):
    img = _image(tmp_path / "a.png")
    cam = _camera_json(tmp_path / "cam.json")
    out = tmp_path / "out"
    argv = ["run", str(img), "--camera", str(cam), "--out", str(out)]
    expect = ""
    if case == "missing":
        argv[1] = str(tmp_path / "nope.png")
        expect = "nope.png"
    elif case == "unreadable":
        (tmp_path / "bad.png").write_text("not an image")
        argv[1] = str(tmp_path / "bad.png")
        expect = "bad.png"
    elif case == "size":
        _camera_json(cam, Camera.look(width=320, height=240))
        expect = "320x240"
    elif case == "fields":
        d = CAM.to_dict()
        del d["K"]
        cam.write_text(json.dumps(d))
        expect = "camera.K"
    elif case == "solver":
        argv += ["--solver", "nosuch"]
        expect = "nosuch"
    elif case == "config":
        (tmp_path / "c.json").write_text(json.dumps({"betta": 1}))
        argv += ["--config", str(tmp_path / "c.json")]
        expect = "betta"
    elif case == "K":
        (tmp_path / "K.txt").write_text("1 2\n3 4\n")
        argv = ["run", str(img), "--intrinsics", str(tmp_path / "K.txt"), "--out", str(out)]
        expect = "3x3"
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expect in err[0]
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]


def test_demo_writes_everything(tmp_path, monkeypatch, capsys):
    from seethrough_pgm.cli import demo
    from seethrough_pgm.keypoints import SimulatedDetector
    from seethrough_pgm.keypoints.detector import KeypointDetector
    from seethrough_pgm.synth.render import sample_image

    # the demo's own scene, seen by a SIMULATED detector (the shipped one is checked elsewhere)
    ann = sample_image(demo.DEMO_SEED, family=demo.DEMO_FAMILY).annotation
    sim = SimulatedDetector(seed=0)
    hm = sim.heatmaps(ann)

    class Det:
        sigma = sim.sigma

        def heatmaps(self, image):
            return hm

    monkeypatch.setattr(KeypointDetector, "load_default", classmethod(lambda cls, **kw: Det()))
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["ground_truth.json", "image.png", "mockup.json", "mockup.obj", "overlay.png",
                     "topview.png"]
    line = capsys.readouterr().out.strip()
    assert line.startswith("chairs found: ") and "in ground truth: " in line and "correct (LocAng): " in line
    found = int(line.split("chairs found: ")[1].split(",")[0])
    correct = int(line.split("correct (LocAng): ")[1].split(";")[0])
    assert found >= 1 and correct >= 1
    assert main(["demo", "--out", str(out), "--family", "nope"]) == 2
