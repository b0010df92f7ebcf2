"""Names a package exports, imported on first use (so that importing the package stays cheap)."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any


def export(package: str, exports: Mapping[str, str], name: str) -> Any:
    """The attribute ``name`` of ``package``: ``exports[name]``'s module's, imported now."""
    if name in exports:
        return getattr(importlib.import_module(exports[name]), name)
    raise AttributeError(f"module {package!r} has no attribute {name!r}")
