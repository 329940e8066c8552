"""Study harness: per-run processes, resumable JSONL, summary, plots, CLI, Dask (if installed)."""

import json

import pytest

from seethrough_pgm.cli import main
from solvers.study import load_results, run_study


def test_study_resumes_and_summarises(tmp_path):
    out = tmp_path / "s"
    res = run_study("chairs", [20, 40], ["hybrid", "icm"], out=out, time_limit=5, workers=2, progress=False)
    recs = load_results(res["results"])
    assert len(recs) == 4 and res["ran"] == 4
    assert all(r["status"] in ("OPTIMAL", "FEASIBLE") for r in recs)
    assert {r["stop_reason"] for r in recs} <= {"completed", "converged", "iteration_limit"}
    rows = {(r["instance"], r["solver"]): r for r in res["rows"]}
    assert rows[("40", "hybrid")]["proven"] == "1/1"
    assert rows[("40", "hybrid")]["gap_energy"] == 0.0
    assert rows[("40", "icm")]["gap_energy"] >= 0.0
    assert (out / "summary.md").read_text().startswith("| family")
    assert (out / "anytime.png").stat().st_size > 1000 and (out / "profile.png").exists()
    again = run_study("chairs", [20, 40], ["hybrid", "icm"], out=out, time_limit=5, progress=False, plots=False)
    assert again["ran"] == 0 and again["skipped"] == 4
    assert len(load_results(res["results"])) == 4


def test_cli_bench_solvers(tmp_path, capsys):
    rc = main(["bench-solvers", "--family", "random", "--sizes", "8", "--solvers", "bruteforce",
               "--time-limit", "5", "--out", str(tmp_path), "--no-plots"])
    assert rc == 0
    assert "bruteforce" in capsys.readouterr().out
    rec = json.loads((tmp_path / "results.jsonl").read_text().splitlines()[0])
    assert rec["status"] == "OPTIMAL" and "peak_memory_mb" in rec


def test_cli_bad_input(tmp_path, capsys):
    assert main(["bench-solvers", "--family", "chairs", "--solvers", "nosuch", "--out", str(tmp_path)]) == 2
    assert "nosuch" in capsys.readouterr().err
    assert main(["bench-solvers", "--family", "uai:/does/not/exist", "--solvers", "icm", "--out", str(tmp_path)]) == 2


def test_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, distributed.Client(cl) as client:
        res = run_study("chairs", [15], ["hybrid", "qpbo"], out=tmp_path, time_limit=5, scheduler=client, progress=False, plots=False)
    assert res["ran"] == 2
    assert {r["solver"] for r in load_results(res["results"])} == {"hybrid", "qpbo"}


def test_unsupported_is_recorded_as_such():
    from solvers.study import Task, run_task

    rec = run_task(Task("chairs", "40", 0, "bruteforce", 0, 5.0, 0))
    assert rec["status"] is None and rec["error_kind"] == "unsupported"
    assert "labelings" in rec["error"]


def test_resume_key_has_time_limit_and_params_and_skips_truncated_lines(tmp_path):
    out = tmp_path / "s"
    a = run_study("random", [6], ["bruteforce"], out=out, time_limit=2, progress=False, plots=False)
    assert a["ran"] == 1
    # another time limit or other parameters: new runs, not resumed ones
    b = run_study("random", [6], ["bruteforce"], out=out, time_limit=3, progress=False, plots=False)
    assert b["ran"] == 1
    c = run_study("random", [6], ["bruteforce"], out=out, time_limit=3, progress=False, plots=False,
                  solver_params={"bruteforce": {"batch_size": 64}})
    assert c["ran"] == 1
    recs = load_results(out / "results.jsonl")
    assert len({r["key"] for r in recs}) == 3 and recs[-1]["params"] == {"batch_size": 64}
    # a study killed while writing leaves half a line: skipped with a warning, the rest stays
    with open(out / "results.jsonl", "a") as fh:
        fh.write('{"key": "random|6|0|bruteforce|0|tl=9.0|", "sta')
    with pytest.warns(UserWarning, match="unreadable record"):
        d = run_study("random", [6], ["bruteforce"], out=out, time_limit=9, progress=False, plots=False)
    assert d["ran"] == 1
    with pytest.warns(UserWarning, match="unreadable record"):
        assert len(load_results(out / "results.jsonl")) == 4
    with pytest.raises(ValueError, match="time_limit"):
        run_study("random", [6], ["bruteforce"], out=out, time_limit=float("nan"), progress=False)
    with pytest.raises(ValueError, match="batch_size"):
        run_study("random", [6], ["bruteforce"], out=out, time_limit=1, progress=False,
                  solver_params={"bruteforce": {"batch_size": -1}})


def test_cli_sizes_both_forms_and_bad_params(tmp_path, capsys):
    from seethrough_pgm.cli.bench_solvers import _ints

    assert _ints(["100", "300"], "--sizes") == _ints(["100,300"], "--sizes") == [100, 300]
    base = ["bench-solvers", "--family", "random", "--solvers", "bruteforce", "--out", str(tmp_path)]
    for bad in (["--sizes", "4,x"], ["--time-limit", "nan"], ["--time-limit", "-1"],
                ["--param", "bruteforce.batch_size=-3"], ["--param", "bruteforce.nope=1"],
                ["--param", "icm.max_iter=3"]):
        capsys.readouterr()
        assert main(base + bad) == 2, bad
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "Traceback" not in err, (bad, err)


def test_overrunning_run_is_killed_and_recorded(tmp_path, monkeypatch):
    import solvers.study as study

    # kill after 2 * 0.05 s: the run's own Python start-up already overruns that
    monkeypatch.setattr(study, "KILL_GRACE_S", 0.0)
    res = run_study("random", [6], ["bruteforce"], out=tmp_path, time_limit=0.05, progress=False,
                    plots=False)
    (rec,) = load_results(res["results"])
    assert rec["status"] is None and rec["error_kind"] == "killed" and "exitcode" in rec
    assert res["rows"][0]["status"] == "error:killed"


def test_parse_variant():
    from solvers.study import parse_variant

    assert parse_variant("cpsat:num_workers=8") == ("cpsat", {"num_workers": 8})
    assert parse_variant("hybrid:probe=false,resolution=0.5") == ("hybrid", {"probe": False, "resolution": 0.5})
    assert parse_variant("icm:start=zeros") == ("icm", {"start": "zeros"})
    with pytest.raises(ValueError, match="key=value"):
        parse_variant("icm:zeros")


def test_variants_families_and_times(tmp_path):
    from solvers.study import family_summary

    res = run_study("pedigree,potts", [9], ["hybrid", "hybrid:dual=false", "icm:start=zeros", "qpbo"],
                    out=tmp_path, time_limit=5, progress=False)
    recs = load_results(res["results"])
    assert {r["variant"] for r in recs} == {"hybrid", "hybrid:dual=false", "icm:start=zeros", "qpbo"}
    assert all("build_s" in r and "import_s" in r for r in recs if r.get("status"))
    rows = {(r["family"], r["solver"]): r for r in family_summary(recs)}
    assert rows[("potts", "hybrid")]["verified_pct"] == 100.0
    assert rows[("potts", "hybrid:dual=false")]["best_pct"] == 100.0
    assert "binary" in rows[("potts", "qpbo")]["left_out"]  # the refusal says why
    assert (tmp_path / "summary_families.md").read_text().startswith("| family")
    assert (tmp_path / "curves.png").stat().st_size > 1000 and (tmp_path / "profile.png").exists()


def test_time_to_best_reads_the_trace():
    from solvers.study import time_to_best

    r = {"trace": [[0.1, 10.0, None], [0.5, 5.0, 1.0], [2.0, 5.0, 5.0]], "energy": 5.0, "wall_time": 2.0}
    assert time_to_best(r, 5.0) == 0.5
    assert time_to_best({"trace": [], "energy": 5.0, "wall_time": 3.0}, 5.0) == 3.0
    assert time_to_best({"trace": [[1.0, 7.0, None]], "energy": 7.0}, 5.0) is None
