//! Our virtual MX-64 against an independent implementation of Protocol 2.0: ROBOTIS's own Python
//! SDK (`dynamixel-sdk` from PyPI, pinned in tests/sdk/requirements.txt) drives
//! `sixthfinger sim servo` over its pseudo-terminal — ping and model number, every register the
//! driver uses, status-block and sync reads, sync writes, each error reply, reboot.
//!
//! The venv is made on first use under the target dir. Outside CI, no Python or no PyPI skips
//! the test with a message; in CI it fails.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn venv_python() -> Option<PathBuf> {
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dynamixel-sdk-venv");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/sdk/venv.sh");
    let out = Command::new("bash").arg(&script).arg(&venv).stderr(Stdio::inherit()).output();
    match out {
        Ok(o) if o.status.success() => Some(PathBuf::from(String::from_utf8_lossy(&o.stdout).trim())),
        other => {
            assert!(
                std::env::var_os("CI").is_none(),
                "could not install dynamixel-sdk into {}: {other:?}",
                venv.display()
            );
            eprintln!("SKIPPED: could not create a venv with dynamixel-sdk ({} {})", script.display(), venv.display());
            None
        }
    }
}

/// Kills the virtual servo when the test ends, pass or fail.
struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn robotis_sdk_agrees_with_the_virtual_mx64() {
    let Some(python) = venv_python() else { return };
    let mut servo = Child(
        Command::new(env!("CARGO_BIN_EXE_sixthfinger"))
            .args(["sim", "servo", "--id", "1"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("sixthfinger sim servo starts"),
    );
    let mut first = String::new();
    BufReader::new(servo.0.stdout.take().unwrap()).read_line(&mut first).unwrap();
    let pty = first.trim();
    assert!(pty.starts_with("/dev/pts/"), "the first line is the pty path: {first:?}");

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/sdk/conformance.py");
    let out = Command::new(&python).arg(&script).arg(pty).arg("1").output().expect("python runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap_or("{}")).unwrap_or_default();
    assert!(summary["checks"].as_u64().unwrap_or(0) >= 25, "the SDK ran its checks: {summary}");
    assert_eq!(summary["failed"], serde_json::json!([]), "the SDK disagrees with the virtual servo");
    assert!(out.status.success());
}
