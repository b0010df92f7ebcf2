"""What every command shares, declared once: the options ``--force``, ``--json``, ``--quiet``,
``--config`` and ``--out`` (with its output guard), the one-line error form, and the output of a
result as one JSON object or as lines of text.

The output guard: before a command runs, its ``--out`` is checked against every path the command
line names (any argument declared with :func:`path` or ``type=Path``): an output that is one of
the inputs (through symlinks and hard links) or lies inside an input directory (``--out
MODEL_DIR/model.pt`` beside ``--model MODEL_DIR``; a log inside a directory of logs given as
``--data``) is refused even with ``--force``; an output that exists needs ``--force``, which
replaces only an earlier output of the command's kind (a log by a log, a checkpoint by a
checkpoint; a CSV, MCAP or clip by a file of its extension) and refuses anything else, naming
what is there (:func:`racer5.acquisition.files.check_output`). The library functions the
commands call check their own outputs too (for Python callers).
"""

from __future__ import annotations

import argparse
import math
import sys
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from racer5 import jsonio

EXIT_USAGE = 2

Handler = Callable[[argparse.Namespace], int]


class Parser(argparse.ArgumentParser):
    """Argument errors in the house form: one line, ``racer5: error: ...``, exit 2 (no usage dump)."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(EXIT_USAGE, f"racer5: error: {message} (see {self.prog} --help)\n")


def path(text: str) -> str:
    """``type=`` of a string argument that names a file or directory the command reads (the output
    guard checks ``--out`` against it); the value stays a string."""
    return text


# The shared options: flags, argparse keywords, the help each command may override.
_COMMON: dict[str, tuple[tuple[str, ...], dict[str, Any]]] = {
    "force": (("--force",), {"action": "store_true", "help": "overwrite an existing output"}),
    "json": (("--json",), {"action": "store_true", "help": "one JSON object on stdout"}),
    "quiet": (("--quiet",), {"action": "store_true", "help": "no progress lines"}),
    "config": (("--config",), {"type": Path, "help": "a TOML configuration file (flags override it)"}),
}


def options(p: argparse.ArgumentParser, *names: str, **helps: str) -> None:
    """Add the shared options ``names`` (``force``, ``json``, ``quiet``, ``config``), with ``helps``
    replacing the default help of any of them."""
    for name in names:
        flags, kwargs = _COMMON[name]
        p.add_argument(*flags, **{**kwargs, "help": helps.get(name, kwargs["help"])})


def out_option(
    p: argparse.ArgumentParser,
    help: str,
    *,
    required: bool = True,
    positional: bool = False,
    marker: str | None = None,
    resumable: bool = False,
    kind: str | None = None,
) -> None:
    """The command's output, guarded (see the module's docstring). ``marker`` names the file inside
    a directory output that says an earlier run is there (``model.pt``, ``results.md``);
    ``resumable``: an existing output is continued, not refused (``tune``'s study); ``kind``: what
    a file output is (:data:`racer5.acquisition.files.FILE_KINDS`: ``log``, ``predictions``,
    ``table``, ``mcap``, ``clip``, ``json``; default: the command's in :data:`OUTPUT_KINDS`)."""
    if positional:
        p.add_argument("out", type=Path, help=help)
    else:
        p.add_argument("--out", type=Path, required=required, help=help)
    p.set_defaults(_output_marker=marker, _output_resumable=resumable, _output_kind=kind, _parser=p)


# What each command's file output is (--force replaces only an earlier one of the kind), and the
# marker of a directory output that out_option does not name (tune's study).
OUTPUT_KINDS = {"sweep": "log", "merge": "log", "import": "log", "predict": "predictions", "detect": "detections",
                "export": "table", "export-mcap": "mcap", "replay": "clip"}  # fmt: skip
OUTPUT_MARKERS = {"tune": "study.journal"}


def command(sub: argparse._SubParsersAction, name: str, run: Handler, **kwargs: Any) -> argparse.ArgumentParser:
    """A subcommand whose handler is ``run``."""
    p: argparse.ArgumentParser = sub.add_parser(name, **kwargs)
    p.set_defaults(run=run, _parser=p)
    return p


def _input_paths(args: argparse.Namespace) -> Iterator[str | Path]:
    parser: argparse.ArgumentParser | None = getattr(args, "_parser", None)
    for action in parser._actions if parser is not None else ():
        if action.dest == "out" or action.type not in (Path, path):
            continue
        value = getattr(args, action.dest, None)
        for v in value if isinstance(value, list) else [value]:
            for item in v if isinstance(v, list) else [v]:  # nargs="+" with action="append"
                if item is not None:
                    yield item


INT_LIMIT = 2**63  # an integer flag beyond this overflows numpy's int64 (seeds, episodes, counts)


def check_numbers(args: argparse.Namespace) -> None:
    """Every number given as a flag: finite (argparse's ``float`` takes ``nan`` and ``inf``) and,
    for an integer, within int64; the ranges of each flag are its command's to check."""
    from racer5.config import ConfigError

    parser: argparse.ArgumentParser | None = getattr(args, "_parser", None)
    for action in parser._actions if parser is not None else ():
        if action.type not in (float, int) or not action.option_strings:
            continue
        value = getattr(args, action.dest, None)
        flag = max(action.option_strings, key=len)
        for v in value if isinstance(value, list | tuple) else [value]:
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"{flag}: {v} must be a finite number")
            if isinstance(v, int) and not -INT_LIMIT < v < INT_LIMIT:
                raise ConfigError(f"{flag}: {v} is out of range (beyond +-2**63)")


def guard_output(args: argparse.Namespace) -> None:
    """Refuse ``args.out`` where it is an input or lies inside one, exists without ``--force``, or
    is something else than an earlier output of the command's kind (the one guard:
    :func:`racer5.acquisition.files.check_output`)."""
    out = getattr(args, "out", None)
    if out is None or not hasattr(args, "_output_marker"):
        return
    from racer5.acquisition.files import check_output

    force = bool(getattr(args, "force", False) or args._output_resumable)
    name = args._parser.prog.split()[-1] if getattr(args, "_parser", None) is not None else ""
    marker = args._output_marker or OUTPUT_MARKERS.get(name)
    kind = getattr(args, "_output_kind", None) or OUTPUT_KINDS.get(name)
    check_output(Path(out), list(_input_paths(args)), force=force, marker=marker, kind=None if marker else kind)


def quiet(args: argparse.Namespace) -> bool:
    """No progress lines: ``--quiet`` or ``--json`` (stdout is one JSON object)."""
    return bool(getattr(args, "quiet", False) or getattr(args, "json", False))


def say(args: argparse.Namespace, prefix: str = "") -> Callable[[str], None] | None:
    """A progress-line printer on stderr, or None where the command is quiet."""
    return None if quiet(args) else (lambda line: print(prefix + line, file=sys.stderr, flush=True))


def emit(args: argparse.Namespace, summary: dict[str, Any], text: str | Callable[[], str]) -> int:
    """Print the command's result: ``summary`` as one JSON object under ``--json``, else ``text``."""
    print(jsonio.dumps(summary) if getattr(args, "json", False) else (text() if callable(text) else text))
    return 0


def quiet_torch() -> None:
    """One torch thread: the networks are tiny, threads cost more than they give."""
    import torch

    torch.set_num_threads(1)
