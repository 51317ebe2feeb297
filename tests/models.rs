//! The shipped models (`models/`, trained by `models/train/`) through tract, as the service and
//! `eval` run them: each loads with the declared shapes; the slip GRU and the clip model give what
//! PyTorch gave at export; the clip model never reads a later frame; the touch model needs no
//! reference image. A missing or broken model stops start-up, named (more in `tests/detectors.rs`).

mod common;
#[path = "common/ffmpeg.rs"]
mod ffmpeg;

use ffmpeg::have_ffmpeg;
use sixthfinger::config::Config;
use sixthfinger::eval::{eval_touch, load_frame};
use sixthfinger::perception::features::FEATURES;
use sixthfinger::perception::model::{
    motion_says_slip, FusedSlip, LearnedSlip, LearnedTouch, WindowSlip, GRU_NEARLY_SURE, GRU_SURE,
};
use sixthfinger::perception::DetectorChoice;
use sixthfinger::perception::{DetectorSet, SlipDetector, TouchDetector};
use sixthfinger::sensor::import::VideoFrames;
use sixthfinger::sensor::Frame;
use std::path::{Path, PathBuf};

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models")
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/gelsight")
}

/// The first `n` frames of a fixture video, decoded by ffmpeg.
fn video_frames(video: &Path, n: usize) -> Vec<Frame> {
    VideoFrames::open(video).unwrap().read_frames(n).unwrap()
}

#[test]
fn tract_reproduces_pytorch_frame_by_frame() {
    let mut model = LearnedSlip::load(&models().join("slip.onnx")).unwrap();
    let csv = std::fs::read_to_string(models().join("slip.reference.csv")).unwrap();
    let mut lines = csv.lines();
    // The model reads the first `k` features the service computes; the reference holds those and
    // PyTorch's probability.
    let k = model.inputs();
    assert!(k <= FEATURES);
    assert_eq!(lines.next().unwrap().split(',').count(), k + 1);
    let mut n = 0;
    for line in lines {
        let v: Vec<f32> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let logit = model.step(&v[..k]).unwrap();
        assert!(!model.state().is_empty() && model.state().len() % 16 == 0, "{} wide", model.state().len());
        let p = 1.0 / (1.0 + (-logit).exp());
        assert!((p - v[k]).abs() < 1e-3, "frame {n}: tract {p}, PyTorch {}", v[k]);
        n += 1;
    }
    assert_eq!(n, 60);
}

#[test]
fn a_missing_model_is_a_clear_error() {
    let e = LearnedSlip::load(Path::new("/nonexistent/slip.onnx")).err().unwrap().to_string();
    assert_eq!(e, "cannot load the model /nonexistent/slip.onnx: no such file");
    let e = LearnedTouch::load(Path::new("/nonexistent/touch.onnx")).err().unwrap().to_string();
    assert!(e.contains("/nonexistent/touch.onnx"), "{e}");
    let e = WindowSlip::load(Path::new("/nonexistent/slip_timesformer.onnx")).err().unwrap().to_string();
    assert!(e.contains("/nonexistent/slip_timesformer.json") && e.contains("sidecar"), "{e}");
}

#[test]
fn a_slip_gru_file_that_is_not_a_gru_is_a_clear_error_naming_it() {
    // The touch model has no `state` input of the GRU's shape: the width cannot be read from it.
    let path = models().join("touch.onnx");
    let e = LearnedSlip::load(&path).err().unwrap().to_string();
    assert!(e.starts_with(&format!("cannot load the model {}", path.display())), "{e}");
    assert!(e.contains("state") && e.contains("[1, 1, width]"), "{e}");
}

#[test]
fn the_touch_model_tells_the_pressed_gel_from_the_untouched() {
    // Loading runs the model once on blank images and checks the [1,1] logit.
    let mut touch = LearnedTouch::load(&models().join("touch.onnx")).unwrap();
    // Frames 0 and 150 of one video: the gel before contact, and the box pressed in.
    let untouched = load_frame(&fixtures().join("untouched.png")).unwrap();
    let contact = load_frame(&fixtures().join("touch_set/contact.png")).unwrap();
    if touch.needs_reference() {
        assert_eq!(touch.touch_probability(&contact), 0.0, "no reference yet (before the first Start): no touch");
        touch.set_reference(&untouched);
    }
    let (none, pressed) = (touch.touch_probability(&untouched), touch.touch_probability(&contact));
    assert!(none < 0.5 && pressed > 0.5, "untouched gel rated {none}, the box pressed in rated {pressed}");
    // Nothing else is kept between frames.
    assert_eq!(touch.touch_probability(&untouched), none);
}

#[test]
fn tract_streams_the_clip_model_as_pytorch_did() {
    if !have_ffmpeg() {
        return;
    }
    // What PyTorch made of each frame of this clip at export (train_timesformer.py).
    let csv = std::fs::read_to_string(models().join("slip_timesformer.reference.csv")).unwrap();
    let expected: Vec<f32> = csv.lines().skip(1).map(|l| l.split(',').nth(1).unwrap().parse().unwrap()).collect();
    let frames = video_frames(&fixtures().join("slip_set/blue_box/g02/camera_2.avi"), 40);
    assert_eq!((frames.len(), expected.len()), (40, 40));
    let mut slip = WindowSlip::load(&models().join("slip_timesformer.onnx")).unwrap();
    slip.reset();
    for (n, (frame, want)) in frames.iter().zip(&expected).enumerate() {
        let p = slip.slip_probability(frame);
        assert!((p - want).abs() < 1e-3, "frame {n}: tract {p}, PyTorch {want}");
    }
}

#[test]
fn the_clip_model_never_reads_a_later_frame() {
    if !have_ffmpeg() {
        return;
    }
    let mut slip = WindowSlip::load(&models().join("slip_timesformer.onnx")).unwrap();
    let spec = slip.spec();
    assert!(spec.frames >= 1 && spec.stride >= 1 && spec.block >= 1, "{spec:?}");
    let frames = video_frames(&fixtures().join("slip_set/blue_box/g02/camera_2.avi"), 40);
    assert_eq!(frames.len(), 40);
    let stream = |slip: &mut WindowSlip, frames: &[Frame]| -> Vec<f32> {
        slip.reset();
        frames.iter().map(|f| slip.slip_probability(f)).collect()
    };
    let full = stream(&mut slip, &frames);
    let first20 = stream(&mut slip, &frames[..20]);
    assert_eq!(first20[..], full[..20], "the first 20 frames' ratings changed with the frames after them");
    let mut fresh = WindowSlip::load(&models().join("slip_timesformer.onnx")).unwrap();
    assert_eq!(stream(&mut fresh, &frames[..20]), first20, "a reset detector rates as a new one");
    assert!(full.iter().all(|p| (0.0..=1.0).contains(p)), "{full:?}");
    assert!(full.windows(2).any(|w| w[0] != w[1]), "the ratings follow the frames: {full:?}");
}

/// Whether this thread's AVX registers have their upper halves in use (XINUSE bit 2, read by
/// `xgetbv` with ECX = 1), or `None` where the CPU cannot say.
#[cfg(target_arch = "x86_64")]
fn avx_upper_in_use() -> Option<bool> {
    #[target_feature(enable = "xsave")]
    unsafe fn xinuse() -> u64 {
        std::arch::x86_64::_xgetbv(1)
    }
    // XGETBV with ECX = 1 exists where CPUID.(EAX = 0DH, ECX = 1):EAX bit 2 is set.
    let xgetbv1 = std::arch::x86_64::__cpuid_count(0xD, 1).eax & (1 << 2) != 0;
    if !(is_x86_feature_detected!("xsave") && is_x86_feature_detected!("avx") && xgetbv1) {
        return None;
    }
    // SAFETY: the CPU has XSAVE and XGETBV with ECX = 1 (checked above).
    Some(unsafe { xinuse() } & (1 << 2) != 0)
}

/// tract's assembly kernels leave the AVX registers' upper halves set, which makes every later
/// call into glibc's maths routines on that thread many times slower: each model run must
/// leave them cleared.
#[cfg(target_arch = "x86_64")]
#[test]
fn every_model_run_leaves_the_avx_upper_state_clear() {
    let Some(_) = avx_upper_in_use() else {
        eprintln!("this CPU cannot report its AVX register state (XGETBV 1): nothing to check");
        return;
    };
    let frame = load_frame(&fixtures().join("touch_set/contact.png")).unwrap();
    let untouched = load_frame(&fixtures().join("untouched.png")).unwrap();
    let mut touch = LearnedTouch::load(&models().join("touch.onnx")).unwrap();
    touch.set_reference(&untouched);
    let p = touch.touch_probability(&frame);
    assert_eq!(avx_upper_in_use(), Some(false), "after the touch model (p = {p})");
    let mut gru = LearnedSlip::load(&models().join("slip.onnx")).unwrap();
    let logit = gru.step(&[0.5; FEATURES]).unwrap();
    assert_eq!(avx_upper_in_use(), Some(false), "after the slip GRU (logit {logit})");
    let mut clip = WindowSlip::load(&models().join("slip_timesformer.onnx")).unwrap();
    clip.reset();
    let p = clip.slip_probability(&frame);
    assert_eq!(avx_upper_in_use(), Some(false), "after the clip model (p = {p})");
}

#[test]
fn eval_touch_with_the_model_needs_the_reference_column_only_if_the_model_has_that_input() {
    let t = tempfile::tempdir().unwrap();
    let (untouched, contact) = (fixtures().join("untouched.png"), fixtures().join("touch_set/contact.png"));
    let csv = format!("image,label\n{},none\n{},contact\n", untouched.display(), contact.display());
    std::fs::write(t.path().join("touch.csv"), csv).unwrap();
    let with_reference = fixtures().join("touch_set");
    if LearnedTouch::load(&models().join("touch.onnx")).unwrap().needs_reference() {
        let e = eval_touch(t.path(), "model", &models()).unwrap_err().to_string();
        assert!(e.contains("touch-cnn") && e.contains("add a `reference` column"), "{e}");
        let r = eval_touch(&with_reference, "model", &models()).unwrap();
        assert_eq!((r.images, r.detector.as_str()), (2, "model"));
        assert_eq!((r.accuracy, r.precision, r.recall), (1.0, 1.0, 1.0));
    } else {
        // A single-frame model: `image,label` is enough, and a reference column is ignored.
        for dataset in [t.path(), &with_reference] {
            let r = eval_touch(dataset, "model", &models()).unwrap();
            assert_eq!((r.images, r.detector.as_str()), (2, "model"));
            assert_eq!((r.accuracy, r.precision, r.recall), (1.0, 1.0, 1.0));
        }
    }
    // The baseline compares with the untouched gel: it says what the file lacks.
    let e = eval_touch(t.path(), "baseline", &models()).unwrap_err().to_string();
    assert!(e.contains("diff-baseline") && e.contains("add a `reference` column"), "{e}");
}

#[test]
fn every_detector_set_builds_from_the_shipped_models() {
    for set in DetectorSet::ALL {
        let built = set.build(&models()).unwrap_or_else(|e| panic!("{}: {e}", set.name()));
        assert_eq!(built.provenance().set, set.name());
        let expected = match set {
            DetectorSet::Baseline => ("diff-baseline", "marker-flow-baseline"),
            DetectorSet::Model => ("touch-cnn", "slip-gru"),
            DetectorSet::Timesformer => ("touch-cnn", "slip-timesformer"),
            DetectorSet::Fused => ("touch-cnn", "slip-fused"),
        };
        assert_eq!(built.names(), expected);
    }
}

/// The sphere of [`rendered_slide`](sixthfinger::sim::gel::rendered_slide) pressed and held, then
/// sliding from frame 40 from rest at 0.01 mm/frame²: a gentle onset, whose first frames of
/// travel the GRU rates under its sure level while the markers already move.
fn gentle_slide() -> Vec<Frame> {
    use sixthfinger::sim::physics::ContactState;
    let states: Vec<ContactState> = (0..60u32)
        .map(|f| {
            let normal_n = 4.0 * (f.saturating_sub(4) as f64 / 10.0).min(1.0);
            let t = f.saturating_sub(40) as f64;
            match f {
                0..40 => ContactState { normal_n, stick_ratio: 1.0, ..Default::default() },
                _ => ContactState {
                    normal_n,
                    shear_n: 0.6 * normal_n,
                    slipping: true,
                    slip_disp_m: 0.5e-5 * t * t,
                    ..Default::default()
                },
            }
        })
        .collect();
    sixthfinger::sim::gel::rendered_frames(3, &states)
}

#[test]
fn the_fused_detector_rates_a_frame_with_the_mean_of_the_two_slip_models_or_the_sure_grus() {
    if !have_ffmpeg() {
        return;
    }
    let real = video_frames(&fixtures().join("slip_set/blue_box/g02/camera_2.avi"), 40);
    let (mut apart, mut sure, mut nearly, mut after_sure) = (0usize, 0usize, 0usize, 0usize);
    for frames in [real, sixthfinger::sim::gel::rendered_slide(), gentle_slide()] {
        let mut features = sixthfinger::perception::features::SlipFeatures::new();
        features.reset(&frames[0]);
        let mut gru = LearnedSlip::load(&models().join("slip.onnx")).unwrap();
        let mut clip = WindowSlip::load(&models().join("slip_timesformer.onnx")).unwrap();
        let mut fused = FusedSlip::new(
            LearnedSlip::load(&models().join("slip.onnx")).unwrap(),
            WindowSlip::load(&models().join("slip_timesformer.onnx")).unwrap(),
        );
        for d in [&mut gru as &mut dyn SlipDetector, &mut clip, &mut fused] {
            d.reset();
        }
        let mut was_sure = false;
        for (n, f) in frames.iter().enumerate() {
            let (g, c) = (gru.slip_probability(f), clip.slip_probability(f));
            let gru_sure = gru.is_sure(g);
            let moving = motion_says_slip(&features.push(f));
            assert_eq!(gru_sure, g >= GRU_SURE || (g >= GRU_NEARLY_SURE && moving), "frame {n}: GRU {g}");
            let p = fused.slip_probability(f);
            let expected = if gru_sure { g } else { (g + c) / 2.0 };
            assert!((p - expected).abs() < 1e-6, "frame {n}: fused {p}, GRU {g}, clip {c}");
            assert_eq!(fused.is_sure(p), gru_sure, "frame {n}: fused is sure where its GRU is");
            apart += usize::from((g - c).abs() > 0.05 && !gru_sure);
            sure += usize::from(gru_sure);
            nearly += usize::from(gru_sure && g < GRU_SURE);
            // The clip model does not run on a sure frame; the clips after it still reach back
            // to it.
            after_sure += usize::from(was_sure && !gru_sure && (g - c).abs() > 0.05);
            was_sure |= gru_sure;
        }
    }
    // The two models disagree on some frames, so the mean is neither of them; on others (the
    // rendered slide) the GRU is sure, and its rating is the detector's.
    assert!(apart > 0, "the two slip models agreed on every frame");
    assert!(sure > 0, "the GRU was sure of no frame");
    assert!(after_sure > 0, "no frame after a sure one was rated with the clip model");
    assert!(nearly > 0, "no frame was sure by the GRU's rating and its motion together");
}

#[test]
fn the_fused_set_with_one_slip_model_missing_is_refused_naming_it() {
    for (present, missing) in [
        (&["slip.onnx"][..], "slip_timesformer.onnx, slip_timesformer.json"),
        (&["slip_timesformer.onnx", "slip_timesformer.json"], "slip.onnx"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        for file in ["touch.onnx"].iter().chain(present) {
            std::fs::copy(models().join(file), dir.path().join(file)).unwrap();
        }
        let e = DetectorSet::Fused.build(dir.path()).err().expect("half of `fused` is refused").to_string();
        assert!(e.contains(&format!("need {missing} in {}", dir.path().display())), "{e}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_service_runs_the_models_it_is_told_to_and_does_not_start_without_them() {
    let with_models = common::start_with(|c| {
        c.perception.detector = DetectorChoice::Fixed(DetectorSet::Model);
        c.perception.models_dir = models();
    })
    .await;
    let t = with_models.wait_for(3.0, "a frame", |t| t["frame_seq"].is_u64()).await;
    assert_eq!((t["touch_detector"].as_str(), t["slip_detector"].as_str()), (Some("touch-cnn"), Some("slip-gru")));
    with_models.stop().await;

    let dir = tempfile::tempdir().unwrap();
    let mut config = Config::default();
    config.server.bind = "127.0.0.1:0".parse().unwrap();
    config.server.data_dir = dir.path().join("data");
    config.perception.detector = DetectorChoice::Fixed(DetectorSet::Model);
    config.perception.models_dir = dir.path().join("empty");
    let e = match sixthfinger::app::start(config).await {
        Ok(_) => panic!("started `model` without its files"),
        Err(e) => format!("{e:#}"),
    };
    assert!(e.contains("touch.onnx, slip.onnx") && e.contains("perception.detector = \"model\""), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_broken_model_file_stops_start_up_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    std::fs::create_dir(&models).unwrap();
    std::fs::write(models.join("touch.onnx"), "not a model, a text file\n").unwrap();
    std::fs::copy(self::models().join("slip.onnx"), models.join("slip.onnx")).unwrap();
    let mut config = Config::default();
    config.server.bind = "127.0.0.1:0".parse().unwrap();
    config.server.data_dir = dir.path().join("data");
    config.perception.detector = DetectorChoice::Fixed(DetectorSet::Model);
    config.perception.models_dir = models.clone();
    let e = match sixthfinger::app::start(config).await {
        Ok(_) => panic!("started with a broken touch.onnx"),
        Err(e) => format!("{e:#}"),
    };
    assert!(e.contains(&models.join("touch.onnx").display().to_string()), "{e}");
    assert!(e.contains("perception.detector"), "{e}");
}
