// The HMI's entry point: log-in, the header (line state, E-stop, alarm banner), the screen router.
// Screens live in js/screens/*.js; each exports mount(el, params) → unmount().

import { get, hasSession, login, logout, onUnauthorized, post } from "./api.js";
import { mountBanner, sound } from "./banner.js";
import { stats } from "./charts.js";
import { h, replace, say } from "./dom.js";
import { renderHeader } from "./header.js";
import { allowed, loadApi } from "./perms.js";
import { store } from "./store.js";
import { StreamClient } from "./stream.js";

const SCREENS = [
  { path: "overview", label: "Overview", load: () => import("./screens/overview.js") },
  { path: "alarms", label: "Alarms", load: () => import("./screens/alarms.js") },
  { path: "recipes", label: "Recipes", load: () => import("./screens/recipes.js") },
  { path: "runs", label: "Runs", load: () => import("./screens/runs.js") },
  { path: "models", label: "Models & jobs", load: () => import("./screens/models.js") },
  { path: "twin", label: "3D twin", load: () => import("./screens/twin.js") },
  { path: "diagnostics", label: "Diagnostics", load: () => import("./screens/diagnostics.js") },
  { path: "admin", label: "Users & keys", role: "admin", load: () => import("./screens/admin.js") },
];

const stream = new StreamClient({ onAuthLost: () => showLogin("Your session ended: log in again.") });
let unmount = null;
let started = false;

// For the browser tests and for anyone curious: counters of what the page did.
window.r2rHmi = { stats, store, stream };

function showLogin(message = "") {
  stream.stop();
  started = false;
  store.me = null;
  document.getElementById("app").hidden = true;
  document.getElementById("login-view").hidden = false;
  say(document.getElementById("login-error"), message, "error");
  document.getElementById("login-username").focus();
}

async function startApp(me) {
  store.me = me;
  await loadApi();
  store.emit("me", me);
  document.getElementById("estop").hidden = !allowed("post", "/line/estop");
  document.getElementById("login-view").hidden = true;
  document.getElementById("app").hidden = false;
  document.getElementById("who").textContent = `${me.name} (${me.role})`;
  renderNav();
  if (!started) {
    started = true;
    stream.start();
  }
  route();
}

function renderNav() {
  const nav = document.getElementById("nav");
  replace(nav, SCREENS.filter((s) => !s.role || store.can(s.role)).map((s) =>
    h("a", { href: `#/${s.path}`, dataset: { screen: s.path }, testid: `nav-${s.path}` }, s.label)));
}

async function route() {
  if (!store.me) return;
  const [name = "overview", ...params] = location.hash.replace(/^#\/?/, "").split("/").map(decodeURIComponent);
  const screen = SCREENS.find((s) => s.path === name && (!s.role || store.can(s.role))) || SCREENS[0];
  for (const a of document.querySelectorAll("#nav a")) {
    if (a.dataset.screen === screen.path) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  if (unmount) unmount();
  unmount = null;
  const el = document.getElementById("screen");
  replace(el);
  delete el.dataset.loaded;
  el.dataset.screen = screen.path;
  document.title = `${screen.label} — R2R Supervisor`;
  const module = await screen.load();
  unmount = module.mount(el, params) || null;
}

async function onLogin(e) {
  e.preventDefault();
  const form = e.target;
  const errorEl = document.getElementById("login-error");
  say(errorEl, "");
  sound.unlock(); // a user gesture: the alarm sound may play from now on
  try {
    const session = await login(form.username.value, form.password.value);
    form.password.value = "";
    await startApp({ name: session.username, role: session.role });
  } catch (err) {
    say(errorEl, err.status === 401 ? "Wrong user name or password." : err.message, "error");
  }
}

async function onEstop() {
  const button = document.getElementById("estop");
  try {
    await post("/line/estop");
  } catch (err) {
    store.emit("error", err);
    button.title = `E-stop refused: ${err.message}`;
  }
}

function boot() {
  document.getElementById("login-form").addEventListener("submit", onLogin);
  document.getElementById("estop").addEventListener("click", onEstop);
  document.addEventListener("keydown", (e) => {
    if (e.key === "Escape" && e.shiftKey && store.me) onEstop();
  });
  document.getElementById("logout").addEventListener("click", async () => {
    try {
      await logout();
    } finally {
      showLogin("Logged out.");
    }
  });
  document.addEventListener("click", () => sound.unlock(), { once: true });
  window.addEventListener("hashchange", route);
  onUnauthorized(() => showLogin("Your session ended: log in again."));
  mountBanner(document.getElementById("alarm-banner"));
  renderHeader();
  // Only ask who we are when the browser holds a session: no 401 noise on a fresh start.
  if (!hasSession()) {
    showLogin();
    return;
  }
  get("/auth/me").then((me) => startApp({ name: me.name, role: me.role })).catch(() => showLogin());
}

boot();
