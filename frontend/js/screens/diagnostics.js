// Diagnostics: the worker's tick timing and lateness (live trend and the status block's
// percentiles), the real-time set-up, heartbeats, recorder lag, database size, versions, stream.

import { get } from "../api.js";
import { LiveTrend } from "../charts.js";
import { fmt, h, replace } from "../dom.js";
import { store } from "../store.js";

const REFRESH_MS = 5000;

/** Prometheus text → {name{labels}: value}. */
export function parseMetrics(text) {
  const out = {};
  for (const line of text.split("\n")) {
    if (!line || line.startsWith("#")) continue;
    const i = line.lastIndexOf(" ");
    out[line.slice(0, i)] = Number(line.slice(i + 1));
  }
  return out;
}

function dl(testid, rows) {
  return h("dl.values", { testid }, rows.flatMap(([k, v]) => [h("dt", {}, k), h("dd", {}, v ?? "—")]));
}

export function mount(el) {
  const trendEl = h("div.trend", { testid: "diag-timing-chart" });
  const worker = h("div", {});
  const recorder = h("div", {});
  const service = h("div", {});
  el.append(h("div.grid.cols-2", {},
    h("section.panel.stack", { "aria-label": "Control worker" }, h("h2", {}, "Control worker"), worker,
      h("h3", {}, "Tick timing (max per stream frame)"), trendEl),
    h("div.stack", {},
      h("section.panel.stack", { "aria-label": "Recorder and database" }, h("h2", {}, "Recorder and database"), recorder),
      h("section.panel.stack", { "aria-label": "Service" }, h("h2", {}, "Service"), service))));
  const max = (f, n) => (f.signals && f.signals[n] ? f.signals[n].max : null);
  const trend = new LiveTrend(trendEl, { title: "Tick compute and lateness [µs]", yLabel: "µs", height: 220, history: store.history, series: [
    { label: "compute max", stroke: "#1f3a5f", width: 1.4, value: (f) => max(f, "compute_us"), digits: 1 },
    { label: "lateness max", stroke: "#6b6b6b", dash: [4, 3], width: 1.2, value: (f) => max(f, "lateness_us"), digits: 1 },
  ] });
  const off = store.on("frame", (f) => trend.push(f));

  async function refresh() {
    try {
      const [health, metricsText] = await Promise.all([get("/health"), fetch("/metrics").then((r) => r.text())]);
      const m = parseMetrics(metricsText);
      const w = health.worker || {};
      replace(worker, dl("diag-worker", [
        ["Alive", w.alive ? "yes" : h("span.badge", { dataset: { kind: "bad" } }, "no")], ["PID", w.pid], ["Generation", w.generation],
        ["Tick", w.tick], ["Heartbeat", w.alive ? "both ways, within 1 s" : w.detail || "lost"],
        ["Compute p50 / p99 / max", `${fmt(m.r2r_worker_tick_compute_p50_us, 1)} / ${fmt(w.compute_us_p99, 1)} / ${fmt(m.r2r_worker_tick_compute_max_us, 1)} µs`],
        ["Lateness p99 / max", `${fmt(w.lateness_us_p99, 1)} / ${fmt(m.r2r_worker_lateness_max_us, 1)} µs`],
        ["Deadline misses", w.deadline_misses], ["Real-time set-up", w.realtime], ["Detail", w.detail]]));
      const r = health.recorder || {};
      const db = health.db || {};
      const database = health.database || {};
      replace(recorder, dl("diag-recorder", [
        ["Attached", r.attached ? "yes" : "no"], ["Lag", `${r.lag_records ?? "—"} records`], ["Pending", r.pending_records],
        ["Stored", `${r.stored_records ?? "—"} records in ${r.stored_blocks ?? "—"} blocks`],
        ["Telemetry stored (compressed)", r.stored_bytes === undefined ? "—" : `${fmt(r.stored_bytes / 1e6, 2)} MB`],
        ["Database size", Number.isFinite(database.total_bytes)
          ? `${fmt(database.total_bytes / 1e6, 2)} MB${Number.isFinite(database.used_pct) ? ` (${fmt(database.used_pct, 1)} % of the budget)` : ""}`
          : "—"],
        ["Skipped / dropped", `${r.skipped_records ?? "—"} / ${r.dropped_records ?? "—"}`], ["DB errors", r.db_errors],
        ["Throughput", `${fmt(r.throughput_records_s, 0)} records/s`], ["Last flush", `${fmt(r.last_flush_age_s, 1)} s ago`],
        ["Database", `${db.url_kind} · revision ${db.revision} (head ${db.head})${db.ok ? "" : ` · ${db.detail}`}`]]));
      replace(service, dl("diag-service", [
        ["Status", health.status], ["Version", health.version],
        ["Stream clients", m.r2r_stream_clients], ["Stream live", m.r2r_stream_live ? "yes" : "no"],
        ["Frames received here", window.r2rHmi ? window.r2rHmi.stream.framesReceived : "—"],
        ["3D twin", health.twin ? (health.twin.running ? `${health.twin.url} (${health.twin.clients} viewers)` : health.twin.detail) : "—"],
        ["OPC UA", health.opcua ? health.opcua.endpoint : "—"]]));
    } catch (err) {
      replace(service, h("p.status-msg", { dataset: { kind: "error" } }, err.message));
    }
  }
  refresh();
  const timer = setInterval(refresh, REFRESH_MS);
  return () => {
    clearInterval(timer);
    off();
    trend.destroy();
  };
}
