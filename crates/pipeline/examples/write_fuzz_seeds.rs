//! Writes the generated fuzz seeds (`gazeline_pipeline::fuzzing::generated_seeds`: a small
//! indexed MCAP, CDR payloads, ...) into `fuzz/corpus/<target>/`, to start a fuzzing campaign
//! from them. The `fuzz_regressions` tests run the same seeds without writing them.
//!
//!   cargo run -p gazeline-pipeline --example write_fuzz_seeds [CORPUS_DIR]
//! CORPUS_DIR defaults to the workspace's `fuzz/corpus`. Prints each file written.

use std::path::{Path, PathBuf};

use gazeline_pipeline::fuzzing;

fn main() -> std::io::Result<()> {
    let root: PathBuf = match std::env::args_os().nth(1) {
        Some(dir) => PathBuf::from(dir),
        // The fuzz/ folder of the workspace root (this crate is crates/pipeline).
        None => Path::new(env!("CARGO_MANIFEST_DIR"))
            .ancestors()
            .nth(2)
            .expect("crates/pipeline is two folders below the workspace root")
            .join("fuzz/corpus"),
    };
    for (target, name, bytes) in fuzzing::generated_seeds() {
        let dir = root.join(target.name());
        std::fs::create_dir_all(&dir)?;
        let file = dir.join(name);
        std::fs::write(&file, bytes)?;
        println!("{}", file.display());
    }
    Ok(())
}
