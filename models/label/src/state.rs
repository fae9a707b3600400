//! The server's shared state: the one open [`PrefStore`] behind a mutex, and the one way
//! handlers reach it (on tokio's blocking pool, never on an async worker).

use std::sync::{Arc, Mutex};

use hpsg_prefs::PrefStore;

use crate::error::{LabelError, LabelResult};

/// What every handler gets: the store, shared.
#[derive(Clone)]
pub struct AppState {
    store: Arc<Mutex<PrefStore>>,
}

impl AppState {
    pub fn new(store: PrefStore) -> Self {
        Self { store: Arc::new(Mutex::new(store)) }
    }

    /// Runs `f` with the store locked, on the blocking pool: SQLite calls block (and wait
    /// up to the store's busy timeout for other writers), so they must not hold up the
    /// async workers.
    pub async fn with_store<T, F>(&self, f: F) -> LabelResult<T>
    where
        T: Send + 'static,
        F: FnOnce(&mut PrefStore) -> LabelResult<T> + Send + 'static,
    {
        let store = Arc::clone(&self.store);
        blocking(move || {
            let mut guard = store.lock().map_err(|_| LabelError::Poisoned)?;
            f(&mut guard)
        })
        .await
    }
}

/// Runs blocking work (SQLite, file reads) on tokio's blocking pool.
pub async fn blocking<T, F>(f: F) -> LabelResult<T>
where
    T: Send + 'static,
    F: FnOnce() -> LabelResult<T> + Send + 'static,
{
    tokio::task::spawn_blocking(f).await.map_err(|e| LabelError::Task(e.to_string()))?
}
