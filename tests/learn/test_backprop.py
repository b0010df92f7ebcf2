"""The hand-written training step against autograd's: the same gradients, the same weights."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from racer5.learn.backprop import supported, training_step
from racer5.learn.train import make_optimizer
from racer5.models import build_model
from racer5.models.architectures import ACTIVATIONS

GROUPS = {"group_inputs": [[0, 1, 2], [3, 4, 5, 6, 7], list(range(8, 17))], "group_outputs": [[0], [2, 1], [3, 4, 5]]}
HIDDEN = {"single": [24, 12], "multiple": [[5], [7, 6], [9]], "cascade": [[4, 3], [6], [8, 5]]}


def _model(arch: str, activation: str, dropout: float = 0.0) -> nn.Module:
    torch.manual_seed(3)
    extra = {} if arch == "single" else GROUPS
    return build_model(
        arch, n_inputs=17, n_outputs=6, hidden=HIDDEN[arch], activation=activation, dropout=dropout, **extra
    )


def _autograd_step(model: nn.Module, opt: torch.optim.Optimizer, xb: torch.Tensor, yb: torch.Tensor) -> torch.Tensor:
    loss = nn.functional.mse_loss(model(xb), yb)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return loss.detach()


def _batches(n: int, seed: int = 0) -> list[tuple[torch.Tensor, torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    return [(torch.randn(64, 17, generator=g), torch.randn(64, 6, generator=g)) for _ in range(n)]


@pytest.mark.parametrize("arch", ["single", "multiple", "cascade"])
@pytest.mark.parametrize("activation", list(ACTIVATIONS))
def test_the_hand_written_step_gives_autograds_gradients_and_weights(arch: str, activation: str) -> None:
    hand, ref = _model(arch, activation), _model(arch, activation)
    assert supported(hand)
    opt_h, opt_r = make_optimizer("adam", hand, 3e-3), make_optimizer("adam", ref, 3e-3)
    step = training_step(hand, opt_h)
    batches = _batches(60)
    xb, yb = batches[0]
    # the same kernels in the same order as autograd and opt.step(): the same bits, step after step
    ref_pred = ref(xb).detach()
    pred, loss = step(xb, yb)
    ref_loss = _autograd_step(ref, opt_r, xb, yb)
    assert torch.equal(pred, ref_pred) and torch.equal(loss, ref_loss)
    for (name, a), b in zip(hand.named_parameters(), ref.parameters(), strict=True):
        assert a.grad is not None and b.grad is not None
        assert torch.equal(a.grad, b.grad), name
    for xb, yb in batches[1:]:
        _, loss = step(xb, yb)
        assert torch.equal(loss, _autograd_step(ref, opt_r, xb, yb))
    for (name, a), b in zip(hand.named_parameters(), ref.parameters(), strict=True):
        assert torch.equal(a, b), name
    # the optimizer's state is its own: a checkpoint or a resumed run sees what opt.step() left
    assert all(float(opt_h.state[p]["step"]) == 60 for p in hand.parameters())


def test_the_first_gradients_are_autograds_bit_for_bit_on_the_single_nn() -> None:
    hand, ref = _model("single", "leaky_relu"), _model("single", "leaky_relu")
    xb, yb = _batches(1)[0]
    step = training_step(hand, torch.optim.SGD(hand.parameters(), lr=0.0))
    step(xb, yb)
    nn.functional.mse_loss(ref(xb), yb).backward()
    for a, b in zip(hand.parameters(), ref.parameters(), strict=True):
        assert torch.equal(a.grad, b.grad)


@pytest.mark.parametrize("optimizer", ["sgd", "rmsprop"])
def test_other_optimizers_step_through_torch_after_the_hand_written_backward(optimizer: str) -> None:
    hand, ref = _model("cascade", "tanh"), _model("cascade", "tanh")
    opt_h, opt_r = make_optimizer(optimizer, hand, 1e-2), make_optimizer(optimizer, ref, 1e-2)
    step = training_step(hand, opt_h)
    for xb, yb in _batches(20, seed=1):
        step(xb, yb)
        _autograd_step(ref, opt_r, xb, yb)
    for a, b in zip(hand.parameters(), ref.parameters(), strict=True):
        assert torch.equal(a, b)


def test_dropout_and_foreign_networks_take_the_autograd_step() -> None:
    with_dropout = _model("single", "relu", dropout=0.2)
    assert not supported(with_dropout)
    foreign = nn.Sequential(nn.Linear(17, 6))
    assert not supported(foreign)
    for model in (with_dropout, foreign):
        ref = copy.deepcopy(model)
        opt, opt_r = torch.optim.Adam(model.parameters(), lr=1e-3), torch.optim.Adam(ref.parameters(), lr=1e-3)
        step = training_step(model, opt)
        xb, yb = _batches(1, seed=2)[0]
        torch.manual_seed(5)
        step(xb, yb)
        torch.manual_seed(5)
        _autograd_step(ref, opt_r, xb, yb)
        for a, b in zip(model.parameters(), ref.parameters(), strict=True):
            assert torch.equal(a, b)


@pytest.mark.parametrize("arch", ["single", "cascade"])
@pytest.mark.parametrize("optimizer", ["adam", "sgd", "rmsprop"])
def test_the_own_optimizers_step_as_torchs_and_never_build_a_torch_optimizer(arch: str, optimizer: str) -> None:
    """optimizer_for's optimizers under the hand-written step: the weights of torch.optim's
    Adam(fused=True), SGD(foreach=True) and RMSprop(foreach=True), bit for bit."""
    from racer5.learn.backprop import ForeachRMSprop, ForeachSGD, FusedAdam, optimizer_for

    hand, ref = _model(arch, "gelu"), _model(arch, "gelu")
    opt = optimizer_for(optimizer, hand, 2e-3)
    assert type(opt) is {"adam": FusedAdam, "sgd": ForeachSGD, "rmsprop": ForeachRMSprop}[optimizer]
    step, opt_r = training_step(hand, opt), make_optimizer(optimizer, ref, 2e-3)
    for xb, yb in _batches(40, seed=6):
        assert torch.equal(step(xb, yb)[1], _autograd_step(ref, opt_r, xb, yb))
    for a, b in zip(hand.parameters(), ref.parameters(), strict=True):
        assert torch.equal(a, b)
    if optimizer == "adam":
        assert float(opt.count) == 40
    # a network the hand-written step does not cover gets torch's optimizer
    assert isinstance(optimizer_for(optimizer, _model(arch, "relu", dropout=0.1), 1e-3), torch.optim.Optimizer)


def test_training_a_network_does_not_import_torch_dynamo(smoke_log, tmp_path) -> None:
    """The first torch.optim optimizer of a process imports torch._dynamo (1-3 s): `racer5 train`
    of a network the hand-written step covers, with Adam, SGD or RMSprop, never builds one."""
    import subprocess
    import sys

    code = (
        "import sys; from racer5.learn.data import load_dataset; from racer5.learn.train import TrainConfig, train; "
        f"data = load_dataset({str(smoke_log)!r}); "
        "[train(data, TrainConfig(epochs=1, optimizer=o)) for o in ('adam', 'sgd', 'rmsprop')]; "
        "print('torch._dynamo' in sys.modules)"
    )
    # run outside the checkout: its racer5/ folder would shadow the installed package's subpackages
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "False"
