"""Errors that reach a user: they carry a message that names the offending value."""


class ComanipError(Exception):
    """Base of every error that the CLI reports without a traceback."""


class ConfigError(ComanipError, ValueError):
    """A configuration value is missing, of the wrong type or out of range."""
