// The control lease, on a therapist's or admin's dashboard: who holds it (polled every 2 s),
// the banner that names another holder with its "Take over" button, the forms it locks while
// another holds it, and the notice when another took it from this page. A free lease needs
// nothing here: the first control action takes it.

import { api } from "./api.js";
import { $, setText } from "./dom.js";
import { formatWallTime } from "./format.js";
import { showNotice } from "./notices.js";
import { reportError } from "./validation.js";

const POLL_MS = 2000;

const lease = {
  last: null,          // the last answer of GET /lease (or POST /lease)
  polling: false,
  onChange: () => {},
};

/** Starts polling. `onChange(answer, heldBy)` gets every answer, and the other holder's name (null when it is free or ours). */
export function initLease({ onChange }) {
  lease.onChange = onChange;
  $("take-over").addEventListener("click", takeOver);
  poll();
  setInterval(poll, POLL_MS);
}

async function poll() {
  if (lease.polling) return;
  lease.polling = true;
  try {
    show(await api("GET", "/lease"));
  } catch {
    // Keep the last answer: the connection status already says when the server is away.
  } finally {
    lease.polling = false;
  }
}

function show(answer) {
  const before = lease.last;
  lease.last = answer;
  const heldBy = answer.holder && !answer.mine ? answer.holder.name : null;
  if (before?.mine && heldBy) showNotice(`${heldBy} took over control`, "status");
  $("lease-banner").hidden = heldBy == null;
  if (heldBy) {
    setText($("lease-holder"), heldBy);
    setText($("lease-since"), ` since ${formatWallTime(answer.holder.since_ms)}`);
  }
  for (const f of document.querySelectorAll("fieldset[data-needs-lease]")) f.disabled = heldBy != null;
  lease.onChange(answer, heldBy);
}

async function takeOver(ev) {
  const button = ev.currentTarget;
  button.disabled = true;
  try {
    show(await api("POST", "/lease", { take_over: true }));
  } catch (e) {
    reportError(e);
  } finally {
    button.disabled = false;
  }
}
