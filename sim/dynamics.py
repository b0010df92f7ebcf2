"""Rigid-body inverse dynamics of the arm, vectorized over samples.

``RigidBodyModel`` reads the kinematic tree and inertials of a compiled MjModel (hinge
joints, one or none per body, as in the Racer-5) and evaluates the recursive Newton-Euler
algorithm for N samples in one compiled loop (``racer5.sim.kernels.rnea``, numba; several
passes share each sample's kinematics). It returns the torque's parts,

    tau_rigid = M(q) qdd  +  c(q, qd)  +  g(q)
                inertial     Coriolis/     gravity
                             centrifugal

where M includes the reflected rotor inertia (MuJoCo's ``armature``). The parts agree with
MuJoCo's ``mj_rne`` / ``mj_inverse`` to about 1e-12 relative (see tests/sim/test_dynamics.py).
A ``scaled`` copy with wrong masses is the controller's *nominal* model.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import mujoco
import numpy as np


class RigidBodyTorques(NamedTuple):
    """Parts of the rigid-body joint torque, each (N, nv) in N m."""

    inertial: np.ndarray
    coriolis: np.ndarray
    gravity: np.ndarray

    @property
    def total(self) -> np.ndarray:
        return self.inertial + self.coriolis + self.gravity


@dataclass(frozen=True)
class RigidBodyModel:
    """Tree, joint axes and inertials of an arm (body 0 is the world)."""

    parent: np.ndarray  # (nb,) parent body index
    dof: np.ndarray  # (nb,) dof index of the body's hinge, -1 if welded
    pos: np.ndarray  # (nb, 3) body origin in the parent frame
    rot: np.ndarray  # (nb, 3, 3) body orientation in the parent frame at q = 0
    axis: np.ndarray  # (nb, 3) hinge axis in the body frame
    mass: np.ndarray  # (nb,)
    com: np.ndarray  # (nb, 3) centre of mass in the body frame
    inertia: np.ndarray  # (nb, 3, 3) inertia about the CoM, body axes
    armature: np.ndarray  # (nv,)
    gravity: np.ndarray  # (3,) gravitational acceleration, world frame

    @classmethod
    def from_mujoco(cls, model: mujoco.MjModel) -> RigidBodyModel:
        nb = model.nbody
        rot = np.zeros((nb, 3, 3))
        inertia = np.zeros((nb, 3, 3))
        dof = np.full(nb, -1)
        axis = np.zeros((nb, 3))
        for b in range(nb):
            mujoco.mju_quat2Mat(rot[b].reshape(9), model.body_quat[b])
            flat = np.zeros(9)
            mujoco.mju_quat2Mat(flat, model.body_iquat[b])
            ri = flat.reshape(3, 3)
            inertia[b] = ri @ np.diag(model.body_inertia[b]) @ ri.T
            n = model.body_jntnum[b]
            if n > 1:
                raise ValueError(f"body {b} has {n} joints; RigidBodyModel handles one hinge per body")
            if n == 1:
                j = model.body_jntadr[b]
                if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                    raise ValueError(f"joint {j} is not a hinge")
                if np.any(model.jnt_pos[j] != 0):
                    raise ValueError(f"joint {j} is not at its body's origin")
                dof[b] = model.jnt_dofadr[j]
                axis[b] = model.jnt_axis[j]
        return cls(
            parent=model.body_parentid.copy(),
            dof=dof,
            pos=model.body_pos.copy(),
            rot=rot,
            axis=axis,
            mass=model.body_mass.copy(),
            com=model.body_ipos.copy(),
            inertia=inertia,
            armature=model.dof_armature.copy(),
            gravity=model.opt.gravity.copy(),
        )

    @property
    def nv(self) -> int:
        return len(self.armature)

    def scaled(self, mass_scale: float = 1.0, armature_scale: float = 1.0) -> RigidBodyModel:
        """A copy with every link's mass and inertia, and every armature, scaled."""
        return replace(
            self,
            mass=self.mass * mass_scale,
            inertia=self.inertia * mass_scale,
            armature=self.armature * armature_scale,
        )

    def torques(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> RigidBodyTorques:
        """Inertial, Coriolis/centrifugal and gravity torques for (N, nv) arrays."""
        q, qd, qdd = _state(q, qd, qdd)
        zero = np.zeros_like(q)
        inertial, coriolis, gravity = self._passes(q, [zero, qd, zero], [qdd, zero, zero], [False, False, True])
        return RigidBodyTorques(inertial + self.armature * qdd, coriolis, gravity)

    def bias(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coriolis/centrifugal and gravity torques (N, nv) in one velocity pass and one static.

        Cheaper than :meth:`torques` when the total is known (a simulator knows the torque it
        applied, so the inertial part is that total minus these two).
        """
        q, qd, _ = _state(q, qd, qd)
        zero = np.zeros_like(q)
        moving, gravity = self._passes(q, [qd, zero], [zero, zero], [True, True])
        return moving - gravity, gravity

    def inertia_diagonal(self, q: np.ndarray) -> np.ndarray:
        """(N, nv) diagonal of M(q), armature included: a pass per joint with a unit acceleration."""
        q, _, _ = _state(q, q, q)
        zero = np.zeros_like(q)
        units = []
        for j in range(q.shape[1]):
            unit = zero.copy()
            unit[:, j] = 1.0
            units.append(unit)
        passes = self._passes(q, [zero] * len(units), units, [False] * len(units))
        return np.stack([passes[j][:, j] for j in range(len(units))], axis=1) + self.armature

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """(N, nv, nv) joint-space inertia M(q), armature included: column j is the torque of a unit
        acceleration of joint j (one pass per joint, one kinematics per sample)."""
        q, _, _ = _state(q, q, q)
        zero, units = np.zeros_like(q), []
        for j in range(q.shape[1]):
            unit = zero.copy()
            unit[:, j] = 1.0
            units.append(unit)
        passes = self._passes(q, [zero] * len(units), units, [False] * len(units))
        return np.stack(list(passes), axis=2) + np.diag(self.armature)[None]

    def inverse(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Total rigid-body torque M(q) qdd + c(q, qd) + g(q), (N, nv)."""
        q, qd, qdd = _state(q, qd, qdd)
        return self._passes(q, [qd], [qdd], [True])[0] + self.armature * qdd

    def _passes(self, q: np.ndarray, qd: list[np.ndarray], qdd: list[np.ndarray], gravity: list[bool]) -> np.ndarray:
        """Newton-Euler passes sharing one kinematics per sample (compiled: ``racer5.sim.kernels.rnea``)."""
        from racer5.sim import kernels

        out = np.zeros((len(qd), *q.shape))
        g = np.array([self.gravity if on else np.zeros(3) for on in gravity], dtype=np.float64)
        rnea: Any = kernels.rnea  # a numba dispatcher
        rnea(q, np.stack(qd), np.stack(qdd), g, *self._compiled, out)
        return out

    @functools.cached_property
    def _compiled(self) -> tuple[np.ndarray, ...]:
        """The tree as contiguous arrays for the kernel."""
        as_f = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        return (
            np.ascontiguousarray(self.parent, dtype=np.int64), np.ascontiguousarray(self.dof, dtype=np.int64),
            as_f(self.pos), as_f(self.rot), as_f(self.axis), as_f(self.mass), as_f(self.com), as_f(self.inertia),
        )  # fmt: skip


def _state(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q, qd, qdd = (np.ascontiguousarray(np.atleast_2d(np.asarray(a, dtype=np.float64))) for a in (q, qd, qdd))
    if q.shape != qd.shape or q.shape != qdd.shape:
        raise ValueError(f"q, qd, qdd must be arrays of one shape (N, nv), got {q.shape}, {qd.shape}, {qdd.shape}")
    return q, qd, qdd
