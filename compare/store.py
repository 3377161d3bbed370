"""The result store: one JSON and one NPZ per run, written atomically, plus summary.csv.

Layout (the result contract, documented in the README):
  DIR/runs/<run_id>.json    resolved config, metrics, status, traceback, diagnostics, provenance
  DIR/traces/<run_id>.npz   the run's arrays at the level its record's ``traces`` names (``TRACE_LEVELS``):
                            full: t, x, x_ref, u, u_cmd, updated; decimated: the same at some steps
                            (``decimate``) with those steps and the update flags as bits; none: no file
  DIR/summary.csv           one row per run, rebuilt from runs/*.json
  DIR/invocation.json       the suite file, its SHA-256 and the options of the last ``lanebench run``
  DIR/suite.toml            a copy of that suite file
  DIR/.lanebench.lock       held (flock) by the one process writing the folder
Every file is written to a temporary name in its folder and renamed, so a killed run
leaves either the old file, the new one, or a stray ``*.tmp`` that readers ignore.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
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
from lanebench.plants import Scenario
from lanebench.plants.errors import LanebenchError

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


class DamagedRunError(LanebenchError):
    """A stored trace that is missing, truncated or does not match its record's checksum."""


class NoTraceError(LanebenchError):
    """A run stored without a trace (``traces = "none"``, or a controller that could not be built)."""


TRACE_LEVELS = ("full", "decimated", "none")  # from most to least stored
DEFAULT_TRACES = "decimated"  # 9x less disk than full, every figure still drawn (README, Results)
DECIMATE_DT = 0.01  # [s] decimated traces keep one state per DECIMATE_DT (every step when dt is larger)
TOUCH = 1e-9  # [m] margins this close count as equal (closest points of one state computed in two batches)


def decimation_stride(dt: float) -> int:
    """Steps between the regular samples of a decimated trace at step dt [s]."""
    return max(1, round(DECIMATE_DT / dt))


def decimated_bytes(steps: int, dt: float) -> int:
    """Upper bound [B] of a decimated trace's arrays for a run of ``steps`` steps of dt (the regular samples,
    two extra ones, the update bits; before the NPZ's few hundred bytes of headers)."""
    samples = steps // decimation_stride(dt) + 3
    return samples * (8 + 8 + 24 + 24 + 16 + 16) + steps // 8 + 1


def less_trace(stored: str, wanted: str) -> bool:
    """Whether a run stored at level ``stored`` holds less trace than level ``wanted`` asks for."""
    return TRACE_LEVELS.index(stored) > TRACE_LEVELS.index(wanted)


def stored_level(record: dict) -> str:
    """The trace level a record was stored at (records from before trace levels: full, if they have a trace)."""
    return record.get("traces", "full" if "trace_sha256" in record else "none")


def decimate(trace, dt: float, margins, min_margin: float, first_violation: float) -> dict[str, np.ndarray]:
    """The arrays of a decimated trace: ``step`` (n,) the kept step indices, sorted: every
    ``decimation_stride(dt)``-th step, the last one, the step of the smallest lane margin and the first
    step outside the lane; ``t``, ``x``, ``x_ref`` at those steps, ``u``, ``u_cmd`` at those before the
    last (step N has no input); ``updated_bits``: every step's update flag (``np.packbits``; N = step[-1]).

    dt: the step [s]; margins(idx) -> the geometric lane margins [m] of the states at step indices idx;
    min_margin [m], first_violation [s] (NaN: none): the run's metrics. The smallest margin's step: the
    margin, r_hw minus the distance to the path, changes no more than the robot moves, so it is computed
    at the regular samples and then at every step of the blocks between them whose start margin minus
    the farthest the robot gets from the start within the block is at most ``min_margin`` (the block
    holding the minimum always is); if that still misses it (the closest-point search is not exactly
    1-Lipschitz), at every step. About 4 ms for 20,000 steps (bench/bench_traces.py).
    """
    N = len(trace.u)
    stride = decimation_stride(dt)
    regular = np.arange(0, N + 1, stride)
    p = trace.x[:, :2]
    blocks = np.concatenate([p, np.repeat(p[-1:], len(regular) * stride - (N + 1), axis=0)])
    blocks = blocks.reshape(len(regular), stride, 2)
    reach = np.linalg.norm(blocks - blocks[:, :1], axis=2).max(axis=1)  # [m] farthest from each block's start
    near = regular[margins(regular) - reach <= min_margin + TOUCH]
    window = (near[:, None] + np.arange(stride)).ravel()
    window = window[window <= N]
    h = margins(window)
    if not len(h) or h.min() > min_margin + TOUCH:
        window = np.arange(N + 1)
        h = margins(window)
    extra = [N, int(window[np.argmin(h)])]
    if math.isfinite(first_violation):  # metrics take it from trace.t, so the step is exact
        extra.append(int(np.searchsorted(trace.t, first_violation)))
    step = np.union1d(regular, extra)
    inputs = step[step < N]
    return {"step": step, "t": trace.t[step], "x": trace.x[step], "x_ref": trace.x_ref[step], "u": trace.u[inputs],
            "u_cmd": trace.u_cmd[inputs], "updated_bits": np.packbits(trace.updated)}


class FolderBusyError(LanebenchError):
    """Another process holds the results folder's lock."""


LOCK = ".lanebench.lock"
_held: dict[str, int] = {}  # folders this process has locked, with the nesting depth


@contextlib.contextmanager
def folder_lock(out: Path, what: str = "lanebench"):
    """Hold DIR/.lanebench.lock exclusively (``fcntl.flock``) for the block; nested use in one process is free.

    The kernel releases the lock when the holder exits, killed or not (forked pool workers share it while
    they live). A second writer gets FolderBusyError naming the holder's pid and command.
    """
    out = Path(out)
    key = str(out.resolve())
    if key in _held:
        _held[key] += 1
        try:
            yield
        finally:
            _held[key] -= 1
        return
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise FolderBusyError(f"{out}: results folder in use by {holder}; only one lanebench may write a folder "
                              "at a time (wait for it, or give another --out)") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} ({what})".encode(), 0)
    _held[key] = 1
    try:
        yield
    finally:
        del _held[key]
        os.ftruncate(fd, 0)
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


COMPRESSED = frozenset()  # levels stored with np.savez_compressed (none: see the README's measurements)


def trace_arrays(trace, level: str, record: dict) -> dict[str, np.ndarray]:
    """The arrays stored for ``trace`` at ``level`` (full or decimated) from its ``record`` (scenario, metrics)."""
    if level == "full":
        return {"t": trace.t, "x": trace.x, "x_ref": trace.x_ref, "u": trace.u, "u_cmd": trace.u_cmd,
                "updated": trace.updated}
    scenario = Scenario.from_spec(record["scenario"])
    m = record["metrics"]
    return decimate(trace, scenario.dt, lambda idx: scenario.lane.margins(trace.x[idx]), float(m["min_margin"]),
                    float(m["first_violation"]))


def encode_run(record: dict, trace=None) -> tuple[dict, bytes | None]:
    """What ``write_run`` stores for one run, without writing it (a Dask worker sends this, not the full
    trace): the record with ``traces`` the level stored and, with a trace file, its size ``trace_bytes``
    and SHA-256 ``trace_sha256``; and that file's bytes (None at level none)."""
    run_id = record["run_id"]
    level = record.get("traces", "full") if trace is not None else "none"
    if level not in TRACE_LEVELS:
        raise LanebenchError(f"run {run_id}: traces = {level!r} is not one of {', '.join(TRACE_LEVELS)}")
    record = {k: v for k, v in record.items() if k not in ("trace_bytes", "trace_sha256")} | {"traces": level}
    if level == "none":
        return record, None
    buf = io.BytesIO()
    (np.savez_compressed if level in COMPRESSED else np.savez)(buf, **trace_arrays(trace, level, record))
    data = buf.getvalue()
    return record | {"trace_bytes": len(data), "trace_sha256": hashlib.sha256(data).hexdigest()}, data


def store_encoded(out: Path, record: dict, data: bytes | None) -> None:
    """Store an ``encode_run`` result: the trace file first (or remove an earlier run's, which would have
    no checksum), then the record that marks the run finished."""
    if data is None:
        trace_path(out, record["run_id"]).unlink(missing_ok=True)
    else:
        atomic_write(trace_path(out, record["run_id"]), data)
    atomic_write(run_path(out, record["run_id"]), json_bytes(record))


def write_run(out: Path, record: dict, trace=None) -> None:
    """Store one run: its trace at the level ``record["traces"]`` asks for (default full; none without a
    trace) first, then the record that marks it finished (``encode_run``)."""
    store_encoded(out, *encode_run(record, trace))


def _parse_record(path: Path) -> dict:
    """A run record, or ValueError/OSError when it is not a UTF-8 JSON object with a run_id."""
    record = json.loads(path.read_bytes().decode("utf-8"))
    if not isinstance(record, dict) or not isinstance(record.get("run_id"), str):
        raise ValueError("not a JSON object with a run_id")
    return record


def read_runs(out: Path) -> list[dict]:
    """Every readable run record in DIR/runs; unreadable ones (not UTF-8, not JSON, not an object) are
    skipped with a warning naming them: a sweep reruns them."""
    records = []
    for path in sorted(runs_dir(out).glob("*.json")):
        try:
            records.append(_parse_record(path))
        except (OSError, ValueError) as exc:
            warnings.warn(f"{path}: unreadable run record skipped ({str(exc).splitlines()[0]})", stacklevel=2)
    return records


def read_record(out: Path, run_id: str) -> dict | None:
    """The record of one run, or None when it is missing or unreadable (an unfinished run)."""
    try:
        return _parse_record(run_path(out, run_id))
    except (OSError, ValueError):
        return None


def trace_intact(out: Path, record: dict) -> bool:
    """Whether the run's trace file has the size its record states (records without one: it exists or is
    not expected). Cheap, for resuming; ``load_trace`` checks the SHA-256 too."""
    path = trace_path(out, record["run_id"])
    if "trace_bytes" not in record:
        return True
    try:
        return path.stat().st_size == record["trace_bytes"]
    except OSError:
        return False


def json_bytes(value) -> bytes:
    """Indented JSON with sorted keys; NaN and Inf as strings (see ``_json_safe``)."""
    return json.dumps(_json_safe(value), indent=1, sort_keys=True, allow_nan=False).encode()


def finished_records(out: Path) -> dict[str, dict]:
    """Runs already done in DIR by run id: readable records whose status is not ``error`` (errors rerun)
    and whose trace is intact (``trace_intact``): a damaged run is rerun."""
    return {r["run_id"]: r for r in read_runs(out) if r.get("status") != "error" and trace_intact(out, r)}


def finished_ids(out: Path) -> set[str]:
    """The run ids of ``finished_records``."""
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
INVOCATIONS = "invocations.jsonl"


def record_invocation(out: Path, suite_path: str, *, seeds: int | None, only, fresh: bool, imports=(),
                      mix: bool = False, traces: str | None = None) -> None:
    """Write DIR/invocation.json (the last invocation), DIR/suite.toml (its suite) and a copy of the suite
    under DIR/suites/<SHA-256 prefix>.toml, and append the invocation to DIR/invocations.jsonl, for the
    report (called by ``lanebench run``)."""
    out = Path(out)
    text = Path(suite_path).read_bytes()
    digest = hashlib.sha256(text).hexdigest()
    atomic_write(out / "suite.toml", text)
    atomic_write(out / "suites" / f"{digest[:16]}.toml", text)
    info = {"suite": str(suite_path), "suite_sha256": digest, "seeds": seeds,
            "only": list(only) if only else None, "fresh": fresh, "imports": list(imports), "mix": mix,
            "traces": traces,
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    atomic_write(out / INVOCATION, json.dumps(info, indent=1).encode())
    with open(out / INVOCATIONS, "a", encoding="utf-8") as fh:  # every invocation, one JSON line each
        fh.write(json.dumps(info, sort_keys=True) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def invocations(out: Path) -> list[dict]:
    """Every recorded ``lanebench run`` into DIR, oldest first (the last one alone for folders written
    before DIR/invocations.jsonl existed; none for folders written through the API)."""
    out = Path(out)
    path = out / INVOCATIONS
    if path.is_file():
        found = []
        for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
            try:
                info = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill: that invocation also wrote invocation.json
            if isinstance(info, dict) and "suite" in info:
                found.append(info)
        if found:
            return found
    if (out / INVOCATION).is_file():
        return [json.loads((out / INVOCATION).read_text())]
    return []


def load_trace(out: Path, run_id: str, record: dict | None = None) -> dict[str, np.ndarray]:
    """The arrays of one stored run (see ``write_run``; ``sample_steps`` and ``update_flags`` read both
    levels alike), NoTraceError when it was stored without one, or DamagedRunError naming it when the
    trace is missing, not an NPZ, or differs from the ``trace_sha256`` of its record (read from DIR when
    not given)."""
    path = trace_path(out, run_id)
    record = record if record is not None else read_record(out, run_id) or {}
    if record and stored_level(record) == "none":
        if record.get("status") == "error" and not record.get("metrics"):
            raise NoTraceError(f"run {run_id} has no trace: its controller could not be built (status error; "
                               "`lanebench table DIR --ids` and the record's message say why); fix it and rerun the "
                               "suite into this folder (errored runs are rerun)")
        raise NoTraceError(f'run {run_id} has no trace: it was run with traces = "none"; {how_to_trace(out, [run_id])}')
    try:
        data = path.read_bytes()
        if "trace_sha256" in record and hashlib.sha256(data).hexdigest() != record["trace_sha256"]:
            raise ValueError("its SHA-256 differs from the record's trace_sha256")
        with np.load(io.BytesIO(data)) as arrays:
            return {k: arrays[k] for k in arrays.files}
    except Exception as exc:  # OSError, ValueError, zipfile.BadZipFile, EOFError ...: every way an NPZ breaks
        raise DamagedRunError(f"run {run_id}: damaged trace {path} ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); "
                              "rerun the suite into this folder to redo it") from None


def how_to_trace(out: Path, ids: list[str]) -> str:
    """The command that stores traces for runs ``ids`` of DIR: a rerun of only the runs stored with less
    trace than it asks for, with the same results (``--only`` them when they are few)."""
    found = invocations(out)
    record = read_record(out, ids[0]) if ids else None
    suite = found[-1]["suite"] if found else (record or {}).get("suite", "SUITE")
    only = f" --only {' '.join(ids)}" if len(ids) <= 5 else ""
    return (f"to store them, run lanebench run {suite} --out {out} --traces decimated{only} (or --traces full; "
            "it reruns only the runs with less trace, and their results do not change)")


def sample_steps(trace: dict[str, np.ndarray]) -> np.ndarray:
    """The step index of each stored state sample (every step of a full trace)."""
    return trace["step"] if "step" in trace else np.arange(len(trace["t"]))


def update_flags(trace: dict[str, np.ndarray]) -> np.ndarray:
    """Every step's update flag (N,) bool, from a full or a decimated trace."""
    if "updated" in trace:
        return trace["updated"].astype(bool)
    return np.unpackbits(trace["updated_bits"], count=int(trace["step"][-1])).astype(bool)


def run_ids(out: Path) -> list[str]:
    """The ids of the run records in DIR, sorted."""
    return sorted(p.stem for p in runs_dir(out).glob("*.json"))


def remove_stale_temporaries(out: Path) -> None:
    """Delete the ``.*.tmp`` files a killed sweep left behind (never read; one sweep per folder at a time)."""
    for folder in (Path(out), runs_dir(out), traces_dir(out)):
        for tmp in folder.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)


def forget(out: Path, ids: Iterable[str]) -> None:
    """Delete the record and trace of each run id (a fresh rerun)."""
    for rid in ids:
        run_path(out, rid).unlink(missing_ok=True)
        trace_path(out, rid).unlink(missing_ok=True)

