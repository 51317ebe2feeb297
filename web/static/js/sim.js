// The simulator panel (only on the page when the server runs the simulator): pour water into
// the held object, or set its mass and friction.

import { api } from "./api.js";
import { $, setText } from "./dom.js";
import { showNotice } from "./notices.js";
import { clearInvalid, reportError } from "./validation.js";

export function initSimPanel() {
  if (!$("sim-panel")) return;
  const show = (r) => {
    setText($("sim-result"), `Simulated object: ${r.object_mass_g} g, friction ${Number(r.friction).toFixed(2)}`);
    const f = $("sim-object-form");
    f.elements.mass_g.value = String(r.object_mass_g);
    f.elements.friction.value = String(r.friction);
  };
  $("sim-pour-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    const grams = Number(form.elements.grams.value);
    if (!(grams > 0)) return showNotice("Enter how many grams of water to pour (more than 0).");
    try { show(await api("POST", "/sim/pour", { grams })); } catch (e) { reportError(e, form); }
  });
  $("sim-object-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const f = ev.currentTarget;
    clearInvalid(f);
    const body = { mass_g: Number(f.elements.mass_g.value), friction: Number(f.elements.friction.value) };
    try { show(await api("PUT", "/sim/object", body)); } catch (e) { reportError(e, f); }
  });
}
