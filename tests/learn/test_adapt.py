"""adapt: a payload nobody told the model about, found from a short excitation: exactly where the
residual is the payload's, within the targets on a simulated log, refused where it cannot be."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from racer5.acquisition.config import load_config
from racer5.acquisition.runner import run_sweep
from racer5.errors import UserError
from racer5.learn.adapt import PAYLOAD_FILE, fit_payload, linear_rows, model_drive, payload_columns, read_payload_file
from racer5.learn.errors import LearnError
from racer5.sim.dynamics import RigidBodyModel
from racer5.sim.payload import Payload, payload_body, payload_torque
from racer5.sim.robot import load_model, model_xml

TOOL = Payload(1.7, (0.02, -0.01, 0.05), (0.003, 0.004, 0.002, 0.0001, 0.0002, -0.0001))


def test_a_residual_that_is_the_payloads_gives_the_payload_exactly() -> None:
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.uniform(-1.5, 1.5, (3, 3000, 6))
    xml = model_xml(0.0)
    residual = payload_torque(RigidBodyModel.from_mujoco(load_model()), payload_body(xml), TOOL, q, qd, qdd)
    base = np.full_like(residual, 500.0)  # far from any sign change of the deadzone
    fit = fit_payload(payload_columns(xml, q, qd, qdd), residual, base, np.ones(6))
    assert fit.payload.mass_kg == pytest.approx(TOOL.mass_kg, rel=1e-6)
    np.testing.assert_allclose(fit.payload.com_m, TOOL.com_m, atol=1e-6)
    np.testing.assert_allclose(fit.payload.inertia, TOOL.inertia, atol=2e-5)  # the entropic prior's pull, barely
    assert fit.residual_nmse[1] < 1e-8


@pytest.fixture(scope="module")
def loaded_excitation(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """30 s of random excitation with a 2 kg payload (a point mass at the flange)."""
    out = tmp_path_factory.mktemp("adapt") / "payload.h5"
    config = load_config(preset="smoke", protocol="excitation", payload_kg=2.0, seed=0)
    from dataclasses import replace

    run_sweep(replace(config, excitation=replace(config.excitation, episodes=3)), out, progress=False)
    return out


def test_the_unloaded_arms_exact_model_finds_the_payload_within_the_targets(loaded_excitation: Path) -> None:
    from racer5.learn.data import load_dataset
    from racer5.learn.physics import OracleModel

    data = load_dataset([str(loaded_excitation)])
    base = OracleModel(model_xml(0.0), json.loads(data.attrs["config"])["effects"])
    s = data.joint_state(np.arange(len(data)))
    q, qd, qdd = s[:, 0], s[:, 1], s[:, 2]
    predicted = base.predict(q, qd, qdd)
    needed, drive = model_drive(base, q, qd, qdd, list(range(6)))
    assert needed is not None and drive is not None
    np.testing.assert_allclose(drive(needed), predicted, atol=1e-9)  # the oracle's torque is its drive's
    y = payload_columns(data.attrs["mjcf"], q, qd, qdd)
    fit = fit_payload(y, data.y - predicted, needed, data.y.var(0), drive)
    # measured 1.998 kg and (0.02, -0.03, -0.01) mm; leaving out rows by the sign of the drive's
    # output instead (which carries the deadzone's lift) the centre of mass was 3.4 mm off, keeping
    # every row 10.5 mm
    assert fit.payload.mass_kg == pytest.approx(2.0, rel=0.005)
    assert np.linalg.norm(fit.payload.com_m) < 5e-4
    assert fit.residual_nmse[1] < 0.02 * fit.residual_nmse[0]


def test_the_rows_fitted_are_where_the_drive_passes_the_payloads_torque_unchanged() -> None:
    def drive(u: np.ndarray) -> np.ndarray:  # a deadzone's compensation (threshold 1, band 0.5), saturating at 6
        return np.clip(u + 1.0 * np.clip(u / 0.5, -1.0, 1.0), -6.0, 6.0)

    needed = np.array([[2.0], [0.8], [2.0], [-3.0], [0.3], [4.5]])
    added = np.array([[1.5], [2.0], [-3.0], [2.0], [0.1], [1.0]])
    keep = linear_rows(needed, added, np.array([0.1]), drive)
    # a wrist's payload torque larger than its own (0.8 + 2) passes unchanged: a rule by the drive's
    # output (|1.8| > |2| + 0.1) had dropped every such row, all of joint 5's on a demo excitation;
    # 2 - 3 crosses zero, 0.3 is inside the band, 4.5 + 1 saturates
    assert keep[:, 0].tolist() == [True, True, False, True, False, False]
    sign = linear_rows(needed, added, np.array([0.1]))  # no drive: a deadzone by the needed torque's sign
    assert sign[:, 0].tolist() == [True, True, False, True, True, True]  # only the zero crossing


def test_adapt_writes_the_model_with_the_payload_and_refuses_what_it_cannot_adapt(
    tmp_path: Path, loaded_excitation: Path, smoke_log: Path
) -> None:
    from racer5 import api

    ident = tmp_path / "ident"
    api.identify(smoke_log, ident)
    out = tmp_path / "adapted"
    r = api.adapt(ident, loaded_excitation, out)
    assert {"payload_mass_kg", "payload_com_m", "payload_inertia"} <= set(r)
    # the smoke grid (16 s) identifies the arm roughly; measured 2.017 kg, (0.3, -0.4, 0.3) mm (the
    # targets: 5 % and 1 cm)
    assert r["payload_mass_kg"] == pytest.approx(2.0, rel=0.03)
    assert np.linalg.norm(r["payload_com_m"]) < 0.003
    payload, mjcf = read_payload_file(out)
    assert payload.mass_kg == r["payload_mass_kg"] and "payload" in mjcf
    assert sorted(p.name for p in out.iterdir()) == sorted([PAYLOAD_FILE, *(p.name for p in ident.iterdir())])
    from racer5.learn.predict import predict_log

    told = predict_log(out, loaded_excitation, payload=Payload(1.0))  # a what-if: said, not refused
    assert any("was adapted to a payload of" in w and "replaces it" in w for w in told.warnings), told.warnings
    with pytest.raises(LearnError, match="adapted already"):
        api.adapt(out, loaded_excitation, tmp_path / "twice")
    with pytest.raises(LearnError, match="an excitation"):
        api.adapt(ident, smoke_log, tmp_path / "grid")
    with pytest.raises(UserError, match="exists; pass --force"):
        api.adapt(ident, loaded_excitation, out)
    with pytest.raises(UserError, match="lies inside the input"):  # the output guard's (issue 28)
        api.adapt(ident, loaded_excitation, ident / "sub")
    assert not (tmp_path / "twice").exists() and not (tmp_path / "grid").exists()


def test_a_told_payload_makes_the_unloaded_arms_exact_model_the_loaded_one(loaded_excitation: Path) -> None:
    from racer5.learn.data import load_dataset
    from racer5.learn.payloads import WithPayload
    from racer5.learn.physics import OracleModel, torque_on

    data = load_dataset([str(loaded_excitation)])
    effects = json.loads(data.attrs["config"])["effects"]
    told = WithPayload(OracleModel(model_xml(0.0), effects), Payload(2.0), model_xml(0.0))
    exact = OracleModel(data.attrs["mjcf"], effects)  # the log's own MJCF holds the payload
    # through the drive: the deadzone's compensation follows the sign of the torque the payload changes
    np.testing.assert_allclose(torque_on(told, data), torque_on(exact, data), rtol=1e-10, atol=1e-10)


def test_a_checkpoint_is_told_a_payload_through_its_prior_and_a_pure_network_is_refused(
    tmp_path: Path, smoke_log: Path
) -> None:
    from racer5 import api
    from racer5.learn.checkpoint import TorquePredictor

    api.train_model(smoke_log, {"epochs": 1, "arch": "single", "prior": "identified-ls"}, tmp_path / "hybrid")
    api.train_model(smoke_log, {"epochs": 1, "arch": "single"}, tmp_path / "net")
    hybrid = TorquePredictor.load(tmp_path / "hybrid")
    rng = np.random.default_rng(1)
    q, qd, qdd = rng.uniform(-1, 1, (3, 50, 6))
    before = hybrid.predict(q, qd, qdd)
    hybrid.tell_payload(TOOL)
    added = payload_torque(RigidBodyModel.from_mujoco(load_model()), payload_body(model_xml(0.0)), TOOL, q, qd, qdd)
    np.testing.assert_allclose(hybrid.predict(q, qd, qdd) - before, added, atol=1e-9)  # a least-squares prior: no drive
    np.testing.assert_allclose(hybrid.predict_one(q[0], qd[0], qdd[0]), hybrid.predict(q, qd, qdd)[0], atol=1e-4)
    with pytest.raises(LearnError, match="a pure network"):
        TorquePredictor.load(tmp_path / "net").tell_payload(TOOL)
    with pytest.raises(LearnError, match="a pure network"):
        api.adapt(tmp_path / "net", smoke_log, tmp_path / "adapted-net")
    assert not (tmp_path / "adapted-net").exists()


def test_a_payload_told_to_a_model_built_from_a_loaded_log_replaces_the_logs_own(loaded_excitation: Path) -> None:
    from racer5 import api

    plain = api.predict_log("oracle", loaded_excitation)
    told = api.predict_log("oracle", loaded_excitation, payload=Payload(2.0))  # the same payload: the same model
    np.testing.assert_allclose(told.torque, plain.torque, atol=1e-9)
    with pytest.raises(LearnError, match="fitted on --data"):
        api.predict_log("identified", loaded_excitation, payload=Payload(2.0))


def test_a_hybrids_rows_are_chosen_by_its_priors_drive_and_a_model_without_one_has_none(
    tmp_path: Path, smoke_log: Path
) -> None:
    from racer5 import api
    from racer5.learn.adapt import load_base

    api.train_model(smoke_log, {"epochs": 1, "arch": "single", "prior": "identified"}, tmp_path / "hybrid")
    api.train_model(smoke_log, {"epochs": 1, "arch": "single", "prior": "identified-ls"}, tmp_path / "ls")
    rng = np.random.default_rng(2)
    q, qd, qdd = rng.uniform(-1, 1, (3, 40, 6))
    hybrid, _, targets, _ = load_base(tmp_path / "hybrid")
    needed, drive = model_drive(hybrid, q, qd, qdd, targets)
    assert needed is not None and drive is not None
    np.testing.assert_allclose(needed, hybrid.prior.needed(q, qd, qdd)[:, targets], atol=1e-12)
    np.testing.assert_allclose(drive(needed), hybrid.prior.predict(q, qd, qdd)[:, targets], atol=1e-9)
    assert model_drive(load_base(tmp_path / "ls")[0], q, qd, qdd, targets) == (None, None)  # least squares: no drive


def test_a_copy_that_fails_says_why_in_words() -> None:
    """copytree's error is a list of (source, target, why) per file: the first why, in words."""
    import errno
    import shutil

    from racer5.learn.adapt import _reason

    full = shutil.Error([("a/physics.json", "b/physics.json", f"[Errno {errno.ENOSPC}] No space left on device")])
    assert _reason(full) == "no space left on the device"
    assert _reason(OSError(errno.EROFS, "Read-only file system", "x/.ad.1234")) == "read-only file system"
