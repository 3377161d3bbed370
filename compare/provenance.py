"""What code produced a run: its provenance (versions, lanebench's commit, platform) and its code
fingerprint (what decides whether a finished run is still current).

Fingerprint of a run (stored as ``record["fingerprint"]``; the run id hashes the config only):
  lanebench: its version and the SHA-256 of every source file of the installed packages except the
      ones that only present results (``PRESENTATION``);
  controller: for each Controller class a run executes (``Controller.code_classes()``: the class itself,
      and for a wrapper such as cbf_qp its nominal's), the class, its distribution and that
      distribution's version (None for a module that belongs to none, e.g. a user's own file) and the
      SHA-256 of the class's module file.
A finished run whose stored fingerprint differs from the current one is rerun (``stale_reason``).
Limitation: other modules of a plugin's distribution that the class's module imports are covered
by the distribution's version only.
"""

from __future__ import annotations

import functools
import hashlib
import json
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from urllib.parse import unquote, urlparse

PACKAGES = ("lanebench", "lanebench.plants", "lanebench.controllers", "lanebench.compare")
# Modules that only read, tabulate or draw stored results, or that no suite run executes (the Gymnasium
# environment): editing them leaves every run current.
PRESENTATION = frozenset({"lanebench.compare.cli", "lanebench.compare.tables", "lanebench.compare.stats",
                          "lanebench.compare.plots", "lanebench.compare.report", "lanebench.controllers.testing",
                          "lanebench.gym"})
PINNED = ("lanebench", "numpy", "scipy", "casadi", "osqp", "control", "qpsolvers")


def _sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def lanebench_sources() -> dict[str, Path]:
    """Every module of lanebench that can change a run's record or trace, by name."""
    import importlib
    sources = {}
    for package in PACKAGES:
        for folder in importlib.import_module(package).__path__:
            for path in sorted(Path(folder).glob("*.py")):
                name = package if path.stem == "__init__" else f"{package}.{path.stem}"
                if name not in PRESENTATION:
                    sources[name] = path
    return sources


def lanebench_fingerprint() -> dict:
    """lanebench's version and one SHA-256 over its result-determining sources (names and contents)."""
    from lanebench import __version__
    digest = hashlib.sha256()
    for name, path in sorted(lanebench_sources().items()):
        digest.update(f"{name}\0{_sha256(path)}\0".encode())
    return {"version": __version__, "source_sha256": digest.hexdigest()}


@functools.cache
def _distribution_of(top: str) -> str | None:
    """The distribution that installs the top-level package ``top`` (None: none does). Cheap paths first:
    ``packages_distributions()`` reads every installed distribution's file list (~0.1 s)."""
    if top == "lanebench":
        return "lanebench"
    from lanebench.controllers import ENTRY_POINT_GROUP
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.dist is not None and ep.module.partition(".")[0] == top:
            return ep.dist.name
    dists = metadata.packages_distributions().get(top, [])
    return dists[0] if dists else None


def class_fingerprint(cls: type) -> dict:
    """``cls`` as ``module:qualname``, its distribution and version, and the SHA-256 of its module file
    (None when the module has no file on disk: made in code, a notebook, or a script read from stdin)."""
    module = sys.modules.get(cls.__module__)  # None for a class made without a module
    dist = _distribution_of(cls.__module__.partition(".")[0])
    path = getattr(module, "__file__", None)
    return {"class": f"{cls.__module__}:{cls.__qualname__}", "distribution": dist,
            "version": metadata.version(dist) if dist else None,
            "source_sha256": _sha256(path) if path and Path(path).is_file() else None}


def fingerprint(controller, reference: type | None = None) -> dict:
    """The code fingerprint of a run of ``controller`` (a configured Controller instance) on a reference of
    class ``reference``: a plugin reference's class (one not of lanebench) enters it under ``reference``."""
    code = {"lanebench": lanebench_fingerprint(),
            "controller": [class_fingerprint(cls) for cls in controller.code_classes()]}
    if reference is not None and not reference.__module__.startswith("lanebench."):
        code["reference"] = [class_fingerprint(reference)]
    return code


def stale_reason(stored: dict | None, current: dict) -> str | None:
    """Why a finished run with fingerprint ``stored`` is out of date against ``current`` (None: it is current)."""
    if stored is None:
        return "recorded without a code fingerprint"
    if stored == current:
        return None
    old_classes = {c.get("class"): c for c in stored.get("controller", [])}
    for c in current["controller"]:
        before = old_classes.get(c["class"])
        if before is None:
            return f"controller class {c['class']} is new in this run's code"
        if before.get("version") != c["version"]:
            return f"{c['distribution']} {before.get('version')} -> {c['version']}"
        if before != c:
            return f"source of {c['class'].partition(':')[0]} changed"
    if stored.get("reference") != current.get("reference"):
        return "reference plugin changed"
    old, new = stored.get("lanebench", {}), current["lanebench"]
    if old.get("version") != new["version"]:
        return f"lanebench {old.get('version')} -> {new['version']}"
    if old != new:
        return "lanebench sources changed"
    return "controller classes changed"


def _own_commit() -> str | None:
    """lanebench's own commit, from its install record (PEP 610 direct_url.json): the commit pip
    resolved for a VCS install, or HEAD of the checkout an editable install points to (only if that
    folder is the top of its git work tree, so never an enclosing repository). None otherwise
    (e.g. ``pip install .`` records no commit; the fingerprint's source hash identifies the code)."""
    try:
        info = json.loads(metadata.distribution("lanebench").read_text("direct_url.json") or "null")
    except (metadata.PackageNotFoundError, json.JSONDecodeError):
        return None
    if not info:
        return None
    if "vcs_info" in info:
        return info["vcs_info"].get("commit_id")
    url = urlparse(info.get("url", ""))
    if url.scheme != "file" or not info.get("dir_info", {}).get("editable"):
        return None
    root = Path(unquote(url.path))

    def git(*args: str) -> str | None:
        try:
            res = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=5)
        except (OSError, subprocess.SubprocessError):
            return None
        return res.stdout.strip() if res.returncode == 0 else None

    top = git("rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != root.resolve():
        return None
    return git("rev-parse", "HEAD")


@functools.cache
def provenance() -> dict:
    """Versions (pinned dependencies and every controller plugin's distribution), lanebench's own commit
    (``_own_commit``) and the platform of this process, for every run record."""
    from lanebench.controllers import ENTRY_POINT_GROUP
    dists = list(PINNED) + sorted({ep.dist.name for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)
                                   if ep.dist is not None})
    versions = {}
    for dist in dists:
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    return {"versions": versions, "python": sys.version.split()[0], "git_commit": _own_commit(),
            "platform": platform.platform(), "machine": platform.machine()}
