"""Command line: ``resloco run | demo | train | eval | experiment | fit-rd | export | bench | soak``.
Bad input exits with a one-line error (status 2)."""

from __future__ import annotations

import sys

from resloco.cli.commands import (
    cmd_bench,
    cmd_demo,
    cmd_eval,
    cmd_experiment,
    cmd_export,
    cmd_fit_rd,
    cmd_run,
    cmd_soak,
    cmd_train,
)
from resloco.cli.parser import _check_args, _floats, _parser, _positive

__all__ = ["main", "_floats", "_positive"]

COMMANDS = {"run": cmd_run, "demo": cmd_demo, "bench": cmd_bench, "experiment": cmd_experiment, "train": cmd_train,
            "eval": cmd_eval, "fit-rd": cmd_fit_rd, "export": cmd_export, "soak": cmd_soak}


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    try:
        _check_args(a)
        return COMMANDS[a.command](a)
    except ValueError as e:
        print(f"resloco {a.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # an output that cannot be written, an input that cannot be read
        where = f": {e.filename}" if e.filename else ""
        print(f"resloco {a.command}: error: {e.strerror or e}{where}", file=sys.stderr)
        return 2
