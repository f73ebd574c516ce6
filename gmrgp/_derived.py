"""Values computed from a model's constructor arguments on first use, so that ``__init__`` only stores them.

scikit-learn's rule: ``__init__`` stores its arguments (validating them cheaply) and computes nothing from them.
What a model needs that follows from its arguments alone (the GMR's conditional terms from its mixture, the initial
kernels of a GMR-based GP, the reference database and factors of a KMP) is computed by the model's ``_derive`` the
first time one of those attributes is read, and is an ordinary attribute afterwards (no cost on later reads).
"""

from __future__ import annotations

import operator

__all__ = ["Derived", "forwarded"]


class Derived:
    """Mixin: the instance attributes named in ``_derived_names`` are set by ``_derive`` on first read.

    ``_derive`` sets every one of them and must not overwrite one that is already set (a value set since, e.g. a
    fitted one, wins). Copies (``ViaPointModel._replace``) call :meth:`_ensure_derived` first, so a copy never
    derives its values again from the constructor's arguments.
    """

    _derived_names: frozenset[str] = frozenset()

    def _derive(self) -> None:
        raise NotImplementedError

    def _ensure_derived(self) -> None:
        """Run ``_derive`` unless it already ran (cheap: one dictionary look-up)."""
        if "_derived" not in self.__dict__:
            self.__dict__["_derived"] = False  # while deriving: reads of missing names fail instead of recursing
            try:
                self._derive()
            except BaseException:
                del self.__dict__["_derived"]
                raise
            self.__dict__["_derived"] = True

    def __getattr__(self, name: str):
        # only called when the ordinary look-up fails: never once the attribute exists
        if name in type(self)._derived_names and "_derived" not in self.__dict__:
            self._ensure_derived()
            if name in self.__dict__:
                return self.__dict__[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


def forwarded(path: str, doc: str) -> property:
    """A read-only property: the attribute at the dotted ``path`` of the instance (``"gmm.n_components"``), for
    the sizes a model takes from the model it wraps."""
    return property(operator.attrgetter(path), doc=doc)
