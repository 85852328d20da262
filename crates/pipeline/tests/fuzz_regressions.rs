//! Every file under `fuzz/corpus/<target>/` and `fuzz/regressions/<target>/` (the inputs that
//! once crashed a parser, kept after the fix) goes through its target's parser, the same code
//! the fuzz targets run (`gazeline_pipeline::fuzzing`), plus the generated seeds. Each must give `Ok` or
//! a typed error; a panic fails the test and names the file. The seeds are written into
//! `fuzz/corpus/` by an example, not a test:
//! `cargo run -p gazeline-pipeline --example write_fuzz_seeds`.

use std::path::{Path, PathBuf};

use gazeline_pipeline::fuzzing::{self, Target};

fn inputs(target: Target) -> Vec<PathBuf> {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join("fuzz");
    let mut files = Vec::new();
    for kind in ["corpus", "regressions"] {
        let dir = root.join(kind).join(target.name());
        let Ok(items) = std::fs::read_dir(&dir) else {
            continue;
        };
        for item in items {
            let p = item.unwrap().path();
            if p.is_file() {
                files.push(p);
            }
        }
    }
    files.sort();
    files
}

fn survives(target: Target, name: &str, bytes: &[u8]) -> Result<(), String> {
    let run = std::panic::catch_unwind(|| fuzzing::run(target, bytes));
    match run {
        Ok(_) => Ok(()),
        Err(_) => Err(format!("{}: {name} panicked", target.name())),
    }
}

#[test]
fn every_kept_fuzz_input_gives_ok_or_a_typed_error() {
    let mut panics = Vec::new();
    let mut fed = 0;
    for target in Target::ALL {
        let files = inputs(target);
        assert!(
            !files.is_empty() || matches!(target, Target::Cdr | Target::Mcap | Target::Ros2Bag),
            "no corpus for fuzz target {}",
            target.name()
        );
        for f in files {
            let bytes = std::fs::read(&f).unwrap();
            fed += 1;
            if let Err(e) = survives(target, &f.display().to_string(), &bytes) {
                panics.push(e);
            }
        }
    }
    for (target, name, bytes) in fuzzing::generated_seeds() {
        fed += 1;
        if let Err(e) = survives(target, &name, &bytes) {
            panics.push(e);
        }
    }
    assert!(panics.is_empty(), "{}", panics.join("\n"));
    assert!(fed >= 30, "only {fed} inputs");
}

#[test]
fn the_generated_mcap_seed_is_valid_and_indexed() {
    let seeds = fuzzing::generated_seeds();
    let (_, _, mcap) = seeds
        .iter()
        .find(|(t, _, _)| *t == Target::Mcap)
        .expect("an MCAP seed");
    let check =
        gazeline_formats::mcap::check::check_mcap_bytes(Path::new("seed.mcap"), mcap).unwrap();
    assert_eq!(check.messages, 6);
    assert!(
        check.index_problems.is_empty(),
        "{:?}",
        check.index_problems
    );
    assert_eq!(check.episode_metadata.unwrap()["split"], "train");
    for (target, _, bytes) in &seeds {
        fuzzing::run(*target, bytes).unwrap();
    }
}
