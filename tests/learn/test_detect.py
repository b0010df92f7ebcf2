"""Contact detection (racer5.learn.detect, racer5 detect): the observer's law on a known signal,
the detectors against the simulator's truth, and bad input refused in one line."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest

from racer5.learn.detect import Detector, away_from_contacts, calibrate, detect, external_nmse, latency, score
from racer5.learn.errors import LearnError


def test_the_momentum_observer_is_a_first_order_lag_of_the_external_torque() -> None:
    """A constant mass matrix and bias, a step of external torque at 0.1 s: the estimate follows
    1 - exp(-K t) (K = 2 pi observer_hz), to the discretisation's 1e-2 of the step; the residual
    of the same data is the step itself."""
    dt, n, mass = 0.002, 400, np.diag([2.0, 0.5])
    t = np.arange(n) * dt
    ext = np.where(t >= 0.1, 1.0, 0.0)[:, None] * np.array([3.0, -1.0])
    qdd = 0.2 * np.sin(2 * np.pi * t)[:, None] * np.ones(2)
    qd = np.cumsum(qdd, axis=0) * dt
    q = np.cumsum(qd, axis=0) * dt
    bias = lambda q, qd: 0.3 * qd + 1.0  # noqa: E731

    def predict(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return qdd @ mass + bias(q, qd)

    # the joints get the motor torque plus the contact's: measured motor torque = model - external
    qdd_next = np.vstack([qdd[1:], qdd[-1:]])  # qd[k+1] - qd[k] = qdd[k+1] dt in the cumsum above
    tau = qdd_next @ mass + bias(q, qd) - ext
    episode = np.zeros(n, dtype=np.int32)
    observer = Detector("test", predict, lambda q: np.broadcast_to(mass, (len(q), 2, 2)), "momentum", 20.0)
    est = observer.estimate(q, qd, qdd_next, tau, episode, dt)
    k = 2 * math.pi * 20.0
    lag = np.where(t >= 0.1 + dt, 1 - (1 - k * dt) ** np.maximum(np.round((t - 0.1) / dt), 0), 0.0)[:, None]
    assert np.abs(est - lag * np.array([3.0, -1.0])).max() < 1e-9
    residual = Detector("test", predict, None, "residual").estimate(q, qd, qdd_next, tau, episode, dt)
    assert np.abs(residual - ext).max() < 1e-12


def test_a_hybrids_observer_takes_its_residual_at_the_measured_acceleration() -> None:
    """A model whose torque has a part the mass matrix lacks (a hybrid's network correcting its
    prior's inertia: 0.4 qdd): with ``bias="measured"`` the observer's estimate is the lagged step
    to 1e-9, as a rigid model's is; at rest (the part dropped) it is off by the part, low-passed.
    For a model linear in the acceleration both biases agree."""
    dt, n, mass = 0.002, 400, np.diag([2.0, 0.5])
    t = np.arange(n) * dt
    ext = np.where(t >= 0.1, 1.0, 0.0)[:, None] * np.array([3.0, -1.0])
    qdd = 5.0 * np.sin(2 * np.pi * 2 * t)[:, None] * np.ones(2)
    qd = np.cumsum(qdd, axis=0) * dt
    q = np.cumsum(qd, axis=0) * dt
    qdd_next = np.vstack([qdd[1:], qdd[-1:]])

    def hybrid(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return qdd @ mass + 0.3 * qd + 1.0 + 0.4 * qdd  # prior (M qdd + bias) plus the network's part

    tau = hybrid(q, qd, qdd_next) - ext
    episode = np.zeros(n, dtype=np.int32)
    prior_mass = lambda q: np.broadcast_to(mass, (len(q), 2, 2))  # noqa: E731
    k = 2 * math.pi * 20.0
    lag = np.where(t >= 0.1 + dt, 1 - (1 - k * dt) ** np.maximum(np.round((t - 0.1) / dt), 0), 0.0)[:, None]
    measured = Detector("h", hybrid, prior_mass, "momentum", 20.0, bias="measured")
    assert np.abs(measured.estimate(q, qd, qdd_next, tau, episode, dt) - lag * [3.0, -1.0]).max() < 1e-9
    rest = Detector("h", hybrid, prior_mass, "momentum", 20.0).estimate(q, qd, qdd_next, tau, episode, dt)
    assert rest[t < 0.1].std() > 0.5  # before the step: the dropped 0.4 qdd (up to 2 N m), low-passed
    rigid = lambda q, qd, qdd: qdd @ mass + 0.3 * qd  # noqa: E731
    tau = rigid(q, qd, qdd_next) - ext
    a, b = (Detector("r", rigid, prior_mass, "momentum", 20.0, bias=bias).estimate(q, qd, qdd_next, tau, episode, dt)
            for bias in ("rest", "measured"))  # fmt: skip
    assert np.abs(a - b).max() < 1e-9


def test_auto_takes_a_hybrids_residual_at_the_measured_state(smoke_log: Path, tmp_path: Path) -> None:
    """``bias="auto"``: ``measured`` for a hybrid (a network over a prior), ``rest`` for a physics
    model; an unknown bias is refused by name."""
    from racer5.learn.checkpoint import save_checkpoint
    from racer5.learn.config import TrainConfig
    from racer5.learn.data import load_dataset
    from racer5.learn.detect import load_detector
    from racer5.learn.train import train

    hybrid = tmp_path / "hybrid"
    save_checkpoint(train(load_dataset(str(smoke_log)), TrainConfig(arch="cascade", prior="identified", epochs=1)),
                    hybrid)  # fmt: skip
    detector = load_detector(hybrid, smoke_log)
    assert (detector.kind, detector.bias) == ("momentum", "measured")
    assert load_detector(hybrid, smoke_log, bias="rest").bias == "rest"
    assert load_detector("oracle", smoke_log).bias == "rest"
    with pytest.raises(LearnError, match=r"bias: 'zero' is not one of auto, rest, measured"):
        load_detector("oracle", smoke_log, bias="zero")


def test_calibration_and_scoring_follow_their_stated_rules() -> None:
    """Thresholds: the (k+1)-th largest 1 s window maximum, k = rate x minutes / 10 / joints; a
    contact detected when an alarm comes before its end plus 0.2 s, its delay from its start."""
    dt = 0.01
    est = np.zeros((6000, 2))  # 60 s
    est[50::100, 0] = np.arange(60)  # one peak per window on joint 1: 0 .. 59
    est[:, 1] = 0.5
    thresholds, allowed = calibrate(est, dt, false_alarms=20.0)  # 20 per 10 min over 1 min, 2 joints: 1 each
    assert allowed == 1 and thresholds[0] == pytest.approx(58.0) and thresholds[1] == pytest.approx(0.5)
    keep = np.ones(6000, bool)
    keep[5000:] = False  # the last 10 s left out: 50 s kept, no false alarm allowed, the largest kept peak
    thresholds, allowed = calibrate(est, dt, false_alarms=20.0, keep=keep)
    assert allowed == 0 and thresholds[0] == pytest.approx(49.0) and thresholds[1] == pytest.approx(0.5)
    contact = np.zeros(1000, np.uint8)
    contact[100:150] = contact[400:420] = contact[700:710] = 1
    alarm = np.zeros(1000, bool)
    alarm[[112, 435, 900]] = True  # the first contact at 120 ms, the second within the grace, one false alarm
    force = np.zeros((1000, 3))
    force[contact == 1, 2] = 10.0
    assert np.flatnonzero(~away_from_contacts(contact, np.zeros(1000), dt)).tolist() == [
        *range(100, 170),
        *range(400, 440),
        *range(700, 730),
    ]  # each contact and the 0.2 s after it
    contacts, false_alarms = score(alarm, contact, force, np.zeros(1000), dt)
    assert contacts["detected"].tolist() == [True, True, False] and false_alarms == 1
    assert np.allclose(contacts["delay_s"][:2], [0.12, 0.35]) and np.isnan(contacts["delay_s"][2])
    assert np.allclose(contacts["peak_force_n"], 10.0)
    force[100:150, 2] = np.linspace(0.0, 10.0, 50)  # a ramp: 2.4 N at the alarm's 12th sample
    contacts, _ = score(alarm, contact, force, np.zeros(1000), dt)
    assert contacts["force_at_alarm_n"][0] == pytest.approx(12 / 49 * 10.0) and contacts["force_at_alarm_n"][1] == 0.0
    assert np.isnan(contacts["force_at_alarm_n"][2])
    truth = np.zeros((1000, 1))
    truth[105:150] = 2.0  # the first contact's torque crosses a threshold of 1 at its 6th sample
    lag = latency(contacts, alarm, truth, np.array([1.0]), dt)
    assert lag[0] == pytest.approx(0.07) and np.isnan(lag[1:]).all()  # the second never crosses
    assert external_nmse(np.ones((4, 1)), np.array([[0.0], [2.0], [0.0], [2.0]]), np.ones(4)).tolist() == [1.0]


def test_detectors_find_the_simulated_contacts(contact_log: Path, smoke_log: Path, tmp_path: Path) -> None:
    """The oracle's observer on the smoke sweep pushed by ~10 pulses of 10-100 N at the flange:
    every contact found within 60 ms, no false alarm, the external torque on the shoulder and elbow
    to nMSE < 0.05; the nominal model's thresholds are higher on every joint; the file holds what
    the summary says."""
    oracle = detect("oracle", contact_log, smoke_log, tmp_path / "det.h5")
    s = oracle.summary()
    assert s["detector"] == "momentum" and s["detected"] == s["contacts"] >= 5 and s["false_alarms"] == 0
    assert s["median_delay_s"] < 0.06 and max(s["external_tau_nmse"][1:3]) < 0.05
    nominal = detect("nominal", contact_log, smoke_log, detector="residual")
    assert np.all(nominal.thresholds > oracle.thresholds)
    with h5py.File(tmp_path / "det.h5") as f:
        assert f.attrs["format"] == "racer5-detections" and json.loads(f.attrs["summary"]) == s
        assert f["alarm"].dtype == bool and f["alarm"].shape == f["tau_external_est"].shape == (len(f["time"]), 6)
        assert np.array_equal(f["contacts/delay_s"][()], oracle.contacts["delay_s"], equal_nan=True)


def test_a_pushed_log_calibrates_away_from_its_contacts(contact_log: Path, smoke_log: Path) -> None:
    """``pushed=True``: a log with contacts sets the thresholds on its samples away from them (the
    0.2 s after each included), on their time only; without it such a log is refused."""
    from racer5.learn.detect import load_detector, read_signals, run_detector

    data, oracle = read_signals(contact_log), load_detector("oracle", smoke_log)
    keep = away_from_contacts(data.truth["truth/contact"], data.episode, data.dt)
    result = run_detector(oracle, data, data, pushed=True)
    assert result.calibration_minutes == pytest.approx(keep.sum() * data.dt / 60)
    assert result.calibration_minutes < 0.9 * data.minutes  # about ten contacts and their 0.2 s left out
    estimate = oracle.estimate(data.q, data.qd, data.qdd, data.tau, data.episode, data.dt)
    assert np.all(result.thresholds <= np.abs(estimate[keep]).max(axis=0) * (1 + 1e-9))
    with pytest.raises(LearnError, match="contacts; calibrate on a contact-free log"):
        run_detector(oracle, data, data)


def test_detect_refuses_bad_input_in_one_line(
    capsys, contact_log: Path, smoke_log: Path, synthetic_log, tmp_path: Path
) -> None:
    """A calibration log with contacts, one of another robot, a rate or bandwidth out of range:
    exit 2, one line, no file."""
    out = tmp_path / "d.h5"
    other = synthetic_log("other.h5", edit=lambda c, a: a.update(mjcf=a["mjcf"].replace(
        '<mujoco model="racer5"', '<mujoco model="other_arm"')))  # fmt: skip
    older = synthetic_log("older.h5", edit=lambda c, a: a.pop("simulator_revision", None))  # revision 1
    heavier = tmp_path / "heavier.h5"  # the same arm's name and joints, another body (or payload) in its MJCF
    heavier.write_bytes(smoke_log.read_bytes())
    import h5py

    with h5py.File(heavier, "a") as f:
        f.attrs.modify("mjcf", f.attrs["mjcf"] + "\n<!-- a payload -->")
    cases = [
        (("--calibrate", str(contact_log)), "holds 10 contacts; calibrate on a contact-free log"),
        (("--calibrate", str(other)), "is a log of other_arm"),
        (("--calibrate", str(older)), "is a sweep of simulator revision 1"),
        (("--calibrate", str(smoke_log), "--false-alarms", "0"), "--false-alarms: 0 must be a positive rate"),
        (("--calibrate", str(smoke_log), "--observer-hz", "500"), "--observer-hz: 500 Hz is too fast"),
        (("--calibrate", str(smoke_log), "--observer-hz", "1e-9"), "the observer would follow no contact"),
        (("--calibrate", str(heavier)), "is a log of another arm or payload than"),
    ]
    from racer5.cli import main

    for extra, message in cases:
        code = main(["detect", "--model", "oracle", "--data", str(contact_log), "--out", str(out), *extra])
        err = capsys.readouterr().err
        assert code == 2 and not out.exists(), err
        assert err.count("\n") == 1 and message in err, err
    with pytest.raises(LearnError, match=r"--detector momentum: .* has no mass matrix"):
        from racer5.learn.checkpoint import save_checkpoint
        from racer5.learn.config import TrainConfig
        from racer5.learn.data import load_dataset
        from racer5.learn.train import train

        model = tmp_path / "mlp"
        save_checkpoint(train(load_dataset(str(smoke_log)), TrainConfig(arch="single", epochs=1)), model)
        assert detect(model, contact_log, smoke_log).detector == "residual"  # auto: a pure network's residual
        detect(model, contact_log, smoke_log, detector="momentum")


def test_the_benchmark_statistics_follow_their_definitions(contact_log: Path, smoke_log: Path) -> None:
    """F95 from a logistic law's own draws within 10% of its true 95% force; Wilson's interval of
    8 of 10 as tabulated (0.49-0.94); a benchmark row counts what the detection found."""
    from racer5.learn.contact_bench import bench_row, f95, f95_interval, wilson

    rng = np.random.default_rng(0)
    force = np.exp(rng.uniform(np.log(2.0), np.log(60.0), 4000))
    true95 = 20.0 * np.exp(math.log(19.0) / 3.0)  # P = sigmoid(3 (log F - log 20)) reaches 0.95 there
    detected = rng.random(4000) < 1 / (1 + np.exp(-3.0 * (np.log(force) - np.log(20.0))))
    assert f95(force, detected) == pytest.approx(true95, rel=0.1)
    assert f95(force, np.ones(4000, bool)) is None
    lo, hi = f95_interval(force[:400], detected[:400])  # 400 contacts: the interval holds the true F95
    assert lo < true95 < hi and hi / lo < 2.0 and f95_interval(force[:400], detected[:400]) == (lo, hi)
    assert f95_interval(force, np.ones(4000, bool)) is None
    # a few contacts, most missed: resamples with none detected are infinite, and the interval's top
    # is infinity, not NaN (a linear percentile between two infinities warned and gave NaN)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        few = f95_interval(np.array([5.0, 10.0, 20.0, 40.0]), np.array([False, False, False, True]))
    assert few is not None and few[1] == math.inf
    assert np.allclose(wilson(8, 10), (0.490, 0.943), atol=1e-3)
    row = bench_row("oracle", detect("oracle", contact_log, smoke_log))
    assert row["detected"] == row["contacts"] == sum(b["contacts"] for b in row["curve"])
    assert row["f95_n"] is None and row["false_alarms_per_10min"] == 0.0


def test_the_contact_benchmark_writes_its_rows_figures_and_section(smoke_log: Path, tmp_path: Path) -> None:
    """compare --contacts's benchmark on the smoke motion (its clean log reused): a row per model
    with the oracle finding at least as many contacts as the nominal model, the JSON, both figures,
    and the report's table naming every model."""
    from racer5.acquisition.config import load_config
    from racer5.learn.contact_bench import benchmark_contacts, contacts_markdown

    bench = benchmark_contacts(load_config(preset="smoke"), tmp_path, {"oracle": "oracle", "nominal": "nominal"},
                               clean_log=smoke_log, log=lambda line: None)  # fmt: skip
    oracle, nominal = bench.rows
    assert oracle["contacts"] == nominal["contacts"] >= 5 and oracle["detected"] >= nominal["detected"]
    assert json.loads((tmp_path / "results_contacts.json").read_text())[0]["model"] == "oracle"
    assert (tmp_path / "contacts.png").stat().st_size > 0 and (tmp_path / "contact_example.png").stat().st_size > 0
    text = contacts_markdown(bench)
    assert "| oracle | momentum |" in text and "| nominal | momentum |" in text
