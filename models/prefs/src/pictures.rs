//! Where a state's pictures live beside the database, and the one way to name them.
//!
//! Pictures are PNG files in `<db>.pictures/c<collection>/e<episode>-s<step>/`, not BLOBs:
//! about 13 pictures of 20-150 kB per state would make the database gigabytes, slow every
//! WAL checkpoint and backup, and the page serves files straight from disk. The files are
//! written before the state's row is committed, so a committed state always has its
//! pictures; a killed run leaves at most one uncommitted directory, which the resumed run
//! overwrites. Nobody names a file by a string from outside: a [`Picture`] is an enum,
//! and the directory comes from the row's integers.

use std::path::{Path, PathBuf};

use crate::error::{PrefError, PrefResult};
use crate::record::{CANDIDATES, CollectionId};

/// One picture of a state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Picture {
    /// The network's colour heightmap (RGB, 224 x 224), as observed.
    HeightmapColor,
    /// The network's height heightmap, 16-bit grey in units of [`HEIGHT_UNIT_M`].
    HeightmapDepth,
    /// Candidate `i`'s grasp drawn on the colour heightmap.
    Before(usize),
    /// The colour heightmap after candidate `i` was executed.
    After(usize),
    /// A strip of front-view frames of candidate `i`'s attempt.
    Front(usize),
}

/// Metres per unit of the 16-bit height picture (10 um: 0.65 m of range).
pub const HEIGHT_UNIT_M: f64 = 1e-5;

impl Picture {
    /// The file name, or `None` for a candidate index out of range.
    pub fn file_name(self) -> Option<String> {
        let candidate = |i: usize, what: &str| (i < CANDIDATES).then(|| format!("c{i}-{what}.png"));
        match self {
            Picture::HeightmapColor => Some("heightmap-color.png".into()),
            Picture::HeightmapDepth => Some("heightmap-height.png".into()),
            Picture::Before(i) => candidate(i, "before"),
            Picture::After(i) => candidate(i, "after"),
            Picture::Front(i) => candidate(i, "front"),
        }
    }
}

/// The pictures folder of the database at `db`: `prefs.sqlite` -> `prefs.pictures`.
pub fn pictures_root(db: &Path) -> PathBuf {
    db.with_extension("pictures")
}

/// A state's folder relative to the pictures root.
pub fn state_dir(collection: CollectionId, episode: u32, step: u32) -> PathBuf {
    PathBuf::from(format!("c{}", collection.0)).join(format!("e{episode:05}-s{step:03}"))
}

/// Makes `to` a copy of the state folder `from` (its files; an existing `to` is replaced);
/// how many files were copied.
pub(crate) fn copy_state_pictures(from: &Path, to: &Path) -> PrefResult<u64> {
    if to.exists() {
        std::fs::remove_dir_all(to).map_err(PrefError::io(to))?;
    }
    std::fs::create_dir_all(to).map_err(PrefError::io(to))?;
    let mut n = 0;
    for entry in std::fs::read_dir(from).map_err(PrefError::io(from))? {
        let entry = entry.map_err(PrefError::io(from))?;
        if entry.file_type().map_err(PrefError::io(entry.path()))?.is_file() {
            let dest = to.join(entry.file_name());
            std::fs::copy(entry.path(), &dest).map_err(PrefError::io(&dest))?;
            n += 1;
        }
    }
    Ok(n)
}
