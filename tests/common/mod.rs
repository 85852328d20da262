//! Helpers shared by the integration tests.

pub mod bag;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The workspace root (where `sample_logs/` is), from the manifest folder of whichever crate's
/// tests include this file.
pub fn repo_root() -> PathBuf {
    let mut dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    while !dir.join("sample_logs").is_dir() {
        dir = dir
            .parent()
            .expect("the tests run inside the gazeline repository");
    }
    dir.to_path_buf()
}

/// Every file below `dir` (relative path -> bytes), for byte-identity checks.
#[allow(dead_code)]
pub fn files_under(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

/// A short real-format session: the first `seconds` of `sample_logs/replace_s7_0000` (every
/// stream cut at that session time, images copied), with session id `id`. Small enough that a
/// test can ingest it many times.
#[allow(dead_code)]
pub fn small_session(parent: &Path, id: &str, seconds: f64) -> PathBuf {
    use std::io::{Read, Write};
    let src = repo_root().join("sample_logs/replace_s7_0000");
    let session = gazeline_readers::load_session(&src).unwrap();
    let dst = parent.join(id);
    let cfg = &session.config;
    // Keep the file's lines up to the last record before the cut (header included).
    let keep_lines = |bytes: &[u8], last_line: u64| -> Vec<u8> {
        let mut out = Vec::new();
        for (i, line) in bytes.split_inclusive(|&b| b == b'\n').enumerate() {
            if i as u64 + 1 > last_line {
                break;
            }
            out.extend_from_slice(line);
        }
        out
    };
    let last = |lines: Vec<(u64, f64)>| {
        lines
            .into_iter()
            .filter(|(_, t)| *t < seconds)
            .map(|(l, _)| l)
            .max()
            .unwrap()
    };
    let write = |rel: &Path, bytes: &[u8]| {
        let p = dst.join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    };

    let cam_last = last(
        session
            .camera
            .frames
            .iter()
            .map(|f| (f.line, f.t_session_s))
            .collect(),
    );
    let ts_rel = cfg
        .camera
        .timestamps
        .clone()
        .expect("the sample sessions' cameras have a timestamp file");
    let ts = std::fs::read(src.join(&ts_rel)).unwrap();
    write(&ts_rel, &keep_lines(&ts, cam_last));
    for f in session.camera.frames.iter().filter(|f| f.line <= cam_last) {
        for p in [&f.left_path, &f.right_path] {
            let rel = p.strip_prefix(&src).unwrap();
            write(rel, &std::fs::read(p).unwrap());
        }
    }

    let gaze_last = last(
        session
            .gaze
            .samples
            .iter()
            .map(|s| (s.line, s.t_session_s))
            .collect(),
    );
    let mut text = Vec::new();
    flate2::read::MultiGzDecoder::new(std::fs::File::open(src.join(&cfg.gaze.file)).unwrap())
        .read_to_end(&mut text)
        .unwrap();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(&keep_lines(&text, gaze_last)).unwrap();
    write(&cfg.gaze.file, &gz.finish().unwrap());

    let robot_last = last(
        session
            .robot
            .samples
            .iter()
            .map(|s| (s.line, s.t_session_s))
            .collect(),
    );
    let robot = std::fs::read(src.join(&cfg.robot.file)).unwrap();
    write(&cfg.robot.file, &keep_lines(&robot, robot_last));

    let toml = std::fs::read_to_string(src.join("session.toml")).unwrap();
    write(
        Path::new("session.toml"),
        toml.replace("\"replace_s7_0000\"", &format!("\"{id}\""))
            .as_bytes(),
    );
    let ann = std::fs::read(src.join("annotations.toml")).unwrap();
    write(Path::new("annotations.toml"), &ann);
    dst
}
