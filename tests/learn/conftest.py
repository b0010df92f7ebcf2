"""Fixtures of the learner's tests: every architecture passes the same contract."""

from __future__ import annotations

import pytest

from racer5.models import ARCHITECTURES


@pytest.fixture(params=ARCHITECTURES)
def arch(request: pytest.FixtureRequest) -> str:
    return request.param
