//! The command line as an operator meets it: help that explains every flag, and start-up errors
//! that name the bad key, the busy port or the unusable folder, with a non-zero exit.

use std::process::Command;

fn sixthfinger(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sixthfinger")).args(args).env("RUST_LOG", "warn").output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}

#[test]
fn help_explains_every_flag_and_subcommand() {
    let (ok, text) = sixthfinger(&["--help"]);
    assert!(ok, "{text}");
    for word in ["serve", "devices", "sim", "--config", "--bind", "--data-dir"] {
        assert!(text.contains(word), "--help mentions {word}: {text}");
    }
    let (ok, text) = sixthfinger(&["serve", "--help"]);
    assert!(ok && text.contains("ADDR:PORT") && text.contains("127.0.0.1:8080"), "{text}");
}

#[test]
fn a_bad_config_value_stops_start_up_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("bad.toml");
    std::fs::write(&config, "[control]\ntick_ms = 500\n").unwrap();
    let (ok, text) =
        sixthfinger(&["serve", "--config", config.to_str().unwrap(), "--data-dir", dir.path().to_str().unwrap()]);
    assert!(!ok, "refused: {text}");
    assert!(text.contains("control.tick_ms") && text.contains("between 1 and 100"), "{text}");

    std::fs::write(&config, "[grasp]\nforce_step = 10\n").unwrap();
    let (ok, text) = sixthfinger(&["serve", "--config", config.to_str().unwrap()]);
    assert!(!ok && text.contains("force_step"), "an unknown key is named: {text}");

    let (ok, text) = sixthfinger(&["serve", "--config", "/nonexistent/sixthfinger.toml"]);
    assert!(!ok && text.contains("cannot read config file /nonexistent/sixthfinger.toml"), "{text}");
}

#[test]
fn a_busy_port_and_an_unusable_data_dir_are_explained() {
    let dir = tempfile::tempdir().unwrap();
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = busy.local_addr().unwrap().to_string();
    let (ok, text) = sixthfinger(&["serve", "--bind", &addr, "--data-dir", dir.path().to_str().unwrap()]);
    assert!(!ok && text.contains("cannot listen on") && text.contains("--bind"), "{text}");

    let file = dir.path().join("not-a-folder");
    std::fs::write(&file, "").unwrap();
    let (ok, text) = sixthfinger(&["serve", "--bind", "127.0.0.1:0", "--data-dir", file.to_str().unwrap()]);
    assert!(!ok && text.contains("cannot open the database"), "{text}");
}
