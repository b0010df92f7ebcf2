"""Errors a learner's user can cause (bad data, bad options). Messages are one line."""


class LearnError(ValueError):
    pass
