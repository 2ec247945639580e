"""Typed errors the core raises; the CLI turns each into a message and an exit code."""


class PumpdiagError(Exception):
    """Base class. ``exit_code`` 2 means bad input or usage, 1 a runtime failure."""

    exit_code = 1


class ConfigError(PumpdiagError):
    """The configuration (file, key or --set override) is invalid."""

    exit_code = 2


class InputError(PumpdiagError):
    """A measurement file, model file or option value is invalid; the message names it."""

    exit_code = 2


class ModelFileError(InputError):
    """A model file cannot be loaded safely (wrong format, untrusted types, wrong config)."""


class NumericalError(PumpdiagError):
    """The filters met numbers they cannot work with (NaN or inf in a covariance)."""
