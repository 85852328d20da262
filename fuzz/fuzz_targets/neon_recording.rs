#![no_main]
// Ok or a typed error for any bytes; a panic is a bug (see crates/pipeline/src/fuzzing/mod.rs).
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = gazeline_pipeline::fuzzing::run(gazeline_pipeline::fuzzing::Target::NeonRecording, data);
});
