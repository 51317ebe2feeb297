//! ffmpeg for the tests that decode the fixture videos: `.ci/run` installs it; elsewhere those
//! tests skip with a note when it is missing.

use std::process::Command;

/// Whether `ffmpeg` runs; in CI (`CI` set) a missing ffmpeg fails the test instead.
pub fn have_ffmpeg() -> bool {
    let ok = Command::new("ffmpeg").arg("-version").output().is_ok_and(|o| o.status.success());
    if !ok {
        assert!(std::env::var_os("CI").is_none(), "ffmpeg must be installed in CI (.ci/run)");
        eprintln!("skipping: ffmpeg is not installed (apt-get install ffmpeg)");
    }
    ok
}
