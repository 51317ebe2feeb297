//! The commands the control thread takes between ticks: start, release, e-stop, the button's
//! presses and the settings, each answered after the state it changes is published.

use super::*;

impl Controller {
    pub(super) fn handle(&mut self, cmd: Command, now: Instant) {
        match cmd {
            // State-changing commands publish before they answer, so a client that reads the
            // state after the answer sees the change.
            Command::StartGrasp { object_id, patient_id, reply } => {
                let result = self.start(now, object_id, patient_id);
                self.publish();
                let _ = reply.send(result);
            }
            Command::Release { reply } => {
                self.machine.release(now);
                self.publish();
                let _ = reply.send(Ok(()));
            }
            Command::Button { press, reply } => {
                let outcome = self.button(now, press);
                self.button.last_press_t_ms = Some(self.t_ms(now));
                self.button.last_press = Some(format!("{}: {outcome}", press.as_str()));
                self.publish();
                let _ = reply.send(Ok(outcome));
            }
            Command::ButtonLink { link, reply } => {
                if let Some(was) = &link.changed_from {
                    let alarm = format!(
                        "a different device is now the patient's button: {} (it was {was}); check that it is the \
                         patient's, and name it in [trigger] device by its path",
                        link.detail
                    );
                    self.note(now, EventKind::Alarm, alarm.clone());
                    self.button.alarm = Some(alarm);
                } else if link.connected {
                    if self.button.alarm.take().is_some() {
                        self.note(now, EventKind::Info, format!("the patient's button is back ({})", link.detail));
                    }
                } else if self.button.connected {
                    let alarm = format!("the patient's button is unplugged ({}): plug it back in", link.detail);
                    self.note(now, EventKind::Alarm, alarm.clone());
                    self.button.alarm = Some(alarm);
                }
                self.button.configured = true;
                (self.button.connected, self.button.detail) = (link.connected, link.detail);
                self.publish();
                let _ = reply.send(Ok(()));
            }
            Command::UpdateSettings { settings, reply } => {
                self.machine.apply_settings(settings);
                self.publish();
                let _ = reply.send(Ok(()));
            }
            Command::Shutdown => unreachable!("handled by step"),
        }
    }

    /// Every e-stop pressed since the last look: torque off now, not at the end of the tick, and
    /// each answered with whether the servo took it and how many ticks it waited.
    pub(super) fn take_estops(&mut self, now: Instant) {
        let mut written = None;
        while let Ok((pressed_at, reply)) = self.ch.estops.try_recv() {
            let result = written.get_or_insert_with(|| {
                self.machine.estop(now);
                let result = self.apply_goal(now).map_err(ControlError::TorqueOffFailed);
                self.publish();
                result
            });
            let _ = reply.send(result.clone().map(|()| self.tick.saturating_sub(pressed_at)));
        }
    }

    /// A press of the patient's button: a click starts a grasp when idle and releases one that
    /// closes or holds; a long press releases at once. A fault stays the therapist's to reset.
    pub(super) fn button(&mut self, now: Instant, press: Press) -> ButtonOutcome {
        let ignored = |why: &str| ButtonOutcome::Ignored(why.to_string());
        if !self.machine.settings().patient_button {
            return ignored("the patient's button is switched off on the dashboard");
        }
        match (self.machine.state(), press) {
            (GraspState::Idle, Press::Click) => match self.start(now, None, None) {
                Ok(id) => {
                    self.note(now, EventKind::Info, "started by the patient's button".into());
                    ButtonOutcome::Started(id)
                }
                Err(e) => ButtonOutcome::Ignored(format!("the grasp could not start: {e}")),
            },
            (GraspState::Idle, Press::Long) => ignored("a long press only releases"),
            (GraspState::Fault, _) => ignored("the finger is in a fault: the therapist resets it"),
            (GraspState::Releasing, _) => ignored("the finger is already opening"),
            (_, _) => {
                let id = self.grasp.map_or(0, |g| g.id);
                self.note(now, EventKind::Info, "released by the patient's button".into());
                self.machine.release(now);
                ButtonOutcome::Released(id)
            }
        }
    }

    pub(super) fn start(
        &mut self,
        now: Instant,
        object_id: Option<i64>,
        patient_id: Option<i64>,
    ) -> Result<i64, ControlError> {
        if let Some(alarm) = self.sensor.alarm() {
            return Err(ControlError::SensorLost(alarm.to_string()));
        }
        let reference = self.last_frame.clone().ok_or(ControlError::NoFrame)?;
        self.machine.start(now)?;
        self.rating_epoch = self.rating.restart(Restart::Grasp(reference.clone()));
        self.gates.reset();
        self.percept = Percept::default();
        let id = self.next_grasp_id;
        self.next_grasp_id += 1;
        self.grasp = Some(ActiveGrasp { id, object_id, patient_id });
        if let Some(r) = self.recorder.as_mut() {
            let mut meta = Meta::new(self.rating.source_name(), reference.width, reference.height, 25.0);
            (meta.grasp_id, meta.object_id, meta.patient_id) = (Some(id), object_id, patient_id);
            meta.detectors = Some(Provenance::clone(&self.judges));
            r.start(id, meta);
        }
        let settings = self.machine.settings().clone();
        let detectors = self.judges.clone();
        self.records.push(Record::GraspStarted {
            id,
            at_ms: unix_ms_now(),
            object_id,
            patient_id,
            settings,
            detectors,
        });
        Ok(id)
    }
}
