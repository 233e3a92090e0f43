"""``r2r serve --plant quanser`` with ``R2R_QUANSER_SDK=virtual``: the service, the real worker, the real
QUANSER adapter and its safety I/O closed-loop on the virtual rig, over real HTTP."""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
from worker_helpers import Server, adopt_card_settings, wait_for


def test_paper_fig9_runs_on_the_virtual_rig_with_sane_tension(tmp_path: Path) -> None:
    s = Server(tmp_path / "data", env={"R2R_QUANSER_SDK": "virtual", "R2R_TWIN_ENABLED": "false"}, plant="quanser")
    try:
        health = s.wait_ready()
        assert health["plant"] == "quanser"
        assert health["plant_detail"] == "qpid_e #0 (virtual card: the plant simulator behind the HIL API)"
        log = (s.data_dir / "worker.log").read_text()
        assert "card watchdog armed" in log and "drops the drive enables" in log
        assert "safety I/O: every signal of the I/O map is wired" in log
        adopt_card_settings(s)

        # the direction checks are test_commissioning_serve's subject: here an audited waiver lets the run start
        r = s.client.put("/api/v1/machine-settings/commissioning-waiver", headers=s.headers, timeout=120,
                         json={"encoder_direction": True, "note": "the virtual rig's reference wiring"})
        assert r.status_code == 200, r.text
        r = s.post("/api/v1/line/start", {"recipe": "paper-fig9"})
        assert r.status_code == 202, r.text
        run_id = r.json()["run_id"]
        s.wait_line("running", 10.0)
        # the second segment (0.5 N from 5 s, a 0.5 s ramp) settled: 6.5–9.5 s of the run
        body = wait_for("9.5 s of the run recorded", lambda: _raw_if(s, run_id, 9.5), 60.0, 0.5)
        t = np.asarray(body["t_s"], dtype=float)
        t -= t[0]
        window = (t >= 6.5) & (t < 9.5)
        ref = np.asarray(body["tension_ref_n"], dtype=float)[window]
        est = np.asarray(body["tension_est_n"], dtype=float)[window]
        meas = np.asarray(body["tension_meas_n"], dtype=float)[window]
        assert window.sum() >= 2900 and np.all(ref == 0.5)
        assert np.max(np.abs(est - ref)) < 0.05  # the filtered tension the controller holds
        assert abs(float(np.mean(meas)) - 0.5) < 0.01  # the load cell through amplifier, ADC and adapter
        line = s.line()
        assert line["state"] == "running" and line["plant"] == "quanser"
        assert s.post("/api/v1/line/stop", {}).status_code in (200, 202)
        s.wait_line("idle", 30.0)
    finally:
        assert s.stop() in (0, -signal.SIGTERM), s.output()


def _raw_if(s: Server, run_id: int, seconds: float) -> dict[str, list[float]] | None:
    r = s.get(f"/api/v1/runs/{run_id}/telemetry", params={"resolution": "raw", "max_points": 20_000})
    if r.status_code != 200:
        return None
    body: dict[str, list[float]] = r.json()
    t = body.get("t_s") or []
    return body if t and t[-1] - t[0] >= seconds else None
