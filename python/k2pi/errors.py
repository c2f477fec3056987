"""The k2pi exception hierarchy.

Every error raised by k2pi on purpose is a :class:`K2piError`. A caller mistake (wrong
shape, dtype, out-of-range value, unknown key, corrupt file) is an
:class:`InvalidInputError`, which is also a :class:`ValueError`; a numerical failure
(a covariance that is no longer positive definite, ...) is a :class:`NumericalError`.
The Rust core raises these same classes (``crates/k2pi-py/src/errors.rs``).
"""

from __future__ import annotations


class K2piError(Exception):
    """Base class of every error k2pi raises deliberately."""


class InvalidInputError(K2piError, ValueError):
    """An argument, a configuration or a file that is not valid; the message names it."""


class NumericalError(K2piError, ArithmeticError):
    """A numerical failure inside an algorithm (e.g. a covariance lost positive definiteness)."""


class RecordingError(InvalidInputError):
    """A recording that cannot be read or written as documented in docs/recording.md."""


__all__ = ["K2piError", "InvalidInputError", "NumericalError", "RecordingError"]
