// Field errors in forms: marking the field the user (or the server) got wrong, and showing
// API errors as notices, beside the field they name when it is in the form.

import { showNotice } from "./notices.js";

/** Shows an API error as a notice, and also beside the field it names if that field is in `form`. */
export function reportError(err, form) {
  if (form && err.field) markInvalid(form, err.field, err.message);
  showNotice(err.message || String(err), "error", err.code === "network" ? "network" : "");
}

export function markInvalid(form, field, message) {
  const ctl = form.elements.namedItem(field);
  const target = ctl instanceof RadioNodeList ? ctl[0]?.closest("fieldset") : ctl;
  if (target) {
    // Focus only the first bad field, so several client-side errors don't fight over focus.
    const first = !form.querySelector(".invalid");
    target.classList.add("invalid");
    if (!(ctl instanceof RadioNodeList)) {
      target.setAttribute("aria-invalid", "true");
      if (first) target.focus();
    }
  }
  for (const span of form.querySelectorAll("[data-error-for]")) {
    if (span.dataset.errorFor === field) span.textContent = message;
  }
}

/** Clears the marks of one field, or of the whole form. */
export function clearInvalid(form, field = null) {
  for (const el of form.querySelectorAll(".invalid")) {
    if (field && el.name !== field && !el.querySelector?.(`[name="${field}"]`)) continue;
    el.classList.remove("invalid");
    el.removeAttribute("aria-invalid");
  }
  for (const span of form.querySelectorAll("[data-error-for]")) {
    if (!field || span.dataset.errorFor === field) span.textContent = "";
  }
}

/** Clears a field's mark as soon as it is edited. */
export function clearOnEdit(form, eventName = "input") {
  form.addEventListener(eventName, (ev) => clearInvalid(form, ev.target.name));
}
