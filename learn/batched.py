"""Networks of one architecture trained side by side, as one batched computation.

:func:`train_side_by_side` trains K training configurations that share the architecture, the
data, the split, the batch size, the epochs and the seed, and differ in hidden sizes, learning
rate and optimizer (a tuning search's trials): their parameters are stacked (views of one
(K, P) tensor) and every step runs the hand-written forward and backward of
:mod:`racer5.learn.backprop` for all K networks at once as batched matrix products (``baddbmm``,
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
from dataclasses import replace

import numpy as np
import torch
from torch import nn

from racer5.learn.backprop import _ALPHA, _BETAS, _EPS, OPTIMIZERS, FusedAdam, Passes
from racer5.learn.config import TrainConfig
from racer5.learn.data import Dataset, Split, split
from racer5.learn.errors import LearnError
from racer5.learn.train import (
    _BLOCK,
    SPLIT_LOSSES,
    TrainingRows,
    TrainResult,
    _standardised,
    epoch_evals,
    evaluate_many,
    finish,
    fit_scales,
    for_data,
    model_for,
    new_history,
)

_KEEP_EVAL = 64 << 20  # bytes: the evaluated splits' inputs and targets are kept between epochs up to this

# what the networks of one side-by-side run may differ in
_FREE = ("hidden", "lr", "optimizer")


def _shared(configs: Sequence[TrainConfig]) -> TrainConfig:
    first = replace(configs[0], hidden=None, lr=1e-3, optimizer="adam")
    for c in configs[1:]:
        if replace(c, hidden=None, lr=1e-3, optimizer="adam") != first:
            diff = [
                f for f in TrainConfig.__dataclass_fields__ if f not in _FREE and getattr(c, f) != getattr(first, f)
            ]
            raise LearnError(f"side by side: the networks differ in {', '.join(diff)} (only {', '.join(_FREE)} may)")
    if first.dropout > 0:
        raise LearnError("side by side: dropout > 0 (its random draws depend on the padded size)")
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
    k = len(configs)
    params, flat, grad_views, grads = _stacked(bigs)
    passes = Passes.of_stacked(bigs[0], params, grad_views)
    scalers, eval_scale = fit_scales(data, data.y, parts.train, base.scaling)
    # the predictions are feature-major, (K, T, B): per-target figures as (T, 1) columns
    column = lambda a, dtype: torch.from_numpy(np.asarray(a, dtype=dtype)).reshape(-1, 1)  # noqa: E731
    unit = None if base.scaling else column(eval_scale, np.float32)
    y_scale = column(scalers.y.scale_ if scalers.y.scale_ is not None else 1.0, np.float64)
    y_mean = column(scalers.y.mean_ if scalers.y.mean_ is not None else 0.0, np.float64)
    metric_scale = column(eval_scale, np.float64)
    lr = torch.tensor([c.lr for c in configs], dtype=torch.float32)
    kinds = [c.optimizer for c in configs]
    rows_of = {name: slice(kinds.index(name), len(kinds) - kinds[::-1].index(name)) for name in set(kinds)}
    # Adam's moments (RMSprop's running square in the second), a scratch for Adam's steps, the step count
    state = (torch.zeros_like(flat), torch.zeros_like(flat), torch.zeros_like(flat), torch.zeros(()))
    active = torch.ones(k, dtype=torch.bool)  # early stopping per network: a stopped one gets lr 0
    gen = torch.Generator().manual_seed(base.seed)
    histories = [new_history() for _ in range(k)]
    best = [math.inf] * k
    pruned = [False] * k
    best_state: list[dict[str, torch.Tensor] | None] = [None] * k
    stale = [0] * k
    evals = epoch_evals(parts, losses, base.patience)
    block = max(1024, _BLOCK // k)  # the K networks' activations of a block: as one network's of _BLOCK rows
    # the evaluated splits' standardised inputs and targets, kept from one epoch to the next where small
    keep = sum(len(rows) for rows in evals.values()) * (data.x.shape[1] * 4 + data.y.shape[1] * 8) <= _KEEP_EVAL
    kept_evals: dict[str, list[tuple[torch.Tensor, torch.Tensor]]] = {}

    def eval_blocks(name: str) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        if name in kept_evals:
            yield from kept_evals[name]
            return
        rows, blocks = evals[name], []
        for i in range(0, len(rows), block):
            r = rows[i : i + block]
            pair = _standardised(scalers.x, data.x, r), torch.from_numpy(data.y[r]).double().t()
            if keep:
                blocks.append(pair)
            yield pair
        if keep:
            kept_evals[name] = blocks

    def losses_on(name: str) -> np.ndarray:
        """Every network's scaled MSE on split ``name``, in batched passes a block of rows at a time."""
        total = torch.zeros(k, dtype=torch.float64)
        with torch.no_grad():
            for xs, y in eval_blocks(name):
                z = passes.forward(xs, k).double()
                # the scaler's inverse_transform (x * scale + mean, float64) for all K at once
                err = (z.mul_(y_scale).add_(y_mean).sub_(y)).div_(metric_scale)
                total += err.square_().sum(dim=(1, 2))
        return total.numpy() / (len(evals[name]) * len(eval_scale))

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
                losses = (diff**2).mean(dim=(1, 2))
                passes.backward(diff.mul_(2.0 / yb.numel()))  # the gradient of the losses' sum
                step += 1
                _step(flat, grads, state, lr * active, rows_of, step)
                if unit is None:
                    total += losses * len(xb)
                else:
                    total += (((pred - yb) / unit) ** 2).mean(dim=(1, 2)) * len(xb)
        seconds = (time.perf_counter() - t0) / k  # each network's share of the batched pass
        losses_of = {name: losses_on(name) for name in evals}
        for j in range(k):
            if not bool(active[j]):
                continue
            h = histories[j]
            h["train_loss"].append(float(total[j]) / n)
            h["epoch_seconds"].append(seconds)
            for name in evals:
                h[f"{name}_loss"].append(float(losses_of[name][j]))
            if base.patience:
                _cut(params, j, smalls[j])
            if on_epoch is not None and not on_epoch(j, epoch, {key: v[-1] for key, v in h.items() if v}):
                active[j], pruned[j] = False, True
                continue
            if not math.isfinite(h["train_loss"][-1]):
                active[j] = False
                continue
            if base.patience and h["val_loss"]:
                if h["val_loss"][-1] < best[j]:
                    best[j], stale[j] = h["val_loss"][-1], 0
                    best_state[j] = {name: v.clone() for name, v in smalls[j].state_dict().items()}
                else:
                    stale[j] += 1
                    if stale[j] >= base.patience:
                        active[j] = False
        if not bool(active.any()):
            break
    done = [j for j in range(k) if not pruned[j]]
    for j in done:
        kept = best_state[j]
        if kept is None:
            _cut(params, j, smalls[j])
        else:
            smalls[j].load_state_dict(kept)
    # every network's test metrics in one pass over the test rows (each as evaluate() gives it)
    tested = evaluate_many([smalls[j] for j in done], scalers, eval_scale, data, parts.test) if len(parts.test) else []
    metrics = dict(zip(done, tested, strict=False))
    results: list[TrainResult | None] = [None] * k
    for j in done:
        results[j] = finish(smalls[j], kwargs_list[j], scalers, eval_scale, configs[j], histories[j], parts, data,
                            tested=metrics.get(j))  # fmt: skip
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
