//! TensorBoard's event files beside `metrics.csv`: every column of the training log as a
//! scalar (tag = the column's name, step = `episodes`), one event per log row.
//!
//! The file is TensorFlow's record format: each record is its length (u64, little-endian), the
//! masked CRC-32C of those 8 bytes, the data, and the data's masked CRC-32C; each record's data
//! is one `tensorflow.Event` protobuf. The first event carries the file version
//! (`brain.Event:2`), each later one the scalars of one row as a `Summary`. The few fields
//! written are encoded here by their field numbers (`event.proto`, `summary.proto`): no
//! protobuf crate is built for them. A run folder holds one such file,
//! `events.out.tfevents.<unix seconds>.<host>.uav-marl`, rewritten from `metrics.csv` when a run
//! resumes (so that it holds exactly the log's rows), then appended row by row.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::metrics::LogRow;

/// The end of the name of the event files this tool writes (TensorBoard reads every file whose
/// name holds `tfevents`).
const SUFFIX: &str = ".uav-marl";

/// A run folder's event file, open for appending rows.
pub struct EventFile {
    file: std::fs::File,
    path: PathBuf,
}

impl EventFile {
    /// A fresh event file in the run folder `dir` holding `rows` (the log so far), replacing
    /// the event files this tool wrote there before.
    ///
    /// # Errors
    /// If the folder cannot be read or the file written (the error names it).
    pub fn create(dir: &Path, rows: &[LogRow]) -> Result<Self> {
        for old in event_files(dir)? {
            std::fs::remove_file(&old).with_context(|| format!("cannot remove {}", old.display()))?;
        }
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        let host = crate::run_folder::host_name();
        let path = dir.join(format!("events.out.tfevents.{}.{host}{SUFFIX}", now.as_secs()));
        let file = std::fs::File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
        let mut events = Self { file, path };
        let mut bytes = record(&event(now.as_secs_f64(), 0, What::FileVersion("brain.Event:2")));
        rows.iter().for_each(|row| bytes.extend(record(&row_event(row, now.as_secs_f64()))));
        events.write(&bytes)?;
        Ok(events)
    }

    /// Appends `row` (its scalars at step `row.episodes`), flushed.
    ///
    /// # Errors
    /// If the file cannot be written (the error names it).
    pub fn append(&mut self, row: &LogRow) -> Result<()> {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        self.write(&record(&row_event(row, now.as_secs_f64())))
    }

    /// Writes `bytes` whole and flushes.
    fn write(&mut self, bytes: &[u8]) -> Result<()> {
        self.file
            .write_all(bytes)
            .and_then(|()| self.file.flush())
            .with_context(|| format!("cannot write TensorBoard events to {}", self.path.display()))
    }
}

/// The event files this tool wrote in `dir`.
///
/// # Errors
/// If `dir` cannot be read.
pub fn event_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))?;
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            name.starts_with("events.out.tfevents.") && name.ends_with(SUFFIX)
        })
        .collect();
    found.sort();
    Ok(found)
}

/// What an event carries.
enum What<'a> {
    /// `file_version` (field 3), the first event of a file.
    FileVersion(&'a str),
    /// `summary` (field 5): scalars (`Summary.value`, field 1, each a `Summary.Value` with
    /// `tag`, field 1, and `simple_value`, field 2).
    Scalars(&'a [(&'a str, f32)]),
}

/// The protobuf bytes of a `tensorflow.Event` with `wall_time` (field 1, a double), `step`
/// (field 2, an int64) and `what`.
fn event(wall_time: f64, step: i64, what: What) -> Vec<u8> {
    let mut out = Vec::new();
    key(1, FIXED64, &mut out);
    out.extend_from_slice(&wall_time.to_le_bytes());
    key(2, VARINT, &mut out);
    varint(step as u64, &mut out);
    match what {
        What::FileVersion(version) => delimited(3, version.as_bytes(), &mut out),
        What::Scalars(values) => {
            let mut summary = Vec::new();
            for &(tag, v) in values {
                let mut value = Vec::new();
                delimited(1, tag.as_bytes(), &mut value);
                // Written whatever its value (a field of a oneof), so that a zero reads as one.
                key(2, FIXED32, &mut value);
                value.extend_from_slice(&v.to_le_bytes());
                delimited(1, &value, &mut summary);
            }
            delimited(5, &summary, &mut out);
        }
    }
    out
}

/// Protobuf wire types.
const VARINT: u8 = 0;
const FIXED64: u8 = 1;
const DELIMITED: u8 = 2;
const FIXED32: u8 = 5;

/// A field's key: its number and wire type.
fn key(field: u32, wire: u8, out: &mut Vec<u8>) {
    varint(u64::from(field << 3 | u32::from(wire)), out);
}

/// `v` as a base-128 varint.
fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push(v as u8 | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field (a string or an embedded message).
fn delimited(field: u32, data: &[u8], out: &mut Vec<u8>) {
    key(field, DELIMITED, out);
    varint(data.len() as u64, out);
    out.extend_from_slice(data);
}

/// The event of one log row: each `metrics.csv` column but `episodes` as a scalar under its
/// name, the value as the log writes it, at step `episodes`.
fn row_event(row: &LogRow, wall_time: f64) -> Vec<u8> {
    let line = row.csv_line();
    let values: Vec<(&str, f32)> = LogRow::CSV_HEADER
        .split(',')
        .zip(line.split(','))
        .skip(1)
        .map(|(tag, v)| (tag, v.parse::<f64>().unwrap_or(f64::NAN) as f32))
        .collect();
    event(wall_time, row.episodes as i64, What::Scalars(&values))
}

/// TensorFlow's masked CRC-32C: the checksum rotated right by 15 bits plus a constant.
pub fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One record of `data`: length, its masked CRC, the data, the data's masked CRC.
fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// CRC-32C's check value; an event's bytes against the wire format worked out by hand; a
    /// file's records framed with their checksums, one per row after the version; a fresh
    /// file replacing the old one.
    #[test]
    fn events_encode_and_records_frame_as_tensorflow_reads_them() {
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283, "CRC-32C's check value");
        let bytes = event(1.5, 3, What::Scalars(&[("a", 0.0)]));
        let value = [0x0a, 0x01, b'a', 0x15, 0, 0, 0, 0]; // tag "a", simple_value 0.0
        let mut want = vec![0x09, 0, 0, 0, 0, 0, 0, 0xf8, 0x3f, 0x10, 0x03, 0x2a, 10, 0x0a, 8];
        want.extend(value);
        assert_eq!(bytes, want);
        let mut long = Vec::new();
        varint(300, &mut long);
        assert_eq!(long, [0xac, 0x02]);

        let dir = tempfile::tempdir().unwrap();
        let line = "1024,1024,-3.5,1,2,3,0.5,0.25,0,NaN,1.5,2.5,0.75,10,6.493,NaN,NaN,35840";
        let row = LogRow::parse_csv_line(line).unwrap();
        EventFile::create(dir.path(), &[row.clone()]).unwrap().append(&LogRow { episodes: 2048, ..row }).unwrap();
        let files = event_files(dir.path()).unwrap();
        assert_eq!(files.len(), 1);
        let bytes = std::fs::read(&files[0]).unwrap();
        let mut records = Vec::new();
        let mut at = 0;
        while at < bytes.len() {
            let len_bytes = &bytes[at..at + 8];
            let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
            assert_eq!(u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap()), masked_crc(len_bytes));
            let data = &bytes[at + 12..at + 12 + len];
            assert_eq!(u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap()), masked_crc(data));
            records.push(data.to_vec());
            at += 16 + len;
        }
        assert_eq!(records.len(), 3, "the version and two rows");
        assert!(records[0].ends_with(b"brain.Event:2"));
        // The rows' steps (field 2) follow the wall time (field 1).
        assert_eq!(records[1][9..12], [0x10, 0x80, 0x08]); // 1024
        assert_eq!(records[2][9..12], [0x10, 0x80, 0x10]); // 2048
        EventFile::create(dir.path(), &[]).unwrap();
        let files = event_files(dir.path()).unwrap();
        assert_eq!(files.len(), 1);
        assert!(std::fs::read(&files[0]).unwrap().len() < bytes.len());
    }
}
