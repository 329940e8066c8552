"""The evaluation study: cache, resume, report, CLI; tiny data rendered here, simulated detector."""

from __future__ import annotations

import json

import numpy as np
import pytest

from seethrough_pgm.cli import main
from seethrough_pgm.evaluation.study import Study, evaluate_study, load_items


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from seethrough_pgm.synth.dataset import write_dataset

    root = tmp_path_factory.mktemp("ev") / "test"
    write_dataset(root, 3, seed=11, size=(160, 120), split="test", progress=False)
    return root


class TruthMethod:
    """A 'baseline' that returns the ground truth (finds its image by the camera)."""

    def __init__(self, root, drop_first: bool = False):
        from seethrough_pgm.schema import load_annotation

        self.scenes = {}
        for it in load_items(root, None, None):
            a = load_annotation(it.annotation)
            self.scenes[a.camera] = a.scene
        self.drop_first = drop_first

    def predict(self, image, camera):
        from seethrough_pgm.evaluation import SceneObjects
        from seethrough_pgm.mockup import MockupObject, SceneMockup
        from seethrough_pgm.schema import Scene

        scene = Scene(self.scenes[camera].of_class("chair"))
        so = SceneObjects.from_scene(scene)
        objs = [MockupObject("chair", o.pose, o.dims, o.model_id, 1.0, box=b)
                for o, b in zip(scene.objects, so.boxes, strict=True)]
        if self.drop_first:
            objs = objs[1:]
        return SceneMockup(tuple(objs), camera=camera)


def test_study_caches_resumes_and_reports(tiny, tmp_path):
    out = tmp_path / "rep"
    methods = ["seethrough", "no-pairwise", "detector"]
    st = Study(tiny, out, methods, detector="simulated", method_factory=lambda n: TruthMethod(tiny))
    status = st.run(progress=False)
    assert status == {m: {"done": 3, "failed": 0, "errors": {}} for m in methods}
    files = sorted(st.method_dir("seethrough").glob("0*.json"))
    assert st.method_dir("seethrough").parent == out / "cache" / "seethrough"
    assert len(files) == 3
    mtimes = [f.stat().st_mtime_ns for f in files]
    # resume: nothing is recomputed
    st2 = Study(tiny, out, methods, detector="simulated", method_factory=lambda n: TruthMethod(tiny))
    assert all(st2.run_item(it) == {} for it in load_items(tiny))
    assert [f.stat().st_mtime_ns for f in files] == mtimes
    # a different config gets its own cache folder: old predictions are never reused
    other = Study(tiny, out, methods, detector="simulated", method_factory=lambda n: TruthMethod(tiny),
                  config=st.config.replace(beta=st.config.beta * 2))
    assert other.method_dir("seethrough") != st.method_dir("seethrough")
    assert other.method_dir("detector") == st.method_dir("detector")
    ev = evaluate_study(tiny, out, methods)
    assert len(ev["stems"]) == 3
    m = ev["tables"]["detector"].measures()
    assert m["locang"]["f1"] == 1.0 and m["iou3d"]["recall"] == pytest.approx(1.0, abs=1e-4)
    assert m["n_truth"] == ev["tables"]["seethrough"].measures()["n_truth"] > 0
    from seethrough_pgm.evaluation.report import write_report

    doc = write_report(tiny, out, out, methods, gallery=2)
    for f in ("metrics.json", "table.md", "measures.png", "occlusion.png", "thresholds.png", "gallery.png"):
        assert (out / f).is_file(), f
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["info"]["n_images"] == 3
    assert saved["overall"]["detector"]["locang"]["f1"] == 1.0
    assert set(saved["by_bin"]["seethrough"]) == {"low", "medium", "heavy"}
    assert len(saved["sweeps"]["tau_j"]["detector"]) == len(saved["sweeps"]["tau_j"]["values"])
    assert doc["claims"]["best_f1_locang"]["holds"] is False  # the truth beats everything
    assert "| detector |" in (out / "table.md").read_text()


def test_failures_and_partial_methods(tiny, tmp_path):
    out = tmp_path / "rep"

    class Broken:
        def predict(self, image, camera):
            raise RuntimeError("boom\nsecond line")

    st = Study(tiny, out, ["exemplar"], detector="simulated", method_factory=lambda n: Broken())
    status = st.run(progress=False)
    assert status["exemplar"]["done"] == 0 and status["exemplar"]["failed"] == 3
    assert set(status["exemplar"]["errors"].values()) == {"RuntimeError: boom"}
    err = next(st.method_dir("exemplar").glob("*.error")).read_text()
    assert err == "RuntimeError: boom\n"
    ev = evaluate_study(tiny, out, ["exemplar"])
    # a failure is not "no detections": nothing is scored, the images are listed
    assert ev["stems"] == [] and len(ev["failed"]["exemplar"]) == 3
    assert ev["errors"]["exemplar"]["00000"] == "RuntimeError: boom"
    # a method missing one image: only the common images are scored
    st = Study(tiny, out, ["detector"], method_factory=lambda n: TruthMethod(tiny, drop_first=True),
               detector="simulated")
    st.run(limit=2, progress=False)
    ev = evaluate_study(tiny, out, ["detector"], dirs=st.dirs)
    assert len(ev["stems"]) == 2
    r = ev["tables"]["detector"].measures()["locang"]
    assert r["precision"] == 1.0 and r["recall"] < 1.0


class Flaky:
    """Fails on the images named in the class-level set (a transient fault), else the truth."""

    failing: set = set()

    def __init__(self, root):
        self._truth = TruthMethod(root)
        self._stems = {a.camera: it.stem for it in load_items(root, None, None)
                       for a in [__import__("seethrough_pgm.schema", fromlist=["x"]).load_annotation(it.annotation)]}

    def predict(self, image, camera):
        if self._stems[camera] in Flaky.failing:
            raise OSError("transient")
        return self._truth.predict(image, camera)


def test_failed_images_are_retried_on_resume(tiny, tmp_path):
    out = tmp_path / "rep"
    Flaky.failing = {"00001"}
    st = Study(tiny, out, ["exemplar"], detector="simulated", method_factory=lambda n: Flaky(tiny))
    s1 = st.run(progress=False)["exemplar"]
    assert s1["done"] == 2 and s1["errors"] == {"00001": "OSError: transient"}
    ev = evaluate_study(tiny, out, ["exemplar"])
    assert ev["stems"] == ["00000", "00002"] and ev["failed"]["exemplar"] == ["00001"]
    Flaky.failing = set()
    st = Study(tiny, out, ["exemplar"], detector="simulated", method_factory=lambda n: Flaky(tiny))
    assert st.run(progress=False)["exemplar"] == {"done": 3, "failed": 0, "errors": {}}
    assert not list(st.method_dir("exemplar").glob("*.error"))
    assert len(evaluate_study(tiny, out, ["exemplar"])["stems"]) == 3


def test_cache_is_keyed_by_dataset_content(tiny, tmp_path):
    import shutil

    from seethrough_pgm.evaluation.study import dataset_key
    from seethrough_pgm.synth.dataset import write_dataset

    copy = tmp_path / "copy"
    shutil.copytree(tiny, copy)
    assert dataset_key(copy) == dataset_key(tiny)  # content, not path
    other = tmp_path / "other"
    write_dataset(other, 3, seed=12, size=(160, 120), split="test", progress=False)
    assert dataset_key(other) != dataset_key(tiny)
    out = tmp_path / "rep"
    a = Study(tiny, out, ["detector"], detector="simulated", method_factory=lambda n: TruthMethod(tiny))
    a.run(progress=False)
    b = Study(copy, out, ["detector"], detector="simulated", method_factory=lambda n: TruthMethod(tiny))
    assert b.method_dir("detector") == a.method_dir("detector")
    c = Study(other, out, ["detector"], detector="simulated", method_factory=lambda n: TruthMethod(other))
    assert c.method_dir("detector") != a.method_dir("detector")
    assert c.status()["detector"]["done"] == 0
    # no manifest: the files' hash, which follows their bytes
    nm = tmp_path / "nomanifest"
    shutil.copytree(tiny, nm)
    (nm / "manifest.json").unlink()
    k = dataset_key(nm)
    assert "files" in k and k["held_out_family"] is None
    f = nm / "annotations" / "00000.json"
    f.write_text(f.read_text().replace('"seed"', '"seed" ', 1))
    assert dataset_key(nm) != k


def test_dataset_disagreeing_with_manifest_is_refused(tiny, tmp_path, capsys):
    import shutil

    from seethrough_pgm.synth.dataset import JOURNAL

    bad = tmp_path / "bad"
    shutil.copytree(tiny, bad)
    shutil.copy(bad / "annotations" / "00000.json", bad / "annotations" / "00009.json")
    shutil.copy(bad / "images" / "00000.png", bad / "images" / "00009.png")
    with pytest.raises(ValueError, match="disagrees with its manifest"):
        load_items(bad)
    assert main(["evaluate", "--data", str(bad), "--methods", "detector", "--out",
                 str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "00009.json is not in it" in err
    (bad / "annotations" / "00009.json").unlink()
    (bad / "annotations" / "00001.json").unlink()
    with pytest.raises(ValueError, match="00001.json is missing"):
        load_items(bad)
    inc = tmp_path / "inc"
    shutil.copytree(tiny, inc)
    (inc / JOURNAL).write_text("{}\n")
    with pytest.raises(ValueError, match="has not finished"):
        load_items(inc)


def test_cli_exit_code_reports_failures(tiny, tmp_path, capsys, monkeypatch):
    import seethrough_pgm.baselines as baselines

    Flaky.failing = {"00002"}
    monkeypatch.setattr(baselines, "make_method", lambda name: Flaky(tiny))
    out = tmp_path / "r"
    argv = ["evaluate", "--data", str(tiny), "--methods", "exemplar", "--out", str(out),
            "--gallery", "0", "--quiet"]
    assert main(argv) == 1
    cap = capsys.readouterr()
    assert "2 images; LocAng F1: exemplar 1.000" in cap.out
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and "1 image result(s) failed" in err[0] and "00002" in err[0]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["info"]["failed"]["exemplar"] == ["00002"] and doc["info"]["n_images"] == 2
    Flaky.failing = set()
    assert main(argv) == 0
    assert "3 images" in capsys.readouterr().out


def test_report_labels_rounds_seconds_and_held_out(tiny, tmp_path):
    import shutil

    from seethrough_pgm.evaluation.report import write_report
    from seethrough_pgm.schema import load_annotation

    data = tmp_path / "d"
    shutil.copytree(tiny, data)
    lay = load_annotation(data / "annotations" / "00000.json").scene.layout
    mf = json.loads((data / "manifest.json").read_text())
    (data / "manifest.json").write_text(json.dumps({**mf, "held_out_family": lay}))
    out = tmp_path / "rep"
    st = Study(data, out, ["single-iteration", "detector"], detector="simulated",
               method_factory=lambda n: TruthMethod(data))
    st.run(progress=False)
    # one round made unproven by hand: it must be counted
    p = st.cache_path("single-iteration", "00001")
    d = json.loads(p.read_text())
    assert d["inference"]["rounds"] and "status" in d["inference"]["rounds"][0]
    d["inference"]["rounds"][0]["status"] = "FEASIBLE"
    p.write_text(json.dumps(d))
    doc = write_report(data, out, out, st.methods, gallery=0, dirs=st.dirs)
    ur = doc["info"]["unproven_rounds"]
    assert ur["single-iteration"]["unproven"] == 1 and ur["single-iteration"]["images"] == 1
    assert ur["single-iteration"]["rounds"] >= 3 and ur["detector"] == {"rounds": 0, "unproven": 0, "images": 0}
    assert doc["info"]["held_out_family"] == lay
    n_lay = sum(load_annotation(a).scene.layout == lay for a in (data / "annotations").glob("*.json"))
    assert doc["info"]["images_per_family"]["held_out"] == n_lay
    sec = doc["info"]["seconds"]["detector"], doc["info"]["seconds_median"]["detector"]
    assert all(v is not None and v >= 0 for v in sec)
    md = (out / "table.md").read_text()
    assert "s/img mean | s/img median | unproven rounds" in md and f"held-out family ({lay})" in md
    assert "| 1 / " in md


def test_load_items_order_and_errors(tiny, tmp_path):
    a = [it.stem for it in load_items(tiny, order_seed=0)]
    assert sorted(a) == ["00000", "00001", "00002"]
    assert a == [it.stem for it in load_items(tiny, order_seed=0)]
    assert [it.stem for it in load_items(tiny, order_seed=None)] == ["00000", "00001", "00002"]
    assert len(load_items(tiny, limit=2)) == 2
    with pytest.raises(FileNotFoundError, match="annotations"):
        load_items(tmp_path)
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        Study(tiny, tmp_path / "x", ["nope"])


def test_cli_evaluate_bad_input(tiny, tmp_path, capsys):
    assert main(["evaluate", "--data", str(tiny), "--methods", "seethrough,magic", "--out",
                 str(tmp_path / "r")]) == 2
    assert "unknown method 'magic'" in capsys.readouterr().err
    assert main(["evaluate", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "r")]) == 2
    assert "--data" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_cli_evaluate_report_only(tiny, tmp_path, capsys, monkeypatch):
    import seethrough_pgm.baselines as baselines

    monkeypatch.setattr(baselines, "make_method", lambda name: TruthMethod(tiny))
    out = tmp_path / "r"
    Study(tiny, out, ["detector"], detector="simulated").run(progress=False)
    assert main(["evaluate", "--data", str(tiny), "--methods", "detector", "--out", str(out),
                 "--report-only", "--gallery", "0", "--quiet", "--detector", "simulated"]) == 0
    assert "3 images; LocAng F1: detector 1.000" in capsys.readouterr().out
    assert np.isclose(json.loads((out / "metrics.json").read_text())["overall"]["detector"]["loc"]["f1"], 1.0)


def test_tune_on_val_refuses_test(tiny, tmp_path):
    import shutil

    from seethrough_pgm.evaluation.tuning import check_split, tune

    with pytest.raises(ValueError, match="test split"):
        check_split(tiny)
    assert main(["tune", "--data", str(tiny), "--out", str(tmp_path / "c.json")]) == 2
    val = tmp_path / "val"
    shutil.copytree(tiny, val)
    mf = json.loads((val / "manifest.json").read_text())
    (val / "manifest.json").write_text(json.dumps({**mf, "split": "val"}))
    space = {"beta": ("log", 0.2, 2.0, None), "unary_bias": ("float", -0.5, 0.5, None)}
    res = tune(val, n_scenes=1, n_trials=2, seed=0, detector="simulated", space=space, progress=False)
    assert res["n_trials"] == 2 and res["scenes"] == ["00000"]
    from seethrough_pgm.config import InferenceConfig

    base = InferenceConfig()
    assert res["trials"][0]["params"] == pytest.approx({"beta": base.beta, "unary_bias": base.unary_bias})
    assert res["best_f1"] >= res["baseline_f1"] and set(res["best"]) == {"beta", "unary_bias"}


def test_shards_share_one_cache(tiny, tmp_path):
    out = tmp_path / "rep"

    def make(n):
        return TruthMethod(tiny)

    st = Study(tiny, out, ["detector"], detector="simulated", method_factory=make)
    assert st.run(progress=False, shard=(0, 2))["detector"]["done"] == 2
    assert st.run(progress=False, shard=(1, 2))["detector"] == {"done": 3, "failed": 0, "errors": {}}
    with pytest.raises(ValueError, match="shard"):
        st.run(progress=False, shard=(2, 2))


def test_stale_results_are_left_out(tiny, tmp_path):
    out = tmp_path / "rep"
    st = Study(tiny, out, ["single-iteration"], detector="simulated")
    st.run(limit=2, progress=False)
    files = sorted(st.method_dir("single-iteration").glob("0*.json"))
    d = json.loads(files[0].read_text())
    d["inference"]["config"]["beta"] = 123.0  # as if made by a run with another config
    files[0].write_text(json.dumps(d))
    ev = evaluate_study(tiny, out, ["single-iteration"])
    assert ev["stale"]["single-iteration"] == [files[0].stem] and len(ev["stems"]) == 1


def test_killed_writers_temporaries_are_removed(tiny, tmp_path):
    import os
    import socket

    out = tmp_path / "rep"
    st = Study(tiny, out, ["detector"], detector="simulated", method_factory=lambda n: TruthMethod(tiny))
    d = st.method_dir("detector")
    d.mkdir(parents=True)
    host = socket.gethostname()
    dead = d / f".00000.json.{host}.999999999.tmp"
    live = d / f".00001.json.{host}.{os.getppid()}.tmp"  # a live process, not ours
    other = d / ".00002.json.elsewhere.999999999.tmp"
    for f in (dead, live, other):
        f.write_text("{half")
    st.run(progress=False)
    assert not dead.exists() and live.exists() and other.exists()
    assert st.status()["detector"]["done"] == 3


def test_refitted_shipped_data_gets_a_new_cache(tiny, tmp_path, monkeypatch):
    import seethrough_pgm.evaluation.study as study

    a = Study(tiny, tmp_path, ["single-iteration"], detector="simulated").method_dir("single-iteration")
    monkeypatch.setattr(study, "shipped_data_digest", lambda: "refitted")
    b = Study(tiny, tmp_path, ["single-iteration"], detector="simulated").method_dir("single-iteration")
    assert a != b
