"""Errors a user can act on. Each carries a one-line message naming what and where.

Commands turn these into a one-line ``Error: ...`` and a non-zero exit; anything else is a bug.
"""


class PompError(Exception):
    """Base of all errors caused by the user's input rather than by the code."""


class DataError(PompError):
    """A dataset file is missing or malformed (the message names the file)."""


class ConfigError(PompError):
    """A configuration key or value is invalid (the message names the key)."""


class BundleError(PompError):
    """A map bundle is missing, incomplete or from another schema version."""
