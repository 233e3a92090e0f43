// Overview (default screen): schematic, live values, line commands, set points, tension and speed trends.

import { get, post } from "../api.js";
import { INK, LiveTrend } from "../charts.js";
import uPlot from "../../vendor/uplot/uPlot.esm.js";
import { field, fmt, h } from "../dom.js";
import { currentRecipe } from "../header.js";
import { allowed } from "../perms.js";
import { store } from "../store.js";
import { Schematic } from "../schematic.js";
import { busy, clearErrors, confirmDialog, markFieldError, showApiError, statusLine } from "../ui.js";

const LOADCELL_MIN_N = 0.1;
const LOADCELL_MAX_N = 50;
const last = (f, name) => (f.signals && f.signals[name] ? f.signals[name].last : null);
const minOf = (f, name) => (f.signals && f.signals[name] ? f.signals[name].min : null);
const maxOf = (f, name) => (f.signals && f.signals[name] ? f.signals[name].max : null);

/** The monitor's expected band μ ± z·σ: μ = y − e (residual e = y − μ), z·σ = the threshold. */
export function band(f, sign) {
  const y = last(f, "tension_meas_n");
  const e = last(f, "residual_tension_n");
  const zs = last(f, "threshold_tension_n");
  if (y === null || e === null || zs === null) return null;
  return y - e + sign * zs;
}

// Drawing cost matters at 25 redraws a second on a panel PC: solid lines except the set points
// (dashes are slow to stroke over thousands of segments), set points drawn as steps, the min/max
// envelope and the expected band as fills without outlines.
const stepped = uPlot.paths.stepped({ align: 1 });

function tensionTrend(el, height) {
  return new LiveTrend(el, {
    height,
    title: "Tension [N]",
    yLabel: "N",
    history: store.history,
    series: [
      { label: "set point", stroke: INK.ref, dash: [6, 4], width: 1.5, paths: stepped, value: (f) => last(f, "tension_ref_n") },
      { label: "measured", stroke: INK.meas, width: 1.6, value: (f) => last(f, "tension_meas_n") },
      { label: "meas. max", scale: "aux", stroke: INK.envelope, width: 0, value: (f) => maxOf(f, "tension_meas_n") },
      { label: "meas. min", scale: "aux", stroke: INK.envelope, width: 0, value: (f) => minOf(f, "tension_meas_n") },
      { label: "expected μ+zσ", scale: "aux", stroke: INK.bandLine, width: 0.8, value: (f) => band(f, +1) },
      { label: "expected μ−zσ", scale: "aux", stroke: INK.bandLine, width: 0.8, value: (f) => band(f, -1) },
      { label: "Kalman estimate", stroke: INK.est, width: 1, value: (f) => last(f, "tension_est_n") },
    ],
    bands: [[5, 6, INK.band], [3, 4, "rgba(31,58,95,0.10)"]],
  });
}

function speedTrend(el, height) {
  return new LiveTrend(el, {
    height,
    title: "Roll speeds [rad/s]",
    yLabel: "rad/s",
    history: store.history,
    series: [
      { label: "unwinder ω", stroke: INK.u, width: 1.6, value: (f) => last(f, "omega_u_rad_s") },
      { label: "unwinder ref", stroke: INK.ref, dash: [6, 4], width: 1.2, paths: stepped, value: (f) => last(f, "omega_u_ref_rad_s") },
      { label: "rewinder ω", stroke: INK.r, width: 1.6, value: (f) => last(f, "omega_r_rad_s") },
      { label: "rewinder ref", stroke: "#444", dash: [2, 3], width: 1.2, paths: stepped, value: (f) => last(f, "omega_r_ref_rad_s") },
    ],
  });
}

function valuesList() {
  const rows = [
    ["Tension measured", "tension_meas_n", 3, "N"], ["Tension estimate", "tension_est_n", 3, "N"],
    ["Tension set point", "tension_ref_n", 3, "N"], ["Unwinder speed", "omega_u_rad_s", 1, "rad/s"],
    ["Rewinder speed", "omega_r_rad_s", 1, "rad/s"], ["Line speed ref.", "line_speed_ref_m_s", 2, "m/s"],
    ["Unwinder radius", "radius_u_m", 4, "m"], ["Rewinder radius", "radius_r_m", 4, "m"],
    ["Tension residual", "residual_tension_n", 4, "N"], ["Residual threshold", "threshold_tension_n", 4, "N"],
  ];
  const cells = new Map();
  const dl = h("dl.values", { testid: "live-values" });
  for (const [label, key, digits, unit] of rows) {
    const dd = h("dd", { dataset: { signal: key } }, "—");
    cells.set(key, { dd, digits, unit });
    dl.append(h("dt", {}, label), dd);
  }
  return {
    el: dl,
    update(frame) {
      for (const [key, c] of cells) c.dd.textContent = fmt(last(frame, key), c.digits, c.unit);
    },
  };
}

function commands(statusEl) {
  const box = h("div.stack", {});
  if (!allowed("post", "/line/start")) {
    box.append(h("p.muted", {}, `${store.me.role}: you can watch the line and use the E-stop; line commands need an operator.`));
    return { el: box, refresh() {} };
  }
  const select = h("select", { id: "recipe-select", name: "recipe", testid: "recipe-select" });
  const start = h("button.primary", { type: "button", testid: "start-button" }, "Start…");
  const stop = h("button", { type: "button", testid: "stop-button" }, "Stop");
  const reset = h("button", { type: "button", testid: "reset-button" }, "Reset");
  const form = h("form.stack", { novalidate: true }, h("div.row", {}, field("Recipe", select), start, stop, reset), statusEl);
  box.append(form);

  get("/recipes").then((list) => {
    store.recipes = list;
    const current = select.value;
    select.replaceChildren(...list.map((r) => h("option", { value: r.name }, `${r.name} (v${r.version})`)));
    if (current) select.value = current;
    refresh();
  }).catch((err) => showApiError(form, err));

  start.addEventListener("click", () => busy(start, async () => {
    clearErrors(form);
    const recipe = store.recipes.find((r) => r.name === select.value);
    if (!recipe) return;
    const ok = await confirmDialog("Start the line", `Start a run of ${recipe.name} v${recipe.version}?`,
      `${recipe.profile.length} segments, ${recipe.profile.reduce((s, p) => s + p.duration_s, 0).toFixed(0)} s.`);
    if (!ok) return;
    try {
      const r = await post("/line/start", { recipe: recipe.name });
      statusEl.dataset.kind = "info";
      statusEl.hidden = false;
      statusEl.textContent = `Run ${r.run_id} started.`;
    } catch (err) {
      showApiError(form, err);
    }
  }));
  const simple = (button, path, text) => button.addEventListener("click", () => busy(button, async () => {
    clearErrors(form);
    try {
      await post(path);
      statusEl.dataset.kind = "info";
      statusEl.hidden = false;
      statusEl.textContent = text;
    } catch (err) {
      showApiError(form, err);
    }
  }));
  simple(stop, "/line/stop", "Stop requested: the line ramps down.");
  simple(reset, "/line/reset", "Reset requested.");

  function refresh() {
    const state = store.line ? store.line.state : null;
    const active = ["starting", "running", "stopping"].includes(state);
    start.disabled = state !== "idle";
    stop.disabled = !active;
    reset.disabled = !["tripped", "estopped"].includes(state);
    select.disabled = state !== "idle";
    if (store.line && store.line.recipe && store.recipes.some((r) => r.name === store.line.recipe)) select.value = store.line.recipe;
  }
  return { el: box, refresh };
}

function setpoints() {
  if (!allowed("post", "/line/setpoint")) return { el: null, refresh() {} };
  const tension = h("input", { type: "number", step: "0.01", name: "tension_n", id: "sp-tension", testid: "setpoint-tension" });
  tension.dataset.field = "tension_n";
  const speed = h("input", { type: "number", step: "0.05", name: "line_speed_m_s", id: "sp-speed", min: -5, max: 5, testid: "setpoint-speed" });
  speed.dataset.field = "line_speed_m_s";
  const apply = h("button", { type: "submit", testid: "setpoint-apply" }, "Change set points…");
  const status = statusLine("setpoint-status");
  const tensionHint = h("span", {});
  const form = h("form.stack", { novalidate: true, testid: "setpoint-form" },
    h("h3", {}, "Set points"),
    h("div.row", {}, field("Tension [N]", tension, { hint: tensionHint }), field("Line speed [m/s]", speed, { hint: "−5 … 5 m/s; negative = reverse" }), apply),
    status);
  const limits = () => {
    const recipe = currentRecipe();
    const hi = Math.min(LOADCELL_MAX_N, recipe && recipe.limits ? recipe.limits.tension_high_n : LOADCELL_MAX_N);
    return { lo: LOADCELL_MIN_N, hi };
  };
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    busy(apply, async () => {
      clearErrors(form);
      const body = {};
      const { lo, hi } = limits();
      if (tension.value !== "") {
        const t = Number(tension.value);
        if (!(t >= lo && t <= hi)) {
          markFieldError(form, "tension_n", `tension_n = ${tension.value}: must be between ${lo} and ${hi} N (the recipe's tension_high_n)`);
          return;
        }
        body.tension_n = t;
      }
      if (speed.value !== "") body.line_speed_m_s = Number(speed.value);
      if (!Object.keys(body).length) return;
      const sp = (store.line && store.line.setpoints) || {};
      const lines = Object.entries(body).map(([k, v]) => `${k}: ${sp[k] ?? "—"} → ${v}`);
      if (!(await confirmDialog("Change set points", ...lines))) return;
      try {
        await post("/line/setpoint", body);
        status.dataset.kind = "info";
        status.hidden = false;
        status.textContent = "Set point change sent.";
      } catch (err) {
        showApiError(form, err);
      }
    });
  });
  const refresh = () => {
    const { lo, hi } = limits();
    tension.min = lo;
    tension.max = hi;
    tensionHint.textContent = `${lo} … ${hi} N (recipe limit)`;
    const active = store.line && ["starting", "running"].includes(store.line.state);
    apply.disabled = !active;
  };
  return { el: form, refresh };
}

export function mount(el) {
  const schematicBox = h("div", {});
  const values = valuesList();
  const status = statusLine("command-status");
  const cmds = commands(status);
  const sps = setpoints();
  const tensionEl = h("div.trend", { testid: "tension-chart", role: "img", "aria-label": "Tension trend: set point, measured, expected band" });
  const speedEl = h("div.trend", { testid: "velocity-chart", role: "img", "aria-label": "Roll speed trend with references" });
  const windowSel = h("select", { id: "trend-window", testid: "trend-window" },
    h("option", { value: "60" }, "1 min"), h("option", { value: "120", selected: true }, "2 min"), h("option", { value: "600" }, "10 min"));
  el.append(h("div.grid.overview", {},
    h("div.stack", {},
      h("section.panel", { "aria-label": "Line schematic" }, h("h2", {}, "Line"), schematicBox),
      h("section.panel", { "aria-label": "Commands" }, h("h2", {}, "Commands"), cmds.el, sps.el),
      h("section.panel", { "aria-label": "Live values" }, h("h2", {}, "Live values"), values.el)),
    h("section.panel.stack", { "aria-label": "Trends" },
      h("div.trend-tools", {}, h("h2", {}, "Trends"), h("label", { for: "trend-window" }, "Window"), windowSel),
      tensionEl, speedEl)));

  const schematic = new Schematic(schematicBox);
  // two trends share the height below the header: 1280×800 panel → ~250 px each, 1920×1080 desk → 360 px
  const trendHeight = Math.max(200, Math.min(360, Math.floor((window.innerHeight - 300) / 2)));
  const tension = tensionTrend(tensionEl, trendHeight);
  const speed = speedTrend(speedEl, trendHeight);
  windowSel.addEventListener("change", () => {
    tension.setWindow(Number(windowSel.value));
    speed.setWindow(Number(windowSel.value));
  });
  const tripKind = () => (store.line && store.line.trip ? store.line.trip.kind : null);
  let lastText = 0;
  const offFrame = store.on("frame", (frame) => {
    tension.push(frame);
    speed.push(frame);
    const now = performance.now();
    if (now - lastText > 200) { // numbers at 5 Hz: readable, and cheap
      lastText = now;
      values.update(frame);
      schematic.update(frame, tripKind());
    }
  });
  const onLine = () => {
    cmds.refresh();
    sps.refresh();
    if (store.frame) schematic.update(store.frame, tripKind());
  };
  const offLine = store.on("line", onLine);
  const offRecipe = store.on("recipe", onLine);
  onLine();
  if (store.frame) {
    values.update(store.frame);
    schematic.update(store.frame, tripKind());
  }
  return () => {
    offFrame();
    offLine();
    offRecipe();
    tension.destroy();
    speed.destroy();
  };
}
