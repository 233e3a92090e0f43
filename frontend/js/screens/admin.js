// Users & API keys (admin): accounts and roles, MES keys (shown once, revocable).

import { del, get, patch, post } from "../api.js";
import { field, fmtTime, h, replace, say } from "../dom.js";
import { clearErrors, confirmDialog, showApiError, statusLine } from "../ui.js";

const ROLES = ["viewer", "operator", "engineer", "admin"];
const roleSelect = (id, value, roles = ROLES) => h("select", { id, name: "role" }, roles.map((r) => h("option", { value: r, selected: r === value }, r)));

function usersPanel(el) {
  const status = statusLine("users-status");
  const table = h("div.scroll", {});
  const username = h("input", { id: "nu-name", name: "username", autocomplete: "off", testid: "new-user-name" });
  const password = h("input", { id: "nu-pass", name: "password", type: "password", autocomplete: "new-password", testid: "new-user-password" });
  const role = roleSelect("nu-role", "viewer");
  role.dataset.testid = "new-user-role";
  const create = h("form.row", { novalidate: true, testid: "new-user-form" },
    field("User name", username), field("Password (≥ 8 characters)", password), field("Role", role),
    h("button.primary", { type: "submit", testid: "new-user-create" }, "Create user"));
  el.append(h("section.panel.stack", { "aria-label": "Users" }, h("h2", {}, "Users"), create, status, table));

  async function load() {
    try {
      const users = await get("/users");
      replace(table, h("table.data", { testid: "users-table" },
        h("thead", {}, h("tr", {}, ["User", "Role", "Active", "Last login", ""].map((c) => h("th", { scope: "col" }, c)))),
        h("tbody", {}, users.map((u) => {
          const sel = roleSelect(`role-${u.id}`, u.role);
          sel.setAttribute("aria-label", `role of ${u.username}`);
          const active = h("input", { type: "checkbox", checked: u.active, id: `active-${u.id}`, "aria-label": `${u.username} active` });
          const act = (fn) => async () => {
            try {
              await fn();
              say(status, "Saved.", "info");
              load();
            } catch (err) {
              say(status, err.message, "error");
              load();
            }
          };
          sel.addEventListener("change", act(() => patch(`/users/${u.id}`, { role: sel.value })));
          active.addEventListener("change", act(() => patch(`/users/${u.id}`, { active: active.checked })));
          const setPassword = async () => {
            const pw = h("input", { type: "password", id: "set-pw", name: "password", autocomplete: "new-password" });
            if (await confirmDialog(`New password for ${u.username}`, field("Password (≥ 8 characters)", pw))) await act(() => patch(`/users/${u.id}`, { password: pw.value }))();
          };
          const remove = async () => {
            if (await confirmDialog("Delete user", `Delete ${u.username}? Their sessions end at once.`)) await act(() => del(`/users/${u.id}`))();
          };
          return h("tr", {}, h("td", {}, u.username), h("td", {}, sel), h("td", {}, active), h("td", {}, fmtTime(u.last_login_at)),
            h("td", {}, h("button.small", { type: "button", onclick: setPassword }, "Set password…"),
              h("button.small", { type: "button", onclick: remove }, "Delete…")));
        }))));
    } catch (err) {
      say(status, err.message, "error");
    }
  }
  create.addEventListener("submit", async (e) => {
    e.preventDefault();
    clearErrors(create);
    try {
      await post("/users", { username: username.value.trim(), password: password.value, role: role.value });
      password.value = "";
      say(status, `User ${username.value} created.`, "info");
      load();
    } catch (err) {
      showApiError(create, err, status);
    }
  });
  load();
}

function keysPanel(el) {
  const status = statusLine("keys-status");
  const table = h("div.scroll", {});
  const shown = h("div", { role: "status", "aria-live": "polite" });
  const name = h("input", { id: "nk-name", name: "name", testid: "new-key-name" });
  const role = roleSelect("nk-role", "operator", ROLES.slice(0, 3));
  const create = h("form.row", { novalidate: true }, field("Key name (e.g. the MES)", name), field("Role", role),
    h("button.primary", { type: "submit", testid: "new-key-create" }, "Create key"));
  el.append(h("section.panel.stack", { "aria-label": "API keys" }, h("h2", {}, "API keys"),
    h("p.muted", {}, "For MES and other programs: sent as the X-API-Key header. The secret is shown once."), create, shown, status, table));
  async function load() {
    try {
      const keys = await get("/api-keys");
      replace(table, keys.length ? h("table.data", { testid: "keys-table" },
        h("thead", {}, h("tr", {}, ["Name", "Prefix", "Role", "Created", "Last used", "Revoked", ""].map((c) => h("th", { scope: "col" }, c)))),
        h("tbody", {}, keys.map((k) => h("tr", {}, h("td", {}, k.name), h("td", {}, k.prefix), h("td", {}, k.role),
          h("td", {}, fmtTime(k.created_at)), h("td", {}, fmtTime(k.last_used_at)), h("td", {}, fmtTime(k.revoked_at)),
          h("td", {}, k.revoked_at ? null : h("button.small", { type: "button", onclick: async () => {
            if (!(await confirmDialog("Revoke key", `Revoke ${k.name}? Programs using it are refused from now on.`))) return;
            try {
              await del(`/api-keys/${k.id}`);
              load();
            } catch (err) {
              say(status, err.message, "error");
            }
          } }, "Revoke…")))))) : h("p.muted", {}, "No API keys."));
    } catch (err) {
      say(status, err.message, "error");
    }
  }
  create.addEventListener("submit", async (e) => {
    e.preventDefault();
    clearErrors(create);
    try {
      const k = await post("/api-keys", { name: name.value.trim(), role: role.value });
      replace(shown, h("div.notice", {}, h("strong", {}, `Key for ${k.name} (copy it now, it is not shown again): `), h("code", { testid: "new-key-secret" }, k.key)));
      load();
    } catch (err) {
      showApiError(create, err, status);
    }
  });
  load();
}

export function mount(el) {
  const grid = h("div.grid.cols-2", {});
  el.append(grid);
  usersPanel(grid);
  keysPanel(grid);
}
