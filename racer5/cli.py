"""The ``racer5`` command: a thin skin over :mod:`racer5.api` and the layers' functions.

Each command family is one module of :mod:`racer5.commands` (its flags and a few lines that call
the library); this module assembles them and turns every error a user can cause (bad config, bad
file, existing output) into one line, ``racer5: error: ...``, and exit status 2; nothing is left
half-written.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from racer5.commands import FAMILIES
from racer5.commands.common import EXIT_USAGE, Parser, check_numbers, guard_output
from racer5.errors import UserError

__all__ = ["EXIT_USAGE", "build_parser", "flag_message", "main"]


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, a bad argument (already printed in one line)
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USAGE
    if not hasattr(args, "run"):
        parser.print_help()
        return EXIT_USAGE
    try:
        check_numbers(args)
        guard_output(args)
        return int(args.run(args) or 0)
    except KeyboardInterrupt:
        print("racer5: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (racer5 ... --json | head): no traceback
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except (UserError, FileExistsError) as exc:  # programming errors keep their tracebacks
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"racer5: error: {flag_message(message, argv)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # the machine's, not the code's: a full disk, a read-only or missing directory
        from racer5.acquisition.files import environment_error

        line = environment_error(exc)
        if line is None:
            raise
        print(f"racer5: error: {line}", file=sys.stderr)
        return EXIT_USAGE


# Config fields whose flag is not the field's name with dashes.
_FIELD_FLAGS = {"drop_joints": "--drop-joint", "scaling": "--no-scaling"}


def flag_message(message: str, argv: Sequence[str]) -> str:
    """Name the flag instead of the config field where the bad value came from a flag.

    Libraries say ``epochs: 0, must be >= 1``; when ``--epochs`` is on the command line the user
    reads ``--epochs: 0, must be >= 1``. A value from a config file keeps its field name.
    """
    field, sep, rest = message.partition(":")
    if not sep or not field.isidentifier():
        return message
    flag = _FIELD_FLAGS.get(field, "--" + field.replace("_", "-"))
    given = any(a == flag or a.startswith(flag + "=") for a in argv)
    return f"{flag}:{rest}" if given else message


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="racer5", description="A simulated Comau Racer-5-0.80 as a laboratory for learning robot "
                    "dynamics.")  # fmt: skip
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    for family in FAMILIES:
        family.register(sub)
    return parser


def _version() -> str:
    import racer5

    return f"racer5 {racer5.__version__}"


if __name__ == "__main__":
    sys.exit(main())
