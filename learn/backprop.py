"""One training step of an architecture written out: forward, backward and Adam, without autograd.

The networks here are small (700 to 10,000 weights) and a step on a batch of 256 rows is mostly
PyTorch's per-operation bookkeeping, not arithmetic: on one core, autograd's forward and
backward of the single NN take about 250 us where the same ATen kernels called in a row take
about 70 us, and ``Optimizer.step`` adds about 90 us of Python around a 4 us fused Adam kernel
(benchmarks/train_throughput.py). :func:`training_step` returns a step that calls the kernels
autograd itself would call, in the order it would call them (``addmm`` forward, ``mm`` and
``sum`` backward, the activations' own ``*_backward`` kernels, ``mse_loss_backward``), and Adam's
``_fused_adam_`` (:class:`FusedAdam`): the gradients and the weights are those of
``loss.backward(); opt.step()``, bit for bit, step after step (tests/learn/test_backprop.py).

What it covers: the three architectures of :mod:`racer5.models` (an :class:`~racer5.models.MLP`
per group; the multiple NN's groups side by side; the cascade's torques of group k-1 fed to
group k, their gradient carried back), every activation, no dropout. Anything else (dropout's
random masks, a network from elsewhere) gets the autograd step, which gives the same numbers
more slowly. :func:`optimizer_for` gives the optimizers the step drives without ``torch.optim``
(:class:`FusedAdam`, :class:`ForeachSGD`, :class:`ForeachRMSprop`: the kernels and ``_foreach``
operations torch's own run, the same weights); a ``torch.optim`` optimizer given instead is
stepped by ``opt.step()`` after the hand-written backward (a fused Adam on its own state).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import nn

from racer5.models.architectures import MLP, CascadeNN, MultipleNN, SingleNN

# (batch inputs, batch targets) -> (predictions, mean squared error), the weights updated
Step = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]

_aten = torch.ops.aten
_BETAS, _EPS, _ALPHA = (0.9, 0.999), 1e-8, 0.99  # torch's defaults for Adam (and RMSprop's alpha)


def training_step(model: nn.Module, opt: torch.optim.Optimizer | HandOptimizer) -> Step:
    """A step that trains ``model`` with ``opt`` (:func:`optimizer_for`) on the mean squared error
    of one batch: the hand-written one where :func:`supported`, else ``zero_grad();
    loss.backward(); opt.step()``."""
    if supported(model):
        return _HandStep(model, opt)
    assert isinstance(opt, torch.optim.Optimizer), "the hand-stepped optimizers step the hand-written passes only"
    return autograd_step(model, opt)


def autograd_step(model: nn.Module, opt: torch.optim.Optimizer) -> Step:
    """The textbook step: ``zero_grad(); loss.backward(); opt.step()`` (any network)."""
    loss_fn = nn.MSELoss()

    def step(xb: torch.Tensor, yb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        pred = model(xb)
        loss = loss_fn(pred, yb)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return pred.detach(), loss.detach()

    return step


def supported(model: nn.Module) -> bool:
    """Whether the hand-written step covers ``model``: one of the three architectures, built of
    MLPs of Linear layers and the activations of :data:`_BACKWARD`, with no dropout."""
    if not isinstance(model, (SingleNN, MultipleNN, CascadeNN)):
        return False
    nets = [net for _, net in mlps(model)]
    for net in nets:
        if not isinstance(net, MLP):
            return False
        for i, layer in enumerate(net):
            if i % 2 == 0 and not isinstance(layer, nn.Linear):
                return False
            if i % 2 == 1 and type(layer) not in _BACKWARD:
                return False  # dropout among them shifts the pattern too
    return len(list(model.parameters())) == sum(len(list(n.parameters())) for n in nets)


def _leaky_relu_backward(grad: torch.Tensor, pre: torch.Tensor, post: torch.Tensor, layer: nn.Module) -> torch.Tensor:
    assert isinstance(layer, nn.LeakyReLU)
    return _aten.leaky_relu_backward(grad, pre, layer.negative_slope, False)


def _relu_backward(grad: torch.Tensor, pre: torch.Tensor, post: torch.Tensor, layer: nn.Module) -> torch.Tensor:
    return _aten.threshold_backward(grad, post, 0)


def _tanh_backward(grad: torch.Tensor, pre: torch.Tensor, post: torch.Tensor, layer: nn.Module) -> torch.Tensor:
    return _aten.tanh_backward(grad, post)


def _gelu_backward(grad: torch.Tensor, pre: torch.Tensor, post: torch.Tensor, layer: nn.Module) -> torch.Tensor:
    assert isinstance(layer, nn.GELU)
    return _aten.gelu_backward(grad, pre, approximate=layer.approximate)


# each activation's backward, as autograd computes it (from its input or its output)
_BACKWARD: dict[type, Callable[[torch.Tensor, torch.Tensor, torch.Tensor, nn.Module], torch.Tensor]] = {
    nn.LeakyReLU: _leaky_relu_backward,
    nn.ReLU: _relu_backward,
    nn.Tanh: _tanh_backward,
    nn.GELU: _gelu_backward,
}


def mlps(model: nn.Module) -> list[tuple[str, MLP]]:
    """The MLPs of one of the three architectures, with their parameters' name prefixes, in
    forward order (the single NN's one; one per group)."""
    if isinstance(model, SingleNN):
        return [("net.", model.net)]
    assert isinstance(model, (MultipleNN, CascadeNN))
    return [(f"nets.{k}.", net) for k, net in enumerate(model.nets)]  # type: ignore[misc]


class _Net:
    """One MLP's forward (keeping what its backward needs) and backward (into the gradients).

    ``stacked``: K networks of one shape at once, every weight (K, out, in) and bias (K, out),
    their activations feature-major, (K, width, B), so that each product is ``W @ z`` on
    contiguous (width, B) blocks (on these shapes, with inner sizes of 1 to 50, 2-2.5x faster
    than the row-major (K, B, width) products); an input shared by the K networks is (in, B),
    and its layer is one (K out, in) x (in, B) product."""

    def __init__(
        self,
        acts: Sequence[nn.Module],
        weights: Sequence[torch.Tensor],
        biases: Sequence[torch.Tensor],
        weight_grads: Sequence[torch.Tensor],
        bias_grads: Sequence[torch.Tensor],
        stacked: bool = False,
    ) -> None:
        self.acts, self.stacked = list(acts), stacked
        self.weights, self.biases = list(weights), list(biases)
        self.weight_grads, self.bias_grads = list(weight_grads), list(bias_grads)
        self.inputs: list[torch.Tensor] = []  # each linear layer's input (the activations)
        self.pres: list[torch.Tensor] = []  # each activation's input

    @classmethod
    def of(
        cls,
        mlp: MLP,
        prefix: str = "",
        params: dict[str, torch.Tensor] | None = None,
        grads: dict[str, torch.Tensor] | None = None,
    ) -> _Net:
        """An MLP module's own network, its gradients in ``.grad`` (where its optimizer reads
        them); with ``params`` and ``grads`` (name -> (K, ...) views, ``prefix`` the MLP's name
        prefix in them), K stacked copies of its shape instead."""
        linears = [(f"{prefix}{i}.", layer) for i, layer in enumerate(mlp) if isinstance(layer, nn.Linear)]
        acts = [layer for layer in mlp if not isinstance(layer, nn.Linear)]
        if params is not None and grads is not None:
            return cls(
                acts, [params[n + "weight"] for n, _ in linears], [params[n + "bias"] for n, _ in linears],
                [grads[n + "weight"] for n, _ in linears], [grads[n + "bias"] for n, _ in linears], stacked=True,
            )  # fmt: skip
        for _, lin in linears:
            lin.weight.grad = torch.zeros_like(lin.weight)
            lin.bias.grad = torch.zeros_like(lin.bias)
        return cls(
            acts,
            [lin.weight.detach() for _, lin in linears],
            [lin.bias.detach() for _, lin in linears],
            [lin.weight.grad for _, lin in linears],  # type: ignore[misc]
            [lin.bias.grad for _, lin in linears],  # type: ignore[misc]
        )

    def _linear(self, k: int, z: torch.Tensor) -> torch.Tensor:
        if not self.stacked:
            return _aten.addmm(self.biases[k], z, self.weights[k].t())
        w, b = self.weights[k], self.biases[k]
        if z.dim() == 2:  # the input the K networks share: one product for all of them
            n, out = w.shape[0], w.shape[1]
            return torch.addmm(b.reshape(n * out, 1), w.reshape(n * out, -1), z).view(n, out, -1)
        return torch.baddbmm(b.unsqueeze(2), w, z)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        self.inputs, self.pres = [z], []
        for k, act in enumerate(self.acts):
            self.pres.append(self._linear(k, z))
            z = act(self.pres[-1])
            self.inputs.append(z)
        return self._linear(len(self.acts), z)

    def backward(self, grad: torch.Tensor, need_input: bool) -> torch.Tensor | None:
        """The weights' gradients from the output's ``grad``; the input's gradient if asked."""
        for k in range(len(self.weights) - 1, -1, -1):
            z = self.inputs[k]
            if not self.stacked:
                torch.mm(grad.t(), z, out=self.weight_grads[k])
                torch.sum(grad, 0, out=self.bias_grads[k])
            elif z.dim() == 2:  # a shared input: every network's weight gradient in one product
                n, out = grad.shape[0], grad.shape[1]  # (in, K out): 1.3x faster than (K out, in) here
                self.weight_grads[k].copy_(torch.mm(z, grad.reshape(n * out, -1).t()).t().view(n, out, -1))
                torch.sum(grad, 2, out=self.bias_grads[k])
            else:
                torch.bmm(grad, z.transpose(1, 2), out=self.weight_grads[k])
                torch.sum(grad, 2, out=self.bias_grads[k])
            if k == 0 and not need_input:
                return None
            grad = torch.bmm(self.weights[k].transpose(1, 2), grad) if self.stacked else torch.mm(grad, self.weights[k])
            if k:
                act = self.acts[k - 1]
                grad = _BACKWARD[type(act)](grad, self.pres[k - 1], self.inputs[k], act)
        return grad


class Passes:
    """The forward and backward passes of a whole architecture (:func:`supported`) over its
    networks: one model's (:meth:`of`), or K stacked copies of one shape (``racer5.learn.batched``).
    One model's inputs, predictions and gradients are (B, F) and (B, T); K stacked networks
    take the same (B, F) inputs and give feature-major (K, T, B) predictions (:class:`_Net`),
    their gradient given the same way. ``self.dim`` is the features' dimension."""

    def __init__(self, model: nn.Module, nets: Sequence[_Net]) -> None:
        self.nets = list(nets)
        self.stacked = self.nets[0].stacked
        self.dim = -2 if self.stacked else -1
        if isinstance(model, SingleNN):
            self.groups: list[tuple[torch.Tensor, torch.Tensor]] = []
            self.cascade = False
        else:
            assert isinstance(model, (MultipleNN, CascadeNN))
            self.groups = [(model._index("in", k), model._index("out", k)) for k in range(len(self.nets))]
            self.order = model.order
            self.cascade = isinstance(model, CascadeNN)
            widths = [len(out) for _, out in self.groups]
            self.offsets = [sum(widths[:k]) for k in range(len(widths))]

    @classmethod
    def of(cls, model: nn.Module) -> Passes:
        return cls(model, [_Net.of(mlp) for _, mlp in mlps(model)])

    @classmethod
    def of_stacked(cls, model: nn.Module, params: dict[str, torch.Tensor], grads: dict[str, torch.Tensor]) -> Passes:
        """K stacked copies of ``model``'s shape: its parameters' names -> (K, ...) views."""
        return cls(model, [_Net.of(mlp, prefix, params, grads) for prefix, mlp in mlps(model)])

    def forward(self, x: torch.Tensor, k: int = 0) -> torch.Tensor:
        """The prediction for inputs ``x`` (B, F); stacked: ``k`` networks' (K, T, B)."""
        if self.stacked:
            x = x.t()  # (F, B): shared by the K networks
        if not self.groups:
            return self.nets[0].forward(x)
        outs: list[torch.Tensor] = []
        for net, (inputs, _) in zip(self.nets, self.groups, strict=True):
            z = x.index_select(self.dim, inputs)
            if self.cascade and outs:
                z = torch.cat([z.expand(k, *z.shape) if self.stacked else z, outs[-1]], dim=self.dim)
            outs.append(net.forward(z))
        return torch.cat(outs, dim=self.dim).index_select(self.dim, self.order)

    def backward(self, grad: torch.Tensor) -> None:
        """Every weight's gradient from the prediction's ``grad`` (after :meth:`forward`)."""
        if not self.groups:
            self.nets[0].backward(grad, need_input=False)
            return
        # as autograd does it: the concatenated outputs' gradient (index_select's backward), then
        # each group's columns of it as a view (a copy would be summed in another order)
        d = self.dim
        cat = torch.zeros_like(grad).index_add_(grad.dim() + d, self.order, grad)
        fed: torch.Tensor | None = None  # the gradient group k+1's input gives group k's torques
        for k in range(len(self.nets) - 1, -1, -1):
            g = cat.narrow(d, self.offsets[k], len(self.groups[k][1]))
            if fed is not None:
                g = g + fed
            dz = self.nets[k].backward(g, need_input=self.cascade and k > 0)
            fed = None if dz is None else dz.narrow(d, len(self.groups[k][0]), dz.shape[d] - len(self.groups[k][0]))


class _HandStep:
    """:func:`training_step`'s hand-written step (see the module's docstring)."""

    def __init__(self, model: nn.Module, opt: torch.optim.Optimizer | HandOptimizer) -> None:
        self.opt = opt
        self.passes = Passes.of(model)
        self.hand = FusedAdam.of(opt) if isinstance(opt, torch.optim.Optimizer) else opt

    def __call__(self, xb: torch.Tensor, yb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            pred = self.passes.forward(xb)
            loss = _aten.mse_loss(pred, yb, 1)
            grad = _aten.mse_loss_backward(torch.ones((), dtype=pred.dtype), pred, yb, 1)
            self.passes.backward(grad)
            if self.hand is not None:
                self.hand.step()
            else:
                self.opt.step()
        return pred, loss


class FusedAdam:
    """Adam as ``torch.optim.Adam(fused=True)`` steps it (the same ``_fused_adam_`` kernel after
    the same float32 step count's increment: the same weights), without ``torch.optim`` around
    it: ``Optimizer.step``'s Python costs 20x the kernel here, and the first optimizer a process
    builds imports ``torch._dynamo`` (1-3 s). The parameters' gradients are read from ``.grad``
    (the hand-written step writes them there) from the first step on. One step count serves
    every parameter (one add a step, not a ``_foreach_add_`` over the list)."""

    def __init__(
        self, params: Sequence[torch.Tensor], lr: float, betas: tuple[float, float] = _BETAS, eps: float = _EPS
    ) -> None:
        self.params, self.lr, self.eps = list(params), float(lr), float(eps)
        self.betas = float(betas[0]), float(betas[1])
        self.exp_avgs = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sqs = [torch.zeros_like(p) for p in self.params]
        self.count = torch.zeros((), dtype=torch.float32)
        self.grads: list[torch.Tensor] | None = None

    @staticmethod
    def available() -> bool:
        return hasattr(torch, "_fused_adam_")

    @classmethod
    def of(cls, opt: torch.optim.Optimizer) -> FusedAdam | None:
        """The steps of a torch fused Adam of one group, on its own state (``opt.state`` holds
        the tensors this steps, so it reads as ``opt.step()`` would have left it; do not mix in
        ``opt.step()`` calls: the shared step count would count once per parameter); None where
        ``opt`` is anything else."""
        if type(opt) is not torch.optim.Adam or len(opt.param_groups) != 1 or not cls.available():
            return None
        g = opt.param_groups[0]
        if not g.get("fused") or g["amsgrad"] or g["weight_decay"] or g["maximize"] or g.get("decoupled_weight_decay"):
            return None
        if isinstance(g["lr"], torch.Tensor) or g.get("capturable") or g.get("differentiable"):
            return None
        adam = cls(g["params"], g["lr"], g["betas"], g["eps"])
        states = [opt.state[p] for p in adam.params]
        if any(states):  # it has stepped already: go on from its state
            if not all(states):
                return None
            adam.count = states[0]["step"]
            adam.exp_avgs = [s["exp_avg"] for s in states]
            adam.exp_avg_sqs = [s["exp_avg_sq"] for s in states]
        for s, m, v in zip(states, adam.exp_avgs, adam.exp_avg_sqs, strict=True):
            s.update(step=adam.count, exp_avg=m, exp_avg_sq=v)
        return adam

    def step(self) -> None:
        if self.grads is None:
            self.grads = [p.grad for p in self.params]  # type: ignore[misc]
        self.count.add_(1)
        torch._fused_adam_(
            self.params, self.grads, self.exp_avgs, self.exp_avg_sqs, [], [self.count] * len(self.params),
            lr=self.lr, beta1=self.betas[0], beta2=self.betas[1], weight_decay=0.0, eps=self.eps, amsgrad=False,
            maximize=False,
        )  # fmt: skip


class ForeachSGD:
    """SGD as ``torch.optim.SGD(foreach=True)`` steps it with its defaults (no momentum, no
    weight decay): the same ``_foreach_add_``, the same weights, without ``torch.optim`` around
    it (:class:`FusedAdam` says why). The gradients are read from ``.grad``."""

    def __init__(self, params: Sequence[torch.Tensor], lr: float) -> None:
        self.params, self.lr = list(params), float(lr)
        self.grads: list[torch.Tensor] | None = None

    def step(self) -> None:
        if self.grads is None:
            self.grads = [p.grad for p in self.params]  # type: ignore[misc]
        torch._foreach_add_(self.params, self.grads, alpha=-self.lr)


class ForeachRMSprop(ForeachSGD):
    """RMSprop as ``torch.optim.RMSprop(foreach=True)`` steps it with its defaults (alpha 0.99,
    eps 1e-8, no momentum, not centered): the same ``_foreach`` operations in its order, the
    same weights."""

    def __init__(self, params: Sequence[torch.Tensor], lr: float, alpha: float = _ALPHA, eps: float = _EPS) -> None:
        super().__init__(params, lr)
        self.alpha, self.eps = float(alpha), float(eps)
        self.square_avgs = [torch.zeros_like(p) for p in self.params]

    def step(self) -> None:
        if self.grads is None:
            self.grads = [p.grad for p in self.params]  # type: ignore[misc]
        torch._foreach_mul_(self.square_avgs, self.alpha)
        torch._foreach_addcmul_(self.square_avgs, self.grads, self.grads, value=1 - self.alpha)
        avg = torch._foreach_sqrt(self.square_avgs)
        torch._foreach_add_(avg, self.eps)
        torch._foreach_addcdiv_(self.params, self.grads, avg, value=-self.lr)


# the optimizers stepped without torch.optim under the hand-written step
HandOptimizer = FusedAdam | ForeachSGD
_HAND = {"adam": FusedAdam, "sgd": ForeachSGD, "rmsprop": ForeachRMSprop}

OPTIMIZERS = {"adam": torch.optim.Adam, "sgd": torch.optim.SGD, "rmsprop": torch.optim.RMSprop}


def make_optimizer(name: str, model: nn.Module, lr: float) -> torch.optim.Optimizer:
    """The named optimizer; Adam uses PyTorch's fused CPU kernel (same algorithm, 1.5x faster
    on these tiny networks), the others their multi-tensor (foreach) form."""
    if name == "adam":
        return torch.optim.Adam(model.parameters(), lr=lr, fused=True)
    return OPTIMIZERS[name](model.parameters(), lr=lr, foreach=True)


def optimizer_for(name: str, model: nn.Module, lr: float) -> torch.optim.Optimizer | HandOptimizer:
    """What :func:`training_step` steps ``model`` with: under the hand-written step,
    :class:`FusedAdam`, :class:`ForeachSGD` or :class:`ForeachRMSprop`; else
    :func:`make_optimizer`'s (the same numbers either way)."""
    if name in _HAND and supported(model) and (name != "adam" or FusedAdam.available()):
        return _HAND[name](list(model.parameters()), lr)
    return make_optimizer(name, model, lr)


__all__ = [
    "OPTIMIZERS",
    "ForeachRMSprop",
    "ForeachSGD",
    "FusedAdam",
    "HandOptimizer",
    "Passes",
    "Step",
    "autograd_step",
    "make_optimizer",
    "mlps",
    "optimizer_for",
    "supported",
    "training_step",
]
