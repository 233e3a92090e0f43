"""The supervisor: owns the control worker process and the shared memory it talks through.

:class:`Supervisor` spawns ``python -m control_core.worker --prefix P`` (its own session, output to
``<data dir>/worker.log``), attaches the status block and the command channel, and then, on a thread
of its own at :data:`POLL_HZ`, beats the supervisor heartbeat (the worker trips the line when it stops
for ``--supervisor-timeout`` = :data:`WORKER_SUPERVISOR_TIMEOUT_S`), reads a status snapshot and
watches the worker: the process exiting, or its heartbeat not moving for :data:`HEARTBEAT_LOST_S`,
is a **lost worker** — it is killed if still there, the segments are unlinked (:func:`shm.cleanup`),
and subscribers get a :class:`WorkerLost` event. :meth:`restart` spawns a fresh worker; each start
bumps :attr:`generation` so the telemetry reader re-attaches to the new segments.

Crash recovery. The current worker's segment prefix is kept in ``WorkerConfig.segments_file`` (in the
data dir) while it runs. After a kill -9 of the service the worker zeroes its drives and exits but leaves
its telemetry ring (``control_core.runtime.worker``); the next start finds it with :meth:`left_behind`,
the telemetry reader stores what it holds, and :meth:`start` then unlinks it. Rings of other dead
supervisors (another line's service on this host) are left for their own service for
:data:`ORPHAN_RING_KEEP_S`, then removed.

Why a thread and not an asyncio task: the heartbeat must keep beating while the event loop is busy,
and nothing on this thread touches the database (subscribers are called on a separate dispatcher
thread), so a slow query can never look like a dead supervisor to the worker.

The worker is spawned *from this thread* with ``PR_SET_PDEATHSIG``: if the service dies without
shutting down (SIGKILL, crash), the kernel sends the worker SIGTERM and it zeroes the drives and
exits instead of running on unsupervised. (The signal follows the *thread* that forked, which is why
spawning happens here and not on a short-lived request thread.)

Threads: only this thread maps and closes the status block and the command channel; request threads
use the channel, and read the status block once a command is answered, under ``_chan_lock`` (closing
both takes the same lock, so no thread ever touches an unmapped segment).
"""

from __future__ import annotations

import contextlib
import ctypes
import datetime as dt
import logging
import os
import queue
import re
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Final, Literal

from control_core.errors import InterlockError, SharedMemoryError
from control_core.runtime.shm import (
    CommandChannel,
    CommandKind,
    CommandResult,
    StatusBlock,
    StatusSnapshot,
    cleanup,
    segment_names,
)
from control_core.runtime.shm import SegmentNames as SegmentNames

log = logging.getLogger(__name__)

POLL_HZ: Final = 20.0
HEARTBEAT_LOST_S: Final = 1.0
"""The worker's heartbeat not moving for this long (while this thread was watching) = worker lost."""
NOT_LOOKING_S: Final = 0.5
"""A look at the worker's heartbeat later than this after the one before restarts the frozen-heartbeat count: the
supervisor was not looking (the GIL, a suspended process), which is not the worker's fault."""
WORKER_SUPERVISOR_TIMEOUT_S: Final = 1.0
"""Passed as ``--supervisor-timeout``: the worker trips the line if our heartbeat stops this long."""
ATTACH_TIMEOUT_S: Final = 30.0
TERM_TIMEOUT_S: Final = 5.0
COMMAND_TIMEOUT_S: Final = 2.0
SIM_MAX_MISSES: Final = 250
"""On the simulator a late tick harms nothing (the simulated plant advances one tick per tick, however
late), so only a loop stalled for ~¼ s trips it; on hardware the worker's own strict default applies.
A loaded 2-core machine otherwise trips simulated runs on scheduling noise."""
PREFIX_RE: Final = re.compile(r"^r2r-(\d+)-\d+-[0-9a-f]+_(ring|status|cmd)$")
ORPHAN_RING_KEEP_S: Final = 600.0
"""A dead supervisor's telemetry ring is left this long for its own service to recover, then removed."""
SHM_DIR: Final = Path("/dev/shm")
PR_SET_PDEATHSIG: Final = 1


class WorkerUnavailableError(InterlockError):
    """No control worker is running (not started, lost, or restarting): the command cannot be sent."""


class WorkerStartError(InterlockError):
    """A worker process could not be started or did not publish its segments in time."""


@dataclass(frozen=True)
class StatusChanged:
    """The worker's status changed (state, trip, cause); ``snapshot`` is the new one."""

    generation: int
    snapshot: StatusSnapshot


@dataclass(frozen=True)
class WorkerLost:
    """The worker process died or stopped beating; its segments are already cleaned up."""

    generation: int
    pid: int | None
    reason: str
    exit_code: int | None
    at: dt.datetime
    last_status: StatusSnapshot | None
    removed_segments: tuple[str, ...]
    during_start: bool = False


SupervisorEvent = StatusChanged | WorkerLost
Subscriber = Callable[[SupervisorEvent], None]


@dataclass(frozen=True)
class WorkerConfig:
    """How to start the worker."""

    plant: Literal["sim", "quanser"] = "sim"
    pacing: Literal["realtime", "headless"] = "realtime"
    model: str | None = None
    log_path: Path | None = None
    python: str = sys.executable
    max_misses: int | None = None
    """``--max-misses`` (consecutive deadline misses that trip); None: the worker's default (5), or
    :data:`SIM_MAX_MISSES` on the simulator."""
    winder: str | None = None
    """``--winder`` JSON: the winder machine settings (``control_core.machine.WinderMachine``)."""
    segments_file: Path | None = None
    """Where the running worker's segment prefix is kept (module docstring: crash recovery)."""
    quanser_sdk: Literal["hil", "virtual"] = "hil"
    """``--sdk`` with plant quanser: the installed HIL SDK, or the virtual rig (``R2R_QUANSER_SDK``)."""
    io_map: str | None = None
    """``--io-map`` JSON with plant quanser: the safety I/O (``control_core.plant.quanser.io_map.IoMap``);
    None: the worker's default (none on a real card, the reference wiring on the virtual rig)."""
    quanser_config: str | None = None
    """``--quanser-config`` JSON with plant quanser: the card's configuration (``QuanserConfig`` fields)."""
    virtual_rig: str | None = None
    """``--virtual-rig`` JSON with the virtual rig: its hardware (``VirtualRigSpec``; ``R2R_VIRTUAL_RIG``)."""
    spin_us: float | None = None
    """``--spin-us``: the real-time pacing's spin before each deadline (``R2R_WORKER_SPIN_US``); None: the
    worker's default."""

    @property
    def simulated(self) -> bool:
        """The physics is simulated (the simulator, or the virtual rig): a late tick only delays it."""
        return self.plant == "sim" or self.quanser_sdk == "virtual"

    @property
    def plant_detail(self) -> str:
        """What drives the line, before a worker has said it itself."""
        if self.plant == "sim":
            return "simulator"
        return "QUANSER card, virtual rig" if self.quanser_sdk == "virtual" else "QUANSER card (Quanser HIL SDK)"

    def misses(self) -> int | None:
        return self.max_misses if self.max_misses is not None else (SIM_MAX_MISSES if self.simulated else None)


def _set_pdeathsig() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_orphan_segments(shm_dir: Path = SHM_DIR, *, keep_rings_s: float = ORPHAN_RING_KEEP_S) -> list[str]:
    """Unlink segments of supervisors that no longer exist (named ``r2r-<pid>-...``, pid dead); a telemetry
    ring younger than ``keep_rings_s`` is left for its own service to recover (module docstring)."""
    if not shm_dir.is_dir():
        return []
    now = time.time()
    orphans = []
    for p in shm_dir.iterdir():
        m = PREFIX_RE.match(p.name)
        if m is None or _pid_alive(int(m.group(1))):
            continue
        with contextlib.suppress(OSError):
            if m.group(2) == "ring" and now - p.stat().st_mtime < keep_rings_s:
                continue
        orphans.append(p.name)
    return cleanup(orphans)


def read_left_behind(segments_file: Path | None, shm_dir: Path = SHM_DIR) -> SegmentNames | None:
    """The segments of the worker a dead service left (its prefix in ``segments_file``), if its telemetry
    ring is still there and its supervisor is gone."""
    if segments_file is None:
        return None
    try:
        prefix = segments_file.read_text().strip()
    except OSError:
        return None
    names = segment_names(prefix) if prefix else None
    m = PREFIX_RE.match(names.ring) if names is not None else None
    if names is None or m is None or (int(m.group(1)) != os.getpid() and _pid_alive(int(m.group(1)))):
        return None
    return names if (shm_dir / names.ring).exists() else None


def _exit_reason(code: int | None) -> str:
    if code is None:
        return "stopped responding (heartbeat lost)"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


class Supervisor:
    """See the module docstring. ``start()`` once; ``restart()`` after a loss; ``shutdown()`` at exit."""

    def __init__(self, config: WorkerConfig) -> None:
        self.config = config
        self._proc: subprocess.Popen[bytes] | None = None
        self._names: SegmentNames | None = None
        self._status: StatusBlock | None = None
        self._chan: CommandChannel | None = None
        self._chan_lock = threading.Lock()
        self._generation = 0
        self._alive = False
        self._snapshot: StatusSnapshot | None = None
        self._snapshot_lock = threading.Lock()
        self._lost: WorkerLost | None = None
        self._requests: queue.Queue[tuple[Future[None], WorkerConfig | None]] = queue.Queue()
        self._events: queue.Queue[SupervisorEvent | None] = queue.Queue()
        self._subscribers: list[Subscriber] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._dispatcher: threading.Thread | None = None
        self._spawned = 0

    # --- what others read ------------------------------------------------------------------------
    @property
    def generation(self) -> int:
        """Bumped each time a worker has started and its segments are attachable."""
        return self._generation

    @property
    def alive(self) -> bool:
        return self._alive

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None and self._alive else None

    @property
    def segment_names(self) -> SegmentNames | None:
        """The current worker's segments (None while no worker is running)."""
        return self._names if self._alive else None

    @property
    def lost(self) -> WorkerLost | None:
        """Why the last worker was lost, until a new one runs."""
        return self._lost

    def status(self) -> StatusSnapshot | None:
        """The latest status snapshot (≤ 1/POLL_HZ old), None while no worker is running."""
        return self._snapshot if self._alive else None

    def subscribe(self, callback: Subscriber) -> None:
        """``callback(event)`` for every StatusChanged / WorkerLost, on the dispatcher thread, in order."""
        self._subscribers.append(callback)

    # --- lifecycle -------------------------------------------------------------------------------
    def left_behind(self) -> SegmentNames | None:
        """The segments a killed service's worker left (its telemetry ring), before :meth:`start`."""
        return read_left_behind(self.config.segments_file)

    def start(self) -> None:
        """Start the supervisor thread and the first worker. A worker that fails to start is reported
        as lost (the service keeps serving, degraded); it does not raise. Segments a killed service left
        are removed first (the telemetry reader has recovered its ring by then)."""
        if self._thread is not None:
            return
        left = self.left_behind()
        if left is not None:
            cleanup(left.all())
        remove_orphan_segments()
        self._dispatcher = threading.Thread(target=self._dispatch, name="r2r-supervisor-events", daemon=True)
        self._dispatcher.start()
        self._thread = threading.Thread(target=self._loop, name="r2r-supervisor", daemon=True)
        self._thread.start()
        with contextlib.suppress(WorkerStartError):
            self._request_spawn()

    def restart(self) -> None:
        """Start a fresh worker after a loss (blocking until it is attached); WorkerStartError if not."""
        if self._alive:
            return
        self._request_spawn()

    def configure(self, config: WorkerConfig) -> None:
        """The configuration the next worker is started with (at :meth:`start`, or a :meth:`restart`)."""
        self.config = config

    def respawn(self, config: WorkerConfig) -> None:
        """Replace the running worker by one started with ``config`` (blocking until it is attached): the old
        one is stopped cleanly (SIGTERM: it zeroes its drives and exits), no ``WorkerLost`` is reported, and
        the new one is the next generation. For a change of the card's settings while the line is idle (the
        caller checks). WorkerStartError if the new one does not start (it is then reported lost)."""
        self._request_spawn(config)

    def shutdown(self) -> None:
        """Stop watching, then SIGTERM the worker (SIGKILL after TERM_TIMEOUT_S) and unlink its segments."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(TERM_TIMEOUT_S + 5.0)
            self._thread = None
        self._events.put(None)
        if self._dispatcher is not None:
            self._dispatcher.join(10.0)
            self._dispatcher = None

    def command(self, kind: CommandKind, payload: dict[str, object] | None = None,
                timeout_s: float = COMMAND_TIMEOUT_S) -> CommandResult:
        """Send a command and wait for its acknowledgement. WorkerUnavailableError if no worker runs, or it is
        lost while we wait; TimeoutError if it does not answer within ``timeout_s``."""
        with self._chan_lock:
            if self._chan is None or not self._alive:
                raise WorkerUnavailableError(self._unavailable_text())
            command_id = self._chan.send(kind, payload)
        deadline = time.monotonic() + timeout_s
        pause_s = 0.0002
        while True:
            with self._chan_lock:
                if self._chan is None:
                    raise WorkerUnavailableError(f"{self._unavailable_text()} before answering {kind.name}")
                result = self._chan.result(command_id)
                if result is not None:
                    self._refresh_snapshot()  # the worker published the status the command left before answering
            if result is not None:
                return result
            if time.monotonic() > deadline:
                raise TimeoutError(f"control worker did not acknowledge {kind.name} within {timeout_s} s")
            time.sleep(pause_s)
            pause_s = min(2 * pause_s, 0.002)

    def _refresh_snapshot(self) -> None:
        """Read the status block now, under ``_chan_lock`` (a command's caller must see the state its answer
        left, not the poll's older one); a block that is unusable is the poll's to report."""
        if self._status is None or not self._alive:
            return
        with contextlib.suppress(SharedMemoryError):
            self._keep_snapshot(self._status.snapshot())

    def _keep_snapshot(self, snap: StatusSnapshot) -> None:
        """Keep ``snap`` unless a later copy of the same worker's block (a higher sequence word) is kept already:
        the poll and a command's caller both read the block."""
        with self._snapshot_lock:
            old = self._snapshot
            if old is None or snap.seq >= old.seq or snap.worker_pid != old.worker_pid:
                self._snapshot = snap

    def _unavailable_text(self) -> str:
        lost = self._lost
        if lost is not None:
            return f"control worker not running (pid {lost.pid} {lost.reason})"
        return "control worker not running"

    # --- the supervisor thread ------------------------------------------------------------------
    def _request_spawn(self, config: WorkerConfig | None = None) -> None:
        future: Future[None] = Future()
        self._requests.put((future, config))
        future.result(timeout=ATTACH_TIMEOUT_S + 2 * TERM_TIMEOUT_S + 5.0)

    def _loop(self) -> None:
        period = 1.0 / POLL_HZ
        last_iter = time.monotonic()
        last_hb, last_hb_change = -1, last_iter
        last_key: tuple[object, ...] | None = None
        while not self._stop.is_set():
            self._serve_requests()
            now = time.monotonic()
            if now - last_iter > NOT_LOOKING_S:  # we were not looking (GIL, suspend): do not blame the worker
                last_hb_change = now
            last_iter = now
            if self._alive and self._status is not None:
                try:
                    self._status.beat_supervisor()
                    snap = self._status.snapshot()
                except SharedMemoryError as exc:
                    self._on_lost(f"status block unusable ({exc})")
                    continue
                self._keep_snapshot(snap)
                if snap.worker_heartbeat != last_hb:
                    last_hb, last_hb_change = snap.worker_heartbeat, now
                code = self._proc.poll() if self._proc is not None else None
                if code is not None:
                    self._on_lost(_exit_reason(code), code)
                    last_key = None
                    continue
                if now - last_hb_change > HEARTBEAT_LOST_S:
                    self._on_lost(f"heartbeat stopped for {now - last_hb_change:.1f} s")
                    last_key = None
                    continue
                key = (self._generation, snap.state, snap.tripped, snap.first_out_code, snap.cause_text,
                       snap.recipe_id, snap.recipe_version)
                if key != last_key:
                    last_key = key
                    self._events.put(StatusChanged(self._generation, snap))
            else:
                last_hb, last_hb_change = -1, now
            self._stop.wait(max(0.0, period - (time.monotonic() - now)))
        self._terminate()

    def _serve_requests(self) -> None:
        while True:
            try:
                future, config = self._requests.get_nowait()
            except queue.Empty:
                return
            if not future.set_running_or_notify_cancel():
                continue
            try:
                if config is not None:  # a respawn with new settings: the old worker goes first
                    self.config = config
                    if self._alive:
                        self._terminate()
                if not self._alive:
                    self._spawn()
                future.set_result(None)
            except BaseException as exc:
                future.set_exception(exc)

    def _spawn(self) -> None:
        self._spawned += 1
        prefix = f"r2r-{os.getpid()}-{self._spawned}-{secrets.token_hex(3)}"
        names = segment_names(prefix)
        cfg = self.config
        args = [cfg.python, "-m", "control_core.worker", "--prefix", prefix, "--plant", cfg.plant,
                "--pacing", cfg.pacing, "--supervisor-timeout", str(WORKER_SUPERVISOR_TIMEOUT_S)]
        if cfg.model:
            args += ["--model", cfg.model]
        if cfg.misses() is not None:
            args += ["--max-misses", str(cfg.misses())]
        if cfg.spin_us is not None:
            args += ["--spin-us", f"{cfg.spin_us:g}"]
        if cfg.winder:
            args += ["--winder", cfg.winder]
        if cfg.plant == "quanser":
            args += ["--sdk", cfg.quanser_sdk] + (["--io-map", cfg.io_map] if cfg.io_map else []) \
                + (["--quanser-config", cfg.quanser_config] if cfg.quanser_config else []) \
                + (["--virtual-rig", cfg.virtual_rig] if cfg.virtual_rig and cfg.quanser_sdk == "virtual" else [])
        log_file = cfg.log_path.open("ab") if cfg.log_path is not None else subprocess.DEVNULL
        try:
            proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT,
                                    start_new_session=True, preexec_fn=_set_pdeathsig)
        except OSError as exc:
            self._record_start_failure(f"cannot start the control worker: {exc}", None)
            raise WorkerStartError(f"cannot start the control worker: {exc}") from exc
        finally:
            if log_file is not subprocess.DEVNULL:
                log_file.close()  # type: ignore[union-attr]
        deadline = time.monotonic() + ATTACH_TIMEOUT_S
        status = chan = None
        while True:
            code = proc.poll()
            if code is not None:
                cleanup(names.all())
                why = f"control worker {_exit_reason(code)} during start-up{self._log_hint()}"
                self._record_start_failure(why, proc.pid, code)
                raise WorkerStartError(why)
            try:
                status = status or StatusBlock.attach(names.status)
                chan = chan or CommandChannel.attach(names.commands)
                if status.snapshot().worker_pid == proc.pid:
                    break
            except SharedMemoryError:
                pass
            if time.monotonic() > deadline or self._stop.is_set():
                for seg in (status, chan):
                    if seg is not None:
                        seg.close()
                self._kill(proc)
                cleanup(names.all())
                why = f"control worker did not publish its shared memory within {ATTACH_TIMEOUT_S:.0f} s"
                self._record_start_failure(why, proc.pid)
                raise WorkerStartError(why)
            time.sleep(0.02)
        self._proc, self._names, self._status = proc, names, status
        with self._chan_lock:
            self._chan = chan
        self._snapshot, self._lost = status.snapshot(), None
        self._generation += 1
        self._alive = True
        self._keep_prefix(prefix)
        log.info("control worker pid %d started (generation %d, prefix %s)", proc.pid, self._generation, prefix)

    def _keep_prefix(self, prefix: str | None) -> None:
        path = self.config.segments_file
        if path is None:
            return
        try:
            if prefix is None:
                path.unlink(missing_ok=True)
            else:
                tmp = path.with_suffix(".tmp")
                tmp.write_text(prefix + "\n")
                tmp.chmod(0o600)
                tmp.replace(path)
        except OSError as exc:
            log.warning("cannot keep the worker's segment prefix in %s: %s", path, exc)

    def _log_hint(self) -> str:
        path = self.config.log_path
        if path is None or not path.exists():
            return ""
        tail = path.read_bytes()[-400:].decode("utf-8", "replace").strip().splitlines()
        return f": {tail[-1]}" if tail else ""

    def _record_start_failure(self, reason: str, pid: int | None, code: int | None = None) -> None:
        log.error("%s", reason)
        self._lost = WorkerLost(self._generation, pid, reason, code, dt.datetime.now(dt.UTC), None, (),
                                during_start=True)
        self._events.put(self._lost)

    def _on_lost(self, reason: str, code: int | None = None) -> None:
        proc = self._proc
        pid = proc.pid if proc is not None else None
        if proc is not None and proc.poll() is None:
            self._kill(proc)
            code = proc.returncode if code is None else code
        self._alive = False
        removed = self._detach()
        self._lost = WorkerLost(self._generation, pid, reason, code, dt.datetime.now(dt.UTC), self._snapshot,
                                tuple(removed))
        log.error("control worker pid %s lost: %s; removed segments %s", pid, reason, removed)
        self._events.put(self._lost)

    def _detach(self) -> list[str]:
        with self._chan_lock:
            if self._chan is not None:
                self._chan.close()
                self._chan = None
            if self._status is not None:
                self._status.close()
                self._status = None
        return cleanup(self._names.all()) if self._names is not None else []

    @staticmethod
    def _kill(proc: subprocess.Popen[bytes]) -> None:
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(TERM_TIMEOUT_S)

    def _terminate(self) -> None:
        """Clean shutdown: SIGTERM (the worker zeroes the drives and unlinks its segments), then SIGKILL."""
        proc, self._alive = self._proc, False
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.terminate()
            try:
                proc.wait(TERM_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                log.warning("control worker pid %d ignored SIGTERM for %.0f s: SIGKILL", proc.pid, TERM_TIMEOUT_S)
                self._kill(proc)
        removed = self._detach()
        self._keep_prefix(None)
        if removed:
            log.info("removed worker segments %s", removed)

    # --- the dispatcher thread ------------------------------------------------------------------
    def _dispatch(self) -> None:
        while True:
            event = self._events.get()
            if event is None:
                return
            for callback in list(self._subscribers):
                try:
                    callback(event)
                except Exception:
                    log.exception("supervisor subscriber %r failed on %s", callback, type(event).__name__)
