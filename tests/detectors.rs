//! The detectors the service runs are the ones it was told to run, or it does not start: a model
//! file that is missing, truncated or of the wrong shape stops start-up with its name; `auto` on
//! real gel needs the learned models unless the baselines are allowed, and then the dashboard
//! says so; every grasp's row and recording name the model files that judged it, by SHA-256.

mod common;

use common::state_is;
use serde_json::Value;
use sixthfinger::config::SensorKind;
use sixthfinger::perception::{DetectorChoice, DetectorSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models")
}

/// A folder holding `files` copied from the shipped models.
fn models_with(files: &[&str]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for f in files {
        std::fs::copy(shipped().join(f), dir.path().join(f)).unwrap();
    }
    dir
}

const ALL_FILES: [&str; 4] = ["touch.onnx", "slip.onnx", "slip_timesformer.onnx", "slip_timesformer.json"];

/// SHA-256 of `path` as coreutils' `sha256sum` computes it: a hash the service did not make.
fn sha256sum(path: &Path) -> String {
    let out = Command::new("sha256sum").arg(path).output().expect("sha256sum runs");
    assert!(out.status.success());
    String::from_utf8(out.stdout).unwrap().split_whitespace().next().unwrap().to_string()
}

/// A config file in `dir` with this `[perception]` section, bound to a free port.
fn config_file(dir: &Path, perception: &str) -> PathBuf {
    let path = dir.join("sixthfinger.toml");
    let text =
        format!("[server]\nbind = \"127.0.0.1:0\"\ndata_dir = \"{}\"\n\n[perception]\n{perception}\n", dir.display());
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn each_explicit_choice_without_its_files_stops_start_up_within_seconds_naming_them() {
    // An empty folder, as an installed service run away from the source tree finds it.
    let cwd = tempfile::tempdir().unwrap();
    let models = cwd.path().join("models");
    std::fs::create_dir(&models).unwrap();
    for set in [DetectorSet::Model, DetectorSet::Timesformer, DetectorSet::Fused] {
        let config = config_file(cwd.path(), &format!("detector = \"{}\"\nmodels_dir = \"models\"", set.name()));
        for command in ["serve", "check-config"] {
            let (ok, text, secs) = common::run_to_exit(&[command, "--config", config.to_str().unwrap()], cwd.path());
            assert!(!ok, "{command} with `{}` and no model files succeeded: {text}", set.name());
            assert!(secs < 10.0, "{command} took {secs:.1} s to refuse");
            for file in set.files() {
                assert!(text.contains(file), "{command} `{}`: {file} is named: {text}", set.name());
            }
            assert!(text.contains(&models.display().to_string()), "the folder looked in is named: {text}");
            assert!(text.contains("models_dir"), "the fix is named: {text}");
            assert!(!text.contains("falling back"), "{text}");
        }
    }
}

#[test]
fn a_truncated_model_and_a_sidecar_of_another_shape_are_refused_with_their_names() {
    let cwd = tempfile::tempdir().unwrap();
    let models = models_with(&ALL_FILES);
    let config =
        config_file(cwd.path(), &format!("detector = \"fused\"\nmodels_dir = \"{}\"", models.path().display()));
    let config = config.to_str().unwrap();
    let (ok, text, _) = common::run_to_exit(&["check-config", config], cwd.path());
    assert!(ok, "the shipped models pass: {text}");
    for file in ALL_FILES {
        let hash = sha256sum(&models.path().join(file));
        assert!(text.contains(&hash), "check-config lists {file} with its SHA-256 {hash}: {text}");
    }

    let touch = models.path().join("touch.onnx");
    let whole = std::fs::read(&touch).unwrap();
    std::fs::write(&touch, &whole[..whole.len() / 2]).unwrap();
    for command in ["check-config", "serve"] {
        let (ok, text, _) = common::run_to_exit(&[command, "--config", config], cwd.path());
        assert!(!ok && text.contains(&touch.display().to_string()), "{command}: a truncated touch.onnx: {text}");
    }
    std::fs::write(&touch, &whole).unwrap();

    // The shipped clip model takes 4 frames; a sidecar of 8 is of another export.
    let sidecar = models.path().join("slip_timesformer.json");
    std::fs::write(&sidecar, r#"{"frames": 8, "stride": 6, "block": 5}"#).unwrap();
    for command in ["check-config", "serve"] {
        let (ok, text, _) = common::run_to_exit(&[command, "--config", config], cwd.path());
        assert!(!ok, "{command}: a sidecar of another shape is refused: {text}");
        assert!(text.contains("slip_timesformer.onnx") && text.contains(&sidecar.display().to_string()), "{text}");
        assert!(text.contains("[1, 4, 3, 48, 64]") && text.contains("[1, 8, 3, 48, 64]"), "both shapes: {text}");
    }
}

/// The recording folder of grasp `grasp_id` in the data dir `data`, once it is finished.
async fn finished_recording(data: &Path, grasp_id: i64) -> PathBuf {
    let dir = data.join(format!("recordings/grasp-{grasp_id:06}"));
    let deadline = Instant::now() + common::patience(5.0);
    while !dir.join("meta.json").is_file() {
        assert!(Instant::now() < deadline, "no finished recording at {}", dir.display());
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    dir
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_grasp_names_its_model_files_and_auto_on_real_gel_needs_them() {
    // A grasp judged by the `model` set on the simulator.
    let s = common::start_with(|c| {
        c.perception.detector = DetectorChoice::Fixed(DetectorSet::Model);
        c.perception.models_dir = shipped();
    })
    .await;
    let expected: Vec<Value> = DetectorSet::Model
        .files()
        .iter()
        .map(|f| serde_json::json!({"file": f, "sha256": sha256sum(&shipped().join(f))}))
        .collect();
    let state = s.wait_for(3.0, "a frame", |t| t["frame_seq"].is_u64()).await;
    let d = &state["detectors"];
    assert_eq!((d["set"].as_str(), d["choice"].as_str()), (Some("model"), Some("model")), "{d}");
    assert_eq!((d["touch"].as_str(), d["slip"].as_str()), (Some("touch-cnn"), Some("slip-gru")), "{d}");
    assert_eq!(d["models"], Value::Array(expected.clone()), "the state names each file by its hash");
    assert!(d["alarm"].is_null(), "{d}");
    let (_, body) = s.press("/api/v1/grasp/start").await;
    let id = body["grasp_id"].as_i64().expect("a grasp started");
    // Some frames into the grasp, so that its recording has them to replay.
    let seq = state["frame_seq"].as_u64().unwrap();
    s.wait_for(5.0, "ten frames of the grasp", |t| t["frame_seq"].as_u64() > Some(seq + 10)).await;
    s.press("/api/v1/grasp/release").await;
    s.wait_for(5.0, "idle", |t| state_is(t, "idle")).await;
    let (code, grasp) = s.get(&format!("/api/v1/grasps/{id}")).await;
    assert_eq!(code, 200, "{grasp}");
    assert_eq!(grasp["detectors"], "model", "{grasp}");
    assert_eq!(grasp["models"], Value::Array(expected.clone()), "the grasp's row names its models: {grasp}");
    let recording = finished_recording(s.dir.path(), id).await;
    let meta: Value = serde_json::from_slice(&std::fs::read(recording.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["detectors"]["set"], "model", "{meta}");
    assert_eq!(meta["detectors"]["models"], Value::Array(expected), "the recording names its models: {meta}");
    let data = s.stop().await;

    // That recording replayed is real gel: `auto` runs `fused`, which needs its files.
    let empty = tempfile::tempdir().unwrap();
    let replayed = |allow: bool| {
        let (recording, models) = (recording.clone(), empty.path().to_path_buf());
        move |c: &mut sixthfinger::config::Config| {
            c.hardware.sensor = SensorKind::Replay;
            c.replay.path = recording;
            c.perception.detector = DetectorChoice::Auto;
            c.perception.models_dir = models;
            c.perception.allow_baselines_on_real_gel = allow;
        }
    };
    let mut config = sixthfinger::config::Config::default();
    config.server.bind = "127.0.0.1:0".parse().unwrap();
    let refused_in = tempfile::tempdir().unwrap();
    config.server.data_dir = refused_in.path().to_path_buf();
    replayed(false)(&mut config);
    let e = match sixthfinger::app::start(config).await {
        Ok(_) => panic!("auto on a replay started without the models"),
        Err(e) => format!("{e:#}"),
    };
    assert!(e.contains("`fused`") && e.contains("touch.onnx") && e.contains("slip_timesformer.json"), "{e}");
    assert!(e.contains("allow_baselines_on_real_gel = true"), "the way out is named: {e}");

    let allowed = common::start_with(replayed(true)).await;
    let state = allowed.wait_for(3.0, "replayed frames", |t| t["frame_seq"].is_u64()).await;
    let d = &state["detectors"];
    assert_eq!((d["set"].as_str(), d["choice"].as_str()), (Some("baseline"), Some("auto")), "{d}");
    let alarm = d["alarm"].as_str().expect("a standing alarm");
    assert!(alarm.contains("non-learned baseline") && alarm.contains("at chance on real gel"), "{alarm}");
    let page = allowed.http.get(allowed.url("/")).send().await.unwrap().text().await.unwrap();
    assert!(page.contains("id=\"detector-alarm\"") && page.contains("at chance on real gel"), "the page shows it");
    assert!(page.contains("<strong>baseline</strong> (auto)"), "the Grasp card names the detectors");
    allowed.stop().await;
    drop(data);
}

#[test]
fn the_model_card_lists_the_hashes_of_the_shipped_files() {
    let card = std::fs::read_to_string(shipped().join("MODEL_CARD.md")).unwrap();
    for file in ALL_FILES {
        let line = format!("{}  {file}\n", sha256sum(&shipped().join(file)));
        assert!(card.contains(&line), "models/MODEL_CARD.md lists {line} (run `sha256sum` in models/)");
    }
}
