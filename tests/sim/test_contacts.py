"""Force pulses on the simulated arm (racer5.sim.contacts): the truth they log against an
independent recomputation, the servo's reaction, and a log without them unchanged."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import h5py
import mujoco
import numpy as np
import pytest

from racer5.acquisition.config import load_config
from racer5.acquisition.log import read_log
from racer5.acquisition.schema import CHANNELS
from racer5.config import ConfigError
from racer5.sim import contacts as ext
from racer5.sim.parts import TRUTH_PARTS
from racer5.sim.simulate import Reference, Simulator

HOME = np.array([0.0, 0.0, -np.pi / 2, 0.0, np.pi / 2, 0.0])


def _hold(seconds: float) -> Reference:
    q = np.tile(HOME, (round(seconds / 0.002), 1))
    return Reference(q, 0 * q, 0 * q)


def test_a_contact_log_holds_the_truth_recomputed_independently(contact_log: Path) -> None:
    """external_tau = J_p(q)^T f (mj_jac of the log's own MJCF at the logged point), the point on
    the flange, the parts minus external_tau summing to the motor torque, tau_inertial = M(q) qdd;
    every contact dataset as the channel table declares it, and the log says schema 4."""
    log = read_log(contact_log)
    assert log.attrs["schema_version"] == 4 and json.loads(log.attrs["config"])["contacts"]["enabled"]
    c = log["truth/contact"].astype(bool)
    events = ext.contact_events(c, log["episode"])
    assert len(events) >= 5 and c.mean() < 0.5
    model = mujoco.MjModel.from_xml_string(log.attrs["mjcf"])
    flange = model.site("attachment_site")
    assert set(np.unique(log["truth/contact_link"][c])) == {int(flange.bodyid[0])}
    assert np.all(log["truth/contact_link"][~c] == -1) and not log["truth/external_tau"][~c].any()
    data, jac = mujoco.MjData(model), np.zeros((3, model.nv))
    rows = np.flatnonzero(c)[::7]
    worst_tau = worst_point = worst_m = 0.0
    full = np.zeros((model.nv, model.nv))
    for i in rows:
        data.qpos[:] = log["truth/q"][i]
        mujoco.mj_forward(model, data)
        point = log["truth/contact_point"][i]
        mujoco.mj_jac(model, data, jac, None, point, int(log["truth/contact_link"][i]))
        worst_tau = max(worst_tau, np.abs(jac.T @ log["truth/contact_force"][i] - log["truth/external_tau"][i]).max())
        worst_point = max(worst_point, np.abs(point - data.site_xpos[flange.id]).max())
        mujoco.mj_fullM(model, data, full)
        worst_m = max(worst_m, np.abs(full @ log["truth/qdd"][i] - log["truth/tau_inertial"][i]).max())
    assert worst_tau < 1e-9 and worst_point < 1e-12 and worst_m < 1e-6
    force = np.linalg.norm(log["truth/contact_force"][c], axis=1)
    assert 9.0 < force.max() <= 100.0 and np.abs(log["truth/external_tau"][c]).max() > 5.0
    parts = sum(log[f"truth/{p}"] for p in TRUTH_PARTS)
    assert np.abs(parts - log["truth/external_tau"] - log["truth/tau"]).max() < 1e-9
    with h5py.File(contact_log) as f:
        for ch in (ch for ch in CHANNELS if ch.kind == "contact"):
            d = f[ch.name]
            assert d.dtype == ch.dtype and d.shape == (len(c), *ch.row_shape(6)) and d.attrs["units"] == ch.units


def test_a_pulse_moves_the_arm_and_the_servo_recovers() -> None:
    """A 100 N push down on the flange at a hold deflects the arm by millimetres of joint angle
    while it lasts; half a second after it ends the arm is back within 0.1 mrad of the pose."""
    sim = Simulator(contacts=ext.ContactConfig(enabled=True))
    pulse = ext.Pulse(start=250, rise=25, hold=150, fall=25, force_n=100.0, direction=(0.0, 0.0, -1.0), link=0)
    ref = _hold(2.0)
    rec = sim.closed_loop([ref], [np.random.default_rng(0)], [[pulse]])[0]
    quiet = sim.closed_loop([ref], [np.random.default_rng(0)])[0]
    assert rec["truth/contact"].sum() == 200
    deflection = np.abs(rec["truth/q"] - quiet["truth/q"])
    assert deflection[250:450, 1:3].max() > 1e-3  # shoulder and elbow give way
    assert deflection[700:, :].max() < 1e-4
    # 100 N down at the flange, 0.386 m in front of the shoulder axis at home: 38.6 N m
    assert np.allclose(rec["truth/external_tau"][300:400, 1], 38.6, atol=0.1)


def test_without_pulses_the_contact_path_changes_no_bit() -> None:
    """Contacts on but no pulse: the same bits as contacts off (xfrc_applied zero adds nothing),
    and a config whose [contacts] is off stores the JSON of one without the table."""
    ref, rng = _hold(0.4), np.random.default_rng
    on = Simulator(contacts=ext.ContactConfig(enabled=True)).closed_loop([ref], [rng(1)], [[]])[0]
    off = Simulator().closed_loop([ref], [rng(1)])[0]
    for name, values in off.channels.items():
        assert np.array_equal(values, on[name]), name
    assert not on["truth/contact"].any()
    plain = load_config(preset="smoke")
    assert load_config(preset="smoke", contacts={"enabled": False}).to_json() == plain.to_json()
    assert "contacts" not in json.loads(plain.to_json())


def test_pulses_are_drawn_inside_their_episode_from_their_own_stream() -> None:
    cfg = ext.ContactConfig(enabled=True, rate_per_min=120.0, force_range_n=(20.0, 30.0))
    pulses = ext.plan_pulses(cfg, 30000, 0.002, 1, ext.pulse_rng(3, 7))
    assert pulses == ext.plan_pulses(cfg, 30000, 0.002, 1, ext.pulse_rng(3, 7))
    assert pulses != ext.plan_pulses(cfg, 30000, 0.002, 1, ext.pulse_rng(3, 8))
    assert 40 <= len(pulses) <= 200  # 120 a minute over a minute, less the pulses' own time
    stops = [p.stop for p in pulses]
    assert all(b.start >= a.stop for a, b in itertools.pairwise(pulses))
    assert max(stops) <= 30000 - ext.END_MARGIN_S / 0.002
    peaks = [p.profile().max() for p in pulses]
    assert 20.0 <= min(peaks) and max(peaks) <= 30.0


@pytest.mark.parametrize(
    ("contacts", "mode", "message"),
    [
        ({"enabled": True, "force_range_n": [10.0, 600.0]}, None, "force_range_n: 600 N on link_6 needs"),
        ({"enabled": True, "links": ["link_9"]}, None, "'link_9' is not a body of the arm"),
        ({"enabled": True, "force_range_n": [50.0, 10.0]}, None, "must be [low, high]"),
        ({"enabled": True}, "ideal", "need mode closed-loop"),
    ],
)
def test_bad_contacts_are_one_line(contacts: dict, mode: str | None, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        config = load_config(preset="smoke", contacts=contacts, mode=mode)
        Simulator(contacts=config.contacts)
