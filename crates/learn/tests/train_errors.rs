//! Training that diverges stops with an error naming the input and what to do, instead of
//! writing a model of NaNs.

use std::path::Path;

use gazeline_learn::train::{train, TrainOptions};
use gazeline_nn::{Arch, Net};
use gazeline_pipeline::ingest::{self, IngestOptions};

#[test]
fn a_non_finite_loss_stops_training_with_an_error_naming_the_input() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    let session = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .join("sample_logs/replace_s7_0000");
    let s = ingest::run(&[session], &ds, &IngestOptions::default()).unwrap();
    assert!(s.failures.is_empty(), "{:?}", s.failures);

    // A small gaze network; a learning rate of 1e30 makes the first AdamW step move every
    // weight by about 1e30 (AdamW's step is lr * m / sqrt(v), about lr in size), so the next
    // forward pass overflows f32 (max 3.4e38) and the loss is inf or NaN.
    let mut o = TrainOptions::new(Net::Gaze, Arch::Nonseq);
    o.model.conv_channels = vec![8, 8, 8, 8, 16];
    o.model.conv_strides = vec![2, 2, 1, 1, 1];
    o.model.d_model = 16;
    o.model.mdn_hidden = 16;
    o.batch_size = 1;
    o.learning_rate = 1e30;
    o.grad_clip = 0.0;
    o.max_steps = Some(4);
    let out = tmp.path().join("model");
    let err = train(&ds, &out, &o).unwrap_err().to_string();
    assert!(
        err.starts_with(&format!("{}: loss became ", ds.display())),
        "names the input: {err}"
    );
    assert!(err.contains("at step "), "{err}");
    assert!(
        err.ends_with("; lower --lr or check the data"),
        "says what to do: {err}"
    );
    // The value it became is not a number a model could be saved with.
    let value = err
        .split("loss became ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .unwrap();
    assert!(["NaN", "inf", "-inf"].contains(&value), "{err}");
    assert!(
        !out.join("model.safetensors").exists(),
        "no model is written"
    );
}
