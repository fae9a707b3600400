//! The database schema and its migrations.
//!
//! `PRAGMA user_version` holds the number of migrations applied. Opening a database
//! applies the missing ones in order, each in its own transaction; a database from a newer
//! build (a higher version than [`SCHEMA_VERSION`]) is refused rather than guessed at.
//! Migrations are append-only: a released one is never edited, a change is a new entry.

use rusqlite::Connection;

use crate::error::{PrefError, PrefResult};

/// Migration `i` takes the schema from version `i` to `i + 1`.
const MIGRATIONS: &[&str] = &[
    // 1: collections, states, candidates with outcomes and rules 3-5 geometry, per-object
    // displacements, labelers, labels.
    r#"
    CREATE TABLE collections (
        id            INTEGER PRIMARY KEY,
        model         TEXT    NOT NULL,
        model_sha256  TEXT    NOT NULL,
        scenario      TEXT    NOT NULL,
        seed          INTEGER NOT NULL,
        created_at    TEXT    NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
        UNIQUE (model_sha256, scenario, seed)
    );
    CREATE TABLE states (
        id               INTEGER PRIMARY KEY,
        collection_id    INTEGER NOT NULL REFERENCES collections(id),
        episode          INTEGER NOT NULL CHECK (episode >= 0),
        step             INTEGER NOT NULL CHECK (step >= 0),
        episode_seed     INTEGER NOT NULL,
        objects_in_scene INTEGER NOT NULL CHECK (objects_in_scene >= 0),
        created_at       TEXT    NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
        UNIQUE (collection_id, episode, step)
    );
    CREATE TABLE candidates (
        state_id          INTEGER NOT NULL REFERENCES states(id),
        idx               INTEGER NOT NULL CHECK (idx BETWEEN 0 AND 3),
        kind              TEXT    NOT NULL CHECK (kind IN ('argmax', 'explore')),
        rotation          INTEGER NOT NULL CHECK (rotation BETWEEN 0 AND 7),
        row               INTEGER NOT NULL CHECK (row >= 0),
        col               INTEGER NOT NULL CHECK (col >= 0),
        x_m               REAL    NOT NULL,
        y_m               REAL    NOT NULL,
        z_m               REAL    NOT NULL,
        yaw_rad           REAL    NOT NULL,
        q_value           REAL    NOT NULL,
        success           INTEGER NOT NULL CHECK (success IN (0, 1)),
        descent_collision INTEGER NOT NULL CHECK (descent_collision IN (0, 1)),
        scene_changed     INTEGER NOT NULL CHECK (scene_changed IN (0, 1)),
        touched           TEXT,
        target_object     TEXT,
        surface_slope_rad REAL    NOT NULL,
        axis_angle_rad    REAL,
        com_distance_m    REAL,
        PRIMARY KEY (state_id, idx)
    );
    CREATE TABLE displacements (
        state_id    INTEGER NOT NULL,
        idx         INTEGER NOT NULL,
        object      TEXT    NOT NULL,
        moved_m     REAL    NOT NULL,
        rotated_rad REAL    NOT NULL,
        fate        TEXT    NOT NULL CHECK (fate IN ('stayed', 'carried', 'lost')),
        PRIMARY KEY (state_id, idx, object),
        FOREIGN KEY (state_id, idx) REFERENCES candidates(state_id, idx)
    );
    CREATE TABLE labelers (
        id         INTEGER PRIMARY KEY,
        name       TEXT NOT NULL UNIQUE,
        kind       TEXT NOT NULL CHECK (kind IN ('human', 'oracle')),
        created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
    );
    CREATE TABLE labels (
        id            INTEGER PRIMARY KEY,
        state_id      INTEGER NOT NULL REFERENCES states(id),
        labeler_id    INTEGER NOT NULL REFERENCES labelers(id),
        verdict       TEXT    NOT NULL CHECK (verdict IN ('ranked', 'skip')),
        rank0         INTEGER CHECK (rank0 BETWEEN 0 AND 3),
        rank1         INTEGER CHECK (rank1 BETWEEN 0 AND 3),
        rank2         INTEGER CHECK (rank2 BETWEEN 0 AND 3),
        rank3         INTEGER CHECK (rank3 BETWEEN 0 AND 3),
        deciding_rule INTEGER CHECK (deciding_rule BETWEEN 1 AND 6),
        duration_ms   INTEGER NOT NULL CHECK (duration_ms >= 0),
        created_at    TEXT    NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
        UNIQUE (state_id, labeler_id),
        CHECK ((verdict = 'ranked') = (rank0 IS NOT NULL AND rank1 IS NOT NULL AND rank2 IS NOT NULL AND rank3 IS NOT NULL))
    );
    CREATE INDEX labels_by_labeler ON labels(labeler_id, state_id);
    "#,
];

/// The schema version this build writes and reads.
pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

/// Brings `conn` to [`SCHEMA_VERSION`], or refuses a newer database.
pub(crate) fn migrate(conn: &mut Connection) -> PrefResult<()> {
    let found: i64 = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    if found > SCHEMA_VERSION {
        return Err(PrefError::SchemaTooNew { found, supported: SCHEMA_VERSION });
    }
    for (i, sql) in MIGRATIONS.iter().enumerate().skip(found as usize) {
        let tx = conn.transaction()?;
        tx.execute_batch(sql)?;
        tx.pragma_update(None, "user_version", (i + 1) as i64)?;
        tx.commit()?;
    }
    Ok(())
}
