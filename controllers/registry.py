"""Controller registry: built-ins (lazy), ``@register`` and entry-point plugins.

Built-ins are ``"module:Class"`` strings, so importing ``controllers`` never imports
casadi or osqp. Plugins come from the entry-point group ``lanebench.controllers``
and are imported only when used; one that fails to load is listed with its error,
never hidden.
"""

from __future__ import annotations

import importlib
import re
import traceback
from dataclasses import dataclass
from importlib.metadata import entry_points

from lanebench.plants.errors import LanebenchError, UnknownNameError

ENTRY_POINT_GROUP = "lanebench.controllers"

_BUILTINS = {
    "lqr": "lanebench.controllers.lqr:LQR",
    "nmpc": "lanebench.controllers.nmpc:NMPC",
    "et_adp": "lanebench.controllers.et_adp:EtADP",
    "cbf_qp": "lanebench.controllers.cbf_qp:CBFQP",
}
_REGISTERED: dict[str, type] = {}
_SNAKE = re.compile(r"^[a-z][a-z0-9_]*$")


class PluginError(LanebenchError, ImportError):
    """A registered controller could not be loaded."""


@dataclass
class Entry:
    """One registered controller: ``source`` is builtin, registered or plugin:<distribution>."""

    name: str
    source: str
    target: str | type
    error: str | None = None

    def load(self) -> type:
        if isinstance(self.target, type):
            return self.target
        module, _, attr = self.target.partition(":")
        try:
            cls = getattr(importlib.import_module(module), attr)
        except Exception as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            raise PluginError(f"controller {self.name!r} ({self.source}, {self.target}) failed to load: "
                              f"{self.error}\n{traceback.format_exc()}") from exc
        from lanebench.controllers.base import Controller
        if not (isinstance(cls, type) and issubclass(cls, Controller)):
            self.error = f"{self.target} is not a Controller subclass"
            raise PluginError(f"controller {self.name!r} ({self.source}): {self.error}")
        return cls

    @property
    def status(self) -> str:
        return "ok" if self.error is None else f"broken: {self.error}"


def register(name: str):
    """Class decorator: make a Controller subclass available as ``name``."""
    if not _SNAKE.match(name):
        raise ValueError(f"controller name {name!r} must be snake_case")

    def deco(cls):
        cls.name = name
        _REGISTERED[name] = cls
        return cls
    return deco


def available(check: bool = False) -> dict[str, Entry]:
    """Every controller by name; with ``check``, each is loaded and broken ones carry their error."""
    entries = {name: Entry(name, "builtin", target) for name, target in _BUILTINS.items()}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = ep.dist.name if ep.dist is not None else "?"
        entries.setdefault(ep.name, Entry(ep.name, f"plugin:{dist}", ep.value))
    for name, cls in _REGISTERED.items():
        entries.setdefault(name, Entry(name, "registered", cls))
    if check:
        for entry in entries.values():
            try:
                entry.load()
            except PluginError:
                pass
    return entries


def get(name: str) -> type:
    """The Controller class registered as ``name``."""
    entries = available()
    if name not in entries:
        raise UnknownNameError("controller", name, list(entries))
    return entries[name].load()


def make(name: str, **params):
    """An instance of controller ``name`` configured by ``params`` (and an optional ``trigger``)."""
    return get(name)(**params)
