// What every screen shares: who is logged in, the line, the standing alarms, the latest live frame.
// Screens read it and listen for changes; only the stream client (stream.js) and the command
// helpers write to it. No polling: changes arrive as stream events (docs/API.md "Stream").

import { get } from "./api.js";
import { parseTime } from "./dom.js";

const ROLE_RANK = { viewer: 0, operator: 1, engineer: 2, admin: 3 };
const HISTORY_S = 600; // the longest trend window
/** The signals the trends draw; the frame history keeps only these (a few MB for 10 min at 25 Hz). */
const TREND_SIGNALS = ["tension_ref_n", "tension_meas_n", "tension_est_n", "residual_tension_n", "threshold_tension_n",
  "omega_u_rad_s", "omega_u_ref_rad_s", "omega_r_rad_s", "omega_r_ref_rad_s", "compute_us", "lateness_us"];

class Store extends EventTarget {
  constructor() {
    super();
    this.me = null; // {name, role}
    this.line = null; // GET /line body
    this.alarms = new Map(); // id → alarm record: active or not yet acknowledged
    this.frame = null; // the latest stream frame
    this.hello = null; // the stream's hello message
    this.connected = false;
    this.health = null;
    this.recipes = [];
    this.history = []; // reduced frames of the last HISTORY_S seconds, oldest first (trends start from it)
  }

  /** Keep a frame for the trends (only the signals they draw). */
  remember(frame) {
    if (!frame.n || !frame.t_s) return;
    const signals = {};
    for (const k of TREND_SIGNALS) if (frame.signals[k]) signals[k] = frame.signals[k];
    const h = this.history;
    if (h.length && frame.t_s[1] < h[h.length - 1].t_s[1]) h.length = 0; // a new worker: its clock restarts
    h.push({ n: frame.n, t_s: frame.t_s, signals, wall: Date.now() / 1000 });
    let cut = 0;
    const oldest = frame.t_s[1] - HISTORY_S;
    while (cut < h.length && h[cut].t_s[1] < oldest) cut += 1;
    if (cut > 250) h.splice(0, cut);
  }

  emit(type, detail) {
    this.dispatchEvent(new CustomEvent(type, { detail }));
  }

  /** store.on("line", fn) → function that removes the listener. */
  on(type, fn) {
    const wrapped = (e) => fn(e.detail);
    this.addEventListener(type, wrapped);
    return () => this.removeEventListener(type, wrapped);
  }

  /** The logged-in user holds `role` or a higher one (the server enforces it anyway). */
  can(role) {
    return this.me !== null && ROLE_RANK[this.me.role] >= ROLE_RANK[role];
  }

  setLine(line) {
    this.line = line;
    this.emit("line", line);
  }

  async refreshLine() {
    this.setLine(await get("/line"));
  }

  async refreshAlarms() {
    const list = await get("/alarms?state=active&limit=1000");
    this.alarms = new Map(list.map((a) => [a.id, a]));
    this.emit("alarms", this.alarms);
  }

  /** Merge an alarm record (from an alarm event or an answer of the alarm routes). */
  upsertAlarm(alarm) {
    if (alarm === null || typeof alarm !== "object" || alarm.id === undefined) return;
    const merged = { ...(this.alarms.get(alarm.id) || {}), ...alarm };
    if (merged.active === false && merged.acknowledged === true) this.alarms.delete(alarm.id);
    else this.alarms.set(alarm.id, merged);
    this.emit("alarms", this.alarms);
  }

  /** Unacknowledged alarms that are neither shelved nor suppressed, newest first. */
  unacked() {
    const now = Date.now();
    return [...this.alarms.values()]
      .filter((a) => !a.acknowledged && !a.suppressed && !(a.shelved_until && parseTime(a.shelved_until).getTime() > now))
      .sort((a, b) => parseTime(b.raised_at) - parseTime(a.raised_at) || b.id - a.id);
  }
}

export const store = new Store();
