"""``seethrough synth --scenes DIR``: your own scenes (the documented schema) rendered into a dataset
that has what a generated one has, and that ``seethrough evaluate`` scores."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from seethrough_pgm.cli import main
from seethrough_pgm.synth.dataset import SynthDataset, load_scenes, scene_pairs, write_scenes
from seethrough_pgm.world.schema import SchemaError, save_json

SIZE = "96x72"


@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gen") / "data"
    assert main(["synth", "--n", "3", "--seed", "4", "--size", SIZE, "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def scenes(generated, tmp_path_factory) -> Path:
    """The generated dataset's scenes and cameras, written through the schema's to-JSON functions."""
    d = tmp_path_factory.mktemp("scenes")
    ds = SynthDataset(generated)
    for i in range(len(ds)):
        a = ds.annotation(i)
        save_json(a.scene, d / f"{i:05d}.scene.json")
        save_json(a.camera.to_dict(), d / f"{i:05d}.camera.json")
    return d


@pytest.fixture(scope="module")
def rendered(scenes, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("own") / "data"
    assert main(["synth", "--scenes", str(scenes), "--seed", "4", "--out", str(out), "--quiet"]) == 0
    return out


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def test_same_files_and_format_as_generated(generated, rendered):
    assert _files(rendered) == _files(generated)
    mg = json.loads((generated / "manifest.json").read_text())
    mo = json.loads((rendered / "manifest.json").read_text())
    assert set(mg) <= set(mo) and set(mo) - set(mg) == {"scenes", "scenes_sha256"}
    assert mo["schema"] == "seethrough.dataset" and mo["n"] == 3 and mo["size"] == [96, 72]
    assert mo["scenes"]["names"] == ["00000", "00001", "00002"]
    assert [f["scene"] for f in mo["files"]] == mo["scenes"]["names"]
    for fg, fo in zip(mg["files"], mo["files"], strict=True):
        assert {k: v for k, v in fo.items() if k != "scene"} == fg  # seeds, layouts, chair counts
    ds = SynthDataset(rendered)
    for i in range(len(ds)):
        assert ds.image(i).shape == (72, 96, 3) and ds.image(i).dtype == np.uint8
        assert ds.depth(i).dtype == np.float32 and ds.mask(i).dtype == np.int32
        with Image.open(rendered / ds.files[i]["depth"]) as im:
            assert im.mode.startswith("I;16")
        assert ds.annotation(i).camera.size == (96, 72)


def test_same_writer_same_bytes(generated, rendered):
    """Same scene, camera and seed: the generated dataset's bytes (the image only differs where
    the generator dropped an object out of view before it wrote the scene)."""
    for sub in ("annotations", "depth", "masks"):
        for f in sorted((generated / sub).iterdir()):
            assert (rendered / sub / f.name).read_bytes() == f.read_bytes(), f"{sub}/{f.name}"
    for name in ("00000.png", "00001.png"):  # nothing out of view in these two
        assert (rendered / "images" / name).read_bytes() == (generated / "images" / name).read_bytes()


def test_rerun_keeps_the_dataset(scenes, rendered, capsys):
    before = {f: (rendered / f).read_bytes() for f in _files(rendered)}
    assert main(["synth", "--scenes", str(scenes), "--seed", "4", "--out", str(rendered), "--quiet"]) == 0
    assert {f: (rendered / f).read_bytes() for f in _files(rendered)} == before


def test_evaluate_scores_it(rendered, tmp_path):
    rep = tmp_path / "report"
    assert main(["evaluate", "--data", str(rendered), "--methods", "seethrough", "--detector",
                 "simulated", "--limit", "2", "--gallery", "0", "--out", str(rep), "--quiet"]) == 0
    metrics = json.loads((rep / "metrics.json").read_text())
    assert metrics["info"]["n_images"] == 2 and not metrics["info"]["failed"]["seethrough"]
    ov = metrics["overall"]["seethrough"]
    assert ov["n_truth"] > 0 and 0.0 <= ov["locang"]["f1"] <= 1.0


def test_size_resizes_every_camera(scenes, tmp_path):
    m = write_scenes(tmp_path / "d", scenes, size=(64, 48), progress=False)
    assert m["size"] == [64, 48]
    assert SynthDataset(tmp_path / "d").image(0).shape == (48, 64, 3)


def _bad(tmp_path: Path, scenes: Path) -> Path:
    d = tmp_path / "bad"
    d.mkdir()
    for f in scenes.glob("00000.*"):
        (d / f.name).write_bytes(f.read_bytes())
    return d


@pytest.mark.parametrize("case", ["no_camera", "no_scene", "bad_json", "bad_value", "bad_model",
                                  "empty", "not_a_folder"])
def test_bad_input_is_named(case, scenes, tmp_path, capsys):
    d = _bad(tmp_path, scenes)
    sc, cam = d / "00000.scene.json", d / "00000.camera.json"
    want = str(sc)
    if case == "no_camera":
        cam.unlink()
        want, detail = str(sc), "00000.camera.json"
    elif case == "no_scene":
        sc.unlink()
        want, detail = str(cam), "00000.scene.json"
    elif case == "bad_json":
        sc.write_text('{"schema": "seethrough.scene", "objects": [')
        detail = "invalid JSON"
    elif case == "bad_value":
        doc = json.loads(sc.read_text())
        doc["objects"][0]["pose"]["x"] = "left"
        sc.write_text(json.dumps(doc))
        detail = "scene.objects[0].pose.x"
    elif case == "bad_model":
        doc = json.loads(sc.read_text())
        doc["objects"][0]["model_id"] = "chair/bogus/1"
        sc.write_text(json.dumps(doc))
        detail = "objects[0].model_id"
    elif case == "empty":
        sc.unlink()
        cam.unlink()
        want, detail = str(d), "no scenes"
    else:
        d = d / "nothere"
        want, detail = str(d), "not a folder"
    out = tmp_path / "out"
    assert main(["synth", "--scenes", str(d), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--scenes" in err and want in err and detail in err, err
    assert not out.exists()  # nothing written
    with pytest.raises(ValueError):
        load_scenes(d)


def test_bad_json_is_a_schema_error(scenes, tmp_path):
    d = _bad(tmp_path, scenes)
    (d / "00000.camera.json").write_text("[1, 2")
    with pytest.raises(SchemaError, match="00000.camera.json"):
        load_scenes(d)
    assert [n for n, _, _ in scene_pairs(scenes)] == ["00000", "00001", "00002"]


@pytest.mark.parametrize("flag", [["--n", "2"], ["--split", "test"], ["--layouts", "dining"],
                                  ["--generator", "synth-2"], ["--layouts-only"], ["--no-stratify"],
                                  ["--bin-quota", "3"]])
def test_generated_data_flags_are_refused(flag, scenes, tmp_path, capsys):
    assert main(["synth", "--scenes", str(scenes), "--out", str(tmp_path / "o"), *flag]) == 2
    assert f"{flag[0]}: not with --scenes" in capsys.readouterr().err


def test_n_is_required_without_scenes(tmp_path, capsys):
    assert main(["synth", "--out", str(tmp_path / "o")]) == 2
    assert "--n" in capsys.readouterr().err
