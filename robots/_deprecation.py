"""Renamed keywords and names of robots: the old ones work for one release, with a DeprecationWarning."""

from __future__ import annotations

import warnings


class _Unset:
    """The default of a deprecated keyword: the caller did not pass it."""

    def __repr__(self) -> str:
        return "<deprecated>"


UNSET = _Unset()


def renamed(old: str, new: str, old_value: object, new_value: object, where: str, default: object = None) -> object:
    """The value of a keyword renamed ``old`` -> ``new``: ``new_value``, or ``old_value`` with a DeprecationWarning.

    Giving both (``new_value`` not its ``default``) raises TypeError naming both.
    """
    if old_value is UNSET:
        return new_value
    if new_value is not default and not (default is not None and new_value == default):
        raise TypeError(f"{where}: {old!r} is the deprecated name of {new!r}; give only {new!r}")
    warnings.warn(f"{where}: the keyword {old!r} is deprecated, use {new!r} (the old name goes in the next release)",
                  DeprecationWarning, stacklevel=3)
    return old_value
