"""No code runs from a file the project loads: every weights, checkpoint and bank path is read
with ``weights_only=True`` / ``allow_pickle=False``; a crafted pickle is refused with exit 2 and
one line, and its payload never runs."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from seethrough_pgm.cli import main


class Payload:
    """Unpickling this writes ``marker`` (what an attacker's ``__reduce__`` would do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


@pytest.fixture()
def marker(tmp_path):
    return tmp_path / "PAYLOAD_RAN"


def _torch_file(path, marker, **extra):
    # looks like a weights file: the payload sits where a state dict would
    torch.save({"config": {"x": 1}, "ema": Payload(marker), "model": Payload(marker),
                "opt": {}, "rng": {}, "torch_rng": torch.zeros(1), **extra}, path)
    return path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from seethrough_pgm.synth.dataset import write_dataset

    root = tmp_path_factory.mktemp("safe") / "data"
    write_dataset(root, 1, seed=5, size=(96, 72), split="test", progress=False)
    return root


def _refused(capsys, argv, marker, what=None):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    if what:
        assert what in err, err
    assert not marker.exists(), "the payload ran"
    return err


def test_payload_really_runs_under_plain_pickle(tmp_path, marker):
    # the test's own check: the payload is live, so the tests below mean something
    pickle.loads(pickle.dumps(Payload(marker)))
    assert marker.exists()


def test_evaluate_baseline_detector_weights(tmp_path, tiny, marker, capsys):
    f = _torch_file(tmp_path / "evil.pt", marker)
    _refused(capsys, ["evaluate", "--data", str(tiny), "--methods", "detector", "--out",
                      str(tmp_path / "r"), "--baseline-weights", f"detector={f}", "--quiet"],
             marker, "evil.pt")


def test_evaluate_exemplar_bank(tmp_path, tiny, marker, capsys):
    f = tmp_path / "bank.npz"
    np.savez(f, weights=np.array([Payload(marker)], dtype=object), bias=np.zeros(1))
    _refused(capsys, ["evaluate", "--data", str(tiny), "--methods", "exemplar", "--out",
                      str(tmp_path / "r"), "--baseline-weights", f"exemplar={f}", "--quiet"],
             marker, "bank.npz")


def test_evaluate_keypoint_weights(tmp_path, tiny, marker, capsys):
    f = _torch_file(tmp_path / "kp.pt", marker)
    _refused(capsys, ["evaluate", "--data", str(tiny), "--methods", "seethrough", "--out",
                      str(tmp_path / "r"), "--keypoints", str(f), "--quiet"], marker, "kp.pt")


def test_run_weights(tmp_path, tiny, marker, capsys):
    f = _torch_file(tmp_path / "w.pt", marker)
    img = next((tiny / "images").glob("*.png"))
    _refused(capsys, ["run", str(img), "--out", str(tmp_path / "o"), "--weights", str(f)],
             marker, "--weights")
    assert not (tmp_path / "o").exists()


def test_demo_and_tune_weights(tmp_path, tiny, marker, capsys):
    f = _torch_file(tmp_path / "w.pt", marker)
    _refused(capsys, ["demo", "--out", str(tmp_path / "d"), "--weights", str(f)], marker)
    import json
    import shutil

    val = tmp_path / "val"
    shutil.copytree(tiny, val)
    mf = json.loads((val / "manifest.json").read_text())
    (val / "manifest.json").write_text(json.dumps({**mf, "split": "val"}))
    _refused(capsys, ["tune", "--data", str(val), "--out", str(tmp_path / "c.json"),
                      "--keypoints", str(f)], marker)


def test_train_keypoints_init_and_resume(tmp_path, tiny, marker, capsys):
    f = _torch_file(tmp_path / "init.pt", marker)
    _refused(capsys, ["train-keypoints", "--data", str(tiny), "--out", str(tmp_path / "k.pt"),
                      "--init", str(f), "--epochs", "1"], marker, "--init")
    ck = _torch_file(tmp_path / "k.pt.ckpt", marker)
    _refused(capsys, ["train-keypoints", "--data", str(tiny), "--out", str(tmp_path / "k.pt"),
                      "--epochs", "1", "--no-progress", "--threads", "1"], marker, str(ck.name))


def test_train_detector_resume(tmp_path, tiny, marker, capsys):
    ck = _torch_file(tmp_path / "d.pt.ckpt", marker)
    _refused(capsys, ["train-detector", "--data", str(tiny), "--out", str(tmp_path / "d.pt"),
                      "--minutes", "0.1", "--no-progress"], marker, ck.name)


def test_loaders_refuse_directly(tmp_path, marker):
    from seethrough_pgm.baselines.detector import CenterNetDetector
    from seethrough_pgm.keypoints import KeypointDetector
    from seethrough_pgm.keypoints.train import load_checkpoint

    f = _torch_file(tmp_path / "x.pt", marker)
    for load in (KeypointDetector.load, CenterNetDetector.load, load_checkpoint):
        with pytest.raises(ValueError, match="x.pt"):
            load(f)
    assert not marker.exists()


def test_shipped_files_and_checkpoints_still_load(tmp_path):
    """The shipped weights load with weights_only=True, and a checkpoint of the old kind (numpy
    scalars in its history, the numpy RNG state) still loads."""
    from seethrough_pgm.baselines.detector import CenterNetDetector
    from seethrough_pgm.keypoints import KeypointDetector
    from seethrough_pgm.keypoints.train import load_checkpoint

    KeypointDetector.load_default()
    CenterNetDetector.load_default()
    m = torch.nn.Linear(2, 2)
    opt = torch.optim.AdamW(m.parameters())
    m(torch.ones(2)).sum().backward()
    opt.step()
    rng = np.random.default_rng(3)
    ck = tmp_path / "old.ckpt"
    torch.save({"model": m.state_dict(), "ema": m.state_dict(), "opt": opt.state_dict(),
                "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                "history": [{"loss": np.float64(0.5), "steps": np.int64(3)}],
                "best": {"score": np.float32(0.25)}}, ck)
    st = load_checkpoint(ck)
    assert st["history"][0]["loss"] == 0.5 and st["best"]["score"] == 0.25
    r2 = np.random.default_rng()
    r2.bit_generator.state = st["rng"]
    assert r2.random() == rng.random()
