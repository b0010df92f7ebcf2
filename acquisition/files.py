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

REASONS = {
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
    return REASONS.get(exc.errno or 0, exc.strerror or type(exc).__name__)


def environment_error(exc: OSError) -> str | None:
    """One line for an OSError the machine caused (no space, permissions, a missing directory), else None."""
    if exc.errno not in REASONS:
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
        if exc.errno not in REASONS:
            raise
        raise OutputError(f"{path}: cannot write it: {describe(exc)}") from None
    finally:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass


@contextmanager
def output_directory(out: Path) -> Iterator[Path]:
    """``out`` made (with its parents) for the block; where the block fails, the directories it
    made are removed again if they hold nothing (a failed run leaves no empty output directory).
    A directory that cannot be made is one line (:class:`OutputError`)."""
    out = Path(out)
    made = [p for p in (out, *out.parents) if not p.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot make the directory: {describe(exc)}") from None
    try:
        yield out
    except BaseException:
        remove_empty(made)
        raise


def remove_empty(directories: Iterable[Path]) -> None:
    """Each of ``directories`` (deepest first) removed where it is empty, or holds only empty directories."""
    for directory in sorted(directories, key=lambda p: -len(Path(p).parts)):
        try:
            for sub in sorted(Path(directory).rglob("*"), key=lambda p: -len(p.parts)):
                if sub.is_dir() and not sub.is_symlink():
                    sub.rmdir()
            Path(directory).rmdir()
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
        try:
            fh.seek(0)
            fh.truncate()
            fh.write(f"pid {os.getpid()}")
            fh.flush()
        except OSError as exc:  # a full disk: the lock file cannot name its holder
            lock.unlink(missing_ok=True)
            raise OutputError(f"{target}: cannot write there: {describe(exc)}") from None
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


HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"

# What a directory output of racer5 holds: the file that says so, and its name for the user.
DIRECTORY_KINDS = {
    "payload.json": "an adapted model (payload.json)",
    "model.pt": "a checkpoint (model.pt)",
    "physics.json": "a physics checkpoint (physics.json)",
    "report.md": "a demo (report.md)",
    "results.md": "a comparison (results.md)",
    "study.md": "a protocol study (study.md)",
    "study.journal": "a tune study (study.journal)",
    "torchscript.pt": "an exported model (torchscript.pt)",
    "metadata.yaml": "a rosbag2 folder (metadata.yaml)",
}

# What a directory output holds of other kinds while it is made: an interrupted demo has its
# comparison (results.md) before its report, a protocol study its journal before study.md.
PARTS_OF = {"report.md": ("results.md", "study.md", "study.journal"), "study.md": ("study.journal",)}

# File outputs: what an earlier output of the kind is (what recognise() says), else the
# extensions a file --force may replace (formats racer5 does not recognise by content).
FILE_KINDS: dict[str, tuple[str | None, tuple[str, ...]]] = {
    "log": ("a racer5 log", ()),
    "predictions": ("a racer5 prediction file", ()),
    "detections": ("a racer5 detection file", ()),
    "table": (None, (".parquet", ".csv", ".tsv")),
    "mcap": (None, (".mcap",)),
    "clip": (None, (".mp4", ".gif", ".png")),
    "json": (None, (".json",)),
}


def recognise(path: Path) -> str | None:
    """What ``path`` is, in a few words, where racer5 can tell (its logs, prediction files,
    checkpoints and other output directories, Optuna journals); a plain description
    (``a .toml file``, ``a directory``) otherwise; None where it does not exist or is an empty
    directory."""
    path = Path(path)
    try:
        if path.is_dir():
            for name, what in DIRECTORY_KINDS.items():
                if (path / name).exists():
                    return what
            return "a directory" if any(path.iterdir()) else None
        if not path.exists():
            return None
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return "a file racer5 cannot read"
    if head.startswith(HDF5_SIGNATURE):
        return _hdf5_kind(path)
    if is_journal_record(head.split(b"\n", 1)[0]):
        return "an Optuna journal"
    if head.startswith(b"PK\x03\x04") and path.suffix == ".pt":
        return "a PyTorch file"
    return f"a {path.suffix} file" if path.suffix else "a file"


def _hdf5_kind(path: Path) -> str:
    try:
        import h5py

        with h5py.File(path, "r") as f:
            fmt = f.attrs.get("format")
            fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
            if fmt == "racer5-log":
                return "a racer5 log"
            if fmt == "racer5-sweep-part":
                return "a batch of an unfinished sweep"
            if fmt == "racer5-detections":
                return "a racer5 detection file"
            if "tau_pred" in f:
                return "a racer5 prediction file"
    except (OSError, RuntimeError, ValueError):
        pass
    return "an HDF5 file (not a racer5 log)"


def is_journal_record(line: bytes) -> bool:
    """Whether ``line`` is one record of an Optuna journal (a JSON object with an ``op_code``)."""
    import json

    try:
        record = json.loads(line)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return False
    return isinstance(record, dict) and isinstance(record.get("op_code"), int)


def first_repeat(paths: Iterable[str | Path]) -> tuple[Path, Path] | None:
    """The first of ``paths`` that names a file named before (through symlinks and hard links:
    device and inode; a path that cannot be read, by its resolved name) and that earlier name;
    None where every path names its own file."""
    seen: dict[tuple[int, int] | str, Path] = {}
    for path in map(Path, paths):
        try:
            st = path.stat()
            key: tuple[int, int] | str = (st.st_dev, st.st_ino)
        except (OSError, ValueError):
            key = str(path.resolve())
        if key in seen:
            return path, seen[key]
        seen[key] = path
    return None


def same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` are one file (through symlinks and hard links: device and inode)."""
    try:
        sa, sb = os.stat(a), os.stat(b)
    except (OSError, ValueError):
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def check_output(
    out: Path,
    inputs: Iterable[str | Path] = (),
    *,
    force: bool = False,
    marker: str | None = None,
    kind: str | None = None,
) -> None:
    """The one output guard: refuse an output that is one of the inputs or lies inside one
    (resolved through symlinks; a file also through hard links), even with ``force``; refuse
    one that exists without ``force``; and with ``force`` replace only an earlier output of the
    same kind.

    ``marker`` names the file inside a directory output that says an earlier run is there
    (``model.pt`` of a checkpoint, ``results.md`` of a comparison); an empty or unrelated
    directory is fine, one holding another kind of racer5 output (:data:`DIRECTORY_KINDS`) is
    refused. ``kind`` (:data:`FILE_KINDS`) says what a file output is: a log or a prediction
    file replaces only its own kind, recognised by content; a table, MCAP file or clip any
    file with its extension that racer5 does not recognise as its own. Raises
    :class:`OutputExists` (a FileExistsError) with a one-line message.
    """
    out = Path(out)
    _refuse_inputs(out, [Path(i) for i in inputs])
    if marker is not None:
        _check_directory(out, marker, force)
        return
    if not out.exists():
        return
    if kind is not None:
        what = recognise(out) or "an empty directory"
        if out.is_dir():
            raise OutputExists(f"{out} is {what}; give a file name")
        own, extensions = FILE_KINDS[kind]
        if own is not None and what != own:
            raise OutputExists(f"{out} is {what}, not {own}: --force replaces only {own}; choose another output")
        if own is None and (out.suffix.lower() not in extensions or _is_racer5(what)):
            wanted = "/".join(extensions)
            raise OutputExists(f"{out} is {what}: --force replaces only a {wanted} file; choose another output")
    if not force:
        raise OutputExists(f"{out} exists; pass --force to overwrite it")


def _is_racer5(what: str) -> bool:
    return what.startswith(("a racer5", "a batch of", "an Optuna")) or what in DIRECTORY_KINDS.values()


def _check_directory(out: Path, marker: str, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputExists(f"{out} is {recognise(out)}, not a directory; choose another output")
    if (out / marker).exists():
        if not force:
            raise OutputExists(f"{out / marker} exists; pass --force to overwrite it")
        return
    what = recognise(out)
    own_parts = [DIRECTORY_KINDS[m] for m in PARTS_OF.get(marker, ())]
    if what is not None and what != "a directory" and what not in own_parts:
        raise OutputExists(f"{out} is {what}; choose another output")


def _refuse_inputs(out: Path, inputs: list[Path]) -> None:
    target = out.resolve()
    for p in inputs:
        if p.resolve() == target or same_file(p, out):
            raise OutputExists(f"{out} is an input of this command; choose another output")
        if p.is_dir() and target.is_relative_to(p.resolve()):
            raise OutputExists(f"{out} lies inside the input {p}; choose an output outside it")
        if out.is_file() and p.is_dir():
            try:
                inside = [c for c, _ in zip(p.iterdir(), range(10_000), strict=False)]
            except OSError:
                inside = []
            if any(same_file(c, out) for c in inside):
                raise OutputExists(f"{out} is a file of the input {p} (a link to it); choose another output")
