"""``run`` and ``evaluate`` on a loopback Dask cluster (processes, 2 workers, 1 thread each),
a worker killed midway: the same results as a local run."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed", reason="the 'distributed' extra is not installed")

from seethrough_pgm.cli import main  # noqa: E402

FAST = {"max_candidates": 30, "iterations": 2,
        "candidates": {"n_starts": 4, "init_iters": 10, "refine_iters": 5, "max_candidates": 30}}


@pytest.fixture(scope="module")
def cluster():
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=40) as c:
        yield c


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    from seethrough_pgm.synth.dataset import write_dataset

    root = tmp_path_factory.mktemp("dask")
    write_dataset(root / "data", 4, seed=2, size=(96, 72), split="test", progress=False)
    (root / "fast.json").write_text(json.dumps(FAST))
    return root


def _strip(d):
    if isinstance(d, dict):
        return {k: _strip(v) for k, v in d.items()
                if k not in ("timings", "seconds") and not k.startswith("time")}
    if isinstance(d, list):
        return [_strip(v) for v in d]
    return d


def _kill_a_busy_worker(cluster, ready, box):
    """Once ``ready()``, SIGKILL a worker that is running a task (the nanny restarts it)."""
    with distributed.Client(cluster.scheduler_address, timeout=30) as c:
        t0 = time.time()
        while time.time() - t0 < 300:
            if ready():
                busy = [w for w, ks in c.processing().items() if ks]
                if busy:
                    pid = c.run(os.getpid, workers=busy[:1])[busy[0]]
                    os.kill(pid, signal.SIGKILL)
                    box.append(pid)
                    return
            time.sleep(0.05)


def _with_kill(cluster, ready, fn):
    box: list = []
    th = threading.Thread(target=_kill_a_busy_worker, args=(cluster, ready, box), daemon=True)
    th.start()
    rc = fn()
    th.join(timeout=60)
    assert box, "no worker was killed midway"
    return rc


def test_evaluate_on_cluster_with_a_worker_killed(cluster, small, tmp_path, capsys):
    data, cfg = small / "data", small / "fast.json"
    args = ["evaluate", "--data", str(data), "--methods", "single-iteration", "--detector",
            "simulated", "--config", str(cfg), "--gallery", "0", "--quiet"]
    assert main(args + ["--out", str(tmp_path / "local")]) == 0
    out = tmp_path / "dask"
    rc = _with_kill(cluster, lambda: len(list((out / "cache").glob("*/*/0*.json"))) >= 1,
                    lambda: main(args + ["--out", str(out), "--scheduler", cluster.scheduler_address]))
    assert rc == 0, capsys.readouterr().err
    a = sorted((tmp_path / "local" / "cache").glob("*/*/*"))
    b = sorted(out.glob("cache/*/*/*"))  # hidden files too: no killed writer's temporary left
    assert [p.relative_to(tmp_path / "local") for p in a] == [p.relative_to(out) for p in b]
    for pa, pb in zip(a, b, strict=True):
        if pa.name != "method.json":
            assert _strip(json.loads(pa.read_text())) == _strip(json.loads(pb.read_text())), pa.name
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (tmp_path / "local", out))
    assert ma["overall"] == mb["overall"]


def test_run_on_cluster_with_a_worker_killed(cluster, small, tmp_path, capsys):
    data, cfg = small / "data", small / "fast.json"
    K = tmp_path / "K.txt"
    np.savetxt(K, np.array(json.loads((data / "annotations" / "00000.json").read_text())["camera"]["K"]))
    args = ["run", str(data / "images"), "--intrinsics", str(K), "--pitch", "20", "--config", str(cfg),
            "--method", "single-iteration"]
    assert main(args + ["--out", str(tmp_path / "local")]) == 0
    out = tmp_path / "dask"
    rc = _with_kill(cluster, lambda: len(list(out.glob("[0-9]*/mockup.json"))) >= 1,
                    lambda: main(args + ["--out", str(out), "--scheduler", cluster.scheduler_address]))
    assert rc == 0, capsys.readouterr().err
    local = sorted(p.name for p in (tmp_path / "local").iterdir())
    assert sorted(p.name for p in out.iterdir()) == local  # same layout, no .partial-* left
    for name in local:
        a = json.loads((tmp_path / "local" / name / "mockup.json").read_text())
        b = json.loads((out / name / "mockup.json").read_text())
        assert _strip(a) == _strip(b), name


def test_scheduler_errors_are_one_line(small, tmp_path, capsys, monkeypatch):
    import builtins

    data = small / "data"
    assert main(["evaluate", "--data", str(data), "--methods", "single-iteration", "--out",
                 str(tmp_path / "r"), "--scheduler", "not an address"]) == 2
    assert "--scheduler" in capsys.readouterr().err
    real = builtins.__import__

    def no_dask(name, *a, **k):
        if name == "distributed" or name.startswith("distributed."):
            raise ImportError("no module named distributed")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    assert main(["run", str(data / "images" / "00000.png"), "--out", str(tmp_path / "o"),
                 "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pip install 'seethrough-pgm[distributed]'" in err
