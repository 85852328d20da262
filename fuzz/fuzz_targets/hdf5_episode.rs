#![no_main]
// The bytes describe an HDF5 episode (datasets, types, shapes, values); the target writes it
// and runs every HDF5 reader on it (see crates/pipeline/src/fuzzing/hdf5.rs). Needs
// `--features hdf5`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = gazeline_pipeline::fuzzing::hdf5::run(data);
});
