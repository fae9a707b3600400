//! The run directory of a table (`crate::table1`, `crate::table2`): its plan file, which a
//! resumed run must match, and the per-row or per-cell locks that let two calls work on
//! different parts of one table side by side.

use std::fs::File;
use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::TrainError;

/// Creates `out` and writes `plan` as `out/plan.json`, after checking that a plan already
/// there is `same` as this one (otherwise the run belongs to other settings and is
/// refused, naming `what` it holds). The plan is rewritten with this call's values (paths
/// may differ between checkouts) through a temporary file and a rename, so a call starting
/// beside this one never reads a half-written plan.
pub fn claim_plan<P: Serialize + DeserializeOwned + std::fmt::Debug>(
    out: &Path,
    plan: &P,
    same: impl Fn(&P, &P) -> bool,
    what: &str,
) -> Result<(), TrainError> {
    std::fs::create_dir_all(out).map_err(|e| TrainError::io(out, e))?;
    let plan_path = out.join("plan.json");
    if let Ok(text) = std::fs::read(&plan_path) {
        let old: P = serde_json::from_slice(&text)
            .map_err(|e| TrainError::Parse { path: plan_path.clone(), reason: e.to_string() })?;
        if !same(&old, plan) {
            return Err(TrainError::Config(format!(
                "{} holds {what} ({old:?}); use another --out or the same settings",
                out.display()
            )));
        }
    }
    let tmp = out.join(format!("plan.json.tmp{}", std::process::id()));
    std::fs::write(&tmp, serde_json::to_vec_pretty(plan).unwrap_or_default()).map_err(|e| TrainError::io(&tmp, e))?;
    std::fs::rename(&tmp, &plan_path).map_err(|e| TrainError::io(&plan_path, e))
}

/// Creates `dir` and takes its `lock` file for this process: `None` when another process
/// holds it (that part of the table is in progress there, and this call skips it). The
/// lock lasts as long as the returned file.
pub fn try_lock_part(dir: &Path) -> Result<Option<File>, TrainError> {
    std::fs::create_dir_all(dir).map_err(|e| TrainError::io(dir, e))?;
    let lock_path = dir.join("lock");
    let lock = File::create(&lock_path).map_err(|e| TrainError::io(&lock_path, e))?;
    match lock.try_lock() {
        Ok(()) => Ok(Some(lock)),
        Err(std::fs::TryLockError::WouldBlock) => Ok(None),
        Err(std::fs::TryLockError::Error(e)) => Err(TrainError::io(&lock_path, e)),
    }
}

/// Writes a table's `<stem>.md`, `<stem>.html` and `<stem>.json` into `out`.
pub fn write_table_files<T: Serialize>(
    out: &Path,
    stem: &str,
    md: &str,
    html: &str,
    table: &T,
) -> Result<(), TrainError> {
    let json = serde_json::to_vec_pretty(table).unwrap_or_default();
    for (ext, bytes) in [("md", md.as_bytes()), ("html", html.as_bytes()), ("json", &json)] {
        let path = out.join(format!("{stem}.{ext}"));
        std::fs::write(&path, bytes).map_err(|e| TrainError::io(&path, e))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_is_claimed_once_and_a_part_is_locked_once() {
        let dir = tempfile::tempdir().unwrap();
        let same = |a: &Vec<u32>, b: &Vec<u32>| a == b;
        claim_plan(dir.path(), &vec![1u32, 2], same, "a test run").unwrap();
        claim_plan(dir.path(), &vec![1u32, 2], same, "a test run").unwrap();
        let e = claim_plan(dir.path(), &vec![3u32], same, "a test run").unwrap_err().to_string();
        assert!(e.contains("holds a test run") && e.contains("[1, 2]"), "{e}");
        let part = dir.path().join("row");
        let held = try_lock_part(&part).unwrap();
        assert!(held.is_some());
        // A second open file description of the same lock file is refused while held.
        assert!(try_lock_part(&part).unwrap().is_none());
        drop(held);
        assert!(try_lock_part(&part).unwrap().is_some());
    }
}
