//! nuScenes' v1.0 JSON tables, read record by record: a table is never held as a whole, and the
//! records keep only the fields the importer uses.

use crate::error::{DataError, Result};
use serde::de::{DeserializeOwned, Visitor};
use serde::{Deserialize, Deserializer};
use std::fmt;
use std::io::Read;
use std::path::Path;

/// A record's token: nuScenes' 32 hexadecimal digits as a number (the empty string, nuScenes'
/// "none" in `prev`/`next`, is 0; any other text is hashed to 128 bits).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct Token(pub u128);

impl Token {
    /// The empty token.
    pub const NONE: Token = Token(0);

    /// Whether this is the empty token.
    pub fn is_none(self) -> bool {
        self.0 == 0
    }

    /// From text.
    pub fn parse(s: &str) -> Token {
        if s.is_empty() {
            return Token::NONE;
        }
        if s.len() == 32
            && let Ok(v) = u128::from_str_radix(s, 16)
        {
            return Token(v);
        }
        // FNV-1a, 128 bits, with the top bit set so it cannot be 0 or collide with "0…0".
        let mut h: u128 = 0x6c62272e07bb014262b821756295c58d;
        for b in s.bytes() {
            h ^= b as u128;
            h = h.wrapping_mul(0x0000000001000000000000000000013B);
        }
        Token(h | (1 << 127))
    }
}

impl fmt::Display for Token {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:032x}", self.0)
    }
}

impl<'de> Deserialize<'de> for Token {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Token;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a token (a string)")
            }
            fn visit_str<E: serde::de::Error>(self, s: &str) -> std::result::Result<Token, E> {
                Ok(Token::parse(s))
            }
        }
        d.deserialize_str(V)
    }
}

/// `scene.json` (fields: nuScenes' own names).
#[allow(missing_docs)]
#[derive(Debug, Clone, Deserialize)]
pub struct SceneRec {
    pub token: Token,
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub log_token: Token,
    #[serde(default)]
    pub nbr_samples: usize,
    pub first_sample_token: Token,
    pub last_sample_token: Token,
}

/// `log.json`.
#[allow(missing_docs)]
#[derive(Debug, Clone, Deserialize)]
pub struct LogRec {
    pub token: Token,
    #[serde(default)]
    pub logfile: String,
    #[serde(default)]
    pub location: String,
}

/// `sensor.json`.
#[allow(missing_docs)]
#[derive(Debug, Clone, Deserialize)]
pub struct SensorRec {
    pub token: Token,
    pub channel: String,
    pub modality: String,
}

#[allow(missing_docs)]
/// `calibrated_sensor.json` (translation in metres; rotation w, x, y, z; sensor → ego).
#[derive(Debug, Clone, Deserialize)]
pub struct CalibRec {
    pub token: Token,
    pub sensor_token: Token,
    pub translation: [f64; 3],
    pub rotation: [f64; 4],
    #[serde(default)]
    pub camera_intrinsic: Vec<Vec<f64>>,
}

/// `sample.json`.
#[allow(missing_docs)]
#[derive(Debug, Clone, Deserialize)]
pub struct SampleRec {
    pub token: Token,
    pub timestamp: i64,
    pub scene_token: Token,
}

/// `sample_data.json`.
#[allow(missing_docs)]
#[derive(Debug, Clone, Deserialize)]
pub struct SampleDataRec {
    pub token: Token,
    pub sample_token: Token,
    pub ego_pose_token: Token,
    pub calibrated_sensor_token: Token,
    pub timestamp: i64,
    pub is_key_frame: bool,
    #[serde(default)]
    pub height: u32,
    #[serde(default)]
    pub width: u32,
    pub filename: String,
    pub prev: Token,
    pub next: Token,
}

#[allow(missing_docs)]
/// `ego_pose.json` (the ego body in the map frame; rotation w, x, y, z).
#[derive(Debug, Clone, Deserialize)]
pub struct EgoPoseRec {
    pub token: Token,
    pub timestamp: i64,
    pub rotation: [f64; 4],
    pub translation: [f64; 3],
}

/// Calls `f` on every record of the table at `path` (a JSON list of objects), in file order,
/// without reading the table into memory: the file is read in blocks of 16 MiB, the records of
/// a block are found by their braces and parsed in parallel, then handed to `f` in order.
/// Returns the number of records. A malformed record is an error with its line; an error of
/// `f` stops the reading and is returned.
pub fn for_each_record<T: DeserializeOwned + Send>(
    path: &Path,
    f: impl FnMut(T) -> Result<()>,
) -> Result<usize> {
    for_each_record_in_blocks(path, 16 << 20, f)
}

/// [`for_each_record`] with blocks of `block` bytes (tests use tiny blocks so that records,
/// strings and escapes cross block boundaries).
#[doc(hidden)]
pub fn for_each_record_in_blocks<T: DeserializeOwned + Send>(
    path: &Path,
    block: usize,
    mut f: impl FnMut(T) -> Result<()>,
) -> Result<usize> {
    use rayon::prelude::*;
    let block = block.max(1);
    let mut file = std::fs::File::open(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => DataError::Missing {
            path: path.to_path_buf(),
            expected: "a nuScenes table (ROOT/<version>/<table>.json)".into(),
        },
        _ => DataError::io(path, e),
    })?;
    // Lines are only counted for a message: from the byte offset, by reading the file again.
    let bad = |offset: u64, extra_lines: usize, reason: String| DataError::Table {
        path: path.to_path_buf(),
        reason: format!(
            "line {}: {reason}",
            line_at(path, offset).unwrap_or(0) + extra_lines
        ),
    };
    let mut buf: Vec<u8> = Vec::with_capacity(block * 2);
    let mut scan = Scanner::default();
    let mut n = 0;
    let mut eof = false;
    while !eof {
        let old = buf.len();
        buf.resize(old + block, 0);
        let k = read_full(&mut file, &mut buf[old..]).map_err(|e| DataError::io(path, e))?;
        buf.truncate(old + k);
        eof = k == 0;
        let records = scan.records(&buf).map_err(|(at, r)| bad(at, 0, r))?;
        let base = scan.base;
        let parsed: Vec<std::result::Result<T, (u64, usize, String)>> = records
            .par_iter()
            .map(|&(a, b)| {
                serde_json::from_slice::<T>(&buf[a..b])
                    .map_err(|e| (base + a as u64, e.line().saturating_sub(1), format!("{e}")))
            })
            .collect();
        for r in parsed {
            let rec = r.map_err(|(at, dl, e)| {
                bad(at, dl, format!("{e}; expected a record of this table"))
            })?;
            f(rec)?;
            n += 1;
        }
        scan.drop_front(&mut buf);
    }
    scan.finish().map_err(|(at, r)| bad(at, 0, r))?;
    Ok(n)
}

/// The 1-based line of byte `offset` of a file.
fn line_at(path: &Path, offset: u64) -> std::io::Result<usize> {
    let mut f = std::fs::File::open(path)?.take(offset);
    let mut buf = vec![0u8; 1 << 20];
    let mut lines = 1;
    loop {
        let k = f.read(&mut buf)?;
        if k == 0 {
            return Ok(lines);
        }
        lines += memchr::memchr_iter(b'\n', &buf[..k]).count();
    }
}

fn read_full(f: &mut std::fs::File, mut out: &mut [u8]) -> std::io::Result<usize> {
    let mut total = 0;
    while !out.is_empty() {
        match f.read(out) {
            Ok(0) => break,
            Ok(k) => {
                total += k;
                out = &mut out[k..];
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(total)
}

/// Finds the records (objects directly inside the top-level list) of a JSON table as it is
/// read, across block boundaries. Inside a record only braces and strings matter (serde checks
/// the rest), so it jumps from one to the next with `memchr`.
#[derive(Default)]
struct Scanner {
    /// File offset of the buffer's first byte.
    base: u64,
    /// Position in the buffer up to which bytes have been scanned.
    pos: usize,
    /// Brace depth inside the current record (0: between records).
    depth: usize,
    in_str: bool,
    /// Start of the record being scanned (buffer position).
    rec_start: Option<usize>,
    started: bool,
    ended: bool,
    /// Between records: a record was just closed (a `,` or `]` must come next).
    after_record: bool,
    /// Between records: a `,` was just read (a record must come next).
    after_comma: bool,
}

impl Scanner {
    /// Scans `buf` from where it stopped; returns the records completed (buffer ranges).
    /// Errors carry the file offset.
    fn records(&mut self, buf: &[u8]) -> std::result::Result<Vec<(usize, usize)>, (u64, String)> {
        let mut out = Vec::new();
        let mut i = self.pos;
        let at = |i: usize| self.base + i as u64;
        while i < buf.len() {
            if self.in_str {
                match memchr::memchr2(b'"', b'\\', &buf[i..]) {
                    None => i = buf.len(),
                    Some(k) if buf[i + k] == b'\\' => {
                        // Skip the escaped byte (it may be in the next block).
                        if i + k + 1 >= buf.len() {
                            i += k;
                            break;
                        }
                        i += k + 2;
                    }
                    Some(k) => {
                        self.in_str = false;
                        i += k + 1;
                    }
                }
                continue;
            }
            if self.depth > 0 {
                match memchr::memchr3(b'"', b'{', b'}', &buf[i..]) {
                    None => i = buf.len(),
                    Some(k) => {
                        i += k;
                        match buf[i] {
                            b'"' => self.in_str = true,
                            b'{' => self.depth += 1,
                            _ => {
                                self.depth -= 1;
                                if self.depth == 0
                                    && let Some(a) = self.rec_start.take()
                                {
                                    out.push((a, i + 1));
                                    self.after_record = true;
                                }
                            }
                        }
                        i += 1;
                    }
                }
                continue;
            }
            // Between records: whitespace, commas, `{`, and the list's brackets.
            let b = buf[i];
            match b {
                b' ' | b'\n' | b'\r' | b'\t' => {}
                _ if self.ended => return Err((at(i), "text after the end of the list".into())),
                b'[' if !self.started => self.started = true,
                _ if !self.started => {
                    return Err((at(i), "expected a JSON list of records ([ … ])".into()));
                }
                b',' if self.after_record => {
                    self.after_record = false;
                    self.after_comma = true;
                }
                b',' => return Err((at(i), "expected a record before this `,`".into())),
                b']' if self.after_comma => {
                    return Err((
                        at(i),
                        "a `,` before the list's end; expected a record".into(),
                    ));
                }
                b']' => self.ended = true,
                b'{' if self.after_record => {
                    return Err((at(i), "expected `,` between records".into()));
                }
                b'{' => {
                    self.rec_start = Some(i);
                    self.depth = 1;
                    self.after_comma = false;
                }
                _ => {
                    return Err((
                        at(i),
                        format!("expected a record ({{ … }}), found {:?}", b as char),
                    ));
                }
            }
            i += 1;
        }
        self.pos = i;
        Ok(out)
    }

    /// Drops the bytes before the record being scanned (all scanned bytes if none).
    fn drop_front(&mut self, buf: &mut Vec<u8>) {
        let k = self.rec_start.unwrap_or(self.pos);
        buf.drain(..k);
        self.base += k as u64;
        self.pos -= k;
        self.rec_start = self.rec_start.map(|a| a - k);
    }

    fn finish(&self) -> std::result::Result<(), (u64, String)> {
        if let Some(a) = self.rec_start {
            return Err((
                self.base + a as u64,
                "the record starting here is not closed: the file is truncated".into(),
            ));
        }
        if !self.ended {
            return Err((
                self.base + self.pos as u64,
                "the list is not closed (no final ]): the file is truncated".into(),
            ));
        }
        Ok(())
    }
}

/// Reads a whole (small) table.
pub fn read_table<T: DeserializeOwned + Send>(path: &Path) -> Result<Vec<T>> {
    let mut out = Vec::new();
    for_each_record(path, |r| {
        out.push(r);
        Ok(())
    })?;
    Ok(out)
}

/// Counts the records of a table without parsing them (objects directly inside the top-level
/// list), at the speed of reading the file.
pub fn count_records(path: &Path) -> Result<usize> {
    let mut file = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let mut buf = vec![0u8; 1 << 20];
    let (mut depth, mut in_str, mut esc, mut n) = (0usize, false, false, 0usize);
    loop {
        let k = file.read(&mut buf).map_err(|e| DataError::io(path, e))?;
        if k == 0 {
            break;
        }
        for &b in &buf[..k] {
            if in_str {
                if esc {
                    esc = false;
                } else if b == b'\\' {
                    esc = true;
                } else if b == b'"' {
                    in_str = false;
                }
                continue;
            }
            match b {
                b'"' => in_str = true,
                b'[' | b'{' => {
                    if b == b'{' && depth == 1 {
                        n += 1;
                    }
                    depth += 1;
                }
                b']' | b'}' => depth = depth.saturating_sub(1),
                _ => {}
            }
        }
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens() {
        let t = Token::parse("3b90dc05e2130f8d161e7fc99b9743f7");
        assert_eq!(t.to_string(), "3b90dc05e2130f8d161e7fc99b9743f7");
        assert!(Token::parse("").is_none());
        assert_ne!(Token::parse("1"), Token::parse("2"));
        assert!(!Token::parse("1").is_none());
    }

    #[test]
    fn streams_and_counts_and_locates_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.json");
        std::fs::write(
            &p,
            "[\n{\"token\": \"a\", \"logfile\": \"x{[\\\"\", \"location\": \"b\", \"extra\": [1, {}]},\n{\"token\": \"b\"}\n]",
        )
        .unwrap();
        let logs: Vec<LogRec> = read_table(&p).unwrap();
        assert_eq!(logs.len(), 2);
        assert_eq!(logs[0].logfile, "x{[\"");
        assert_eq!(count_records(&p).unwrap(), 2);
        std::fs::write(&p, "[\n{\"token\": \"a\"},\n{\"token\": 3}\n]").unwrap();
        let e = read_table::<LogRec>(&p).unwrap_err().to_string();
        assert!(e.contains("log.json") && e.contains("line 3"), "{e}");
        let e = read_table::<LogRec>(&dir.path().join("none.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("none.json: not found"), "{e}");
    }
}
