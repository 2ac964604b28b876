//! The exact part of a checkpoint: named host arrays (f32 and u64) beside a JSON value, written
//! as `exact.json` (the value and the arrays' names, kinds and lengths) and `exact.bin` (the
//! arrays' little-endian bytes in that order). The training loop fills one with everything it
//! needs to go on exactly where it stopped (see `docs/cli.md`, "Checkpoints"); this module only
//! keeps the arrays and checks them on reading.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};

/// The JSON header of an exact checkpoint.
pub const HEADER: &str = "exact.json";
/// The arrays of an exact checkpoint.
pub const ARRAYS: &str = "exact.bin";

/// One named array.
#[derive(Debug, Clone, PartialEq)]
enum Array {
    F32(Vec<f32>),
    U64(Vec<u64>),
}

/// Named host arrays and a JSON value (what the loop keeps that is not an array).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StateFile {
    /// Scalars and small records.
    pub meta: serde_json::Value,
    arrays: BTreeMap<String, Array>,
}

impl StateFile {
    /// An empty file around `meta`.
    pub fn new(meta: serde_json::Value) -> Self {
        Self { meta, arrays: BTreeMap::new() }
    }

    /// Keeps `values` as the f32 array `name`.
    pub fn put_f32(&mut self, name: &str, values: Vec<f32>) {
        self.arrays.insert(name.into(), Array::F32(values));
    }

    /// Keeps `values` as the u64 array `name`.
    pub fn put_u64(&mut self, name: &str, values: Vec<u64>) {
        self.arrays.insert(name.into(), Array::U64(values));
    }

    /// Takes the f32 array `name` out, which must hold `len` values.
    pub fn take_f32(&mut self, name: &str, len: usize) -> Result<Vec<f32>> {
        match self.arrays.remove(name) {
            Some(Array::F32(v)) if v.len() == len => Ok(v),
            Some(Array::F32(v)) => bail!("exact checkpoint: `{name}` holds {} values, not {len}", v.len()),
            Some(Array::U64(_)) => bail!("exact checkpoint: `{name}` holds integers, not floats"),
            None => bail!("exact checkpoint: no `{name}`"),
        }
    }

    /// Takes the u64 array `name` out, which must hold `len` values.
    pub fn take_u64(&mut self, name: &str, len: usize) -> Result<Vec<u64>> {
        match self.arrays.remove(name) {
            Some(Array::U64(v)) if v.len() == len => Ok(v),
            Some(Array::U64(v)) => bail!("exact checkpoint: `{name}` holds {} values, not {len}", v.len()),
            Some(Array::F32(_)) => bail!("exact checkpoint: `{name}` holds floats, not integers"),
            None => bail!("exact checkpoint: no `{name}`"),
        }
    }

    /// Bytes the arrays take on disk.
    pub fn bytes(&self) -> u64 {
        self.arrays
            .values()
            .map(|a| match a {
                Array::F32(v) => 4 * v.len() as u64,
                Array::U64(v) => 8 * v.len() as u64,
            })
            .sum()
    }

    /// Writes `dir/exact.json` and `dir/exact.bin`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let mut index = Vec::with_capacity(self.arrays.len());
        let mut bytes: Vec<u8> = Vec::with_capacity(self.bytes() as usize);
        for (name, a) in &self.arrays {
            let (kind, len) = match a {
                Array::F32(v) => {
                    v.iter().for_each(|x| bytes.extend_from_slice(&x.to_le_bytes()));
                    ("f32", v.len())
                }
                Array::U64(v) => {
                    v.iter().for_each(|x| bytes.extend_from_slice(&x.to_le_bytes()));
                    ("u64", v.len())
                }
            };
            index.push(serde_json::json!({ "name": name, "kind": kind, "len": len }));
        }
        let header = serde_json::json!({ "version": 1, "meta": self.meta, "arrays": index });
        let (h, b) = (dir.join(HEADER), dir.join(ARRAYS));
        std::fs::write(&b, &bytes).with_context(|| format!("cannot write {}", b.display()))?;
        std::fs::write(&h, header.to_string()).with_context(|| format!("cannot write {}", h.display()))
    }

    /// Reads what [`StateFile::write`] wrote into `dir`, or `None` where `dir` holds no exact
    /// part (a light checkpoint).
    pub fn read(dir: &Path) -> Result<Option<Self>> {
        let (h, b) = (dir.join(HEADER), dir.join(ARRAYS));
        if !h.is_file() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&h).with_context(|| format!("cannot read {}", h.display()))?;
        let header: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("corrupt exact checkpoint header {}", h.display()))?;
        anyhow::ensure!(
            header["version"] == 1,
            "{} is an exact checkpoint of version {}, which this uav-marl cannot read",
            h.display(),
            header["version"]
        );
        let bytes = std::fs::read(&b).with_context(|| format!("cannot read {}", b.display()))?;
        let mut at = 0usize;
        let mut arrays = BTreeMap::new();
        let corrupt = || format!("corrupt exact checkpoint header {}", h.display());
        for entry in header["arrays"].as_array().with_context(corrupt)? {
            let name = entry["name"].as_str().with_context(corrupt)?.to_string();
            let len = usize::try_from(entry["len"].as_u64().with_context(corrupt)?)?;
            let width = if entry["kind"] == "u64" { 8 } else { 4 };
            let end = len.checked_mul(width).and_then(|n| n.checked_add(at)).filter(|&e| e <= bytes.len());
            let end = end.with_context(|| format!("{} is shorter than {} says", b.display(), h.display()))?;
            let chunk = &bytes[at..end];
            let array = match width {
                8 => Array::U64(chunk.chunks_exact(8).map(|c| u64::from_le_bytes(c.try_into().unwrap())).collect()),
                _ => Array::F32(chunk.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()),
            };
            arrays.insert(name, array);
            at = end;
        }
        anyhow::ensure!(at == bytes.len(), "{} is longer than {} says", b.display(), h.display());
        Ok(Some(Self { meta: header["meta"].clone(), arrays }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arrays_and_meta_read_back_and_a_short_file_is_refused() {
        let dir = std::env::temp_dir().join(format!("uav-marl-state-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert!(StateFile::read(&dir).unwrap().is_none());
        let mut f = StateFile::new(serde_json::json!({ "steps": 8 }));
        f.put_f32("obs", vec![1.5, -2.0, f32::MAX]);
        f.put_u64("resets", vec![3, u64::MAX]);
        f.write(&dir).unwrap();
        assert_eq!(f.bytes(), 12 + 16);
        let mut back = StateFile::read(&dir).unwrap().unwrap();
        assert_eq!(back, f);
        assert_eq!(back.take_f32("obs", 3).unwrap(), vec![1.5, -2.0, f32::MAX]);
        assert!(back.take_u64("resets", 3).is_err());
        let bin = dir.join(ARRAYS);
        let bytes = std::fs::read(&bin).unwrap();
        std::fs::write(&bin, &bytes[..bytes.len() - 1]).unwrap();
        assert!(StateFile::read(&dir).unwrap_err().to_string().contains("shorter"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
