//! An in-process mutation fuzzer over `gazeline_pipeline::fuzzing` targets, for when a cargo-fuzz
//! (libFuzzer, nightly) build is not at hand: seeded byte flips, inserts, deletes, splices and
//! truncations of the target's corpus files, each input run under `catch_unwind`. Not coverage
//! guided, so weaker than `cargo fuzz run`; it finds the panics that blind mutation reaches.
//!
//!   cargo run --release -p gazeline-pipeline --example fuzz_mutate -- TARGET SECONDS [SEED]
//! Prints executions and every panicking input (saved to fuzz/artifacts/<target>/mutate-*).

use std::path::Path;
use std::time::{Duration, Instant};

use gazeline_base::rng::Rng;
use gazeline_pipeline::fuzzing::{self, Target};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args
        .get(1)
        .expect("usage: fuzz_mutate TARGET SECONDS [SEED]");
    let secs: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(30);
    let seed: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let target = Target::from_name(name).unwrap_or_else(|| panic!("no target {name}"));
    // The fuzz/ folder of the workspace root (this crate is crates/pipeline).
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(2)
        .expect("crates/pipeline is two folders below the workspace root")
        .join("fuzz");
    let mut corpus: Vec<Vec<u8>> = Vec::new();
    for kind in ["corpus", "regressions"] {
        if let Ok(rd) = std::fs::read_dir(root.join(kind).join(target.name())) {
            for e in rd.flatten() {
                if let Ok(b) = std::fs::read(e.path()) {
                    corpus.push(b);
                }
            }
        }
    }
    for (t, _, b) in fuzzing::generated_seeds() {
        if t == target {
            corpus.push(b);
        }
    }
    assert!(!corpus.is_empty(), "no seeds for {name}");
    std::panic::set_hook(Box::new(|_| {}));
    let mut rng = Rng::new(seed);
    let deadline = Instant::now() + Duration::from_secs(secs);
    let (mut execs, mut panics) = (0u64, 0u64);
    while Instant::now() < deadline {
        let mut input = corpus[rng.below(corpus.len() as u64) as usize].clone();
        for _ in 0..=rng.below(4) {
            let n = input.len().max(1) as u64;
            match rng.below(6) {
                0 if !input.is_empty() => {
                    let i = rng.below(n) as usize;
                    input[i] ^= 1 << rng.below(8);
                }
                1 => {
                    let i = rng.below(n + 1) as usize;
                    let bytes = [
                        b',', b';', b'\n', b'\r', b'"', b'(', b')', b'-', b'.', b'9', b'0', b'n',
                        0, 0xff,
                    ];
                    input.insert(
                        i.min(input.len()),
                        bytes[rng.below(bytes.len() as u64) as usize],
                    );
                }
                2 if !input.is_empty() => {
                    let i = rng.below(n) as usize;
                    input.remove(i);
                }
                3 => input.truncate(rng.below(n + 1) as usize),
                4 => {
                    let other = &corpus[rng.below(corpus.len() as u64) as usize];
                    let at = rng.below(n + 1) as usize;
                    let from = rng.below(other.len().max(1) as u64) as usize;
                    input.truncate(at.min(input.len()));
                    input.extend_from_slice(other.get(from..).unwrap_or(&[]));
                }
                _ => {
                    // Replace a digit run with a large, negative or odd number.
                    if let Some(i) = input.iter().position(|b| b.is_ascii_digit()) {
                        let repl: &[u8] = [
                            &b"1e308"[..],
                            b"-0",
                            b"NaN",
                            b"inf",
                            b"99999999999999999999",
                        ][rng.below(5) as usize];
                        input.splice(i..i + 1, repl.iter().copied());
                    }
                }
            }
        }
        execs += 1;
        if std::panic::catch_unwind(|| fuzzing::run(target, &input)).is_err() {
            panics += 1;
            let dir = root.join("artifacts").join(target.name());
            let _ = std::fs::create_dir_all(&dir);
            let _ = std::fs::write(dir.join(format!("mutate-{execs}")), &input);
        }
    }
    println!("{name}: {execs} executions in {secs} s, {panics} panicking inputs");
}
