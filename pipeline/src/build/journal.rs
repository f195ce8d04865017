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
    /// An entry that does not decode is an error naming it, never taken for a failure, and then
    /// nothing is removed: every entry is read before any is.
    pub fn remove_failed(&self) -> SalsaResult<usize> {
        let mut failed = Vec::new();
        for ((bag, index), path) in self.done()? {
            let entry = self.get(&bag, index)?.ok_or_else(|| err(&path, "the journaled result went away while it was read"))?;
            if entry.result.status == dataset_schema::work::STATUS_ERROR {
                failed.push(path);
            }
        }
        for path in &failed {
            std::fs::remove_file(path).map_err(|e| err(path, e))?;
        }
        Ok(failed.len())
    }

    pub fn remove_all(self) -> SalsaResult<()> {
        let build = self.dir.parent().expect("results is under .build").to_owned();
        std::fs::remove_dir_all(&build).map_err(|e| err(&build, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dataset_schema::work::{STATUS_ERROR, STATUS_NO_PEOPLE, STATUS_PAIRS};

    fn scratch(name: &str) -> PathBuf {
        super::super::scratch_dir(&format!("journal-{name}"))
    }

    fn result(item_id: &str, status: u8) -> WorkResult {
        WorkResult { item_id: item_id.into(), status, reason: format!("status {status}"), ..Default::default() }
    }

    #[test]
    fn a_result_is_kept_whole_and_never_overwritten() {
        let dir = scratch("put");
        let journal = Journal::open(&dir).unwrap();
        assert!(!journal.has("a.bag", 3));
        assert!(journal.get("a.bag", 3).unwrap().is_none(), "no entry is not an error");
        assert!(journal.put("a.bag", 3, 2, &result("first", STATUS_PAIRS)).unwrap());
        // A second answer for the same frame (a duplicate reply, a resumed build) leaves the first.
        assert!(!journal.put("a.bag", 3, 5, &result("second", STATUS_NO_PEOPLE)).unwrap());
        let entry = journal.get("a.bag", 3).unwrap().unwrap();
        assert_eq!((entry.result.item_id.as_str(), entry.result.status, entry.attempts), ("first", STATUS_PAIRS, 2));
        let names: Vec<String> = std::fs::read_dir(journal.dir()).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
        assert_eq!(names, vec!["a.bag.0000003.result"], "no temporary file is left behind");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn done_lists_results_sorted_and_ignores_other_files() {
        let dir = scratch("done");
        let journal = Journal::open(&dir).unwrap();
        for (bag, index) in [("b.bag", 1), ("a.bag", 12), ("a.bag", 2), ("with.dots.bag", 0)] {
            journal.put(bag, index, 1, &result("r", STATUS_PAIRS)).unwrap();
        }
        // A write cut short before its rename, and a stranger's file.
        std::fs::write(journal.dir().join("a.bag.0000009.tmp"), b"half").unwrap();
        std::fs::write(journal.dir().join("notes.txt"), b"hi").unwrap();
        let done: Vec<(String, u32)> = journal.done().unwrap().into_keys().collect();
        let want = [("a.bag", 2), ("a.bag", 12), ("b.bag", 1), ("with.dots.bag", 0)];
        assert_eq!(done, want.iter().map(|&(b, i)| (b.to_owned(), i)).collect::<Vec<_>>());
        assert!(!journal.has("a.bag", 9), "an unfinished write is not a result");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn remove_failed_drops_only_failures() {
        let dir = scratch("failed");
        let journal = Journal::open(&dir).unwrap();
        journal.put("a.bag", 0, 1, &result("ok", STATUS_PAIRS)).unwrap();
        journal.put("a.bag", 1, 3, &result("gave up", STATUS_ERROR)).unwrap();
        journal.put("a.bag", 2, 1, &result("nobody", STATUS_NO_PEOPLE)).unwrap();
        assert_eq!(journal.remove_failed().unwrap(), 1);
        assert!(journal.has("a.bag", 0) && !journal.has("a.bag", 1) && journal.has("a.bag", 2));
        assert_eq!(journal.remove_failed().unwrap(), 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_damaged_entry_is_an_error_naming_it_and_nothing_is_removed() {
        let dir = scratch("damaged");
        let journal = Journal::open(&dir).unwrap();
        journal.put("a.bag", 0, 1, &result("failed", STATUS_ERROR)).unwrap();
        journal.put("a.bag", 1, 1, &result("ok", STATUS_PAIRS)).unwrap();
        let short = journal.dir().join("a.bag.0000002.result");
        std::fs::write(&short, b"\x01\x00").unwrap();
        let e = journal.get("a.bag", 2).unwrap_err().to_string();
        assert!(e.contains("a.bag.0000002.result") && e.contains("shorter than its header"), "{e}");
        let e = journal.remove_failed().unwrap_err().to_string();
        assert!(e.contains("a.bag.0000002.result"), "{e}");
        // Garbage after a whole header: it does not decode, and is not taken for a failure.
        std::fs::write(&short, [1u8, 0, 0, 0, 0xff, 0xfe, 0xfd]).unwrap();
        assert!(journal.get("a.bag", 2).unwrap_err().to_string().contains("a.bag.0000002.result"));
        assert!(journal.remove_failed().is_err());
        assert!(short.exists() && journal.has("a.bag", 1));
        assert!(journal.has("a.bag", 0), "not even the failure is dropped while another entry cannot be read");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
