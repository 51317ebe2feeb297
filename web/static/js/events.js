// The events timeline: the latest events (touch, slip, force steps, faults, saved grasps …),
// newest first, with clock times once telemetry has shown the server's clock.

import { $ } from "./dom.js";
import { formatServerTime } from "./format.js";

const MAX_EVENTS = 50;
const EVENT_KINDS = new Set(["state", "touch", "slip", "force_step", "fault", "grasp_saved", "info", "alarm"]);

const timeline = {
  keys: new Set(),        // the events shown, so that replays are skipped
  serverOffsetMs: null,   // Date.now() - server t_ms, to show event clock times
};

/** Learns the server's clock from a telemetry time (ms since server start). */
export function syncClock(tMs) {
  timeline.serverOffsetMs = Date.now() - tMs;
}

/**
 * Shows an event. Returns its kind (unknown kinds count as "info"), or null when it was
 * already shown: the server may replay recent events after a reconnect.
 */
export function addEvent(e) {
  if (!e) return null;
  const kind = EVENT_KINDS.has(e.kind) ? e.kind : "info";
  const key = `${e.t_ms}|${kind}|${e.message}`;
  if (timeline.keys.has(key)) return null;
  addEventRow(e, kind, key);
  return kind;
}

function addEventRow(e, kind, key) {
  const list = $("events");
  list.querySelector(".ev-empty")?.remove();
  const li = document.createElement("li");
  li.className = `ev ev-${kind}`;
  li.dataset.key = key;
  const time = document.createElement("time");
  time.textContent = formatServerTime(e.t_ms, timeline.serverOffsetMs);
  const tag = document.createElement("span");
  tag.className = "ev-kind";
  tag.textContent = kind.replace("_", " ");
  const msg = document.createElement("span");
  msg.className = "ev-msg";
  msg.textContent = e.message ?? "";
  li.append(time, tag, msg);
  if (e.current_ma != null) {
    const cur = document.createElement("span");
    cur.className = "ev-current num";
    cur.textContent = `${e.current_ma} mA`;
    li.append(cur);
  }
  list.prepend(li);
  timeline.keys.add(key);
  while (list.children.length > MAX_EVENTS) {
    timeline.keys.delete(list.lastElementChild.dataset.key);
    list.lastElementChild.remove();
  }
}
