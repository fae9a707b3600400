//! The run journal: `OUT/journal.jsonl`, one JSON line per finished attempt and per
//! finished episode, appended and synced to disk as each ends.
//!
//! The report (`report.json`, `report.html`) is written once, when the run ends; a
//! controller killed with SIGKILL never writes it. The journal is what such a run leaves:
//! every attempt and episode that finished before the kill, each line whole (one `write`
//! of a complete line to a file opened for appending, then `fdatasync`), so a reader takes
//! every line that parses and at most loses the attempt that was running. A new run into
//! the same folder starts a new journal, as it writes a new report.

use crate::cell::{AttemptRecord, EpisodeRecord};
use serde::Serialize;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The journal's file name inside a run's report folder.
pub const JOURNAL_FILE: &str = "journal.jsonl";

/// One line of the journal.
#[derive(Debug, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JournalEntry<'a> {
    /// An attempt that finished (whatever its outcome).
    Attempt(&'a AttemptRecord),
    /// An episode that finished.
    Episode(&'a EpisodeRecord),
}

/// A journal open for appending.
#[derive(Debug)]
pub struct Journal {
    file: File,
    path: PathBuf,
    line: Vec<u8>,
}

impl Journal {
    /// Starts `dir/journal.jsonl` (empty), open for appending.
    pub fn open(dir: &Path) -> std::io::Result<Self> {
        let path = dir.join(JOURNAL_FILE);
        // O_APPEND: every line lands whole at the end; emptied once, here.
        let file = OpenOptions::new().create(true).append(true).open(&path)?;
        file.set_len(0)?;
        Ok(Self { file, path, line: Vec::with_capacity(4096) })
    }

    /// Where it is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one entry as one line and syncs it to disk.
    pub fn append(&mut self, entry: &JournalEntry) -> std::io::Result<()> {
        self.line.clear();
        serde_json::to_writer(&mut self.line, entry)?;
        self.line.push(b'\n');
        self.file.write_all(&self.line)?;
        self.file.sync_data()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_entry_is_one_whole_line_and_a_new_run_starts_a_new_journal() {
        let dir = tempfile::tempdir().unwrap();
        let episode = EpisodeRecord {
            episode: 3,
            seed: 7,
            objects_at_start: Some(10),
            end: crate::cell::EpisodeEnd::Cleared,
            attempts: 12,
            successes: 10,
            collisions: 1,
            objects_lost: 0,
            stop_fault: None,
        };
        {
            let mut j = Journal::open(dir.path()).unwrap();
            j.append(&JournalEntry::Episode(&episode)).unwrap();
        }
        let mut j = Journal::open(dir.path()).unwrap();
        j.append(&JournalEntry::Episode(&episode)).unwrap();
        j.append(&JournalEntry::Episode(&episode)).unwrap();
        let text = std::fs::read_to_string(j.path()).unwrap();
        let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        assert_eq!(lines.len(), 2, "the first run's line is gone, the second run's two are there");
        assert!(text.ends_with('\n'));
        assert_eq!(lines[1]["episode"]["episode"], 3);
    }
}
