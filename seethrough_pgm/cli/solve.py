"""``seethrough solve``: MAP of a UAI model with any registered solver."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from seethrough_pgm.cli import CLIError

NAME = "solve"
HELP = "solve a UAI model (MARKOV or BAYES) for its MAP labeling with a registered solver"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", type=Path, nargs="?", help="UAI model file")
    parser.add_argument("--solver", default="cpsat", help="registered solver name (default cpsat)")
    parser.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="S",
        help="seconds, for solvers that take a time limit",
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra solver hyper-parameter (repeatable; values parsed as JSON "
        "where possible, e.g. --param num_workers=2)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (keys energy, status, stop_reason, bound, wall_time, labels)",
    )
    parser.add_argument("--list", action="store_true", help="list the available solvers and exit")


def _parse_params(items: list[str]) -> dict:
    out = {}
    for it in items:
        if "=" not in it:
            raise CLIError(f"--param {it!r}: expected KEY=VALUE")
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def _num(x):
    if x is None:
        return None
    x = float(x)
    if x != x or x in (float("inf"), float("-inf")):
        return str(x)
    return x


def run(args: argparse.Namespace) -> int:
    import solvers
    from factors import FactorError, FileFormatError, read_uai
    from seethrough_pgm.cli import CLIError

    if args.list:
        for name in solvers.available():
            print(name)
        return 0
    path = args.model
    if path is None:
        raise CLIError("no model file given (seethrough solve MODEL.uai)")
    if not path.is_file():
        raise CLIError(f"{path}: no such file")
    if args.solver not in solvers.registered():
        raise CLIError(
            f"unknown solver {args.solver!r}; available: {', '.join(solvers.available())}"
        )
    cls = solvers.get(args.solver)
    if not cls.is_available():
        raise CLIError(f"solver {args.solver!r} is not available here (back-end not installed)")
    params = _parse_params(args.param)
    if args.time_limit is not None:
        if "time_limit" not in cls.param_names():
            raise CLIError(f"solver {args.solver!r} takes no time limit")
        params["time_limit"] = args.time_limit
    # parameters first (cheap), so a bad --time-limit or --param never waits for the model
    bad = sorted(set(params) - set(cls.param_names()))
    if bad:
        raise CLIError(
            f"solver {args.solver!r} has no parameter {bad[0]!r}; it has "
            f"{', '.join(cls.param_names()) or 'none'}"
        )
    try:
        solver = cls(**params)
        solver.validate_params()
    except TypeError as exc:
        raise CLIError(f"solver {args.solver!r}: {exc}") from None
    except ValueError as exc:
        msg = str(exc)
        if args.time_limit is not None and "time_limit" in msg:
            msg = f"--time-limit must be a finite number of seconds > 0, got {args.time_limit}"
        raise CLIError(msg) from None
    try:
        graph = read_uai(path)
    except FileFormatError as exc:
        raise CLIError(str(exc)) from None
    except (FactorError, ValueError) as exc:
        raise CLIError(f"{path}: {exc}") from None
    except MemoryError:
        raise CLIError(f"{path}: the model does not fit in memory") from None
    try:
        res = solver.solve(graph)
    except solvers.UnsupportedGraph as exc:
        raise CLIError(str(exc)) from None
    except (ValueError, TypeError) as exc:  # a parameter only the solve itself can judge
        raise CLIError(f"solver {args.solver!r}: {exc}") from None
    labels = [int(v) for v in res.labels]
    try:
        _print(args, path, graph, res, labels)
    except BrokenPipeError:  # e.g. piped into head: not an error of ours
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115
    return 0


def _print(args, path, graph, res, labels) -> None:
    if args.json:
        obj = {
            "energy": _num(res.energy),
            "status": res.status.value,
            "stop_reason": res.stop_reason.value,
            "bound": _num(res.bound),
            "wall_time": float(res.wall_time),
            "labels": labels,
        }
        print(json.dumps(obj))
    else:
        out = sys.stdout
        print(f"model    {path} ({graph.n_variables} variables)", file=out)
        print(f"solver   {res.solver}", file=out)
        print(f"energy   {res.energy:.10g}   (-sum ln f)", file=out)
        print(f"status   {res.status.value} ({res.stop_reason.value})", file=out)
        print(f"bound    {'none' if res.bound is None else f'{res.bound:.10g}'}", file=out)
        print(f"time     {res.wall_time:.4f} s", file=out)
        print(f"labels   {' '.join(map(str, labels))}", file=out)
