"""Errors a learner's user can cause (bad data, bad options). Messages are one line."""

from racer5.errors import UserError


class LearnError(UserError, ValueError):
    """A learner input or option is invalid (bad data, bad training or tuning config)."""
