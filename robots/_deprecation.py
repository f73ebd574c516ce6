"""Renamed keywords and names of robots: the old ones work for one release, with a DeprecationWarning."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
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


def moved_name(old: str, module: str, name: str) -> object:
    """``module.name`` (imported on first use), with a DeprecationWarning that ``old`` moved there."""
    warnings.warn(f"{old} is deprecated and will be removed in the next release: use {module}.{name}",
                  DeprecationWarning, stacklevel=3)
    return getattr(importlib.import_module(module), name)


class _Aliases(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Old module paths (``robots.peg_in_hole``) importing as their new modules' attributes, with a warning."""

    def __init__(self, moves: dict[str, str]) -> None:
        self.moves = moves

    def find_spec(self, fullname, path=None, target=None):
        return importlib.util.spec_from_loader(fullname, self) if fullname in self.moves else None

    def exec_module(self, module: types.ModuleType) -> None:
        new = self.moves[module.__name__]
        warnings.warn(f"the module {module.__name__} is deprecated and will be removed in the next release: use {new}",
                      DeprecationWarning, stacklevel=7)
        target = importlib.import_module(new)
        vars(module).update(__getattr__=lambda name: getattr(target, name), __dir__=lambda: dir(target))


def alias_modules(moves: dict[str, str]) -> None:
    """Let each old module path of ``moves`` (old -> new) import as the new module, once per interpreter."""
    if not any(isinstance(f, _Aliases) and f.moves == moves for f in sys.meta_path):
        sys.meta_path.append(_Aliases(moves))
