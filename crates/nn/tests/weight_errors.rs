//! A model folder whose weights are not what the config implies is refused with an error that
//! names the file, the tensor and what to do. The damaged folders are real: the parity
//! fixture's own config and weights, with one tensor changed.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use gazeline_nn::io::load;

fn fixture() -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .join("tests/fixtures/parity/gaze_nonseq")
}

/// A copy of the fixture model in `dir` with `change` applied to its tensors.
fn damaged_copy(dir: &Path, change: impl FnOnce(&mut HashMap<String, Tensor>)) -> PathBuf {
    let src = fixture();
    std::fs::copy(src.join("config.json"), dir.join("config.json")).unwrap();
    let mut tensors =
        candle_core::safetensors::load(src.join("model.safetensors"), &Device::Cpu).unwrap();
    change(&mut tensors);
    let file = dir.join("model.safetensors");
    candle_core::safetensors::save(&tensors, &file).unwrap();
    file
}

#[test]
fn a_weight_of_the_wrong_dtype_names_the_file_the_tensor_and_the_fix() {
    // Cargo's scratch folder for integration tests (this crate has no tempfile).
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("nn-weight-errors");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // The clean copy loads: the error below is the dtype's, not the copy's.
    damaged_copy(&dir, |_| {});
    load(&dir, &Device::Cpu).unwrap();

    // PyTorch saves float64 weights when a model was built with .double(): same names and
    // shapes, eight bytes a number.
    let name = "encoder.convs.0.weight";
    let file = damaged_copy(&dir, |t| {
        let w = t.get(name).expect("the fixture has the first conv").clone();
        t.insert(name.to_string(), w.to_dtype(DType::F64).unwrap());
    });
    let err = load(&dir, &Device::Cpu).unwrap_err().to_string();
    assert!(
        err.starts_with(&format!("{}: ", file.display())),
        "names the file: {err}"
    );
    assert!(
        err.contains(&format!("tensor {name}: F64")),
        "names the tensor and its dtype: {err}"
    );
    assert!(err.contains("expected F32"), "{err}");
    assert!(err.contains("float32"), "says what to do: {err}");
}
