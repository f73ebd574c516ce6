"""Deprecated names: the one helper for every rename of gmrgp.

An old name keeps working for one release, with a :class:`DeprecationWarning` that names the new one, and is then
removed; CHANGELOG.md lists every rename. Three kinds:

- a keyword argument renamed: :func:`renamed_keywords` wraps the function (``condition(..., noise_variance=...)``
  → ``via_variance``);
- an attribute renamed: :func:`renamed_attribute`, a read-only property (``via_variance_`` → ``via_variance_``);
- anything else (an argument moved elsewhere, e.g. ``MOGP.fit(random_state=...)``): :func:`warn_deprecated`.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import Any

__all__ = ["warn_deprecated", "renamed_keywords", "renamed_attribute", "REMOVAL"]

#: when the deprecated names go
REMOVAL = "the next release"


def warn_deprecated(old: str, new: str, stacklevel: int = 3) -> None:
    """Warn (DeprecationWarning) that ``old`` is deprecated in favour of ``new``.

    ``stacklevel`` counts from the caller of this function: the default 3 points at whoever called the function
    that calls it (the user's line).
    """
    warnings.warn(f"{old} is deprecated and will be removed in {REMOVAL}: use {new}", DeprecationWarning,
                  stacklevel=stacklevel)


def renamed_keywords(**renames: str) -> Callable[[Callable], Callable]:
    """Decorator: keyword arguments renamed ``old=new`` still accepted under their old names, with a warning.

    Giving both the old and the new name raises TypeError, as Python does for an argument given twice. The wrapped
    function keeps its signature and docstring (``inspect.signature`` follows ``__wrapped__``).
    """

    def decorate(func: Callable) -> Callable:
        method = "." in func.__qualname__

        @functools.wraps(func)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            if kwargs:
                for old, new in renames.items():
                    if old in kwargs:
                        where = func.__qualname__
                        if method and args:  # named after the caller's class: GMRGP.condition, ProMP(width=...)
                            cls = type(args[0]).__name__
                            where = cls if func.__name__ == "__init__" else f"{cls}.{func.__name__}"
                        if new in kwargs:
                            raise TypeError(f"{where}() got both {new!r} and its deprecated name {old!r}")
                        warn_deprecated(f"{where}({old}=...)", f"{new}=...")
                        kwargs[new] = kwargs.pop(old)
            return func(*args, **kwargs)

        return wrapper

    return decorate


def renamed_attribute(old: str, new: str) -> property:
    """A read-only property ``old`` returning attribute ``new``, with a warning (define it in the class body)."""

    def get(self):
        warn_deprecated(f"{type(self).__name__}.{old}", new, stacklevel=3)
        return getattr(self, new)

    return property(get, doc=f"Deprecated alias of ``{new}`` (removed in {REMOVAL}).")
