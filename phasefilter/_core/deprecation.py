"""Old public names that still work for one release, with a :class:`DeprecationWarning`."""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import Any


def warn_renamed(old: str, new: str, *, stacklevel: int = 3) -> None:
    """Warn that ``old`` is now ``new`` (a :class:`DeprecationWarning` at the caller's line)."""
    warnings.warn(
        f"{old} is deprecated and will be removed in a later release; use {new}",
        DeprecationWarning,
        stacklevel=stacklevel,
    )


def renamed_function(func: Callable[..., Any], old: str) -> Callable[..., Any]:
    """A function under its old name ``old``: it warns, then calls ``func``."""

    @functools.wraps(func)
    def old_name(*args: Any, **kwargs: Any) -> Any:
        warn_renamed(old, func.__name__)
        return func(*args, **kwargs)

    old_name.__name__ = old
    old_name.__qualname__ = old
    old_name.__doc__ = f"Deprecated name of :func:`{func.__name__}`."
    return old_name


def renamed_method(new: str, old: str) -> Any:
    """A method under its old name ``old``: it warns, then calls the method ``new``."""

    def old_name(self: Any, *args: Any, **kwargs: Any) -> Any:
        warn_renamed(f"{type(self).__name__}.{old}", new)
        return getattr(self, new)(*args, **kwargs)

    old_name.__name__ = old
    old_name.__doc__ = f"Deprecated name of :meth:`{new}`."
    return old_name


def renamed_attributes(module: str, renames: dict[str, tuple[str, Any]]) -> Callable[[str], Any]:
    """A module ``__getattr__`` that serves ``old -> (new, value)`` with a warning."""

    def __getattr__(name: str) -> Any:
        if name in renames:
            new, value = renames[name]
            warn_renamed(f"{module}.{name}", new)
            return value
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
