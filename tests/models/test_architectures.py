"""Contract tests shared by the paper's three architectures (one parametrized fixture; the Lagrangian
network's own: tests/learn/test_lagrangian.py)."""

from __future__ import annotations

import pytest
import torch

from racer5.models import PAPER_ARCHITECTURES, build_model

GROUP_INPUTS = [[0, 1], [2, 3, 4, 5, 6, 7], list(range(8, 17))]  # 17 inputs, q1 dropped
GROUP_OUTPUTS = [[0], [1, 2], [3, 4, 5]]
HIDDEN = {"single": [30], "multiple": [[5], [15], [30]], "cascade": [[30], [30], [30]]}


@pytest.fixture(params=PAPER_ARCHITECTURES)
def arch(request: pytest.FixtureRequest) -> str:
    return request.param


def make(arch: str, seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return build_model(
        arch, n_inputs=17, n_outputs=6, group_inputs=GROUP_INPUTS, group_outputs=GROUP_OUTPUTS, hidden=HIDDEN[arch]
    )


def test_shapes(arch: str) -> None:
    net = make(arch)
    assert net(torch.randn(32, 17)).shape == (32, 6)
    assert net(torch.randn(1, 17)).shape == (1, 6)


def input_gradient(net: torch.nn.Module, output: int) -> torch.Tensor:
    x = torch.randn(64, 17, requires_grad=True)
    net(x)[:, output].sum().backward()
    assert x.grad is not None
    return x.grad.abs().sum(dim=0)


def test_input_routing(arch: str) -> None:
    """A network has zero gradient with respect to every input it is not meant to see."""
    net = make(arch)
    for g, outputs in enumerate(GROUP_OUTPUTS):
        for out in outputs:
            grad = input_gradient(net, out)
            if arch == "single":
                assert torch.all(grad > 0)
                continue
            seen = set(GROUP_INPUTS[g])
            if arch == "cascade":  # through the previous networks' predicted torques
                for earlier in range(g):
                    seen |= set(GROUP_INPUTS[earlier])
            for i in range(17):
                assert (grad[i] > 0) == (i in seen), (arch, out, i)


def test_cascade_passes_only_the_previous_networks_torques() -> None:
    net = make("cascade")
    assert [m[0].in_features for m in net.nets] == [2, 6 + 1, 9 + 2]


def test_same_seed_same_weights(arch: str) -> None:
    a, b, c = make(arch, 1), make(arch, 1), make(arch, 2)
    x = torch.randn(8, 17)
    assert torch.equal(a(x), b(x))
    assert not torch.equal(a(x), c(x))


def test_multiple_nns_have_fewer_weights_than_single() -> None:
    count = {a: sum(p.numel() for p in make(a).parameters()) for a in PAPER_ARCHITECTURES}
    assert count["multiple"] < count["single"] < count["cascade"]


def test_unknown_architecture_is_rejected() -> None:
    with pytest.raises(ValueError, match="unknown architecture 'transformer'"):
        build_model("transformer", n_inputs=3, n_outputs=1)


def test_groups_must_cover_every_output_once() -> None:
    with pytest.raises(ValueError, match="must cover outputs"):
        build_model("multiple", n_inputs=17, n_outputs=6, group_inputs=GROUP_INPUTS[:2],
                    group_outputs=GROUP_OUTPUTS[:2], hidden=[[5], [5]])  # fmt: skip
