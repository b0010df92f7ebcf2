"""The one base of every error a user can cause and fix.

Libraries raise a subclass (``ConfigError``, ``LogError``, ``SweepError``, ``LearnError``,
``SimulationDiverged``) with a one-line message that starts with the name of the config field or
input at fault, in the library's own words (``epochs: 0, must be >= 1``). Only the command line
knows flags: it prints ``racer5: error: MESSAGE``, naming the flag where the value came from one,
and exits with status 2.
"""

from __future__ import annotations


class UserError(Exception):
    """A bad value, file or request that the user can fix; the message is one line."""
