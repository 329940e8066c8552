"""``seethrough bench-solvers``: a solver comparison study (see :mod:`solvers.study`)."""

from __future__ import annotations

import argparse
import json
import math

from . import CLIError, _checks

NAME = "bench-solvers"
HELP = "compare MAP solvers on a family of factor graphs (JSONL results, summary, plots)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--family", required=True, help="chairs | random | third_order | uai:DIR | scenes:DIR")
    parser.add_argument("--sizes", nargs="+", default=["100"],
                        help="instance sizes: '100 300' or '100,300'")
    parser.add_argument("--solvers", nargs="+", required=True, help="registered solver names")
    parser.add_argument("--time-limit", type=float, default=10.0, help="seconds per run")
    parser.add_argument("--repeats", type=int, default=1, help="runs per (instance, solver)")
    parser.add_argument("--seeds", nargs="+", default=["0"], help="instance seeds ('0 1' or '0,1')")
    parser.add_argument("--param", action="append", default=[], metavar="SOLVER.KEY=VALUE",
                        help="a solver parameter (VALUE as JSON, else text); repeatable")
    parser.add_argument("--memory-mb", type=int, default=4096, help="memory limit per run")
    parser.add_argument("--workers", type=int, default=1, help="concurrent processes")
    parser.add_argument("--scheduler", default=None, help="Dask scheduler address (optional)")
    parser.add_argument("--out", required=True, help="output folder (resumable)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")


def _ints(values: list[str], flag: str) -> list[int]:
    """``['100', '300']`` or ``['100,300']`` (or a mix) as ints; a bad one is a CLIError."""
    out = []
    for v in values:
        for part in str(v).split(","):
            part = part.strip()
            if not part:
                continue
            try:
                out.append(int(part))
            except ValueError:
                raise CLIError(f"{flag}: {part!r} is not an integer") from None
    if not out:
        raise CLIError(f"{flag}: no value given")
    return out


def _params(items: list[str], solvers: list[str]) -> dict:
    out: dict = {}
    for item in items:
        key, eq, raw = item.partition("=")
        name, dot, k = key.partition(".")
        if not eq or not dot or not name or not k:
            raise CLIError(f"--param {item!r}: expected SOLVER.KEY=VALUE")
        if name not in solvers:
            raise CLIError(f"--param {item!r}: solver {name!r} is not in --solvers")
        try:
            val = json.loads(raw)
        except ValueError:
            val = raw
        out.setdefault(name, {})[k] = val
    return out


def run(args: argparse.Namespace) -> int:
    from solvers import get, registered
    from solvers.study import run_study

    unknown = [s for s in args.solvers if s not in registered()]
    if unknown:
        raise CLIError(f"unknown solver {unknown[0]!r}; registered: {', '.join(registered())}")
    if not (math.isfinite(args.time_limit) and args.time_limit > 0):
        raise CLIError(f"--time-limit must be a finite number of seconds > 0, got {args.time_limit}")
    if args.repeats < 1:
        raise CLIError(f"--repeats must be >= 1, got {args.repeats}")
    if args.memory_mb < 0:
        raise CLIError(f"--memory-mb must be >= 0, got {args.memory_mb}")
    _checks.int_in(args.workers, "--workers", 1)
    sizes = _ints(args.sizes, "--sizes")
    seeds = _ints(args.seeds, "--seeds")
    if any(s < 1 for s in sizes):
        raise CLIError(f"--sizes must be >= 1, got {sizes}")
    bad_seed = next((s for s in seeds if not 0 <= s < 2**63), None)
    if bad_seed is not None:
        raise CLIError(f"--seeds must lie in [0, 2**63), got {bad_seed}")
    # The study makes its folder first: one that cannot be (a file, under a file, unwritable,
    # empty) is refused here, before any instance is built.
    out = _checks.out_folder(args.out)
    params = _params(args.param, args.solvers)
    for name, ps in params.items():
        try:
            get(name)(**ps).validate_params()
        except TypeError as exc:
            raise CLIError(f"--param: {exc}") from None
        except ValueError as exc:
            raise CLIError(str(exc)) from None
    try:
        res = run_study(
            args.family, sizes, args.solvers, out=out, time_limit=args.time_limit,
            repeats=args.repeats, seeds=seeds, solver_params=params, memory_mb=args.memory_mb,
            workers=args.workers, scheduler=args.scheduler, plots=not args.no_plots,
        )
    except (KeyError, FileNotFoundError) as exc:
        raise CLIError(str(exc).strip("'\"")) from exc
    print(open(res["summary_md"]).read(), end="")
    print(f"results: {res['results']} ({res['ran']} run, {res['skipped']} resumed)")
    return 0
