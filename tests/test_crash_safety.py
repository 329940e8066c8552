"""kill -9 midway through ``synth``, ``evaluate`` and ``run``, then the same command again: the
same records as an uninterrupted run, nothing duplicated, nothing stale (small data, real
subprocesses)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}


def _cli(*argv) -> list[str]:
    return [sys.executable, "-m", "seethrough_pgm.cli", *map(str, argv)]


def _run(*argv, check=True):
    p = subprocess.run(_cli(*argv), env=ENV, capture_output=True, text=True, timeout=600)
    if check:
        assert p.returncode == 0, p.stderr[-2000:]
    return p


def _kill_when(argv, ready, timeout=300.0) -> bool:
    """Start the command, SIGKILL it as soon as ``ready()``; True if it was killed midway."""
    proc = subprocess.Popen(_cli(*argv), env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    try:
        while proc.poll() is None and time.time() - t0 < timeout:
            if ready():
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                return True
            time.sleep(0.02)
        return False
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _digest(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


#: Few, cheap candidates: the tests are about files, not accuracy.
FAST = {"max_candidates": 30, "iterations": 2,
        "candidates": {"n_starts": 4, "init_iters": 10, "refine_iters": 5, "max_candidates": 30}}


@pytest.fixture(scope="module")
def fast(tmp_path_factory):
    p = tmp_path_factory.mktemp("cfg") / "fast.json"
    p.write_text(json.dumps(FAST))
    return p


def _strip_times(d):
    """A mockup without what may differ between runs: wall times."""
    if isinstance(d, dict):
        return {k: _strip_times(v) for k, v in d.items()
                if k not in ("timings", "seconds") and not k.startswith("time")}
    if isinstance(d, list):
        return [_strip_times(v) for v in d]
    return d


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    root = tmp_path_factory.mktemp("crash") / "data"
    _run("synth", "--n", 4, "--seed", 2, "--size", "96x72", "--split", "test", "--out", root, "--quiet")
    return root


def test_synth_killed_then_rerun(tmp_path):
    ref, out = tmp_path / "ref", tmp_path / "out"
    args = ("synth", "--n", 40, "--seed", 1, "--size", "96x72", "--quiet")
    _run(*args, "--out", ref)
    jn = out / ".synth-journal.jsonl"
    killed = _kill_when([*args, "--out", out],
                        lambda: jn.is_file() and len(jn.read_text().splitlines()) >= 4)
    assert killed, "synth finished before it could be killed"
    assert not (out / "manifest.json").exists()
    _run(*args, "--out", out)
    assert _digest(out) == _digest(ref)


def test_evaluate_killed_then_rerun(small, fast, tmp_path):
    ref, out = tmp_path / "ref", tmp_path / "out"
    args = ("evaluate", "--data", small, "--methods", "single-iteration",
            "--detector", "simulated", "--gallery", 0, "--quiet", "--config", fast)
    _run(*args, "--out", ref)
    killed = _kill_when([*args, "--out", out],
                        lambda: len(list((out / "cache").glob("*/*/0*.json"))) >= 1)
    assert killed, "evaluate finished before it could be killed"
    _run(*args, "--out", out)
    for m in ("single-iteration",):
        a = sorted((ref / "cache" / m).glob("*/*"))
        b = sorted((out / "cache" / m).glob("*/*"))
        assert [p.relative_to(ref) for p in a] == [p.relative_to(out) for p in b]  # nothing extra
        for pa, pb in zip(a, b, strict=True):
            if pa.suffix == ".json":
                assert _strip_times(json.loads(pa.read_text())) == _strip_times(json.loads(pb.read_text()))
    assert not list(out.rglob(".*.tmp*"))
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (ref, out))
    assert ma["overall"] == mb["overall"] and ma["by_bin"] == mb["by_bin"]


def test_run_killed_then_rerun(small, fast, tmp_path):
    ref, out = tmp_path / "ref", tmp_path / "out"
    images = small / "images"
    K = tmp_path / "K.txt"
    cam = json.loads((small / "annotations" / "00000.json").read_text())["camera"]
    np.savetxt(K, np.array(cam["K"]))
    args = ("run", images, "--intrinsics", K, "--pitch", 20, "--config", fast,
            "--method", "single-iteration")
    _run(*args, "--out", ref)
    # a staging folder of a run that died long ago must go too
    (out / ".00003.partial-999999999-x").mkdir(parents=True)
    killed = _kill_when([*args, "--out", out], lambda: len(list(out.glob("[0-9]*/mockup.json"))) >= 1)
    assert killed, "run finished before it could be killed"
    p = _run(*args, "--out", out)
    assert "done already" in p.stdout
    assert sorted(q.name for q in out.iterdir()) == sorted(q.name for q in ref.iterdir())  # no .partial-*
    for d in ref.iterdir():
        a = json.loads((d / "mockup.json").read_text())
        b = json.loads((out / d.name / "mockup.json").read_text())
        assert _strip_times(a) == _strip_times(b), d.name
        assert sorted(q.name for q in (out / d.name).iterdir()) == sorted(q.name for q in d.iterdir())
    # and once more: everything is current, nothing is redone
    p = _run(*args, "--out", out)
    assert p.stdout.count("done already") == len(list(ref.iterdir()))


def test_bench_solvers_killed_then_rerun(tmp_path):
    ref, out = tmp_path / "ref", tmp_path / "out"
    args = ("bench-solvers", "--family", "chairs", "--sizes", "20,40,60", "--solvers", "hybrid",
            "icm", "--repeats", 2, "--time-limit", 20, "--workers", 1, "--no-plots")
    _run(*args, "--out", ref)

    def lines():
        p = out / "results.jsonl"
        return len(p.read_text().splitlines()) if p.is_file() else 0

    killed = _kill_when([*args, "--out", out], lambda: lines() >= 3)
    assert killed, "bench-solvers finished before it could be killed"
    assert 3 <= lines() < 12
    _run(*args, "--out", out)

    def records(root):
        recs = [json.loads(line) for line in (root / "results.jsonl").read_text().splitlines()]
        return recs, {r["key"]: (r["status"], r["stop_reason"], round(r["energy"], 9)) for r in recs}

    ra, a = records(ref)
    rb, b = records(out)
    assert len(ra) == len(a) == 12 and len(rb) == len(b) == 12  # nothing duplicated, nothing lost
    assert a == b
