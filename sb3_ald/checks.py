"""The constructors' argument checks, with one error format: the argument, what it accepts, what it got.

Numbers from yaml, optuna or numpy arrive as Python or numpy scalars; both pass. A bool is refused
where an integer or a real is asked for, and a string gets this error rather than a ``TypeError``.
"""

from __future__ import annotations

from numbers import Integral, Real
from typing import Any


def _real(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def check_int(name: str, value: Any, minimum: int, bound: str | None = None) -> None:
    """``value`` is an integer >= ``minimum`` (``bound`` names the minimum in the error, if it is another
    argument)."""
    if isinstance(value, bool) or not isinstance(value, Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {bound or minimum}, got {value!r}")


def check_positive(name: str, value: Any, allow_zero: bool = False, allow_none: bool = False) -> None:
    """``value`` is a real > 0 (>= 0 with ``allow_zero``), or None where None means a default."""
    if value is None and allow_none:
        return
    if not (_real(value) and (value >= 0 if allow_zero else value > 0)):
        accepted = (">= 0" if allow_zero else "> 0") + (" or None" if allow_none else "")
        raise ValueError(f"{name} must be {accepted}, got {value!r}")


def check_rate(name: str, value: Any) -> None:
    """``value`` is a learning rate > 0, or a schedule (a callable of the progress remaining)."""
    if not callable(value):
        check_positive(name, value)


def check_fraction(name: str, value: Any, allow_zero: bool = True) -> None:
    """``value`` is in [0, 1] (in (0, 1] without ``allow_zero``)."""
    if not (_real(value) and (0 <= value if allow_zero else 0 < value) and value <= 1):
        raise ValueError(f"{name} must be in {'[0, 1]' if allow_zero else '(0, 1]'}, got {value!r}")
