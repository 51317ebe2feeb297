//! What the control thread tells the rest: the events it notes, the records it queues for the
//! database, the grasp's recording and the telemetry it publishes.

use super::*;

impl Controller {
    pub(super) fn t_ms(&self, now: Instant) -> u64 {
        now.saturating_duration_since(self.epoch).as_millis() as u64
    }

    /// Logs, broadcasts and (during a grasp) records an event of the controller's own.
    pub(super) fn note(&mut self, now: Instant, kind: EventKind, message: String) {
        tracing::warn!("{message}");
        let grasp_id = self.grasp.map(|g| g.id);
        if let Some(id) = grasp_id {
            self.records.push(Record::Event {
                grasp_id: id,
                at_ms: unix_ms_now(),
                kind,
                message: message.clone(),
                current: None,
            });
        }
        let _ = self.ch.events.send(Event { t_ms: self.t_ms(now), grasp_id, kind, message, current_ma: None });
    }

    /// Publishes the machine's events and records a grasp that ended.
    pub(super) fn flush(&mut self, now: Instant) {
        let t_ms = self.t_ms(now);
        let grasp_id = self.grasp.map(|g| g.id);
        let at_ms = unix_ms_now();
        for e in self.machine.drain_events() {
            if e.kind == EventKind::Fault {
                tracing::error!("{}", e.message);
            } else {
                tracing::debug!("{}", e.message);
            }
            if let Some(id) = grasp_id {
                self.records.push(Record::Event {
                    grasp_id: id,
                    at_ms,
                    kind: e.kind,
                    message: e.message.clone(),
                    current: e.current,
                });
            }
            let _ =
                self.ch.events.send(Event { t_ms, grasp_id, kind: e.kind, message: e.message, current_ma: e.current });
        }
        if let Some(reason) = self.machine.take_ended() {
            self.record_end(reason);
        }
    }

    /// Hands a frame of the grasp in progress to the recorder (never waits).
    pub(super) fn record_frame(&mut self, frame: &Arc<Frame>) {
        let (Some(r), Some(g)) = (self.recorder.as_mut(), self.grasp) else { return };
        let p = self.percept;
        let telemetry = FrameTelemetry {
            seq: frame.seq,
            t_ms: frame.captured.saturating_duration_since(self.epoch).as_millis() as u64,
            state: self.machine.state(),
            goal_current_ma: self.machine.goal().current,
            present_current_ma: self.status.present_current,
            closure: self.status.closure,
            touch: p.touch,
            slip: p.slip,
            in_contact: p.in_contact,
            slipping: p.slipping,
        };
        r.frame(g.id, frame, telemetry);
    }

    /// Records the end of the grasp in progress, if any.
    pub(super) fn record_end(&mut self, reason: EndReason) {
        if let Some(grasp) = self.grasp.take() {
            if let Some(r) = self.recorder.as_mut() {
                r.end(grasp.id);
            }
            self.records.push(Record::GraspEnded {
                id: grasp.id,
                at_ms: unix_ms_now(),
                reason,
                peak_current: self.machine.peak_current(),
                slip_count: self.machine.slip_count(),
            });
        }
    }

    /// Publishes the latest telemetry (never blocks).
    pub(in crate::control) fn publish(&self) {
        self.ch.telemetry.send_replace(self.telemetry());
    }

    pub(super) fn telemetry(&self) -> Telemetry {
        let now = self.clock.now();
        let (touch_detector, slip_detector) = self.rating.detector_names();
        Telemetry {
            tick: self.tick,
            t_ms: self.t_ms(now),
            state: self.machine.state(),
            fault: self.machine.fault_reason().map(str::to_string),
            sensor_alarm: self.sensor.alarm().map(str::to_string),
            records_lost: self.records.dropped(),
            recording_alarm: self.recorder.as_ref().and_then(TrialRecorder::alarm),
            grasp_id: self.grasp.map(|g| g.id),
            object_id: self.grasp.and_then(|g| g.object_id),
            patient_id: self.grasp.and_then(|g| g.patient_id),
            goal_current_ma: self.machine.goal().current,
            present_current_ma: self.status.present_current,
            closure: self.status.closure,
            temperature_c: self.status.temperature_c,
            touch: self.percept.touch,
            slip: self.percept.slip,
            in_contact: self.percept.in_contact,
            slip_count: self.machine.slip_count(),
            peak_current_ma: self.machine.peak_current(),
            frame_seq: self.last_frame.as_ref().map(|f| f.seq),
            frame_age_ms: self
                .last_frame
                .as_ref()
                .map(|f| now.saturating_duration_since(f.captured).as_secs_f64() * 1e3),
            tick_stats: self.tick_stats,
            latency: self.latency_stats,
            sensor: self.rating.source_name().to_string(),
            servo: self.actuator.name().to_string(),
            touch_detector,
            slip_detector,
            settings: self.machine.settings().clone(),
            button: self.button.clone(),
        }
    }
}
