"""Rigid-body inverse dynamics of the arm, vectorized over samples.

``RigidBodyModel`` reads the kinematic tree and inertials of a compiled MjModel (hinge
joints, one or none per body, as in the Racer-5) and evaluates the recursive Newton-Euler
algorithm for N samples at once with numpy. It returns the torque's parts,

    tau_rigid = M(q) qdd  +  c(q, qd)  +  g(q)
                inertial     Coriolis/     gravity
                             centrifugal

where M includes the reflected rotor inertia (MuJoCo's ``armature``). The parts agree with
MuJoCo's ``mj_rne`` / ``mj_inverse`` to about 1e-12 relative (see tests/sim/test_dynamics.py).
A ``scaled`` copy with wrong masses is the controller's *nominal* model.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import mujoco
import numpy as np


class _BodyKinematics(NamedTuple):
    rot: np.ndarray  # (N, 3, 3) body orientation, world frame
    origin: np.ndarray  # (N, 3) body origin, world frame
    axis: np.ndarray | None  # (N, 3) hinge axis, world frame; None if welded
    com: np.ndarray  # (N, 3) CoM minus origin, world frame
    inertia: np.ndarray  # (N, 3, 3) inertia about the CoM, world axes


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
            ri = np.zeros(9)
            mujoco.mju_quat2Mat(ri, model.body_iquat[b])
            ri = ri.reshape(3, 3)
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
        q, qd, qdd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, qd, qdd))
        kin = self._kinematics(q)
        inertial = self._rnea(kin, None, qdd, None) + self.armature * qdd
        coriolis = self._rnea(kin, qd, None, None)
        gravity = self._rnea(kin, None, None, self.gravity)
        return RigidBodyTorques(inertial, coriolis, gravity)

    def inverse(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Total rigid-body torque M(q) qdd + c(q, qd) + g(q), (N, nv)."""
        q, qd, qdd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, qd, qdd))
        kin = self._kinematics(q)
        return self._rnea(kin, qd, qdd, self.gravity) + self.armature * qdd

    def _kinematics(self, q: np.ndarray) -> list[_BodyKinematics]:
        """World pose, hinge axis, CoM offset and inertia of every body, for each sample."""
        n = q.shape[0]
        eye = np.broadcast_to(np.eye(3), (n, 3, 3))
        out = [_BodyKinematics(eye, np.zeros((n, 3)), None, np.zeros((n, 3)), np.zeros((n, 3, 3)))]
        for b in range(1, len(self.parent)):
            rp, xp = out[self.parent[b]].rot, out[self.parent[b]].origin
            x = xp + rp @ self.pos[b]
            r = rp @ self.rot[b]
            z = None
            if self.dof[b] >= 0:
                r = r @ _axis_rotation(self.axis[b], q[:, self.dof[b]])
                z = r @ self.axis[b]
            iw = r @ self.inertia[b] @ r.transpose(0, 2, 1)
            out.append(_BodyKinematics(r, x, z, r @ self.com[b], iw))
        return out

    def _rnea(
        self,
        kin: list[_BodyKinematics],
        qd: np.ndarray | None,
        qdd: np.ndarray | None,
        gravity: np.ndarray | None,
    ) -> np.ndarray:
        """Newton-Euler; a term given as None is zero and skipped."""
        n, nb = kin[0].origin.shape[0], len(self.parent)
        w = np.zeros((nb, n, 3))  # angular velocity, world frame
        dw = np.zeros((nb, n, 3))  # angular acceleration
        a = np.zeros((nb, n, 3))  # linear acceleration of the body origin
        if gravity is not None:
            a[0] = -gravity  # the base accelerates upwards: gravity at no extra cost
        force = np.zeros((nb, n, 3))
        moment = np.zeros((nb, n, 3))  # about the body origin
        for b in range(1, nb):
            p, k = self.parent[b], kin[b]
            rel = k.origin - kin[p].origin
            a[b] = a[p] + _cross(dw[p], rel)
            if qd is not None:
                a[b] += _cross(w[p], _cross(w[p], rel))
            w[b], dw[b] = w[p], dw[p]
            if k.axis is not None:
                if qd is not None:
                    wz = k.axis * qd[:, self.dof[b], None]
                    w[b] += wz
                    dw[b] += _cross(w[p], wz)
                if qdd is not None:
                    dw[b] += k.axis * qdd[:, self.dof[b], None]
            c = k.com
            ac = a[b] + _cross(dw[b], c)
            if qd is not None:
                ac += _cross(w[b], _cross(w[b], c))
            force[b] = self.mass[b] * ac
            moment[b] = np.einsum("nij,nj->ni", k.inertia, dw[b]) + _cross(c, force[b])
            if qd is not None:
                moment[b] += _cross(w[b], np.einsum("nij,nj->ni", k.inertia, w[b]))
        tau = np.zeros((n, self.nv))
        for b in range(nb - 1, 0, -1):
            p, k = self.parent[b], kin[b]
            if k.axis is not None:
                tau[:, self.dof[b]] = np.einsum("ni,ni->n", k.axis, moment[b])
            if p > 0:
                force[p] += force[b]
                moment[p] += moment[b] + _cross(k.origin - kin[p].origin, force[b])
        return tau


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (np.cross is several times slower)."""
    out = np.empty(np.broadcast_shapes(u.shape, v.shape))
    out[..., 0] = u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1]
    out[..., 1] = u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2]
    out[..., 2] = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    return out


def _axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) about a unit ``axis`` by ``angle`` (N,) (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)
