//! The database on disk: migrations create it, grasps cut short by a crash or a shutdown are
//! recorded as aborted, and nothing that was committed is lost across restarts.

mod common;

use common::state_is;
use sixthfinger::domain::settings::GraspSettings;
use sixthfinger::domain::trial::Record;
use sixthfinger::provenance::{ModelFile, Provenance};
use sixthfinger::store::{NewObject, Store};

#[tokio::test]
async fn a_grasp_running_at_a_crash_is_marked_aborted_at_the_next_start() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nested/folder/sixthfinger.db");
    let judges = Provenance {
        set: "model".into(),
        touch: "touch-cnn".into(),
        slip: "slip-gru".into(),
        models: vec![ModelFile { file: "touch.onnx".into(), sha256: "ab".repeat(32) }],
    };
    {
        let store = Store::open(&path).await.unwrap();
        store.add_object(&NewObject { name: "mug".into(), mass_g: Some(300.0), ..Default::default() }).await.unwrap();
        let started = Record::GraspStarted {
            id: 7,
            at_ms: 1000,
            object_id: Some(1),
            patient_id: None,
            settings: GraspSettings::default(),
            detectors: std::sync::Arc::new(judges.clone()),
        };
        store.apply(&started).await.unwrap();
        assert_eq!(store.grasp(7).await.unwrap().end_reason, None, "running");
        // No end recorded, no clean close: as if the process died here.
    }
    assert!(path.is_file(), "the database is a real file on disk");
    let store = Store::open(&path).await.unwrap();
    let g = store.grasp(7).await.unwrap();
    assert_eq!(g.end_reason.as_deref(), Some("aborted"));
    assert_eq!((g.peak_current_ma, g.slip_count), (None, None), "what was never measured stays unknown");
    assert_eq!(g.detectors.as_deref(), Some("model"), "the row says which detectors judged it");
    assert_eq!(g.models.map(|m| m.0), Some(judges.models), "and which model files, by hash");
    assert_eq!(store.objects().await.unwrap().len(), 1, "committed rows survive");
    assert_eq!(store.next_grasp_id().await.unwrap(), 8);
    // Nothing is known of how it went: it is no trial's default target, nor can it be named.
    use sixthfinger::store::{NewTrial, Outcome, StoreError};
    let trial = |grasp_id| NewTrial {
        grasp_id,
        object_id: None,
        patient_id: None,
        outcome: Outcome::Success,
        notes: String::new(),
    };
    match store.add_trial(&trial(None), "alice").await {
        Err(StoreError::Conflict { field: "grasp_id", message }) => {
            assert!(message.contains("no finished grasp"), "{message}")
        }
        other => panic!("an aborted grasp is not the default target: {other:?}"),
    }
    match store.add_trial(&trial(Some(7)), "alice").await {
        Err(StoreError::Conflict { field: "grasp_id", message }) => assert!(message.contains("aborted"), "{message}"),
        other => panic!("an aborted grasp cannot be judged: {other:?}"),
    }
    store.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stopping_the_service_mid_grasp_records_it_as_aborted() {
    let s = common::start().await;
    let (code, _) = s.press("/api/v1/grasp/start").await;
    assert_eq!(code, 200);
    s.wait_for(5.0, "holding", |t| state_is(t, "holding")).await;
    let dir = s.stop().await;
    let store = Store::open(&dir.path().join("sixthfinger.db")).await.unwrap();
    let g = &store.grasps(1).await.unwrap()[0];
    assert_eq!(g.end_reason.as_deref(), Some("aborted"));
    assert!(g.ended_at_ms.unwrap() > g.started_at_ms, "the real end time was recorded, not a crash guess");
    store.close().await;
}
