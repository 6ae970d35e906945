"""Typed errors of the tracker core; the CLIs turn them into one clear message.

:class:`DataError` is bad input (a file, an option, a model file): the commands exit 2 with its
message. :class:`ConfigError` is the kind raised by the settings dataclasses (``TrackerConfig``,
``GraphConfig``) for a value of the wrong type or range, so a bad option or model file is a
user's mistake wherever it is found, not an internal error. Both are ``ValueError``\\ s.
"""

from __future__ import annotations

import math
import numbers
from typing import Any


class DataError(ValueError):
    """Bad input data: the message names the file, the line and the field."""


class ConfigError(DataError):
    """A setting of the wrong type or outside its range (the message names the setting)."""


def check_int(name: str, value: Any, minimum: int | None = None,
              maximum: int | None = None) -> None:
    """ConfigError unless ``value`` is an int (not a bool) in ``[minimum, maximum]``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError(f"{name} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ConfigError(f"{name} must be <= {maximum}, got {value}")


def check_number(name: str, value: Any, minimum: float | None = None,
                 positive: bool = False, maximum: float | None = None) -> None:
    """ConfigError unless ``value`` is a finite int or float (not a bool), ``>= minimum``,
    ``<= maximum`` and, with ``positive``, ``> 0``."""
    if (isinstance(value, bool) or not isinstance(value, numbers.Real)
            or not math.isfinite(value)):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError(f"{name} must be >= {minimum:g}, got {value:g}")
    if positive and value <= 0:
        raise ConfigError(f"{name} must be > 0, got {value:g}")
    if maximum is not None and value > maximum:
        raise ConfigError(f"{name} must be <= {maximum:g}, got {value:g}")


def check_bool(name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{name} must be true or false, got {value!r}")


def check_keys(what: str, data: Any, known: set[str], ignored: set[str] = frozenset()) -> dict:
    """``data`` as a dict with only ``known`` (plus ``ignored``) keys; ConfigError otherwise."""
    if not isinstance(data, dict):
        raise ConfigError(f"{what} must be an object ({{...}}), got {type(data).__name__}")
    unknown = sorted(set(data) - known - set(ignored))
    if unknown:
        raise ConfigError(f"{what}: unknown setting(s) {', '.join(unknown)} "
                          f"(known: {', '.join(sorted(known))})")
    return {k: v for k, v in data.items() if k in known}
