"""The joint-torque regressor of a rigid-body arm: tau = Y(q, qd, qdd) theta, exactly linear in
every moving body's ten standard inertial parameters, each joint's rotor inertia and a per-joint
friction basis (a smoothed sign, its square, the velocity, a constant).

Built from the same Newton-Euler code as the truth (:mod:`racer5.sim.dynamics`), one column at a
time, so it is exact for any arm that code models. Identification (:mod:`racer5.learn.physics`) fits
it to torques; the optimised excitation (:mod:`racer5.acquisition.excitation`) shapes trajectories
so that it is well conditioned.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from racer5.sim.dynamics import RigidBodyModel

SIGN_VELOCITY = 0.02  # rad/s: the friction basis' smoothed sign, tanh(qd / SIGN_VELOCITY)
FRICTION_TERMS = 4  # per joint: sign, sign squared (asymmetric Coulomb), velocity, constant

_INERTIA_ENTRIES = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def moving_bodies(model: RigidBodyModel) -> list[int]:
    """Bodies with a hinge of their own, in order: the identified ones. A body welded to one
    (the payload at the flange) moves with it, so its parameters are a fixed linear image of the
    hinge body's: it keeps its nominal values and the hinge body's absorb any difference."""
    return [b for b in range(1, len(model.mass)) if model.dof[b] >= 0]


def standard_parameters(model: RigidBodyModel) -> np.ndarray:
    """The model's parameters in :func:`regressor`'s order (friction zero)."""
    out = []
    for b in moving_bodies(model):
        m, c = model.mass[b], model.com[b]
        origin = model.inertia[b] + m * (c @ c * np.eye(3) - np.outer(c, c))
        out += [m, *(m * c), *(origin[a, k] for a, k in _INERTIA_ENTRIES)]
    return np.array([*out, *model.armature, *np.zeros(4 * model.nv)])


def with_parameters(model: RigidBodyModel, theta: np.ndarray) -> RigidBodyModel:
    """The model carrying standard parameters ``theta`` (friction ignored): one RNEA predicts."""
    mass, com, inertia = model.mass.copy(), model.com.copy(), model.inertia.copy()
    for k, b in enumerate(moving_bodies(model)):
        p = theta[10 * k : 10 * k + 10]
        m = p[0]
        c = p[1:4] / m if m != 0 else np.zeros(3)
        origin = np.zeros((3, 3))
        for v, (a, j) in zip(p[4:], _INERTIA_ENTRIES, strict=True):
            origin[a, j] = origin[j, a] = v
        mass[b], com[b], inertia[b] = m, c, origin - m * (c @ c * np.eye(3) - np.outer(c, c))
    n = 10 * len(moving_bodies(model))
    return replace(model, mass=mass, com=com, inertia=inertia, armature=np.asarray(theta[n : n + model.nv]))


def body_columns(model: RigidBodyModel, b: int, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """(N, nv, 10) the regressor's columns of body ``b`` alone (any body, welded ones too: a payload):
    the torque of a unit mass at its origin, of each first moment m*c_k, and of each entry of its
    inertia about its origin (xx, xy, xz, yy, yz, zz), every other body massless."""
    zero = replace(model, mass=np.zeros_like(model.mass), com=np.zeros_like(model.com),
                   inertia=np.zeros_like(model.inertia), armature=np.zeros(model.nv))  # fmt: skip

    def torque(mass: float, com: np.ndarray, inertia_com: np.ndarray) -> np.ndarray:
        m, c, i = zero.mass.copy(), zero.com.copy(), zero.inertia.copy()
        m[b], c[b], i[b] = mass, com, inertia_com
        return replace(zero, mass=m, com=c, inertia=i).inverse(q, qd, qdd)

    unit_mass = torque(1.0, np.zeros(3), np.zeros((3, 3)))
    columns = [unit_mass]
    for k in range(3):  # m c_k: a unit mass at c = e_k with zero inertia about the origin
        e = np.eye(3)[k]
        columns.append(torque(1.0, e, -(np.eye(3) - np.outer(e, e))) - unit_mass)
    for a, c in _INERTIA_ENTRIES:
        unit = np.zeros((3, 3))
        unit[a, c] = unit[c, a] = 1.0
        columns.append(torque(0.0, np.zeros(3), unit))
    return np.stack(columns, axis=2)


def regressor(model: RigidBodyModel, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """(N, nv, P) joint-torque regressor: tau = Y @ theta, linear in every parameter.

    Columns, per hinge body (:func:`moving_bodies`): mass, first moments m*c (3), inertia about the body origin (6);
    then each joint's rotor inertia; then per joint the friction terms (smoothed sign, its
    square for asymmetric Coulomb levels, velocity, a constant).
    """
    n, nv = len(q), model.nv
    columns = [body_columns(model, b, q, qd, qdd) for b in moving_bodies(model)]
    rigid = np.concatenate(columns, axis=2) if columns else np.zeros((n, nv, 0))
    armature = np.zeros((n, nv, nv))
    armature[:, np.arange(nv), np.arange(nv)] = qdd
    s = np.tanh(qd / SIGN_VELOCITY)
    friction = np.zeros((n, nv, 4 * nv))
    for k, term in enumerate((s, s * s, qd, np.ones_like(qd))):
        friction[:, np.arange(nv), k * nv + np.arange(nv)] = term
    return np.concatenate([rigid, armature, friction], axis=2)
