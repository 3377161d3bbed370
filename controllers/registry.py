"""Controller registry: built-ins (lazy), ``@register``, entry-point plugins and ``module:Class`` paths.

Built-ins are ``"module:Class"`` strings, so importing ``controllers`` never imports
casadi or osqp. Plugins come from the entry-point group ``lanebench.controllers``
and are imported only when used; one that fails to load is listed with its error,
never hidden.

The registry name is the class's name: a class without a ``name`` attribute gets it on
load, and one whose own ``name`` differs is an error. A name claimed by two different
classes (a plugin reusing a built-in's name, two plugins, ``@register`` of a taken name)
is an error wherever it is used, unless ``register(name, override=True)`` replaced it.
A kind ``"package.module:Class"`` names a class by its import path, without registration.
"""

from __future__ import annotations

import re
import traceback
from dataclasses import dataclass

from lanebench.controllers.base import Controller, own_name
from lanebench.plants.errors import ConfigError, LanebenchError, UnknownNameError
from lanebench.plants.plugins import group_entry_points, import_object, is_path, object_path

ENTRY_POINT_GROUP = "lanebench.controllers"

_BUILTINS = {
    "lqr": "lanebench.controllers.lqr:LQR",
    "nmpc": "lanebench.controllers.nmpc:NMPC",
    "et_adp": "lanebench.controllers.et_adp:EtADP",
    "cbf_qp": "lanebench.controllers.cbf_qp:CBFQP",
    "policy": "lanebench.controllers.policy:Policy",
    "iosystem": "lanebench.controllers.iosystem:IOSystem",
}
_REGISTERED: dict[str, type] = {}
_OVERRIDES: set[str] = set()  # names registered with override=True
_SNAKE = re.compile(r"^[a-z][a-z0-9_]*$")


class PluginError(LanebenchError, ImportError):
    """A registered controller could not be loaded, or its name is ambiguous."""


@dataclass
class Entry:
    """One registered controller: ``source`` is builtin, registered:<module>, plugin:<distribution> or path."""

    name: str
    source: str
    target: str | type
    error: str | None = None

    def load(self) -> type:
        if self.error is not None:
            raise PluginError(f"controller {self.name!r} ({self.source}): {self.error}")
        cls = self.target
        if isinstance(cls, str):
            try:
                cls = import_object(cls)
            except Exception as exc:
                self.error = f"{type(exc).__name__}: {exc}"
                raise PluginError(f"controller {self.name!r} ({self.source}, {self.target}) failed to load: "
                                  f"{self.error}\n{traceback.format_exc()}") from exc
        self.error = self._misfit(cls)
        if self.error is not None:
            raise PluginError(f"controller {self.name!r} ({self.source}): {self.error}")
        if own_name(cls) is None and self.source != "path":  # a path is the name the class has already
            cls.name = self.name
        return cls

    def _misfit(self, cls) -> str | None:
        """Why ``cls`` cannot be this entry's controller, or None."""
        if not (isinstance(cls, type) and issubclass(cls, Controller)):
            return f"{object_path(self.target)} is not a Controller subclass"
        own = own_name(cls)
        if own is None or own == self.name:
            return None
        if self.source == "path" and any(object_path(e.target) == object_path(cls) for e in _claims().get(own, [])):
            return None  # a class the registry knows by its name, here by its path: it keeps the name
        return (f"{cls.__qualname__}.name = {own!r} differs from its registry name {self.name!r}; "
                "remove the name attribute (the registry sets it) or make them equal")

    @property
    def status(self) -> str:
        return "ok" if self.error is None else f"broken: {self.error}"


def _claims() -> dict[str, list[Entry]]:
    """Every claim on every name: built-ins, then entry points, then ``@register``; one per class."""
    claims: dict[str, list[Entry]] = {}

    def add(entry: Entry) -> None:
        found = claims.setdefault(entry.name, [])
        if all(object_path(e.target) != object_path(entry.target) for e in found):
            found.append(entry)

    for name, target in _BUILTINS.items():
        add(Entry(name, "builtin", target))
    for ep in group_entry_points(ENTRY_POINT_GROUP):
        dist = ep.dist.name if ep.dist is not None else "?"
        bad = None if _SNAKE.match(ep.name) else "the entry-point name must be snake_case"
        add(Entry(ep.name, f"plugin:{dist}", ep.value, bad))
    for name, cls in _REGISTERED.items():
        add(Entry(name, f"registered:{cls.__module__}", cls))
    return claims


def register(name: str, *, override: bool = False):
    """Class decorator: make a Controller subclass available as ``name`` (sets ``cls.name``).

    A name already claimed by another class (a built-in, a plugin, an earlier ``register``)
    raises ConfigError, unless ``override=True``: then this class replaces it everywhere.
    """
    if not isinstance(name, str) or not _SNAKE.match(name):
        raise ConfigError("name", name, "a controller name must be snake_case")

    def deco(cls):
        own = own_name(cls)
        if own is not None and own != name:
            raise ConfigError("name", own, f"{cls.__qualname__} is registered as {name!r}: "
                              "remove the name attribute (register sets it) or make them equal")
        if _BUILTINS.get(name) == object_path(cls):  # a built-in's module naming its class
            cls.name = name
            return cls
        taken = [e for e in _claims().get(name, []) if object_path(e.target) != object_path(cls)]
        if taken and not override:
            raise ConfigError("name", name, f"is taken by {taken[0].source} ({object_path(taken[0].target)}); "
                              f"register({name!r}, override=True) replaces it")
        cls.name = name
        _REGISTERED[name] = cls
        if override:
            _OVERRIDES.add(name)
        return cls
    return deco


def available(check: bool = False) -> dict[str, Entry]:
    """Every controller by name; with ``check``, each is loaded and broken ones carry their error.

    A name claimed by two classes is listed once, as its first claim, with the conflict as its error.
    """
    entries = {}
    for name, found in _claims().items():
        if name in _OVERRIDES:
            cls = _REGISTERED[name]
            entries[name] = Entry(name, f"registered:{cls.__module__} (override)", cls)
        elif len(found) > 1:
            who = ", ".join(f"{e.source} ({object_path(e.target)})" for e in found)
            entries[name] = Entry(name, found[0].source, found[0].target,
                                  f"name claimed by {len(found)} classes: {who}; uninstall or rename one")
        else:
            entries[name] = found[0]
    if check:
        for entry in entries.values():
            try:
                entry.load()
            except PluginError:
                pass
    return entries


def get(name: str) -> type:
    """The Controller class registered as ``name``, or at the import path ``"package.module:Class"``."""
    if is_path(name):
        return Entry(name, "path", name).load()
    entries = available()
    if name not in entries:
        raise UnknownNameError("controller", name, list(entries))
    return entries[name].load()


def make(name: str, **params):
    """An instance of controller ``name`` configured by ``params`` (and an optional ``trigger``)."""
    return get(name)(**params)
