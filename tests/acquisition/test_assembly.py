"""A sweep's log assembled from its batches as they arrive: the chunks a batch holds whole are
copied as stored, the ones two batches share written once both are there; the file equals the
log written from all the rows at once, bit for bit and byte for byte in every chunk."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from racer5.acquisition.config import load_config
from racer5.acquisition.log import (
    CHUNK_ROWS,
    LogAssembler,
    LogError,
    column_layout,
    read_log,
    write_log,
    write_part,
)
from racer5.acquisition.protocol import batches, plan_sweep
from racer5.acquisition.runner import run_sweep
from racer5.config import JOINT_NAMES
from racer5.sim.robot import joint_limits, load_model

SIX_BATCHES = """
speed_levels = [0.2, 0.4]
configurations = 1
batch_size = 1
seed = 3
[grid.joint_5]
initial = -45.0
final = 45.0
step = 45.0
"""

N = 3 * CHUNK_ROWS + 1234  # four chunks, the last one partial
SPANS = [(0, 5000), (5000, 13000), (18000, 6000), (24000, N - 24000)]  # (first row, rows): cuts off the grid
ATTRS = {"joint_names": json.dumps(list(JOINT_NAMES)), "note": "test"}


def _columns(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {}
    for name, (dtype, tail) in column_layout(JOINT_NAMES).items():
        values = rng.normal(size=(n, *tail)).cumsum(axis=0)  # smooth, so LZF has something to do
        out[name] = values.astype(dtype) if dtype.kind == "f" else (np.abs(values) % 7).astype(dtype)
    return out


def _table(n_episodes: int) -> dict[str, np.ndarray]:
    return {"index": np.arange(n_episodes, dtype=np.int32), "n_samples": np.full(n_episodes, 10, np.int64)}


def _chunks(path: Path) -> dict[tuple[str, int], tuple[int, bytes]]:
    """Every stored chunk of every dataset: (filter mask, bytes as stored)."""
    out = {}
    with h5py.File(path) as f:
        for name in column_layout(JOINT_NAMES):
            ds = f[name]
            for k in range(ds.id.get_num_chunks()):
                info = ds.id.get_chunk_info(k)
                out[name, info.chunk_offset[0]] = ds.id.read_direct_chunk(info.chunk_offset)
    return out


def _attrs(obj: h5py.HLObject) -> dict:
    return {k: np.asarray(v).tolist() for k, v in obj.attrs.items()}


@pytest.fixture(scope="module")
def rows() -> dict[str, np.ndarray]:
    return _columns(N)


@pytest.fixture(scope="module")
def reference(rows, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("assembly") / "reference.h5"
    write_log(path, ATTRS, rows, _table(3))
    return path


def _assemble(out: Path, rows: dict[str, np.ndarray], as_part: set[int], order: list[int], parts: Path) -> None:
    from racer5.acquisition.files import hdf5_output

    spans = [(a, n) for a, n in SPANS]
    with hdf5_output(out, 1 << 28) as f:
        log = LogAssembler(f, column_layout(JOINT_NAMES), spans, JOINT_NAMES)
        for b in order:
            first, n = spans[b]
            batch = {name: values[first : first + n] for name, values in rows.items()}
            if b in as_part:
                write_part(parts / f"b{b}.h5", ATTRS, batch, {}, first_row=first, grid_rows=CHUNK_ROWS)
                log.add_part(b, parts / f"b{b}.h5")
            else:
                log.add_columns(b, batch)
        log.finish(ATTRS, _table(3))


@pytest.mark.parametrize(
    "as_part, order",
    [({0, 1, 2, 3}, [0, 1, 2, 3]), ({0, 1, 2, 3}, [3, 1, 0, 2]), ({1, 3}, [2, 3, 0, 1]), (set(), [1, 0, 3, 2])],
)
def test_the_assembled_log_is_the_one_written_at_once(
    rows, reference: Path, tmp_path: Path, as_part: set[int], order: list[int]
) -> None:
    out = tmp_path / "assembled.h5"
    _assemble(out, rows, as_part, order, tmp_path)
    with h5py.File(out) as f, h5py.File(reference) as g:
        for name in column_layout(JOINT_NAMES):
            a, b = f[name], g[name]
            assert np.array_equal(a[()], b[()]), name
            assert (a.dtype, a.chunks, a.compression, a.shuffle, _attrs(a)) == (
                b.dtype, b.chunks, b.compression, b.shuffle, _attrs(b)
            ), name  # fmt: skip
        assert np.array_equal(f["episodes/index"][()], g["episodes/index"][()])
        assert {k: v for k, v in _attrs(f).items() if k != "created"} == {
            k: v for k, v in _attrs(g).items() if k != "created"
        }
    # the same bytes in every chunk: whole chunks copied from a part are what compressing gives
    assert _chunks(out) == _chunks(reference)


def test_a_part_sits_on_the_final_grid_and_is_not_a_log(rows, tmp_path: Path) -> None:
    first, n = SPANS[1]
    path = tmp_path / "part.h5"
    write_part(path, ATTRS, {k: v[first : first + n] for k, v in rows.items()}, {}, first_row=first,
               grid_rows=CHUNK_ROWS)  # fmt: skip
    with h5py.File(path) as f:
        assert (f.attrs["first_row"], f.attrs["lead"], f.attrs["n_rows"]) == (first, first % CHUNK_ROWS, n)
        assert f["q"].chunks == (CHUNK_ROWS, 6) and f["q"].shape == (first % CHUNK_ROWS + n, 6)
        np.testing.assert_array_equal(f["q"][first % CHUNK_ROWS :], rows["q"][first : first + n])
    with pytest.raises(LogError, match=r"one batch of a sweep that has not finished, not a log.*--resume"):
        read_log(path)


def test_a_batch_given_twice_or_missing_or_misplaced_is_refused(rows, tmp_path: Path) -> None:
    from racer5.acquisition.files import hdf5_output

    first, n = SPANS[0]
    batch = {k: v[first : first + n] for k, v in rows.items()}
    with pytest.raises(LogError, match="batch 0 given twice"), hdf5_output(tmp_path / "a.h5", 1 << 28) as f:
        log = LogAssembler(f, column_layout(JOINT_NAMES), SPANS, JOINT_NAMES)
        log.add_columns(0, batch)
        log.add_columns(0, batch)
    with pytest.raises(LogError, match="misses batch"), hdf5_output(tmp_path / "b.h5", 1 << 28) as f:
        log = LogAssembler(f, column_layout(JOINT_NAMES), SPANS, JOINT_NAMES)
        log.add_columns(0, batch)
        log.finish(ATTRS, _table(3))
    write_part(tmp_path / "p.h5", ATTRS, batch, {}, first_row=first, grid_rows=CHUNK_ROWS)
    with pytest.raises(LogError, match="not the part of batch 1"), hdf5_output(tmp_path / "c.h5", 1 << 28) as f:
        LogAssembler(f, column_layout(JOINT_NAMES), SPANS, JOINT_NAMES).add_part(1, tmp_path / "p.h5")
    assert not any(p.name.startswith(("a.h5", "b.h5", "c.h5")) for p in tmp_path.iterdir())  # nothing left


def test_batches_are_runs_of_episodes_of_about_equal_work() -> None:
    """Consecutive episodes, at most batch_size, in the fewest batches; cut nearest an equal share
    of the samples where batch_size leaves room (the paper preset's 72 episodes in batches of 8
    leave none)."""
    limits = joint_limits(load_model())
    for preset, size, room in (("demo", 16, True), ("demo", 5, True), ("smoke", 2, True), ("paper", 8, False)):
        plan = plan_sweep(load_config(preset=preset, batch_size=size), limits)
        got = batches(plan)
        assert [e for b in got for e in b] == list(range(len(plan.episodes)))  # consecutive, in order
        assert len(got) == -(-len(plan.episodes) // size) and all(0 < len(b) <= size for b in got)
        if room:
            work = [sum(plan.episodes[e].n_samples for e in b) for b in got]
            share, longest = plan.n_samples / len(got), max(e.n_samples for e in plan.episodes)
            assert max(abs(w - share) for w in work) <= longest, (preset, size, work)
        else:
            assert all(len(b) == size for b in got)


def test_any_worker_count_gives_the_same_file(tmp_path: Path) -> None:
    """Six batches over four chunks (three batches share the first) in 1, 2 and 3 processes: the
    same bytes in every chunk, though they come from parts, from columns and from both."""
    cfg = tmp_path / "six.toml"
    cfg.write_text(SIX_BATCHES)
    config = load_config(cfg)
    plan = plan_sweep(config, joint_limits(load_model()))
    assert len(batches(plan)) == 6 and plan.n_samples > 3 * CHUNK_ROWS
    files = []
    for w in (1, 2, 3):
        files.append(tmp_path / f"w{w}.h5")
        run_sweep(config, files[-1], workers=w, progress=False)
    for other in files[1:]:
        assert _chunks(other) == _chunks(files[0])  # every chunk, as stored
        with h5py.File(other) as f, h5py.File(files[0]) as g:
            assert np.array_equal(f["episodes/start_row"][()], g["episodes/start_row"][()])
    assert not any(".parts" in p.name or ".tmp-" in p.name for p in tmp_path.iterdir())


def test_a_part_left_by_an_older_racer5_is_simulated_again(tmp_path: Path, smoke_log: Path) -> None:
    """Before parts sat on the final grid, a batch's part was a plain uncompressed log: a --resume
    that finds one simulates that batch again, and the log is the one a clean run writes."""
    from racer5.acquisition.log import sweep_id

    config = load_config(preset="smoke")
    out, parts = tmp_path / "s.h5", tmp_path / "s.h5.parts"
    parts.mkdir()
    identity = sweep_id(config.to_json(), config.robot_xml())
    (parts / "sweep.json").write_text(json.dumps({"sweep_id": identity, "config": json.loads(config.to_json())}))
    old = read_log(smoke_log)
    write_log(parts / "batch_00000.h5", old.attrs, dict(old.columns), old.episodes, compress=False)
    said: list[str] = []
    result = run_sweep(config, out, resume=True, progress=False, say=said.append)
    assert result.batches_run == 1 and result.batches_reused == 0
    assert any("1 damaged shard(s)" in line and "another racer5" in line for line in said), said
    assert _chunks(out) == _chunks(smoke_log) and not parts.exists()
