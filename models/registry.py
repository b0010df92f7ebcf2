"""The names of the paper's architectures and activations, with what each is (no torch imported).

The one table of them: ``racer5.models.architectures`` builds what it names, the learner's
configuration checks names against it, and the command line's ``--arch`` and ``--activation``
choices are its keys. Cheap to import (the command line reads it for every ``--help``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Architecture:
    name: str  # the --arch value, the checkpoint's "arch", compare's row prefix
    summary: str
    grouped: bool  # one network per joint group (routing from the log's joint_groups)


ARCHITECTURE_TABLE: tuple[Architecture, ...] = (
    Architecture("single", "one MLP from every input to every torque (the paper's Single NN)", grouped=False),
    Architecture("multiple", "one MLP per joint group, each on its group's inputs (Multiple NNs)", grouped=True),
    Architecture("cascade", "the group MLPs in a chain, each fed the previous group's torques (Cascade NN)",
                 grouped=True),
)  # fmt: skip
ARCHITECTURES: tuple[str, ...] = tuple(a.name for a in ARCHITECTURE_TABLE)
BY_NAME = {a.name: a for a in ARCHITECTURE_TABLE}

# torch.nn module names (racer5.models.architectures.ACTIVATIONS maps each to its class)
ACTIVATION_NAMES: tuple[str, ...] = ("leaky_relu", "relu", "tanh", "gelu")
