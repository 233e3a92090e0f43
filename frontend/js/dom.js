// Small DOM helpers: build elements from data without innerHTML (nothing a user typed is parsed as HTML).

/**
 * h("button.cmd", {type: "button", testid: "start-button", onclick: fn}, "Start")
 * The tag may carry ".class" parts and one "#id". `testid` sets data-testid; `on*` functions become
 * listeners; `dataset` and `aria` objects set data-* and aria-*; other keys are attributes (false/null: left out).
 */
export function h(tag, attrs = {}, ...children) {
  const [name, ...rest] = tag.split(/(?=[.#])/);
  const el = document.createElement(name || "div");
  for (const part of rest) {
    if (part.startsWith(".")) el.classList.add(part.slice(1));
    else if (part.startsWith("#")) el.id = part.slice(1);
  }
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === null || value === undefined || value === false) continue;
    if (key === "testid") el.dataset.testid = value;
    else if (key === "dataset") Object.assign(el.dataset, value);
    else if (key === "aria") for (const [k, v] of Object.entries(value)) el.setAttribute(`aria-${k}`, v);
    else if (key === "class") el.className = value;
    else if (key.startsWith("on") && typeof value === "function") el.addEventListener(key.slice(2), value);
    else if (key === "value") el.value = value;
    else if (key === "checked" || key === "selected" || key === "disabled" || key === "hidden") el[key] = Boolean(value);
    else el.setAttribute(key, value === true ? "" : String(value));
  }
  append(el, children);
  return el;
}

export function append(el, children) {
  for (const child of children.flat(Infinity)) {
    if (child === null || child === undefined || child === false) continue;
    el.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return el;
}

/** Replace every child of `el`. */
export function replace(el, ...children) {
  el.replaceChildren();
  return append(el, children);
}

/** SVG element with attributes. */
export function svg(tag, attrs = {}, ...children) {
  const el = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined) continue;
    if (k === "testid") el.setAttribute("data-testid", v);
    else el.setAttribute(k, String(v));
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined) continue;
    el.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return el;
}

/** A number for display: fixed decimals, "—" for null/NaN. */
export function fmt(value, digits = 2, unit = "") {
  if (value === null || value === undefined || !Number.isFinite(value)) return "—";
  return unit ? `${value.toFixed(digits)} ${unit}` : value.toFixed(digits);
}

/** An ISO time as local "YYYY-MM-DD HH:MM:SS" (the API's times are UTC; naive ones are taken as UTC). */
export function fmtTime(iso) {
  if (!iso) return "—";
  const d = parseTime(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  const p = (n) => String(n).padStart(2, "0");
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
}

export function parseTime(iso) {
  if (!iso) return new Date(NaN);
  const s = String(iso);
  return new Date(/[zZ]|[+-]\d\d:?\d\d$/.test(s) ? s : `${s}Z`);
}

/** A labelled form field: <label for> + control + an inline error slot that names the field. */
export function field(label, control, { hint = "", errorFor = null } = {}) {
  if (!control.id) control.id = `f-${Math.random().toString(36).slice(2, 9)}`;
  const error = h("div.field-error", { role: "alert", dataset: { errorFor: errorFor || control.name || control.id } });
  error.hidden = true;
  if (errorFor || control.name) control.setAttribute("aria-describedby", `${control.id}-err`);
  error.id = `${control.id}-err`;
  return h("div.field", {}, h("label", { for: control.id }, label), control, hint ? h("div.hint", {}, hint) : null, error);
}

/** Show a message in a status slot (role=status) — text only. */
export function say(el, text, kind = "info") {
  el.textContent = text || "";
  el.dataset.kind = kind;
  el.hidden = !text;
}

/** Download `text` as a file (CSV export) without a server round trip. */
export function download(filename, text, type = "text/csv") {
  const url = URL.createObjectURL(new Blob([text], { type }));
  const a = h("a", { href: url, download: filename });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

/** RFC 4180 CSV of rows (arrays) with a header. */
export function toCsv(header, rows) {
  const cell = (v) => {
    const s = v === null || v === undefined ? "" : typeof v === "object" ? JSON.stringify(v) : String(v);
    return /[",\n\r]/.test(s) ? `"${s.replaceAll('"', '""')}"` : s;
  };
  return [header, ...rows].map((r) => r.map(cell).join(",")).join("\r\n") + "\r\n";
}
