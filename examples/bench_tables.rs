//! Rewrites the benchmark tables of `docs/evaluation.md` from the benches' JSON output: each
//! block between `<!-- bench: NAME -->` and `<!-- /bench -->` becomes the table of
//! `target/bench-results/NAME.json` (written by `cargo bench --bench NAME`), with its command,
//! date and machine. A block whose bench has not run keeps its table.
//!
//! Run: `cargo run --example bench_tables` after the benches.

use serde::Deserialize;
use std::path::Path;

#[derive(Deserialize)]
struct Results {
    bench: String,
    command: String,
    machine: String,
    date: String,
    columns: Vec<String>,
    rows: Vec<Vec<String>>,
}

const OPEN: &str = "<!-- bench: ";
const CLOSE: &str = "<!-- /bench -->";

fn main() -> anyhow::Result<()> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let doc_path = root.join("docs/evaluation.md");
    let doc = std::fs::read_to_string(&doc_path)?;
    let mut out = String::with_capacity(doc.len());
    let mut rest = doc.as_str();
    while let Some(at) = rest.find(OPEN) {
        let (before, block) = rest.split_at(at);
        out.push_str(before);
        let name_end = block.find(" -->").ok_or_else(|| anyhow::anyhow!("an unclosed `{OPEN}` marker"))?;
        let name = &block[OPEN.len()..name_end];
        let end = block.find(CLOSE).ok_or_else(|| anyhow::anyhow!("no `{CLOSE}` after the `{name}` block"))?;
        let json = root.join("target/bench-results").join(format!("{name}.json"));
        match std::fs::read(&json) {
            Ok(bytes) => {
                let results: Results =
                    serde_json::from_slice(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", json.display()))?;
                anyhow::ensure!(results.bench == name, "{} holds the bench `{}`", json.display(), results.bench);
                out.push_str(&format!("{OPEN}{name} -->\n{}{CLOSE}", table(&results)));
                println!("{name}: {} rows from {}", results.rows.len(), json.display());
            }
            Err(_) => {
                out.push_str(&block[..end + CLOSE.len()]);
                println!("{name}: kept (no {})", json.display());
            }
        }
        rest = &block[end + CLOSE.len()..];
    }
    out.push_str(rest);
    std::fs::write(&doc_path, out)?;
    Ok(())
}

fn table(r: &Results) -> String {
    let line = |cells: &[String]| {
        format!("| {} |\n", cells.iter().map(|c| c.replace('|', "\\|")).collect::<Vec<_>>().join(" | "))
    };
    let mut t = format!("`{}` on {}, {}:\n\n", r.command, r.machine, r.date);
    t.push_str(&line(&r.columns));
    t.push_str(&format!("|{}\n", "---|".repeat(r.columns.len())));
    for row in &r.rows {
        t.push_str(&line(row));
    }
    t
}
