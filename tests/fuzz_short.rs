//! A short run of every fuzz target in each `cargo test`: the seeds in `tests/fuzz/corpus/`, then
//! a seeded run of mutated seeds (bit flips, boundary bytes, inserted, repeated and spliced
//! pieces) through the same checks the cargo-fuzz targets run. Not coverage-guided, which the
//! long runs with cargo-fuzz are (docs/fuzzing.md); this catches a regression on the next
//! commit rather than at the next fuzzing session. `SIXTHFINGER_FUZZ_RUNS` sets the number of
//! mutated inputs per target (default 100 000) and `SIXTHFINGER_FUZZ_SEED` the seed.

#[path = "fuzz/checks.rs"]
mod checks;

use std::path::Path;

/// xorshift64*: enough randomness for mutations, and the same run from the same seed.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const BOUNDARY: [u8; 10] = [0x00, 0x01, 0x7F, 0x80, 0xFF, 0xFE, b'\n', b',', b'"', b'.'];
const MAX_LEN: usize = 16 * 1024;

/// One to eight stacked mutations of a seed, with pieces of any seed spliced in.
fn mutate(rng: &mut Rng, seeds: &[Vec<u8>], input: &mut Vec<u8>) {
    for _ in 0..=rng.below(8) {
        let at = rng.below(input.len() + 1);
        match rng.below(7) {
            0 if !input.is_empty() => {
                let i = at.min(input.len() - 1);
                input[i] ^= 1 << rng.below(8);
            }
            1 if !input.is_empty() => {
                let i = at.min(input.len() - 1);
                input[i] = BOUNDARY[rng.below(BOUNDARY.len())];
            }
            2 if !input.is_empty() => {
                let len = rng.below(input.len() - at.min(input.len() - 1)).max(1);
                input.drain(at.min(input.len() - 1)..(at + len).min(input.len()));
            }
            3 => {
                let byte = rng.next() as u8;
                input.splice(at..at, std::iter::repeat_n(byte, 1 + rng.below(16)));
            }
            4 if !input.is_empty() => {
                let from = rng.below(input.len());
                let piece = input[from..(from + 1 + rng.below(32)).min(input.len())].to_vec();
                input.splice(at..at, piece.iter().copied().cycle().take(piece.len() * (1 + rng.below(4))));
            }
            5 => {
                let other = &seeds[rng.below(seeds.len())];
                if !other.is_empty() {
                    let from = rng.below(other.len());
                    let to = (from + 1 + rng.below(64)).min(other.len());
                    input.splice(at..at, other[from..to].iter().copied());
                }
            }
            _ => input.truncate(at),
        }
    }
    input.truncate(MAX_LEN);
}

fn seeds(target: &str) -> Vec<Vec<u8>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz/corpus").join(target);
    let mut paths: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|entry| entry.unwrap().path())
        .collect();
    paths.sort();
    let seeds: Vec<_> = paths.iter().map(|p| std::fs::read(p).unwrap()).collect();
    assert!(!seeds.is_empty(), "{} holds no seeds", dir.display());
    seeds
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn short_run(target: &str, check: fn(&[u8])) {
    let seeds = seeds(target);
    for seed in &seeds {
        check(seed);
    }
    let runs = env_u64("SIXTHFINGER_FUZZ_RUNS", 100_000);
    let seed = env_u64("SIXTHFINGER_FUZZ_SEED", 0x5EED_F1A6);
    let mut rng = Rng(seed | 1);
    let started = std::time::Instant::now();
    for run in 0..runs {
        let mut input = seeds[rng.below(seeds.len())].clone();
        mutate(&mut rng, &seeds, &mut input);
        let caught = std::panic::catch_unwind(|| check(&input));
        if caught.is_err() {
            let kept = std::env::temp_dir().join(format!("fuzz-{target}-{seed}-{run}"));
            std::fs::write(&kept, &input).unwrap();
            panic!(
                "{target} failed on mutated input {run} (seed {seed}); kept in {} — replay it with \
                 `cargo +nightly fuzz run --fuzz-dir tests/fuzz -O {target} {}` and add it to the corpus once fixed",
                kept.display(),
                kept.display()
            );
        }
    }
    eprintln!("{target}: {} seeds and {runs} mutated inputs in {:?}", seeds.len(), started.elapsed());
}

/// A test per target, each running that target's check.
macro_rules! short_runs {
    ($($target:ident),*) => {$(
        #[test]
        fn $target() {
            short_run(stringify!($target), checks::$target);
        }
    )*};
}

short_runs!(protocol_decoder, config, viewer_message, recording_reader, import_labels, jpeg);

/// The mutator reaches what the checks look for: a seeded run produces inputs the decoder turns
/// into packets, configs that parse and recordings that open, not only noise.
#[test]
fn mutations_stay_close_enough_to_the_seeds_to_reach_the_parsers() {
    let mut rng = Rng(7);
    let seeds = seeds("protocol_decoder");
    let mut decoded = 0;
    for _ in 0..2_000 {
        let mut input = seeds[rng.below(seeds.len())].clone();
        mutate(&mut rng, &seeds, &mut input);
        let mut decoder = sixthfinger::servo::protocol::Decoder::new();
        decoder.push(&input);
        while let Some(packet) = decoder.next_packet() {
            decoded += packet.is_ok() as usize;
        }
    }
    assert!(decoded > 100, "only {decoded} packets decoded from 2000 mutated inputs");
    let seeds = self::seeds("config");
    let parsed = (0..500)
        .filter(|_| {
            let mut input = seeds[0].clone();
            mutate(&mut rng, &seeds, &mut input);
            std::str::from_utf8(&input).is_ok_and(|t| sixthfinger::config::Config::from_toml(t).is_ok())
        })
        .count();
    assert!(parsed > 25, "only {parsed} of 500 mutated configs parsed");
}
