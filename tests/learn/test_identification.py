"""Physically consistent identification: the log-Cholesky map, an exact fit of an exact law, the parts
on a test log it never saw against least squares and the truth, and ``racer5 identify``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from racer5.acquisition.config import load_config
from racer5.acquisition.runner import run_sweep
from racer5.cli import main
from racer5.learn.data import load_dataset
from racer5.learn.errors import LearnError
from racer5.learn.identification import Problem, is_physical, pseudo_inertia, standard_from_pseudo
from racer5.learn.physics import (
    IdentifiedModel,
    LeastSquaresModel,
    _rigid,
    identify,
    identify_least_squares,
    load_physics,
    prior_from_dict,
    torque_on,
)
from racer5.sim.effects import Effects, EffectsConfig
from racer5.sim.robot import joint_limits, load_model, model_xml

# Trained on the smoke sweep (closed loop, every effect on, 16 s of robot time), scored on an excitation
# sweep of another seed: per part the mean over joints of MSE / variance of the true part (joints where
# the part is >= 0.01% of the torque's variance). Measured 2026-12-22: 0.098 / 0.0007 / 0.102 / 0.0055
# (inertial, Coriolis, gravity, friction); the oracle on the same measured inputs 0.097 / 0.000 / 0.000 /
# 0.0001. Bounds about 1.5x (docs/regression.md has the demo-trained numbers and least squares'). Gravity
# and friction were 0.011 / 0.0015 before the servo's velocity loop followed the reference's speed as its
# estimate reads it (sim/servo.py): on the changed smoke log the fit puts joint 4's gravity (0.8% of its
# torque's variance, left mostly to the prior by this grid) 6 mm of link 4's CoM off (nMSE 0.40 against
# 0.04; 0.40 against 0.09 on seed 5 too): the mean over joints is that joint's.
PART_BOUNDS = {"inertial": 0.15, "coriolis": 0.002, "gravity": 0.15, "friction": 0.008}


@pytest.fixture(scope="module")
def excitation_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("identify") / "excitation.h5"
    run_sweep(load_config(preset="smoke", protocol="excitation", seed=1), out, progress=False)
    return out


@pytest.fixture(scope="module")
def identified_dir(tmp_path_factory: pytest.TempPathFactory, smoke_log: Path) -> Path:
    out = tmp_path_factory.mktemp("identify") / "model"
    assert main(["identify", str(smoke_log), "--out", str(out)]) == 0
    return out


def test_every_log_cholesky_point_is_a_physical_body() -> None:
    rng = np.random.default_rng(0)
    start = np.array([3.0, 0.3, -0.1, 0.6, 0.5, 0.01, -0.02, 0.45, 0.03, 0.2, 0.2, 0.4, 0.1])
    problem = Problem(rng.normal(size=(300, 13)), rng.normal(size=(100, 3)), rng.normal(size=(100, 3)), start, 1)
    np.testing.assert_allclose(standard_from_pseudo(pseudo_inertia(start[:10])), start[:10], atol=1e-15)
    np.testing.assert_allclose(problem._z(problem.x0())[:13], start, rtol=1e-12)  # V = 1: the start model
    for _ in range(200):
        theta = problem._z(rng.normal(0.0, 2.0, problem.x0().shape))[:10]
        assert is_physical(theta)
        inertia = np.array([[theta[4], theta[5], theta[6]], [theta[5], theta[7], theta[8]],
                            [theta[6], theta[8], theta[9]]])  # fmt: skip
        eig = np.linalg.eigvalsh(inertia)
        assert theta[0] > 0 and eig[0] > 0 and eig[2] <= eig[0] + eig[1] + 1e-12  # the triangle inequality
    # the entropic prior is the Bregman log-det divergence of the pseudo-inertias
    x = rng.normal(0.0, 0.5, problem.x0().shape)
    j, j0 = pseudo_inertia(problem._z(x)[:10]), pseudo_inertia(start[:10])
    divergence = np.trace(np.linalg.solve(j0, j)) - np.log(np.linalg.det(np.linalg.solve(j0, j))) - 4
    v = problem._v(x)[0]
    assert np.sum(v * v) - 2 * np.sum(x[:4]) - 4 == pytest.approx(divergence, rel=1e-9)


def test_the_objectives_gradient_is_exact() -> None:
    from scipy.optimize import approx_fprime

    rng = np.random.default_rng(1)
    start = np.array([2, 0.1, 0.2, 0.3, 0.5, 0.01, 0.02, 0.6, 0.03, 0.4, 1, 0, 0, 0.1, 0.1, 0, 0, 0.1, 0, 0.05,
                      0.1, 0.2, 0.3])  # fmt: skip
    problem = Problem(rng.normal(size=(1500, 23)), rng.normal(size=(500, 3)), rng.normal(size=(500, 3)), start, 2, 1e-2)
    problem.search(problem.x0())
    x = rng.normal(0.0, 0.3, problem.x0().shape)
    x[problem.p :] = np.abs(x[problem.p :])
    numeric = approx_fprime(x, lambda v: problem.objective(v)[0], 1e-7)
    np.testing.assert_allclose(problem.objective(x)[1], numeric, rtol=1e-4, atol=1e-4)


def _exact_law(seed: int) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.random.Generator]:
    """The Racer-5's MJCF, 1500 random states and their noise-free torque: the true rigid body, the
    friction (Stribeck included) and the drive's deadzone compensation; and the generator, to go on."""
    mjcf = model_xml()
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.5, 1.5, (1500, 6))
    qd, qdd = rng.normal(0, 0.8, q.shape), rng.normal(0, 4.0, q.shape)
    effects = Effects(EffectsConfig(), joint_limits(load_model(xml=mjcf)).torque)
    tau = effects.compensate_deadzone(_rigid(mjcf).inverse(q, qd, qdd) + effects.friction(qd))
    return mjcf, q, qd, qdd, tau, rng


def test_an_exact_law_is_recovered_physically() -> None:
    """Noise-free torques of the true rigid body, friction (Stribeck included) and the drive's deadzone
    compensation on random states: the friction and deadzone come back, every link stays physical."""
    mjcf, q, qd, qdd, tau, _ = _exact_law(2)
    model = identify(mjcf, q, qd, qdd, tau, prior_weight=1e-6)
    true = EffectsConfig()
    f = model.friction
    np.testing.assert_allclose(f["coulomb_positive"], true.friction.coulomb_positive, rtol=0.05)
    np.testing.assert_allclose(f["viscous"], true.friction.viscous, rtol=0.05)
    np.testing.assert_allclose(f["deadzone_threshold"], true.deadzone.threshold, rtol=0.1)
    # the law's velocities and the band lie between grid points (0.05 and 0.15 rad/s between 0.030, 0.055 and
    # 0.101, 0.174): the grid's best point polished within its cell finds them (the grid alone: 0.0549, 0.1745)
    np.testing.assert_allclose(f["smoothing_velocity"], true.friction.smoothing_velocity, rtol=0.01)
    np.testing.assert_allclose(f["stribeck_velocity"], true.friction.stribeck_velocity, rtol=0.01)
    np.testing.assert_allclose(model.deadzone["compensation_band"], true.deadzone.compensation_band, rtol=0.1)
    pred = model.predict(q, qd, qdd)
    assert np.max(np.mean((pred - tau) ** 2, axis=0) / tau.var(axis=0)) < 1e-3
    assert all(is_physical(np.asarray(model.theta[10 * k : 10 * k + 10])) for k in range(6))
    with pytest.raises(LearnError, match="50 training rows, at least 100"):
        identify(mjcf, q[:50], qd[:50], qdd[:50], tau[:50])


def test_the_prior_weighs_less_against_more_robot_time() -> None:
    """The prior's weight is fixed up to PRIOR_SECONDS of data and falls as 1/time beyond, so the same
    rows standing for a longer log lean less on the start model: a smaller data residual, farther
    from the start; ``identify`` records the weight and the time."""
    from racer5.learn.identification import PRIOR_SECONDS, PRIOR_WEIGHT, prior_weight

    assert prior_weight(None) == prior_weight(1.0) == prior_weight(PRIOR_SECONDS) == PRIOR_WEIGHT
    assert prior_weight(10 * PRIOR_SECONDS) == pytest.approx(PRIOR_WEIGHT / 10)
    assert prior_weight(float("nan")) == PRIOR_WEIGHT
    mjcf, q, qd, qdd, tau, rng = _exact_law(4)
    noisy = tau + rng.normal(0, 1, tau.shape) * 0.05 * tau.std(axis=0)
    short, long = (identify(mjcf, q, qd, qdd, noisy, seconds=s) for s in (PRIOR_SECONDS, 1000 * PRIOR_SECONDS))
    assert short.fit["prior_weight_per_residual"] == PRIOR_WEIGHT and short.fit["robot_seconds"] == PRIOR_SECONDS
    assert long.fit["prior_weight_per_residual"] == pytest.approx(PRIOR_WEIGHT / 1000)
    assert long.fit["data_nmse"] < short.fit["data_nmse"]
    rotor = np.asarray(long.theta[-6:]) / np.asarray(short.theta[-6:])
    assert np.abs(rotor - 1).max() > 0.01  # what the prior held, the data now move


def test_the_robot_time_counts_each_episode_at_its_own_sample_rate() -> None:
    """Rows of logs sampled at 2 ms and 10 ms (episodes unique across them) stand for each row's own
    step; a subsample stands for its share; single-sample episodes for nothing."""
    from types import SimpleNamespace

    from racer5.learn.physics import robot_seconds

    time = np.concatenate([np.arange(500) * 0.002, np.arange(100) * 0.01, [7.0]])
    episode = np.concatenate([np.zeros(500, int), np.ones(100, int), [2]])
    data = SimpleNamespace(time=time, episode=episode)
    assert robot_seconds(data, np.arange(601)) == pytest.approx(500 * 0.002 + 100 * 0.01)
    assert robot_seconds(data, np.arange(0, 600, 2)) == pytest.approx(250 * 0.002 + 50 * 0.01)
    assert robot_seconds(data, np.array([600])) is None


def test_a_polish_the_held_out_rows_do_not_confirm_is_refused() -> None:
    """The polish of a grid point is kept only where the held-out rows' residual falls with it by more
    than the margin, and not tried without rows to check on."""
    from racer5.learn.identification import POLISH_MARGIN, _polished

    grids = (np.geomspace(0.01, 1.0, 5),)
    start = np.array([0.1])
    fit_better = lambda v, part: abs(np.log(v[0] / 0.13)) if part == "fit" else 1.0  # noqa: E731 (held: flat)
    assert _polished(fit_better, start, grids, check=True)[0] == 0.1  # the held-out rows do not agree
    both = lambda v, part: abs(np.log(v[0] / 0.13)) + 1.0  # noqa: E731
    assert _polished(both, start, grids, check=True)[0] == pytest.approx(0.13, rel=0.02)
    assert _polished(both, start, grids, check=False)[0] == 0.1  # nothing to check on: the grid point
    tiny = lambda v, part: 1.0 - 0.1 * POLISH_MARGIN * (v[0] > 0.11)  # noqa: E731 (under the margin)
    assert _polished(tiny, start, grids, check=True)[0] == 0.1
    far = lambda v, part: abs(np.log(v[0] / 0.9)) + 1.0  # noqa: E731 (beyond the cell: half a step at most)
    assert _polished(far, start, grids, check=True)[0] == pytest.approx(0.1 * np.sqrt(np.sqrt(10)), rel=1e-6)


def _part_nmse(model, data) -> dict[str, float]:
    rows = np.arange(len(data))
    truth, s = data.parts_of(rows), data.joint_state(rows)
    parts = model.parts(s[:, 0], s[:, 1], s[:, 2])
    var = data.y.var(axis=0)
    out = {}
    for k, t in truth.items():
        pv = t.var(axis=0)
        scored = pv >= 1e-4 * var
        out[k] = float(np.mean((((parts[k] - t) ** 2).mean(axis=0) / np.where(scored, pv, 1.0))[scored]))
    return out


def test_the_parts_hold_on_a_test_log_least_squares_gets_wrong(identified_dir, smoke_log, excitation_log) -> None:
    model, payload = load_physics(identified_dir)
    assert isinstance(model, IdentifiedModel) and payload["report"]["truth"]
    test = load_dataset(str(excitation_log), parts=True)
    consistent = _part_nmse(model, test)
    for part, bound in PART_BOUNDS.items():
        assert consistent[part] < bound, (part, consistent)
    data = load_dataset(str(smoke_log))
    s = data.joint_state()
    ls = identify_least_squares(data.attrs["mjcf"], s[:, 0], s[:, 1], s[:, 2], data.y)
    least = _part_nmse(ls, test)
    assert all(least[p] > 10 * consistent[p] for p in PART_BOUNDS), least
    links = payload["report"]["links"]
    assert all(link["physical"] for link in links) and max(abs(link["mass_error_pct"]) for link in links) < 12
    assert max(link["com_error_mm"] for link in links) < 10
    assert not all(is_physical(np.asarray(ls.theta[10 * k : 10 * k + 10])) for k in range(6))  # some link is not
    friction = payload["report"]["friction"]
    assert friction["identified"]["coulomb_positive"][0] == pytest.approx(6.0, rel=0.2)  # truth 6 N m


def test_identify_writes_a_checkpoint_predict_and_feedforward_take(identified_dir, smoke_log, tmp_path, capsys) -> None:
    from racer5.learn.checkpoint import feedforward_model
    from racer5.learn.predict import predict_log

    model, payload = load_physics(identified_dir)
    data = load_dataset(str(smoke_log))
    seconds = len(data) * float(data.attrs["sample_period"])  # every row of the log: its robot time sets the prior
    assert payload["report"]["fit"]["robot_seconds"] == pytest.approx(seconds)
    p = predict_log(identified_dir, str(smoke_log))
    np.testing.assert_allclose(p.torque, torque_on(model, data))
    assert p.model == "identified" and p.metrics["test_mse_truth"] < 0.1
    label, function = feedforward_model(identified_dir)
    assert label.startswith("checkpoint:") and "#sha256:" in label
    s = data.joint_state(np.arange(5))
    np.testing.assert_allclose(function(s[:, 0], s[:, 1], s[:, 2]), model.predict(s[:, 0], s[:, 1], s[:, 2]))
    capsys.readouterr()
    assert main(["identify", str(smoke_log), "--out", str(identified_dir)]) == 2  # exists: --force
    assert "exists" in capsys.readouterr().err


def test_identify_refuses_bad_input_in_one_line_writing_nothing(smoke_log, tmp_path, capsys) -> None:
    import h5py

    text = tmp_path / "notes.txt"
    text.write_text("not a log")
    bare = tmp_path / "bare.h5"
    bare.write_bytes(smoke_log.read_bytes())
    with h5py.File(bare, "a") as f:
        del f.attrs["mjcf"]
    for log, message in ((text, "notes.txt"), (bare, "mjcf")):
        out = tmp_path / f"out-{log.stem}"
        capsys.readouterr()
        assert main(["identify", str(log), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("racer5: error:") and message in err and "\n" not in err
        assert not out.exists()


def test_a_saved_model_of_either_kind_and_an_old_checkpoint_load() -> None:
    mjcf = model_xml()
    rng = np.random.default_rng(3)
    q, qd, qdd = rng.uniform(-1, 1, (400, 6)), rng.normal(0, 1, (400, 6)), rng.normal(0, 3, (400, 6))
    tau = _rigid(mjcf).inverse(q, qd, qdd) + 2.0 * np.tanh(qd / 0.02)
    ls = identify_least_squares(mjcf, q, qd, qdd, tau)
    old = {**ls.to_dict(), "kind": "identified"}  # what a 0.2 checkpoint's least-squares prior says
    for d in (ls.to_dict(), old):
        again = prior_from_dict(json.loads(json.dumps(d)))
        assert isinstance(again, LeastSquaresModel) and again.name == "identified-ls"
        np.testing.assert_array_equal(again.predict(q, qd, qdd), ls.predict(q, qd, qdd))
    consistent = identify(mjcf, q, qd, qdd, tau)
    d = json.loads(json.dumps(consistent.to_dict()))
    assert d["kind"] == "identified" and d["form"] == "consistent"
    again = prior_from_dict(d)
    assert isinstance(again, IdentifiedModel)
    np.testing.assert_array_equal(again.predict(q, qd, qdd), consistent.predict(q, qd, qdd))
    for bad in ({**d, "friction": {**d["friction"], "viscous": [1.0]}}, {**d, "theta": d["theta"][:-1]}):
        with pytest.raises(LearnError, match="not a valid saved torque model"):
            prior_from_dict(bad)


def test_the_fit_differentiates_the_measured_positions_without_lag(smoke_log) -> None:
    """The log's velocity and acceleration are the servo's causal estimates (they lag); identification
    differentiates the measured positions offline, zero phase: closer to the truth's on every joint."""
    from racer5.learn.data import FeatureSpec
    from racer5.learn.physics import offline_state

    measured = load_dataset(str(smoke_log))
    truth = load_dataset(str(smoke_log), FeatureSpec(inputs="truth", targets="truth"))
    rows = np.arange(0, len(measured), 7)
    q, qd, qdd = offline_state(measured, rows)
    logged, exact = measured.joint_state(rows), truth.joint_state(rows)
    np.testing.assert_array_equal(q, logged[:, 0])  # the positions are the log's own
    # measured: the velocity's RMS error 0.82-0.87 of the log's, the acceleration's 0.24-0.63
    for k, ours, factor in ((1, qd, 0.9), (2, qdd, 0.7)):
        err_ours = np.sqrt(np.mean((ours - exact[:, k]) ** 2, axis=0))
        err_log = np.sqrt(np.mean((logged[:, k] - exact[:, k]) ** 2, axis=0))
        assert np.all(err_ours < factor * err_log), (k, err_ours, err_log)


def test_rows_no_fit_can_learn_an_arm_from_are_refused() -> None:
    """No joint moving, no torque at all, torques far beyond the actuators' limits (another unit):
    one line each, before any fit (session 16's break test wrote a checkpoint of the prior for each)."""
    mjcf = model_xml()
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.uniform(-1, 1, (400, 6)), rng.normal(0, 1, (400, 6)), rng.normal(0, 3, (400, 6))
    tau = _rigid(mjcf).inverse(q, qd, qdd)
    cases = [
        ((q, 0 * qd, 0 * qdd, tau), "no joint moves in the training rows"),
        ((q, qd, qdd, 0 * tau), "torques are all zero"),
        ((q, qd, qdd, 1e3 * tau), "x its actuator's limit of"),
    ]
    for fit in (identify, identify_least_squares):
        for args, message in cases:
            with pytest.raises(LearnError, match=message):
                fit(mjcf, *args)


def test_identify_refuses_a_damaged_or_mixed_set_of_logs(smoke_log, tmp_path, capsys) -> None:
    """Logs of two arms (or payloads: the payload's body is in the MJCF), a log given twice, a time
    that does not rise, rows of an episode the table lacks, an empty --out: one line, exit 2, nothing
    written."""
    import h5py

    def copy(name: str, edit) -> Path:
        p = tmp_path / name
        p.write_bytes(smoke_log.read_bytes())
        with h5py.File(p, "a") as f:
            edit(f)
        return p

    other = copy("other.h5", lambda f: f.attrs.modify("mjcf", f.attrs["mjcf"] + "\n<!-- heavier link 3 -->"))

    def backwards(f) -> None:
        t = f["time"][:]
        t[1:3] = t[2:0:-1]
        f["time"][:] = t

    def renumbered(f) -> None:
        f["episode"][:] = 99

    cases = [
        ([smoke_log, other], "is a log of another arm or payload than"),
        ([smoke_log, Path(str(smoke_log).replace("/", "//"))], "is given twice"),
        ([copy("back.h5", backwards)], "does not rise"),
        ([copy("renumbered.h5", renumbered)], "is not in its log's episode table"),
    ]
    for logs, message in cases:
        out = tmp_path / "out"
        capsys.readouterr()
        assert main(["identify", *map(str, logs), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
        assert not out.exists()
    assert main(["identify", str(smoke_log), "--out", ""]) == 2
    assert "--out: an empty path" in capsys.readouterr().err


def test_a_checkpoint_holding_a_nan_or_of_a_newer_version_is_refused(smoke_log, tmp_path, capsys) -> None:
    model = tmp_path / "id"
    assert main(["identify", str(smoke_log), "--out", str(model)]) == 0
    saved = json.loads((model / "physics.json").read_text())
    for name, edit, message in (
        ("nan", lambda d: d["model"]["theta"].__setitem__(0, float("nan")), "theta holds a NaN or infinite value"),
        ("friction", lambda d: d["model"]["friction"]["viscous"].__setitem__(1, float("inf")), "viscous holds a NaN"),
        ("newer", lambda d: d.__setitem__("version", 99), "a physics checkpoint of version 99"),
    ):
        bad = tmp_path / name
        bad.mkdir()
        d = json.loads(json.dumps(saved))
        edit(d)
        (bad / "physics.json").write_text(json.dumps(d))  # json writes NaN and Infinity
        capsys.readouterr()
        assert main(["predict", "--model", str(bad), "--data", str(smoke_log)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
