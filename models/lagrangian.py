"""A Lagrangian network (after DeLaN, Lutter, Ritter and Peters 2019): torques from learned energies.

The mass matrix is ``H(q) = L(q) L(q)^T + eps I`` with ``L`` lower-triangular and its diagonal
positive (softplus), the potential energy ``V(q)`` a scalar; both are heads of one network of
``sin q, cos q`` (the angles it is given: a joint whose angle is not an input, the Racer-5's
vertical base axis, changes neither, and every derivative with respect to it is zero). The
torque is the Euler-Lagrange equation plus a friction network per joint of that joint's velocity:

    tau = H qdd + (Hdot qd - 1/2 d(qd^T H qd)/dq) + dV/dq + tau_f(qd)
          inertial  Coriolis                      gravity  friction

The derivatives with respect to q are carried forward through the network with its output
(forward mode, the layers' tangents written out: ``m`` directions for ``m`` angles), so the
torque is an ordinary differentiable function of the weights: training backpropagates through
it once (first-order autograd, no double backward), and TorchScript and ``torch.export`` trace
it like any network.

The module works on the learner's standardised inputs and targets (its ``forward`` maps them as
the other architectures do), and undoes the standardisation inside: every derivative is with
respect to the physical q and qd in rad and rad/s, and :meth:`LagrangianNN.parts` gives each
part in N m. Its sizes are scaled by the training data's statistics (``torque_scale``,
``qd_scale``, ``qdd_scale``: per-joint standard deviations), so that the network's outputs are
of order one: ``H_jj`` of order ``torque_scale_j / qdd_scale_j``.

>>> import torch
>>> net = LagrangianNN(n_inputs=3, n_outputs=1, q_columns=[0], qd_columns=[1], qdd_columns=[2])
>>> net(torch.zeros(4, 3)).shape
torch.Size([4, 1])
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import cast

import torch
from torch import nn

# the activations whose derivative is written out here (racer5.models.registry.ACTIVATION_NAMES)
_SQRT_HALF, _INV_SQRT_2PI = math.sqrt(0.5), 1.0 / math.sqrt(2.0 * math.pi)
PART_NAMES = ("inertial", "coriolis", "gravity", "friction")


def _activate(name: str, pre: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The activation of ``pre`` and its derivative (for the tangents)."""
    if name == "tanh":
        out = torch.tanh(pre)
        return out, 1.0 - out * out
    if name == "gelu":  # exact GELU: x Phi(x); d/dx = Phi(x) + x phi(x)
        cdf = 0.5 * (1.0 + torch.erf(pre * _SQRT_HALF))
        return pre * cdf, cdf + pre * _INV_SQRT_2PI * torch.exp(-0.5 * pre * pre)
    if name == "relu":
        slope = (pre > 0).to(pre.dtype)
        return pre * slope, slope
    if name == "leaky_relu":  # torch's default negative slope
        slope = torch.where(pre > 0, 1.0, 0.01).to(pre.dtype)
        return pre * slope, slope
    raise ValueError(f"activation {name!r} is not one of tanh, gelu, relu, leaky_relu")


def _linear_init(weight: torch.Tensor, bias: torch.Tensor, fan_in: int) -> None:
    """``nn.Linear``'s default initialisation (uniform in +-1/sqrt(fan_in))."""
    bound = 1.0 / math.sqrt(fan_in)
    with torch.no_grad():
        weight.uniform_(-bound, bound)
        bias.uniform_(-bound, bound)


class _FrictionNets(nn.Module):
    """One small MLP per joint, of that joint's velocity only, evaluated side by side: weights
    (J, out, in). Its inputs per joint: ``qd / qd_scale`` and ``tanh(qd / velocity)``, a smooth
    sign, so a Coulomb level is one weight rather than a steep ramp to learn. The network uses
    ``f(qd) - f(0)``: friction is zero at rest, so it cannot take a constant from gravity."""

    def __init__(self, n: int, hidden: Sequence[int], activation: str, velocity: float) -> None:
        super().__init__()
        self.activation, self.velocity = activation, float(velocity)
        widths = [2, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in itertools.pairwise(widths):
            w, c = torch.empty(n, b, a), torch.empty(n, b)
            _linear_init(w, c, a)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(c))

    def forward(self, qd: torch.Tensor, qd_scale: torch.Tensor) -> torch.Tensor:
        """(B, J) velocities (rad/s) -> (B, J) friction torques in units of each joint's torque scale."""
        z = torch.stack([qd / qd_scale, torch.tanh(qd / self.velocity)], dim=2)  # (B, J, 2)
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            z = torch.einsum("bji,joi->bjo", z, w) + b
            if k < last:
                z = _activate(self.activation, z)[0]
        return z.squeeze(2)


def _placement(n: int, l_scale: torch.Tensor) -> torch.Tensor:
    """(n(n+1)/2, n*n): the head's L entries (the diagonal, then the strictly lower part row by row)
    into L flattened, each row scaled by ``l_scale`` (so that H_jj is of order torque_j / qdd_j)."""
    rows, cols = torch.tril_indices(n, n, offset=-1)
    where = torch.cat([torch.arange(n) * (n + 1), rows * n + cols])
    row_of = torch.cat([torch.arange(n), rows])
    place = torch.zeros(len(where), n * n, dtype=torch.float32)
    place[torch.arange(len(where)), where] = l_scale[row_of]
    return place


class LagrangianNN(nn.Module):
    """Mass matrix, potential energy and friction networks; torque by Euler-Lagrange.

    ``q_columns[k]``, ``qd_columns[k]``, ``qdd_columns[k]``: the input columns of the k-th
    predicted joint's angle (-1: not an input), velocity and acceleration. ``x_mean, x_scale``
    and ``y_mean, y_scale``: the learner's standardisation of inputs and targets (identity by
    default). ``hidden``: the energy network's layers, then each friction network's.
    """

    place: torch.Tensor
    x_mean: torch.Tensor
    x_scale: torch.Tensor
    y_mean: torch.Tensor
    y_scale: torch.Tensor
    torque_scale: torch.Tensor
    qd_scale: torch.Tensor
    qd_cols: torch.Tensor
    qdd_cols: torch.Tensor
    q_cols: torch.Tensor
    q_dof: torch.Tensor
    to_joint: torch.Tensor

    def __init__(
        self,
        n_inputs: int,
        n_outputs: int,
        q_columns: Sequence[int],
        qd_columns: Sequence[int],
        qdd_columns: Sequence[int],
        x_mean: Sequence[float] | None = None,
        x_scale: Sequence[float] | None = None,
        y_mean: Sequence[float] | None = None,
        y_scale: Sequence[float] | None = None,
        torque_scale: Sequence[float] | None = None,
        qd_scale: Sequence[float] | None = None,
        qdd_scale: Sequence[float] | None = None,
        hidden: Sequence[Sequence[int]] = ((64, 64), (16,)),
        activation: str = "tanh",
        epsilon: float = 1e-4,
        friction_velocity: float = 0.05,
    ) -> None:
        super().__init__()
        n = n_outputs
        for name, cols in (("q_columns", q_columns), ("qd_columns", qd_columns), ("qdd_columns", qdd_columns)):
            if len(cols) != n or any(not -1 <= c < n_inputs for c in cols):
                raise ValueError(f"{name}: {list(cols)} must give {n} input columns in 0..{n_inputs - 1} (or -1)")
        if min(qd_columns) < 0 or min(qdd_columns) < 0:
            raise ValueError("every predicted joint needs its velocity and acceleration as inputs")
        if len(hidden) != 2 or not all(hidden):
            raise ValueError(f"hidden: {list(hidden)} must be the energy network's layers and the friction networks'")
        _activate(activation, torch.zeros(1))  # refuses an unknown name
        self.n, self.activation, self.epsilon = n, activation, float(epsilon)
        ones_x, ones_y = [1.0] * n_inputs, [1.0] * n
        self._buffer("x_mean", x_mean or [0.0] * n_inputs)
        self._buffer("x_scale", x_scale or ones_x)
        self._buffer("y_mean", y_mean or [0.0] * n)
        self._buffer("y_scale", y_scale or ones_y)
        torque = torch.tensor(list(torque_scale or ones_y), dtype=torch.float32)
        self._buffer("torque_scale", torque)
        self._buffer("qd_scale", qd_scale or ones_y)
        self.v_scale = float(torque.mean())
        q_cols = [c for c in q_columns if c >= 0]
        self.m = len(q_cols)
        self.register_buffer("q_cols", torch.tensor(q_cols, dtype=torch.long), persistent=False)
        q_dof = [k for k, c in enumerate(q_columns) if c >= 0]
        self.register_buffer("q_dof", torch.tensor(q_dof, dtype=torch.long), persistent=False)
        # a derivative with respect to the inputs' angles -> the joints' torques (0 where no angle)
        self.register_buffer("to_joint", torch.eye(n, dtype=torch.float32)[q_dof], persistent=False)
        self.register_buffer("qd_cols", torch.tensor(list(qd_columns), dtype=torch.long), persistent=False)
        self.register_buffer("qdd_cols", torch.tensor(list(qdd_columns), dtype=torch.long), persistent=False)
        l_scale = torch.sqrt(torque / torch.tensor(list(qdd_scale or ones_y), dtype=torch.float32))
        self.register_buffer("place", _placement(n, l_scale), persistent=False)
        self.n_entries = len(self.place)
        widths = [2 * self.m, *hidden[0]]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(widths))
        self.head = nn.Linear(widths[-1], self.n_entries + 1)  # L's diagonal, L's lower part, V
        self.friction = _FrictionNets(n, hidden[1], activation, friction_velocity)

    def _buffer(self, name: str, values: Sequence[float] | torch.Tensor) -> None:
        self.register_buffer(name, torch.as_tensor(values, dtype=torch.float32).clone(), persistent=False)

    def state(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Physical angles of the inputs (B, m), velocities and accelerations (B, J) of standardised ``x``."""
        phys = x * self.x_scale + self.x_mean
        pick = phys.index_select
        return pick(1, self.q_cols), pick(1, self.qd_cols), pick(1, self.qdd_cols)

    def energies(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """At the angles ``q`` (B, m): L (B, J, J), its derivatives dL/dq_k (B, m, J, J), the potential
        energy V (B,) in J and dV/dq (B, m) in N m."""
        s, c = torch.sin(q), torch.cos(q)
        layers = cast(list[nn.Linear], list(self.layers))  # at least one (hidden is checked)
        first = layers[0]
        w = first.weight  # (h, 2m): sin columns, then cos columns
        out = torch.cat([s, c], dim=1) @ w.t() + first.bias
        # d(pre)/dq_k = W[:, k] cos q_k - W[:, m + k] sin q_k: (B, m, h)
        d_out = c.unsqueeze(2) * w[:, : self.m].t() - s.unsqueeze(2) * w[:, self.m :].t()
        for k, layer in enumerate(layers):
            if k:
                out, d_out = layer(out), d_out @ layer.weight.t()
            out, slope = _activate(self.activation, out)
            d_out = d_out * slope.unsqueeze(1)
        out, d_out = self.head(out), d_out @ self.head.weight.t()
        n, raw_diag = self.n, out[:, : self.n]
        # L's entries put in place, each row scaled, by one product with a constant matrix
        entries = torch.cat([nn.functional.softplus(raw_diag), out[:, n:-1]], dim=1)
        d_entries = torch.cat([torch.sigmoid(raw_diag).unsqueeze(1) * d_out[:, :, :n], d_out[:, :, n:-1]], dim=2)
        chol = (entries @ self.place).view(-1, n, n)  # -1: the batch (traced and exported dynamic)
        d_chol = (d_entries @ self.place).view(-1, self.m, n, n)
        return chol, d_chol, out[:, -1] * self.v_scale, d_out[:, :, -1] * self.v_scale

    def parts(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """The torque's parts in N m, each (B, J), of standardised inputs ``x``: inertial ``H qdd``,
        Coriolis ``Hdot qd - 1/2 d(qd^T H qd)/dq``, gravity ``dV/dq`` and friction."""
        q, qd, qdd = self.state(x)
        chol, d_chol, _, d_v = self.energies(q)
        n, m = self.n, self.m
        qd3, chol_t = qd.unsqueeze(2), chol.transpose(1, 2)
        lt_qd = chol_t @ qd3  # L^T qd: (B, J, 1)
        inertial = (chol @ (chol_t @ qdd.unsqueeze(2))).squeeze(2) + self.epsilon * qdd
        # Ldot = sum_k qd_k dL/dq_k over the angles H depends on; Hdot = Ldot L^T + L Ldot^T
        l_dot = (qd.index_select(1, self.q_dof).unsqueeze(1) @ d_chol.view(-1, m, n * n)).view(-1, n, n)
        hdot_qd = l_dot @ lt_qd + chol @ (l_dot.transpose(1, 2) @ qd3)
        # 1/2 d(qd^T H qd)/dq_k = qd^T dL_k L^T qd
        half = ((d_chol.view(-1, m * n, n) @ lt_qd).view(-1, m, n) @ qd3).squeeze(2)
        coriolis = hdot_qd.squeeze(2) - half @ self.to_joint
        gravity = d_v @ self.to_joint
        # friction is zero at rest (as the truth's smooth law is): no constant for it to take from gravity
        friction = (self.friction(qd, self.qd_scale) - self.friction(qd[:1] * 0, self.qd_scale)) * self.torque_scale
        return {"inertial": inertial, "coriolis": coriolis, "gravity": gravity, "friction": friction}

    def mass_matrix(self, x: torch.Tensor) -> torch.Tensor:
        """H(q) (B, J, J) at standardised inputs ``x``, in kg m^2 (rotor inertias included)."""
        chol = self.energies(self.state(x)[0])[0]
        return chol @ chol.transpose(1, 2) + self.epsilon * torch.eye(self.n, dtype=chol.dtype)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        parts = self.parts(x)
        tau = parts["inertial"] + parts["coriolis"] + parts["gravity"] + parts["friction"]
        return (tau - self.y_mean) / self.y_scale
