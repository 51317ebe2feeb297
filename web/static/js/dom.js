// Small DOM helpers that every panel uses.

/** The element with this id, or null. */
export const $ = (id) => document.getElementById(id);

/** Sets textContent only when it changes: telemetry arrives at 25 Hz, and this skips needless layout work. */
export function setText(el, text) {
  if (el && el.textContent !== text) el.textContent = text;
}

/** A <select>'s value as an id: "" (the "none" option) is null. */
export function idOrNull(value) {
  return value === "" || value == null ? null : Number(value);
}
