//! Line-by-line reading shared by the text readers: numbered lines, any number of trailing `\r`
//! stripped (`\n`, `\r\n` and the Windows `record.py` `\r\r\n`), a cut-off stream reported as
//! such instead of as an error, and the CSV layer of the CSV-like formats (header, delimiter
//! sniffing, rows checked against the header), so every reader words its own errors around
//! one header loop.

use std::fs::File;
use std::io::{BufRead, BufReader, ErrorKind, Read};
use std::path::{Path, PathBuf};

use gazeline_base::error::{Error, IoContext, Result};
use gazeline_session::{DropReason, StreamReport};

/// Open an input file, turning "not found" into an error that says what was expected there.
pub(crate) fn open_input(path: &Path, what: &str) -> Result<File> {
    match File::open(path) {
        Ok(f) => Ok(f),
        Err(e) if e.kind() == ErrorKind::NotFound => Err(Error::invalid(
            path,
            format!("missing file: expected the {what} here"),
        )),
        Err(e) => Err(Error::io(path, e)),
    }
}

/// The first `n` bytes of a file (fewer if it is shorter).
pub fn head_bytes(path: &Path, n: usize) -> Result<Vec<u8>> {
    let mut f = File::open(path).at(path)?;
    let mut buf = vec![0u8; n];
    let mut filled = 0;
    while filled < n {
        match f.read(&mut buf[filled..]) {
            Ok(0) => break,
            Ok(k) => filled += k,
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            Err(e) => return Err(Error::io(path, e)),
        }
    }
    buf.truncate(filled);
    Ok(buf)
}

/// One line of input without its line ending.
pub(crate) struct RawLine<'a> {
    /// 1-based line number.
    pub no: u64,
    pub bytes: &'a [u8],
    /// False for a last line that the file (or stream) ended in the middle of.
    pub complete: bool,
}

impl RawLine<'_> {
    pub fn text(&self) -> std::result::Result<&str, std::str::Utf8Error> {
        std::str::from_utf8(self.bytes)
    }

    pub fn is_blank(&self) -> bool {
        self.bytes.iter().all(|b| b.is_ascii_whitespace())
    }
}

pub(crate) enum Next<'a> {
    Line(RawLine<'a>),
    /// The end of the input, after a complete last line (or an unterminated one, see `complete`).
    Eof,
    /// The stream was cut off (a truncated gzip member); `partial` is what was read of the line
    /// it stopped in, if anything.
    Truncated {
        partial: Option<RawLine<'a>>,
    },
}

/// Numbered lines from a `BufRead`; memory is one line, whatever the file's length.
pub(crate) struct LineReader<R> {
    reader: R,
    buf: Vec<u8>,
    line_no: u64,
    path: PathBuf,
    done: bool,
}

impl<R: BufRead> LineReader<R> {
    pub fn new(reader: R, path: &Path) -> Self {
        LineReader {
            reader,
            buf: Vec::with_capacity(4096),
            line_no: 0,
            path: path.to_path_buf(),
            done: false,
        }
    }

    /// Lines read so far (the number of the last line returned).
    pub fn line_no(&self) -> u64 {
        self.line_no
    }

    pub fn next_line(&mut self) -> Result<Next<'_>> {
        if self.done {
            return Ok(Next::Eof);
        }
        self.buf.clear();
        match self.reader.read_until(b'\n', &mut self.buf) {
            Ok(0) => {
                self.done = true;
                Ok(Next::Eof)
            }
            Ok(_) => {
                self.line_no += 1;
                let complete = self.buf.last() == Some(&b'\n');
                if !complete {
                    self.done = true;
                }
                let mut bytes = strip_line_ending(&self.buf);
                if self.line_no == 1 {
                    bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
                    // Every line would be "malformed"; say once what the whole file is.
                    if bytes.starts_with(&[0xFF, 0xFE]) || bytes.starts_with(&[0xFE, 0xFF]) {
                        return Err(Error::parse(
                            &self.path,
                            1,
                            "the file is UTF-16 text (it starts with a byte-order mark); expected UTF-8: save it as UTF-8 (iconv -f UTF-16 -t UTF-8)",
                        ));
                    }
                }
                Ok(Next::Line(RawLine {
                    no: self.line_no,
                    bytes,
                    complete,
                }))
            }
            Err(e) if e.kind() == ErrorKind::UnexpectedEof => {
                // `read_until` keeps what it read before the error in `buf`.
                self.done = true;
                if self.buf.is_empty() {
                    Ok(Next::Truncated { partial: None })
                } else {
                    self.line_no += 1;
                    Ok(Next::Truncated {
                        partial: Some(RawLine {
                            no: self.line_no,
                            bytes: strip_line_ending(&self.buf),
                            complete: false,
                        }),
                    })
                }
            }
            Err(e) => Err(Error::parse(
                &self.path,
                self.line_no + 1,
                format!("cannot read the file here: {e}"),
            )),
        }
    }
}

/// Drop a trailing `\n` and every `\r` before it.
fn strip_line_ending(mut b: &[u8]) -> &[u8] {
    if let Some(rest) = b.strip_suffix(b"\n") {
        b = rest;
    }
    while let Some(rest) = b.strip_suffix(b"\r") {
        b = rest;
    }
    b
}

/// Open a plain text file as a line reader.
pub(crate) fn text_lines(path: &Path, what: &str) -> Result<LineReader<BufReader<File>>> {
    let file = open_input(path, what)?;
    Ok(LineReader::new(BufReader::new(file), path))
}

/// How the fields of a CSV-like line are separated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Delimiter {
    /// `,` with `"..."` quoting (pandas quotes the `"(x, y)"` tuple cells of a Tobii dump).
    Comma,
    /// `;` (the SRanipal CSV loggers).
    Semicolon,
    /// Runs of spaces or tabs (RTDE `record.py` writes one space).
    Whitespace,
}

impl Delimiter {
    /// `;` when the header has one, else comma when it has one, else whitespace.
    pub fn sniff(header: &str) -> Delimiter {
        if header.contains(';') {
            Delimiter::Semicolon
        } else if header.contains(',') {
            Delimiter::Comma
        } else {
            Delimiter::Whitespace
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Delimiter::Comma => "comma",
            Delimiter::Semicolon => "semicolon",
            Delimiter::Whitespace => "space",
        }
    }

    /// Split a line into fields, trimmed of surrounding spaces. A field wholly inside double
    /// quotes loses its quotes and keeps its delimiters (`""` escapes are left as they are:
    /// no device format here writes them).
    pub fn split<'a>(self, line: &'a str, out: &mut Vec<&'a str>) {
        out.clear();
        let sep = match self {
            Delimiter::Whitespace => {
                out.extend(line.split_ascii_whitespace());
                return;
            }
            Delimiter::Comma => b',',
            Delimiter::Semicolon => b';',
        };
        if !line.contains('"') {
            out.extend(line.split(sep as char).map(str::trim));
            return;
        }
        let bytes = line.as_bytes();
        let (mut start, mut quoted) = (0, false);
        for (i, &b) in bytes.iter().enumerate() {
            if b == b'"' {
                quoted = !quoted;
            } else if b == sep && !quoted {
                out.push(unquote(&line[start..i]));
                start = i + 1;
            }
        }
        out.push(unquote(&line[start..]));
    }
}

fn unquote(field: &str) -> &str {
    let f = field.trim();
    f.strip_prefix('"')
        .and_then(|f| f.strip_suffix('"'))
        .unwrap_or(f)
}

/// The header of a CSV-like file: its line, its column names and the delimiter they use.
pub(crate) struct CsvHeader {
    pub path: PathBuf,
    pub line: u64,
    pub columns: Vec<String>,
    pub delim: Delimiter,
}

impl CsvHeader {
    /// The first non-blank line of `lines`, split by `delim` or, when `None`, the sniffed
    /// delimiter. `empty` is the message for a file without any such line.
    fn read<R: BufRead>(
        lines: &mut LineReader<R>,
        path: &Path,
        delim: Option<Delimiter>,
        empty: &str,
    ) -> Result<CsvHeader> {
        loop {
            match lines.next_line()? {
                Next::Line(l) if l.is_blank() => continue,
                Next::Line(l) => {
                    let text = l
                        .text()
                        .map_err(|_| Error::parse(path, l.no, "header is not UTF-8 text"))?;
                    let delim = delim.unwrap_or_else(|| Delimiter::sniff(text));
                    let mut fields = Vec::new();
                    delim.split(text, &mut fields);
                    return Ok(CsvHeader {
                        path: path.to_path_buf(),
                        line: l.no,
                        columns: fields.iter().map(|s| s.to_string()).collect(),
                        delim,
                    });
                }
                Next::Eof | Next::Truncated { .. } => return Err(Error::parse(path, 1, empty)),
            }
        }
    }

    pub fn find(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }

    /// The positions of `names`, or the names that are missing (in the order of `names`):
    /// each reader words its own error around them.
    pub fn positions<'n>(
        &self,
        names: &[&'n str],
    ) -> std::result::Result<Vec<usize>, Vec<&'n str>> {
        let missing: Vec<&str> = names
            .iter()
            .copied()
            .filter(|n| self.find(n).is_none())
            .collect();
        if missing.is_empty() {
            Ok(names.iter().filter_map(|n| self.find(n)).collect())
        } else {
            Err(missing)
        }
    }

    /// An error at the header line.
    pub fn error(&self, message: impl Into<String>) -> Error {
        Error::parse(&self.path, self.line, message)
    }

    /// The first `max` column names quoted, for error messages.
    pub fn list(&self, max: usize) -> String {
        list_columns(&self.columns, max)
    }

    /// The positions of `names`, or an error at the header line naming the missing ones and
    /// the columns that are there (a file with another delimiter shows up here as one column).
    pub fn require(&self, names: &[&str], what: &str) -> Result<Vec<usize>> {
        self.positions(names).map_err(|missing| {
            self.error(format!(
                "missing column{} {} (expected a {what}); {} columns found ({} separated): {}",
                if missing.len() > 1 { "s" } else { "" },
                missing.join(", "),
                self.columns.len(),
                self.delim.name(),
                self.list(12)
            ))
        })
    }
}

/// One non-blank data line of a CSV-like file, split by the header's delimiter.
pub(crate) struct CsvLine<'a> {
    /// 1-based line number.
    pub no: u64,
    pub text: &'a str,
    pub fields: &'a [&'a str],
    /// False for a last line that the file ended in the middle of.
    pub complete: bool,
}

impl CsvLine<'_> {
    /// Drop a line without the header's `width` fields (`wrong_width(got)` says so) or
    /// without its line end (truncated); true when dropped. Every recorder read here ends
    /// each line, so a last line without its end was cut while being written.
    pub fn drop_unless_whole(
        &self,
        width: usize,
        report: &mut StreamReport,
        wrong_width: impl FnOnce(usize) -> String,
    ) -> bool {
        let got = self.fields.len();
        if got != width {
            if self.complete {
                report.drop_record(DropReason::Malformed, self.no, wrong_width(got));
            } else {
                report.truncated = true;
                report.drop_record(
                    DropReason::Truncated,
                    self.no,
                    format!("the last line is cut off: {got} of {width} fields and no line end"),
                );
            }
            return true;
        }
        if !self.complete {
            // Its last field may be short ("12" of "120").
            report.truncated = true;
            report.drop_record(
                DropReason::Truncated,
                self.no,
                format!("the last line is cut off: no line end after its {width} fields, the last may be incomplete"),
            );
            return true;
        }
        false
    }
}

/// A CSV-like text file opened at its first data row.
pub(crate) struct CsvFile {
    pub header: CsvHeader,
    lines: LineReader<BufReader<File>>,
}

impl CsvFile {
    /// Open `path` and read its header: the first non-blank line, with the delimiter `delim`
    /// or, when `None`, the sniffed one. `what` names the format in errors.
    pub fn open(path: &Path, what: &str, delim: Option<Delimiter>) -> Result<CsvFile> {
        let empty = format!("empty file: expected a {what}, starting with its header line");
        CsvFile::open_with(path, what, delim, &empty)
    }

    /// [`CsvFile::open`] with the reader's own message for a file without a header line.
    pub fn open_with(
        path: &Path,
        what: &str,
        delim: Option<Delimiter>,
        empty: &str,
    ) -> Result<CsvFile> {
        let mut lines = text_lines(path, what)?;
        let header = CsvHeader::read(&mut lines, path, delim, empty)?;
        Ok(CsvFile { header, lines })
    }

    /// Call `line` for every non-blank line after the header. Each is counted in
    /// `report.records`; one that is not UTF-8 is dropped here. A text file has no truncation
    /// of its own: a cut last line shows up as a line that is not `complete`.
    pub fn lines(
        &mut self,
        report: &mut StreamReport,
        mut line: impl FnMut(CsvLine<'_>, &mut StreamReport),
    ) -> Result<()> {
        let width = self.header.columns.len();
        while let Next::Line(raw) = self.lines.next_line()? {
            if raw.is_blank() {
                continue;
            }
            report.records += 1;
            let Ok(text) = raw.text() else {
                report.drop_record(DropReason::Malformed, raw.no, "not UTF-8 text");
                continue;
            };
            let mut fields = Vec::with_capacity(width);
            self.header.delim.split(text, &mut fields);
            let csv_line = CsvLine {
                no: raw.no,
                text,
                fields: &fields,
                complete: raw.complete,
            };
            line(csv_line, report);
        }
        Ok(())
    }

    /// Call `row(line_no, fields, report)` for every data row that has as many fields as the
    /// header. Blank lines are skipped; other rows are counted in `report.records`, and the
    /// ones that are not UTF-8 or have the wrong field count are dropped here (a cut-off last
    /// line as truncated).
    pub fn rows(
        &mut self,
        report: &mut StreamReport,
        mut row: impl FnMut(u64, &[&str], &mut StreamReport),
    ) -> Result<()> {
        let (width, delim) = (self.header.columns.len(), self.header.delim);
        self.lines(report, |line, report| {
            let dropped = line.drop_unless_whole(width, report, |got| {
                format!(
                    "expected {width} {}-separated fields like the header, got {got}",
                    delim.name()
                )
            });
            if !dropped {
                row(line.no, line.fields, report);
            }
        })
    }
}

/// A number field, or a message naming the column and what was there.
pub(crate) fn number(fields: &[&str], col: usize, name: &str) -> std::result::Result<f64, String> {
    let raw = fields.get(col).copied().unwrap_or("");
    parse_f64(raw).ok_or_else(|| format!("column {name}: expected a number, got {raw:?}"))
}

/// A number field where an empty cell means "no value" (pandas writes NaN as an empty cell,
/// Pupil writes a missing value as one).
pub(crate) fn number_or_empty(
    fields: &[&str],
    col: usize,
    name: &str,
) -> std::result::Result<Option<f64>, String> {
    match fields.get(col).copied().unwrap_or("").trim() {
        "" => Ok(None),
        _ => number(fields, col, name).map(Some),
    }
}

/// A Python tuple cell `(x, y)` or `(x, y, z)` as pandas writes it (`nan` allowed).
pub(crate) fn tuple_cell<const N: usize>(
    fields: &[&str],
    col: usize,
    name: &str,
) -> std::result::Result<[f64; N], String> {
    let raw = fields.get(col).copied().unwrap_or("");
    let bad = || {
        format!("column {name}: expected a tuple of {N} numbers like \"(0.5, 0.5)\", got {raw:?}")
    };
    let inner = raw
        .trim()
        .strip_prefix('(')
        .and_then(|r| r.strip_suffix(')'))
        .ok_or_else(bad)?;
    let mut out = [0.0; N];
    let mut parts = inner.split(',');
    for slot in out.iter_mut() {
        *slot = parts.next().and_then(parse_f64).ok_or_else(bad)?;
    }
    if parts.next().is_some() {
        return Err(bad());
    }
    Ok(out)
}

/// A validity cell: `0`/`1`, `True`/`False`, `Valid`/`Invalid` (any case).
pub(crate) fn flag(fields: &[&str], col: usize, name: &str) -> std::result::Result<bool, String> {
    let raw = fields.get(col).copied().unwrap_or("");
    match raw.trim().to_ascii_lowercase().as_str() {
        "1" | "true" | "valid" | "1.0" => Ok(true),
        "0" | "false" | "invalid" | "0.0" => Ok(false),
        _ => Err(format!(
            "column {name}: expected a validity 0/1 (or true/false), got {raw:?}"
        )),
    }
}

/// `a b c` as `"a", "b", "c"` (the first `max` names, then how many in all), for error messages.
pub(crate) fn list_columns(columns: &[String], max: usize) -> String {
    let shown: Vec<String> = columns.iter().take(max).map(|c| format!("{c:?}")).collect();
    if columns.len() > max {
        format!("{} ... ({} in all)", shown.join(", "), columns.len())
    } else {
        shown.join(", ")
    }
}

/// A float field: Python `repr`, C `%f`, `nan`, `inf` all parse (non-finite values are
/// returned, the caller decides what they mean).
pub(crate) fn parse_f64(field: &str) -> Option<f64> {
    field.trim().parse::<f64>().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all_lines(input: &[u8]) -> Vec<(u64, String, bool)> {
        let mut r = LineReader::new(input, Path::new("x"));
        let mut out = Vec::new();
        while let Next::Line(l) = r.next_line().unwrap() {
            out.push((l.no, l.text().unwrap().to_string(), l.complete));
        }
        out
    }

    #[test]
    fn strips_every_line_ending_kind() {
        let lines = all_lines(b"a\nb\r\nc\r\r\nd");
        assert_eq!(
            lines,
            vec![
                (1, "a".into(), true),
                (2, "b".into(), true),
                (3, "c".into(), true),
                (4, "d".into(), false)
            ]
        );
    }

    #[test]
    fn splits_runs_of_spaces_and_commas() {
        let mut v = Vec::new();
        Delimiter::Whitespace.split("1  2 3", &mut v);
        assert_eq!(v, ["1", "2", "3"]);
        Delimiter::Comma.split("1, 2,3", &mut v);
        assert_eq!(v, ["1", "2", "3"]);
        Delimiter::Comma.split(r#"7,"(nan, nan)",0,,"(0.5, 0.25)""#, &mut v);
        assert_eq!(v, ["7", "(nan, nan)", "0", "", "(0.5, 0.25)"]);
        Delimiter::Semicolon.split("a;b;;c", &mut v);
        assert_eq!(v, ["a", "b", "", "c"]);
        let f = ["(0.5, nan)", "(1, 2, 3)"];
        let t: [f64; 2] = tuple_cell(&f, 0, "p").unwrap();
        assert_eq!(t[0], 0.5);
        assert!(t[1].is_nan());
        assert!(tuple_cell::<2>(&f, 1, "p").is_err());
        assert_eq!(parse_f64("1e-05"), Some(1e-5));
        assert_eq!(parse_f64("15327.456000000002"), Some(15327.456000000002));
        assert!(parse_f64("nan").unwrap().is_nan());
    }

    fn csv_file(text: &[u8]) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        std::fs::write(&path, text).unwrap();
        (dir, path)
    }

    #[test]
    fn header_is_the_first_non_blank_line() {
        let (_dir, path) = csv_file(b"\n  \r\na;b;c\n1;2;3\n");
        let csv = CsvFile::open(&path, "test CSV", None).unwrap();
        assert_eq!(
            (csv.header.line, csv.header.delim),
            (3, Delimiter::Semicolon)
        );
        assert_eq!(csv.header.columns, ["a", "b", "c"]);
        assert_eq!(csv.header.positions(&["c", "a"]), Ok(vec![2, 0]));
        assert_eq!(csv.header.positions(&["x", "b", "y"]), Err(vec!["x", "y"]));
        let err = csv.header.require(&["a", "x"], "test CSV").unwrap_err();
        assert_eq!(
            err.to_string(),
            format!(
                "{}:3: missing column x (expected a test CSV); 3 columns found (semicolon separated): \"a\", \"b\", \"c\"",
                path.display()
            )
        );
    }

    #[test]
    fn empty_or_blank_file_uses_the_readers_message() {
        let (_dir, path) = csv_file(b"\n \n");
        let err = CsvFile::open_with(&path, "x", None, "empty file: expected x")
            .map(drop)
            .unwrap_err();
        assert_eq!(
            err.to_string(),
            format!("{}:1: empty file: expected x", path.display())
        );
        let err = CsvFile::open(&path, "test CSV", None)
            .map(drop)
            .unwrap_err();
        assert!(
            err.to_string()
                .ends_with(":1: empty file: expected a test CSV, starting with its header line"),
            "{err}"
        );
        let (_dir, path) = csv_file(b"\n\xff\xfe\n");
        let err = CsvFile::open(&path, "test CSV", None)
            .map(drop)
            .unwrap_err();
        assert!(
            err.to_string().ends_with(":2: header is not UTF-8 text"),
            "{err}"
        );
    }

    #[test]
    fn lines_count_every_non_blank_line_and_rows_drop_bad_widths() {
        let (_dir, path) = csv_file(b"a,b\n1,2\n\n\xff\n1,2,3\n4,5");
        let mut csv = CsvFile::open(&path, "test CSV", None).unwrap();
        let mut report = StreamReport::new(&path);
        let mut kept = Vec::new();
        csv.rows(&mut report, |no, fields, _| {
            kept.push((no, fields.join("|")))
        })
        .unwrap();
        assert_eq!(kept, [(2, "1|2".to_string())]);
        assert_eq!(report.records, 4);
        assert_eq!(report.dropped.get(&DropReason::Malformed), Some(&2));
        assert_eq!(report.dropped.get(&DropReason::Truncated), Some(&1));
        assert!(report.truncated);
        assert!(
            report.warnings.iter().any(
                |w| w.ends_with(":5: expected 2 comma-separated fields like the header, got 3")
            ),
            "{:?}",
            report.warnings
        );
    }
}
