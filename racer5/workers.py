"""Worker processes that cannot hang the parent: the one pool the sweep and the tuner use.

``multiprocessing.Pool`` replaces a worker that dies (``kill -9``, the kernel's out-of-memory
killer) and waits forever for the task it took. A ``ProcessPoolExecutor`` notices instead: the
pool breaks, every pending result raises, and :func:`worker_pool` turns that into one line
(:class:`WorkerDied`, a user error: exit 2) with what the user can do about it. On Ctrl-C or
any other error the workers are terminated rather than waited for.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.context import BaseContext
from typing import Any

from racer5.errors import UserError


class WorkerDied(UserError, RuntimeError):
    """A worker process died before its task finished. The message is one line."""


@contextlib.contextmanager
def worker_pool(
    n: int,
    context: BaseContext,
    what: str,
    hint: str = "",
    initializer: Callable[..., Any] | None = None,
    initargs: tuple[Any, ...] = (),
) -> Iterator[ProcessPoolExecutor]:
    """``n`` worker processes; a dead one raises :class:`WorkerDied` ("a WHAT worker died ...; HINT")."""
    executor = ProcessPoolExecutor(n, mp_context=context, initializer=initializer, initargs=initargs)
    try:
        yield executor
    except BrokenProcessPool:
        _terminate(executor)
        raise WorkerDied(
            f"a {what} worker process died (killed, or out of memory){'; ' + hint if hint else ''}"
        ) from None
    except BaseException:
        _terminate(executor)
        raise
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


def _terminate(executor: ProcessPoolExecutor) -> None:
    """Stop the workers now (the executor would wait for their running tasks)."""
    processes = getattr(executor, "_processes", None) or {}  # no public way to stop running tasks
    for process in list(processes.values()):
        if process.is_alive():
            process.terminate()
