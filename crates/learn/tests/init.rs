//! `train --init MODEL_DIR`: the run starts from that model's weights (fine-tuning), and a
//! model of another architecture is refused with the file named.

use std::path::Path;

use gazeline_learn::train::{train, TrainOptions};
use gazeline_nn::{Arch, Net};
use gazeline_pipeline::ingest::{self, IngestOptions};

fn small(arch: Arch) -> TrainOptions {
    let mut o = TrainOptions::new(Net::Gaze, arch);
    o.model.conv_channels = vec![8, 8, 8, 8, 16];
    o.model.conv_strides = vec![2, 2, 1, 1, 1];
    o.model.d_model = 16;
    o.model.n_heads = 2;
    o.model.n_layers = 1;
    o.model.ff_dim = 32;
    o.model.mdn_hidden = 32;
    o.batch_size = 3;
    o.epochs = 1;
    o.seed = 5;
    o
}

#[test]
fn init_starts_from_the_given_weights() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    let sample_logs = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../sample_logs"));
    ingest::run(&[sample_logs.to_path_buf()], &ds, &IngestOptions::default()).unwrap();
    let first = tmp.path().join("first");
    train(&ds, &first, &small(Arch::Transformer)).unwrap();
    // No step at all after --init: the written weights are the init model's, byte for byte
    // (another seed would have drawn other initial weights).
    let mut o = small(Arch::Transformer);
    o.seed = 6;
    o.max_steps = Some(0);
    o.init = Some(first.clone());
    let second = tmp.path().join("second");
    train(&ds, &second, &o).unwrap();
    let w = |d: &Path| std::fs::read(d.join("model.safetensors")).unwrap();
    assert_eq!(w(&first), w(&second));
    // An LSTM cannot start from a Transformer's tensors.
    let mut o = small(Arch::Lstm);
    o.init = Some(first.clone());
    let err = train(&ds, &tmp.path().join("third"), &o)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("first/model.safetensors") && err.contains("--init"),
        "{err}"
    );
}
