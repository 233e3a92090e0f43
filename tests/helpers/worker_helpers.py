"""A real ``r2r serve`` (real worker process, real SQLite file) driven over real HTTP, for the worker
integration tests (a unique module name: ``conftest`` is taken several times)."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import canary
import db_template
import httpx

REPO = Path(__file__).resolve().parents[2]
ADMIN_PW = canary.secret("worker-admin-password")
T = TypeVar("T")
DB_URL_FACTORY: Callable[..., str] | None = None
"""Set by conftest when the tests run on PostgreSQL: a fresh database URL for each new data dir."""
_DB_URLS: dict[Path, str] = {}


def r2r_command() -> list[str]:
    exe = Path(sys.executable).with_name("r2r")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "backend.cli"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def wait_for(what: str, fn: Callable[[], T | None], deadline_s: float, every_s: float = 0.05) -> T:
    """Poll ``fn`` until it returns something truthy; AssertionError naming ``what`` after the deadline."""
    deadline = time.monotonic() + deadline_s
    last: T | None = None
    while time.monotonic() < deadline:
        last = fn()
        if last:
            return last
        time.sleep(every_s)
    raise AssertionError(f"{what}: not within {deadline_s} s (last: {last!r})")


TEST_HOST_CARD: dict[str, Any] = {"watchdog_timeout_s": 1.0}
"""The card settings of a virtual rig under test (:func:`adopt_card_settings`): its watchdog at the longest the card
allows. On a shared two-core test host the worker may not get SCHED_FIFO (a container without CAP_SYS_NICE), and
a stall past the default 0.1 s trips the line (plant_io) in the middle of a test about something else (the CI
of stop 30: the HMI's output force refused, the line tripped). The stall itself is tested on purpose, with its
own timeout, in tests/control_core/runtime/test_virtual_rig_worker.py."""


def adopt_card_settings(s: Server, fix: dict[str, Any] | None = None) -> dict[str, Any]:
    """A new version of the card's settings — :data:`TEST_HOST_CARD` and ``fix`` (a commissioning check's) — over
    PUT /machine-settings/quanser; the idle worker restarts with it within the request."""
    r = s.client.put("/api/v1/machine-settings/quanser", headers=s.headers, timeout=120,
                     json={"quanser": TEST_HOST_CARD | (fix or {}), "note": "a test host is not a real-time host"})
    assert r.status_code == 200, r.text
    out: dict[str, Any] = r.json()
    return out


class Server:
    """``r2r serve`` on a free port in its own session; ``stop()`` is SIGTERM, ``crash()`` SIGKILL.

    Its OPC UA server is off unless ``opcua=True`` (building the address space and importing asyncua cost
    ~4 s of CPU at each start; tests/backend/opcua and the commissioning tests ask for it); then it listens
    on any free port (``R2R_OPCUA_PORT=0``; health says which). ``env`` adds or overrides ``R2R_*``
    settings; ``db_url`` is the database (default: the data dir's SQLite file, or — on PostgreSQL test runs —
    one database per data dir); ``plant`` is ``--plant``. A new data dir's database starts as a migrated copy
    (``db_template``); ``migrated=False``: the service migrates it from nothing, as on a site's first start.
    Its worker paces by sleeping only (``R2R_WORKER_SPIN_US=0``): the default 100 µs spin costs a tenth of a
    core per live service, and no test of a service measures the tick's lateness."""

    def __init__(self, data_dir: Path, env: dict[str, str] | None = None, db_url: str | None = None,
                 plant: str = "sim", migrated: bool = True, opcua: bool = False) -> None:
        self.data_dir, self.port = data_dir, free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.db = data_dir / "r2r.db"
        if db_url is None and DB_URL_FACTORY is not None:  # one database per data dir, as a site would have
            db_url = _DB_URLS.get(data_dir) or _DB_URLS.setdefault(data_dir, DB_URL_FACTORY(migrated=migrated))
        if db_url is None and migrated and not self.db.exists():  # a new data dir: its database pre-migrated
            db_template.migrated_sqlite(self.db)
        db_url = db_url or f"sqlite:///{self.db}"
        self.db_url = db_url
        environ = {k: v for k, v in os.environ.items() if not k.startswith("R2R_")}
        environ.update({"R2R_DATA_DIR": str(data_dir), "R2R_ADMIN_PASSWORD": ADMIN_PW, "R2R_OPCUA_PORT": "0",
                        "R2R_OPCUA_ENABLED": str(opcua).lower(), "R2R_WORKER_SPIN_US": "0"} | (env or {}))
        data_dir.mkdir(parents=True, exist_ok=True)
        self.log = (data_dir.parent / f"serve-{self.port}.log").open("w")
        self.proc = subprocess.Popen([*r2r_command(), "serve", "--plant", plant, "--port", str(self.port),
                                      "--db", db_url], cwd=REPO, env=environ, stdout=self.log,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        self.client = httpx.Client(base_url=self.base, timeout=15.0)
        self.headers: dict[str, str] = {}

    def wait_ready(self, deadline_s: float = 60.0) -> dict[str, Any]:
        """Healthy with a live worker; logs in as admin."""
        def ready() -> dict[str, Any] | None:
            if self.proc.poll() is not None:
                raise AssertionError(f"r2r serve exited with {self.proc.returncode}: {self.output()}")
            try:
                r = self.client.get("/api/v1/health")
            except httpx.TransportError:
                return None
            body: dict[str, Any] = r.json()
            return body if r.status_code == 200 and body["worker"]["alive"] else None

        health = wait_for("r2r serve healthy with a live worker", ready, deadline_s, 0.1)
        tok = self.client.post("/api/v1/auth/token", data={"username": "admin", "password": ADMIN_PW})
        assert tok.status_code == 200, tok.text
        self.headers = {"Authorization": f"Bearer {tok.json()['access_token']}"}
        return health

    def get(self, path: str, **kw: Any) -> httpx.Response:
        return self.client.get(path, headers=self.headers, **kw)

    def post(self, path: str, json: Any = None) -> httpx.Response:
        return self.client.post(path, json=json, headers=self.headers)

    def line(self) -> dict[str, Any]:
        r = self.get("/api/v1/line")
        assert r.status_code == 200, f"GET /api/v1/line: {r.status_code} {r.text}"
        body: dict[str, Any] = r.json()
        return body

    def health(self) -> dict[str, Any]:
        body: dict[str, Any] = self.client.get("/api/v1/health").json()
        return body

    def run(self, run_id: int) -> dict[str, Any]:
        body: dict[str, Any] = self.get(f"/api/v1/runs/{run_id}").json()
        return body

    def wait_line(self, state: str, deadline_s: float, *, tripped_by: str | None = None) -> dict[str, Any]:
        """Poll GET /line until ``state`` (and, with ``tripped_by``, that trip kind recorded)."""
        seen: list[dict[str, Any]] = []

        def reached() -> dict[str, Any] | None:
            line = self.line()
            seen[:] = [line]
            if line["state"] != state:
                return None
            if tripped_by is not None and (line["trip"] or {}).get("kind") != tripped_by:
                return None
            return line

        try:
            return wait_for(f"line state {state}" + (f" by {tripped_by}" if tripped_by else ""), reached, deadline_s)
        except AssertionError as exc:  # say where the line was instead
            last = seen[0] if seen else {}
            raise AssertionError(f"{exc}; the line: state {last.get('state')!r}, trip {last.get('trip')!r}, "
                                 f"detail {last.get('detail')!r}") from None

    def wait_run(self, run_id: int, state: str, deadline_s: float, *, summary: bool = True) -> dict[str, Any]:
        def done() -> dict[str, Any] | None:
            r = self.run(run_id)
            return r if r["state"] == state and (r["summary"] is not None or not summary) else None

        return wait_for(f"run {run_id} {state}", done, deadline_s)

    def output(self) -> str:
        if not self.log.closed:
            self.log.flush()
        return Path(self.log.name).read_text()[-3000:]

    def shm_segments(self) -> list[str]:
        """This server's shared-memory segments in /dev/shm (named r2r-<server pid>-...)."""
        return sorted(p.name for p in Path("/dev/shm").glob(f"r2r-{self.proc.pid}-*"))

    def stop(self) -> int:
        """SIGTERM, as systemd or docker would; then the secrets canary reads its logs and database."""
        self.client.close()
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)
        self.log.close()
        self.check_secrets()
        return self.proc.returncode

    def crash(self) -> None:
        """SIGKILL of the service (not of its worker, which lives in a session of its own)."""
        self.client.close()
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=5)
        self.log.close()
        self.check_secrets()

    def check_secrets(self) -> None:
        """tests/helpers/canary.py: no secret in this server's log files or database."""
        canary.scan_logs([Path(self.log.name), *self.data_dir.rglob("*.log")])
        canary.scan_database(self.db_url)
        canary.assert_clean(f"r2r serve on port {self.port}")


def short_recipe(name: str, duration_s: float = 3.0, speed_m_s: float = 0.3) -> dict[str, Any]:
    """A one-segment recipe: ``duration_s`` at 1 N and ``speed_m_s``."""
    from control_core.recipe import builtin_recipe

    body = builtin_recipe("paper-fig8").model_dump(mode="json")
    body["name"] = name
    body["description"] = f"{duration_s} s test run"
    body["profile"] = [{"duration_s": duration_s, "tension_n": 1.0, "line_speed_m_s": speed_m_s, "ramp_s": 1.0,
                        "rewind_taper_pct": 0.0}]
    return body


@contextlib.contextmanager
def serving(data_dir: Path, env: dict[str, str] | None = None) -> Iterator[Server]:
    """A ready ``r2r serve`` on ``data_dir`` for a test module; stopped with SIGTERM at the end, which
    must be a clean exit (the service's output is the message otherwise)."""
    s = Server(data_dir, env=env)
    try:
        s.wait_ready()
        yield s
    finally:
        code = s.stop()
        assert code in (0, -signal.SIGTERM), s.output()
