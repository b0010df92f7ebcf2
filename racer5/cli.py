"""The ``racer5`` command: a thin skin over :mod:`racer5.api` and the layers' functions.

Each command family is one module of :mod:`racer5.commands` (its flags and a few lines that call
the library); this module assembles them and turns every error a user can cause (bad config, bad
file, existing output) into one line, ``racer5: error: ...``, and exit status 2; nothing is left
half-written. An error no check caught (a bug) is one line too, naming its type
(``RACER5_TRACEBACK=1`` shows the traceback). Library warnings (torch's, MuJoCo's, which MuJoCo
would print itself) are captured: after a success each is one ``racer5: warning:`` line, after a
failure the error line stands alone (the warnings led to it).
"""

from __future__ import annotations

import argparse
import importlib.abc
import importlib.util
import os
import sys
import warnings
from collections.abc import Sequence
from typing import Any

from racer5.commands import FAMILIES
from racer5.commands.common import EXIT_USAGE, Parser, check_numbers, guard_output
from racer5.errors import UserError
from racer5.workers import one_blas_thread

__all__ = ["EXIT_USAGE", "build_parser", "flag_message", "main"]

MAX_MESSAGE = 1000  # characters of an error line


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    one_blas_thread()
    _headless_rendering()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, a bad argument (already printed in one line)
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USAGE
    if not hasattr(args, "run"):
        parser.print_help()
        return EXIT_USAGE
    empty = _empty_path(argv)
    if empty is not None:  # Path("") is the current directory: an output would land among whatever is there
        print(f"racer5: error: {empty}: an empty path", file=sys.stderr)
        return EXIT_USAGE
    _route_mujoco_warnings()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        rc = _run(args, argv)
    if rc == 0:  # a library's warnings (a torch UserWarning, MuJoCo's NaN warning) said once each, in the house form
        for line in dict.fromkeys(_warning_line(w) for w in caught if not _quiet_warning(w)):
            print(f"racer5: warning: {line}", file=sys.stderr)
    # a failure's one line is the error: the warnings that led to it are not printed before it
    return rc


_PATH_FLAGS = ("--out", "--model", "--calibrate", "--config", "--mjcf", "--storage", "--data")  # one path each


def _empty_path(argv: Sequence[str]) -> str | None:
    """The first path flag given an empty value (``--out ""``, ``--out=``), read from the command line
    itself: argparse's ``type=Path`` turns "" into ".", the current directory."""
    for i, arg in enumerate(argv):
        flag, eq, value = arg.partition("=")
        if flag in _PATH_FLAGS and ((eq and not value) or (not eq and i + 1 < len(argv) and argv[i + 1] == "")):
            return flag
    return None


def _headless_rendering() -> None:
    """Without a display, MuJoCo's offscreen rendering (``racer5 replay``) through EGL unless
    ``MUJOCO_GL`` says otherwise. Set before anything imports mujoco, which picks its OpenGL platform
    on import: set later (as ``replay`` did), a headless machine with Mesa's EGL installed failed
    with "an OpenGL platform library has not been loaded". Linux only: MuJoCo refuses ``egl`` elsewhere
    (``import mujoco`` raises), and macOS and Windows have no DISPLAY as a rule."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("MUJOCO_GL", "egl")


class MujocoWarning(UserWarning):
    """A MuJoCo warning (``Nan, Inf or huge value in QACC ...``), which MuJoCo prints itself
    unless told otherwise: routed into Python's warnings, so that a failure's one line stands alone."""


def _mujoco_warning(text: str) -> None:
    warnings.warn(" ".join(text.split()), MujocoWarning, stacklevel=1)


class _RouteMujocoWarnings(importlib.abc.MetaPathFinder):
    """Set MuJoCo's warning callback the moment something imports it (an import of MuJoCo costs
    half a second: commands that need none do not pay it)."""

    def find_spec(self, name: str, path: Any, target: Any = None) -> Any:
        if name != "mujoco":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        loader = getattr(spec, "loader", None)
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        run = loader.exec_module

        def exec_module(module: Any) -> None:
            run(module)
            module.set_mju_user_warning(_mujoco_warning)

        loader.exec_module = exec_module
        return spec


def _route_mujoco_warnings() -> None:
    if "mujoco" in sys.modules:
        sys.modules["mujoco"].set_mju_user_warning(_mujoco_warning)
    elif not any(isinstance(f, _RouteMujocoWarnings) for f in sys.meta_path):
        sys.meta_path.insert(0, _RouteMujocoWarnings())


def _warning_line(w: warnings.WarningMessage) -> str:
    text = " ".join(str(w.message).split())
    return f"{text[:300]} ({w.category.__name__})"


def _quiet_warning(w: warnings.WarningMessage) -> bool:
    """Warnings that say nothing about the user's run: GLFW's at MuJoCo's import without a display
    (rendering is offscreen), deprecations inside libraries."""
    return w.category.__name__ == "GLFWError" or issubclass(w.category, DeprecationWarning | PendingDeprecationWarning)


def _run(args: argparse.Namespace, argv: Sequence[str]) -> int:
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
    except (UserError, FileExistsError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if len(message) > MAX_MESSAGE:  # a value quoted whole (a list of 50000 speed levels): its start says enough
            message = message[: MAX_MESSAGE - 5] + " ..."
        print(f"racer5: error: {flag_message(message, argv)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # the machine's, not the code's: a full disk, a read-only or missing directory
        from racer5.acquisition.files import environment_error

        line = environment_error(exc)
        if line is None:
            return _unexpected(exc)
        print(f"racer5: error: {line}", file=sys.stderr)
        return EXIT_USAGE
    except (Exception, RecursionError, MemoryError) as exc:
        return _unexpected(exc)


def _unexpected(exc: BaseException) -> int:
    """An error no check of racer5 turned into its own line (a bug to report): one line too, with
    the exception's type; ``RACER5_TRACEBACK=1`` raises it with its traceback instead."""
    if os.environ.get("RACER5_TRACEBACK"):
        raise exc
    text = " ".join(str(exc).split())[:300] or "no message"
    print(f"racer5: error: unexpected {type(exc).__name__}: {text} (a bug in racer5: please report it; "
          "RACER5_TRACEBACK=1 shows where)", file=sys.stderr)  # fmt: skip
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
