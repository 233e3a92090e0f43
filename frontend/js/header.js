// The header: line state (word + shape + colour when abnormal), recipe, segment, run, model, stream link.

import { get } from "./api.js";
import { h, replace } from "./dom.js";
import { store } from "./store.js";

const ABNORMAL = new Set(["tripped", "estopped", "faulted_worker"]);
let recipeKey = "";
let recipeBody = null;
let runStart = { run: null, t: null };

/** Which profile segment the run is in: index into recipe.profile from the run's elapsed time [s]. */
export function segmentAt(recipe, elapsedS) {
  if (!recipe || !Array.isArray(recipe.profile) || elapsedS === null) return null;
  let t = 0;
  for (let i = 0; i < recipe.profile.length; i += 1) {
    t += recipe.profile[i].duration_s;
    if (elapsedS < t) return i;
  }
  return recipe.profile.length - 1;
}

export function currentRecipe() {
  return recipeBody;
}

async function loadRecipe(line) {
  const key = line && line.recipe ? `${line.recipe}@${line.recipe_version}` : "";
  if (key === recipeKey) return;
  recipeKey = key;
  recipeBody = null;
  if (!key) return;
  try {
    recipeBody = line.recipe_version
      ? await get(`/recipes/${encodeURIComponent(line.recipe)}/versions/${line.recipe_version}`)
      : await get(`/recipes/${encodeURIComponent(line.recipe)}`);
  } catch {
    recipeBody = null;
  }
  store.emit("recipe", recipeBody);
}

function elapsed(frame) {
  if (!frame || !frame.t_s || !frame.run_id) return null;
  if (runStart.run !== frame.run_id || runStart.t === null || frame.t_s[0] < runStart.t) runStart = { run: frame.run_id, t: frame.t_s[0] };
  return frame.t_s[1] - runStart.t;
}

export function renderHeader() {
  const stateEl = document.getElementById("line-state");
  const info = document.getElementById("line-info");
  const conn = document.getElementById("conn");
  let lastSegment = null;

  const renderState = () => {
    const line = store.line;
    const state = line ? line.state : store.frame ? store.frame.state : null;
    const trip = line && line.trip ? line.trip.kind : line && line.trip_cause;
    stateEl.textContent = state ? `${state}${trip && ABNORMAL.has(state) ? ` · ${trip}` : ""}` : "—";
    stateEl.dataset.abnormal = String(ABNORMAL.has(state));
    stateEl.dataset.state = state || "";
    stateEl.title = line && line.detail ? line.detail : "";
    renderInfo();
  };

  const item = (label, value, testid) => h("div", {}, h("dt", {}, label), h("dd", { testid }, value ?? "—"));
  const renderInfo = () => {
    const line = store.line || {};
    const seg = segmentAt(recipeBody, line.run_id ? elapsed(store.frame) : null);
    lastSegment = seg;
    const segText = seg === null ? "—" : `${seg + 1} of ${recipeBody.profile.length}`;
    const model = line.model_id ?? (recipeBody && recipeBody.monitor && recipeBody.monitor.model) ?? "active default";
    replace(info,
      item("Recipe", line.recipe ? `${line.recipe} v${line.recipe_version}` : "none", "header-recipe"),
      item("Segment", segText, "header-segment"),
      item("Run", line.run_id ?? "—", "header-run"),
      item("Model", String(model), "header-model"));
  };

  store.on("line", (line) => {
    renderState();
    loadRecipe(line);
  });
  store.on("recipe", renderInfo);
  store.on("frame", (frame) => {
    if (!store.line) renderState();
    if (store.line && store.line.run_id && segmentAt(recipeBody, elapsed(frame)) !== lastSegment) renderInfo();
  });
  store.on("connection", ({ connected, reason }) => {
    conn.dataset.ok = String(connected);
    conn.textContent = connected ? "live" : `stream reconnecting${reason ? ` (${reason})` : ""}`;
  });

  // errors of commands, shown for a while in a live region
  const toast = h("div.status-msg", { role: "alert", dataset: { kind: "error" }, testid: "toast", id: "toast" });
  toast.hidden = true;
  document.getElementById("app").append(toast);
  let timer = 0;
  store.on("error", (err) => {
    toast.textContent = err && err.message ? err.message : String(err);
    toast.hidden = false;
    clearTimeout(timer);
    timer = setTimeout(() => { toast.hidden = true; }, 8000);
  });
  renderState();
}
