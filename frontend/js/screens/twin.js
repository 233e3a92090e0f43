import { h } from "../dom.js";
export function mount(el) { el.append(h("p", {}, "todo")); }
