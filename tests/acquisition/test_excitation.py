"""The optimised excitation (--protocol excitation-optimal): the criterion against closed forms, the
plan inside every limit at every sample, collision-free on MuJoCo's contacts, deterministic."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from racer5.acquisition import excitation as ex
from racer5.acquisition.config import SweepConfig, config_from_json, load_config
from racer5.acquisition.protocol import episode_reference, plan_criterion, plan_sweep
from racer5.config import ConfigError
from racer5.sim.dynamics import RigidBodyModel
from racer5.sim.regressor import regressor
from racer5.sim.robot import home_pose, load_model, model_xml

# A small optimisation (a few seconds): the smoke preset with few harmonics, instants and iterations.
SMALL = {"iterations": 6, "harmonics": 3, "samples": 24, "episodes": 3, "paths": 2}


@pytest.fixture(scope="module")
def optimal():
    config = load_config(preset="smoke", protocol="excitation-optimal", excitation=SMALL)
    limits = config.robot_limits()
    return config, limits, plan_sweep(config, limits)


def test_the_criterion_is_the_log_volume_of_unit_columns() -> None:
    """Orthogonal columns: 0 and condition 1 whatever their lengths; a dependent column: -inf; a
    column's scale changes nothing; the gradient matches finite differences."""
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.standard_normal((40, 5)))
    assert ex._logdet(q * [1, 2, 3, 4, 5]) == pytest.approx((0.0, 1.0), abs=1e-9)
    y = rng.standard_normal((40, 5))
    value, grad = ex._logdet_gradient(y)
    assert ex._logdet(y)[0] == pytest.approx(value, rel=1e-9)
    assert ex._logdet(y * [1, 10, 1e3, 1, 1])[0] == pytest.approx(value, rel=1e-9)
    two = np.array([[1.0, 1.0], [0.0, math.sqrt(3.0)]]) / [1.0, 2.0]  # columns at 60 degrees: det = sin^2
    assert ex._logdet(two)[0] == pytest.approx(2 * math.log(math.sin(math.pi / 3)), rel=1e-12)
    assert ex._logdet(np.column_stack([y[:, 0], 2 * y[:, 0]]))[0] < -50
    step = np.zeros_like(y)
    step[3, 2] = 1e-6
    assert (ex._logdet_gradient(y + step)[0] - value) / 1e-6 == pytest.approx(grad[3, 2], rel=1e-4)


def test_the_base_columns_span_the_whole_regressor() -> None:
    """As many columns as the regressor's numerical rank on random states, and the same rank."""
    model = RigidBodyModel.from_mujoco(load_model())
    cols = ex.base_columns(model)
    rng = np.random.default_rng(3)
    y = regressor(model, rng.uniform(-3, 3, (200, 6)), rng.standard_normal((200, 6)), rng.standard_normal((200, 6)))
    y = y.reshape(-1, y.shape[2])
    s = np.linalg.svd(y, compute_uv=False)
    rank = int(np.sum(s > 1e-9 * s[0]))
    assert len(cols) == rank == 64  # 40 base parameters of the links and rotors, 24 friction terms
    sub = np.linalg.svd(y[:, cols], compute_uv=False)
    assert int(np.sum(sub > 1e-9 * s[0])) == rank


def test_the_base_regressor_is_the_regressors_columns_bit_for_bit() -> None:
    model = RigidBodyModel.from_mujoco(load_model(payload_kg=1.0))
    rng = np.random.default_rng(1)
    q, qd, qdd = rng.standard_normal((3, 40, 6))
    full = regressor(model, q, qd, qdd)
    for cols in (ex.base_columns(model), np.arange(full.shape[2])):
        assert np.array_equal(ex.base_regressor(model, q, qd, qdd, cols), full[:, :, cols])


def test_contacts_are_the_arms_own_geometry_and_the_floor() -> None:
    contact = ex.ContactCheck(model_xml(0.0))
    assert contact.contacts(home_pose(load_model())) == []
    assert contact.contacts(np.zeros(6)) == []
    assert "link_4 and link_6" in contact.contacts(np.array([0, 0, 0, 0, 2.1, 0]))  # the wrist folded back
    assert any("the floor" in c for c in contact.contacts(np.array([0, 2.3, 0, 0, 0, 0])))  # reaching down


def test_the_plan_keeps_every_limit_at_every_sample_and_touches_nothing(optimal) -> None:
    config, limits, plan = optimal
    model = RigidBodyModel.from_mujoco(load_model())
    contact = ex.ContactCheck(config.robot_xml())
    top = max(config.speed_levels)
    for ep in plan.episodes:
        ref = episode_reference(ep, config, limits)[0]
        level = config.speed_levels[ep.speed_level]
        assert np.array_equal(ref.q[0], ep.start) and np.allclose(ref.q[-1], ep.start, atol=1e-12)
        assert np.allclose(ref.qd[[0, -1]], 0, atol=1e-12) and np.allclose(ref.qdd[[0, -1]], 0, atol=1e-9)
        assert np.all(ref.q >= limits.position_lower) and np.all(ref.q <= limits.position_upper)
        # every level's speed within its own; lower levels run the top level's path slowed down
        assert np.all(np.abs(ref.qd).max(axis=0) <= level * limits.speed * (1 + 1e-9))
        assert np.all(np.abs(ref.qdd).max(axis=0) <= config.acceleration_fraction * limits.acceleration * (1 + 1e-9))
        tau = model.inverse(ref.q, ref.qd, ref.qdd)
        assert np.all(np.abs(tau).max(axis=0) <= config.excitation.torque_fraction * limits.torque)
        assert ep.rate == pytest.approx(level / top, rel=0.01)
        assert all(contact.contacts(q) == [] for q in ref.q[::5])
    assert len({id(ep.path) for ep in plan.episodes}) == SMALL["paths"]


def test_the_optimised_path_beats_its_own_start_and_is_deterministic(optimal) -> None:
    config, limits, plan = optimal
    reached = json.loads(plan.attributes["excitation_criterion"])
    assert reached == plan_criterion(plan.episodes, config, limits)
    assert reached["name"] == "log-det" and reached["parameters"] == 64
    # the same paths again (any worker count: the plan is made once, in the parent)
    again = plan_sweep(config, limits)
    for a, b in zip(plan.episodes, again.episodes, strict=True):
        assert np.array_equal(a.path.coefficients, b.path.coefficients) and a.rate == b.rate
    # its start (one iteration from the same seeded coefficients) scores lower on the same scale
    start = load_config(preset="smoke", protocol="excitation-optimal", excitation={**SMALL, "iterations": 1})
    assert json.loads(plan_sweep(start, limits).attributes["excitation_criterion"])["value"] < reached["value"] - 5


def test_a_path_that_cannot_keep_its_limits_is_refused_naming_the_joint() -> None:
    config = load_config(preset="smoke", protocol="excitation-optimal",
                         excitation={**SMALL, "iterations": 2, "torque_fraction": 0.02, "paths": 1})  # fmt: skip
    with pytest.raises(ex.ExcitationError, match=r"^excitation-optimal: joint_\d leaves its torque limit") as e:
        plan_sweep(config, config.robot_limits())
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("periods", 0, "excitation.periods: 0 is out of range"),
        ("torque_fraction", float("nan"), "excitation.torque_fraction: nan is not a finite number"),
        ("position_margin", -1.0, "excitation.position_margin: -1 is out of range"),
        ("paths", 0, "excitation.paths: 0 is out of range"),
        ("samples", 2, "excitation.samples: 2 is out of range"),
        ("iterations", 0, "excitation.iterations: 0 is out of range"),
    ],
)
def test_bad_excitation_fields_are_one_line(field: str, value: float, message: str) -> None:
    with pytest.raises(ConfigError, match=f"^{message}"):
        load_config(preset="smoke", excitation={field: value})


def test_a_config_without_the_new_fields_stores_as_before() -> None:
    """The fields added since schema 2 are left out of the log's config at their defaults (so such a
    log is bit for bit today's) and read back as the defaults."""
    text = load_config(preset="demo").to_json()
    data = json.loads(text)
    assert "robot_time_s" not in data and "mix" not in data and "periods" not in data["excitation"]
    assert config_from_json(text) == load_config(preset="demo") == SweepConfig()
    changed = load_config(preset="demo", robot_time_s=100.0, excitation={"paths": 2})
    assert config_from_json(changed.to_json()) == changed


def test_an_optimal_sweep_writes_its_criterion_and_info_shows_it(tmp_path: Path, capsys) -> None:
    from racer5.cli import main

    cfg = tmp_path / "optimal.toml"
    cfg.write_text("mode = 'ideal'\n[excitation]\n" + "".join(f"{k} = {v}\n" for k, v in SMALL.items()))
    out = tmp_path / "optimal.h5"
    assert main(["sweep", "--preset", "smoke", "--config", str(cfg), "--protocol", "excitation-optimal",
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["excitation_criterion"]["name"] == "log-det" and info["protocol"] == "excitation-optimal"
    assert info["provenance"]["schema_version"] == 3
    assert main(["info", str(out)]) == 0
    assert "excitation criterion: log-det" in capsys.readouterr().out
