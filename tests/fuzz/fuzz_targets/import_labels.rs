//! Any text as an import's grasps.csv: every row that is accepted names folders and videos that
//! stay inside the output and dataset folders.
#![no_main]

use sixthfinger::sensor::import::parse_labels;
use std::path::{Component, Path};

fn stays_inside(p: &Path) -> bool {
    p.components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(rows) = parse_labels(Path::new("grasps.csv"), text) else { return };
    for row in rows {
        for (camera, video) in &row.videos {
            let dest = Path::new(&row.object).join(&row.grasp).join(camera);
            assert!(stays_inside(&dest) && dest.components().count() == 3, "{dest:?}");
            assert!(stays_inside(Path::new(video)), "{video:?}");
        }
    }
});
