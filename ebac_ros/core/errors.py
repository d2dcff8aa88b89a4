"""
The package's one error tree.

Every invalid value raises :class:`EbacValueError` (a ``ValueError``) naming the parameter at
construction; the implicit E-BAC error equation without a real root raises
:class:`NoRealSolutionError`. Nodes catch these only at the ROS boundary.
"""

import math
from typing import Iterable, Sequence


class EbacError(Exception):
    """Base class of every error this package raises on purpose."""


class EbacValueError(EbacError, ValueError):
    """An invalid parameter value; the message names the parameter."""

    def __init__(self, name: str, message: str) -> None:
        super().__init__(f'{name}: {message}')
        self.name = name


class NoRealSolutionError(EbacError, ArithmeticError):
    """The implicit error equation e = r - K_p(e) x3 has no real root on the physical branch."""


def require_finite(name: str, value: float) -> float:
    """Return ``value`` as float, or raise when it is NaN, infinite or not a number."""
    try:
        number = float(value)
    except (TypeError, ValueError) as err:
        raise EbacValueError(name, f'must be a number, got {value!r}') from err
    if not math.isfinite(number):
        raise EbacValueError(name, f'must be finite, got {number}')
    return number


def require_positive(name: str, value: float, allow_zero: bool = False) -> float:
    """Return ``value`` as float, or raise when it is not finite and (strictly) positive."""
    number = require_finite(name, value)
    if number < 0.0 or (number == 0.0 and not allow_zero):
        bound = '>= 0' if allow_zero else '> 0'
        raise EbacValueError(name, f'must be {bound}, got {number}')
    return number


def require_choice(name: str, value: str, choices: Iterable[str]) -> str:
    """Return ``value``, or raise when it is not one of ``choices``."""
    options: Sequence[str] = tuple(choices)
    if value not in options:
        raise EbacValueError(name, f'unknown value {value!r}; choose one of {", ".join(options)}')
    return value
