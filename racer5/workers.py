"""Worker processes that cannot hang the parent: the one pool the sweep and the tuner use.

``multiprocessing.Pool`` replaces a worker that dies (``kill -9``, the kernel's out-of-memory
killer) and waits forever for the task it took. A ``ProcessPoolExecutor`` notices instead: the
pool breaks, every pending result raises, and :func:`worker_pool` turns that into one line
(:class:`WorkerDied`, a user error: exit 2) with what the user can do about it. On Ctrl-C or
any other error the workers are terminated rather than waited for. On Linux a worker dies with
the parent (a ``kill -9`` of the parent, which runs no clean-up): a forked worker holds the
parent's open files, its output's lock among them, and would otherwise go on working for a run
nobody collects, and keep the next run out.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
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
    executor = ProcessPoolExecutor(
        n, mp_context=context, initializer=_die_with_parent, initargs=(os.getpid(), initializer, initargs)
    )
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


def _die_with_parent(parent: int, initializer: Callable[..., Any] | None, initargs: tuple[Any, ...]) -> None:
    """In the worker, first: SIGKILL when the parent dies (Linux's ``PR_SET_PDEATHSIG``; it fires
    when the thread that started the worker ends, the pool's caller), then ``initializer``."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        try:
            ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # no prctl: the worker outlives a killed parent, as elsewhere
            pass
        if os.getppid() != parent:  # the parent died before the call above
            os._exit(1)
    if initializer is not None:
        initializer(*initargs)


BLAS_THREADS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread() -> None:
    """numpy's BLAS on one thread in this process and the processes it starts, unless the user set a
    thread count (any of :data:`BLAS_THREADS_VARIABLES`).

    racer5's matrices are small (an identification's Gram of 100 000 x 66 rows, a regressor's
    least squares) and its parallel work is processes (sweep and tune workers): OpenBLAS's own
    threads only spin against them and against each other. Measured on 2 busy cores: a 48 000 x 66
    Gram in 0.23-1.05 s with OpenBLAS's default threads, 0.017 s with one (50x); the consistent
    identification of the smoke log in 12.5 s, most of it there. The command line calls this first.
    """
    if any(os.environ.get(v) for v in BLAS_THREADS_VARIABLES):
        return
    for variable in BLAS_THREADS_VARIABLES:  # processes started from here (spawned ones load BLAS anew)
        os.environ[variable] = "1"
    from threadpoolctl import threadpool_limits

    threadpool_limits(1, user_api="blas")  # this process: BLAS is loaded already (numpy is imported)
