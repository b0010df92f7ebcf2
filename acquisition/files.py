"""Writing outputs so that a killed or failed run never leaves a file that looks finished."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_output(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; it becomes ``path`` only if the block succeeds.

    >>> with atomic_output(Path("out.json")) as tmp:   # doctest: +SKIP
    ...     tmp.write_text("{}")
    """
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def check_output(
    out: Path, inputs: Iterable[str | Path] = (), *, force: bool = False, marker: str | None = None
) -> None:
    """Refuse an output that is one of the inputs (even with ``force``), or that exists without it.

    ``marker`` names the file inside a directory output that says a previous run is there
    (``model.pt`` of a checkpoint, ``results.md`` of a comparison); an empty directory is fine.
    Raises FileExistsError with a one-line message.
    """
    for i in inputs:
        p = Path(i)
        same = p.exists() and out.exists() and os.path.samefile(p, out)  # also through links
        if same or p.resolve() == out.resolve():
            raise FileExistsError(f"{out} is an input of this command; choose another output")
    existing = out / marker if marker is not None else out
    if existing.exists() and not force:
        raise FileExistsError(f"{existing} exists; pass --force to overwrite it")
