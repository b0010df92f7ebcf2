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

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import NamedTuple

import mujoco
import numpy as np

_CHUNK = 8192  # samples per vectorized pass


class _BodyKinematics(NamedTuple):
    rot: np.ndarray  # (N, 3, 3) body orientation, world frame
    origin: np.ndarray  # (N, 3) body origin, world frame
    axis: np.ndarray | None  # (N, 3) hinge axis, world frame; None if welded
    com: np.ndarray  # (N, 3) CoM minus origin, world frame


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
        q, qd, qdd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, qd, qdd))
        if len(q) > _CHUNK:
            return RigidBodyTorques(*_in_chunks(self.torques, q, qd, qdd))
        kin = self._kinematics(q)
        inertial = self._rnea(kin, None, qdd, None) + self.armature * qdd
        coriolis = self._rnea(kin, qd, None, None)
        gravity = self._rnea(kin, None, None, self.gravity)
        return RigidBodyTorques(inertial, coriolis, gravity)

    def bias(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coriolis/centrifugal and gravity torques (N, nv) in one velocity pass and one static.

        Cheaper than :meth:`torques` when the total is known (a simulator knows the torque it
        applied, so the inertial part is that total minus these two).
        """
        q, qd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, qd))
        if len(q) > _CHUNK:
            coriolis, gravity = _in_chunks(self.bias, q, qd)
            return coriolis, gravity
        kin = self._kinematics(q)
        gravity = self._rnea(kin, None, None, self.gravity)
        return self._rnea(kin, qd, None, self.gravity) - gravity, gravity

    def inertia_diagonal(self, q: np.ndarray) -> np.ndarray:
        """(N, nv) diagonal of M(q), armature included: one RNEA pass per joint with a unit acceleration."""
        zeros = np.zeros_like(q)
        gravity = self.bias(q, zeros)[1]
        out = np.empty_like(q)
        for j in range(q.shape[1]):
            unit = zeros.copy()
            unit[:, j] = 1.0
            out[:, j] = self.inverse(q, zeros, unit)[:, j] - gravity[:, j]
        return out

    def inverse(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Total rigid-body torque M(q) qdd + c(q, qd) + g(q), (N, nv)."""
        q, qd, qdd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, qd, qdd))
        if len(q) > _CHUNK:
            return np.concatenate([self.inverse(*(a[i : i + _CHUNK] for a in (q, qd, qdd))) for i in _starts(q)])
        kin = self._kinematics(q)
        return self._rnea(kin, qd, qdd, self.gravity) + self.armature * qdd

    def _kinematics(self, q: np.ndarray) -> list[_BodyKinematics]:
        """World pose, hinge axis and CoM offset of every body, for each sample.

        Products with constant 3x3 matrices are done as one (3N, 3) @ (3, 3) BLAS call;
        numpy's batched matmul on (N, 3, 3) stacks is several times slower.
        """
        n = q.shape[0]
        eye = np.broadcast_to(np.eye(3), (n, 3, 3))
        out = [_BodyKinematics(eye, np.zeros((n, 3)), None, np.zeros((n, 3)))]
        for b in range(1, len(self.parent)):
            rp, xp = out[self.parent[b]].rot, out[self.parent[b]].origin
            x = xp + _apply(rp, self.pos[b])
            r = _compose(rp, self.rot[b])
            z = None
            if self.dof[b] >= 0:
                k = _skew(self.axis[b])
                s, c = np.sin(q[:, self.dof[b]]), np.cos(q[:, self.dof[b]])
                # r @ Rot(axis, q) with Rodrigues' formula: r + sin q (r K) + (1 - cos q) (r K^2)
                r = r + s[:, None, None] * _compose(r, k) + (1 - c)[:, None, None] * _compose(r, k @ k)
                z = _apply(r, self.axis[b])
            out.append(_BodyKinematics(r, x, z, _apply(r, self.com[b])))
        return out

    def _inertia_times(self, b: int, rot: np.ndarray, v: np.ndarray) -> np.ndarray:
        """World-frame inertia of body ``b`` times vectors v: R I R^T v."""
        local = np.einsum("nji,nj->ni", rot, v) @ self.inertia[b]
        return np.einsum("nij,nj->ni", rot, local)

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
        moving = qd is not None or qdd is not None
        for b in range(1, nb):
            p, k = self.parent[b], kin[b]
            c = k.com
            if not moving:  # statics: every body accelerates with the base
                force[b] = self.mass[b] * a[0]
                moment[b] = _cross(c, force[b])
                continue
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
            ac = a[b] + _cross(dw[b], c)
            if qd is not None:
                ac += _cross(w[b], _cross(w[b], c))
            force[b] = self.mass[b] * ac
            moment[b] = _cross(c, force[b]) + self._inertia_times(b, k.rot, dw[b])
            if qd is not None:
                moment[b] += _cross(w[b], self._inertia_times(b, k.rot, w[b]))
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


def _starts(q: np.ndarray) -> range:
    return range(0, len(q), _CHUNK)


def _in_chunks(fn: Callable[..., tuple[np.ndarray, ...]], *arrays: np.ndarray) -> list[np.ndarray]:
    """Apply ``fn`` to row chunks of ``arrays`` (bounded temporaries stay in cache); join each output."""
    parts = [fn(*(a[i : i + _CHUNK] for a in arrays)) for i in _starts(arrays[0])]
    return [np.concatenate(p) for p in zip(*parts, strict=True)]


def _compose(r: np.ndarray, m: np.ndarray) -> np.ndarray:
    """r @ m for a stack r (N, 3, 3) and one matrix m (3, 3)."""
    return (r.reshape(-1, 3) @ m).reshape(r.shape)


def _apply(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """r @ v for a stack r (N, 3, 3) and one vector v (3,)."""
    return (r.reshape(-1, 3) @ v).reshape(r.shape[:-1])


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
