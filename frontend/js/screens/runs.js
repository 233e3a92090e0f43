// Runs: the history (state, trip cause, order/lot) and a run view with linked, zoomable tension /
// speed / residual-vs-threshold panels over the server-downsampled telemetry (the paper's Figures
// 9–12), the trip marked on every panel, the fault evidence, CSV download of the window in view.

import { API, get, query } from "../api.js";
import { INK, StaticPlot } from "../charts.js";
import { fmt, fmtTime, h, replace, say } from "../dom.js";
import { statusLine } from "../ui.js";

const COLUMNS = ["tension_meas_n", "tension_ref_n", "tension_est_n", "tension_true_n", "omega_u_rad_s", "omega_u_ref_rad_s",
  "omega_r_rad_s", "omega_r_ref_rad_s", "residual_tension_n", "threshold_tension_n", "residual_omega_u_rad_s",
  "threshold_omega_u_rad_s", "residual_omega_r_rad_s", "threshold_omega_r_rad_s", "state"];
const TRIPPED = 4;

function runList(el) {
  const status = statusLine("runs-status");
  const stateSel = h("select", { id: "runs-state", testid: "runs-state" }, h("option", { value: "" }, "all"),
    ["running", "completed", "stopped", "tripped", "aborted"].map((s) => h("option", { value: s }, s)));
  const table = h("div.scroll", {});
  const load = async () => {
    try {
      const runs = await get(`/runs${query({ state: stateSel.value, limit: 200 })}`);
      replace(table, runs.length ? h("table.data", { testid: "runs-table" },
        h("thead", {}, h("tr", {}, ["Run", "Recipe", "State", "Trip cause", "Order / lot", "Started", "Ended", "By", ""].map((c) => h("th", { scope: "col" }, c)))),
        h("tbody", {}, runs.map((r) => h("tr", { dataset: { runId: r.id } },
          h("td.num", {}, r.id), h("td", {}, `${r.recipe_name} v${r.recipe_version}`),
          h("td", {}, r.state === "tripped" || r.state === "aborted" ? h("span.badge", { dataset: { kind: "bad" } }, r.state) : r.state),
          h("td", {}, r.trip_cause || ""), h("td", {}, [r.order_id, r.lot_id].filter(Boolean).join(" / ")),
          h("td", {}, fmtTime(r.started_at)), h("td", {}, fmtTime(r.ended_at)), h("td", {}, r.started_by || ""),
          h("td", {}, h("a", { href: `#/runs/${r.id}`, testid: `run-open-${r.id}` }, "Open")))))) : h("p.muted", { testid: "runs-empty" }, "No runs yet."));
    } catch (err) {
      say(status, err.message, "error");
    }
  };
  stateSel.addEventListener("change", load);
  el.append(h("section.panel.stack", { "aria-label": "Run history" }, h("h2", {}, "Runs"),
    h("div.row", {}, h("label", { for: "runs-state" }, "State"), stateSel), status, table));
  load();
  return load;
}

/** The first run time [s] at which the telemetry's line state is "tripped", or null. */
export function tripTime(tel) {
  const st = tel.state || [];
  for (let i = 0; i < st.length; i += 1) if (st[i] === TRIPPED) return tel.t_s[i];
  return null;
}

function runView(el, runId) {
  const plots = [];
  const head = h("div.stack", {});
  const panels = h("div.stack", {});
  const status = statusLine("run-status");
  const csv = h("a", { testid: "run-csv", download: `run-${runId}.csv` }, "Download CSV (window in view)");
  const resetZoom = h("button", { type: "button", testid: "run-reset-zoom" }, "Reset zoom");
  const detailBtn = h("button", { type: "button", testid: "run-detail" }, "Load detail for the window in view");
  el.append(h("section.panel.stack", { "aria-label": `Run ${runId}`, testid: "run-view" }, head,
    h("div.row", {}, resetZoom, detailBtn, csv, h("span.muted", {}, "Drag across a plot to zoom all panels; double-click to zoom out.")),
    status, panels));
  const sync = `run-${runId}`;
  let trip = null;

  const setCsv = (from, to) => {
    csv.href = `${API}/runs/${runId}/telemetry.csv${query({ from_s: from === null ? "" : Math.max(0, from).toFixed(3), to_s: to === null ? "" : to.toFixed(3) })}`;
  };

  function draw(tel, info) {
    for (const p of plots) p.destroy();
    plots.length = 0;
    replace(panels);
    const x = tel.t_s;
    trip = tripTime(tel);
    const markers = () => (trip === null ? [] : [{ x: trip }]);
    const col = (name) => tel[name] || x.map(() => null);
    const neg = (name) => col(name).map((v) => (v === null ? null : -v));
    const spec = [
      ["Tension [N]", "N", [["measured", "tension_meas_n", INK.meas], ["set point", "tension_ref_n", INK.ref, [6, 4]],
        ["estimate", "tension_est_n", INK.est, [1, 2]], ["true (simulator)", "tension_true_n", "#7a5a1a", [3, 3]]]],
      ["Roll speeds [rad/s]", "rad/s", [["unwinder ω", "omega_u_rad_s", INK.u], ["unwinder ref", "omega_u_ref_rad_s", INK.ref, [6, 4]],
        ["rewinder ω", "omega_r_rad_s", INK.r], ["rewinder ref", "omega_r_ref_rad_s", "#444", [2, 3]]]],
    ];
    for (const [title, unit, series] of spec) {
      const box = h("div.trend", { testid: title.startsWith("Tension") ? "run-tension-plot" : "run-speed-plot" });
      panels.append(box);
      plots.push(new StaticPlot(box, { title, yLabel: unit, sync, markers, height: 210,
        data: [x, ...series.map((s) => col(s[1]))],
        series: series.map(([label, , stroke, dash]) => ({ label, stroke, dash })) }));
    }
    for (const [title, res, thr, unit] of [["Tension residual vs threshold (GPR monitor)", "residual_tension_n", "threshold_tension_n", "N"],
      ["Unwinder speed residual vs threshold", "residual_omega_u_rad_s", "threshold_omega_u_rad_s", "rad/s"],
      ["Rewinder speed residual vs threshold", "residual_omega_r_rad_s", "threshold_omega_r_rad_s", "rad/s"]]) {
      const box = h("div.trend", { testid: `run-residual-${res}` });
      panels.append(box);
      plots.push(new StaticPlot(box, { title, yLabel: unit, sync, markers, height: 170,
        data: [x, col(res), col(thr), neg(thr)],
        series: [{ label: "residual", stroke: INK.meas }, { label: "+z·σ", stroke: INK.trip, dash: [4, 3], width: 1 },
          { label: "−z·σ", stroke: INK.trip, dash: [4, 3], width: 1 }] }));
    }
    const marker = trip === null ? null : h("p.trip-marker", { testid: "run-trip-marker" },
      `Trip at ${trip.toFixed(3)} s${info.trip_cause ? `: ${info.trip_cause}` : ""} — dashed line on every panel`);
    if (marker) panels.prepend(marker);
    setCsv(x.length ? x[0] : null, x.length ? x[x.length - 1] : null);
  }

  async function load(info, from = null, to = null) {
    say(status, "Loading telemetry…", "info");
    try {
      const tel = await get(`/runs/${runId}/telemetry${query({ max_points: 2000, columns: COLUMNS.join(","), from_s: from ?? "", to_s: to ?? "" })}`);
      draw(tel, info);
      say(status, `${tel.t_s.length} points${from !== null ? ` for ${from.toFixed(2)}–${to.toFixed(2)} s` : ""}`, "info");
    } catch (err) {
      say(status, err.message, "error");
    }
  }

  (async () => {
    let info;
    try {
      info = await get(`/runs/${runId}`);
    } catch (err) {
      say(status, err.message, "error");
      return;
    }
    const s = info.summary || {};
    const evidence = info.trip_detail ? h("div", { testid: "run-evidence" }, h("h3", {}, "Fault evidence"),
      h("dl.values", {}, h("dt", {}, "Cause"), h("dd", {}, info.trip_detail.cause || info.trip_cause || "—"),
        h("dt", {}, "First-out code"), h("dd", {}, info.trip_detail.code ?? "—"),
        h("dt", {}, "Alarm"), h("dd", {}, info.trip_detail.alarm_id ? h("a", { href: "#/alarms/history" }, `#${info.trip_detail.alarm_id}`) : "—"),
        Object.entries(info.trip_detail.values || {}).flatMap(([k, v]) => [h("dt", {}, k), h("dd", {}, typeof v === "number" && !Number.isInteger(v) ? fmt(v, 4) : String(v))]))) : null;
    replace(head,
      h("h2", { testid: "run-title" }, `Run ${info.id}: ${info.recipe_name} v${info.recipe_version} — ${info.state}`),
      h("dl.values", {},
        h("dt", {}, "Started"), h("dd", {}, `${fmtTime(info.started_at)} by ${info.started_by || "?"}`),
        h("dt", {}, "Ended"), h("dd", {}, fmtTime(info.ended_at)),
        h("dt", {}, "Trip cause"), h("dd", {}, info.trip_cause || "none"),
        info.order_id ? [h("dt", {}, "Order / lot"), h("dd", {}, `${info.order_id} / ${info.lot_id || "—"}`)] : null,
        h("dt", {}, "Tension error max / rms"), h("dd", {}, `${fmt(s.tension_error_max_abs_n, 4)} / ${fmt(s.tension_error_rms_n, 4)} N`),
        h("dt", {}, "Recorded"), h("dd", {}, `${fmt(s.recorded_s, 1)} s, ${s.records_stored ?? "—"} samples, ${s.gaps ?? "—"} gaps`)),
      evidence);
    await load(info);
    resetZoom.addEventListener("click", () => {
      StaticPlot.resetZoom(sync);
      const p = plots[0] && plots[0].plot;
      if (p) setCsv(p.scales.x.min, p.scales.x.max);
    });
    detailBtn.addEventListener("click", () => {
      const p = plots[0] && plots[0].plot;
      if (p) load(info, Math.max(0, p.scales.x.min), p.scales.x.max);
    });
    // keep the CSV link on the window in view
    panels.addEventListener("mouseup", () => {
      const p = plots[0] && plots[0].plot;
      if (p) setCsv(p.scales.x.min, p.scales.x.max);
    });
  })();
  return () => plots.forEach((p) => p.destroy());
}

export function mount(el, [runId] = []) {
  if (runId) {
    el.append(h("p", {}, h("a", { href: "#/runs" }, "← all runs")));
    return runView(el, Number(runId));
  }
  runList(el);
  return null;
}
