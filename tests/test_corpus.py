"""The adversarial corpus: foreign and malformed logs through every reading command.

Each case edits a copy of a small valid log the way a foreign tool, a crash or a user might,
then runs ``info``, ``train``, ``predict`` and ``export-mcap`` on it in-process. Every one must
end in one ``racer5: error:`` line naming the problem, exit 2, no traceback, and write nothing.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from racer5.cli import main


def _set(name: str, value: object) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        f.attrs[name] = value

    return edit


def _drop_attr(name: str) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        del f.attrs[name]

    return edit


def _replace(name: str, make: Callable[[h5py.File, np.ndarray], None]) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        old = f[name][()]
        del f[name]
        make(f, old)

    return edit


def _nan_in_q(f: h5py.File) -> None:
    q = f["q"][()]
    q[5, 2] = np.nan
    f["q"][...] = q


def _episodes_dataset(f: h5py.File) -> None:
    del f["episodes"]
    f.create_dataset("episodes", data=[1, 2])


def _zero_samples(f: h5py.File) -> None:
    names: list[str] = []
    f.visititems(
        lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) and not n.startswith("episodes/") else None
    )
    for name in names:
        data = f[name][()]
        del f[name]
        f.create_dataset(name, data=data[:0])


CASES: dict[str, tuple[Callable[[h5py.File], None], str]] = {
    "config not JSON": (_set("config", "{not json"), r"'config' is not valid JSON"),
    "joint_groups not JSON": (_set("joint_groups", "[[1], [2"), r"'joint_names' or 'joint_groups' is not valid JSON"),
    "joint_names not a list": (_set("joint_names", '"joint_1"'), r"'joint_names' must be a list of names"),
    "groups miss a joint": (_set("joint_groups", "[[1], [2, 3]]"), r"joint_groups \[\[1\], \[2, 3\]\] must hold each"),
    "protocol missing": (_drop_attr("protocol"), r"missing root attribute 'protocol'"),
    "sample_period missing": (_drop_attr("sample_period"), r"missing root attribute 'sample_period'"),
    "sample_period not a number": (_set("sample_period", "fast"), r"'sample_period' must be a positive number"),
    "episodes a dataset": (_episodes_dataset, r"'episodes' must be a group"),
    "q a group": (_replace("q", lambda f, old: f.create_group("q")), r"'q' is not a dataset"),
    "tau an external link": (
        _replace("tau", lambda f, old: f.__setitem__("tau", h5py.ExternalLink("gone.h5", "/tau"))),
        r"'tau' is not a dataset",
    ),
    "moving_joint as strings": (
        _replace("moving_joint", lambda f, old: f.create_dataset("moving_joint", data=old.astype("S4"))),
        r"'moving_joint' has type .*S4.*, expected an integer",
    ),
    "q as integers": (
        _replace("q", lambda f, old: f.create_dataset("q", data=old.astype(np.int64))),
        r"'q' has type int64, expected a float",
    ),
    "NaN in q": (_nan_in_q, r"dataset 'q' holds 1 NaN or inf values \(first at row 5\)"),
    "zero samples": (_zero_samples, r"no samples"),
}


@pytest.fixture(scope="module")
def model(smoke_log: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("model") / "m"
    assert main(["train", "--data", str(smoke_log), "--epochs", "1", "--out", str(out), "--json"]) == 0
    return out


COMMANDS = {
    "info": lambda log, tmp, model: ["info", str(log)],
    "train": lambda log, tmp, model: ["train", "--data", str(log), "--epochs", "1", "--out", str(tmp / "m2")],
    "predict": lambda log, tmp, model: [
        "predict",
        "--model",
        str(model),
        "--data",
        str(log),
        "--out",
        str(tmp / "p.h5"),
    ],
    "export-mcap": lambda log, tmp, model: ["export-mcap", str(log), str(tmp / "x.mcap")],
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_malformed_log_is_one_line_on_every_command(case, command, smoke_log, model, tmp_path, capsys) -> None:
    edit, message = CASES[case]
    log = tmp_path / "bad.h5"
    shutil.copy(smoke_log, log)
    with h5py.File(log, "r+") as f:
        edit(f)
    capsys.readouterr()
    rc = main(COMMANDS[command](log, tmp_path, model))
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("racer5: error: ")]
    assert rc == 2 and errors == err[-1:], err
    assert re.search(message, errors[0]), errors[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.h5"]
