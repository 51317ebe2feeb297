// Time formatting for the timeline and the trials table. Pure functions, no state.

const clock = new Intl.DateTimeFormat(undefined,
  { hour: "2-digit", minute: "2-digit", second: "2-digit", fractionalSecondDigits: 1, hourCycle: "h23" });
const dateTime = new Intl.DateTimeFormat(undefined,
  { month: "short", day: "numeric", hour: "2-digit", minute: "2-digit", hourCycle: "h23" });
const timeOnly = new Intl.DateTimeFormat(undefined, { hour: "2-digit", minute: "2-digit", hourCycle: "h23" });

/**
 * Server event times are ms since server start. Once telemetry has shown the offset
 * (`Date.now() - t_ms`) they can be shown as clock times; until then as seconds since start.
 */
export function formatServerTime(tMs, offsetMs) {
  if (offsetMs == null) return `${(tMs / 1000).toFixed(1)} s`;
  return clock.format(new Date(offsetMs + tMs));
}

/** A wall-clock time in ms since the epoch: the time alone if it is today, else with the date. */
export function formatWallTime(ms) {
  const d = new Date(ms);
  return d.toDateString() === new Date().toDateString() ? timeOnly.format(d) : dateTime.format(d);
}
