"""Solver comparison studies: instances x solvers x repeats, each run in its own process.

:func:`run_study` (and ``seethrough bench-solvers``) runs every (instance, solver, repeat) in a
fresh Python process with a time limit (passed to the solver, and enforced by killing the
process at ``2 * time_limit + 30 s``) and a memory limit (``RLIMIT_AS``, set in the run's
process only, never in the caller or a Dask worker), appends one JSON line per run to
``results.jsonl`` (runs already there are skipped, so a study resumes; the key holds the
instance, solver, repeat, time limit and solver parameters), then writes ``summary.md`` /
``summary.csv`` and the plots ``anytime.png`` and ``profile.png``.

A record is a result (``status`` in :class:`solvers.Status`, ``stop_reason``, energy, bound,
trace) or an error record (``status`` null, ``error`` the message, ``error_kind`` one of
``unsupported``, ``exception``, ``memory_limit``, ``crashed``, ``killed``, and ``exitcode``
where the process died). Run processes die with the study's process (``PR_SET_PDEATHSIG`` on
Linux, and killed in a ``finally``), and a truncated line (a study killed while writing) is
skipped with a warning.

Families: ``chairs``, ``random`` (:mod:`solvers.families`), ``uai:DIR`` (every ``*.uai`` file
in DIR, sizes ignored), ``scenes:DIR`` (factor graphs dumped by the inference pipeline: every
``*.uai`` under DIR). Runs on a local process pool by default; with ``scheduler="tcp://..."``
on a Dask distributed cluster (optional extra ``seethrough-pgm[distributed]``).
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .base import UnsupportedGraph

__all__ = [
    "Task",
    "instances",
    "load_results",
    "plot_study",
    "run_isolated",
    "run_study",
    "run_task",
    "summarize",
]

RESULTS = "results.jsonl"

#: A run's process is killed at ``2 * time_limit + KILL_GRACE_S`` seconds (start-up, imports,
#: the instance build and a solver overrunning its limit all fit before that).
KILL_GRACE_S = 30.0


@dataclass(frozen=True)
class Task:
    """One run: instance (family, size or file, seed), solver, repeat."""

    family: str
    instance: str  # size as text, or a file path
    seed: int
    solver: str
    repeat: int
    time_limit: float
    memory_mb: int
    params: str = ""  # the solver's extra parameters as sorted JSON ("" for none)

    @property
    def key(self) -> str:
        # the time limit and the parameters are part of the key: a rerun with another limit or
        # other parameters is another run, never a resumed one
        return (
            f"{self.family}|{self.instance}|{self.seed}|{self.solver}|{self.repeat}"
            f"|tl={self.time_limit!r}|{self.params}"
        )

    def solver_params(self) -> dict:
        return json.loads(self.params) if self.params else {}


def instances(family: str, sizes: Sequence[int], seeds: Sequence[int]) -> list[tuple[str, str, int]]:
    """``(family, instance, seed)`` triples for a family spec."""
    if family.startswith(("uai:", "scenes:")):
        kind, d = family.split(":", 1)
        root = Path(d)
        if not root.is_dir():
            raise FileNotFoundError(f"{kind}: directory {d} does not exist")
        files = sorted(root.rglob("*.uai")) if kind == "scenes" else sorted(root.glob("*.uai"))
        if not files:
            raise FileNotFoundError(f"{kind}: no .uai files in {d}")
        return [(kind, str(f), 0) for f in files]
    from .families import FAMILIES

    if family not in FAMILIES:
        raise KeyError(f"unknown family {family!r}; known: {sorted(FAMILIES)}, uai:DIR, scenes:DIR")
    return [(family, str(int(s)), int(seed)) for s in sizes for seed in seeds]


def _build(family: str, instance: str, seed: int):
    if family in ("uai", "scenes"):
        from factors.uai import read_uai

        return read_uai(instance)
    from .families import make

    return make(family, int(instance), seed)


def run_task(task: Task) -> dict:
    """Run one task in this process and return its JSON record (what a run's own process
    does; the memory limit is set on that process by :func:`run_isolated` / the local pool,
    not here, so calling this in-process limits nothing)."""
    import resource

    rec = _head(task)
    try:
        from . import get

        g = _build(task.family, task.instance, task.seed).compile()
        rec["n"] = int(g.n_variables)
        cls = get(task.solver)
        params = task.solver_params()
        if "time_limit" in cls.param_names():
            params["time_limit"] = task.time_limit
        t0 = time.perf_counter()
        r = cls(**params).solve(g)
        rec.update(
            wall_time=time.perf_counter() - t0,
            energy=_num(r.energy),
            bound=_num(r.bound),
            status=r.status.value,
            stop_reason=r.stop_reason.value,
            trace=[[p.time, _num(p.energy), _num(p.bound)] for p in r.trace],
        )
    except MemoryError:
        rec.update(status=None, error="MemoryError", error_kind="memory_limit")
    except UnsupportedGraph as exc:  # the solver's documented refusal, not a failure
        rec.update(status=None, error=str(exc)[:500], error_kind="unsupported")
    except Exception as exc:  # recorded, the study goes on
        rec.update(status=None, error=f"{type(exc).__name__}: {exc}"[:500], error_kind="exception")
    rec["peak_memory_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return rec


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else ("inf" if x > 0 else "-inf")


def _head(t: Task) -> dict:
    rec = {"key": t.key, "family": t.family, "instance": t.instance, "seed": t.seed,
           "solver": t.solver, "repeat": t.repeat, "time_limit": t.time_limit}
    if t.params:
        rec["params"] = t.solver_params()
    return rec


def _child_setup(memory_mb: int):
    """``preexec_fn`` of a run's process: die with the parent, and the address-space limit
    (set here, in the run's own process, never in the caller or a Dask worker)."""

    def setup() -> None:  # pragma: no cover - runs in the child before exec
        from .child import die_with_parent

        die_with_parent()
        if memory_mb:
            import resource

            lim = int(memory_mb) * 2**20
            try:
                resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
            except (ValueError, OSError):
                pass

    return setup


class _Proc:
    """One run in its own Python process: the task as JSON in, the record as a file out."""

    def __init__(self, task: Task, tmp: str) -> None:
        self.task = task
        fd, self.out = tempfile.mkstemp(suffix=".json", dir=tmp)
        os.close(fd)
        self.err = self.out + ".err"
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([p for p in sys.path if p] + [env.get("PYTHONPATH", "")])
        spec = json.dumps(task.__dict__)
        with open(self.err, "wb") as errf:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "solvers.study", "--run-task", spec, self.out],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=errf, env=env,
                preexec_fn=_child_setup(task.memory_mb), close_fds=True,
            )
        self.t0 = time.monotonic()

    @property
    def limit(self) -> float:
        return 2.0 * self.task.time_limit + KILL_GRACE_S

    def overdue(self) -> bool:
        return time.monotonic() - self.t0 > self.limit

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()

    def record(self) -> dict:
        """The run's record (call once the process has ended or been killed)."""
        code = self.proc.returncode
        try:
            text = Path(self.out).read_text()
            rec = json.loads(text) if text.strip() else None
        except (OSError, ValueError):
            rec = None
        tail = ""
        try:
            tail = Path(self.err).read_text(errors="replace").strip().splitlines()[-1:][0][:300]
        except (OSError, IndexError):
            pass
        for f in (self.out, self.err):
            try:
                os.unlink(f)
            except OSError:
                pass
        if rec is not None:
            return rec
        if self.killed:
            return _failed(self.task, "killed", code, f"killed after {self.limit:.0f} s")
        if "MemoryError" in tail or code in (-9, 137):
            return _failed(self.task, "memory_limit", code, tail or "killed (memory)")
        return _failed(self.task, "crashed", code, tail or f"exit code {code}")

    killed = False


def run_isolated(task: Task) -> dict:
    """Run ``task`` in its own process (limits there), wait, kill it when overdue; the record.

    What a Dask worker runs, so the worker process itself gets no memory limit and an
    overrunning run is killed, not left to hold the worker.
    """
    with tempfile.TemporaryDirectory(prefix="study-") as tmp:
        p = _Proc(task, tmp)
        try:
            try:
                p.proc.wait(timeout=p.limit)
            except subprocess.TimeoutExpired:
                p.killed = True
        finally:
            p.kill()
        return p.record()


def _local(tasks: list[Task], workers: int, sink, progress: bool) -> None:
    pending = list(tasks)
    running: list[_Proc] = []
    bar = _bar(len(tasks), progress)
    with tempfile.TemporaryDirectory(prefix="study-") as tmp:
        try:
            while pending or running:
                while pending and len(running) < workers:
                    running.append(_Proc(pending.pop(0), tmp))
                time.sleep(0.02)
                still = []
                for p in running:
                    if p.proc.poll() is not None:
                        sink(p.record())
                        bar.update(1)
                    elif p.overdue():
                        p.killed = True
                        p.kill()
                        sink(p.record())
                        bar.update(1)
                    else:
                        still.append(p)
                running = still
        finally:  # interrupted: no run outlives the study
            for p in running:
                p.kill()
    bar.close()


def _dask(tasks: list[Task], scheduler, sink, progress: bool) -> None:
    from dask.distributed import Client, as_completed

    client = scheduler if hasattr(scheduler, "submit") else Client(scheduler)
    futs = [client.submit(run_isolated, t, pure=False) for t in tasks]
    bar = _bar(len(tasks), progress)
    for f in as_completed(futs):
        sink(f.result())
        bar.update(1)
    bar.close()


def _bar(total: int, progress: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc="runs", disable=not progress)


def _failed(t: Task, kind: str, code, message: str) -> dict:
    rec = _head(t)
    rec.update(status=None, error=message, error_kind=kind, exitcode=code)
    return rec


def run_study(
    family: str,
    sizes: Sequence[int],
    solvers: Sequence[str],
    *,
    out: str | os.PathLike,
    time_limit: float = 10.0,
    repeats: int = 1,
    seeds: Sequence[int] = (0,),
    solver_params: Mapping[str, Mapping] | None = None,
    memory_mb: int = 4096,
    workers: int = 1,
    scheduler=None,
    progress: bool = True,
    plots: bool = True,
) -> dict:
    """Run a study and write its results, summary and plots under ``out``.

    Parameters
    ----------
    family : str
        ``chairs``, ``random``, ``uai:DIR`` or ``scenes:DIR``.
    sizes : sequence of int
        Instance sizes (ignored for file families).
    solvers : sequence of str
        Registered solver names.
    out : path
        Output folder (created).
    time_limit : float
        Seconds per run (given to solvers that take ``time_limit``).
    repeats : int
        Runs per (instance, solver).
    seeds : sequence of int
        Instance seeds.
    solver_params : mapping, optional
        ``{solver name: {parameter: value}}`` (JSON-serialisable values), validated here; part
        of each run's key.
    memory_mb : int
        Address-space limit per run (0: none).
    workers : int
        Concurrent processes (local pool).
    scheduler : str or dask Client, optional
        Run on a Dask distributed cluster instead.

    Returns
    -------
    dict
        ``{"results": path, "summary_md": path, "summary_csv": path, "rows": [...]}``.
    """
    from . import registered

    unknown = [s for s in solvers if s not in registered()]
    if unknown:
        raise KeyError(f"unknown solver(s) {unknown}; registered: {registered()}")
    if not (isinstance(time_limit, (int, float)) and np.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit must be a finite number of seconds > 0, got {time_limit!r}")
    from . import get

    sp = {k: dict(v) for k, v in (solver_params or {}).items()}
    for name, ps in sp.items():
        if name not in solvers:
            raise KeyError(f"solver_params for {name!r}, which is not among the solvers {list(solvers)}")
        get(name)(**ps).validate_params()  # a bad value fails here, not in every run
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / RESULTS
    done = {r["key"] for r in load_results(path)}
    pjson = {s: (json.dumps(sp[s], sort_keys=True) if sp.get(s) else "") for s in solvers}
    tasks = [
        Task(f, inst, seed, s, rep, float(time_limit), int(memory_mb), pjson[s])
        for f, inst, seed in instances(family, sizes, seeds)
        for s in solvers
        for rep in range(repeats)
    ]
    todo = [t for t in tasks if t.key not in done]
    fh = open(path, "a")
    if path.stat().st_size:
        with open(path, "rb") as rb:
            rb.seek(-1, os.SEEK_END)
            if rb.read(1) != b"\n":
                fh.write("\n")  # a truncated last line stays alone on its line (and skipped)

    def sink(rec):
        fh.write(json.dumps(rec) + "\n")
        fh.flush()

    try:
        if todo:
            if scheduler is not None:
                _dask(todo, scheduler, sink, progress)
            else:
                _local(todo, max(1, int(workers)), sink, progress)
    finally:
        fh.close()
    keys = {t.key for t in tasks}
    recs = [r for r in load_results(path) if r["key"] in keys]
    rows = summarize(recs)
    md, cs = out / "summary.md", out / "summary.csv"
    write_summary(rows, md, cs)
    res = {"results": str(path), "summary_md": str(md), "summary_csv": str(cs), "rows": rows,
           "skipped": len(tasks) - len(todo), "ran": len(todo)}
    if plots:
        res.update(plot_study(recs, out))
    return res


def load_results(path) -> list[dict]:
    """Records of a ``results.jsonl`` (missing file: empty)."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for i, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        try:
            rec = json.loads(line)
        except ValueError:
            warnings.warn(f"{path}:{i}: unreadable record skipped (truncated line?)", stacklevel=2)
            continue
        if isinstance(rec, dict) and "key" in rec:
            out.append(rec)
        else:
            warnings.warn(f"{path}:{i}: not a run record, skipped", stacklevel=2)
    return out


def _f(x):
    if x is None:
        return None
    if isinstance(x, str):
        return float(x)
    return float(x)


def _references(recs: list[dict]):
    best_e, best_b = {}, {}
    for r in recs:
        inst = (r["family"], r["instance"], r["seed"])
        e, b = _f(r.get("energy")), _f(r.get("bound"))
        if e is not None and np.isfinite(e):
            best_e[inst] = min(best_e.get(inst, np.inf), e)
        if b is not None and np.isfinite(b):
            best_b[inst] = max(best_b.get(inst, -np.inf), b)
    return best_e, best_b


def summarize(recs: list[dict]) -> list[dict]:
    """One row per (family, instance, solver): median time, median energy, gaps, proven, memory.

    ``gap_energy`` = (energy - best known energy) / |best known|; ``gap_bound`` = (energy -
    best bound) / |best known|, both medians over repeats and seeds.
    """
    best_e, best_b = _references(recs)
    groups: dict = {}
    for r in recs:
        groups.setdefault((r["family"], r["instance"], r["solver"]), []).append(r)
    rows = []
    for (fam, inst, solver), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], _sortkey(kv[0][1]), kv[0][2])):
        times = [r["wall_time"] for r in rs if "wall_time" in r]
        es = [_f(r.get("energy")) for r in rs if r.get("energy") is not None]
        ge, gb = [], []
        for r in rs:
            e = _f(r.get("energy"))
            ik = (r["family"], r["instance"], r["seed"])
            if e is None or not np.isfinite(e) or ik not in best_e:
                continue
            den = max(abs(best_e[ik]), 1e-12)
            ge.append((e - best_e[ik]) / den)
            if ik in best_b:
                gb.append((e - best_b[ik]) / den)
        rows.append({
            "family": fam, "instance": inst, "solver": solver, "runs": len(rs),
            "median_time": float(np.median(times)) if times else None,
            "median_energy": float(np.median(es)) if es else None,
            "gap_energy": float(np.median(ge)) if ge else None,
            "gap_bound": float(np.median(gb)) if gb else None,
            "proven": f"{sum(r.get('status') == 'OPTIMAL' for r in rs)}/{len(rs)}",
            "peak_memory_mb": max((r.get("peak_memory_mb") or 0.0) for r in rs),
            "status": ",".join(sorted({_status_text(r) for r in rs})),
        })
    return rows


def _status_text(r: dict) -> str:
    if r.get("status") is None:
        return f"error:{r.get('error_kind', 'unknown')}"
    sr = r.get("stop_reason")
    return f"{r['status']}/{sr}" if sr else str(r["status"])


def _sortkey(inst: str):
    return (0, int(inst), "") if inst.isdigit() else (1, 0, inst)


def write_summary(rows: list[dict], md_path, csv_path) -> None:
    """The summary table as markdown and CSV."""
    cols = ["family", "instance", "solver", "runs", "median_time", "median_energy", "gap_energy",
            "gap_bound", "proven", "peak_memory_mb", "status"]
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow(r)

    def fmt(v, c):
        if v is None:
            return "-"
        if c == "median_time":
            return f"{v:.4f}"
        if c in ("gap_energy", "gap_bound"):
            return f"{100 * v:.3f}%"
        if c == "median_energy":
            return f"{v:.4f}"
        if c == "peak_memory_mb":
            return f"{v:.0f}"
        return str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r[c], c) for c in cols) + " |")
    Path(md_path).write_text("\n".join(lines) + "\n")


def plot_study(recs: list[dict], out) -> dict:
    """Anytime curves (relative energy gap vs time, from the traces) and a performance
    profile (fraction of instances a solver reaches the best energy within tau x the fastest)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    best_e, _ = _references(recs)
    solvers = sorted({r["solver"] for r in recs})
    insts = sorted({(r["family"], r["instance"], r["seed"]) for r in recs}, key=lambda k: (k[0], _sortkey(k[1]), k[2]))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colors = {s: f"C{i % 10}" for i, s in enumerate(solvers)}
    shown = set()
    last = [i for i in insts if i in best_e][-1:] if best_e else []
    for r in recs:
        ik = (r["family"], r["instance"], r["seed"])
        if ik not in last or not r.get("trace"):
            continue
        t = np.array([p[0] for p in r["trace"]], dtype=float)
        e = np.array([_f(p[1]) for p in r["trace"]], dtype=float)
        ok = np.isfinite(e)
        if not ok.any():
            continue
        gap = np.maximum((e[ok] - best_e[ik]) / max(abs(best_e[ik]), 1e-12), 1e-9)
        lab = None if r["solver"] in shown else r["solver"]
        shown.add(r["solver"])
        ax.step(np.maximum(t[ok], 1e-4), gap, where="post", color=colors[r["solver"]], label=lab)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("relative energy gap to best known")
    if last:
        ax.set_title(f"anytime: {last[0][0]} {last[0][1]} (seed {last[0][2]})")
    if shown:
        ax.legend(fontsize=8)
    fig.tight_layout()
    anytime = out / "anytime.png"
    fig.savefig(anytime, dpi=110)
    plt.close(fig)
    # performance profile on time to best energy (within 1e-6 relative)
    tmat = np.full((len(insts), len(solvers)), np.inf)
    for r in recs:
        ik = (r["family"], r["instance"], r["seed"])
        e = _f(r.get("energy"))
        if ik not in best_e or e is None or "wall_time" not in r:
            continue
        if e <= best_e[ik] + 1e-6 * max(1.0, abs(best_e[ik])):
            i, j = insts.index(ik), solvers.index(r["solver"])
            tmat[i, j] = min(tmat[i, j], max(r["wall_time"], 1e-6))
    fig, ax = plt.subplots(figsize=(6, 4))
    best_t = tmat.min(axis=1, keepdims=True)
    ratio = tmat / np.where(np.isfinite(best_t), best_t, np.inf)
    taus = np.logspace(0, 4, 200)
    for j, s in enumerate(solvers):
        frac = [(ratio[:, j] <= tau).mean() for tau in taus]
        ax.step(taus, frac, where="post", color=colors[s], label=s)
    ax.set_xscale("log")
    ax.set_xlabel("tau (time / fastest time to the best energy)")
    ax.set_ylabel("fraction of instances")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=8)
    fig.tight_layout()
    profile = out / "profile.png"
    fig.savefig(profile, dpi=110)
    plt.close(fig)
    return {"anytime_png": str(anytime), "profile_png": str(profile)}


def _main(argv=None) -> int:  # pragma: no cover - the run process of _Proc
    """``python -m solvers.study --run-task TASK_JSON OUT``: one run, its record to OUT."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3 or args[0] != "--run-task":
        print("usage: python -m solvers.study --run-task TASK_JSON OUT", file=sys.stderr)
        return 2
    task = Task(**json.loads(args[1]))
    rec = run_task(task)
    tmp = args[2] + ".part"
    with open(tmp, "w") as fh:
        fh.write(json.dumps(rec))
    os.replace(tmp, args[2])
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_main())
