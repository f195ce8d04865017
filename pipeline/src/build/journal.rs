//! The build journal: one file per frame with the encoded `WorkResult`, written atomically
//! (temporary file, then rename), so a result is there whole or not at all.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dataset_schema::work::WorkResult;

use crate::error::{SalsaError, SalsaResult};

pub struct Journal {
    dir: PathBuf,
}

/// One journal entry: the result and how many work items were sent for it.
#[derive(Debug, Clone)]
pub struct Entry {
    pub result: WorkResult,
    pub attempts: u32,
}

fn err(path: &Path, what: impl std::fmt::Display) -> SalsaError {
    SalsaError::Dataset { path: path.to_owned(), what: what.to_string() }
}

impl Journal {
    pub fn open(dataset: &Path) -> SalsaResult<Self> {
        Self::open_dir(&dataset.join(".build").join("results"))
    }

    /// A journal in another folder (a build's first pass keeps its own).
    pub fn open_dir(dir: &Path) -> SalsaResult<Self> {
        std::fs::create_dir_all(dir).map_err(|e| err(dir, e))?;
        Ok(Self { dir: dir.to_owned() })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path(&self, bag: &str, index: u32) -> PathBuf {
        self.dir.join(format!("{bag}.{index:07}.result"))
    }

    pub fn has(&self, bag: &str, index: u32) -> bool {
        self.path(bag, index).exists()
    }

    /// Writes a result unless one is already there. Returns whether it was written.
    pub fn put(&self, bag: &str, index: u32, attempts: u32, result: &WorkResult) -> SalsaResult<bool> {
        let path = self.path(bag, index);
        if path.exists() {
            return Ok(false);
        }
        let tmp = path.with_extension("tmp");
        let mut bytes = attempts.to_le_bytes().to_vec();
        bytes.extend_from_slice(&result.encode());
        std::fs::write(&tmp, &bytes).map_err(|e| err(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| err(&path, e))?;
        Ok(true)
    }

    pub fn get(&self, bag: &str, index: u32) -> SalsaResult<Option<Entry>> {
        let path = self.path(bag, index);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(err(&path, format!("cannot read the journaled result: {e}"))),
        };
        if bytes.len() < 4 {
            return Err(err(&path, "journal entry shorter than its header"));
        }
        let attempts = u32::from_le_bytes(bytes[..4].try_into().expect("4"));
        let result = WorkResult::decode(&bytes[4..]).map_err(|e| err(&path, e))?;
        Ok(Some(Entry { result, attempts }))
    }

    /// Every journaled frame (bag, index), sorted.
    pub fn done(&self) -> SalsaResult<BTreeMap<(String, u32), PathBuf>> {
        let mut out = BTreeMap::new();
        for e in std::fs::read_dir(&self.dir).map_err(|e| err(&self.dir, e))?.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let Some(stem) = name.strip_suffix(".result") else { continue };
            let Some((bag, index)) = stem.rsplit_once('.') else { continue };
            if let Ok(i) = index.parse::<u32>() {
                out.insert((bag.to_owned(), i), e.path());
            }
        }
        Ok(out)
    }

    /// Drops the entries of frames the build gave up on, so that the next run tries them again.
    /// An entry that does not decode is an error naming it, never taken for a failure.
    pub fn remove_failed(&self) -> SalsaResult<usize> {
        let mut removed = 0;
        for path in self.done()?.into_values() {
            let bytes = std::fs::read(&path).map_err(|e| err(&path, e))?;
            if bytes.len() < 4 {
                return Err(err(&path, "journal entry shorter than its header"));
            }
            let result = WorkResult::decode(&bytes[4..]).map_err(|e| err(&path, e))?;
            if result.status == dataset_schema::work::STATUS_ERROR {
                std::fs::remove_file(&path).map_err(|e| err(&path, e))?;
                removed += 1;
            }
        }
        Ok(removed)
    }

    pub fn remove_all(self) -> SalsaResult<()> {
        let build = self.dir.parent().expect("results is under .build").to_owned();
        std::fs::remove_dir_all(&build).map_err(|e| err(&build, e))
    }
}
