//! Line-by-line reading shared by the text readers: numbered lines, any number of trailing `\r`
//! stripped (`\n`, `\r\n` and the Windows `record.py` `\r\r\n`), a cut-off stream reported as
//! such instead of as an error, and delimiter sniffing for the CSV-like formats.

use std::fs::File;
use std::io::{BufRead, BufReader, ErrorKind, Read};
use std::path::{Path, PathBuf};

use crate::error::{Error, IoContext, Result};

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
pub(crate) fn head_bytes(path: &Path, n: usize) -> Result<Vec<u8>> {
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
    Comma,
    /// Runs of spaces or tabs (RTDE `record.py` writes one space).
    Whitespace,
}

impl Delimiter {
    /// Comma when the header has one, else whitespace.
    pub fn sniff(header: &str) -> Delimiter {
        if header.contains(',') {
            Delimiter::Comma
        } else {
            Delimiter::Whitespace
        }
    }

    /// Split a line into fields (comma fields are trimmed of surrounding spaces).
    pub fn split<'a>(self, line: &'a str, out: &mut Vec<&'a str>) {
        out.clear();
        match self {
            Delimiter::Comma => out.extend(line.split(',').map(str::trim)),
            Delimiter::Whitespace => out.extend(line.split_ascii_whitespace()),
        }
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
        assert_eq!(parse_f64("1e-05"), Some(1e-5));
        assert_eq!(parse_f64("15327.456000000002"), Some(15327.456000000002));
        assert!(parse_f64("nan").unwrap().is_nan());
    }
}
