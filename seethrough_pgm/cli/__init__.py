"""The ``seethrough`` command line.

Every subcommand is a module in this package defining ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``. Modules are discovered at start-up, so a
new subcommand is a new file. Heavy imports (torch, the pipeline) belong inside ``run`` so that
``seethrough solve`` starts fast and never needs torch.

Bad user input raises :class:`CLIError`: one line on stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["CLIError", "build_parser", "config_arg", "keypoint_detector_arg", "main", "out_folder_arg"]


class CLIError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


def out_folder_arg(path: str, flag: str = "--out"):
    """``Path(path)``; a CLIError where it exists and is not a folder."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise CLIError(f"{flag}: {path!r} exists and is not a folder")
    return out


def keypoint_detector_arg(path: str | None, flag: str):
    """The keypoint detector of a weights file (None for None); bad files are CLIErrors."""
    if not path:
        return None
    from seethrough_pgm.keypoints import KeypointDetector

    try:
        return KeypointDetector.load(path)
    except (OSError, ValueError) as exc:  # OSError: a folder or an unreadable file
        raise CLIError(f"{flag}: {exc}") from None


def config_arg(path: str | None, flag: str = "--config"):
    """The InferenceConfig of a JSON file (None for None); bad files are CLIErrors."""
    if not path:
        return None
    from seethrough_pgm.inference.config import InferenceConfig

    try:
        return InferenceConfig.load(path)
    except (OSError, ValueError) as exc:
        raise CLIError(f"{flag}: {exc}") from None


def _command_modules():
    mods = []
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(mod, "NAME") and hasattr(mod, "run"):
            mods.append(mod)
    return mods


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors on one line (``seethrough CMD: error: ...``), exit code 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="seethrough",
        description="SeeThrough: probabilistic graphical models over detected objects.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for mod in _command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except CLIError as exc:
        print(f"seethrough {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
