"""Deprecated names: the one helper for every rename of gmrgp.

An old name keeps working for one release, with a :class:`DeprecationWarning` that names the new one, and is then
removed; CHANGELOG.md lists every rename. Three kinds:

- a keyword argument renamed: :func:`renamed_keywords` wraps the function (``condition(..., noise_variance=...)``
  → ``via_variance``);
- an attribute renamed: :func:`renamed_attribute`, a read-only property (``via_variance_`` → ``via_variance_``);
- a module moved: :func:`alias_modules` (``gmrgp.tp`` → ``gmrgp.frames.tp``);
- anything else (an argument moved elsewhere, e.g. ``MOGP.fit(random_state=...)``): :func:`warn_deprecated`.
"""

from __future__ import annotations

import functools
import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings
from collections.abc import Callable
from typing import Any

__all__ = ["warn_deprecated", "renamed_keywords", "renamed_attribute", "alias_modules", "REMOVAL"]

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


class ModuleAliases(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Old module paths that import as their new modules for one release, with a DeprecationWarning.

    ``import gmrgp.tp`` gives a module whose every attribute is that of ``gmrgp.frames.tp``, so that
    ``from gmrgp.tp import TaskFrames`` returns the very class ``gmrgp.TaskFrames``.
    """

    def __init__(self, aliases: dict[str, str]) -> None:
        self.aliases = aliases

    def find_spec(self, fullname: str, path=None, target=None):
        if fullname not in self.aliases:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        return None  # the default module; exec_module forwards it

    def exec_module(self, module: types.ModuleType) -> None:
        new = self.aliases[module.__name__]
        warn_deprecated(f"the module {module.__name__}", new, stacklevel=7)
        target = importlib.import_module(new)
        module.__getattr__ = lambda name: getattr(target, name)
        module.__dir__ = lambda: dir(target)
        module.__doc__ = f"Deprecated alias of :mod:`{new}` (removed in {REMOVAL})."


def alias_modules(aliases: dict[str, str]) -> None:
    """Install :class:`ModuleAliases` for ``aliases`` (old module path -> new), once per interpreter."""
    if not any(isinstance(f, ModuleAliases) and f.aliases == aliases for f in sys.meta_path):
        sys.meta_path.append(ModuleAliases(aliases))
