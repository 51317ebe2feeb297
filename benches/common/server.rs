//! The service on the embedded simulator, for the benchmarks that drive it over its API.
// Each benchmark includes this file and uses what it needs of it.
#![allow(dead_code)]

use sixthfinger::config::Config;

/// A running service on a free loopback port, its data in a folder that lives as long as it.
pub struct BenchServer {
    pub running: sixthfinger::app::Running,
    _data: tempfile::TempDir,
}

/// Starts the service with the default configuration (the simulator) on a free port.
pub async fn start() -> BenchServer {
    let data = tempfile::tempdir().unwrap();
    let mut config = Config::default();
    config.server.bind = "127.0.0.1:0".parse().unwrap();
    config.server.data_dir = data.path().to_path_buf();
    let running = sixthfinger::app::start(config).await.expect("server starts");
    BenchServer { running, _data: data }
}
