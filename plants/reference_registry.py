"""Reference kinds: the built-ins, entry-point plugins and ``module:Class`` paths.

Plugins come from the entry-point group ``lanebench.references`` (name = kind, value = ``module:Class``
of a ``Reference`` subclass) and are imported only when used; one that fails to load, or claims a
built-in's kind, is listed with its error, never hidden. A kind ``"package.module:Class"`` names a
class by its import path. A class without a ``kind`` of its own is named by its entry point (or its
path); one whose ``kind`` differs from the name it is loaded by is refused, since a run's spec must
rebuild the same class in a fresh process.
"""

from __future__ import annotations

from dataclasses import dataclass

from lanebench.plants.errors import ConfigError, UnknownNameError
from lanebench.plants.plugins import group_entry_points, import_object, is_path, object_path
from lanebench.plants.references import Circle, Ellipse, FigureEight, Reference, Sine
from lanebench.plants.waypoints import Waypoints

ENTRY_POINT_GROUP = "lanebench.references"
REFERENCES: dict[str, type[Reference]] = {cls.kind: cls for cls in (Ellipse, Circle, FigureEight, Sine, Waypoints)}


@dataclass
class ReferenceEntry:
    """One reference kind: ``source`` is builtin, plugin:<distribution> or path."""

    kind: str
    source: str
    target: str | type
    error: str | None = None

    def load(self) -> type[Reference]:
        """The class, or ConfigError on ``reference.kind`` saying why it cannot be this kind."""
        if self.error is None and isinstance(self.target, str):
            try:
                self.target = import_object(self.target)
            except Exception as exc:
                self.error = f"{type(exc).__name__}: {exc}"
        cls = self.target
        if self.error is None and not (isinstance(cls, type) and issubclass(cls, Reference)):
            self.error = f"{cls!r} is not a Reference subclass"
        if self.error is None and self.source != "path" and not isinstance(vars(cls).get("kind"), str):
            cls.kind = self.kind  # an entry point names a class that names nothing itself
        if self.error is None and cls.kind != self.kind and not (self.source == "path" and _is_known(cls)):
            self.error = (f"{cls.__qualname__}.kind = {cls.kind!r} differs from the name it is loaded by, "
                          f"{self.kind!r}; remove the kind attribute or make them equal")
        if self.error is not None:
            raise ConfigError("reference.kind", self.kind, f"{self.source}: {self.error}")
        return cls

    @property
    def status(self) -> str:
        return "ok" if self.error is None else f"broken: {self.error}"


def _is_known(cls: type) -> bool:
    """Whether ``cls`` is what its own kind resolves to (a registered class named here by its path)."""
    entry = reference_kinds().get(cls.kind)
    return entry is not None and entry.error is None and (entry.target is cls or entry.target == object_path(cls))


def reference_kinds(check: bool = False) -> dict[str, ReferenceEntry]:
    """Every reference kind: built-ins, then plugins; with ``check``, each is loaded (broken ones carry their error)."""
    entries = {kind: ReferenceEntry(kind, "builtin", cls) for kind, cls in REFERENCES.items()}
    for ep in group_entry_points(ENTRY_POINT_GROUP):
        source = f"plugin:{ep.dist.name if ep.dist is not None else '?'}"
        first = entries.get(ep.name)
        if first is None:
            entries[ep.name] = ReferenceEntry(ep.name, source, ep.value)
        elif first.error is None:  # a built-in's kind, or a second plugin's: an error wherever it is used
            first.error = (f"kind claimed by {first.source} ({object_path(first.target)}) and by {source} "
                           f"({ep.value}); uninstall or rename one")
    if check:
        for entry in entries.values():
            try:
                entry.load()
            except ConfigError:
                pass
    return entries


def reference_class(kind: str) -> type[Reference]:
    """The Reference class of ``kind``: a built-in, a plugin's entry point, or a ``module:Class`` path."""
    if is_path(kind):
        return ReferenceEntry(kind, "path", kind).load()
    entries = reference_kinds()
    if kind not in entries:
        raise UnknownNameError("reference kind", kind, list(entries))
    return entries[kind].load()


def make_reference(kind: str, **params) -> Reference:
    """Build a reference by kind, rejecting unknown kinds and parameters by name."""
    return reference_class(kind).from_params(**params)
