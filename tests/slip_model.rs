//! The shipped slip model (`models/slip.onnx`) loads through tract, has the declared shapes, and
//! gives what PyTorch gave at export on the same features (`models/slip.reference.csv`, written by
//! `models/train/train_slip.py --export`).

use sixthfinger::perception::features::FEATURES;
use sixthfinger::perception::model::LearnedSlip;
use std::path::Path;

#[test]
fn tract_reproduces_pytorch_frame_by_frame() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let mut model = LearnedSlip::load(&root.join("slip.onnx")).unwrap();
    let csv = std::fs::read_to_string(root.join("slip.reference.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap().split(',').count(), FEATURES + 1);
    let mut n = 0;
    for line in lines {
        let v: Vec<f32> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let features: [f32; FEATURES] = v[..FEATURES].try_into().unwrap();
        let (logit, next) = model.step(&features).unwrap();
        assert_eq!(next.shape(), [1, 1, 16]);
        model.set_state(next);
        let p = 1.0 / (1.0 + (-logit).exp());
        assert!((p - v[FEATURES]).abs() < 1e-3, "frame {n}: tract {p}, PyTorch {}", v[FEATURES]);
        n += 1;
    }
    assert_eq!(n, 60);
}

#[test]
fn a_missing_model_is_a_clear_error() {
    let e = LearnedSlip::load(Path::new("/nonexistent/slip.onnx")).err().unwrap().to_string();
    assert!(e.contains("/nonexistent/slip.onnx"), "{e}");
}
