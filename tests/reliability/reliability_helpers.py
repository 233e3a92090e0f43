"""The fault-injection verifier: what must hold after every kill, hang or disk fault of a real
``r2r serve`` (real worker process, real SQLite file), whatever point of the run it hit.

* the line at zero torque within the watchdog time (the worker's own ``drives at zero torque at T``
  line in ``worker.log`` when the service dies; the trip latched by the supervisor when the worker dies);
* no committed telemetry lost or reordered: every sample the API returned before the fault is stored
  after it, in the same place with the same values, and the stored ticks stay gap-free;
* the run closed ``aborted`` with its data; ``PRAGMA integrity_check`` = ok;
* no shared-memory segment (``/dev/shm/r2r-<service pid>-*``) and no worker process left behind.
"""

from __future__ import annotations

import os
import re
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from worker_helpers import Server, wait_for

COLUMNS = ("tension_meas_n", "tau_u_n_m", "tau_r_n_m", "state")
ZERO_TORQUE_RE = re.compile(r"r2r worker: drives at zero torque at (\d+\.\d+) \(tick (\d+), line (\w+)\)")


@dataclass(frozen=True)
class Committed:
    """What the API returned for a run at one moment: its raw stored telemetry."""

    run_id: int
    columns: dict[str, np.ndarray]

    @property
    def n(self) -> int:
        return len(self.columns["tick"])


def committed(s: Server, run_id: int) -> Committed:
    r = s.get(f"/api/v1/runs/{run_id}/telemetry", params={"resolution": "raw", "columns": ",".join(COLUMNS)})
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    cols = {k: np.asarray(v, dtype=float) for k, v in body.items() if isinstance(v, list)}
    return Committed(run_id, cols)


def stored_samples(s: Server, run_id: int) -> int:
    return int(s.get(f"/api/v1/runs/{run_id}/telemetry", params={"max_points": 2}).headers["X-Samples"])


def assert_nothing_committed_lost(before: Committed, after: Committed) -> int:
    """``after`` starts with exactly ``before`` (same ticks, same order, same values) and stays gap-free.
    Returns the number of committed samples checked."""
    assert before.run_id == after.run_id
    assert after.n >= before.n, f"run {before.run_id}: {before.n} samples committed before, {after.n} after"
    for name, values in before.columns.items():
        kept = after.columns[name][: before.n]
        assert np.array_equal(kept, values, equal_nan=True), f"run {before.run_id}: column {name} changed"
    ticks = after.columns["tick"]
    assert np.all(np.diff(ticks) == 1), f"run {before.run_id}: stored ticks not gap-free and ordered"
    return before.n


def integrity_ok(db: Path) -> str:
    """``PRAGMA integrity_check`` on the SQLite file, read-only (the service may be running)."""
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=10)
    try:
        result: str = con.execute("PRAGMA integrity_check").fetchone()[0]
    finally:
        con.close()
    return result


def pid_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"
    except FileNotFoundError:
        return True


def processes_with(prefix: str) -> list[int]:
    """Live processes whose command line names ``prefix`` (a service's worker runs with
    ``--prefix r2r-<service pid>-...``)."""
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if prefix in cmd and not pid_gone(int(proc.name)):
            found.append(int(proc.name))
    return found


def segments_of(service_pid: int) -> list[str]:
    return sorted(p.name for p in Path("/dev/shm").glob(f"r2r-{service_pid}-*"))


def assert_nothing_left(service_pid: int, deadline_s: float = 5.0) -> None:
    """No segment and no worker process of the service ``service_pid`` left."""
    wait_for(f"segments of service {service_pid} removed", lambda: not segments_of(service_pid), deadline_s)
    wait_for(f"no process of service {service_pid} left", lambda: not processes_with(f"r2r-{service_pid}-"),
             deadline_s)


def zero_torque_lines(worker_log: Path) -> list[tuple[float, int, str]]:
    """Every ``drives at zero torque`` line the workers of this data dir wrote: (unix time, tick, state)."""
    if not worker_log.exists():
        return []
    return [(float(m[1]), int(m[2]), m[3]) for m in ZERO_TORQUE_RE.finditer(worker_log.read_text())]


def zero_torque_after(worker_log: Path, t_fault: float, deadline_s: float) -> tuple[float, int, str]:
    """The worker's zero-torque line written after ``t_fault`` (unix time); waits up to ``deadline_s``."""
    def found() -> tuple[float, int, str] | None:
        later = [z for z in zero_torque_lines(worker_log) if z[0] >= t_fault - 0.01]
        return later[0] if later else None

    return wait_for("the worker's zero-torque line after the fault", found, deadline_s, 0.02)


def start_run(s: Server, recipe: str = "paper-fig9") -> int:
    r = s.post("/api/v1/line/start", {"recipe": recipe})
    assert r.status_code == 202, r.text
    run_id: int = r.json()["run_id"]
    return run_id


def wait_stored(s: Server, run_id: int, n: int, deadline_s: float = 15.0) -> int:
    return wait_for(f"{n} samples of run {run_id} stored", lambda: (m := stored_samples(s, run_id)) >= n and m,
                    deadline_s)


def ack_all(s: Server) -> None:
    for alarm in s.get("/api/v1/alarms").json():
        if not alarm["acknowledged"]:
            r = s.post(f"/api/v1/alarms/{alarm['id']}/ack")
            assert r.status_code in (200, 409), r.text


def monotonic_ms() -> float:
    return time.monotonic() * 1e3


TOKEN_RE = re.compile(r"eyJ[\w-]{10,}\.[\w-]{10,}\.[\w-]{10,}|r2r_[0-9a-f]{12}_[\w-]{20,}")


def secrets_in_logs(root: Path, secrets: list[str]) -> list[str]:
    """Every log under ``root`` (service and worker logs) that holds one of ``secrets``, a bearer token or
    an API key secret: ``["<file>: <what>"]``."""
    found = []
    for log in [*root.rglob("*.log")]:
        text = log.read_text(errors="replace")
        found += [f"{log.name}: a configured secret" for s in secrets if s and s in text]
        found += [f"{log.name}: {m[:12]}…" for m in TOKEN_RE.findall(text)]
    return found
