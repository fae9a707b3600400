//! Shared by the integration tests: the committed sample of the real blocks10 collection
//! (`tests/data/blocks10-sample.sqlite` and its pictures) and private copies of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use hpsg_prefs::CANDIDATES;

pub const SAMPLE: &str = "tests/data/blocks10-sample.sqlite";
pub const PICTURES_PER_STATE: u64 = 2 + 3 * CANDIDATES as u64;

pub fn sample_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(SAMPLE)
}

/// A private copy of the sample (opening a database writes its WAL beside it).
pub fn copy_of_sample(dir: &Path) -> PathBuf {
    let db = dir.join("sample.sqlite");
    std::fs::copy(sample_path(), &db).expect("copy the sample database");
    let from = sample_path().with_extension("pictures");
    for entry in walk(&from) {
        let to = db.with_extension("pictures").join(entry.strip_prefix(&from).expect("under the pictures root"));
        std::fs::create_dir_all(to.parent().expect("a parent")).expect("mkdir");
        std::fs::copy(&entry, &to).expect("copy a picture");
    }
    db
}

pub fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.expect("dir entry").path();
        if path.is_dir() { files.extend(walk(&path)) } else { files.push(path) }
    }
    files
}
