"""The closed loop's per-step work in one compiled call (numba): sensors, servo, drive, friction.

:meth:`Simulator._lock_step` steps a batch of episodes through MuJoCo one servo period at a
time; between two ``rollout`` calls the controller runs on measured signals. As numpy that was
some sixty array operations per step, each a few microseconds of interpreter overhead, the
largest cost of the closed loop. :func:`servo_step` does the same arithmetic, element by element,
in one call. The numpy forms stay the reference (:meth:`Sensors.encode`,
:meth:`Sensors.velocity_step`, :meth:`Servo.command`, :meth:`Effects.friction`,
:meth:`Effects.deadzone`): ``tests/sim/test_kernels.py`` holds the two to 1e-12 on random states
(transcendentals may differ in the last bit between numba's libm and numpy's SIMD loops).

Compiled on first use and cached on disk (``cache=True``: next to this file, else numba's
user-wide cache), so a sweep pays the compile (about a second) once per machine.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def servo_step(
    q: np.ndarray, qd: np.ndarray, noise: np.ndarray, vm: np.ndarray, qm_prev: np.ndarray, integral: np.ndarray,
    q_ref: np.ndarray, qd_ref: np.ndarray, at_rest: np.ndarray, ff: np.ndarray, scale: np.ndarray, use_scale: bool,
    sensors: bool, quantized: bool, resolution: np.ndarray, inv_resolution: np.ndarray, alpha: float, inv_dt: float,
    kp: np.ndarray, kv: np.ndarray, ki_dt: np.ndarray, window: float, limit: np.ndarray,
    threshold: np.ndarray, inv_band: np.ndarray,
    friction: bool, fc_mean: np.ndarray, fc_half: np.ndarray, ratio_m1: np.ndarray, inv_vs: np.ndarray,
    fv: np.ndarray, inv_vc: np.ndarray,
    out_qm: np.ndarray, out_vm: np.ndarray, out_u: np.ndarray, out_delivered: np.ndarray, out_tf: np.ndarray,
    control: np.ndarray,
) -> None:  # fmt: skip
    """One servo period of the first ``len(q)`` rows: measure, command, deliver, friction.

    Updates ``vm``, ``qm_prev`` and ``integral`` in place, writes the logged channels into the
    ``out_*`` rows and the MuJoCo control (every physics substep: the drive torque into the
    motors, minus friction into ``qfrc_applied``).
    """
    a, nj = q.shape
    substeps = control.shape[1]
    for r in range(a):
        for j in range(nj):
            # encoder: noisy angle rounded to whole counts (Sensors.encode)
            if sensors:
                x = q[r, j] + noise[r, j]
                if quantized:
                    qm = np.rint(x * inv_resolution[j]) * resolution[j]
                elif resolution[j] > 0:
                    qm = np.rint(x / resolution[j]) * resolution[j]
                else:
                    qm = x
                v = vm[r, j] + alpha * ((qm - qm_prev[r, j]) * inv_dt - vm[r, j])  # Sensors.velocity_step
            else:
                qm = q[r, j]
                v = qd[r, j]
            qm_prev[r, j] = qm
            vm[r, j] = v
            # the servo (Servo.command): position loop into velocity PI, deadzone compensation, saturation
            error = q_ref[r, j] - qm
            ev = qd_ref[r, j] + kp[j] * error - v
            gain, igain = kv[j], ki_dt[j]
            if use_scale:
                gain = kv[j] * scale[r, j]
                igain = ki_dt[j] * scale[r, j]
            u0 = ff[r, j] + gain * ev + integral[r, j]
            ramp = min(max(u0 * inv_band[j], -1.0), 1.0)
            u = min(max(u0 + threshold[j] * ramp, -limit[j]), limit[j])
            frozen = (not at_rest[r, j]) or abs(error) < window
            winding = abs(u) >= limit[j] and ev * u > 0
            if not (frozen or winding):
                integral[r, j] += igain * ev
            # friction at the true speed (Effects.friction) and the drive's deadzone (Effects.deadzone)
            tf = 0.0
            if friction:
                w = qd[r, j]
                s = math.tanh(w * inv_vc[j])
                xs = w * inv_vs[j]
                fc = fc_mean[j] + fc_half[j] * s
                tf = fc * (1.0 + ratio_m1[j] * math.exp(-(xs * xs))) * s + fv[j] * w
            delivered = u - min(max(u, -threshold[j]), threshold[j])
            out_qm[r, j] = qm
            out_vm[r, j] = v
            out_u[r, j] = u
            out_delivered[r, j] = delivered
            out_tf[r, j] = tf
            for k in range(substeps):
                control[r, k, j] = delivered
                control[r, k, nj + j] = -tf


def parameters(sensors: Any, servo: Any, effects: Any) -> dict[str, Any]:
    """The kernel's constant arguments from the numpy objects (the one place they are read)."""
    f = effects
    on = effects.config.friction.enabled
    nj = len(effects.torque_limit)
    zeros = np.zeros(nj)
    return {
        "sensors": bool(sensors.enabled),
        "quantized": bool(sensors._quantized),
        "resolution": np.ascontiguousarray(sensors.resolution, dtype=np.float64),
        "inv_resolution": np.ascontiguousarray(sensors._inv_resolution, dtype=np.float64),
        "alpha": float(sensors.velocity_alpha),
        "inv_dt": float(1.0 / sensors.dt),
        "kp": np.ascontiguousarray(np.broadcast_to(servo.kp, (nj,)), dtype=np.float64),
        "kv": np.ascontiguousarray(servo.kv, dtype=np.float64),
        "ki_dt": np.ascontiguousarray(servo.ki * servo.dt, dtype=np.float64),
        "window": float(servo.config.in_position_window),
        "limit": np.ascontiguousarray(effects.torque_limit, dtype=np.float64),
        "threshold": np.ascontiguousarray(effects.deadzone_threshold, dtype=np.float64),
        "inv_band": np.ascontiguousarray(effects._inv_band, dtype=np.float64),
        "friction": bool(on),
        "fc_mean": f._fc_mean if on else zeros,
        "fc_half": f._fc_half_diff if on else zeros,
        "ratio_m1": f._ratio_m1 if on else zeros,
        "inv_vs": f._inv_vs if on else zeros,
        "fv": f._fv if on else zeros,
        "inv_vc": f._inv_vc if on else zeros,
    }


@numba.njit(cache=True, nogil=True)
def rnea(
    q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, gravity: np.ndarray,
    parent: np.ndarray, dof: np.ndarray, pos: np.ndarray, rot: np.ndarray, axis: np.ndarray,
    mass: np.ndarray, com: np.ndarray, inertia: np.ndarray, out: np.ndarray,
) -> None:  # fmt: skip
    """Recursive Newton-Euler in the world frame, per sample, for P passes sharing the kinematics.

    ``q`` is (N, nv); ``qd``, ``qdd`` are (P, N, nv) and ``gravity`` (P, 3): pass p computes
    M qdd_p + c(q, qd_p) + g_p without the armature (zeros switch a term off). ``out`` (P, N, nv).
    Body 0 is the world; every other body has at most one hinge (dof -1: welded), at its origin.
    """
    n, nb, passes = q.shape[0], parent.shape[0], qd.shape[0]
    xr = np.zeros((nb, 3, 3))  # world orientation
    xo = np.zeros((nb, 3))  # world origin
    zw = np.zeros((nb, 3))  # hinge axis, world
    cw = np.zeros((nb, 3))  # CoM offset, world
    iw = np.zeros((nb, 3, 3))  # inertia about the CoM, world axes
    w = np.zeros((nb, 3))
    dw = np.zeros((nb, 3))
    acc = np.zeros((nb, 3))
    f = np.zeros((nb, 3))
    m = np.zeros((nb, 3))
    r = np.zeros((3, 3))
    rk = np.zeros((3, 3))
    for i in range(n):
        xr[0] = np.eye(3)
        xo[0] = 0.0
        for b in range(1, nb):
            p = parent[b]
            for a in range(3):
                xo[b, a] = xo[p, a] + xr[p, a, 0] * pos[b, 0] + xr[p, a, 1] * pos[b, 1] + xr[p, a, 2] * pos[b, 2]
                for c in range(3):
                    r[a, c] = xr[p, a, 0] * rot[b, 0, c] + xr[p, a, 1] * rot[b, 1, c] + xr[p, a, 2] * rot[b, 2, c]
            j = dof[b]
            if j >= 0:  # r @ Rot(axis, q): Rodrigues, r + sin q (r K) + (1 - cos q) (r K^2)
                s, co = math.sin(q[i, j]), math.cos(q[i, j])
                kx, ky, kz = axis[b, 0], axis[b, 1], axis[b, 2]
                for a in range(3):  # rk = r K, K the cross-product matrix of the axis
                    rk[a, 0] = r[a, 1] * kz - r[a, 2] * ky
                    rk[a, 1] = -r[a, 0] * kz + r[a, 2] * kx
                    rk[a, 2] = r[a, 0] * ky - r[a, 1] * kx
                for a in range(3):
                    k2x = rk[a, 1] * kz - rk[a, 2] * ky
                    k2y = -rk[a, 0] * kz + rk[a, 2] * kx
                    k2z = rk[a, 0] * ky - rk[a, 1] * kx
                    xr[b, a, 0] = r[a, 0] + s * rk[a, 0] + (1 - co) * k2x
                    xr[b, a, 1] = r[a, 1] + s * rk[a, 1] + (1 - co) * k2y
                    xr[b, a, 2] = r[a, 2] + s * rk[a, 2] + (1 - co) * k2z
            else:
                xr[b] = r
            for a in range(3):
                zw[b, a] = xr[b, a, 0] * axis[b, 0] + xr[b, a, 1] * axis[b, 1] + xr[b, a, 2] * axis[b, 2]
                cw[b, a] = xr[b, a, 0] * com[b, 0] + xr[b, a, 1] * com[b, 1] + xr[b, a, 2] * com[b, 2]
            for a in range(3):  # R I R^T
                for c in range(3):
                    total = 0.0
                    for u in range(3):
                        for v in range(3):
                            total += xr[b, a, u] * inertia[b, u, v] * xr[b, c, v]
                    iw[b, a, c] = total
        for pp in range(passes):
            w[0] = 0.0
            dw[0] = 0.0
            for a in range(3):
                acc[0, a] = -gravity[pp, a]  # the base accelerates upwards: gravity at no extra cost
            for b in range(1, nb):
                p, j = parent[b], dof[b]
                rx, ry, rz = xo[b, 0] - xo[p, 0], xo[b, 1] - xo[p, 1], xo[b, 2] - xo[p, 2]
                wx, wy, wz = w[p, 0], w[p, 1], w[p, 2]
                ax, ay, az = dw[p, 0], dw[p, 1], dw[p, 2]
                # origin acceleration: a_p + dw_p x rel + w_p x (w_p x rel)
                tx, ty, tz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
                acc[b, 0] = acc[p, 0] + (ay * rz - az * ry) + (wy * tz - wz * ty)
                acc[b, 1] = acc[p, 1] + (az * rx - ax * rz) + (wz * tx - wx * tz)
                acc[b, 2] = acc[p, 2] + (ax * ry - ay * rx) + (wx * ty - wy * tx)
                if j >= 0:
                    v, vd = qd[pp, i, j], qdd[pp, i, j]
                    zx, zy, zz = zw[b, 0] * v, zw[b, 1] * v, zw[b, 2] * v
                    w[b, 0], w[b, 1], w[b, 2] = wx + zx, wy + zy, wz + zz
                    dw[b, 0] = ax + (wy * zz - wz * zy) + zw[b, 0] * vd
                    dw[b, 1] = ay + (wz * zx - wx * zz) + zw[b, 1] * vd
                    dw[b, 2] = az + (wx * zy - wy * zx) + zw[b, 2] * vd
                else:
                    w[b] = w[p]
                    dw[b] = dw[p]
                cx, cy, cz = cw[b, 0], cw[b, 1], cw[b, 2]
                bx, by, bz = w[b, 0], w[b, 1], w[b, 2]
                ex, ey, ez = dw[b, 0], dw[b, 1], dw[b, 2]
                ux, uy, uz = by * cz - bz * cy, bz * cx - bx * cz, bx * cy - by * cx  # w x c
                acx = acc[b, 0] + (ey * cz - ez * cy) + (by * uz - bz * uy)
                acy = acc[b, 1] + (ez * cx - ex * cz) + (bz * ux - bx * uz)
                acz = acc[b, 2] + (ex * cy - ey * cx) + (bx * uy - by * ux)
                fx, fy, fz = mass[b] * acx, mass[b] * acy, mass[b] * acz
                f[b, 0], f[b, 1], f[b, 2] = fx, fy, fz
                # moment about the origin: c x f + I dw + w x (I w)
                i0 = iw[b, 0, 0] * ex + iw[b, 0, 1] * ey + iw[b, 0, 2] * ez
                i1 = iw[b, 1, 0] * ex + iw[b, 1, 1] * ey + iw[b, 1, 2] * ez
                i2 = iw[b, 2, 0] * ex + iw[b, 2, 1] * ey + iw[b, 2, 2] * ez
                h0 = iw[b, 0, 0] * bx + iw[b, 0, 1] * by + iw[b, 0, 2] * bz
                h1 = iw[b, 1, 0] * bx + iw[b, 1, 1] * by + iw[b, 1, 2] * bz
                h2 = iw[b, 2, 0] * bx + iw[b, 2, 1] * by + iw[b, 2, 2] * bz
                m[b, 0] = (cy * fz - cz * fy) + i0 + (by * h2 - bz * h1)
                m[b, 1] = (cz * fx - cx * fz) + i1 + (bz * h0 - bx * h2)
                m[b, 2] = (cx * fy - cy * fx) + i2 + (bx * h1 - by * h0)
            for b in range(nb - 1, 0, -1):
                p, j = parent[b], dof[b]
                if j >= 0:
                    out[pp, i, j] = zw[b, 0] * m[b, 0] + zw[b, 1] * m[b, 1] + zw[b, 2] * m[b, 2]
                if p > 0:
                    rx, ry, rz = xo[b, 0] - xo[p, 0], xo[b, 1] - xo[p, 1], xo[b, 2] - xo[p, 2]
                    fx, fy, fz = f[b, 0], f[b, 1], f[b, 2]
                    f[p, 0] += fx
                    f[p, 1] += fy
                    f[p, 2] += fz
                    m[p, 0] += m[b, 0] + (ry * fz - rz * fy)
                    m[p, 1] += m[b, 1] + (rz * fx - rx * fz)
                    m[p, 2] += m[b, 2] + (rx * fy - ry * fx)
