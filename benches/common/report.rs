//! A bench's one table of results, printed as it runs and written as JSON to
//! `target/bench-results/<bench>.json` when it ends, with the command and the machine: the input
//! of `cargo run --example bench_tables`, which rewrites that bench's table in
//! `docs/evaluation.md`.
// Each benchmark includes this file and uses what it needs of it.
#![allow(dead_code)]

use std::path::PathBuf;

pub struct Report {
    bench: &'static str,
    command: String,
    columns: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Report {
    /// A table for `bench`, run by `command`, with these column headings (the first names the row).
    pub fn new(bench: &'static str, command: &str, columns: &[&str]) -> Report {
        Report {
            bench,
            command: command.to_string(),
            columns: columns.iter().map(|c| c.to_string()).collect(),
            rows: Vec::new(),
        }
    }

    /// One row: its cells as printed, one per column.
    pub fn row(&mut self, cells: Vec<String>) {
        assert_eq!(cells.len(), self.columns.len(), "a row of {} needs a cell per column", self.bench);
        println!("  {}", cells.join(" | "));
        self.rows.push(cells);
    }

    /// A row named `name` with the median and p99 of `sorted_ms` and the cells `more`.
    pub fn timing(&mut self, name: &str, sorted_ms: &[f64], more: &[String]) {
        let mut cells = vec![name.to_string(), ms(quantile(sorted_ms, 0.5)), ms(quantile(sorted_ms, 0.99))];
        cells.extend(more.iter().cloned());
        self.row(cells);
    }

    /// Writes the table as JSON (and says where).
    pub fn write(&self) {
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/bench-results");
        let json = serde_json::json!({
            "bench": self.bench,
            "command": self.command,
            "machine": machine(),
            "date": date(),
            "columns": self.columns,
            "rows": self.rows,
        });
        let path = dir.join(format!("{}.json", self.bench));
        let written = std::fs::create_dir_all(&dir)
            .and_then(|()| std::fs::write(&path, serde_json::to_string_pretty(&json).expect("JSON")));
        match written {
            Ok(()) => println!("results written to {}", path.display()),
            Err(e) => eprintln!("cannot write {}: {e}", path.display()),
        }
    }
}

/// The value at quantile `q` of sorted values (nearest rank).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Milliseconds as a table shows them: three significant figures or so.
pub fn ms(v: f64) -> String {
    match v {
        v if v < 1.0 => format!("{v:.3} ms"),
        v if v < 100.0 => format!("{v:.2} ms"),
        v => format!("{v:.0} ms"),
    }
}

/// The processor's model, its cores, and the cores this process may use where fewer (`taskset`).
fn machine() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let cpu = info
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .map_or_else(|| std::env::consts::ARCH.to_string(), |m| m.trim().to_string());
    let cores = info.lines().filter(|l| l.starts_with("processor")).count().max(1);
    match std::thread::available_parallelism().map_or(cores, |n| n.get()) {
        mine if mine < cores => format!("{cpu}, {cores} cores, pinned to {mine}"),
        _ => format!("{cpu}, {cores} cores"),
    }
}

/// Today's date (UTC), as YYYY-MM-DD.
fn date() -> String {
    time::OffsetDateTime::now_utc().date().to_string()
}
