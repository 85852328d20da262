#![no_main]
// The bytes as an HDF5 file: the HDF5 C library's parser under gazeline's readers (see
// crates/pipeline/src/fuzzing/hdf5.rs and docs/reliability.md). Needs `--features hdf5`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = gazeline_pipeline::fuzzing::hdf5::run_file(data);
});
