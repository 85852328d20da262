//! The checks of `analyze`'s figure files against its report, shared by the learn crate's
//! figure tests (`analysis::run`) and the binary's (`gazeline analyze`): every PNG decoded and
//! looked into, every SVG parsed as XML for its texts.

use std::path::Path;

/// The `<text>` contents of an SVG file, parsed as XML.
pub fn svg_texts(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let doc = roxmltree::Document::parse(&text)
        .unwrap_or_else(|e| panic!("{}: not XML: {e}", path.display()));
    doc.descendants()
        .filter(|n| n.has_tag_name("text"))
        .map(|n| n.text().unwrap_or("").trim().to_string())
        .collect()
}

pub fn assert_has(texts: &[String], want: &str, what: &str) {
    assert!(
        texts.iter().any(|t| t == want),
        "{what}: no <text> {want:?}; has {texts:?}"
    );
}

/// Checks the figures `analyze` wrote into `dir` against `report`; `baselines` is how the
/// strip's legend names the baselines (`baseline: lstm`).
pub fn check_figures(
    dir: &Path,
    report: &gazeline_learn::analysis::AnalysisReport,
    baselines: &str,
) {
    use gazeline_learn::analysis::figures::{self, viridis};
    let png = |name: &str| {
        image::open(dir.join(name))
            .unwrap_or_else(|e| panic!("{name}: {e}"))
            .to_rgb8()
    };
    // 1 + 3 per episode, each twice, nothing else (no temp file).
    let files = std::fs::read_dir(dir).unwrap().count();
    assert_eq!(files, 2 * (1 + 3 * report.episodes.len()));

    // S: the file is the figure of the report's S, each cell in its value's colour, each value
    // printed.
    let sa = report.subtask_attention.as_ref().expect("dataset S");
    let s = png("subtask_attention.png");
    assert_eq!(s.dimensions(), (900, 720));
    let over = "3 episodes (split: all), transformer, encoder layer 1";
    let fig = figures::subtask_matrix(&figures::SubtaskMatrix {
        values: &sa.values,
        subtasks: &sa.subtasks,
        over,
    })
    .unwrap();
    assert!(
        fig.image == s,
        "subtask_attention.png is not the report's S"
    );
    let data = fig.region("data").unwrap();
    let (cw, ch) = (data.width() as i32 / 4, data.height() as i32 / 4);
    for (t, row) in sa.values.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            let v = v.expect("every pair of subtasks in the sample episodes");
            let p = s.get_pixel(
                (data.x0 + j as i32 * cw + 6) as u32,
                (data.y0 + t as i32 * ch + 6) as u32,
            );
            assert_eq!(p.0, viridis(v), "S[{t}][{j}] = {v}");
        }
    }
    let texts = svg_texts(&dir.join("subtask_attention.svg"));
    assert_has(
        &texts,
        &format!("Subtask-averaged attention S ({over})"),
        "S",
    );
    for (t, row) in sa.values.iter().enumerate() {
        assert_has(&texts, &sa.subtasks[t].replace('_', " "), "S");
        for v in row.iter().flatten() {
            assert_has(&texts, &format!("{v:.3}"), "S");
        }
    }
    assert_has(&texts, "query subtask (target frames i)", "S");
    assert_has(&texts, "attended subtask (source frames j)", "S");

    for ep in &report.episodes {
        // M: each row's most-attended frame is M's maximum, 1, the top of the colour bar.
        let name = format!("{}_attention_map", ep.id);
        let m = png(&format!("{name}.png"));
        assert_eq!(m.dimensions(), (1000, 900));
        let starts = ep.subtask_starts.clone().unwrap();
        let segs = gazeline_learn::analysis::attention::segments(&starts, ep.frames);
        let zeros = vec![vec![0f32; ep.frames]; ep.frames];
        let layout = figures::attention_map(&figures::AttentionMap {
            m: &zeros,
            segments: &segs,
            subtasks: &report.subtasks,
            fps: 5.0,
            episode: &ep.id,
            model: "transformer, encoder layer 1",
        })
        .unwrap();
        let data = layout.region("data").unwrap();
        let l = ep.frames as f64;
        // Every row: cells are several pixels wide, so a cell's centre is clear of the white
        // subtask lines.
        assert!(
            f64::from(data.width()) / l >= 4.0,
            "{data:?} for {l} frames"
        );
        for (i, &j) in ep.most_attended.iter().enumerate() {
            let x = data.x0 as f64 + (j as f64 + 0.5) * f64::from(data.width()) / l;
            let y = data.y0 as f64 + (i as f64 + 0.5) * f64::from(data.height()) / l;
            assert_eq!(
                m.get_pixel(x as u32, y as u32).0,
                viridis(1.0),
                "{name}: M[{i}][{j}]"
            );
        }
        let bar = layout.region("colour_bar").unwrap();
        let cx = ((bar.x0 + bar.x1) / 2) as u32;
        assert_eq!(m.get_pixel(cx, bar.y0 as u32 + 1).0, viridis(1.0));
        assert_eq!(m.get_pixel(cx, bar.y1 as u32 - 2).0, viridis(0.0));
        let texts = svg_texts(&dir.join(format!("{name}.svg")));
        assert_has(
            &texts,
            &format!(
                "Sequential attention map M: episode {}, model transformer, encoder layer 1",
                ep.id
            ),
            &name,
        );
        for t in [
            "attended (past) frame j",
            "query frame i",
            "attended time (s)",
            "query time (s)",
        ] {
            assert_has(&texts, t, &name);
        }
        for n in &report.subtasks {
            assert_has(&texts, &n.replace('_', " "), &name);
        }

        // The strip: 256 px frames, the middle of each subtask and t*, captioned, a legend.
        let name = format!("{}_gaze_strip", ep.id);
        let strip = png(&format!("{name}.png"));
        assert_eq!(strip.height(), 44 + 44 + 256 + 44 + 16);
        let n = (strip.width() - 32 + 8) / (256 + 8);
        assert!((4..=5).contains(&n), "{n} frames in the strip");
        assert_eq!(strip.width(), 32 + n * 256 + (n - 1) * 8);
        let texts = svg_texts(&dir.join(format!("{name}.svg")));
        for t in ["human gaze", "model: transformer", baselines] {
            assert_has(&texts, t, &name);
        }
        let grasp = ep.models[0].success.as_ref().unwrap().frame;
        assert_has(
            &texts,
            &format!("frame {grasp} ({:.2} s)", grasp as f64 / 5.0),
            &name,
        );
        assert_has(&texts, "red place, t*: red apple grasped", &name);

        let name = format!("{}_attended_pairs", ep.id);
        let pairs = png(&format!("{name}.png"));
        assert_eq!(pairs.width(), 720);
        assert_eq!(pairs.height(), 80 + n * (22 + 256 + 10 + 8) + 16);
        let texts = svg_texts(&dir.join(format!("{name}.svg")));
        let source = ep.most_attended[grasp];
        let sub = starts.iter().rposition(|s| *s <= source).unwrap();
        assert_has(
            &texts,
            &format!(
                "frame {source} ({:.2} s), {}",
                source as f64 / 5.0,
                report.subtasks[sub].replace('_', " ")
            ),
            &name,
        );
    }
}
