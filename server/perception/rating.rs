//! Where frames are rated: the tactile source and the detectors, between the camera and the
//! control thread.
//!
//! Live, both sit on a rating thread of their own ([`RatingThread`]): it waits on the source,
//! rates each frame and hands the control thread the frame with its two probabilities, capture
//! time and sequence number. The control tick never waits for a model. A model slower than the
//! camera rates the newest frame each time it is free and skips the rest (the control thread
//! counts them from the gaps in the sequence numbers). The closed-loop evaluation rates on the
//! caller's thread instead ([`InlineRating`]): its virtual clock stays deterministic.
//!
//! A new grasp, or frames back after a sensor gap, restarts the detectors' history. The restart
//! travels to the rating thread as a numbered epoch, and each rating says which epoch's history
//! it was made with, so the control thread can set aside the one or two frames rated before the
//! restart arrived.

use super::{Detectors, Ratings};
use crate::clock::Clock;
use crate::sensor::{Frame, SensorError, TactileSource};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// One frame with its detectors' ratings.
pub struct Rated {
    pub frame: Frame,
    pub ratings: Ratings,
    /// The detectors' history the rating was made with (see [`Rating::restart`]).
    pub epoch: u64,
    /// How long the detectors took.
    pub rating: Duration,
}

/// Why the detectors' history starts over.
pub enum Restart {
    /// A new grasp, with this frame as the untouched gel.
    Grasp(Arc<Frame>),
    /// Frames are back after a sensor gap: the slip history starts over, the reference stays.
    Gap,
}

/// Rated frames as the control thread takes them.
pub trait Rating: Send {
    /// The tactile source's short name.
    fn source_name(&self) -> &str;
    /// The touch and slip detectors' names.
    fn detector_names(&self) -> (&'static str, &'static str);
    /// The next rated frame, in capture order, or why the sensor is gone; `None` when no frame
    /// is ready. Never waits for a model.
    fn poll(&mut self, now: Instant) -> Result<Option<Rated>, SensorError>;
    /// Waits until `deadline`, or less when a rated frame (or news of the sensor) is ready: true
    /// when it returned early for that.
    fn wait_until(&mut self, deadline: Instant) -> bool;
    /// Starts the detectors' history over; ratings from then on carry the returned epoch.
    fn restart(&mut self, why: Restart) -> u64;
    /// Prepares the detectors on the thread that rates (see [`Detectors::warm_up`]).
    fn warm_up(&mut self) {}
}

/// Rates on the caller's thread, within [`poll`](Rating::poll).
pub struct InlineRating {
    source: Box<dyn TactileSource>,
    detectors: Detectors,
    names: (&'static str, &'static str),
    clock: Clock,
    epoch: u64,
}

impl InlineRating {
    pub fn new(source: Box<dyn TactileSource>, detectors: Detectors, clock: Clock) -> InlineRating {
        let names = detectors.names();
        InlineRating { source, detectors, names, clock, epoch: 0 }
    }
}

impl Rating for InlineRating {
    fn source_name(&self) -> &str {
        self.source.name()
    }

    fn detector_names(&self) -> (&'static str, &'static str) {
        self.names
    }

    fn poll(&mut self, now: Instant) -> Result<Option<Rated>, SensorError> {
        let Some(frame) = self.source.poll_frame(now)? else { return Ok(None) };
        let started = self.clock.now();
        let ratings = self.detectors.rate(&frame);
        let rating = self.clock.now() - started;
        Ok(Some(Rated { frame, ratings, epoch: self.epoch, rating }))
    }

    fn wait_until(&mut self, deadline: Instant) -> bool {
        self.source.wait_until(deadline)
    }

    fn restart(&mut self, why: Restart) -> u64 {
        apply(&mut self.detectors, &why);
        self.epoch += 1;
        self.epoch
    }

    fn warm_up(&mut self) {
        self.detectors.warm_up();
    }
}

fn apply(detectors: &mut Detectors, why: &Restart) {
    match why {
        Restart::Grasp(reference) => detectors.reset(reference),
        Restart::Gap => detectors.resume_after_gap(),
    }
}

enum Message {
    Rated(Rated),
    Lost(SensorError),
}

/// The rating thread, as the control thread holds it; the thread ends when this is dropped.
pub struct RatingThread {
    source_name: String,
    names: (&'static str, &'static str),
    messages: Receiver<Message>,
    /// A message [`wait_until`](Rating::wait_until) took off the queue, first in line.
    waiting: Option<Message>,
    restarts: mpsc::Sender<(u64, Restart)>,
    epoch: u64,
    stop: Arc<AtomicBool>,
}

/// How long the rating thread waits on the source before it looks for restarts again.
const RESTART_LOOK: Duration = Duration::from_millis(20);

/// Rated frames the control thread has not taken yet: a few ticks' worth. Beyond that the
/// control thread is stalled and the newest frames are dropped.
const QUEUE: usize = 4;

impl RatingThread {
    /// Starts rating the frames of `source` with `detectors` on a thread named `rating`.
    pub fn spawn(source: Box<dyn TactileSource>, detectors: Detectors) -> std::io::Result<RatingThread> {
        let (tx, messages) = mpsc::sync_channel(QUEUE);
        let (restarts, restarts_rx) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let source_name = source.name().to_string();
        let names = detectors.names();
        let stop_thread = stop.clone();
        std::thread::Builder::new()
            .name("rating".into())
            .spawn(move || rate_loop(source, detectors, tx, restarts_rx, stop_thread))?;
        Ok(RatingThread { source_name, names, messages, waiting: None, restarts, epoch: 0, stop })
    }
}

impl Drop for RatingThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

fn rate_loop(
    mut source: Box<dyn TactileSource>,
    mut detectors: Detectors,
    tx: SyncSender<Message>,
    restarts: Receiver<(u64, Restart)>,
    stop: Arc<AtomicBool>,
) {
    detectors.warm_up();
    let mut epoch = 0;
    while !stop.load(Ordering::Relaxed) {
        source.wait_until(Instant::now() + RESTART_LOOK);
        // Restarts sent before this frame was taken apply to it.
        loop {
            match restarts.try_recv() {
                Ok((e, why)) => {
                    apply(&mut detectors, &why);
                    epoch = e;
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => return,
            }
        }
        let message = match source.poll_frame(Instant::now()) {
            Ok(Some(frame)) => {
                let started = Instant::now();
                let ratings = detectors.rate(&frame);
                Message::Rated(Rated { frame, ratings, epoch, rating: started.elapsed() })
            }
            Ok(None) => continue,
            Err(e) => Message::Lost(e),
        };
        let gone = match message {
            // A stalled control thread loses frames, never news of the sensor.
            Message::Rated(_) => matches!(tx.try_send(message), Err(TrySendError::Disconnected(_))),
            Message::Lost(_) => tx.send(message).is_err(),
        };
        if gone {
            return;
        }
    }
}

impl Rating for RatingThread {
    fn source_name(&self) -> &str {
        &self.source_name
    }

    fn detector_names(&self) -> (&'static str, &'static str) {
        self.names
    }

    fn poll(&mut self, _now: Instant) -> Result<Option<Rated>, SensorError> {
        let next = match self.waiting.take() {
            Some(m) => Ok(m),
            None => self.messages.try_recv(),
        };
        match next {
            Ok(Message::Rated(r)) => Ok(Some(r)),
            Ok(Message::Lost(e)) => Err(e),
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => Err(SensorError::RatingStopped),
        }
    }

    fn wait_until(&mut self, deadline: Instant) -> bool {
        crate::sensor::wait_on(&self.messages, &mut self.waiting, deadline)
    }

    fn restart(&mut self, why: Restart) -> u64 {
        self.epoch += 1;
        // A thread that is gone says so at the next poll.
        let _ = self.restarts.send((self.epoch, why));
        self.epoch
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::{Perception, SlipDetector, TouchDetector};
    use crate::sim::{tactile::sim_source, Config as SimConfig, Sim};

    /// Touch: how many references it was given, in tenths; slip: 0, after `delay` per frame.
    struct Counting {
        references: u32,
        delay: Duration,
        panic_at: Option<u64>,
    }

    impl TouchDetector for Counting {
        fn name(&self) -> &'static str {
            "counting"
        }
        fn needs_reference(&self) -> bool {
            true
        }
        fn set_reference(&mut self, _: &Frame) {
            self.references += 1;
        }
        fn touch_probability(&mut self, frame: &Frame) -> f32 {
            if self.panic_at == Some(frame.seq) {
                panic!("a detector failed on frame {}", frame.seq);
            }
            std::thread::sleep(self.delay);
            self.references as f32 / 10.0
        }
    }

    struct Quiet;

    impl SlipDetector for Quiet {
        fn name(&self) -> &'static str {
            "quiet"
        }
        fn reset(&mut self) {}
        fn slip_probability(&mut self, _: &Frame) -> f32 {
            0.0
        }
    }

    fn rating(delay: Duration, panic_at: Option<u64>) -> RatingThread {
        let config = SimConfig::default();
        let source = sim_source(Sim::new(&config, Instant::now()), &config);
        let touch = Counting { references: 0, delay, panic_at };
        let (detectors, _) = Perception::new(Box::new(touch), Box::new(Quiet)).into_parts();
        RatingThread::spawn(Box::new(source), detectors).unwrap()
    }

    /// The next rated frame, waiting for it as the control thread does (at most 5 s).
    fn next(r: &mut RatingThread) -> Result<Rated, SensorError> {
        let give_up = Instant::now() + Duration::from_secs(5);
        while Instant::now() < give_up {
            if let Some(rated) = r.poll(Instant::now())? {
                return Ok(rated);
            }
            r.wait_until(Instant::now() + Duration::from_millis(10));
        }
        panic!("no rated frame within 5 s");
    }

    #[test]
    fn ratings_say_which_history_they_were_made_with() {
        let mut r = rating(Duration::ZERO, None);
        let reference = Arc::new(next(&mut r).unwrap().frame);
        for grasp in 1..=3u64 {
            assert_eq!(r.restart(Restart::Grasp(reference.clone())), grasp);
            // Frames rated before the restart reached the thread carry the old epoch and the
            // old reference; from the first with the new epoch on, all have the new reference.
            let mut old = 0;
            let first = loop {
                let rated = next(&mut r).unwrap();
                if rated.epoch == grasp {
                    break rated;
                }
                assert_eq!(rated.epoch, grasp - 1);
                assert_eq!(rated.ratings.touch, (grasp - 1) as f32 / 10.0);
                old += 1;
            };
            assert!(old <= QUEUE + 1, "{old} frames rated with the old history");
            assert_eq!(first.ratings.touch, grasp as f32 / 10.0);
            for _ in 0..3 {
                let rated = next(&mut r).unwrap();
                assert_eq!((rated.epoch, rated.ratings.touch), (grasp, grasp as f32 / 10.0));
            }
        }
        // A gap keeps the reference and moves the epoch on.
        assert_eq!(r.restart(Restart::Gap), 4);
        let rated = loop {
            let rated = next(&mut r).unwrap();
            if rated.epoch == 4 {
                break rated;
            }
        };
        assert_eq!(rated.ratings.touch, 0.3);
    }

    #[test]
    fn a_slow_detector_skips_frames_and_never_holds_up_the_caller() {
        // 100 ms a frame against a 25 fps camera: at most every third frame can be rated.
        let mut r = rating(Duration::from_millis(100), None);
        let (mut seqs, mut nothing_ready) = (Vec::new(), 0);
        while seqs.len() < 6 {
            match r.poll(Instant::now()).unwrap() {
                Some(rated) => {
                    assert!(rated.rating >= Duration::from_millis(100));
                    seqs.push(rated.frame.seq);
                }
                None => nothing_ready += 1,
            }
            r.wait_until(Instant::now() + Duration::from_millis(5));
        }
        assert!(seqs.windows(2).all(|w| w[1] > w[0]), "in capture order: {seqs:?}");
        let skipped: u64 = seqs.windows(2).map(|w| w[1] - w[0] - 1).sum();
        assert!(skipped >= 5, "frames skipped, not queued behind the detector: {seqs:?}");
        // Polls between ratings came back empty instead of waiting for the detector.
        assert!(nothing_ready >= 5, "{nothing_ready} empty polls");
    }

    #[test]
    fn a_failed_detector_is_a_lost_sensor_that_says_what_to_do() {
        let mut r = rating(Duration::ZERO, Some(3));
        let e = loop {
            match next(&mut r) {
                Ok(rated) => assert!(rated.frame.seq < 3),
                Err(e) => break e,
            }
        };
        assert!(e.to_string().contains("rating thread stopped"), "{e}");
        assert!(e.to_string().contains("restart the service"), "{e}");
    }
}
