"""The result store: one JSON and one NPZ per run, written atomically, plus summary.csv.

Layout (the result contract, documented in the README):
  DIR/runs/<run_id>.json    resolved config, metrics, status, traceback, diagnostics, provenance
  DIR/traces/<run_id>.npz   t, x, x_ref, u, u_cmd, updated
  DIR/summary.csv           one row per run, rebuilt from runs/*.json
  DIR/invocation.json       the suite file, its SHA-256 and the options of the last ``lanebench run``
  DIR/suite.toml            a copy of that suite file
Every file is written to a temporary name in its folder and renamed, so a killed run
leaves either the old file, the new one, or a stray ``*.tmp`` that readers ignore.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import time
import warnings
from pathlib import Path
from typing import Iterable

import numpy as np

from lanebench.compare.metrics import SUMMARY_METRICS

ID_COLUMNS = ("run_id", "suite", "scenario", "controller", "seed", "status")
SUMMARY_COLUMNS = ID_COLUMNS + SUMMARY_METRICS  # then one column per metric of compare.metrics.METRICS


def runs_dir(out: Path) -> Path:
    """DIR/runs: one JSON record per finished run."""
    return Path(out) / "runs"


def traces_dir(out: Path) -> Path:
    """DIR/traces: one NPZ of arrays per run."""
    return Path(out) / "traces"


def run_path(out: Path, run_id: str) -> Path:
    """DIR/runs/<run_id>.json: the record that marks a run finished."""
    return runs_dir(out) / f"{run_id}.json"


def trace_path(out: Path, run_id: str) -> Path:
    """DIR/traces/<run_id>.npz: the run's arrays."""
    return traces_dir(out) / f"{run_id}.npz"


def summary_path(out: Path) -> Path:
    """DIR/summary.csv."""
    return Path(out) / "summary.csv"


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _json_safe(value):
    """NaN and Inf become the strings "nan", "inf", "-inf" (JSON has no literal for them)."""
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


def write_run(out: Path, record: dict, trace=None) -> None:
    """Store one run: its trace first, then the record that marks it finished."""
    run_id = record["run_id"]
    if trace is not None:
        buf = io.BytesIO()
        np.savez_compressed(buf, t=trace.t, x=trace.x, x_ref=trace.x_ref, u=trace.u, u_cmd=trace.u_cmd,
                            updated=trace.updated)
        atomic_write(trace_path(out, run_id), buf.getvalue())
    atomic_write(run_path(out, run_id), json_bytes(record))


def read_runs(out: Path) -> list[dict]:
    """Every readable run record in DIR/runs; unreadable ones are skipped with a warning."""
    records = []
    for path in sorted(runs_dir(out).glob("*.json")):
        try:
            records.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            warnings.warn(f"{path}: unreadable run record skipped ({exc})", stacklevel=2)
    return records


def read_record(out: Path, run_id: str) -> dict | None:
    """The record of one run, or None when it is missing or unreadable (an unfinished run)."""
    try:
        return json.loads(run_path(out, run_id).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def json_bytes(value) -> bytes:
    """Indented JSON with sorted keys; NaN and Inf as strings (see ``_json_safe``)."""
    return json.dumps(_json_safe(value), indent=1, sort_keys=True, allow_nan=False).encode()


def finished_records(out: Path) -> dict[str, dict]:
    """Runs already done in DIR by run id: readable records whose status is not ``error`` (errors rerun)."""
    return {r["run_id"]: r for r in read_runs(out) if r.get("status") != "error" and "run_id" in r}


def finished_ids(out: Path) -> set[str]:
    return set(finished_records(out))


def summary_row(record: dict) -> dict:
    m = record.get("metrics", {})
    row = {"run_id": record["run_id"], "suite": record["suite"], "scenario": record["scenario_id"],
           "controller": record["controller_id"], "seed": record["seed"], "status": record["status"]}
    for col in SUMMARY_METRICS:
        row[col] = m.get(col, "")
    return row


def write_summary(out: Path, records: list[dict]) -> Path:
    """DIR/summary.csv from the given records (one row each, in the given order)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for record in records:
        writer.writerow(summary_row(record))
    path = summary_path(out)
    atomic_write(path, buf.getvalue().encode())
    return path


INVOCATION = "invocation.json"


def record_invocation(out: Path, suite_path: str, *, seeds: int | None, only, fresh: bool, imports=()) -> None:
    """Write DIR/invocation.json and DIR/suite.toml for the report (called by ``lanebench run``)."""
    out = Path(out)
    text = Path(suite_path).read_bytes()
    atomic_write(out / "suite.toml", text)
    info = {"suite": str(suite_path), "suite_sha256": hashlib.sha256(text).hexdigest(), "seeds": seeds,
            "only": list(only) if only else None, "fresh": fresh, "imports": list(imports),
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    atomic_write(out / INVOCATION, json.dumps(info, indent=1).encode())


def load_trace(out: Path, run_id: str) -> dict[str, np.ndarray]:
    """The arrays of one stored run (see ``write_run``)."""
    with np.load(trace_path(out, run_id)) as data:
        return {k: data[k] for k in data.files}


def run_ids(out: Path) -> list[str]:
    """The ids of the run records in DIR, sorted."""
    return sorted(p.stem for p in runs_dir(out).glob("*.json"))


def remove_stale_temporaries(out: Path) -> None:
    """Delete the ``.*.tmp`` files a killed sweep left behind (never read; one sweep per folder at a time)."""
    for folder in (runs_dir(out), traces_dir(out)):
        for tmp in folder.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)


def forget(out: Path, ids: Iterable[str]) -> None:
    """Delete the record and trace of each run id (a fresh rerun)."""
    for rid in ids:
        run_path(out, rid).unlink(missing_ok=True)
        trace_path(out, rid).unlink(missing_ok=True)

