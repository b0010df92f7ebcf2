"""Hyperparameter search with Optuna: the paper's space, done honestly, resumable, distributed.

The paper tuned hidden nodes (10-50 per network), the optimizer (SGD, Adam, RMSprop) and the
learning rate (1e-4 to 1e-1, log-uniform) with TPE in 10 trials of 10 epochs, selecting on the
*test* loss. Here the objective is the **validation** loss by default and the winner is scored
once on the untouched test split; ``objective="test"`` reproduces the paper and says that the
test score is then optimistic.

Storage: an Optuna journal file by default (safe for several processes on one machine), or any
Optuna RDB URL (PostgreSQL for many machines; see docs/tuning.md). A study killed mid-run resumes
with the same command: finished trials are kept, trials left RUNNING are marked FAIL, and the
search continues until ``trials`` trials have finished (COMPLETE or PRUNED).
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import optuna
import torch
from optuna.storages.journal import JournalFileBackend
from optuna.storages.journal._file import BaseJournalFileLock
from optuna.trial import TrialState

from racer5.acquisition.files import REASONS, describe, exclusive, remove_empty
from racer5.config import to_mapping
from racer5.errors import UserError
from racer5.learn.checkpoint import save_checkpoint
from racer5.learn.config import DEFAULT_HIDDEN, OBJECTIVES, PRUNERS, SearchSpace, TrainConfig, TuneConfig, networks
from racer5.learn.data import Dataset, load_dataset, routing, split
from racer5.learn.errors import LearnError
from racer5.learn.train import for_data, train
from racer5.models.registry import BY_NAME as ARCHITECTURE_BY_NAME
from racer5.workers import WorkerDied, worker_pool

__all__ = ["OBJECTIVES", "PRUNERS", "SearchSpace", "TuneConfig", "run_tune"]

FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)


LOCK_TIMEOUT_S = 120.0  # a journal write waits this long for another process's, then says so


def storage_for(config: TuneConfig, out: Path) -> optuna.storages.BaseStorage:
    """The study's storage; an unreachable URL is a one-line error. A journal file is refused,
    untouched, unless it is one (its first record parses as a journal's), and is guarded by
    racer5's own lock (:class:`FlockJournalLock`)."""
    if config.storage is None or "://" not in config.storage:  # journal:PATH, or a bare path as optuna-dashboard takes
        path = out / "study.journal" if config.storage is None else Path(config.storage.removeprefix("journal:"))
        _check_journal(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        lock = FlockJournalLock(str(path))
        with _held(lock):
            _remove_stale_symlink_lock(path)
            _mend_torn_journal(path, repair=not config.join)
        backend = JournalFileBackend(str(path), lock_obj=lock)
        try:
            return optuna.storages.JournalStorage(backend)
        except ValueError as exc:  # a record in the middle that is not JSON: not Optuna's file, or damaged
            raise LearnError(f"{path}: not a readable Optuna journal ({str(exc)[:120]})") from None
    try:
        return optuna.storages.RDBStorage(config.storage, engine_kwargs={"pool_pre_ping": True})
    except Exception as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise LearnError(f"storage {_redact(config.storage)}: cannot connect ({reason[:160]})") from None


def _check_journal(path: Path) -> None:
    """Refuse, before anything is written, a storage path that is not an Optuna journal: a
    directory, or a file whose first record is not a journal record (a log, a checkpoint: such a
    file used to lose its "torn last record"). A first record torn by a kill is a journal's."""
    from racer5.acquisition.files import is_journal_record, recognise

    if path.is_dir():
        raise LearnError(f"{path}: is a directory, not an Optuna journal; give a journal file to --storage")
    try:
        with open(path, "rb") as fh:
            head = fh.read(1 << 16)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise LearnError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if not head:
        return
    first, newline, _ = head.partition(b"\n")
    if is_journal_record(first) or (not newline and len(head) < 1 << 16 and first.startswith(b'{"op_code":')):
        return
    raise LearnError(f"{path}: not an Optuna journal (it is {recognise(path)}); left as it was: "
                     "give --storage a journal file or a new path")  # fmt: skip


class FlockJournalLock(BaseJournalFileLock):
    """The journal's lock: ``flock`` on the journal file itself, which the kernel releases when
    its holder dies (Optuna's own lock is a symlink that a killed process leaves behind, and a
    dangling one made its lock loop spin for ever). A wait longer than :data:`LOCK_TIMEOUT_S`
    is a one-line error naming the file."""

    def __init__(self, path: str, timeout: float = LOCK_TIMEOUT_S) -> None:
        self.path, self.timeout = path, timeout
        self._fd: int | None = None

    def acquire(self) -> bool:
        import fcntl

        fd = os.open(self.path, os.O_RDONLY | os.O_CREAT, 0o644)
        deadline = time.monotonic() + self.timeout
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                self._fd = fd
                return True
            except BlockingIOError:
                if time.monotonic() > deadline:
                    os.close(fd)
                    raise LearnError(f"{self.path}: another process has held the journal's lock for "
                                     f"{self.timeout:g} s; stop it, or choose another --storage") from None  # fmt: skip
                time.sleep(0.02)

    def release(self) -> None:
        import fcntl

        fd, self._fd = self._fd, None
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def __getstate__(self) -> dict[str, Any]:  # a pickled storage (a spawned worker) holds no descriptor
        return {"path": self.path, "timeout": self.timeout, "_fd": None}


@contextlib.contextmanager
def _held(lock: FlockJournalLock) -> Any:
    lock.acquire()
    try:
        yield
    finally:
        lock.release()


def _remove_stale_symlink_lock(path: Path) -> None:
    """Optuna's symlink lock ``PATH.lock`` left by a killed process (racer5 no longer takes it):
    removed where it dangles or is older than Optuna's own 30 s grace, under racer5's lock."""
    lock = Path(str(path) + ".lock")
    try:
        if lock.is_symlink() and (not lock.exists() or time.time() - lock.lstat().st_mtime > 30):
            lock.unlink()
    except OSError:
        pass


def _storage_failure(exc: BaseException) -> BaseException | None:
    """The database error behind ``exc``, if any: Optuna wraps it (StorageInternalError) and can
    then fail in its own clean-up (an UnboundLocalError whose context is the storage's error)."""
    if isinstance(exc, UserError):  # already one line of ours (e.g. "cannot connect")
        return None
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if type(exc).__module__.startswith("sqlalchemy") or isinstance(exc, optuna.exceptions.StorageInternalError):
            inner = exc.__cause__ or exc.__context__
            return inner if inner is not None and type(inner).__module__.startswith("sqlalchemy") else exc
        exc = exc.__cause__ or (None if exc.__suppress_context__ else exc.__context__)  # type: ignore[assignment]
    return None


def _mend_torn_journal(path: Path, repair: bool) -> None:
    """A process killed while appending leaves a last record without its newline: drop it (no
    other process writes here while this one holds the study's lock), or refuse with --join."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        return
    if not data or data.endswith(b"\n"):
        return
    cut = data.rfind(b"\n") + 1
    if not repair:
        raise LearnError(f"{path}: its last record is torn (a killed process); run once without --join to mend it")
    with open(path, "r+b") as fh:
        fh.truncate(cut)
    print(f"racer5: warning: {path}: dropped a torn last record ({len(data) - cut} bytes) left by a killed process",
          file=sys.stderr)  # fmt: skip


def _redact(url: str) -> str:
    if "@" in url and "://" in url:
        scheme, rest = url.split("://", 1)
        return f"{scheme}://***@{rest.split('@', 1)[1]}"
    return url


def _pruner(name: str) -> optuna.pruners.BasePruner:
    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=2)
    if name == "hyperband":
        return optuna.pruners.HyperbandPruner(min_resource=2)
    return optuna.pruners.NopPruner()


def study_identity(config: TuneConfig, data: Dataset | None = None) -> dict[str, str]:
    """What the trials of one study must share: the search, the training they run, the data."""
    identity = {"arch": config.arch, "space": config.space.key(), "objective": config.objective}
    if data is not None:
        base = to_mapping(for_data(config.base, data))
        identity["training"] = json.dumps({k: v for k, v in base.items() if k not in ("arch", "seed")}, sort_keys=True)
        identity["data"] = f"sweep {data.attrs.get('sweep_id')}, {len(data)} rows of {len(data.sources)} log(s)"
    return identity


def open_study(
    config: TuneConfig, storage: optuna.storages.BaseStorage, worker: int = 0, data: Dataset | None = None
) -> optuna.Study:
    sampler = optuna.samplers.TPESampler(
        seed=config.seed + worker, n_startup_trials=min(10, max(2, config.trials // 3)),
        constant_liar=config.side_by_side > 1,  # trials asked together: each sees the others as running
    )  # fmt: skip
    study = optuna.create_study(
        storage=storage,
        study_name=config.study_name,
        sampler=sampler,
        pruner=_pruner(config.pruner),
        direction="minimize",
        load_if_exists=True,
    )
    identity = study_identity(config, data)
    attrs = study.user_attrs
    if "racer5" not in attrs:
        study.set_user_attr("racer5", identity)
        return study
    old = attrs["racer5"]
    differ = [k for k in identity if k in old and old[k] != identity[k]]  # a 0.2 study has no training/data
    if differ:
        what = {"arch": "architecture", "space": "search space", "objective": "objective",
                "training": "training configuration (epochs, batch size, split, features, ...)",
                "data": "data"}[differ[0]]  # fmt: skip
        was = old.get("arch") if differ[0] == "arch" else old[differ[0]][:80] if differ[0] == "data" else None
        raise LearnError(f"study {config.study_name!r} exists with a different {what}"
                         + (f" ({was})" if was else "") + "; use another --study name or --out")  # fmt: skip
    return study


def suggest(trial: optuna.Trial | optuna.trial.FixedTrial, config: TuneConfig, n_groups: int) -> TrainConfig:
    """A training config drawn from the search space (one hidden size per group network)."""
    sp = config.space
    defaults = DEFAULT_HIDDEN[config.arch]  # their depths where the space does not search it (1 in the paper's)
    hidden = []
    for k in range(networks(config.arch, n_groups)):
        depth = len(defaults[k]) if k < len(defaults) else 1
        layers = trial.suggest_int(f"layers_{k}", 1, sp.max_layers) if sp.max_layers > 1 else depth
        width = trial.suggest_int(f"hidden_{k}", sp.hidden_min, sp.hidden_max)
        hidden.append((width,) * layers)
    optimizer = trial.suggest_categorical("optimizer", list(sp.optimizers))
    lr = trial.suggest_float("lr", sp.lr_min, sp.lr_max, log=True)
    dropout = trial.suggest_float("dropout", 0.0, sp.max_dropout) if sp.max_dropout > 0 else 0.0
    batch = trial.suggest_categorical("batch_size", list(sp.batch_sizes)) if sp.batch_sizes else config.base.batch_size
    return replace(
        config.base, arch=config.arch, hidden=tuple(hidden), optimizer=optimizer, lr=lr, dropout=dropout,
        batch_size=batch, patience=0,
    )  # fmt: skip


def config_from_params(params: dict[str, Any], config: TuneConfig, n_groups: int) -> TrainConfig:
    return suggest(optuna.trial.FixedTrial(params), config, n_groups)


class Objective:
    """Train one trial; report per-epoch losses for pruning; diverged trials are pruned."""

    def __init__(self, data: Dataset, config: TuneConfig) -> None:
        config = replace(config, base=for_data(config.base, data))
        self.data, self.config = data, config
        base = config.base
        self.parts = split(data, base.split or "sample", base.test_fraction, base.val_fraction, base.seed)
        if config.objective == "validation" and len(self.parts.val) == 0:
            raise LearnError("objective: validation needs val_fraction > 0")
        self.n_groups = len(routing(data.spec, data.joint_groups)[0])
        self.key = "val_loss" if config.objective == "validation" else "test_loss"  # the objective's loss
        self.losses = (self.key.removesuffix("_loss"),)  # a trial's epochs compute only that split's loss

    def __call__(self, trial: optuna.Trial) -> float:
        train_config = suggest(trial, self.config, self.n_groups)

        def report(epoch: int, losses: dict[str, float]) -> None:
            stop = self._verdict(trial, epoch, losses)
            if stop is not None:
                raise optuna.TrialPruned(stop)

        result = train(self.data, train_config, self.parts, on_epoch=report, losses=self.losses)
        trial.set_user_attr("test_mse", result.metrics["test_mse"])
        value = result.history[self.key][-1]
        if not math.isfinite(value):
            trial.set_user_attr("diverged", True)
            raise optuna.TrialPruned("diverged")
        return float(value)

    def _verdict(self, trial: optuna.Trial, epoch: int, losses: dict[str, float]) -> str | None:
        """Report the epoch's objective; why the trial stops here (diverged, pruned), or None."""
        value = losses.get(self.key, math.nan)
        if not math.isfinite(value) or not math.isfinite(losses["train_loss"]):
            trial.set_user_attr("diverged", True)
            return f"diverged at epoch {epoch + 1}"
        trial.report(value, epoch)
        return f"pruned at epoch {epoch + 1}" if trial.should_prune() else None

    @staticmethod
    def _failed(trial: optuna.Trial, exc: Exception) -> tuple[int, TrialState, float | None]:
        trial.set_user_attr("fail_reason", f"{type(exc).__name__}: {exc}"[:300])
        return trial.number, TrialState.FAIL, None

    def _alone(self, trial: optuna.Trial) -> tuple[int, TrialState, float | None]:
        try:
            return trial.number, TrialState.COMPLETE, self(trial)
        except optuna.TrialPruned:
            return trial.number, TrialState.PRUNED, None
        except (RuntimeError, ValueError) as exc:
            return self._failed(trial, exc)

    def side_by_side(self, trials: Sequence[optuna.Trial]) -> list[tuple[int, TrialState, float | None]]:
        """Train asked trials together where they can share a pass (same batch size and depth, no
        dropout; others one by one); report per epoch for pruning. (trial number, state, value)."""
        from racer5.learn.batched import train_side_by_side

        configs = [suggest(t, self.config, self.n_groups) for t in trials]
        groups: dict[tuple, list[int]] = {}
        out: list[tuple[int, TrialState, float | None]] = []
        for i, c in enumerate(configs):
            if c.dropout > 0 or not ARCHITECTURE_BY_NAME[c.arch].fast_loop:  # dropout's draws depend on the padded
                # size; an architecture off the hand-written step (the lagrangian) trains on autograd's: alone
                out.append(self._alone(trials[i]))
                continue
            groups.setdefault((c.batch_size, tuple(len(h) for h in c.hidden_sizes(self.n_groups))), []).append(i)
        for members in groups.values():

            def report(j: int, epoch: int, losses: dict[str, float], members: list[int] = members) -> bool:
                return self._verdict(trials[members[j]], epoch, losses) is None

            try:
                results = train_side_by_side(
                    self.data, [configs[i] for i in members], self.parts, report, losses=self.losses
                )
            except (RuntimeError, ValueError) as exc:
                out.extend(self._failed(trials[i], exc) for i in members)
                continue
            for i, result in zip(members, results, strict=True):
                trial = trials[i]
                value = math.nan if result is None else result.history[self.key][-1]
                if result is not None:
                    trial.set_user_attr("test_mse", result.metrics["test_mse"])
                if result is None or not math.isfinite(value):
                    out.append((trial.number, TrialState.PRUNED, None))
                else:
                    out.append((trial.number, TrialState.COMPLETE, float(value)))
        return out


def optimize(
    study: optuna.Study,
    objective: Objective,
    n_trials: int,
    callbacks: Sequence[Callable[..., None]] = (),
    claim: Callable[[int], int] | None = None,
) -> None:
    """``n_trials`` trials of the study: one at a time, or ``side_by_side`` at once. ``claim(n)``
    (the workers of one run sharing its trials) instead says how many of ``n`` more trials this
    process may start, 0 once the run's trials are all taken: a worker that starts late or draws
    small networks takes fewer of them, and none idles while trials are left."""
    if claim is None and objective.config.side_by_side == 1:
        study.optimize(objective, n_trials=n_trials, catch=(RuntimeError, ValueError), callbacks=list(callbacks))
        return
    left = n_trials
    take = claim or (lambda n: min(n, left))
    while True:
        count = take(objective.config.side_by_side)
        if count <= 0:
            return
        left -= count
        trials = [study.ask() for _ in range(count)]
        outcomes = objective.side_by_side(trials) if count > 1 else [objective._alone(trials[0])]
        for number, state, value in outcomes:
            frozen = study.tell(number, value if state == TrialState.COMPLETE else None, state=state)
            for callback in callbacks:
                callback(study, frozen)


_LEFT: Any = None  # a pooled run's count of trials not yet started, shared by its processes


def _share(left: Any) -> None:
    global _LEFT
    _LEFT = left


def _claim(n: int) -> int:
    """Up to ``n`` of the run's trials not yet started, now this process's."""
    with _LEFT.get_lock():
        count = max(0, min(n, _LEFT.value))
        _LEFT.value -= count
        return count


_DATA: Dataset | None = None  # a forked pool's data, loaded by the parent: the workers inherit it


def _worker(args: tuple[TuneConfig, list[str], str, int]) -> None:
    config, data_paths, out, worker = args
    import torch

    torch.set_num_threads(1)
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    data = _DATA if _DATA is not None else load_dataset(data_paths, config.base.features)
    study = open_study(config, storage_for(config, Path(out)), worker, data)
    optimize(study, Objective(data, config), 0, claim=_claim)


def _progress(wanted: int, say: Callable[[str], None]) -> Callable[[optuna.Study, optuna.trial.FrozenTrial], None]:
    def callback(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        finished = study.get_trials(deepcopy=False, states=FINISHED)
        complete = [t.value for t in finished if t.state == TrialState.COMPLETE and t.value is not None]
        value = f"{trial.value:.4g}" if trial.value is not None else "-"
        best = f"{min(complete):.4g}" if complete else "-"
        why = ""
        if trial.state == TrialState.FAIL:  # Optuna's own log of it is off (with its traceback)
            reason = str(trial.system_attrs.get("fail_reason", "")).strip().splitlines()
            why = f" ({reason[-1][:160]})" if reason else ""
        say(f"trial {trial.number}: {trial.state.name.lower()} {value}{why}; {len(finished)}/{wanted} finished, "
            f"best {best}")  # fmt: skip

    return callback


def _fail_running(study: optuna.Study) -> int:
    """Trials left RUNNING by a killed process: mark them FAIL (not left running forever)."""
    stale = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    for t in stale:  # through the public API (Study.tell), which every storage implements
        study.tell(t.number, state=TrialState.FAIL, skip_if_finished=True)
    return len(stale)


@dataclass
class TuneResult:
    study: optuna.Study
    best_params: dict[str, Any]
    best_value: float
    best_config: TrainConfig
    metrics: dict[str, Any]
    counts: dict[str, int]
    checkpoint: Path
    optimistic: bool
    failed_stale: int
    search_seconds: float  # wall time of the trials alone (no data loading, no final retrain)


def run_tune(
    data_paths: Sequence[str],
    out: str | Path,
    config: TuneConfig,
    on_trial: Callable[[str], None] | None = None,
) -> TuneResult:
    """Run (or resume) the study until ``config.trials`` trials have finished.

    ``on_trial`` gets one line per trial this process finishes: its state and value, the study's
    finished count and best value so far (trials of other workers count as they land). A second
    ``run_tune`` on the same ``out`` refuses while this one runs, unless it ``join`` s the study.
    """
    out = Path(out)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LearnError(f"{out}: cannot make the study's directory ({exc.strerror or exc})") from None
    hint = "wait for it, pass --join to work on the same study, or choose another --out"
    try:
        with contextlib.nullcontext() if config.join else exclusive(out / "study", "tune", hint):
            try:
                return _run_tune(data_paths, out, config, on_trial)
            except Exception as exc:  # the database (PostgreSQL, SQLite) failed under the study
                cause = _storage_failure(exc)
                if cause is None:
                    raise
                reason = " ".join(str(cause).split())[:160] or type(cause).__name__
                where = _redact(config.storage or "")
                raise LearnError(f"storage {where}: the database failed ({reason}); the trials it holds are kept: "
                                 "run the same command again once it is back") from None  # fmt: skip
    except OSError as exc:  # a full disk under Optuna's journal writer: its error names no file
        if created:
            _remove_unstarted(out)
        if isinstance(exc, UserError) or exc.filename is not None or exc.errno not in REASONS:
            raise
        journal = out / "study.journal" if config.storage is None else config.storage.removeprefix("journal:")
        raise LearnError(f"{journal}: cannot write the study's journal: {describe(exc)}") from None
    except BaseException:
        if created:  # a run that failed before writing anything leaves no empty directory
            _remove_unstarted(out)
        raise


def _remove_unstarted(out: Path) -> None:
    """The directory a failed run made, removed where it holds nothing but an empty journal."""
    journal = out / "study.journal"
    with contextlib.suppress(OSError):
        if journal.is_file() and journal.stat().st_size == 0:
            journal.unlink()
    remove_empty([out])


def _run_tune(
    data_paths: Sequence[str], out: Path, config: TuneConfig, on_trial: Callable[[str], None] | None
) -> TuneResult:
    """:func:`run_tune` under the study's lock: the trials left running by a killed process marked
    failed, the trials still wanted run (here, or shared with a pool of workers), the winner
    retrained (:func:`_winner`)."""
    # ERROR, not WARNING: Optuna logs every failed trial with its traceback (a Ctrl-C's too); the
    # progress lines say which trials failed, and why, in one line each
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    run = _Tuning(list(data_paths), out, config, load_dataset(list(data_paths), config.base.features))
    study = open_study(config, storage_for(config, out), data=run.data)
    stale = 0 if config.join else _fail_running(study)
    done = len(study.get_trials(deepcopy=False, states=FINISHED))
    remaining = max(0, config.trials - done)
    t0 = time.perf_counter()
    callbacks = [_progress(config.trials, on_trial)] if on_trial else []
    if remaining:
        # as many processes as there are trials (or side-by-side batches of them) to share
        n_workers = min(config.workers, -(-remaining // config.side_by_side))
        if n_workers == 1:  # e.g. one trial left of a resumed study: no pool for nobody
            optimize(study, Objective(run.data, config), remaining, callbacks)
        else:
            study = _optimize_in_pool(run, study, n_workers, remaining, callbacks)
    return _winner(run, study, stale, time.perf_counter() - t0)


@dataclass(frozen=True)
class _Tuning:
    """One run of :func:`run_tune`: its logs, output folder and configuration, and the data loaded from the logs."""

    data_paths: list[str]
    out: Path
    config: TuneConfig
    data: Dataset

    def reopened(self) -> optuna.Study:
        """The study opened again from its storage (the trials every process has told it)."""
        return open_study(self.config, storage_for(self.config, self.out))


def _optimize_in_pool(
    run: _Tuning,
    study: optuna.Study,
    n_workers: int,
    remaining: int,
    callbacks: Sequence[Callable[..., None]],
) -> optuna.Study:
    """The ``remaining`` trials shared by ``n_workers`` processes, this one and a pool of the
    others (forked on Linux); returns the study reopened once they are done."""
    # This process is worker 0 (its data is loaded already); the others start meanwhile.
    # The trials are taken as the workers are free (a shared count), not dealt out.
    # One thread per process: N processes on N cores, not N x N threads.
    torch.set_num_threads(1)
    jobs = [(run.config, run.data_paths, str(run.out), i) for i in range(1, n_workers)]
    # fork on Linux: a worker inherits the imported modules and the loaded data and starts
    # in milliseconds (spawned, it imports torch and reads the log: about 3 s). Safe here as
    # in torch's own DataLoader workers (forked on Linux): one torch thread (set just above),
    # no HDF5 file held open (the data reads its log per access), a worker opens its own
    # storage. Elsewhere (macOS: system frameworks that refuse a fork) spawn.
    ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    global _DATA
    _DATA = run.data if ctx.get_start_method() == "fork" else None
    _share(ctx.Value("i", remaining))
    try:
        with worker_pool(len(jobs), ctx, "tune", initializer=_share, initargs=(_LEFT,)) as pool:
            others = [pool.submit(_worker, job) for job in jobs]
            optimize(study, Objective(run.data, run.config), 0, callbacks, claim=_claim)
            for other in others:
                other.result()
    except WorkerDied as exc:  # its trial would stay RUNNING: fail it, keep every finished one
        lost = _fail_running(run.reopened())
        raise LearnError(f"{exc}; {lost} running trial(s) marked failed, the finished ones are kept: "
                         "run the same command again to finish the study") from None  # fmt: skip
    finally:
        _DATA = None
    return run.reopened()


def _winner(run: _Tuning, study: optuna.Study, stale: int, search_seconds: float) -> TuneResult:
    """The search's result: its best trial retrained (the same seed and split: the same model as
    that trial), saved under ``out/best`` and scored once on the test split; refused where no
    trial completed. ``stale``: the trials left running that this run marked failed."""
    config = run.config
    completed = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not completed:
        raise LearnError(f"study {config.study_name!r}: no trial completed (all pruned, diverged or failed)")
    best = study.best_trial
    n_groups = len(routing(run.data.spec, run.data.joint_groups)[0])
    best_config = config_from_params(best.params, config, n_groups)
    # Retrain the winner (same seed and split: the same model as its trial) and score it once on test.
    result = train(run.data, best_config)
    checkpoint = save_checkpoint(result, run.out / "best")
    counts = {s.name.lower(): len(study.get_trials(deepcopy=False, states=(s,))) for s in TrialState}
    value = float(best.value) if best.value is not None else math.nan
    optimistic = config.objective == "test"
    return TuneResult(
        study,
        dict(best.params),
        value,
        best_config,
        result.metrics,
        counts,
        checkpoint,
        optimistic,
        stale,
        search_seconds,
    )


def plots(study: optuna.Study, out: Path) -> list[Path]:
    """Optuna's optimization history and parameter importances, as PNG."""
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    paths = [_save(ovm.plot_optimization_history(study), out / "optimization_history.png", plt)]
    if len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))) >= 2:
        try:
            paths.append(_save(ovm.plot_param_importances(study), out / "param_importances.png", plt))
        except (RuntimeError, ValueError):  # e.g. every completed trial drew the same values
            pass
    return paths


def _save(ax: Any, path: Path, plt: Any) -> Path:
    fig = ax.get_figure()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
