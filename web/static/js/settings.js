// The grip settings form: loaded from the server, following changes made elsewhere, and saving
// only the fields that were changed here.

import { api } from "./api.js";
import { $ } from "./dom.js";
import { announce, flash } from "./notices.js";
import { clearInvalid, markInvalid, reportError } from "./validation.js";

const NUMBER_FIELDS = ["approach_current_ma", "initial_current_ma", "force_step_ma",
  "max_current_ma", "refractory_ms", "touch_threshold", "slip_threshold"];
const CHOICE_FIELDS = ["force_policy"];
const SETTINGS_FIELDS = [...NUMBER_FIELDS, ...CHOICE_FIELDS];

const settings = {
  loaded: null,   // the values currently loaded into the form
  dirty: false,   // edited here since they were loaded
  saving: false,
};

export function initSettings() {
  const form = $("settings-form");
  form.addEventListener("submit", saveSettings);
  form.addEventListener("input", (ev) => { settings.dirty = true; clearInvalid(form, ev.target.name); });
  $("settings-revert").addEventListener("click", () => {
    clearInvalid(form);
    if (settings.loaded) fillSettings(settings.loaded);
  });
}

/** The settings loaded into the form (null until they are). */
export function loadedSettings() {
  return settings.loaded;
}

export async function loadSettings() {
  fillSettings(await api("GET", "/settings"));
}

function fillSettings(s) {
  const form = $("settings-form");
  for (const f of SETTINGS_FIELDS) if (s[f] != null) form.elements[f].value = String(s[f]);
  settings.loaded = { ...s };
  settings.dirty = false;
}

/** Follows changes made elsewhere (another colleague's browser), but never overwrites what someone is typing. */
export function syncSettings(s) {
  if (!s || !settings.loaded || settings.dirty || settings.saving) return;
  if (SETTINGS_FIELDS.some((f) => s[f] !== settings.loaded[f])) fillSettings(s);
}

/** Collects only the fields that changed, so we don't overwrite a colleague's concurrent edit to other fields. */
function readSettingsChanges(form) {
  const changes = {};
  const errors = [];
  for (const f of CHOICE_FIELDS) {
    const v = form.elements[f].value;
    if (!settings.loaded || v !== settings.loaded[f]) changes[f] = v;
  }
  for (const f of NUMBER_FIELDS) {
    const raw = form.elements[f].value.trim();
    const v = Number(raw);
    const isThreshold = f.endsWith("_threshold");
    if (raw === "" || !Number.isFinite(v)) errors.push([f, "Enter a number."]);
    else if (!isThreshold && (!Number.isInteger(v) || v < 0)) errors.push([f, "Enter a whole number, 0 or more."]);
    else if (isThreshold && (v < 0 || v > 1)) errors.push([f, "Enter a value between 0 and 1."]);
    else if (!settings.loaded || v !== settings.loaded[f]) changes[f] = v;
  }
  return { changes, errors };
}

async function saveSettings(ev) {
  ev.preventDefault();
  const form = ev.currentTarget;
  const status = $("settings-status");
  clearInvalid(form);
  const { changes, errors } = readSettingsChanges(form);
  if (errors.length) {
    errors.forEach(([f, m]) => markInvalid(form, f, m));
    return flash(status, "Fix the highlighted fields", false);
  }
  if (!Object.keys(changes).length) {
    settings.dirty = false; // typed back to the saved values: follow remote changes again
    return flash(status, "No changes to save");
  }
  settings.saving = true;
  try {
    fillSettings(await api("PUT", "/settings", changes));
    flash(status, "Saved ✓");
    announce("Settings saved");
  } catch (e) {
    reportError(e, form);
    flash(status, "Not saved", false);
  } finally {
    settings.saving = false;
  }
}
