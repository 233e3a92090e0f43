// Recipes: the list, an editor built from the recipe's own fields (the API's 422 messages appear at
// the field they name), versions with a side-by-side diff, clone.

import { get, post, put } from "../api.js";
import { field, fmtTime, h, replace, say } from "../dom.js";
import { allowed } from "../perms.js";
import { busy, clearErrors, showApiError, statusLine } from "../ui.js";

const SERVER_FIELDS = new Set(["id", "version", "created_at", "created_by", "updated_at", "used", "builtin"]);

/** One input for a scalar at `path` (e.g. "profile[0].tension_n"); its error slot names the same path. */
function scalarInput(path, value, label) {
  let control;
  if (typeof value === "boolean") {
    control = h("input", { type: "checkbox", checked: value });
    control.dataset.type = "bool";
  } else if (typeof value === "number") {
    control = h("input", { type: "number", step: "any", value: String(value) });
    control.dataset.type = "number";
  } else {
    control = h("input", { type: "text", value: value ?? "" });
    control.dataset.type = value === null ? "nullable" : "text";
  }
  control.dataset.field = path;
  control.name = path;
  control.id = `r-${path.replace(/[^A-Za-z0-9]/g, "-")}`;
  control.dataset.testid = `recipe-field-${path}`;
  return field(label, control, { errorFor: path });
}

function readControl(c) {
  if (c.dataset.type === "bool") return c.checked;
  if (c.dataset.type === "number") return c.value === "" ? null : Number(c.value);
  if (c.dataset.type === "nullable") return c.value === "" ? null : c.value;
  return c.value;
}

function groupError(path) {
  const e = h("div.field-error", { role: "alert", dataset: { errorFor: path } });
  e.hidden = true;
  return e;
}

/** The editor form of a recipe body; `read()` gives the body back from the inputs. */
function editor(recipe, { readOnly }) {
  const body = Object.fromEntries(Object.entries(recipe).filter(([k]) => !SERVER_FIELDS.has(k)));
  const form = h("form.stack", { novalidate: true, testid: "recipe-editor" });
  const top = h("div.row", {});
  const groups = h("div.grid.cols-2", {});
  for (const [key, value] of Object.entries(body)) {
    if (key === "profile") continue;
    if (value !== null && typeof value === "object" && !Array.isArray(value)) {
      const fs = h("fieldset.panel", {}, h("legend", {}, key), groupError(key));
      const row = h("div.row", {});
      for (const [k, v] of Object.entries(value)) {
        if (v !== null && typeof v === "object") {
          const ta = h("textarea.json", { name: `${key}.${k}` }, JSON.stringify(v));
          ta.dataset.field = `${key}.${k}`;
          ta.dataset.type = "json";
          row.append(field(k, ta, { errorFor: `${key}.${k}` }));
        } else row.append(scalarInput(`${key}.${k}`, v, k));
      }
      fs.append(row);
      groups.append(fs);
    } else top.append(scalarInput(key, value, key));
  }
  top.prepend(groupError(""));
  const segKeys = [...new Set((body.profile || []).flatMap((s) => Object.keys(s)))];
  const tbody = h("tbody", {});
  const addRow = (seg, i) => {
    const tr = h("tr", { dataset: { index: i } }, h("td", {}, String(i), groupError(`profile[${i}]`)));
    for (const k of segKeys) tr.append(h("td", {}, scalarInput(`profile[${i}].${k}`, seg[k] ?? null, k)));
    if (!readOnly) tr.append(h("td", {}, h("button.small", { type: "button", onclick: () => { tr.remove(); renumber(); } }, "Remove")));
    tbody.append(tr);
  };
  const renumber = () => {
    [...tbody.children].forEach((tr, i) => {
      tr.dataset.index = i;
      tr.firstChild.firstChild.textContent = String(i);
      for (const c of tr.querySelectorAll("[data-field]")) {
        const k = c.dataset.field.replace(/^profile\[\d+\]\./, "");
        c.dataset.field = c.name = `profile[${i}].${k}`;
      }
      for (const e of tr.querySelectorAll(".field-error")) e.dataset.errorFor = e.dataset.errorFor.replace(/^profile\[\d+\]/, `profile[${i}]`);
    });
  };
  (body.profile || []).forEach(addRow);
  const profile = h("fieldset.panel", {}, h("legend", {}, "profile (segments in order)"), groupError("profile"),
    h("div.scroll", {}, h("table.data", { testid: "recipe-profile" }, tbody)),
    readOnly ? null : h("button.small", { type: "button", onclick: () => {
      const lastSeg = tbody.lastElementChild;
      const seg = {};
      if (lastSeg) for (const c of lastSeg.querySelectorAll("[data-field]")) seg[c.dataset.field.replace(/^profile\[\d+\]\./, "")] = readControl(c);
      addRow(seg, tbody.children.length);
    } }, "Add segment"));
  form.append(top, groups, profile);
  if (readOnly) for (const c of form.querySelectorAll("input, textarea")) c.disabled = true;

  const read = () => {
    const out = {};
    for (const c of form.querySelectorAll("[data-field]")) {
      const path = c.dataset.field;
      const value = c.dataset.type === "json" ? JSON.parse(c.value || "null") : readControl(c);
      const m = path.match(/^profile\[(\d+)\]\.(.+)$/);
      if (m) {
        out.profile = out.profile || [];
        out.profile[Number(m[1])] = { ...(out.profile[Number(m[1])] || {}), [m[2]]: value };
      } else if (path.includes(".")) {
        const [g, k] = path.split(".");
        out[g] = { ...(out[g] || {}), [k]: value };
      } else out[path] = value;
    }
    out.profile = (out.profile || []).filter(Boolean);
    return out;
  };
  return { form, read };
}

/** Two JSON texts side by side, lines that differ marked (a word and a mark, not colour alone). */
function diffView(a, b) {
  const la = JSON.stringify(a, null, 2).split("\n");
  const lb = JSON.stringify(b, null, 2).split("\n");
  const n = Math.max(la.length, lb.length);
  const col = (lines, other) => h("pre", {}, Array.from({ length: n }, (_, i) =>
    h("span", { class: lines[i] !== other[i] ? "chg" : "" }, `${lines[i] ?? ""}\n`)));
  return h("div.diff", { testid: "recipe-diff" }, col(la, lb), col(lb, la));
}

export function mount(el, [selected] = []) {
  const list = h("div.scroll", {});
  const detail = h("div.stack", {});
  const status = statusLine("recipes-status");
  el.append(h("div.grid", { style: null },
    h("div.grid.cols-2", {},
      h("section.panel.stack", { "aria-label": "Recipes" }, h("h2", {}, "Recipes"), status, list),
      h("section.panel.stack", { "aria-label": "Recipe", testid: "recipe-detail" }, detail))));

  async function loadList() {
    try {
      const recipes = await get("/recipes");
      replace(list, h("table.data", { testid: "recipes-table" },
        h("thead", {}, h("tr", {}, ["Name", "Version", "Kind", "Updated", ""].map((c) => h("th", { scope: "col" }, c)))),
        h("tbody", {}, recipes.map((r) => h("tr", { "aria-selected": String(r.name === selected) },
          h("td", {}, r.name), h("td.num", {}, r.version), h("td", {}, r.builtin ? "built-in (read-only)" : "stored"),
          h("td", {}, fmtTime(r.updated_at)),
          h("td", {}, h("a", { href: `#/recipes/${encodeURIComponent(r.name)}`, testid: `recipe-open-${r.name}` }, "Open")))))));
    } catch (err) {
      say(status, err.message, "error");
    }
  }

  async function open(name, version = null) {
    replace(detail, h("p.muted", {}, "Loading…"));
    let recipe;
    let versions;
    try {
      [recipe, versions] = await Promise.all([
        get(version ? `/recipes/${encodeURIComponent(name)}/versions/${version}` : `/recipes/${encodeURIComponent(name)}`),
        get(`/recipes/${encodeURIComponent(name)}/versions`)]);
    } catch (err) {
      replace(detail, h("p.status-msg", { dataset: { kind: "error" } }, err.message));
      return;
    }
    const canEdit = allowed("put", "/recipes/{}") && !recipe.builtin;
    const ed = editor(recipe, { readOnly: !canEdit });
    const formStatus = statusLine("recipe-save-status");
    ed.form.append(formStatus);
    const save = canEdit ? h("button.primary", { type: "submit", testid: "recipe-save" }, "Save as new version") : null;
    if (save) ed.form.append(h("div.row", {}, save));
    ed.form.addEventListener("submit", (e) => {
      e.preventDefault();
      busy(save, async () => {
        clearErrors(ed.form);
        let body;
        try {
          body = ed.read();
        } catch (err) {
          say(formStatus, `not valid JSON: ${err.message}`, "error");
          return;
        }
        try {
          const saved = await put(`/recipes/${encodeURIComponent(name)}`, body);
          say(formStatus, `Saved as version ${saved.version}.`, "info");
          await loadList();
          await open(name);
        } catch (err) {
          showApiError(ed.form, err, formStatus);
        }
      });
    });

    const cloneName = h("input", { id: "clone-name", name: "name", value: `${name}-copy`, testid: "clone-name" });
    const cloneStatus = statusLine("clone-status");
    const cloneForm = allowed("post", "/recipes") ? h("form.row", { novalidate: true, testid: "clone-form" },
      groupError("name"), field("Clone as", cloneName, { errorFor: "name" }),
      h("button", { type: "submit", testid: "clone-button" }, "Clone"), cloneStatus) : null;
    if (cloneForm) {
      cloneForm.addEventListener("submit", async (e) => {
        e.preventDefault();
        clearErrors(cloneForm);
        try {
          const created = await post("/recipes", { ...recipe, name: cloneName.value.trim() });
          await loadList();
          location.hash = `#/recipes/${encodeURIComponent(created.name)}`;
        } catch (err) {
          showApiError(cloneForm, err, cloneStatus);
        }
      });
    }

    const va = h("select", { id: "diff-a", testid: "diff-a" }, versions.map((v) => h("option", { value: v.version }, `v${v.version}`)));
    const vb = h("select", { id: "diff-b", testid: "diff-b" }, versions.map((v) => h("option", { value: v.version }, `v${v.version}`)));
    if (versions.length > 1) {
      va.value = String(versions[versions.length > 1 ? 1 : 0].version);
      vb.value = String(versions[0].version);
    }
    const diffBox = h("div", {});
    const showDiff = async () => {
      try {
        const [a, b] = await Promise.all([va.value, vb.value].map((v) => get(`/recipes/${encodeURIComponent(name)}/versions/${v}`)));
        const strip = (r) => Object.fromEntries(Object.entries(r).filter(([k]) => !["id", "created_at", "updated_at", "used", "version", "created_by"].includes(k)));
        replace(diffBox, diffView(strip(a), strip(b)));
      } catch (err) {
        replace(diffBox, h("p.status-msg", { dataset: { kind: "error" } }, err.message));
      }
    };

    replace(detail,
      h("h2", { testid: "recipe-title" }, `${recipe.name} v${recipe.version}`),
      h("p.muted", {}, recipe.builtin ? "Built-in recipe: read-only. Clone it to change it." :
        recipe.used ? "This version has been used by a run (immutable); saving makes a new version." : "Saving makes a new version."),
      ed.form,
      cloneForm,
      h("section.stack", { "aria-label": "Versions" }, h("h3", {}, "Versions"),
        h("table.data", { testid: "recipe-versions" }, h("tbody", {}, versions.map((v) =>
          h("tr", {}, h("td", {}, `v${v.version}`), h("td", {}, fmtTime(v.created_at)), h("td", {}, v.created_by),
            h("td", {}, v.used ? "used by a run" : ""),
            h("td", {}, h("button.small", { type: "button", onclick: () => open(name, v.version) }, "View")))))),
        versions.length > 1 ? h("div.row", {}, field("Left", va), field("Right", vb),
          h("button", { type: "button", testid: "diff-button", onclick: showDiff }, "Compare")) : h("p.muted", {}, "One version only."),
        diffBox));
  }

  loadList();
  if (selected) open(selected);
  else replace(detail, h("p.muted", {}, "Open a recipe to see and edit it."));
}
