//! A streaming reader of numeric text tables: the CSV files of FORMATS.md (a header line names the
//! columns; `#` starts a comment line; an empty field means "not available") and the header-less,
//! whitespace-separated text files of the KF-GINS datasets (columns by position).
//!
//! Written by hand rather than with the `csv` crate because it must read both layouts through one code
//! path with exact line numbers, and these files never quote fields. It reads through any `BufRead`
//! (the pure core never opens a file), reuses one line buffer, and parses a field only when asked.

use std::io::BufRead;

/// A problem with one row; the reader goes on with the next.
#[derive(Debug, Clone, PartialEq, thiserror::Error, serde::Serialize, serde::Deserialize)]
#[error("line {line}: {msg}")]
pub struct RowError {
    pub line: u64,
    pub msg: String,
}

/// A problem that stops reading the table.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("read error at line {0}: {1}")]
    Io(u64, std::io::Error),
    #[error("no header line: the file is empty or has only comments")]
    Empty,
    #[error("missing required column(s): {0}")]
    MissingColumns(String),
}

/// How fields are separated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// Comma separated with a header line.
    CsvHeader,
    /// Whitespace (or comma) separated numbers, no header.
    Positional,
}

/// One data row: field spans into the reader's line buffer.
pub struct Row<'a> {
    pub line: u64,
    text: &'a str,
    spans: &'a [(usize, usize)],
}

impl<'a> Row<'a> {
    pub fn len(&self) -> usize {
        self.spans.len()
    }
    pub fn is_empty(&self) -> bool {
        self.spans.is_empty()
    }
    /// The raw text of field `i` (trimmed), `None` if absent or empty.
    pub fn str(&self, i: usize) -> Option<&'a str> {
        let (a, b) = *self.spans.get(i)?;
        let s = self.text[a..b].trim();
        (!s.is_empty()).then_some(s)
    }
    /// Field `i` as a number: `Ok(None)` when absent or empty, an error when not a finite number.
    pub fn num(&self, i: usize) -> Result<Option<f64>, RowError> {
        match self.str(i) {
            None => Ok(None),
            Some(s) => match s.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(Some(v)),
                _ => Err(RowError {
                    line: self.line,
                    msg: format!("field {} is not a finite number: '{}'", i + 1, s),
                }),
            },
        }
    }
    /// A required numeric field.
    pub fn req(&self, i: usize, name: &str) -> Result<f64, RowError> {
        self.num(i)?.ok_or_else(|| RowError {
            line: self.line,
            msg: format!("'{name}' is empty"),
        })
    }
}

/// Streaming table reader.
pub struct TableReader<R: BufRead> {
    src: R,
    layout: Layout,
    header: Vec<String>,
    line_no: u64,
    buf: String,
    spans: Vec<(usize, usize)>,
    /// A first data line read while detecting the layout, not yet returned.
    pending: bool,
}

impl<R: BufRead> TableReader<R> {
    /// Opens a table; detects the layout from the first non-comment line (a header has letters).
    pub fn new(mut src: R) -> Result<Self, TableError> {
        let mut line_no = 0;
        let mut buf = String::new();
        loop {
            buf.clear();
            let n = src
                .read_line(&mut buf)
                .map_err(|e| TableError::Io(line_no + 1, e))?;
            if n == 0 {
                return Err(TableError::Empty);
            }
            line_no += 1;
            let t = buf.trim();
            if t.is_empty() || t.starts_with('#') || t.starts_with('%') {
                continue;
            }
            break;
        }
        let t = buf.trim().trim_start_matches('\u{feff}');
        let is_header = t
            .chars()
            .any(|c| c.is_ascii_alphabetic() && c != 'e' && c != 'E');
        let mut r = TableReader {
            src,
            layout: if is_header {
                Layout::CsvHeader
            } else {
                Layout::Positional
            },
            header: Vec::new(),
            line_no,
            buf: String::new(),
            spans: Vec::new(),
            pending: false,
        };
        if is_header {
            r.header = t.split(',').map(|s| s.trim().to_string()).collect();
        } else {
            r.buf = buf;
            r.pending = true;
        }
        Ok(r)
    }

    pub fn layout(&self) -> Layout {
        self.layout
    }
    pub fn header(&self) -> &[String] {
        &self.header
    }
    /// Index of a named column (CSV layout only).
    pub fn col(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }
    /// Indices of required columns, or an error naming all that are missing.
    pub fn cols<const K: usize>(&self, names: [&str; K]) -> Result<[usize; K], TableError> {
        let mut out = [0; K];
        let mut missing = Vec::new();
        for (i, n) in names.iter().enumerate() {
            match self.col(n) {
                Some(c) => out[i] = c,
                None => missing.push(*n),
            }
        }
        if missing.is_empty() {
            Ok(out)
        } else {
            Err(TableError::MissingColumns(missing.join(", ")))
        }
    }

    /// The next data row, `Ok(None)` at the end.
    pub fn next_row(&mut self) -> Result<Option<Row<'_>>, TableError> {
        if !self.pending {
            loop {
                self.buf.clear();
                let n = self
                    .src
                    .read_line(&mut self.buf)
                    .map_err(|e| TableError::Io(self.line_no + 1, e))?;
                if n == 0 {
                    return Ok(None);
                }
                self.line_no += 1;
                let t = self.buf.trim();
                if t.is_empty() || t.starts_with('#') || t.starts_with('%') {
                    continue;
                }
                break;
            }
        }
        self.pending = false;
        self.spans.clear();
        let text = self.buf.trim_end_matches(['\n', '\r']);
        match self.layout {
            Layout::CsvHeader => {
                let mut start = 0;
                for (i, b) in text.bytes().enumerate() {
                    if b == b',' {
                        self.spans.push((start, i));
                        start = i + 1;
                    }
                }
                self.spans.push((start, text.len()));
            }
            Layout::Positional => {
                let bytes = text.as_bytes();
                let mut i = 0;
                while i < bytes.len() {
                    while i < bytes.len() && (bytes[i].is_ascii_whitespace() || bytes[i] == b',') {
                        i += 1;
                    }
                    let a = i;
                    while i < bytes.len() && !(bytes[i].is_ascii_whitespace() || bytes[i] == b',') {
                        i += 1;
                    }
                    if i > a {
                        self.spans.push((a, i));
                    }
                }
            }
        }
        Ok(Some(Row {
            line: self.line_no,
            text,
            spans: &self.spans,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_with_comments_and_empty_fields() {
        let text = "# comment\nt_s,a,b\n1.0,2,\n# mid comment\n\n2.5,x,3\n";
        let mut r = TableReader::new(text.as_bytes()).unwrap();
        assert_eq!(r.layout(), Layout::CsvHeader);
        let [t, a, b] = r.cols(["t_s", "a", "b"]).unwrap();
        let row = r.next_row().unwrap().unwrap();
        assert_eq!(row.line, 3);
        assert_eq!(row.req(t, "t_s").unwrap(), 1.0);
        assert_eq!(row.num(a).unwrap(), Some(2.0));
        assert_eq!(row.num(b).unwrap(), None);
        let row = r.next_row().unwrap().unwrap();
        assert_eq!(row.line, 6);
        assert!(row.num(a).is_err());
        assert!(r.next_row().unwrap().is_none());
        assert!(matches!(
            TableReader::new("t_s\n".as_bytes()).unwrap().cols(["t_s", "zz", "yy"]),
            Err(TableError::MissingColumns(m)) if m == "zz, yy"
        ));
    }

    #[test]
    fn positional_whitespace() {
        let text = "  1.5   2e-3\t-4\n\n3 4 5\n";
        let mut r = TableReader::new(text.as_bytes()).unwrap();
        assert_eq!(r.layout(), Layout::Positional);
        let row = r.next_row().unwrap().unwrap();
        assert_eq!(row.len(), 3);
        assert_eq!(row.num(1).unwrap(), Some(2e-3));
        assert_eq!(row.line, 1);
        let row = r.next_row().unwrap().unwrap();
        assert_eq!(row.line, 3);
        assert!(r.next_row().unwrap().is_none());
        assert!(matches!(
            TableReader::new("# x\n".as_bytes()),
            Err(TableError::Empty)
        ));
    }
}
