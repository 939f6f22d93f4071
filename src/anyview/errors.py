"""Errors a user can cause. The CLI prints them as one line and exits non-zero."""

from __future__ import annotations

from collections.abc import Iterable


class AnyviewError(Exception):
    """Base of every error that is the input's fault, not a bug."""


class BadConfigError(AnyviewError, ValueError):
    """A setting, shape or value that cannot work."""


class TrainingError(AnyviewError):
    """Training cannot go on (a NaN loss, a checkpoint that does not fit or cannot be read)."""


class UnknownNameError(AnyviewError, ValueError):
    """A name (task, view space, policy, ...) that is not registered."""

    def __init__(self, kind: str, name: str, valid: Iterable[str], where: str = ""):
        self.kind, self.name, self.valid = kind, name, sorted(valid)
        where = f" {where}" if where else ""
        plural = kind[:-1] + "ies" if kind.endswith("y") else kind + "s"
        super().__init__(f"unknown {kind} {name!r}{where}; valid {plural}: {', '.join(self.valid)}")
