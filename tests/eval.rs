//! `sixthfinger eval slip|touch` on tiny fixture sets derived from the shared GelSight Mini
//! recordings (BSD-2-Clause, see tests/fixtures/gelsight/): the documented JSON, the expected
//! decisions, errors that name the file, and a detector that never reads frames from the future.

#[path = "common/ffmpeg.rs"]
mod ffmpeg;

use ffmpeg::have_ffmpeg;
use serde_json::Value;
use sixthfinger::domain::settings::GraspSettings;
use sixthfinger::eval::{default_models_dir, eval_slip, eval_touch, perception, run_video, DETECTORS};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/gelsight")
}

fn keys(v: &Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
    k.sort();
    k
}

fn sorted(k: &[&str]) -> Vec<String> {
    let mut k: Vec<String> = k.iter().map(|s| s.to_string()).collect();
    k.sort();
    k
}

#[test]
fn eval_slip_writes_the_documented_json_through_the_cli() {
    if !have_ffmpeg() {
        return;
    }
    let out = Command::new(env!("CARGO_BIN_EXE_sixthfinger"))
        .args(["eval", "slip", "--dataset"])
        .arg(fixtures().join("slip_set"))
        .args(["--json", "-"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: Value = serde_json::from_slice(&out.stdout).expect("standard output is the JSON report alone");
    assert_eq!(
        keys(&r),
        sorted(&[
            "videos",
            "slip_videos",
            "stable_videos",
            "balanced_accuracy",
            "slip_recall",
            "false_alarm_rate",
            "grasp_balanced_accuracy",
            "ms_per_frame_median",
            "ms_per_frame_p99",
            "detector",
            "results"
        ])
    );
    assert_eq!(
        (r["videos"].as_u64(), r["slip_videos"].as_u64(), r["stable_videos"].as_u64()),
        (Some(2), Some(1), Some(1))
    );
    assert_eq!(r["detector"], "baseline");
    let results = r["results"].as_array().unwrap();
    for v in results {
        assert_eq!(keys(v), sorted(&["object", "grasp", "camera", "label", "predicted", "first_alarm_frame"]));
    }
    assert!(r["ms_per_frame_median"].as_f64().unwrap() > 0.0);
}

#[test]
fn short_real_clips_get_the_expected_decisions() {
    if !have_ffmpeg() {
        return;
    }
    let r = eval_slip(&fixtures().join("slip_set"), "baseline", &default_models_dir(), |_| {}).unwrap();
    let by_grasp = |g: &str| r.results.iter().find(|v| v.grasp == g).unwrap();
    // A box held still (stable): no alarm. A box sliding out (slip): the alarm fires early.
    assert_eq!(by_grasp("g01").predicted, "stable", "{:?}", by_grasp("g01"));
    assert_eq!(by_grasp("g02").predicted, "slip", "{:?}", by_grasp("g02"));
    assert!(by_grasp("g02").first_alarm_frame.unwrap() < 40);
    assert_eq!((r.balanced_accuracy, r.grasp_balanced_accuracy, r.false_alarm_rate), (1.0, 1.0, 0.0));
}

#[test]
fn the_detector_never_reads_frames_from_the_future() {
    if !have_ffmpeg() {
        return;
    }
    // The decisions of the first k frames must not change when the video ends after frame k.
    let video = fixtures().join("slip_set/blue_box/g02/camera_2.avi");
    let dir = tempfile::tempdir().unwrap();
    let settings = GraspSettings::default();
    let settle = Duration::from_millis(200);
    let cuts: Vec<(usize, PathBuf)> = [10usize, 16, 25]
        .into_iter()
        .map(|k| {
            let cut = dir.path().join(format!("first{k}.avi"));
            let ok = Command::new("ffmpeg")
                .args(["-v", "error", "-y", "-i"])
                .arg(&video)
                .args(["-frames:v", &k.to_string(), "-c", "copy"])
                .arg(&cut)
                .status()
                .unwrap();
            assert!(ok.success());
            (k, cut)
        })
        .collect();
    for name in DETECTORS {
        // One detector for every run, as `eval slip` does: each video starts it afresh.
        let mut detectors = perception(name, &default_models_dir()).unwrap();
        let full = run_video(&video, &mut detectors, &settings, settle).unwrap();
        assert_eq!(full.per_frame.len(), 40);
        for (k, cut) in &cuts {
            let part = run_video(cut, &mut detectors, &settings, settle).unwrap();
            assert_eq!(part.per_frame.len(), *k);
            assert_eq!(
                part.per_frame[..],
                full.per_frame[..*k],
                "{name}: decisions up to frame {k} changed with the future"
            );
        }
        if *name == "baseline" {
            // The slip event itself falls inside the window the prefixes cover.
            assert!(full.per_frame.iter().any(|d| d.2));
        }
    }
}

#[test]
fn eval_touch_scores_contact_against_the_untouched_gel() {
    let r = eval_touch(&fixtures().join("touch_set"), "baseline", &default_models_dir()).unwrap();
    let v = serde_json::to_value(&r).unwrap();
    for k in ["images", "accuracy", "precision", "recall", "ms_per_frame_median"] {
        assert!(v.get(k).is_some(), "missing {k}: {v}");
    }
    assert_eq!(r.images, 2);
    assert_eq!((r.accuracy, r.precision, r.recall), (1.0, 1.0, 1.0));
}

#[test]
fn unreadable_files_and_unknown_detectors_are_named() {
    let t = tempfile::tempdir().unwrap();
    std::fs::write(t.path().join("touch.csv"), "image,label,reference\nmissing.png,none,missing.png\n").unwrap();
    let e = eval_touch(t.path(), "baseline", &default_models_dir()).unwrap_err().to_string();
    assert!(e.contains("missing.png"), "{e}");
    std::fs::write(t.path().join("broken.png"), b"not a png").unwrap();
    std::fs::write(t.path().join("touch.csv"), "image,label,reference\nbroken.png,none,broken.png\n").unwrap();
    let e = eval_touch(t.path(), "baseline", &default_models_dir()).unwrap_err().to_string();
    assert!(e.contains("broken.png") && e.contains("not a readable image"), "{e}");
    let e = eval_slip(&fixtures().join("slip_set"), "timesformer-xl", &default_models_dir(), |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("timesformer-xl") && e.contains("baseline"), "{e}");
    if have_ffmpeg() {
        std::fs::write(t.path().join("grasps.csv"), "object,grasp,label,camera_0\nmug,g01,slip,mug/g01/camera_0.avi\n")
            .unwrap();
        let e = eval_slip(t.path(), "baseline", &default_models_dir(), |_| {}).unwrap_err().to_string();
        assert!(e.contains("mug/g01/camera_0.avi"), "{e}");
    }
}
