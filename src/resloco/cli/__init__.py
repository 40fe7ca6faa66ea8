"""Command line: ``resloco run | demo | train | eval | experiment | fit-rd | export | bench | soak``, generated
by tyro from the dataclasses of :mod:`resloco.cli.args`. Bad input exits with a one-line error (status 2)."""

from __future__ import annotations

import contextlib
import io
import os
import re
import signal
import sys
import threading

from resloco.cli import args as cli_args
from resloco.cli.commands import COMMANDS

__all__ = ["main", "parse"]


class UsageError(ValueError):
    """A command line that does not parse; the message is one line."""


def _one_line(text: str) -> str:
    """The message of tyro's error box (its lines up to the first rule), as one line."""
    lines = []
    for raw in text.splitlines():
        line = raw.strip().strip("│╭╮╰╯").strip()
        if not line or set(line) <= set("─ "):
            if lines:
                break
            continue
        if line.startswith("─"):  # the box's title, e.g. "─ Value error ───"
            continue
        lines.append(line)
    msg = re.sub(r"\s+", " ", " ".join(lines)).strip()
    return msg or "the command line does not parse (see --help)"


def _usage() -> str:
    rows = [f"  {name:<11} {(cls.__doc__ or '').strip().splitlines()[0]}" for name, cls in cli_args.COMMANDS.items()]
    return ("usage: resloco COMMAND [FLAGS]   (resloco COMMAND --help: every flag with its default)\n\ncommands:\n"
            + "\n".join(rows))


def _tyro(cls, argv: list[str], prog: str, default=None):
    import tyro

    buf = io.StringIO()
    try:
        with contextlib.redirect_stderr(buf):
            return tyro.cli(cls, args=argv, prog=prog, default=default, config=(tyro.conf.AvoidSubcommands,))
    except SystemExit as e:
        if e.code in (0, None):  # --help
            raise
        raise UsageError(_one_line(buf.getvalue())) from None


def _load_config(out: str, key: str, cls):
    """The ``key`` config of the run in ``out`` (its config.json), as ``cls``."""
    import json

    from resloco.files import from_jsonable

    path = os.path.join(out, "config.json")
    if not os.path.exists(path):
        raise UsageError(f"--resume: no config.json in {out!r} (a run of this command writes one)")
    with open(path) as f:
        return from_jsonable(cls, json.load(f)[key])


def parse(argv: list[str]):
    """(command name, its arguments dataclass) for ``argv``; raises UsageError, or SystemExit(0) for help.
    ``train`` and ``fit-rd`` with ``--resume`` start from the run's saved config, and flags given change it;
    a fresh ``train --preset table3`` starts from the ablation's ranges."""
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        raise SystemExit(0 if argv else 2)
    name, rest = argv[0], list(argv[1:])
    if name not in cli_args.COMMANDS:
        raise UsageError(f"command {name!r} is not known; allowed: {', '.join(cli_args.COMMANDS)}")
    cls, prog = cli_args.COMMANDS[name], f"resloco {name}"
    a = _tyro(cls, rest, prog)
    if name == "run" and a.again is not None:  # the saved command line, then the flags given now
        import json

        path = os.path.join(a.again, "config.json")
        if not os.path.exists(path):
            raise UsageError(f"--again: no config.json in {a.again!r} (resloco run writes one)")
        with open(path) as f:
            saved = list(json.load(f).get("argv") or [])
        if saved[:1] == ["run"]:
            saved = saved[1:]
        rest = [x for i, x in enumerate(rest) if x != "--again" and (i == 0 or rest[i - 1] != "--again")]
        rest = [x for x in rest if not x.startswith("--again=")]
        a = _tyro(cls, saved + rest, prog)
        a.argv = ["run", *saved, *rest]
    if name == "train" and (a.resume or a.preset != "table1"):
        from dataclasses import replace

        from resloco.learn.config import TrainConfig

        if a.resume:
            base = _load_config(a.out, "train", TrainConfig)
        else:
            from resloco.experiments.ablation import table3_train_ranges

            c0 = TrainConfig()
            base = replace(c0, env=replace(c0.env, ranges=table3_train_ranges()))
        a = _tyro(cls, rest, prog, default=replace(a, config=base))
    elif name == "fit-rd" and a.resume:
        from dataclasses import replace

        from resloco.learn.fit_rd import FitConfig

        a = _tyro(cls, rest, prog, default=replace(a, config=_load_config(a.out, "fit", FitConfig)))
    return name, a


def _check_finite(obj, prefix: str = "") -> None:
    """No NaN or infinite number anywhere in the parsed arguments (nested configs included)."""
    import dataclasses
    import math

    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        flag = prefix + f.name.replace("_", "-") if f.name != "config" else prefix
        if dataclasses.is_dataclass(v):
            _check_finite(v, flag + "." if flag else "")
            continue
        vals = v if isinstance(v, tuple) else (v,)
        flat = [x for item in vals for x in (item if isinstance(item, tuple) else (item,))]
        if any(isinstance(x, float) and not math.isfinite(x) for x in flat):
            raise UsageError(f"--{flag} {v} is not finite; allowed: finite numbers")


def _check_out(out) -> None:
    """An output folder that can be written (made here, before any simulation starts)."""
    if isinstance(out, str) and out:
        os.makedirs(out, exist_ok=True)
        probe = os.path.join(out, ".resloco-write-test")
        with open(probe, "w"):
            pass
        os.remove(probe)


class Terminated(Exception):
    """SIGTERM (``kill``, a scheduler's stop) while a command runs."""


def _terminated(signum, frame):
    raise Terminated


def main(argv: list[str] | None = None) -> int:
    """Run one command; SIGTERM ends it as Ctrl-C does (one line; exit code 143), with the handler that
    was there before put back afterwards."""
    if threading.current_thread() is not threading.main_thread():
        return _main(argv)
    previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        return _main(argv)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    name = argv[0] if argv else ""
    try:
        name, a = parse(argv)
        if not hasattr(a, "argv"):
            a.argv = list(argv)  # the command line as given, for the run folder's config.json
        _check_finite(a)
        _check_out(getattr(a, "out", None))
        return COMMANDS[name](a)
    except SystemExit as e:
        return int(e.code or 0)
    except ValueError as e:
        print(f"resloco {name}: error: {e}".replace("resloco : ", "resloco: "), file=sys.stderr)
        return 2
    except BrokenPipeError:  # the output went to a pager or `head` that closed early
        return 0
    except (KeyboardInterrupt, Terminated) as e:  # Ctrl-C, kill: one line; files are written atomically
        hint = " (continue from the last checkpoint with --resume)" if name == "train" else ""
        what = "terminated" if isinstance(e, Terminated) else "interrupted"
        print(f"resloco {name}: {what}{hint}", file=sys.stderr)
        return 143 if isinstance(e, Terminated) else 130
    except OSError as e:  # an output that cannot be written, an input that cannot be read
        where = f": {e.filename}" if e.filename else ""
        print(f"resloco {name}: error: {e.strerror or e}{where}", file=sys.stderr)
        return 2
