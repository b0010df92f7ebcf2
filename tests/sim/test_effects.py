"""Friction, deadzone, saturation, sensors and their configuration."""

from __future__ import annotations

import numpy as np
import pytest

from racer5.config import ConfigError, from_mapping
from racer5.sim.effects import Effects, EffectsConfig, FrictionConfig
from racer5.sim.robot import joint_limits, load_model
from racer5.sim.sensors import Sensors, differentiate

LIMITS = joint_limits(load_model()).torque


@pytest.fixture(scope="module")
def effects() -> Effects:
    return Effects(EffectsConfig(), LIMITS)


def test_friction_has_a_stribeck_peak_above_coulomb(effects: Effects) -> None:
    cfg = effects.config.friction
    vs = np.array(cfg.stribeck_velocity)
    v = np.linspace(1e-4, 1, 5001)[:, None] * vs  # the low-speed region, up to v_s
    f = effects.friction(v)
    peak, v_peak = f.max(axis=0), v[f.argmax(axis=0), np.arange(6)]
    coulomb, viscous = np.array(cfg.coulomb_positive), np.array(cfg.viscous)
    assert np.all(peak - viscous * v_peak > 1.15 * coulomb)  # breakaway above Coulomb
    assert np.all(v_peak < vs)  # a true local maximum at low speed ...
    assert np.all(effects.friction(1.7 * vs[None])[0] < peak)  # ... then the Stribeck dip
    fast = effects.friction(np.full((1, 6), 3.0))[0]  # past it: Coulomb + viscous
    np.testing.assert_allclose(fast, coulomb + 3.0 * viscous, rtol=1e-3)


def test_friction_is_smooth_and_zero_through_zero_velocity(effects: Effects) -> None:
    v = np.linspace(-1e-3, 1e-3, 2001)[:, None] * np.ones(6)
    f = effects.friction(v)
    np.testing.assert_array_equal(effects.friction(np.zeros((1, 6))), 0.0)
    assert np.all(np.abs(np.diff(f, axis=0)) < 0.01 * np.max(np.abs(f)))  # no jump
    slope = np.diff(f, axis=0) / np.diff(v, axis=0)
    assert np.all(slope > 0)  # monotone through zero: it always opposes motion
    assert np.all(slope <= effects.max_friction_slope() * (1 + 1e-6))  # the bound is tight at 0


def test_friction_asymmetric_coulomb_levels(effects: Effects) -> None:
    cfg = effects.config.friction
    f_pos = effects.friction(np.full((1, 6), 2.0))[0] - 2.0 * np.array(cfg.viscous)
    f_neg = effects.friction(np.full((1, 6), -2.0))[0] + 2.0 * np.array(cfg.viscous)
    np.testing.assert_allclose(f_pos, cfg.coulomb_positive, rtol=1e-6)
    np.testing.assert_allclose(-f_neg, cfg.coulomb_negative, rtol=1e-6)
    assert f_pos[1] != -f_neg[1]  # joint 2 is asymmetric by default


def test_deadzone_moves_nothing_below_threshold_and_subtracts_above(effects: Effects) -> None:
    th = effects.deadzone_threshold
    np.testing.assert_array_equal(effects.deadzone(0.99 * th), 0.0)
    np.testing.assert_array_equal(effects.deadzone(-0.99 * th), 0.0)
    np.testing.assert_allclose(effects.deadzone(th + 2.0), 2.0)
    np.testing.assert_allclose(effects.deadzone(-th - 2.0), -2.0)


def test_deadzone_compensation_is_exact_beyond_its_band_and_continuous_through_zero(effects: Effects) -> None:
    band = np.array(effects.config.deadzone.compensation_band)
    x = np.linspace(-5, 5, 200001)[:, None] * np.ones(6)
    lifted = effects.compensate_deadzone(x)
    outside = np.abs(x) >= band
    np.testing.assert_allclose(effects.deadzone(lifted)[outside], x[outside], atol=1e-12)
    # continuous: on a 5e-5 N m grid the command never jumps (an exact inverse jumps by 2 threshold)
    slope = 1 + effects.deadzone_threshold / band
    assert np.all(np.abs(np.diff(lifted, axis=0)) <= 5e-5 * slope * (1 + 1e-9))
    np.testing.assert_array_equal(effects.compensate_deadzone(np.zeros(6)), 0.0)
    # inside the band the drive delivers less than asked, never more, and the same sign
    inside = ~outside
    delivered = effects.deadzone(lifted)
    assert np.all(np.abs(delivered[inside]) <= np.abs(x[inside]) + 1e-12)
    assert np.all(delivered[inside] * x[inside] >= 0)


def test_a_zero_compensation_band_is_the_exact_inverse() -> None:
    sharp = Effects(from_mapping(EffectsConfig, {"deadzone": {"compensation_band": 0.0}}), LIMITS)
    x = np.linspace(-5, 5, 101)[:, None] * np.ones(6)
    np.testing.assert_allclose(sharp.deadzone(sharp.compensate_deadzone(x)), x, atol=1e-12)


def test_saturation_clips_at_the_joint_torque_limits(effects: Effects) -> None:
    np.testing.assert_array_equal(effects.saturate(np.full(6, 1e4)), LIMITS)
    np.testing.assert_array_equal(effects.saturate(np.full(6, -1e4)), -LIMITS)
    off = Effects(from_mapping(EffectsConfig, {"saturation": {"enabled": False}}), LIMITS)
    assert np.all(off.saturate(np.full(6, 1e4)) == 1e4)


def test_effects_switch_off() -> None:
    off = Effects(EffectsConfig.ideal(), LIMITS)
    np.testing.assert_array_equal(off.friction(np.ones((3, 6))), 0.0)
    np.testing.assert_array_equal(off.deadzone(np.full(6, 0.1)), 0.1)


def test_position_sensor_noise_statistics() -> None:
    cfg = EffectsConfig().sensors
    sensors = Sensors(cfg, 0.002)
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, (200000, 6))
    err = sensors.encode(q, sensors.position_noise(rng, len(q))) - q
    expected = np.sqrt(np.square(cfg.position_noise) + np.square(cfg.encoder_resolution) / 12)
    np.testing.assert_allclose(err.std(axis=0), expected, rtol=0.02)
    np.testing.assert_allclose(err.mean(axis=0), 0, atol=5e-8)
    counts = sensors.encode(q, 0 * q) / np.array(cfg.encoder_resolution)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)  # whole counts


def test_torque_noise_statistics() -> None:
    cfg = EffectsConfig().sensors
    noise = Sensors(cfg, 0.002).torque_noise(np.random.default_rng(1), 100000)
    np.testing.assert_allclose(noise.std(axis=0), cfg.torque_noise, rtol=0.02)


def test_velocity_estimate_lags_by_the_documented_delay() -> None:
    dt, fc = 0.002, 80.0
    t = np.arange(0, 4, dt)
    ramp = 0.5 * t**2  # velocity t: a lag of tau shows as a constant offset of tau
    v = differentiate(ramp[:, None], dt, fc)[:, 0]
    lag = (t - v)[-100:].mean()
    assert lag == pytest.approx(dt / 2 + (1 - np.exp(-2 * np.pi * fc * dt)) ** -1 * dt - dt, rel=0.02)
    assert lag == pytest.approx(0.00215, abs=5e-5)  # "2.2 ms" in sim/sensors.py


def test_acceleration_estimate_lags_by_the_documented_delay() -> None:
    dt = 0.002
    sensors = Sensors(EffectsConfig().sensors, dt)
    t = np.arange(0, 4, dt)
    cubic = t**3 / 6  # acceleration t: a lag shows as a constant offset
    acc = sensors.acceleration(differentiate(cubic[:, None], dt, 80.0))[:, 0]
    lag = (t - acc)[-100:].mean()
    assert lag == pytest.approx(0.0086, abs=1e-4)  # "8.6 ms" in sim/sensors.py


@pytest.mark.parametrize(
    ("mapping", "message"),
    [
        (
            {"friction": {"viscous": [1, -1.0, 1, 1, 1, 1]}},
            r"friction.viscous.joint_2: -1 is out of range, allowed >= 0",
        ),
        ({"friction": {"viscous": {"joint_9": 1.0}}}, r"friction.viscous.joint_9: unknown joint"),
        ({"friction": {"viscous": "a lot"}}, r"friction.viscous: expected a number"),
        ({"friction": {"stiction": 1.0}}, r"friction.stiction: unknown field"),
        ({"sensors": {"velocity_cutoff_hz": 0}}, r"sensors.velocity_cutoff_hz: 0 is out of range"),
        (
            {"deadzone": {"threshold": [1, 1, 1, 1, 1, 100]}},
            r"deadzone.threshold.joint_6: 100 is out of range, allowed \[0, 9\]",
        ),
        ({"friction": {"enabled": "yes"}}, r"friction.enabled: expected true or false"),
    ],
)
def test_bad_effect_values_fail_at_load_with_one_line(mapping: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        Effects(from_mapping(EffectsConfig, mapping), LIMITS)
    assert "\n" not in str(info.value)


def test_per_joint_table_overrides_only_named_joints() -> None:
    cfg = from_mapping(FrictionConfig, {"viscous": {"joint_2": 9.0}})
    default = FrictionConfig().viscous
    assert cfg.viscous == (default[0], 9.0, *default[2:])
    assert from_mapping(FrictionConfig, {"viscous": 2}).viscous == (2.0,) * 6
