"""Typed errors of the tracker core; the CLIs turn them into one clear message."""


class DataError(ValueError):
    """Bad input data: the message names the file, the line and the field."""
