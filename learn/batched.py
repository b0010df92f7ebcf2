"""Networks of one architecture trained side by side, as one batched computation.

:func:`train_side_by_side` trains K training configurations that share the architecture, the
data, the split, the batch size and the epochs, and differ in hidden sizes, learning rate and
optimizer (a tuning search's trials) or in the seed of their initial weights (an ensemble's
members, :mod:`racer5.learn.ensemble`; the first one's seed sets the split and the batches):
their parameters are stacked (views of one (K, P) tensor) and every step runs the hand-written
forward and backward of :mod:`racer5.learn.backprop` for all K networks at once as batched matrix products (``baddbmm``,
``bmm``) on the same batch, then one optimizer step with a learning rate per network on the
(K, P) tensor (a few operations, whatever the number of layers).

Different hidden sizes share one shape: each network is padded to the largest size at every
layer with zero weights. That is exact, not approximate: a padded unit has zero input weights
and bias, so its activation is 0 (leaky_relu, relu, tanh and gelu all map 0 to 0), and zero
output weights, so it changes nothing; both its gradients are zero, so SGD, Adam and RMSprop
leave it at zero. Each network starts from the weights it would have alone (built with the same
seed), sees the same batches in the same order, and so trains as it would alone, up to float32
rounding of the batched matrix products. Networks must share the number of layers and have no
dropout (its random draws depend on the tensor size); early stopping (``patience``) is per
network. Each result is a normal :class:`~racer5.learn.train.TrainResult` of the network at its
own size.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from torch import nn

from racer5.learn.backprop import _ALPHA, _BETAS, _EPS, OPTIMIZERS, FusedAdam, Passes
from racer5.learn.config import TrainConfig
from racer5.learn.data import Dataset, Scalers, Split, split
from racer5.learn.errors import LearnError
from racer5.learn.train import (
    _BLOCK,
    SPLIT_LOSSES,
    TrainingRows,
    TrainResult,
    _EarlyStopping,
    _standardised,
    epoch_evals,
    evaluate_many,
    finish,
    fit_scales,
    for_data,
    model_for,
    new_history,
)
from racer5.models.registry import BY_NAME as ARCHITECTURE_BY_NAME

_KEEP_EVAL = 64 << 20  # bytes: the evaluated splits' inputs and targets are kept between epochs up to this

# what the networks of one side-by-side run may differ in (the seed: their initial weights; the first's
# seed sets the split and the batches, shared: an ensemble's members, racer5.learn.ensemble)
_FREE = ("hidden", "lr", "optimizer", "seed")


def _shared(configs: Sequence[TrainConfig]) -> TrainConfig:
    first = replace(configs[0], hidden=None, lr=1e-3, optimizer="adam")
    for c in configs[1:]:
        if replace(c, hidden=None, lr=1e-3, optimizer="adam", seed=first.seed) != first:
            diff = [
                f for f in TrainConfig.__dataclass_fields__ if f not in _FREE and getattr(c, f) != getattr(first, f)
            ]
            raise LearnError(f"side by side: the networks differ in {', '.join(diff)} (only {', '.join(_FREE)} may)")
    if first.ensemble > 1:
        raise LearnError("side by side: an ensemble is itself networks side by side (train it alone)")
    if first.dropout > 0:
        raise LearnError("side by side: dropout > 0 (its random draws depend on the padded size)")
    if not ARCHITECTURE_BY_NAME[first.arch].fast_loop:
        raise LearnError(f"side by side: the {first.arch} network trains on autograd's step, one at a time")
    if first.prior != "none":
        raise LearnError("side by side: a physics prior (train hybrids one at a time)")
    return first


def _embed(small: nn.Module, big: nn.Module) -> None:
    """``small``'s weights into the top-left corner of ``big``'s (zeros elsewhere)."""
    with torch.no_grad():
        sp = dict(small.named_parameters())
        for name, p in big.named_parameters():
            s = sp[name]
            p.zero_()
            p[tuple(slice(0, d) for d in s.shape)] = s


def _cut(stacked: dict[str, torch.Tensor], i: int, small: nn.Module) -> None:
    """Network ``i`` of the stacked parameters into ``small`` (its own sizes)."""
    with torch.no_grad():
        for name, p in small.named_parameters():
            p.copy_(stacked[name][i][tuple(slice(0, d) for d in p.shape)])


# on_epoch(network, epoch, losses) -> False stops that network (pruned); its result is None
EpochHook = Callable[[int, int, dict[str, float]], bool]


def train_side_by_side(
    data: Dataset,
    configs: Sequence[TrainConfig],
    parts: Split | None = None,
    on_epoch: EpochHook | None = None,
    losses: Collection[str] = SPLIT_LOSSES,
) -> list[TrainResult | None]:
    """Train every configuration at once; results in the order given (see the module's docstring).

    ``on_epoch`` gets each running network's losses after every epoch; where it returns False the
    network stops there and its result is None (a pruned trial). ``losses``: the splits whose
    loss is computed after every epoch, as for :func:`~racer5.learn.train.train`.
    """
    if not configs:
        return []
    # stacked by optimizer, so that each optimizer's networks are one block of rows of the (K, P)
    # tensors and its step runs on that block alone
    order = sorted(range(len(configs)), key=lambda i: list(OPTIMIZERS).index(configs[i].optimizer))
    hook = None if on_epoch is None else (lambda j, epoch, losses: on_epoch(order[j], epoch, losses))
    results = _train_stacked(data, [configs[i] for i in order], parts, hook, losses)
    out: list[TrainResult | None] = [None] * len(configs)
    for j, i in enumerate(order):
        out[i] = results[j]
    return out


def _train_stacked(
    data: Dataset,
    configs: Sequence[TrainConfig],
    parts: Split | None,
    on_epoch: EpochHook | None,
    losses: Collection[str],
) -> list[TrainResult | None]:
    """:func:`train_side_by_side` of configurations ordered by optimizer."""
    configs = [for_data(c, data) for c in configs]
    base = _shared(configs)
    parts = parts or split(data, base.split or "sample", base.test_fraction, base.val_fraction, base.seed)
    if len(parts.train) < 2:
        raise LearnError(f"only {len(parts.train)} training samples")
    smalls, kwargs_list, bigs = _networks(data, configs, base)
    k = len(configs)
    params, flat, grad_views, grads = _stacked(bigs)
    passes = Passes.of_stacked(bigs[0], params, grad_views)
    scalers, eval_scale = fit_scales(data, data.y, parts.train, base.scaling)
    columns = _Columns.of(scalers, eval_scale, base.scaling)
    unit = columns.unit
    lr = torch.tensor([c.lr for c in configs], dtype=torch.float32)
    rows_of = _rows_of([c.optimizer for c in configs])
    # Adam's moments (RMSprop's running square in the second), a scratch for Adam's steps, the step count
    state = (torch.zeros_like(flat), torch.zeros_like(flat), torch.zeros_like(flat), torch.zeros(()))
    runs = _Runs.start(configs, smalls, kwargs_list, params, on_epoch)
    active = runs.active  # (K,) early stopping per network: a stopped one gets lr 0
    evals = epoch_evals(parts, losses, base.patience)
    split_losses = _SplitLosses(data, evals, scalers, columns, passes, k)
    gen = torch.Generator().manual_seed(base.seed)
    training = TrainingRows(scalers, data.x, data.y, parts.train)
    n, bs, step = len(parts.train), base.batch_size, 0
    for epoch in range(base.epochs):
        t0 = time.perf_counter()
        total = torch.zeros(k)
        perm = torch.randperm(n, generator=gen)
        for xb, yb in training.batches(perm, bs):
            with torch.no_grad():
                yb = yb.t()
                pred = passes.forward(xb, k)  # (K, T, B)
                diff = pred - yb
                batch_losses = (diff**2).mean(dim=(1, 2))
                passes.backward(diff.mul_(2.0 / yb.numel()))  # the gradient of the losses' sum
                step += 1
                _step(flat, grads, state, lr * active, rows_of, step)
                if unit is None:
                    total += batch_losses * len(xb)
                else:
                    total += (((pred - yb) / unit) ** 2).mean(dim=(1, 2)) * len(xb)
        seconds = (time.perf_counter() - t0) / k  # each network's share of the batched pass
        runs.end_epoch(epoch, total, n, seconds, {name: split_losses(name) for name in evals})
        if not bool(runs.active.any()):
            break
    return runs.results(data, parts, scalers, eval_scale)


def _networks(
    data: Dataset, configs: Sequence[TrainConfig], base: TrainConfig
) -> tuple[list[nn.Module], list[dict[str, Any]], list[nn.Module]]:
    """The K networks, each as it would start alone (built with its own seed), with their
    architectures' keyword arguments, and each again padded to the widest size at every layer
    (``_embed``: zeros around its own weights): (networks, their kwargs, the padded networks)."""
    smalls, kwargs_list = [], []
    for c in configs:  # each network as it would start alone
        torch.manual_seed(c.seed)
        model, kwargs = model_for(c, data)
        smalls.append(model)
        kwargs_list.append(kwargs)
    shapes = [[list(h) for h in c.hidden_sizes(len(kwargs_list[0].get("group_inputs", [0])))] for c in configs]
    depth = {tuple(len(h) for h in s) for s in shapes}
    if len(depth) != 1:
        raise LearnError("side by side: the networks differ in their number of layers")
    widest = [[max(s[g][layer] for s in shapes) for layer in range(len(shapes[0][g]))] for g in range(len(shapes[0]))]
    big_config = replace(base, hidden=tuple(tuple(h) for h in widest))
    bigs = []
    for small in smalls:
        big, _ = model_for(big_config, data)
        _embed(small, big)
        bigs.append(big)
    return smalls, kwargs_list, bigs


def _rows_of(kinds: Sequence[str]) -> dict[str, slice]:
    """Each optimizer's block of rows of the (K, P) tensors (``kinds``: each network's optimizer,
    ordered by optimizer)."""
    return {name: slice(kinds.index(name), len(kinds) - kinds[::-1].index(name)) for name in set(kinds)}


@dataclass(frozen=True)
class _Columns:
    """Per-target figures as (T, 1) columns, for the feature-major (K, T, B) predictions: the
    target scaler's scale and mean (float64: its inverse_transform), the metrics' scale (float64),
    and ``unit``: that scale in float32 where the networks train on unscaled targets (the training
    loss then divided by it, into metric units), else None (the loss's own units)."""

    y_scale: torch.Tensor
    y_mean: torch.Tensor
    metric_scale: torch.Tensor
    unit: torch.Tensor | None

    @classmethod
    def of(cls, scalers: Scalers, eval_scale: np.ndarray, scaling: bool) -> _Columns:
        """The columns of a run's scalers and metric scale (``scaling``: whether it standardises)."""

        def column(a: Any, dtype: type) -> torch.Tensor:
            return torch.from_numpy(np.asarray(a, dtype=dtype)).reshape(-1, 1)

        return cls(
            y_scale=column(scalers.y.scale_ if scalers.y.scale_ is not None else 1.0, np.float64),
            y_mean=column(scalers.y.mean_ if scalers.y.mean_ is not None else 0.0, np.float64),
            metric_scale=column(eval_scale, np.float64),
            unit=None if scaling else column(eval_scale, np.float32),
        )


class _SplitLosses:
    """Every network's scaled MSE on an evaluated split after an epoch (``evals``: split name ->
    rows), in batched passes a block of rows at a time. The splits' standardised inputs and
    targets are kept from one epoch to the next where they take at most ``_KEEP_EVAL`` bytes."""

    def __init__(
        self,
        data: Dataset,
        evals: dict[str, np.ndarray],
        scalers: Scalers,
        columns: _Columns,
        passes: Passes,
        k: int,
    ) -> None:
        self.data, self.evals, self.scalers = data, evals, scalers
        self.columns, self.passes, self.k = columns, passes, k
        self.block = max(1024, _BLOCK // k)  # the K networks' activations of a block: as one network's of _BLOCK rows
        rows = sum(len(r) for r in evals.values())
        self.keep = rows * (data.x.shape[1] * 4 + data.y.shape[1] * 8) <= _KEEP_EVAL
        self.kept: dict[str, list[tuple[torch.Tensor, torch.Tensor]]] = {}

    def _blocks(self, name: str) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """Split ``name``'s (standardised inputs, targets (T, B) float64), a block of rows at a time."""
        if name in self.kept:
            yield from self.kept[name]
            return
        rows, blocks = self.evals[name], []
        for i in range(0, len(rows), self.block):
            r = rows[i : i + self.block]
            pair = _standardised(self.scalers.x, self.data.x, r), torch.from_numpy(self.data.y[r]).double().t()
            if self.keep:
                blocks.append(pair)
            yield pair
        if self.keep:
            self.kept[name] = blocks

    def __call__(self, name: str) -> np.ndarray:
        """(K,) every network's scaled MSE on split ``name``."""
        c = self.columns
        total = torch.zeros(self.k, dtype=torch.float64)
        with torch.no_grad():
            for xs, y in self._blocks(name):
                z = self.passes.forward(xs, self.k).double()
                # the scaler's inverse_transform (x * scale + mean, float64) for all K at once
                err = (z.mul_(c.y_scale).add_(c.y_mean).sub_(y)).div_(c.metric_scale)
                total += err.square_().sum(dim=(1, 2))
        return total.numpy() / (len(self.evals[name]) * c.metric_scale.shape[0])


@dataclass
class _Runs:
    """The K networks' runs, as they train: each network at its own size (``smalls``, with its
    config and architecture's keyword arguments), the stacked parameters it is cut from, its
    history, whether it still trains (``active``: a stopped one's rate is 0), whether it was
    pruned, and its early stopping (``stopping``)."""

    configs: list[TrainConfig]
    smalls: list[nn.Module]
    kwargs: list[dict[str, Any]]
    params: dict[str, torch.Tensor]
    on_epoch: EpochHook | None
    active: torch.Tensor
    histories: list[dict[str, list[float]]]
    pruned: list[bool]
    stopping: list[_EarlyStopping]

    @classmethod
    def start(
        cls,
        configs: list[TrainConfig],
        smalls: list[nn.Module],
        kwargs: list[dict[str, Any]],
        params: dict[str, torch.Tensor],
        on_epoch: EpochHook | None,
    ) -> _Runs:
        """Every network active, with an empty history."""
        k = len(configs)
        histories = [new_history() for _ in range(k)]
        stopping = [_EarlyStopping(configs[0].patience) for _ in range(k)]  # the networks share it (_shared)
        return cls(
            configs, smalls, kwargs, params, on_epoch, torch.ones(k, dtype=torch.bool), histories, [False] * k, stopping
        )

    def end_epoch(
        self, epoch: int, total: torch.Tensor, n: int, seconds: float, split_losses: dict[str, np.ndarray]
    ) -> None:
        """Each active network's figures of ``epoch`` into its history (``total``: (K,) the
        training loss summed over the ``n`` training rows; ``split_losses``: split -> (K,)), then
        ``on_epoch`` (False: pruned), divergence and early stopping: each stops it or not."""
        patience = self.configs[0].patience
        for j in range(len(self.smalls)):
            if not bool(self.active[j]):
                continue
            h = self.histories[j]
            h["train_loss"].append(float(total[j]) / n)
            h["epoch_seconds"].append(seconds)
            for name, values in split_losses.items():
                h[f"{name}_loss"].append(float(values[j]))
            if patience:
                _cut(self.params, j, self.smalls[j])
            if self.on_epoch is not None and not self.on_epoch(j, epoch, {key: v[-1] for key, v in h.items() if v}):
                self.active[j], self.pruned[j] = False, True
                continue
            if not math.isfinite(h["train_loss"][-1]) or self.stopping[j].stops(h, self.smalls[j]):
                self.active[j] = False

    def results(
        self, data: Dataset, parts: Split, scalers: Scalers, eval_scale: np.ndarray
    ) -> list[TrainResult | None]:
        """Each network's result (None where pruned), with its best epoch's weights where it stopped
        early, else its last; the test metrics of all of them in one pass over the test rows."""
        done = [j for j in range(len(self.smalls)) if not self.pruned[j]]
        for j in done:
            kept = self.stopping[j].best_state
            if kept is None:
                _cut(self.params, j, self.smalls[j])
            else:
                self.smalls[j].load_state_dict(kept)
        # every network's test metrics in one pass over the test rows (each as evaluate() gives it)
        models = [self.smalls[j] for j in done]
        tested = evaluate_many(models, scalers, eval_scale, data, parts.test) if len(parts.test) else []
        metrics = dict(zip(done, tested, strict=False))
        results: list[TrainResult | None] = [None] * len(self.smalls)
        for j in done:
            results[j] = finish(self.smalls[j], self.kwargs[j], scalers, eval_scale, self.configs[j],
                                self.histories[j], parts, data, tested=metrics.get(j))  # fmt: skip
        return results


def _stacked(
    bigs: Sequence[nn.Module],
) -> tuple[dict[str, torch.Tensor], torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
    """The K networks' parameters stacked: name -> (K, ...) views of one (K, P) tensor, that
    tensor, and the same two for the gradients. The optimizer's step is then a few
    operations on two tensors, whatever the number of layers."""
    k = len(bigs)
    named = [dict(big.named_parameters()) for big in bigs]
    names = list(named[0])
    sizes = [named[0][n].numel() for n in names]
    flat = torch.empty(k, sum(sizes))
    grads = torch.zeros_like(flat)
    params, grad_views, at = {}, {}, 0
    for name, size in zip(names, sizes, strict=True):
        shape = (k, *named[0][name].shape)
        params[name] = flat[:, at : at + size].view(shape)
        grad_views[name] = grads[:, at : at + size].view(shape)
        with torch.no_grad():
            for j in range(k):
                params[name][j] = named[j][name]
        at += size
    return params, flat, grad_views, grads


def _step(
    flat: torch.Tensor,
    grads: torch.Tensor,
    state: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    lr: torch.Tensor,
    rows_of: dict[str, slice],
    step: int,
) -> None:
    """One optimizer step of every network on the (K, P) parameters with their (K, P) gradients:
    torch's SGD, Adam and RMSprop (defaults; the in-place formulas of their single-tensor forms),
    each on its own block of rows (``rows_of``: optimizer -> rows). Adam's block is one call of
    its fused kernel with a unit rate into a scratch (the moments updated there), then that step
    times each network's rate: 2.6x faster than its formula written out."""
    b1, b2 = _BETAS
    m, v, scratch, count = state  # Adam's moments; RMSprop's running square in the second
    rate = lr.view(-1, 1)
    for name, rows in rows_of.items():
        p, g, r = flat[rows], grads[rows], rate[rows]
        if name == "adam" and FusedAdam.available():
            s = scratch[rows].zero_()
            count.fill_(step)
            torch._fused_adam_(
                [s], [g], [m[rows]], [v[rows]], [], [count], lr=1.0, beta1=b1, beta2=b2, weight_decay=0.0, eps=_EPS,
                amsgrad=False, maximize=False,
            )  # fmt: skip
            p.addcmul_(s, r)
        elif name == "adam":
            c1, c2 = 1 - b1**step, math.sqrt(1 - b2**step)
            m[rows].lerp_(g, 1 - b1)
            v[rows].mul_(b2).addcmul_(g, g, value=1 - b2)
            p.sub_((r / c1) * m[rows] / (v[rows].sqrt() / c2).add_(_EPS))
        elif name == "rmsprop":
            v[rows].mul_(_ALPHA).addcmul_(g, g, value=1 - _ALPHA)
            p.sub_(r * g / v[rows].sqrt().add_(_EPS))
        else:
            p.sub_(r * g)


__all__ = ["train_side_by_side"]
