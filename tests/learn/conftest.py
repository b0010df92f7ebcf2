"""Fixtures of the learner's tests: every architecture passes the same contract."""

from __future__ import annotations

import pytest

from racer5.models import PAPER_ARCHITECTURES


@pytest.fixture(params=PAPER_ARCHITECTURES)  # the paper's three (the lagrangian: test_lagrangian.py)
def arch(request: pytest.FixtureRequest) -> str:
    return request.param
