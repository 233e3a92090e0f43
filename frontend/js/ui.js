// Shared UI pieces: the confirmation dialog, inline API errors at the field they name, command buttons.

import { ApiError } from "./api.js";
import { h, replace, say } from "./dom.js";
import { store } from "./store.js";

/** Ask before a command; resolves true on Confirm. `body` is text or nodes. */
export function confirmDialog(title, ...body) {
  const dialog = document.getElementById("confirm");
  document.getElementById("confirm-title").textContent = title;
  replace(document.getElementById("confirm-body"), ...body.map((b) => (typeof b === "string" ? h("p", {}, b) : b)));
  return new Promise((resolve) => {
    dialog.addEventListener("close", () => resolve(dialog.returnValue === "ok"), { once: true });
    dialog.returnValue = "cancel";
    dialog.showModal();
    document.getElementById("confirm-ok").focus();
  });
}

/**
 * Show an ApiError in `form`: every 422 item at the control whose data-field (or name) is the field
 * it names, marked aria-invalid; the rest (and 409s etc.) in the form's status slot.
 */
export function showApiError(form, err, statusEl = form.querySelector(".status-msg")) {
  clearErrors(form);
  if (!(err instanceof ApiError)) {
    if (statusEl) say(statusEl, String(err.message || err), "error");
    return;
  }
  const unplaced = [];
  for (const f of err.fields) {
    const slot = findFieldSlot(form, f.field);
    if (slot) {
      slot.error.textContent = f.message;
      slot.error.hidden = false;
      slot.control?.setAttribute("aria-invalid", "true");
    } else unplaced.push(f.message);
  }
  const text = err.fields.length ? unplaced.join("; ") : err.message;
  if (statusEl) say(statusEl, text ? `${err.status}: ${text}` : "", "error");
  const first = form.querySelector('[aria-invalid="true"]');
  if (first) first.focus();
}

function findFieldSlot(form, field) {
  if (!field) return null;
  for (const candidate of [field, field.replace(/^body\./, "")]) {
    const error = form.querySelector(`.field-error[data-error-for="${CSS.escape(candidate)}"]`);
    if (error) {
      const control = form.querySelector(`[data-field="${CSS.escape(candidate)}"], [name="${CSS.escape(candidate)}"]`);
      return { error, control };
    }
  }
  return null;
}

/** Show `message` at the field named `field` (client-side checks use the API's wording). */
export function markFieldError(form, fieldName, message) {
  const slot = findFieldSlot(form, fieldName);
  if (!slot) return false;
  slot.error.textContent = message;
  slot.error.hidden = false;
  slot.control?.setAttribute("aria-invalid", "true");
  slot.control?.focus();
  return true;
}

export function clearErrors(form) {
  for (const e of form.querySelectorAll(".field-error")) {
    e.hidden = true;
    e.textContent = "";
  }
  for (const c of form.querySelectorAll('[aria-invalid="true"]')) c.removeAttribute("aria-invalid");
  const status = form.querySelector(".status-msg");
  if (status) say(status, "");
}

/** A button shown only to users holding `role` (a viewer sees no button it cannot use). */
export function commandButton(role, label, attrs, onclick) {
  if (!store.can(role)) return null;
  return h("button", { type: "button", ...attrs, onclick }, label);
}

/** A status line (role=status) for results of commands. */
export function statusLine(testid) {
  const el = h("div.status-msg", { role: "status", "aria-live": "polite", testid });
  el.hidden = true;
  return el;
}

/** Run `fn` with `button` disabled; errors go to `statusEl` (or the form). */
export async function busy(button, fn) {
  if (button) button.disabled = true;
  try {
    return await fn();
  } finally {
    if (button) button.disabled = false;
  }
}

export const PRIORITY_WORD = { urgent: "Urgent", critical: "Critical", high: "High", medium: "Medium", low: "Low" };

/** Priority as shape + colour + word (never colour alone). */
export function priorityTag(priority, cleared = false) {
  return h("span.prio", { dataset: { priority: priority || "low", cleared: String(cleared) } }, PRIORITY_WORD[priority] || priority || "—");
}
