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
    "family_summary",
    "parse_variant",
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
    variant: str = ""  # the label of a named setting (``cpsat:num_workers=8``); "" = solver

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


def parse_variant(spec: str) -> tuple[str, dict]:
    """A solver setting as one string: ``"cpsat:num_workers=8,linearization_level=2"`` ->
    ``("cpsat", {"num_workers": 8, "linearization_level": 2})``; values are JSON where they
    parse (``8``, ``0.5``, ``true``/``false``, ``null``; ``True``/``False``/``None`` too), else
    strings.

    Examples
    --------
    >>> parse_variant("hybrid:probe=false,max_width=12")
    ('hybrid', {'probe': False, 'max_width': 12})
    >>> parse_variant("icm")
    ('icm', {})
    """
    name, _, rest = str(spec).partition(":")
    params: dict = {}
    for part in filter(None, (p.strip() for p in rest.split(","))):
        k, eq, v = part.partition("=")
        if not eq or not k.strip():
            raise ValueError(f"solver setting {spec!r}: expected key=value, got {part!r}")
        v = v.strip()
        v = {"True": "true", "False": "false", "None": "null"}.get(v, v)
        try:
            params[k.strip()] = json.loads(v)
        except ValueError:
            params[k.strip()] = v
    return name.strip(), params


def instances(family: str, sizes: Sequence[int] | None, seeds: Sequence[int]) -> list[tuple[str, str, int]]:
    """``(family, instance, seed)`` triples for a family spec: one family, several separated by
    commas, or ``all`` (every family of :data:`solvers.families.FAMILIES`); ``sizes`` None takes
    each family's :data:`solvers.families.STUDY_SIZES`."""
    from .families import FAMILIES, STUDY_SIZES

    if family == "all" or ("," in family and not family.startswith(("uai:", "scenes:"))):
        names = sorted(FAMILIES) if family == "all" else [f.strip() for f in family.split(",") if f.strip()]
        return [t for f in names for t in instances(f, sizes, seeds)]
    if sizes is None and family in STUDY_SIZES:
        sizes = STUDY_SIZES[family]
    if family.startswith(("uai:", "scenes:")):
        kind, d = family.split(":", 1)
        root = Path(d)
        if not root.is_dir():
            raise FileNotFoundError(f"{kind}: directory {d} does not exist")
        files = sorted(root.rglob("*.uai")) if kind == "scenes" else sorted(root.glob("*.uai"))
        if not files:
            raise FileNotFoundError(f"{kind}: no .uai files in {d}")
        return [(kind, str(f), 0) for f in files]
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
        t_imp = time.perf_counter()
        from . import get

        cls = get(task.solver)
        cls.is_available()  # imports the optional back-end: import time, not solve time
        _import_backend(task.solver)
        t_build = time.perf_counter()
        g = _build(task.family, task.instance, task.seed).compile()
        rec["n"] = int(g.n_variables)
        rec["import_s"] = t_build - t_imp
        params = task.solver_params()
        if "time_limit" in cls.param_names():
            params["time_limit"] = task.time_limit
        t0 = time.perf_counter()
        rec["build_s"] = t0 - t_build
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


def _import_backend(name: str) -> None:
    """Import the back-ends a solver loads lazily inside ``solve`` (CP-SAT, HiGHS) and the
    nested solvers of the hybrids, so their import is counted in ``import_s``."""
    mods = {"cpsat": ["ortools.sat.python.cp_model"], "milp": ["scipy.optimize"],
            "hybrid": ["ortools.sat.python.cp_model", "scipy.optimize"],
            "decompose": ["ortools.sat.python.cp_model"], "icm": ["ortools.sat.python.cp_model"]}
    import importlib

    for m in mods.get(name, []) + ["ortools.sat.python.cp_model"]:  # the feasibility check's
        try:
            importlib.import_module(m)
        except ImportError:
            pass


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else ("inf" if x > 0 else "-inf")


def _head(t: Task) -> dict:
    rec = {"key": t.key, "family": t.family, "instance": t.instance, "seed": t.seed,
           "solver": t.solver, "variant": t.variant or t.solver, "repeat": t.repeat,
           "time_limit": t.time_limit}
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
        A family of :data:`solvers.families.FAMILIES`, several separated by commas, ``all``,
        ``uai:DIR`` or ``scenes:DIR``.
    sizes : sequence of int or None
        Instance sizes (ignored for file families); None: each family's ``STUDY_SIZES``.
    solvers : sequence of str
        Registered solver names or named settings ``name:key=value,...`` (see
        :func:`parse_variant`), e.g. ``["cpsat", "cpsat:num_workers=8", "hybrid:probe=true"]``;
        each is its own row of the summaries.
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

    specs = [(sp_, *parse_variant(sp_)) for sp_ in solvers]
    unknown = [name for _, name, _ in specs if name not in registered()]
    if unknown:
        raise KeyError(f"unknown solver(s) {unknown}; registered: {registered()}")
    if not (isinstance(time_limit, (int, float)) and np.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit must be a finite number of seconds > 0, got {time_limit!r}")
    from . import get

    sp = {k: dict(v) for k, v in (solver_params or {}).items()}
    names = [name for _, name, _ in specs]
    for name in sp:
        if name not in names:
            raise KeyError(f"solver_params for {name!r}, which is not among the solvers {list(solvers)}")
    merged = {}
    for label, name, vp in specs:
        ps = {**sp.get(name, {}), **vp}
        get(name)(**ps).validate_params()  # a bad value fails here, not in every run
        merged[label] = (name, ps)
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / RESULTS
    done = {r["key"] for r in load_results(path)}
    pjson = {lab: (json.dumps(ps, sort_keys=True) if ps else "") for lab, (_, ps) in merged.items()}
    tasks = [
        Task(f, inst, seed, merged[lab][0], rep, float(time_limit), int(memory_mb), pjson[lab],
             "" if lab == merged[lab][0] else lab)
        for f, inst, seed in instances(family, sizes, seeds)
        for lab in merged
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
    frows = family_summary(recs)
    fmd = out / "summary_families.md"
    write_family_summary(frows, fmd, out / "summary_families.csv")
    res = {"results": str(path), "summary_md": str(md), "summary_csv": str(cs), "rows": rows,
           "family_rows": frows, "summary_families_md": str(fmd),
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
        groups.setdefault((r["family"], r["instance"], _label(r)), []).append(r)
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


def _label(r: dict) -> str:
    """The row label of a record: its named setting, else the solver."""
    return r.get("variant") or r["solver"]


def time_to_best(r: dict, best: float, rel: float = 1e-6) -> float | None:
    """Seconds until the run's trace first reaches ``best`` (within ``rel``), else None.

    Where the trace never shows it but the final energy is the best, the wall time.
    """
    tol = rel * max(1.0, abs(best))
    for t, e, _ in r.get("trace") or []:
        e = _f(e)
        if e is not None and e <= best + tol:
            return float(t)
    e = _f(r.get("energy"))
    if e is not None and e <= best + tol and "wall_time" in r:
        return float(r["wall_time"])
    return None


def family_summary(recs: list[dict]) -> list[dict]:
    """OpenGM's table per (family, setting): over every instance and repeat, the mean energy,
    the mean bound (runs with one), best % (runs reaching the best energy known of their
    instance), verified-optimal % (``OPTIMAL``), mean solve time, mean time to the best energy,
    mean build and import times (kept out of the solve time), and the refusals with the reason.
    """
    best_e, _ = _references(recs)
    groups: dict = {}
    for r in recs:
        groups.setdefault((r["family"], _label(r)), []).append(r)
    rows = []
    for (fam, lab), rs in sorted(groups.items()):
        ok = [r for r in rs if r.get("status") is not None]
        es = [_f(r.get("energy")) for r in ok]
        es = [e for e in es if e is not None and np.isfinite(e)]
        bs = [_f(r.get("bound")) for r in ok]
        bs = [b for b in bs if b is not None and np.isfinite(b)]
        best = [r for r in ok if (r["family"], r["instance"], r["seed"]) in best_e
                and time_to_best(r, best_e[(r["family"], r["instance"], r["seed"])]) is not None]
        ttb = [time_to_best(r, best_e[(r["family"], r["instance"], r["seed"])]) for r in best]
        refused = sorted({r.get("error", "")[:160] for r in rs if r.get("error_kind") == "unsupported"})
        errors = sorted({r.get("error_kind") for r in rs if r.get("status") is None
                         and r.get("error_kind") != "unsupported"})

        def mean(v):
            return float(np.mean(v)) if v else None

        rows.append({
            "family": fam, "solver": lab, "runs": len(rs), "solved": len(ok),
            "mean_energy": mean(es), "mean_bound": mean(bs),
            "best_pct": 100.0 * len(best) / len(rs) if rs else None,
            "verified_pct": 100.0 * sum(r.get("status") == "OPTIMAL" for r in rs) / len(rs) if rs else None,
            "mean_time": mean([r["wall_time"] for r in ok if "wall_time" in r]),
            "mean_time_to_best": mean(ttb),
            "mean_build_s": mean([r["build_s"] for r in rs if "build_s" in r]),
            "mean_import_s": mean([r["import_s"] for r in rs if "import_s" in r]),
            "left_out": "; ".join(refused + [f"error:{e}" for e in errors]),
        })
    return rows


def write_family_summary(rows: list[dict], md_path, csv_path) -> None:
    """The per-family table (see :func:`family_summary`) as markdown and CSV."""
    cols = ["family", "solver", "runs", "mean_energy", "mean_bound", "best_pct", "verified_pct",
            "mean_time", "mean_time_to_best", "mean_build_s", "mean_import_s", "left_out"]
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)

    def fmt(v, c):
        if v is None or v == "":
            return "-"
        if c.endswith("_pct"):
            return f"{v:.0f}%"
        if isinstance(v, float):
            return f"{v:.4g}" if "time" in c or c.endswith("_s") else f"{v:.4f}"
        return str(v).replace("|", "/")

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r[c], c) for c in cols) + " |")
    Path(md_path).write_text("\n".join(lines) + "\n")


def _curve(r: dict, grid: np.ndarray, best: float, which: int) -> np.ndarray:
    """A run's trace (energy ``which=1`` or bound ``which=2``) as a step function on ``grid``,
    relative to ``best``: ``(e - best) / |best|`` or ``(best - b) / |best|``; NaN before the
    first value. A single trace point is a step from its time on."""
    out = np.full(len(grid), np.nan)
    den = max(abs(best), 1e-12)
    for t, *vals in r.get("trace") or []:
        v = _f(vals[which - 1])
        if v is None or not np.isfinite(v):
            continue
        g = (v - best) / den if which == 1 else (best - v) / den
        out[grid >= float(t)] = max(g, 1e-9)
    return out


def plot_study(recs: list[dict], out) -> dict:
    """Plots of a study:

    - ``curves.png``: per (family, size), each setting's mean relative energy gap (solid) and
      bound gap (dashed) to the best energy known, against time, averaged over the instances
      and repeats of that size (a run counts from its first trace point on);
    - ``profile.png``: performance profile on the time to the best energy (from the traces,
      not the total run time): the fraction of instances a setting reaches the best energy
      within tau times the fastest setting's time to it;
    - ``anytime.png``: kept for older readers, the same as ``curves.png``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    best_e, _ = _references(recs)
    labels = sorted({_label(r) for r in recs})
    colors = {s: f"C{i % 10}" for i, s in enumerate(labels)}
    panels = sorted({(r["family"], r["instance"]) for r in recs}, key=lambda k: (k[0], _sortkey(k[1])))
    tmax = max([float(r["trace"][-1][0]) for r in recs if r.get("trace")] + [1e-3])
    grid = np.logspace(-4, np.log10(max(tmax, 1e-3)) + 0.05, 120)
    ncol = 3
    nrow = max(1, (len(panels) + ncol - 1) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
    for ax, (fam, inst) in zip(axes.ravel(), panels, strict=False):
        for lab in labels:
            rs = [r for r in recs if r["family"] == fam and r["instance"] == inst and _label(r) == lab
                  and (r["family"], r["instance"], r["seed"]) in best_e and r.get("trace")]
            if not rs:
                continue
            for which, style in ((1, "-"), (2, "--")):
                curves = np.array([_curve(r, grid, best_e[(r["family"], r["instance"], r["seed"])], which)
                                   for r in rs])
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    m = np.nanmean(curves, axis=0)
                if np.isfinite(m).any():
                    ax.step(grid, m, where="post", ls=style, color=colors[lab],
                            label=lab if which == 1 else None)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"{fam} {inst}", fontsize=9)
        ax.set_xlabel("time [s]", fontsize=8)
        ax.set_ylabel("rel. gap (energy -, bound --)", fontsize=8)
    for ax in axes.ravel()[len(panels):]:
        ax.axis("off")
    h, lab_ = [], []
    for ax in axes.ravel():
        for hh, ll in zip(*ax.get_legend_handles_labels(), strict=True):
            if ll not in lab_:
                h.append(hh)
                lab_.append(ll)
    if h:
        fig.legend(h, lab_, loc="lower center", ncol=min(6, len(h)), fontsize=8)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    curves_png = out / "curves.png"
    fig.savefig(curves_png, dpi=100)
    fig.savefig(out / "anytime.png", dpi=100)
    plt.close(fig)
    insts = sorted({(r["family"], r["instance"], r["seed"]) for r in recs})
    tmat = np.full((len(insts), len(labels)), np.inf)
    for r in recs:
        ik = (r["family"], r["instance"], r["seed"])
        if ik not in best_e:
            continue
        t = time_to_best(r, best_e[ik])
        if t is not None:
            i, j = insts.index(ik), labels.index(_label(r))
            tmat[i, j] = min(tmat[i, j], max(t, 1e-6))
    fig, ax = plt.subplots(figsize=(6, 4))
    best_t = tmat.min(axis=1, keepdims=True)
    ratio = tmat / np.where(np.isfinite(best_t), best_t, np.inf)
    taus = np.logspace(0, 4, 200)
    for j, s_ in enumerate(labels):
        frac = [(ratio[:, j] <= tau).mean() for tau in taus]
        ax.step(taus, frac, where="post", color=colors[s_], label=s_)
    ax.set_xscale("log")
    ax.set_xlabel("tau (time to best / fastest time to best)")
    ax.set_ylabel("fraction of instances")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    fig.tight_layout()
    profile = out / "profile.png"
    fig.savefig(profile, dpi=110)
    plt.close(fig)
    return {"anytime_png": str(out / "anytime.png"), "curves_png": str(curves_png),
            "profile_png": str(profile)}


def study_main(argv=None) -> int:
    """``python -m solvers.study --families all --solvers hybrid cpsat:num_workers=2 ...``"""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m solvers.study", description="A solver study.")
    ap.add_argument("--families", default="all", help="comma-separated families, or all")
    ap.add_argument("--sizes", type=int, nargs="*", default=None,
                    help="instance sizes (default: each family's STUDY_SIZES)")
    ap.add_argument("--solvers", nargs="+", required=True, help="names or name:key=value,...")
    ap.add_argument("--time-limit", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--memory-mb", type=int, default=4096)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    res = run_study(a.families, a.sizes or None, a.solvers, out=a.out, time_limit=a.time_limit,
                    repeats=a.repeats, seeds=a.seeds, workers=a.workers, memory_mb=a.memory_mb)
    print(Path(res["summary_families_md"]).read_text())
    return 0


def _main(argv=None) -> int:  # pragma: no cover - the run process of _Proc
    """``python -m solvers.study --run-task TASK_JSON OUT``: one run, its record to OUT."""
    args = sys.argv[1:] if argv is None else argv
    if args and args[0] != "--run-task":
        return study_main(args)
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
