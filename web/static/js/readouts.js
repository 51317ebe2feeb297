// The read-only views of telemetry: the state badge, fault and sensor alarms, the grasp facts,
// the current readout, the touch and slip bars, and the status bar's timings and hardware.

import { $, setText } from "./dom.js";

const STATES = new Set(["idle", "closing", "touching", "holding", "regrip", "releasing", "fault"]);

/** `settings` is the form's loaded settings, for the thresholds when the telemetry lacks them. */
export function renderTelemetry(t, settings) {
  renderState(t);
  renderCurrent(t);
  renderProbabilities(t, t.settings ?? settings ?? {});
  renderFooter(t);
}

function renderState(t) {
  const badge = $("state");
  setText(badge, t.state);
  const cls = `state-badge state-${STATES.has(t.state) ? t.state : "unknown"}`;
  if (badge.className !== cls) badge.className = cls;
  const fault = $("fault");
  setText(fault, t.fault ?? "");
  fault.hidden = !t.fault;
  const alarm = $("sensor-alarm");
  setText(alarm, t.sensor_alarm ?? "");
  alarm.hidden = !t.sensor_alarm;
  // Records the database could not keep up with: the finger works on, the record is incomplete.
  const lost = $("records-alarm");
  setText(lost, t.records_lost > 0
    ? `${t.records_lost} record(s) of this session could not be saved: the database is not keeping up. Check the disk and the service log.`
    : "");
  lost.hidden = !(t.records_lost > 0);
  const recording = $("recording-alarm");
  setText(recording, t.recording_alarm ?? "");
  recording.hidden = !t.recording_alarm;
  setText($("grasp-id"), t.grasp_id != null ? `#${t.grasp_id}` : "—");
  setText($("closure"), `${Math.round((t.closure ?? 0) * 100)} %`);
  setText($("contact"), t.in_contact ? "yes" : "no");
  setText($("slips"), String(t.slip_count ?? 0));
  setText($("peak"), `${t.peak_current_ma ?? 0} mA`);
}

function renderCurrent(t) {
  setText($("current"), String(t.present_current_ma));
  setText($("goal"), String(t.goal_current_ma));
  setText($("cap"), t.settings ? String(t.settings.max_current_ma) : "–");
}

function renderProbabilities(t, s) {
  renderBar("touch", t.touch, s.touch_threshold);
  renderBar("slip", t.slip, s.slip_threshold);
  setText($("touch-detector"), t.touch_detector ?? "–");
  setText($("slip-detector"), t.slip_detector ?? "–");
}

function renderBar(name, p, threshold) {
  const value = Math.min(1, Math.max(0, Number(p) || 0));
  const bar = $(`${name}-bar`);
  const rounded = value.toFixed(2);
  if (bar.getAttribute("aria-valuenow") !== rounded) {
    bar.style.setProperty("--value", rounded);
    bar.setAttribute("aria-valuenow", rounded);
  }
  if (threshold != null) bar.style.setProperty("--threshold", String(threshold));
  bar.classList.toggle("over", threshold != null && value >= threshold);
  setText($(`${name}-value`), rounded);
}

function renderFooter(t) {
  const ts = t.tick_stats;
  if (ts) {
    setText($("tick-period"), `${ts.period_ms_median.toFixed(1)} / ${ts.period_ms_p99.toFixed(1)} / ${ts.period_ms_max.toFixed(1)} ms (median/p99/max)`);
    setText($("tick-busy"), `${ts.busy_ms_median.toFixed(2)} / ${ts.busy_ms_p99.toFixed(2)} ms`);
    setText($("tick-overruns"), String(ts.overruns));
    $("tick-overruns").classList.toggle("warn", ts.overruns > 0);
  }
  const l = t.latency;
  if (l && l.frames > 0) {
    const ms = (m, p) => `${m.toFixed(1)} / ${p.toFixed(1)} ms`;
    const servo = l.capture_to_servo_ms_median == null ? "–" : ms(l.capture_to_servo_ms_median, l.capture_to_servo_ms_p99);
    // The reflex from the physical slip onset to the raised grip, where the sensor knows the
    // truth (the simulator); the other two count from the capture of a frame.
    const reflex = l.slip_reaction_ms_median == null ? "" : ` · slip onset → grip ${ms(l.slip_reaction_ms_median, l.slip_reaction_ms_p99)}`;
    setText($("latency"), `from capture: decision ${ms(l.capture_to_decision_ms_median, l.capture_to_decision_ms_p99)} · servo ${servo}${reflex}`);
    setText($("rating"), `${ms(l.perception_ms_median, l.perception_ms_p99)} · ${l.frames_dropped} skipped`);
    $("rating").classList.toggle("warn", l.frames_dropped > 0);
  }
  setText($("hw-sensor"), t.sensor ?? "–");
  setText($("hw-servo"), t.servo ?? "–");
}
