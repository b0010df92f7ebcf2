"""Writing outputs so that a killed or failed run never leaves a file that looks finished.

Every output is written to ``OUT.tmp-PID`` and renamed when whole (:func:`atomic_output`); a
failed write (no space, a file-size limit, a read-only or missing directory) is one line
(:class:`OutputError`) and leaves nothing; ``.tmp-PID`` files of dead processes are removed by
the next write to the same path. HDF5 files are built in memory and written by Python
(:func:`write_hdf5`): the HDF5 library crashes the process (a segfault) when a write to disk
fails, so it must never write to a disk that can fill.
"""

from __future__ import annotations

import errno
import os
import resource
import shutil
import uuid
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from racer5.errors import UserError

_REASONS = {
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "file too large (a file-size limit: ulimit -f)",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.ENOENT: "no such directory",
    errno.ENOTDIR: "a parent is not a directory",
    errno.EISDIR: "is a directory",
}
IN_MEMORY_LIMIT = 1 << 30  # HDF5 files up to this size may be built in memory (every log of the smoke and demo presets)
DIRECT_MARGIN = 4  # ... and are, unless the disk has this many times their size free (and no file-size limit)


class OutputError(UserError, OSError):
    """An output cannot be written. The message is one line."""


def describe(exc: OSError) -> str:
    return _REASONS.get(exc.errno or 0, exc.strerror or type(exc).__name__)


def environment_error(exc: OSError) -> str | None:
    """One line for an OSError the machine caused (no space, permissions, a missing directory), else None."""
    if exc.errno not in _REASONS:
        return None
    where = exc.filename if exc.filename is not None else "a file"
    return f"{where}: {describe(exc)}"


@contextmanager
def atomic_output(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; it becomes ``path`` only if the block succeeds.

    >>> with atomic_output(Path("out.json")) as tmp:   # doctest: +SKIP
    ...     tmp.write_text("{}")
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a directory; give a file name")
    if not path.parent.is_dir():
        raise OutputError(f"{path.parent}: no such directory")
    remove_stale_temporaries(path)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        yield tmp
        os.replace(tmp, path)
    except OutputError:
        raise
    except OSError as exc:
        if exc.errno not in _REASONS:
            raise
        raise OutputError(f"{path}: cannot write it: {describe(exc)}") from None
    finally:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass


def remove_stale_temporaries(path: Path) -> list[Path]:
    """``PATH.tmp-PID`` files whose process is gone (a killed run): removed, returned."""
    removed: list[Path] = []
    try:
        candidates = list(path.parent.glob(f"{path.name}.tmp-*"))
    except OSError:
        return removed
    for tmp in candidates:
        pid = tmp.name.rsplit("-", 1)[-1]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            try:
                if tmp.is_dir():
                    shutil.rmtree(tmp)
                else:
                    tmp.unlink()
                removed.append(tmp)
            except OSError:
                pass
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextmanager
def exclusive(target: Path, what: str, hint: str = "wait for it or choose another --out") -> Iterator[None]:
    """Hold ``TARGET.lock`` for the block: a second run writing the same target refuses in one line."""
    import fcntl

    lock = Path(target).with_name(Path(target).name + ".lock")
    try:
        fh = open(lock, "a+")
    except OSError as exc:
        raise OutputError(f"{target}: cannot write there: {describe(exc)}") from None
    with fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            word, _, pid = holder.partition(" ")
            if word == "pid" and pid.isdigit() and not _alive(int(pid)):  # held on by a process it started
                holder += ", which has exited: a process it started still holds the lock"
            message = f"{target}: another {what} is writing it ({holder}); {hint}"
            raise OutputError(message) from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}")
        fh.flush()
        try:
            yield
        finally:
            lock.unlink(missing_ok=True)


def available_memory() -> int:
    """Bytes the kernel says a new allocation can have (MemAvailable), else free pages."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def ensure_space(path: Path, nbytes: int) -> None:
    """Refuse, before writing, an output of ``nbytes`` that the disk or the file-size limit cannot take."""
    parent = Path(path).parent
    try:
        free = shutil.disk_usage(parent).free
    except OSError as exc:
        raise OutputError(f"{path}: cannot write there: {describe(exc)}") from None
    limit, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    mb = lambda n: f"{n / 1e6:,.1f} MB"  # noqa: E731
    if limit != resource.RLIM_INFINITY and nbytes > limit:
        raise OutputError(f"{path}: needs about {mb(nbytes)}, over the file-size limit of {mb(limit)} (ulimit -f)")
    if nbytes > free:
        raise OutputError(f"{path}: needs about {mb(nbytes)}, {mb(free)} free on its disk")


def write_hdf5(path: Path, build: Callable[[Any], None], size_hint: int) -> None:
    """Write an HDF5 file atomically: ``build(f)`` fills it (``size_hint``: an upper bound of its
    size). :func:`hdf5_output` says how."""
    with hdf5_output(path, size_hint) as f:
        build(f)


@contextmanager
def hdf5_output(path: Path, size_hint: int) -> Iterator[Any]:
    """An HDF5 file open for writing (h5py.File) that becomes ``path`` only if the block succeeds.

    HDF5 crashes the process where the disk fills or a file-size limit is hit while it writes, so
    where either could happen (a file-size limit is set, or the disk has less than
    :data:`DIRECT_MARGIN` times the bound free) a file of at most :data:`IN_MEMORY_LIMIT` is built
    in memory (HDF5's core driver) and written by Python, which fails in one line. Otherwise HDF5
    writes it directly, after the free space check: 4x faster (the image is neither copied nor
    written twice), and only a disk filled by someone else during the write can still crash it.
    """
    import h5py

    with atomic_output(path) as tmp:
        if size_hint <= IN_MEMORY_LIMIT and not _room_to_write_directly(path, size_hint):
            with h5py.File(f"racer5-{uuid.uuid4().hex}.h5", "w", driver="core", backing_store=False) as f:
                yield f
                f.flush()
                image = f.id.get_file_image()
            ensure_space(path, len(image))
            with open(tmp, "wb") as fh:
                fh.write(image)
        else:
            ensure_space(path, size_hint)
            with h5py.File(tmp, "w") as f:
                yield f


def _room_to_write_directly(path: Path, size_hint: int) -> bool:
    """No file-size limit, and :data:`DIRECT_MARGIN` times ``size_hint`` free on the disk."""
    if resource.getrlimit(resource.RLIMIT_FSIZE)[0] != resource.RLIM_INFINITY:
        return False
    try:
        return shutil.disk_usage(Path(path).parent).free >= DIRECT_MARGIN * size_hint
    except OSError:
        return False  # the in-memory path reports why in one line


class OutputExists(UserError, FileExistsError):
    """An output is an input, or exists without ``--force``. The message is one line."""


def check_output(
    out: Path, inputs: Iterable[str | Path] = (), *, force: bool = False, marker: str | None = None
) -> None:
    """Refuse an output that is one of the inputs or a file an input directory is read from (a
    checkpoint's ``model.pt`` beside ``--model DIR``; a log in a directory of logs given as
    ``--data DIR``), even with ``force``; refuse one that exists without ``force``.

    ``marker`` names the file inside a directory output that says a previous run is there
    (``model.pt`` of a checkpoint, ``results.md`` of a comparison); an empty directory is fine.
    Raises :class:`OutputExists` (a FileExistsError) with a one-line message.
    """
    for i in inputs:
        p = Path(i)
        same = p.exists() and out.exists() and os.path.samefile(p, out)  # also through links
        if same or p.resolve() == out.resolve():
            raise OutputExists(f"{out} is an input of this command; choose another output")
        why = _read_from(p, out)
        if why:
            raise OutputExists(f"{out} is {why} {p}; choose another output")
    existing = out / marker if marker is not None else out
    if existing.exists() and not force:
        raise OutputExists(f"{existing} exists; pass --force to overwrite it")


def _read_from(directory: Path, out: Path) -> str:
    """How ``out`` is part of the input ``directory`` ("" where it is not): the checkpoint's model,
    or one of the logs of a directory of logs (a rosbag2 folder's files are its own)."""
    if not directory.is_dir() or out.resolve().parent != directory.resolve():
        return ""
    if (directory / "model.pt").exists():
        return "the model of the checkpoint" if out.name == "model.pt" else ""
    if out.suffix.lower() in (".h5", ".hdf5") and not (directory / "metadata.yaml").exists():
        return "one of the logs of the input directory"
    return ""
