"""Tests for seethrough_pgm.synth.dataset and the synth / render commands."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from PIL import Image

from seethrough_pgm.cli import main
from seethrough_pgm.schema import load_annotation
from seethrough_pgm.synth import dataset
from seethrough_pgm.synth.dataset import SynthDataset, image_seed, write_dataset
from seethrough_pgm.synth.scenes import HELD_OUT_FAMILY, load_scene_database


def _digest(root):
    h = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return h


def test_all_exports():
    for name in dataset.__all__:
        assert hasattr(dataset, name)


def test_image_seeds_disjoint_across_splits():
    seeds = {s: {image_seed(0, s, i) for i in range(1000)} for s in ("train", "val", "test")}
    assert not (seeds["train"] & seeds["val"]) and not (seeds["train"] & seeds["test"])
    assert not (seeds["val"] & seeds["test"])
    assert image_seed(1, "train", 0) not in seeds["train"] | seeds["val"] | seeds["test"]
    with pytest.raises(ValueError, match="split"):
        image_seed(0, "holdout", 0)


def test_same_seed_same_bytes_and_files(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    m = write_dataset(a, 3, seed=5, size=(64, 48), split="train", progress=False)
    write_dataset(b, 3, seed=5, size=(64, 48), split="train", progress=False)
    assert _digest(a) == _digest(b)
    assert len(m["files"]) == 3 and m["generator_version"] == dataset.GENERATOR_VERSION
    assert HELD_OUT_FAMILY not in m["families"]
    ds = SynthDataset(a)
    assert len(ds) == 3
    img, ann = next(iter(ds))
    assert img.shape == (48, 64, 3)
    mask, depth = ds.mask(0), ds.depth(0)
    assert mask.max() <= len(ann.scene.objects)
    for o in ann.objects:
        assert (mask == o.index + 1).sum() == o.pixels
    assert depth.dtype == np.float32 and 0.5 < np.median(depth[depth > 0]) < 30
    assert (a / m["files"][0]["depth"]).is_file()


def test_test_split_is_stratified(tmp_path):
    m = write_dataset(tmp_path, 6, seed=2, size=(64, 48), split="test", bin_quota=3, progress=False)
    assert m["stratified"] and m["families"][-1] == HELD_OUT_FAMILY
    assert all(m["chairs_per_bin"][b] >= 3 for b in ("low", "medium", "heavy"))
    with pytest.raises(ValueError, match="held-out"):
        write_dataset(tmp_path / "x", 1, split="train", families=[HELD_OUT_FAMILY], progress=False)


def test_cli_synth_and_render(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["synth", "--n", "2", "--seed", "1", "--out", str(out), "--size", "64x48",
                 "--quiet", "--layouts", "dining", "stacks"]) == 0
    mf = json.loads((out / "manifest.json").read_text())
    assert set(mf["images_per_layout"]) <= {"dining", "stacks"}
    ann = out / mf["files"][0]["annotation"]
    png = tmp_path / "r.png"
    assert main(["render", str(ann), str(ann), "--out", str(png), "--plain",
                 "--annotation", str(tmp_path / "r.json")]) == 0
    assert png.is_file()
    a = load_annotation(tmp_path / "r.json")
    assert a.scene == load_annotation(ann).scene
    # Without --seed the annotation's render_seed re-renders the dataset image.
    again = tmp_path / "again.png"
    assert main(["render", str(ann), str(ann), "--out", str(again)]) == 0
    a_img = np.asarray(Image.open(again), float)
    d_img = np.asarray(Image.open(out / mf["files"][0]["image"]), float)
    assert np.abs(a_img - d_img).mean() < 1.0
    # A mockup (scene + scores) renders as it is.
    from seethrough_pgm.schema import Mockup, save_json

    sc = load_annotation(ann).scene
    save_json(Mockup.from_scene(sc, np.linspace(0.1, 0.9, len(sc.objects))), tmp_path / "m.json")
    assert main(["render", str(tmp_path / "m.json"), str(ann), "--out", str(tmp_path / "m.png"),
                 "--plain", "--mask", str(tmp_path / "mask.png")]) == 0
    mask = np.asarray(Image.open(tmp_path / "mask.png"))
    assert mask.max() <= len(sc.objects) and mask.max() > 0
    # Bad input: exit code 2 and one line naming the problem.
    assert main(["synth", "--n", "1", "--out", str(out), "--size", "64by48"]) == 2
    assert main(["synth", "--n", "1", "--out", str(out), "--layouts", "banquet"]) == 2
    bad = tmp_path / "bad.json"
    d = json.loads(ann.read_text())["scene"]
    d["objects"][0]["pose"]["theta"] = "north"
    bad.write_text(json.dumps(d))
    assert main(["render", str(bad), str(ann), "--out", str(png)]) == 2
    err = capsys.readouterr().err
    assert "scene.objects[0].pose.theta" in err
    assert "--size" in err and "banquet" in err


def test_layouts_only(tmp_path):
    assert main(["synth", "--n", "25", "--seed", "3", "--out", str(tmp_path), "--layouts-only",
                 "--quiet"]) == 0
    scenes = load_scene_database(tmp_path / "scenes.jsonl")
    assert len(scenes) == 25 and HELD_OUT_FAMILY not in {s.layout for s in scenes}


def _interrupted(monkeypatch, after: int):
    """Make ``sample_image`` die (as a kill would) on its call number ``after + 1``."""
    real = dataset.sample_image
    calls = {"n": 0}

    def dying(*a, **k):
        calls["n"] += 1
        if calls["n"] > after:
            raise KeyboardInterrupt("killed")
        return real(*a, **k)

    monkeypatch.setattr(dataset, "sample_image", dying)
    return real


def test_resume_after_interruption_gives_the_same_bytes(tmp_path, monkeypatch):
    ref = tmp_path / "ref"
    write_dataset(ref, 5, seed=4, size=(96, 72), split="test", progress=False)
    out = tmp_path / "out"
    real = _interrupted(monkeypatch, 3)
    with pytest.raises(KeyboardInterrupt):
        write_dataset(out, 5, seed=4, size=(96, 72), split="test", progress=False)
    assert not (out / "manifest.json").exists() and (out / dataset.JOURNAL).is_file()
    # as a kill mid-image leaves it: a torn journal line and an unrecorded image
    jn = out / dataset.JOURNAL
    jn.write_text(jn.read_text() + '{"annotation": "annotations/000')
    n_done = len(jn.read_text().splitlines()) - 2
    (out / "images" / f"{n_done:05d}.png").write_bytes(b"half a png")
    (out / "images" / ".00009.png.tmp-x.png").write_bytes(b"temp")
    monkeypatch.setattr(dataset, "sample_image", real)
    m = write_dataset(out, 5, seed=4, size=(96, 72), split="test", progress=False)
    assert m["n"] == 5 and not jn.exists()
    assert _digest(out) == _digest(ref)


def test_other_arguments_replace_what_synth_wrote(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["synth", "--n", "6", "--seed", "1", "--size", "96x72", "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["synth", "--n", "2", "--seed", "1", "--size", "96x72", "--out", str(out), "--quiet"]) == 0
    assert "replacing the dataset written there before (n=6" in capsys.readouterr().out
    ref = tmp_path / "ref"
    write_dataset(ref, 2, seed=1, size=(96, 72), progress=False)
    assert _digest(out) == _digest(ref)
    assert len(list((out / "images").iterdir())) == 2
    # same arguments again: complete already, nothing rewritten
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    write_dataset(out, 2, seed=1, size=(96, 72), progress=False)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == before


def test_folder_with_foreign_dataset_files_is_refused(tmp_path, capsys):
    out = tmp_path / "d"
    (out / "images").mkdir(parents=True)
    (out / "images" / "00000.png").write_bytes(b"someone else's")
    assert main(["synth", "--n", "1", "--size", "96x72", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no manifest" in err
    assert (out / "images" / "00000.png").read_bytes() == b"someone else's"
