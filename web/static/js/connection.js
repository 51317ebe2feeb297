// Shows the live link's status: the pill on the sensor card, the status bar, and the dimmed
// readouts while offline.

import { $, setText } from "./dom.js";
import { announce, clearNotices } from "./notices.js";

export const CONN_TEXT = { live: "live", reconnecting: "reconnecting…", connecting: "connecting…" };

export function showConnection(status) {
  const text = CONN_TEXT[status];
  for (const el of [$("conn"), $("link")]) {
    setText(el, text);
    el.classList.remove("conn-live", "conn-reconnecting", "conn-connecting");
    el.classList.add(`conn-${status}`);
  }
  document.body.classList.toggle("offline", status !== "live");
  // The network notices no longer apply once the link is back.
  if (status === "live") clearNotices("network");
  announce(`Connection ${text}`);
}
