"""Old names kept as deprecated aliases: the reverse-diffusion solvers (DDPM, DDIM,
DPM-Solver++) were called "samplers", a word ``svo_infer`` uses for its MCMC samplers."""

from __future__ import annotations

import warnings

__all__ = ["module_getattr", "renamed_keyword"]


def module_getattr(module: str, renamed: dict):
    """A module ``__getattr__`` that returns ``namespace[new]`` for an old name, with a
    DeprecationWarning. ``renamed``: {old name: (new name, getter of the new object)}."""

    def __getattr__(name):
        if name in renamed:
            new, get = renamed[name]
            msg = f"{module}.{name} is deprecated; use {module}.{new}"
            warnings.warn(msg, DeprecationWarning, stacklevel=2)
            return get()
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__


def renamed_keyword(func: str, old: str, new: str, old_value, new_value, default):
    """The value of keyword ``new`` where a caller may still pass ``old`` (deprecated; a
    DeprecationWarning). ``old_value``/``new_value``: what was passed (None: not given);
    both given raises TypeError. Returns ``default`` when neither was given."""
    if old_value is None:
        return default if new_value is None else new_value
    if new_value is not None:
        raise TypeError(f"{func}: give {new}= only ({old}= is its deprecated name)")
    warnings.warn(f"{func}: {old}= is deprecated; use {new}=", DeprecationWarning, stacklevel=3)
    return old_value
