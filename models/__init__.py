"""The paper's torque-prediction architectures as plain ``torch.nn.Module`` s (no data, no files)."""

from racer5.models.architectures import (
    ARCHITECTURES,
    MLP,
    CascadeNN,
    MultipleNN,
    SingleNN,
    build_model,
)

__all__ = ["ARCHITECTURES", "MLP", "CascadeNN", "MultipleNN", "SingleNN", "build_model"]
