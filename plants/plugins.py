"""What every plugin registry shares: ``module:Class`` import paths and entry-point groups.

Controllers (``lanebench.controllers``) and references (``lanebench.references``) are both found
through these two helpers; each registry keeps its own rules about names and classes.
"""

from __future__ import annotations

import functools
import importlib
import re
import sys
from importlib.metadata import entry_points

_PATH = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")


def is_path(kind: str) -> bool:
    """Whether ``kind`` is a ``package.module:Class`` import path rather than a registry name."""
    return bool(_PATH.match(kind))


def object_path(target: str | type) -> str:
    """``module:Class`` of a class, or the target string itself."""
    return target if isinstance(target, str) else f"{target.__module__}:{target.__qualname__}"


def import_object(path: str):
    """The object at ``"package.module:attr.sub"``: the module imported, then the attributes looked up
    (whatever the import or the lookup raises, it raises)."""
    module, _, attr = path.partition(":")
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


@functools.lru_cache(maxsize=8)
def _scan(group: str, search_path: tuple[str, ...]):
    return entry_points(group=group)


def group_entry_points(group: str):
    """The entry points of ``group``, scanned once per sys.path (a scan costs several ms)."""
    return _scan(group, tuple(sys.path))
