"""Service settings: one pydantic-settings class, read from ``R2R_*`` environment variables.

Built by the CLI (``r2r serve``) or a test and passed down to :func:`backend.app.create_app`;
nothing here runs at import time. Outside ``development`` an empty or well-known secret key is
refused, so a production service never signs tokens with a guessable key. In ``development`` with no
key set, :func:`resolve_secret_key` generates one once and keeps it in a 0600 file in the data dir,
so tokens survive a restart.
"""

from __future__ import annotations

import logging
import os
import secrets
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from backend.password_policy import MIN_PASSWORD_LEN, weakness

if TYPE_CHECKING:
    from control_core.machine import WinderMachine

log = logging.getLogger(__name__)

INSECURE_SECRETS = frozenset({"", "changethis", "changeme", "secret", "dev", "development", "r2r"})
"""Secret values refused outside development (the empty string is the default)."""

MIN_SECRET_LEN = 32
SECRET_FILE = "secret_key"


class Settings(BaseSettings):
    """Everything the service reads from its environment (prefix ``R2R_``)."""

    model_config = SettingsConfigDict(env_prefix="R2R_", extra="ignore", frozen=True)

    env: Literal["development", "production"] = "development"
    data_dir: Path = Field(Path("./data"), description="database, secret and bootstrap files live here")
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    db_url: str | None = Field(None, description="any SQLAlchemy URL; default sqlite:///<data_dir>/r2r.db")
    plant: Literal["sim", "quanser"] = "sim"
    worker_spin_us: float = Field(
        100.0, ge=0.0, le=1000.0, description="the 1 kHz worker sleeps until this long before each deadline and "
        "spins the rest (its --spin-us) [µs]: 100 keeps the tick lateness p99 under 100 µs (docs/BENCHMARKS.md); "
        "0 only sleeps, giving back the tenth of a core the spin takes, for a simulated line on a shared machine")
    quanser_sdk: Literal["hil", "virtual"] = Field(
        "hil", description="with plant quanser: the installed Quanser HIL SDK (hil) or the virtual rig (virtual: the "
        "real adapter on a virtual card with the plant simulator behind it; docs/COMMISSIONING.md)")
    virtual_rig: str | None = Field(
        None, description="with the virtual rig: its hardware as JSON (control_core.plant.quanser.virtual_rig."
        "VirtualRigSpec: encoder_sign_u/r, drive_sign_u/r, drive_volts_per_n_m, amp_n_per_v, amp_zero_v, "
        "amp_span_error, amp_rail_v; its wiring is the io_map machine setting); unset: its defaults")

    secret_key: SecretStr = SecretStr("")
    admin_password: SecretStr | None = None
    token_ttl_s: int = Field(3600, ge=60, le=30 * 86400, description="bearer token lifetime [s]")
    session_ttl_s: int = Field(8 * 3600, ge=60, le=30 * 86400, description="browser session lifetime [s]")
    cookie_secure: bool = Field(False, description="mark session cookies Secure (needs HTTPS; docker-compose.yml "
                                "sets it behind its TLS proxy)")
    forwarded_allow_ips: str = Field("127.0.0.1", max_length=1000, description="addresses (or networks) whose "
                                     "X-Forwarded-For/-Proto are believed: the TLS proxy's only (comma-separated; "
                                     "uvicorn forwarded_allow_ips)")

    idempotency_ttl_s: float = Field(24 * 3600.0, ge=60.0, le=30 * 86400.0,
                                     description="how long an Idempotency-Key's first answer is kept [s]")

    login_rate_limit: int = Field(5, ge=1, le=1000, description="failed logins allowed per window")
    login_rate_window_s: float = Field(60.0, gt=0, le=86400)
    login_rate_limit_user: int = Field(20, ge=1, le=100_000, description="failed logins per window for one "
                                       "username, from any address, before each further attempt for it is delayed "
                                       "(never refused: nobody can lock a user out)")
    login_user_delay_s: float = Field(2.0, ge=0.0, le=60.0, description="the delay of a login past "
                                      "R2R_LOGIN_RATE_LIMIT_USER [s]")
    login_rate_limit_address: int = Field(50, ge=1, le=100_000, description="failed logins allowed per window from "
                                          "one client address, for any username")

    max_body_bytes: int = Field(1_048_576, ge=1024, le=64 * 1024 * 1024,
                                description="largest request body [bytes]; larger ones are a 413 before parsing (a "
                                "route may declare its own, e.g. the model upload)")
    body_timeout_s: float = Field(10.0, ge=0.5, le=600.0, description="a request body must arrive within this long "
                                  "of its first byte [s]; slower is 408 (slow-loris bodies)")
    header_timeout_s: float = Field(10.0, ge=0.5, le=600.0, description="a connection's request line and headers "
                                    "must arrive within this long of connecting (or of its previous response) [s]; "
                                    "else it is closed (slow-loris headers)")
    keep_alive_timeout_s: float = Field(5.0, ge=1.0, le=300.0, description="idle keep-alive HTTP connections are "
                                        "closed after this long [s] (uvicorn timeout_keep_alive)")
    http_max_connections: int = Field(200, ge=1, le=100_000, description="concurrent HTTP connections and tasks; "
                                      "beyond it uvicorn answers 503 (uvicorn limit_concurrency)")
    http_max_connections_per_address: int = Field(32, ge=1, le=100_000, description="TCP connections one client "
                                                  "address may hold at once; one more is closed (the trusted proxy's "
                                                  "addresses are not capped: R2R_FORWARDED_ALLOW_IPS)")
    http_max_requests_per_address: int = Field(16, ge=1, le=100_000, description="requests of one client address "
                                               "in progress at once (after the proxy: the real client); one more "
                                               "is a 503 with Retry-After")
    anon_rate_limit: int = Field(120, ge=1, le=1_000_000, description="answers an address may get per "
                                 "R2R_ANON_RATE_WINDOW_S that were refused for want of credentials (401) or "
                                 "matched no route (404/405); past it, its requests without credentials are 429")
    anon_rate_window_s: float = Field(60.0, gt=0, le=86400)
    ws_max_clients: int = Field(50, ge=1, le=10_000, description="authenticated live-stream WebSocket connections "
                                "at once; one more is closed with 1013 and the reason")
    ws_max_clients_per_address: int = Field(8, ge=1, le=10_000, description="authenticated live-stream and twin "
                                            "WebSockets of one client address at once (1013 beyond)")
    ws_max_pending_per_address: int = Field(4, ge=1, le=10_000, description="WebSockets of one client address "
                                            "not authenticated yet (each has 5 s to do so; 1013 beyond)")
    cors_allowed_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Origins allowed cross-origin REST calls (comma-separated); empty = CORS "
        "closed, the default")

    csv_max_samples: int = Field(3_600_000, ge=1000, le=10**10, description="largest CSV export (samples: 1 h at "
                                 "1 kHz) below the engineer role; a longer window is refused (403)")
    job_workers: int = Field(1, ge=1, le=2, description="engineering jobs run at once, each in its own process")
    job_nice: int = Field(10, ge=0, le=19, description="nice value of a job process (the 1 kHz worker keeps 0)")
    job_cancel_grace_s: float = Field(1.0, ge=0.1, le=10.0,
                                      description="a cancelled job that has not stopped by then is terminated [s]")
    train_min_run_s: float = Field(2.0, ge=0.5, le=3600.0,
                                   description="shortest running time of a recorded run a training job accepts [s]")
    train_max_rows: int = Field(3_000_000, ge=10_000, le=20_000_000,
                                description="most 1 kHz rows (recorded + synthetic) one training job may use")
    line_id: str = Field("line-1", pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$",
                         description="this line's id: its runs, telemetry, alarms, jobs, machine settings and audit "
                         "rows carry it, so lines can share a database (docs/API.md, Lines and the site)")
    public_url: str | None = Field(None, pattern=r"^https?://[^\s]{1,380}$",
                                   description="where operators reach this line's HMI, as the site view shows it "
                                   "(GET /api/v1/site/lines hmi_url); default http://<host>:<port>/")
    retention_raw_days: float = Field(30.0, ge=0, le=36500, description="raw 1 kHz blocks kept this long [days]; "
                                      "0 = no age limit")
    retention_100ms_days: float = Field(90.0, ge=0, le=36500, description="100 ms tier kept this long [days]")
    retention_1s_days: float = Field(365.0, ge=0, le=36500, description="1 s tier kept this long [days]")
    retention_1min_days: float = Field(0.0, ge=0, le=36500, description="1 min tier kept this long [days]; "
                                       "0 = forever")
    retention_raw_mb: float = Field(0.0, ge=0, le=1e8, description="raw blocks: oldest deleted above this "
                                    "size [MB]; 0 = no size limit")
    retention_100ms_mb: float = Field(0.0, ge=0, le=1e8, description="100 ms tier size limit [MB]; 0 = none")
    retention_1s_mb: float = Field(0.0, ge=0, le=1e8, description="1 s tier size limit [MB]; 0 = none")
    retention_1min_mb: float = Field(0.0, ge=0, le=1e8, description="1 min tier size limit [MB]; 0 = none")
    audit_anonymous_days: float = Field(30.0, ge=0, le=36500, description="audit rows of refused anonymous "
                                        "requests (401s, failed logins) kept this long [days]; 0 = forever")
    audit_retention_days: float = Field(0.0, ge=0, le=36500, description="every audit row kept this long [days]; "
                                        "0 = forever")
    audit_max_rows: int = Field(0, ge=0, le=10**10, description="audit rows kept at most (the oldest go first); "
                                "0 = no limit")
    retention_interval_s: float = Field(600.0, ge=1, le=86400, description="how often retention runs [s]")
    disk_budget_mb: float = Field(50_000.0, ge=1, le=1e8, description="the database's disk budget [MB]")
    disk_alarm_pct: float = Field(90.0, gt=0, le=100, description="alarm disk_budget when the database "
                                  "reaches this share of the budget [%]")

    ws_allowed_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="extra Origins allowed on the WebSocket (comma-separated)")

    opcua_enabled: bool = Field(True, description="start the OPC UA server with the service (docs/OPCUA.md)")
    opcua_host: str | None = Field(None, description="address the OPC UA server binds; default R2R_HOST")
    opcua_port: int = Field(4840, ge=0, le=65535, description="OPC UA port; 0 = any free port")
    opcua_port_busy: Literal["fail", "any"] = Field(
        "fail", description="when R2R_OPCUA_PORT is taken: fail (the service does not start) or take any free port")
    opcua_allow_none_security: bool = Field(
        False, description="also offer the unsigned, unencrypted endpoint (security policy None)")
    opcua_allow_anonymous: bool = Field(False, description="let anonymous OPC UA clients browse and read (never "
                                                           "call methods)")
    opcua_update_hz: float = Field(20.0, ge=10.0, le=50.0, description="rate of the OPC UA live-value updates [Hz]")
    opcua_max_clients: int = Field(20, ge=1, le=1000, description="OPC UA connections accepted at once")
    # MQTT Sparkplug B (docs/MQTT.md): off unless R2R_MQTT_URL is set
    mqtt_url: str | None = Field(None, max_length=500, description="the MQTT broker, mqtt://host[:port] (1883) or "
                                 "mqtts://host[:port] (TLS, 8883); set, the line is a Sparkplug B edge node there")
    mqtt_username: str | None = Field(None, max_length=200, description="MQTT user name (with R2R_MQTT_PASSWORD)")
    mqtt_password: SecretStr | None = Field(None, description="MQTT password (write-only: never shown or logged)")
    mqtt_ca_file: Path | None = Field(None, description="mqtts: the CA certificate(s) the broker's certificate must "
                                      "chain to (PEM); default the system's trusted CAs")
    mqtt_cert_file: Path | None = Field(None, description="mqtts: this client's certificate (PEM), for brokers that "
                                        "want one")
    mqtt_key_file: Path | None = Field(None, description="mqtts: the private key of R2R_MQTT_CERT_FILE (PEM)")
    mqtt_tls_insecure: bool = Field(False, description="mqtts: do not check that the broker's certificate names its "
                                    "host (the chain is still checked); for test brokers only")
    mqtt_keepalive_s: int = Field(10, ge=2, le=600, description="MQTT keep-alive [s]: the broker publishes the "
                                  "node's death certificate within 1.5 × this of losing the service")
    sparkplug_group: str = Field("r2r", pattern=r"^[^+/#]{1,64}$", description="the Sparkplug group id (no + / #)")
    sparkplug_rate_hz: float = Field(10.0, ge=0.1, le=50.0, description="how often changed values are reported "
                                     "(DDATA, report by exception) [Hz]")
    # alarms (docs/ALARMS.md)
    alarm_shelve_max_minutes: int = Field(480, ge=1, le=7 * 24 * 60,
                                          description="longest an operator may shelve an alarm [min]")
    alarm_on_delay_s: float = Field(0.5, ge=0.001, le=60.0, description="a recipe limit must be exceeded this long "
                                    "before its alarm is raised [s]")
    alarm_off_delay_s: float = Field(1.0, ge=0.001, le=600.0, description="a limit alarm clears after the signal "
                                     "has been back inside limit ∓ deadband this long [s]")
    alarm_deadband_pct: float = Field(5.0, ge=0.0, le=50.0, description="return-to-normal deadband, % of the limit")
    alarm_prewarning_fraction: float = Field(0.5, gt=0.0, lt=1.0, description="monitor pre-warning: mean |residual| "
                                             "over its band above this fraction")
    alarm_prewarning_window_s: float = Field(0.2, ge=0.001, le=10.0, description="… averaged over this long [s]")
    alarm_roll_warning_s: float = Field(60.0, ge=1.0, le=3600.0, description="roll near core / full: warn this long "
                                        "before, at the current line speed [s]")
    alarm_recorder_backlog_s: float = Field(2.0, ge=0.1, le=60.0, description="recorder this far behind the ring "
                                            "raises recorder_backlog [s]")
    alarm_disk_free_min_mb: float = Field(500.0, ge=0.0, le=1e9, description="free space where the database lives "
                                          "below this raises disk_space_low [MB]")
    alarm_deadline_burst_misses: int = Field(50, ge=1, le=1000, description="deadline misses within one second "
                                             "that raise deadline_burst")
    alarm_first_out_window_s: float = Field(5.0, ge=0.0, le=600.0, description="alarms raised this soon after an "
                                            "active one follow it as first-out [s]")
    alarm_flood_group_after: int = Field(3, ge=0, le=1000, description="an alarm following a first-out that already "
                                         "has this many followers is grouped under it, not announced on its own")
    # notification (docs/ALARMS.md "Notification"); channels and rules are kept in the database
    notify_enabled: bool = Field(True, description="send the notifications the rules ask for")
    notify_queue: int = Field(1000, ge=10, le=100_000, description="alarm events waiting for the notifier, and "
                              "messages waiting per channel kind, before more are dropped (counted)")
    notify_retries: int = Field(5, ge=0, le=20, description="attempts after the first before a message goes to the "
                                "dead-letter list")
    notify_backoff_s: float = Field(2.0, ge=0.01, le=3600.0, description="wait before the first retry; each next "
                                    "retry waits twice as long [s]")
    notify_timeout_s: float = Field(10.0, ge=0.5, le=120.0, description="connect and send timeout of one attempt [s]")
    notify_poll_s: float = Field(1.0, ge=0.05, le=60.0, description="how often escalations and retries are checked [s]")
    notify_timezone: str = Field("UTC", max_length=64, description="IANA time zone of the rules' shift calendars, "
                                 "e.g. Europe/Berlin")
    stream_event_lag_s: float = Field(10.0, ge=0.5, le=600.0, description="a stream client that leaves an event "
                                      "unread this long is closed as too slow [s]")
    stream_event_queue_messages: int = Field(10_000, ge=10, le=1_000_000, description="… or that has this many "
                                             "events waiting")
    stream_frame_queue: int = Field(64, ge=2, le=10_000, description="display frames that may wait per stream "
                                    "client before the oldest is dropped (64 ≈ 2.6 s at 25 Hz)")

    winder: str | None = Field(None, description="winder machine settings as JSON (control_core.machine.WinderMachine: "
                               "estop_category, jerk_limit_m_s3, stop_decel_m_s2, estop_decel_m_s2, jog_speed_max_m_s, "
                               "jog_accel_m_s2, jog_tension_n, jog_torque_limit_n_m, deadman_timeout_s, "
                               "thread_speed_m_s, thread_tension_n, radius_mismatch_pct, buildup_rate_n_s, "
                               "buildup_timeout_s); unset: the defaults")
    twin_enabled: bool = Field(True, description="start the viser 3D twin with the service (r2r serve --no-twin)")
    twin_port: int = Field(8080, ge=0, le=65535, description="first loopback port the twin (viser) tries; it moves "
                           "to the next free one. Browsers never reach it directly: the service proxies it under "
                           "/twin/ (GET /api/v1/health: twin.url); 0 = any free port")
    twin_update_hz: float = Field(25.0, ge=1.0, le=30.0, description="twin scene updates per second [Hz]")
    twin_tension_scale_n: float = Field(2.0, gt=0.0, le=50.0,
                                        description="top of the twin's yarn colour scale [N]")

    @field_validator("ws_allowed_origins", "cors_allowed_origins", mode="before")
    @classmethod
    def _split_origins(cls, v: object) -> object:
        if isinstance(v, str):
            return [o.strip().rstrip("/") for o in v.split(",") if o.strip()]
        return v

    @field_validator("notify_timezone")
    @classmethod
    def _zone_known(cls, v: str) -> str:
        import zoneinfo

        try:
            zoneinfo.ZoneInfo(v)
        except (zoneinfo.ZoneInfoNotFoundError, ValueError) as exc:
            raise ValueError(f"R2R_NOTIFY_TIMEZONE={v!r} is not an IANA time zone (e.g. UTC, Europe/Berlin)") from exc
        return v

    @field_validator("mqtt_url")
    @classmethod
    def _mqtt_url_valid(cls, v: str | None) -> str | None:
        """``mqtt://host[:port]`` or ``mqtts://…``; credentials in the URL are refused (the message never
        repeats the URL: it could hold a password)."""
        if not v:
            return None
        from urllib.parse import urlsplit

        try:
            url = urlsplit(v)
            port = url.port
        except ValueError:
            raise ValueError("R2R_MQTT_URL is not a URL mqtt://host[:port] (port 1–65535)") from None
        if url.scheme not in ("mqtt", "mqtts"):
            raise ValueError("R2R_MQTT_URL: the scheme must be mqtt:// or mqtts://")
        if url.username is not None or url.password is not None:
            raise ValueError("R2R_MQTT_URL must not carry credentials: set R2R_MQTT_USERNAME and R2R_MQTT_PASSWORD")
        if not url.hostname or url.path not in ("", "/") or url.query or url.fragment or port == 0:
            raise ValueError("R2R_MQTT_URL: expected mqtt://host[:port] or mqtts://host[:port], nothing else")
        return v

    @field_validator("winder")
    @classmethod
    def _winder_valid(cls, v: str | None) -> str | None:
        if v is not None:
            from control_core.errors import ConfigError
            from control_core.machine import WinderMachine

            try:
                WinderMachine.from_json(v)
            except ConfigError as exc:
                raise ValueError(f"R2R_WINDER: {exc}") from exc
        return v

    @field_validator("virtual_rig")
    @classmethod
    def _virtual_rig_valid(cls, v: str | None) -> str | None:
        if v is not None:
            from control_core.errors import ConfigError
            from control_core.plant.quanser.virtual_rig import VirtualRigSpec

            try:
                VirtualRigSpec.from_json(v)
            except ConfigError as exc:
                raise ValueError(f"R2R_VIRTUAL_RIG: {exc}") from exc
        return v

    def winder_machine(self) -> WinderMachine:
        """The winder machine settings in force (``R2R_WINDER``, else the defaults)."""
        from control_core.machine import WinderMachine

        return WinderMachine.from_json(self.winder) if self.winder else WinderMachine()

    @model_validator(mode="after")
    def _refuse_unsafe_secrets(self) -> Settings:
        if self.admin_password is not None and self.admin_password.get_secret_value():
            problem = weakness(self.admin_password.get_secret_value(), "admin")
            if problem is not None:  # in development too: it is the first admin's password on any install
                raise ValueError(f"R2R_ADMIN_PASSWORD {problem} (at least {MIN_PASSWORD_LEN} characters, not a "
                                 f"common password): refused with R2R_ENV={self.env}")
        if self.env == "development":
            return self
        key = self.secret_key.get_secret_value()
        if key.strip().lower() in INSECURE_SECRETS or len(key) < MIN_SECRET_LEN:
            raise ValueError(
                f"R2R_SECRET_KEY is {'not set' if not key else 'a default or too short value'}: with "
                f"R2R_ENV={self.env} it must be a random value of at least {MIN_SECRET_LEN} characters, "
                "e.g. from: python -c 'import secrets; print(secrets.token_urlsafe(32))'")
        return self

    @property
    def models_dir(self) -> Path:
        """Where registered monitor model files live (generated names only)."""
        return self.data_dir / "models"

    @property
    def database_url(self) -> str:
        """The configured URL, or the SQLite file in the data dir."""
        if self.db_url:
            return self.db_url
        return f"sqlite:///{self.data_dir.resolve() / 'r2r.db'}"


def write_private_file(path: Path, text: str) -> None:
    """Create ``path`` with mode 0600 (never world- or group-readable, even briefly)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)


def resolve_secret_key(settings: Settings) -> str:
    """The token-signing key: the configured one, or (development only) a generated one kept in
    ``<data_dir>/secret_key`` (mode 0600) and reused on every later start."""
    key = settings.secret_key.get_secret_value()
    if key:
        if settings.env == "development" and len(key) < MIN_SECRET_LEN:
            log.warning("R2R_SECRET_KEY is shorter than %d characters; refused outside development",
                        MIN_SECRET_LEN)
        return key
    path = settings.data_dir / SECRET_FILE
    if path.exists():
        stored = path.read_text().strip()
        if stored:
            return stored
        path.unlink()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    key = secrets.token_urlsafe(48)
    write_private_file(path, key + "\n")
    log.info("generated a development secret key in %s", path)
    return key
