//! The preference store's one error type.

use std::path::PathBuf;

/// Everything that can go wrong reading or writing the preference record.
#[derive(Debug, thiserror::Error)]
pub enum PrefError {
    #[error("SQLite: {0}")]
    Sql(#[from] rusqlite::Error),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{0}: no preference database there (collect first, or check the path)")]
    Missing(PathBuf),
    #[error("the database has schema version {found}, newer than this build's {supported}; use a newer hpsg build")]
    SchemaTooNew { found: i64, supported: i64 },
    #[error("invalid ranking: {0}")]
    InvalidRanking(String),
    #[error("invalid labeler name {0:?}: 1-32 ASCII letters, digits, '_', '-' or '.', starting with a letter or digit")]
    InvalidLabelerName(String),
    #[error("no state {0}")]
    NoState(i64),
    #[error("state {state} has already been labelled by {labeler}")]
    AlreadyLabelled { state: i64, labeler: String },
    #[error("labeler {name} exists as a {existing} labeler, not a {requested} one")]
    LabelerKindMismatch { name: String, existing: String, requested: String },
    #[error("collection {0} exists with different settings: {1}")]
    CollectionMismatch(i64, String),
    #[error(
        "{from_db}: state (episode {episode}, step {step}) of collection {collection} differs from the one {into_db} \
         already holds; nothing of {from_db} was merged"
    )]
    StateConflict { from_db: PathBuf, into_db: PathBuf, collection: i64, episode: u32, step: u32 },
    #[error(
        "{from_db}: {labeler}'s label of state (episode {episode}, step {step}) differs from the one {into_db} \
         already holds; nothing of {from_db} was merged"
    )]
    LabelConflict { from_db: PathBuf, into_db: PathBuf, labeler: String, episode: u32, step: u32 },
    #[error("{0}: a database cannot be merged into itself")]
    MergeIntoItself(PathBuf),
    #[error("corrupt record: {0}")]
    Corrupt(String),
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
}

pub type PrefResult<T> = Result<T, PrefError>;

impl PrefError {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> PrefError {
        let path = path.into();
        move |source| PrefError::Io { path, source }
    }
}
