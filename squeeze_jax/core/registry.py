"""Plug-ins by name: a family registers its builder where it is defined.

As brax's ``register_environment`` and gymnax's ``registration.py`` do, the module that
defines a thing registers it (``estimators.register("marker", build, family="marker")``),
and a low layer looks a name up without importing the high layer that defined it: the
package's ``__init__`` imports every layer, so every built-in name is registered as soon
as ``squeeze_jax`` is imported. A name in a file resolves only through a registry; it
never imports code.

Example::

    from squeeze_jax.core.registry import Registry
    shapes = Registry("shape")
    shapes.register("square", lambda side=1.0: side * side, family="polygon")
    shapes.make("square", side=2.0)  # 4.0
    shapes.names()                   # ("square",)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["Entry", "Registry"]


@dataclass(frozen=True)
class Entry:
    name: str
    build: Callable
    family: str | None


class Registry:
    """Names → builders, for one kind of thing (``kind`` names it in errors)."""

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, Entry] = {}

    def register(self, name: str, build: Callable, family: str | None = None) -> None:
        """Register ``build`` under ``name``. Registering the same builder again is a
        no-op; another builder under a taken name raises ``ValueError``."""
        if not isinstance(name, str) or not name.strip() or name != name.strip():
            raise ValueError(f"name: a non-empty name without surrounding spaces, got {name!r}")
        if not callable(build):
            raise ValueError(f"build: a callable, got {type(build).__name__}")
        old = self._entries.get(name)
        if old is not None and old.build is not build:
            raise ValueError(f"name: {self.kind} {name!r} is already registered")
        self._entries[name] = Entry(name, build, family)

    def entry(self, name: str) -> Entry:
        """The entry of ``name``; an unknown name raises ``ValueError`` listing the known."""
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise ValueError(
                f"name: unknown {self.kind} {name!r}; choose from {sorted(self._entries)}"
            ) from None

    def make(self, name: str, *args, **kwargs):
        """``build(*args, **kwargs)`` of the builder registered under ``name``."""
        return self.entry(name).build(*args, **kwargs)

    def family(self, name: str) -> str | None:
        return self.entry(name).family

    def names(self) -> tuple[str, ...]:
        """The registered names, in registration order."""
        return tuple(self._entries)

    def __contains__(self, name) -> bool:
        return isinstance(name, str) and name in self._entries
