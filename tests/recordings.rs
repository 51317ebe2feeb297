//! Recordings end to end: importing AVI videos with labels (through ffmpeg), replaying them as the
//! sensor (deterministic, at the recorded pace or as fast as polled), and every grasp of the
//! running service recorded to disk with its telemetry and the simulator's ground truth.

mod common;
#[path = "common/ffmpeg.rs"]
mod ffmpeg;

use common::state_is;
use ffmpeg::have_ffmpeg;
use sixthfinger::config::{SensorKind, ServoKind};
use sixthfinger::perception::Perception;
use sixthfinger::sensor::import::{import_dataset, ImportError};
use sixthfinger::sensor::recording::{locate, partial_path, Meta, Recording, RecordingWriter};
use sixthfinger::sensor::replay::{Pace, ReplaySource};
use sixthfinger::sensor::{SensorError, TactileSource};
use sixthfinger::servo::mx64::TendonRange;
use sixthfinger::sim::{mx64::VirtualMx64, pty::PtyServo, Config as SimConfig, Sim};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/gelsight/avocado_g01_camera_0_first30.avi");

/// A dataset laid out like the shared GelSight Mini slip recordings: one good video, one cut
/// short, one that is not a video at all.
fn dataset() -> tempfile::TempDir {
    let t = tempfile::tempdir().unwrap();
    let d = t.path();
    for dir in ["avocado/g01", "avocado/g02", "mug/g01"] {
        std::fs::create_dir_all(d.join(dir)).unwrap();
    }
    let avi = std::fs::read(FIXTURE).unwrap();
    std::fs::write(d.join("avocado/g01/camera_0.avi"), &avi).unwrap();
    std::fs::write(d.join("avocado/g02/camera_0.avi"), &avi[..avi.len() * 6 / 10]).unwrap();
    std::fs::write(d.join("mug/g01/camera_0.avi"), b"this is not a video").unwrap();
    std::fs::write(
        d.join("grasps.csv"),
        "object,grasp,label,camera_0\n\
         avocado,g01,slip,avocado/g01/camera_0.avi\n\
         avocado,g02,stable,avocado/g02/camera_0.avi\n\
         mug,g01,stable,mug/g01/camera_0.avi\n",
    )
    .unwrap();
    t
}

fn import_fixture(out: &Path) -> PathBuf {
    let data = dataset();
    let report = import_dataset(data.path(), out, |_| {}).unwrap();
    assert_eq!(report.imported.len(), 1, "{report:?}");
    out.join("avocado/g01/camera_0")
}

/// The video's frames as ffmpeg decodes them, for comparison.
fn ffmpeg_frames(video: &str) -> Vec<u8> {
    let out = Command::new("ffmpeg")
        .args(["-v", "error", "-i", video, "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .output()
        .unwrap();
    assert!(out.status.success());
    out.stdout
}

fn psnr(a: &[u8], b: &[u8]) -> f64 {
    let mse = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>() / a.len() as f64;
    10.0 * (255.0f64.powi(2) / mse.max(1e-9)).log10()
}

#[test]
fn import_turns_labelled_avi_into_recordings_and_refuses_bad_videos_without_leftovers() {
    if !have_ffmpeg() {
        return;
    }
    let data = dataset();
    let out = tempfile::tempdir().unwrap();
    let report = import_dataset(data.path(), out.path(), |_| {}).unwrap();
    assert_eq!(report.imported.len(), 1, "{report:?}");
    let (dir, frames) = &report.imported[0];
    assert_eq!(*frames, 30);
    let rec = Recording::open(dir).unwrap();
    assert_eq!(rec.meta.label.as_deref(), Some("slip"));
    assert_eq!((rec.meta.object.as_deref(), rec.meta.camera.as_deref()), (Some("avocado"), Some("camera_0")));
    assert_eq!((rec.meta.width, rec.meta.height, rec.meta.frames), (320, 240, 30));
    assert_eq!(rec.index.len(), 30);
    assert_eq!(rec.index[29].t_us, 29 * 40_000, "25 fps timeline");
    // The stored frames are the video's frames (JPEG at quality 92).
    let raw = ffmpeg_frames(FIXTURE);
    for i in [0, 15, 29] {
        let ours = rec.decode_rgb(i).unwrap();
        let theirs = &raw[i * 230_400..(i + 1) * 230_400];
        let db = psnr(&ours, theirs);
        assert!(db > 35.0, "frame {i}: {db:.1} dB");
    }

    // Both bad videos are named, and left nothing behind, finished or partial.
    let errors: Vec<String> = report.failed.iter().map(|e| e.to_string()).collect();
    assert_eq!(errors.len(), 2, "{errors:?}");
    assert!(errors.iter().any(|e| e.contains("avocado/g02/camera_0.avi") && e.contains("truncated")), "{errors:?}");
    assert!(
        errors.iter().any(|e| e.contains("mug/g01/camera_0.avi") && e.contains("not a readable video")),
        "{errors:?}"
    );
    assert!(report.failed.iter().all(|e| matches!(e, ImportError::Video(..))));
    for bad in ["avocado/g02/camera_0", "mug/g01/camera_0"] {
        let p = out.path().join(bad);
        assert!(!p.exists() && !partial_path(&p).exists(), "{bad} left output behind");
    }

    // A second run skips what is there and still reports the bad ones.
    let again = import_dataset(data.path(), out.path(), |_| {}).unwrap();
    assert_eq!((again.imported.len(), again.skipped.len(), again.failed.len()), (0, 1, 2));
}

#[test]
fn missing_labels_file_is_named() {
    let t = tempfile::tempdir().unwrap();
    let e = import_dataset(t.path(), t.path(), |_| {}).unwrap_err().to_string();
    assert!(e.contains("grasps.csv"), "{e}");
}

/// Every frame and every percept of a full as-fast-as-possible replay.
fn replay_all(dir: &Path) -> (Vec<Vec<u8>>, Vec<String>) {
    let mut src = ReplaySource::open(dir, Pace::AsFastAsPossible, false).unwrap();
    let mut perception = Perception::baseline();
    let mut frames = Vec::new();
    let mut percepts = Vec::new();
    let now = Instant::now();
    loop {
        match src.poll_frame(now) {
            Ok(Some(f)) => {
                if frames.is_empty() {
                    perception.reset(&f);
                }
                percepts.push(format!("{:?}", perception.process(&f, 0.5, 0.5)));
                frames.push(f.rgb);
            }
            Ok(None) => panic!("as fast as possible never waits"),
            Err(e @ SensorError::ReplayEnded { frames, .. }) => {
                assert_eq!(frames, 30, "{e}");
                assert!(e.to_string().contains("ended after 30 frames"), "{e}");
                break;
            }
            Err(e) => panic!("the replay ends, nothing else: {e}"),
        }
    }
    (frames, percepts)
}

#[test]
fn replay_is_deterministic() {
    if !have_ffmpeg() {
        return;
    }
    let out = tempfile::tempdir().unwrap();
    let dir = import_fixture(out.path());
    let (f1, p1) = replay_all(&dir);
    let (f2, p2) = replay_all(&dir);
    assert_eq!(f1.len(), 30);
    assert!(f1 == f2, "the same frames, bit for bit");
    assert_eq!(p1, p2, "the same perception results");
}

/// The imported fixture recording played in real time (its folder lives as long as the guard),
/// or `None` without ffmpeg.
fn real_time_replay(looping: bool) -> Option<(tempfile::TempDir, PathBuf, ReplaySource)> {
    if !have_ffmpeg() {
        return None;
    }
    let out = tempfile::tempdir().unwrap();
    let dir = import_fixture(out.path());
    let src = ReplaySource::open(&dir, Pace::RealTime, looping).unwrap();
    Some((out, dir, src))
}

#[test]
fn real_time_replay_keeps_the_recorded_pace_and_loops() {
    let Some((_out, dir, mut src)) = real_time_replay(true) else { return };
    let t0 = Instant::now();
    let ms = |m: u64| t0 + Duration::from_millis(m);
    let first = src.poll_frame(t0).unwrap().expect("frame 0 at once");
    assert_eq!(first.captured, t0);
    assert!(src.poll_frame(ms(39)).unwrap().is_none(), "frame 1 is due at 40 ms");
    let f1 = src.poll_frame(ms(40)).unwrap().unwrap();
    assert_eq!(f1.captured, ms(40));
    // A slow consumer gets the newest due frame, as from a camera: frames 2–4 are skipped.
    let f5 = src.poll_frame(ms(200)).unwrap().unwrap();
    assert_eq!((f5.seq, f5.captured), (2, ms(200)));
    let rec = Recording::open(&dir).unwrap();
    assert_eq!(f5.rgb, rec.decode_rgb(5).unwrap());
    // The pass ends at 29 × 40 ms; looping, frame 0 comes again one period later.
    let last = src.poll_frame(ms(1160)).unwrap().unwrap();
    assert_eq!(last.rgb, rec.decode_rgb(29).unwrap());
    assert!(src.poll_frame(ms(1199)).unwrap().is_none());
    let again = src.poll_frame(ms(1200)).unwrap().unwrap();
    assert_eq!(again.rgb, first.rgb);
}

#[test]
fn real_time_replay_wakes_the_control_loop_when_a_frame_is_due() {
    let Some((_out, _dir, mut src)) = real_time_replay(false) else { return };
    let t0 = Instant::now();
    src.poll_frame(t0).unwrap().expect("frame 0 at once");
    // Frame 1 is due at 40 ms: a wait for a tick a second away ends then, and says so.
    assert!(src.wait_until(t0 + Duration::from_secs(1)), "woken by the frame");
    let woke = Instant::now();
    assert!(woke >= t0 + Duration::from_millis(40) && woke < t0 + Duration::from_millis(500), "{:?}", woke - t0);
    let f1 = src.poll_frame(woke).unwrap().expect("frame 1 is there when the wait ends");
    assert_eq!(f1.captured, t0 + Duration::from_millis(40));
    // A tick due before the next frame (80 ms) is waited for in full. (On a machine so loaded
    // that 10 ms from now is past 80 ms, there is nothing to check.)
    let tick = Instant::now() + Duration::from_millis(10);
    if tick < t0 + Duration::from_millis(80) {
        assert!(!src.wait_until(tick), "no frame is due before that tick");
        assert!(Instant::now() >= tick, "the wait lasted until the tick");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_grasp_is_recorded_with_telemetry_and_ground_truth() {
    let s = common::start().await;
    let (code, body) = s.press("/api/v1/grasp/start").await;
    assert_eq!(code, 200, "{body}");
    let id = body["grasp_id"].as_i64().unwrap();
    let held = s.wait_for(5.0, "holding", |t| state_is(t, "holding")).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    // Pour water in: the cup slips until the grip has been raised.
    let (code, _) = s.post("/api/v1/sim/pour", serde_json::json!({"grams": 250})).await;
    assert_eq!(code, 200);
    let initial = held["goal_current_ma"].as_i64();
    s.wait_for(5.0, "a raised grip", |t| t["goal_current_ma"].as_i64() > initial).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (code, _) = s.press("/api/v1/grasp/release").await;
    assert_eq!(code, 200);
    s.wait_for(5.0, "idle", |t| state_is(t, "idle")).await;
    // The API says where the recording is, once the writer has finished it.
    let mut info = serde_json::Value::Null;
    for _ in 0..250 {
        let (code, body) = s.get(&format!("/api/v1/grasps/{id}/recording")).await;
        assert_eq!(code, 200, "{body}");
        info = body;
        if info["complete"] == true {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(info["complete"], true, "{info}");
    assert_eq!(info["meta"]["grasp_id"], id);
    let (code, body) = s.get("/api/v1/grasps/999/recording").await;
    assert_eq!(code, 404, "{body}");
    let data = s.stop().await;
    let dir = data.path().join(format!("recordings/grasp-{id:06}"));
    // The folder's name and size, not the server's path.
    assert_eq!(info["id"], format!("grasp-{id:06}"), "{info}");
    assert!(info["size_bytes"].as_u64() > Some(10_000) && info.get("path").is_none(), "{info}");
    let rec = Recording::open(&dir).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(rec.meta.grasp_id, Some(id));
    assert_eq!(rec.meta.sensor, "sim");
    let n = rec.index.len();
    assert!(n >= 25, "about a second of frames at 25 fps: {n}");
    assert_eq!(rec.meta.frames as usize, n);
    // Capture times rise at the camera's pace.
    let gaps: Vec<u64> = rec.index.windows(2).map(|w| w[1].t_us - w[0].t_us).collect();
    let mut sorted = gaps.clone();
    sorted.sort();
    let median = sorted[sorted.len() / 2];
    assert!((35_000..=45_000).contains(&median), "median frame gap {median} µs");
    // Ground truth: the finger closed on the object, so most frames are in contact.
    let truths: Vec<_> = rec.index.iter().map(|e| e.truth.expect("the simulator exports ground truth")).collect();
    assert!(truths.iter().filter(|t| t.contact).count() > n / 2, "{truths:?}");
    // The pour made it slide; each slip episode is marked by one onset at its first frame.
    assert!(truths.iter().any(|t| t.slipping), "the slip after pouring is in the ground truth");
    let starts = truths.windows(2).filter(|w| w[1].slipping && !w[0].slipping).count() + truths[0].slipping as usize;
    let onsets: Vec<usize> = (0..n).filter(|&i| truths[i].slip_onset).collect();
    assert_eq!(onsets.len(), starts, "{onsets:?}");
    assert!(onsets.iter().all(|&i| truths[i].slipping && (i == 0 || !truths[i - 1].slipping)), "{onsets:?}");
    // One telemetry line per frame, with the controller's state.
    let telemetry = std::fs::read_to_string(dir.join("telemetry.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = telemetry.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), n);
    assert!(lines.iter().any(|l| l["state"] == "holding"), "{:?}", lines.last());
    assert!(lines.windows(2).all(|w| w[1]["seq"].as_u64() > w[0]["seq"].as_u64()));
}

#[test]
fn a_recording_being_finished_is_always_found() {
    // The API looks a grasp's recording up while the recorder may be finishing it (rewriting
    // meta.json, renaming the folder): a reader spinning through every finish must find it each
    // time, partial until it is finished.
    let root = tempfile::tempdir().unwrap();
    let frame = sixthfinger::sensor::Frame {
        seq: 0,
        captured: Instant::now(),
        width: 8,
        height: 8,
        rgb: vec![128; 8 * 8 * 3],
        truth: None,
    };
    let (created, wait_created) = std::sync::mpsc::channel::<PathBuf>();
    let (seen, wait_seen) = std::sync::mpsc::channel::<()>();
    let dirs: Vec<PathBuf> = (0..300).map(|i| root.path().join(format!("grasp-{i:06}"))).collect();
    let reader = std::thread::spawn(move || {
        let mut lookups = 0u64;
        while let Ok(dir) = wait_created.recv() {
            let mut told = false;
            loop {
                lookups += 1;
                let (path, complete, meta) =
                    locate(&dir).unwrap_or_else(|| panic!("{} was not found after {lookups} lookups", dir.display()));
                assert_eq!(path, if complete { dir.clone() } else { partial_path(&dir) });
                assert_eq!(meta.sensor, "sim");
                if !told {
                    seen.send(()).unwrap();
                    told = true;
                }
                if complete {
                    break;
                }
            }
        }
        lookups
    });
    for dir in &dirs {
        let mut w = RecordingWriter::create(dir, Meta::new("sim", 8, 8, 25.0)).unwrap();
        w.push(&frame, None::<&()>).unwrap();
        created.send(dir.clone()).unwrap();
        wait_seen.recv().unwrap();
        w.finish().unwrap();
    }
    drop(created);
    let lookups = reader.join().unwrap();
    assert!(lookups >= dirs.len() as u64);
    assert!(locate(&root.path().join("grasp-999999")).is_none(), "a recording never made is not found");
}

/// Runs one grasp on the simulator; returns its data folder and the grasp's recording in it.
async fn record_a_grasp() -> (tempfile::TempDir, PathBuf) {
    let s = common::start().await;
    let (_, body) = s.press("/api/v1/grasp/start").await;
    let id = body["grasp_id"].as_i64().unwrap();
    s.wait_for(5.0, "holding", |t| state_is(t, "holding")).await;
    s.press("/api/v1/grasp/release").await;
    s.wait_for(5.0, "idle", |t| state_is(t, "idle")).await;
    let data = s.stop().await;
    let dir = data.path().join(format!("recordings/grasp-{id:06}"));
    (data, dir)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_replays_as_the_sensor_of_the_service() {
    // Record a grasp, then serve that recording as the sensor.
    let (data, dir) = record_a_grasp().await;
    let replay = common::start_with(move |c| {
        c.hardware.sensor = SensorKind::Replay;
        c.replay.path = dir;
    })
    .await;
    let t = replay.wait_for(3.0, "replayed frames", |t| t["frame_seq"].as_u64() > Some(10)).await;
    assert_eq!(t["sensor"], "replay");
    replay.stop().await;
    drop(data);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_real_hardware_there_is_no_simulator_to_drive() {
    // Real hardware as the service sees it: a recording as the sensor and an MX-64 on a serial
    // port (a virtual one that this test owns, so nothing in the service is simulated).
    let (data, dir) = record_a_grasp().await;
    let sim = Sim::new(&SimConfig::default(), std::time::Instant::now());
    let servo = PtyServo::spawn(VirtualMx64::new(sim.clone(), 1, TendonRange::default()), sim).unwrap();
    let port = servo.path().to_string_lossy().into_owned();
    let real = common::start_with(move |c| {
        c.hardware.sensor = SensorKind::Replay;
        c.replay.path = dir;
        c.hardware.servo = ServoKind::Mx64;
        c.servo.port = port;
        c.trigger.device = String::new();
    })
    .await;
    let t = real.wait_for(3.0, "replayed frames", |t| t["frame_seq"].as_u64() > Some(2)).await;
    assert!(t["servo"].as_str().unwrap().starts_with("mx64"), "{t}");
    for (method, path, body) in [
        (reqwest::Method::GET, "/api/v1/sim", None),
        (reqwest::Method::POST, "/api/v1/sim/pour", Some(serde_json::json!({"grams": 50}))),
        (reqwest::Method::PUT, "/api/v1/sim/object", Some(serde_json::json!({"mass_g": 300, "friction": 0.5}))),
        (reqwest::Method::PUT, "/api/v1/sim/faults", Some(serde_json::json!({"servo_silent": true}))),
    ] {
        let (code, answer) = real.send(method.clone(), path, body).await;
        assert_eq!(code, 404, "{method} {path}: {answer}");
        assert_eq!(answer["error"]["code"], "not_simulated", "{method} {path}: {answer}");
        assert!(answer["error"]["message"].as_str().unwrap().contains("real hardware"), "{answer}");
    }
    let page = real.http.get(real.url("/")).send().await.unwrap().text().await.unwrap();
    assert!(!page.contains("Pour water"), "no simulator panel on real hardware");
    real.stop().await;
    drop((servo, data));
}

/// A damaged index (an offset that overflows, time running backwards) is refused when the
/// recording is opened, naming the line, instead of panicking the control thread later.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_damaged_frame_index_is_refused_naming_the_line() {
    let (_data, dir) = record_a_grasp().await;
    let csv = std::fs::read_to_string(dir.join("frames.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert!(lines.len() > 4, "a recorded grasp has frames");
    let with_line = |n: usize, replace: &dyn Fn(&[&str]) -> String| {
        let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        let fields: Vec<&str> = lines[n].split(',').collect();
        l[n] = replace(&fields);
        l.join("\n") + "\n"
    };
    let cases = [
        (with_line(3, &|f| format!("{},{},{},{},{}", f[0], f[1], u64::MAX - 2, f[3], f[4..].join(","))), "overflows"),
        (with_line(3, &|f| format!("{},{},{}", f[0], 0, f[2..].join(","))), "comes before"),
    ];
    for (text, want) in cases {
        std::fs::write(dir.join("frames.csv"), text).unwrap();
        match Recording::open(&dir) {
            Err(e) => assert!(e.to_string().contains("line 4") && e.to_string().contains(want), "{e}"),
            Ok(_) => panic!("a damaged index ({want}) must be refused"),
        }
    }
}

/// A sensor gap longer than the recorder's flush interval does not split the grasp's recording:
/// one recording, with the frames before and after the gap.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grasp_recording_spans_a_sensor_gap() {
    let s = common::start().await;
    let (_, body) = s.press("/api/v1/grasp/start").await;
    let id = body["grasp_id"].as_i64().unwrap();
    s.wait_for(5.0, "holding", |t| state_is(t, "holding")).await;
    let (code, _) = s.put("/api/v1/sim/faults", serde_json::json!({"sensor_disconnected": true})).await;
    assert_eq!(code, 200);
    s.wait_for(2.0, "sensor alarm", |t| !t["sensor_alarm"].is_null()).await;
    tokio::time::sleep(Duration::from_millis(2600)).await;
    s.put("/api/v1/sim/faults", serde_json::json!({})).await;
    s.wait_for(3.0, "frames again", |t| t["sensor_alarm"].is_null()).await;
    s.press("/api/v1/grasp/release").await;
    s.wait_for(5.0, "idle", |t| state_is(t, "idle")).await;
    let data = s.stop().await;
    let root = data.path().join("recordings");
    let names: Vec<String> =
        std::fs::read_dir(&root).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert_eq!(names, [format!("grasp-{id:06}")], "one finished recording");
    let rec = Recording::open(&root.join(&names[0])).unwrap();
    let gap = rec.index.windows(2).map(|w| w[1].t_us - w[0].t_us).max().unwrap();
    assert!(gap > 2_500_000, "the frames on both sides of the {gap} µs gap are in it");
}

/// A recording left unfinished by a run that died is kept, and its grasp id is not used again,
/// even when its database row never committed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unfinished_recording_is_kept_and_its_id_never_reused() {
    let dir = tempfile::tempdir().unwrap();
    let left = dir.path().join("recordings/grasp-000041.partial");
    std::fs::create_dir_all(&left).unwrap();
    std::fs::write(left.join("frames.mjpeg"), b"the frames of a grasp cut short").unwrap();
    let s = common::start_in(dir, |_| {}).await;
    let (code, body) = s.press("/api/v1/grasp/start").await;
    assert_eq!(code, 200, "{body}");
    assert_eq!(body["grasp_id"], 42, "after the recording's id, though the database has no grasp");
    s.press("/api/v1/grasp/release").await;
    s.wait_for(5.0, "idle", |t| state_is(t, "idle")).await;
    let data = s.stop().await;
    assert_eq!(std::fs::read(left.join("frames.mjpeg")).unwrap(), b"the frames of a grasp cut short", "kept as it was");
    assert!(data.path().join("recordings/grasp-000042").is_dir());
}

/// A disk under the free-space floor: no recording, an alarm that says why, and the grasp, its
/// trial and a lowered cap all still saved. (The floor set above the disk's size is the full disk.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_stops_recording_with_an_alarm_and_trials_still_commit() {
    let s = common::start_with(|c| c.recording.min_free_mb = 1 << 40).await;
    let (code, _) = s.post("/api/v1/objects", serde_json::json!({"name": "cup"})).await;
    assert_eq!(code, 201);
    let t = s.wait_for(3.0, "the alarm", |t| t["recording_alarm"].is_string()).await;
    let why = t["recording_alarm"].as_str().unwrap();
    assert!(
        why.contains("recording stopped") && why.contains("min_free_mb") && why.contains("trials are still saved"),
        "{why}"
    );
    let (code, body) = s.post("/api/v1/grasp/start", serde_json::json!({"object_id": 1})).await;
    assert_eq!(code, 200, "{body}");
    s.wait_for(5.0, "holding", |t| state_is(t, "holding")).await;
    let (code, body) = s.put("/api/v1/settings", serde_json::json!({"max_current_ma": 900})).await;
    assert_eq!(code, 200, "lowering the cap works: {body}");
    s.press("/api/v1/grasp/release").await;
    s.wait_for(5.0, "idle", |t| state_is(t, "idle")).await;
    let mut trial = (0, serde_json::Value::Null);
    for _ in 0..100 {
        trial = s.post("/api/v1/trials", serde_json::json!({"outcome": "success"})).await;
        if trial.0 == 201 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(trial.0, 201, "the trial commits: {}", trial.1);
    let data = s.stop().await;
    let made: Vec<_> = std::fs::read_dir(data.path().join("recordings")).unwrap().collect();
    assert!(made.is_empty(), "nothing was recorded: {made:?}");
}

/// Retention: finished recordings past `keep_days` go, then the oldest while all take more than
/// `max_total_mb`; unfinished ones stay whatever their size.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn old_and_surplus_recordings_are_deleted_oldest_first_and_partials_kept() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("recordings");
    let fake = |name: &str, mb: usize| {
        let d = root.join(name);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("meta.json"), "{}").unwrap();
        std::fs::write(d.join("frames.mjpeg"), vec![0u8; mb << 20]).unwrap();
        d
    };
    let old = fake("grasp-000001", 1);
    let year_ago = std::time::SystemTime::now() - Duration::from_secs(400 * 86_400);
    std::fs::File::open(&old).unwrap().set_modified(year_ago).unwrap();
    let (second, third) = (fake("grasp-000002", 2), fake("grasp-000003", 2));
    let partial = fake("grasp-000004.partial", 5);
    let s = common::start_in(dir, |c| {
        c.recording.keep_days = 365;
        c.recording.max_total_mb = 3;
    })
    .await;
    let deadline = Instant::now() + common::patience(5.0);
    while second.exists() && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(!old.exists(), "older than keep_days");
    assert!(!second.exists(), "the oldest while over max_total_mb");
    assert!(third.exists(), "within the limits");
    assert!(partial.exists(), "an unfinished recording is never deleted");
    s.stop().await;
}
