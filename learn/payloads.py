"""A payload added to a torque model: told (``predict --payload-kg``) or found (``racer5 adapt``).

Rigid-body torques are linear in the payload's inertial parameters, so a payload the model was
trained without adds exactly its own inverse dynamics on the arm's kinematics
(:func:`racer5.sim.payload.payload_torque`) to any model with a rigid-body part: a physics model, a
hybrid's prior, a Lagrangian network. :class:`WithPayload` does that; an adapted checkpoint carries
its payload in ``payload.json`` beside the model, which every loader reads (:func:`read_payload_file`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from racer5.learn.errors import LearnError
from racer5.sim.payload import Payload, payload_alone, payload_body, without_payload

PAYLOAD_FILE = "payload.json"
PAYLOAD_FORMAT = "racer5-payload"


def payload_columns(mjcf: str, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """(N, nv, 10) the payload body's regressor on the arm's kinematics."""
    from racer5.sim.dynamics import RigidBodyModel
    from racer5.sim.regressor import body_columns
    from racer5.sim.robot import load_model

    model = load_model(xml=without_payload(mjcf))
    return body_columns(RigidBodyModel.from_mujoco(model), payload_body(model), q, qd, qdd)


class WithPayload:
    """A torque model with a payload added: its prediction plus the payload's own torque (target columns)."""

    def __init__(self, model: Any, payload: Payload, mjcf: str, targets: list[int] | None = None) -> None:
        from racer5.sim.dynamics import RigidBodyModel
        from racer5.sim.robot import load_model

        self.model, self.payload = model, payload
        arm = load_model(xml=without_payload(mjcf))
        self._alone: Any = payload_alone(RigidBodyModel.from_mujoco(arm), payload_body(arm), payload)
        self._targets = targets

    def added(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        q, qd, qdd = (np.atleast_2d(np.asarray(v, dtype=np.float64)) for v in (q, qd, qdd))
        tau = self._alone.inverse(q, qd, qdd)
        return tau if self._targets is None else tau[:, self._targets]

    def predict(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """The model's torque with the payload's; where the model says what the joints need and what its
        drive makes of that (``needed``, ``drive``: a deadzone's compensation follows the sign of the
        needed torque), the payload goes in before the drive, so a told payload is exact there too."""
        return told_torque(self.model, self.added, q, qd, qdd)

    def parts(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> dict[str, np.ndarray]:
        """The model's parts with the payload's inertial, Coriolis and gravity torques added to them."""
        q, qd, qdd = (np.atleast_2d(np.asarray(v, dtype=np.float64)) for v in (q, qd, qdd))
        out = dict(self.model.parts(q, qd, qdd))
        t = self._alone.torques(q, qd, qdd)
        pick = slice(None) if self._targets is None else self._targets
        for name, part in (("inertial", t.inertial), ("coriolis", t.coriolis), ("gravity", t.gravity)):
            out[name] = out[name] + part[:, pick]
        return out

    def __getattr__(self, name: str) -> Any:  # everything else is the model's own
        return getattr(self.model, name)


def told_torque(model: Any, added: Any, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """``model``'s torque with ``added(q, qd, qdd)`` (a payload's) in it: through the drive where the
    model has one (``needed`` and ``drive``), else added to its output."""
    if hasattr(model, "needed") and hasattr(model, "drive"):
        return np.asarray(model.drive(np.asarray(model.needed(q, qd, qdd)) + added(q, qd, qdd)))
    return np.asarray(model.predict(q, qd, qdd)) + added(q, qd, qdd)


def read_payload_file(directory: Path) -> tuple[Payload, str] | None:
    """An adapted checkpoint's payload and MJCF (None: no payload.json); one line where it is not ours."""
    file = Path(directory) / PAYLOAD_FILE
    if not file.is_file():
        return None
    try:
        d = json.loads(file.read_text())
        if d.get("format") != PAYLOAD_FORMAT:
            raise ValueError("format")
        p = d["payload"]
        payload = Payload(float(p["payload_kg"]), tuple(p["payload_com_m"]), p.get("payload_inertia"))
        return payload, str(d["mjcf"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise LearnError(f"{file}: not a racer5 payload file ({type(exc).__name__})") from None
