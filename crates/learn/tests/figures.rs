//! The figures on data whose picture is known: every PNG decoded and looked into (the colour
//! of a cell against its value, the colour bar's ends, the bands, the legends), every SVG
//! parsed as XML for its texts, and the files the same bytes when drawn again.

use std::ops::Range;
use std::path::Path;

use gazeline_learn::analysis::figures::{
    self, viridis, AttendedPair, AttendedPairs, AttentionMap, Figure, GazeStrip, PxRect,
    StripFrame, SubtaskMatrix, BASELINE, HUMAN, MODEL, SUBTASK_COLOURS,
};
use image::{Rgb, RgbImage};

#[path = "../../../tests/figure_checks.rs"]
mod figure_checks;
use figure_checks::check_figures;

fn names() -> Vec<String> {
    ["green_pick", "green_place", "red_pick", "red_place"]
        .iter()
        .map(|s| s.to_string())
        .collect()
}

/// The texts of the SVG's `<text>` elements.
fn svg_texts(svg: &str) -> Vec<String> {
    let doc = roxmltree::Document::parse(svg).expect("the SVG is XML");
    assert!(doc.root_element().has_tag_name("svg"));
    doc.descendants()
        .filter(|n| n.has_tag_name("text"))
        .map(|n| n.text().unwrap_or("").trim().to_string())
        .collect()
}

fn assert_texts(svg: &str, wanted: &[&str]) {
    let texts = svg_texts(svg);
    for w in wanted {
        assert!(
            texts.iter().any(|t| t == w),
            "no <text> {w:?} in the SVG; it has {texts:?}"
        );
    }
}

/// The number of `<image>` elements and their data types.
fn svg_images(svg: &str) -> Vec<String> {
    let doc = roxmltree::Document::parse(svg).unwrap();
    doc.descendants()
        .filter(|n| n.has_tag_name("image"))
        .map(|n| {
            let href = n
                .attributes()
                .find(|a| a.name() == "href")
                .map(|a| a.value().to_string())
                .unwrap_or_default();
            href.split(';').next().unwrap_or("").to_string()
        })
        .collect()
}

fn px(img: &RgbImage, x: i32, y: i32) -> [u8; 3] {
    img.get_pixel(x as u32, y as u32).0
}

fn region(fig: &Figure, name: &str) -> PxRect {
    fig.region(name)
        .unwrap_or_else(|| panic!("no region {name}: {:?}", fig.regions))
}

/// Written to a folder: both files exist, the PNG decodes to the drawn pixels, and a second
/// drawing gives the same bytes.
fn check_files(fig: &Figure, again: &Figure, name: &str) {
    // To look at them: GAZELINE_FIGURES_OUT=/tmp/figs cargo test -p gazeline-learn figures
    if let Some(out) = std::env::var_os("GAZELINE_FIGURES_OUT") {
        fig.write(std::path::Path::new(&out), name).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let [png, svg] = fig.write(dir.path(), name).unwrap();
    assert_eq!(png, dir.path().join(format!("{name}.png")));
    assert_eq!(svg, dir.path().join(format!("{name}.svg")));
    let decoded = image::open(&png).unwrap().to_rgb8();
    assert_eq!(decoded, fig.image, "{name}.png decodes to other pixels");
    let svg_bytes = std::fs::read(&svg).unwrap();
    assert_eq!(svg_bytes, fig.svg.as_bytes());
    let png_bytes = std::fs::read(&png).unwrap();
    let dir2 = tempfile::tempdir().unwrap();
    let [png2, svg2] = again.write(dir2.path(), name).unwrap();
    assert_eq!(
        std::fs::read(png2).unwrap(),
        png_bytes,
        "{name}.png differs"
    );
    assert_eq!(
        std::fs::read(svg2).unwrap(),
        svg_bytes,
        "{name}.svg differs"
    );
    // Nothing but the two files (no temp file left).
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
}

/// M of 60 frames: row i is j / i for j <= i (its maximum 1 on the diagonal), 0 above.
fn ramp_map(l: usize) -> Vec<Vec<f32>> {
    (0..l)
        .map(|i| {
            (0..l)
                .map(|j| {
                    if j > i {
                        0.0
                    } else if i == 0 {
                        1.0
                    } else {
                        j as f32 / i as f32
                    }
                })
                .collect()
        })
        .collect()
}

#[test]
fn attention_map_shows_m_with_named_bands_axes_and_a_colour_bar() {
    let m = ramp_map(60);
    let segs: Vec<Range<usize>> = vec![0..15, 15..30, 30..45, 45..60];
    let subtasks = names();
    let map = AttentionMap {
        m: &m,
        segments: &segs,
        subtasks: &subtasks,
        fps: 5.0,
        episode: "replace_s1_0000",
        model: "transformer, encoder layer 1",
    };
    let fig = figures::attention_map(&map).unwrap();
    let img = &fig.image;
    assert_eq!(img.dimensions(), (1000, 900));
    let data = region(&fig, "data");
    assert!(data.width() >= 500 && data.height() >= 500, "{data:?}");
    // Each sampled cell has its value's colour: x is the attended frame j, y the query frame i.
    let cell = |i: usize, j: usize| {
        let x = data.x0 as f64 + (j as f64 + 0.5) * f64::from(data.width()) / 60.0;
        let y = data.y0 as f64 + (i as f64 + 0.5) * f64::from(data.height()) / 60.0;
        px(img, x as i32, y as i32)
    };
    for (i, j) in [
        (50, 10),
        (50, 25),
        (59, 59),
        (40, 20),
        (10, 5),
        (5, 40),
        (20, 50),
    ] {
        assert_eq!(
            cell(i, j),
            viridis(f64::from(m[i][j])),
            "cell ({i}, {j}) = {}",
            m[i][j]
        );
    }
    // A white line where each subtask after the first starts, across the map.
    let x15 = data.x0 + (15.0 * f64::from(data.width()) / 60.0).round() as i32;
    assert!(
        (x15 - 1..=x15 + 1).any(|x| px(img, x, data.y1 - 20) == [255, 255, 255]),
        "no boundary line at frame 15"
    );
    // The colour bar runs from viridis(0) at the bottom to viridis(1) at the top.
    let bar = region(&fig, "colour_bar");
    assert_eq!(bar.height(), data.height());
    let cx = (bar.x0 + bar.x1) / 2;
    assert_eq!(px(img, cx, bar.y0 + 1), viridis(1.0));
    assert_eq!(px(img, cx, bar.y1 - 2), viridis(0.0));
    // The bands along both axes, in the subtasks' colours, and the legend's swatches.
    for (k, colour) in SUBTASK_COLOURS.iter().enumerate() {
        let top = region(&fig, &format!("band top {k}"));
        assert!(top.y1 <= data.y0 && top.x0 >= data.x0 - 1, "{top:?}");
        assert_eq!(
            px(img, top.x0 + 3, (top.y0 + top.y1) / 2),
            *colour,
            "top band {k}"
        );
        let left = region(&fig, &format!("band left {k}"));
        assert!(left.x1 <= data.x0, "{left:?}");
        assert_eq!(
            px(img, (left.x0 + left.x1) / 2, left.y0 + 3),
            *colour,
            "left band {k}"
        );
        let sq = region(&fig, &format!("legend {k}"));
        assert_eq!(px(img, (sq.x0 + sq.x1) / 2, (sq.y0 + sq.y1) / 2), *colour);
    }
    // The SVG: the same words, M as one embedded PNG.
    assert_texts(
        &fig.svg,
        &[
            "Sequential attention map M: episode replace_s1_0000, model transformer, encoder layer 1",
            "attended (past) frame j",
            "query frame i",
            "attended time (s)",
            "query time (s)",
            "green pick",
            "green place",
            "red pick",
            "red place",
            "subtask bands:",
            "M = A / row max (attention)",
            "0",
            "50",
            "10.0",
            "1.0",
        ],
    );
    assert_eq!(svg_images(&fig.svg), vec!["data:image/png".to_string()]);
    check_files(&fig, &figures::attention_map(&map).unwrap(), "map");
}

#[test]
fn attention_map_without_subtasks_has_no_bands() {
    let m = ramp_map(12);
    let subtasks = names();
    let map = AttentionMap {
        m: &m,
        segments: &[],
        subtasks: &subtasks,
        fps: 5.0,
        episode: "e",
        model: "transformer",
    };
    let fig = figures::attention_map(&map).unwrap();
    assert!(fig.region("band top 0").is_none());
    assert!(!svg_texts(&fig.svg).iter().any(|t| t == "green pick"));
    let data = region(&fig, "data");
    // Row 11's last cell is its maximum.
    let y = data.y1 - 3;
    assert_eq!(px(&fig.image, data.x1 - 3, y), viridis(1.0));
}

#[test]
fn subtask_matrix_colours_each_cell_by_its_printed_value() {
    let s: Vec<Vec<Option<f64>>> = vec![
        vec![Some(0.375), Some(0.0), Some(0.0), Some(0.0)],
        vec![Some(0.28), Some(0.379), Some(0.0), Some(0.0)],
        vec![Some(0.19), Some(0.524), Some(0.091), Some(0.0)],
        vec![Some(0.216), Some(0.338), Some(0.176), None],
    ];
    let subtasks = names();
    let matrix = SubtaskMatrix {
        values: &s,
        subtasks: &subtasks,
        over: "30 episodes (split: val), transformer",
    };
    let fig = figures::subtask_matrix(&matrix).unwrap();
    let img = &fig.image;
    assert_eq!(img.dimensions(), (900, 720));
    let data = region(&fig, "data");
    let (cw, ch) = (data.width() as i32 / 4, data.height() as i32 / 4);
    assert!(cw >= 100 && ch >= 100, "{data:?}");
    // Row t is the query subtask t from the top, column j the attended subtask j.
    for (t, row) in s.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            let want = v.map_or([200, 200, 200], viridis);
            let (x, y) = (data.x0 + j as i32 * cw + 8, data.y0 + t as i32 * ch + 8);
            assert_eq!(px(img, x, y), want, "cell ({t}, {j}) = {v:?}");
        }
    }
    let bar = region(&fig, "colour_bar");
    let cx = (bar.x0 + bar.x1) / 2;
    assert_eq!(px(img, cx, bar.y0 + 1), viridis(1.0));
    assert_eq!(px(img, cx, bar.y1 - 2), viridis(0.0));
    assert_texts(
        &fig.svg,
        &[
            "Subtask-averaged attention S (30 episodes (split: val), transformer)",
            "attended subtask (source frames j)",
            "query subtask (target frames i)",
            "green pick",
            "green place",
            "red pick",
            "red place",
            "0.375",
            "0.524",
            "0.091",
            "0.000",
            "no data",
        ],
    );
    // Each value printed once, in its cell: 16 cells, 16 value texts.
    let texts = svg_texts(&fig.svg);
    let values = texts
        .iter()
        .filter(|t| t.starts_with("0.") || *t == "no data")
        .filter(|t| t.len() == 5 || *t == "no data")
        .count();
    assert_eq!(values, 16, "{texts:?}");
    check_files(&fig, &figures::subtask_matrix(&matrix).unwrap(), "s");
}

fn grey_frame(w: u32, h: u32) -> RgbImage {
    RgbImage::from_pixel(w, h, Rgb([90, 90, 90]))
}

/// Pixels of `colour` within `r` px of (x, y).
fn count_near(img: &RgbImage, (x, y): (i32, i32), r: i32, colour: [u8; 3]) -> usize {
    let mut n = 0;
    for yy in y - r..=y + r {
        for xx in x - r..=x + r {
            if xx >= 0 && yy >= 0 && (xx as u32) < img.width() && (yy as u32) < img.height() {
                n += usize::from(px(img, xx, yy) == colour);
            }
        }
    }
    n
}

#[test]
fn gaze_strip_rings_each_gaze_and_names_them_in_a_legend() {
    let frames = [
        grey_frame(256, 192),
        grey_frame(256, 192),
        grey_frame(256, 192),
    ];
    let baselines = vec!["lstm".to_string(), "nonseq".to_string()];
    let gazes = [
        ([60.0, 50.0], [150.0, 60.0], [200.0, 150.0]),
        ([100.0, 100.0], [40.0, 140.0], [210.0, 40.0]),
        ([128.0, 96.0], [60.0, 40.0], [190.0, 160.0]),
    ];
    let strip = |human_valid: bool| GazeStrip {
        episode: "replace_s1_0000",
        model: "transformer",
        baselines: &baselines,
        frames: frames
            .iter()
            .zip(&gazes)
            .enumerate()
            .map(|(k, (img, (h, m, b)))| StripFrame {
                image: img,
                frame: 10 * k + 5,
                time_s: (10 * k + 5) as f64 / 5.0,
                note: if k == 2 {
                    "red place, t*: red apple grasped".to_string()
                } else {
                    "green pick".to_string()
                },
                human: (human_valid || k != 1).then_some(*h),
                model: *m,
                baselines: vec![*b, [b[0] - 30.0, b[1]]],
            })
            .collect(),
    };
    let fig = figures::gaze_strip(&strip(true)).unwrap();
    let img = &fig.image;
    assert_eq!(img.dimensions(), (900, 44 + 44 + 192 + 44 + 16));
    for (k, (h, m, b)) in gazes.iter().enumerate() {
        let r = region(&fig, &format!("frame {k}"));
        assert_eq!((r.width(), r.height()), (256, 192));
        let at = |p: [f32; 2]| (r.x0 + p[0] as i32, r.y0 + p[1] as i32);
        // The frame itself is there, away from the rings.
        assert_eq!(px(img, r.x0 + 2, r.y1 - 3), [90, 90, 90]);
        // A ring of each colour around its gaze point, none at the centre.
        assert!(
            count_near(img, at(*h), 11, HUMAN) >= 20,
            "human ring in frame {k}"
        );
        assert!(
            count_near(img, at(*m), 8, MODEL) >= 12,
            "model ring in frame {k}"
        );
        assert!(
            count_near(img, at(*b), 8, BASELINE) >= 12,
            "baseline ring in frame {k}"
        );
        assert_eq!(count_near(img, at(*m), 2, MODEL), 0);
        // Not where no gaze is.
        assert_eq!(count_near(img, (r.x0 + 10, r.y1 - 10), 6, MODEL), 0);
    }
    // The legend: each entry's ring in its colour.
    for (k, colour) in [HUMAN, MODEL, BASELINE].iter().enumerate() {
        let sq = region(&fig, &format!("legend {k}"));
        let c = ((sq.x0 + sq.x1) / 2, (sq.y0 + sq.y1) / 2);
        assert!(count_near(img, c, 11, *colour) >= 12, "legend {k}");
    }
    assert_texts(
        &fig.svg,
        &[
            "Gaze on the left camera image: episode replace_s1_0000, model transformer",
            "human gaze",
            "model: transformer",
            "baseline: lstm, nonseq",
            "frame 5 (1.00 s)",
            "frame 25 (5.00 s)",
            "red place, t*: red apple grasped",
        ],
    );
    assert_eq!(svg_images(&fig.svg), vec!["data:image/jpeg".to_string(); 3]);
    // An invalid human gaze draws no white ring in that frame.
    let fig2 = figures::gaze_strip(&strip(false)).unwrap();
    let r = region(&fig2, "frame 1");
    let h = gazes[1].0;
    assert_eq!(
        count_near(
            &fig2.image,
            (r.x0 + h[0] as i32, r.y0 + h[1] as i32),
            11,
            HUMAN
        ),
        0
    );
    check_files(&fig, &figures::gaze_strip(&strip(true)).unwrap(), "strip");
}

#[test]
fn attended_pairs_caption_both_frames_and_bar_their_subtasks() {
    let q = [grey_frame(128, 96), grey_frame(128, 96)];
    let s = [
        RgbImage::from_pixel(128, 96, Rgb([10, 200, 10])),
        grey_frame(128, 96),
    ];
    let pairs = || AttendedPairs {
        episode: "e1",
        model: "transformer, encoder layer 1",
        fps: 5.0,
        pairs: vec![
            AttendedPair {
                query: &q[0],
                query_frame: 40,
                query_subtask: Some((2, "red_pick")),
                source: &s[0],
                source_frame: 20,
                source_subtask: Some((1, "green_place")),
            },
            AttendedPair {
                query: &q[1],
                query_frame: 55,
                query_subtask: Some((3, "red_place")),
                source: &s[1],
                source_frame: 3,
                source_subtask: None,
            },
        ],
    };
    let fig = figures::attended_pairs(&pairs()).unwrap();
    let img = &fig.image;
    assert_eq!(img.dimensions(), (720, 80 + 2 * (22 + 96 + 10 + 8) + 16));
    let src = region(&fig, "source 0");
    assert_eq!(
        px(img, (src.x0 + src.x1) / 2, (src.y0 + src.y1) / 2),
        [10, 200, 10]
    );
    for (name, colour) in [
        ("query bar 0", SUBTASK_COLOURS[2]),
        ("source bar 0", SUBTASK_COLOURS[1]),
        ("query bar 1", SUBTASK_COLOURS[3]),
        ("source bar 1", [128, 128, 128]),
    ] {
        let r = region(&fig, name);
        assert_eq!(
            px(img, (r.x0 + r.x1) / 2, (r.y0 + r.y1) / 2),
            colour,
            "{name}"
        );
    }
    assert_texts(
        &fig.svg,
        &[
            "What each query frame attends to most",
            "episode e1, model transformer, encoder layer 1",
            "query frame i",
            "attended frame j = argmax M[i, j]",
            "frame 40 (8.00 s), red pick",
            "frame 20 (4.00 s), green place",
            "frame 3 (0.60 s), no subtask",
        ],
    );
    check_files(&fig, &figures::attended_pairs(&pairs()).unwrap(), "pairs");
}

/// The figures `analyze` writes with the shipped models on the sample sessions show the
/// report's data: S cell by cell, M's maximum at every row's most-attended frame, the texts.
#[test]
fn analyze_figures_of_the_shipped_models_show_the_reports_data() {
    use gazeline_learn::analysis::{self, AnalyzeOptions};
    use gazeline_learn::eval::SplitFilter;
    use gazeline_pipeline::ingest::{self, IngestOptions};
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    ingest::run(&[root.join("sample_logs")], &ds, &IngestOptions::default()).unwrap();
    let models = root.join("sample_logs/models");
    let dir = tmp.path().join("figures");
    let opts = AnalyzeOptions {
        baselines: vec![models.join("gaze_lstm"), models.join("gaze_nonseq")],
        split: SplitFilter::All,
        figures: Some(dir.clone()),
        ..AnalyzeOptions::new(models.join("gaze_transformer"))
    };
    let report = analysis::run(&ds, &opts).unwrap();
    assert_eq!(report.episodes.len(), 3);
    check_figures(&dir, &report, "baseline: lstm, nonseq");
}
