//! The preference store: one SQLite database in WAL mode, plus its pictures folder.
//!
//! Durability: `journal_mode = WAL` with `synchronous = FULL`, so a committed state or
//! label survives a killed process and a power cut. A state and its four candidates (with
//! their displacements) are one transaction; a label is one row. SQL takes parameters
//! only, never formatted values. `busy_timeout` lets the labelling server, the oracle and
//! a collection run share the file.

use std::path::{Path, PathBuf};
use std::time::Duration;

use hpsg_calib::grasp::GraspAction;
use hpsg_hal::grasp::GraspCommand;
use rusqlite::{Connection, OptionalExtension, Row, params};

use crate::error::{PrefError, PrefResult};
use crate::pictures::{Picture, pictures_root, state_dir};
use crate::record::*;
use crate::schema::migrate;

/// What a collection run is keyed by: the same model, scenario and seed resume the same
/// collection.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CollectionSpec {
    /// The model file's name, for people.
    pub model: String,
    /// SHA-256 of the model file, hex.
    pub model_sha256: String,
    pub scenario: String,
    pub seed: u64,
}

/// A labeler as stored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Labeler {
    pub id: LabelerId,
    pub name: LabelerName,
    pub kind: LabelerKind,
}

/// Counts for the progress bars.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Progress {
    pub states: u64,
    /// States with at least one label (any labeler, skips included).
    pub labelled: u64,
    /// Per labeler: how many states they have labelled (skips included).
    pub per_labeler: Vec<(Labeler, u64)>,
}

/// The open database (see the module docs).
pub struct PrefStore {
    conn: Connection,
    path: PathBuf,
    pictures: PathBuf,
}

impl PrefStore {
    /// Opens the database at `path`, creating it (and its pictures folder) if missing, and
    /// migrates it to this build's schema.
    pub fn create(path: &Path) -> PrefResult<Self> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(PrefError::io(parent))?;
        }
        Self::open_with(path, true)
    }

    /// Opens an existing database; a missing file is an error, not a new empty database.
    pub fn open(path: &Path) -> PrefResult<Self> {
        if !path.is_file() {
            return Err(PrefError::Missing(path.to_owned()));
        }
        Self::open_with(path, false)
    }

    fn open_with(path: &Path, create_pictures: bool) -> PrefResult<Self> {
        let mut conn = Connection::open(path)?;
        conn.busy_timeout(Duration::from_secs(10))?;
        let mode: String = conn.query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(PrefError::Corrupt(format!("{}: journal mode {mode}, not WAL", path.display())));
        }
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.pragma_update(None, "foreign_keys", true)?;
        migrate(&mut conn)?;
        let pictures = pictures_root(path);
        if create_pictures {
            std::fs::create_dir_all(&pictures).map_err(PrefError::io(&pictures))?;
        }
        Ok(Self { conn, path: path.to_owned(), pictures })
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The pictures folder beside the database.
    pub fn pictures_root(&self) -> &Path {
        &self.pictures
    }

    /// The absolute folder of a state's pictures (created by the collector).
    pub fn state_dir(&self, collection: CollectionId, episode: u32, step: u32) -> PathBuf {
        self.pictures.join(state_dir(collection, episode, step))
    }

    /// The file of one picture of a stored state, or `None` for a candidate index out of
    /// range. The path is built from the state's integers only (see [`crate::pictures`]).
    pub fn picture_path(&self, state: StateId, picture: Picture) -> PrefResult<Option<PathBuf>> {
        let Some(name) = picture.file_name() else { return Ok(None) };
        Ok(Some(self.state_picture_dir(state)?.join(name)))
    }

    /// The absolute folder of a stored state's pictures.
    pub fn state_picture_dir(&self, state: StateId) -> PrefResult<PathBuf> {
        let (collection, episode, step) = self
            .conn
            .query_row("SELECT collection_id, episode, step FROM states WHERE id = ?1", [state.0], |r| {
                Ok((CollectionId(r.get(0)?), r.get::<_, u32>(1)?, r.get::<_, u32>(2)?))
            })
            .optional()?
            .ok_or(PrefError::NoState(state.0))?;
        Ok(self.state_dir(collection, episode, step))
    }

    /// The connection, for the crate's whole-database operations ([`crate::sample`]).
    pub(crate) fn connection(&self) -> &Connection {
        &self.conn
    }

    pub(crate) fn connection_mut(&mut self) -> &mut Connection {
        &mut self.conn
    }

    /// The collection with `spec`'s model, scenario and seed, created if new.
    pub fn collection(&mut self, spec: &CollectionSpec) -> PrefResult<CollectionId> {
        collection_id(&self.conn, spec)
    }

    /// Every collection with its spec, by id.
    pub fn collections(&self) -> PrefResult<Vec<(CollectionId, CollectionSpec)>> {
        let mut st =
            self.conn.prepare("SELECT id, model, model_sha256, scenario, seed FROM collections ORDER BY id")?;
        let rows = st
            .query_map([], |r| {
                Ok((
                    CollectionId(r.get(0)?),
                    CollectionSpec {
                        model: r.get(1)?,
                        model_sha256: r.get(2)?,
                        scenario: r.get(3)?,
                        seed: r.get::<_, i64>(4)? as u64,
                    },
                ))
            })?
            .collect::<Result<_, _>>()?;
        Ok(rows)
    }

    /// The committed state `(episode, step)` of `collection`, if any.
    pub fn state_at(&self, collection: CollectionId, episode: u32, step: u32) -> PrefResult<Option<StateId>> {
        Ok(self
            .conn
            .query_row(
                "SELECT id FROM states WHERE collection_id = ?1 AND episode = ?2 AND step = ?3",
                params![collection.0, episode, step],
                |r| Ok(StateId(r.get(0)?)),
            )
            .optional()?)
    }

    /// When a state was committed, UTC, ISO 8601 (SQLite's clock).
    pub fn state_created_at(&self, state: StateId) -> PrefResult<String> {
        self.conn
            .query_row("SELECT created_at FROM states WHERE id = ?1", [state.0], |r| r.get(0))
            .optional()?
            .ok_or(PrefError::NoState(state.0))
    }

    /// The label `labeler` gave `state`, if any.
    pub fn label_of(&self, state: StateId, labeler: LabelerId) -> PrefResult<Option<LabelRecord>> {
        let mut st = self.conn.prepare(
            "SELECT l.id, l.state_id, b.name, b.kind, l.verdict, l.rank0, l.rank1, l.rank2, l.rank3,
                    l.deciding_rule, l.duration_ms, l.created_at
             FROM labels l JOIN labelers b ON b.id = l.labeler_id WHERE l.state_id = ?1 AND l.labeler_id = ?2",
        )?;
        st.query_row(params![state.0, labeler.0], label_from_row).optional()?.transpose()
    }

    /// A transaction on this store's connection that its `&self` methods (and the crate's
    /// row functions) run inside, for [`crate::merge`].
    pub(crate) fn begin(&self) -> PrefResult<rusqlite::Transaction<'_>> {
        Ok(self.conn.unchecked_transaction()?)
    }

    /// Whether the state `(episode, step)` of `collection` is committed.
    pub fn has_state(&self, collection: CollectionId, episode: u32, step: u32) -> PrefResult<bool> {
        Ok(self
            .conn
            .query_row(
                "SELECT 1 FROM states WHERE collection_id = ?1 AND episode = ?2 AND step = ?3",
                params![collection.0, episode, step],
                |_| Ok(()),
            )
            .optional()?
            .is_some())
    }

    /// States committed in `collection`.
    pub fn collection_states(&self, collection: CollectionId) -> PrefResult<u64> {
        count(&self.conn, "SELECT COUNT(*) FROM states WHERE collection_id = ?1", [collection.0])
    }

    /// The highest episode index in `episodes` with a committed state in `collection`
    /// (where a resumed collection, or a resumed shard of one, picks up).
    pub fn last_episode(&self, collection: CollectionId, episodes: std::ops::Range<u32>) -> PrefResult<Option<u32>> {
        Ok(self.conn.query_row(
            "SELECT MAX(episode) FROM states WHERE collection_id = ?1 AND episode >= ?2 AND episode < ?3",
            params![collection.0, episodes.start, episodes.end],
            |r| r.get::<_, Option<u32>>(0),
        )?)
    }

    /// Commits a state and its four candidates in one transaction.
    pub fn insert_state(&mut self, s: &NewState) -> PrefResult<StateId> {
        let tx = self.conn.transaction()?;
        let id = insert_state_rows(&tx, s, None)?;
        tx.commit()?;
        Ok(id)
    }

    /// Every state id, in collection order.
    pub fn state_ids(&self) -> PrefResult<Vec<StateId>> {
        let mut st = self.conn.prepare("SELECT id FROM states ORDER BY id")?;
        let ids = st.query_map([], |r| Ok(StateId(r.get(0)?)))?.collect::<Result<_, _>>()?;
        Ok(ids)
    }

    /// Reads a state back with its candidates.
    pub fn state(&self, id: StateId) -> PrefResult<StateRecord> {
        let head = self
            .conn
            .query_row(
                "SELECT collection_id, episode, step, episode_seed, objects_in_scene FROM states WHERE id = ?1",
                [id.0],
                |r| {
                    Ok((
                        CollectionId(r.get(0)?),
                        r.get::<_, u32>(1)?,
                        r.get::<_, u32>(2)?,
                        r.get::<_, i64>(3)? as u64,
                        r.get::<_, u32>(4)?,
                    ))
                },
            )
            .optional()?
            .ok_or(PrefError::NoState(id.0))?;
        let mut st = self.conn.prepare(
            "SELECT idx, kind, rotation, row, col, x_m, y_m, z_m, yaw_rad, q_value, success, descent_collision,
                scene_changed, touched, target_object, surface_slope_rad, axis_angle_rad, com_distance_m
             FROM candidates WHERE state_id = ?1 ORDER BY idx",
        )?;
        let mut rows: Vec<(usize, Candidate)> =
            st.query_map([id.0], candidate_from_row)?.collect::<Result<Result<Vec<_>, _>, _>>()??;
        let mut disp = self.conn.prepare(
            "SELECT idx, object, moved_m, rotated_rad, fate FROM displacements WHERE state_id = ?1 ORDER BY idx, object",
        )?;
        let displacements = disp
            .query_map([id.0], |r| {
                Ok((index(r, 0)?, r.get::<_, String>(1)?, r.get(2)?, r.get(3)?, r.get::<_, String>(4)?))
            })?
            .collect::<Result<Vec<_>, _>>()?;
        for (idx, object, moved_m, rotated_rad, fate) in displacements {
            let fate = fate.parse().map_err(|_| PrefError::Corrupt(format!("state {id}: object fate {fate:?}")))?;
            let c = rows
                .iter_mut()
                .find(|(i, _)| *i == idx)
                .ok_or_else(|| PrefError::Corrupt(format!("state {id}: displacement of a missing candidate {idx}")))?;
            c.1.outcome.displacements.push(Displacement { object, moved_m, rotated_rad, fate });
        }
        let indices: Vec<usize> = rows.iter().map(|(i, _)| *i).collect();
        let candidates: [Candidate; CANDIDATES] = rows
            .into_iter()
            .map(|(_, c)| c)
            .collect::<Vec<_>>()
            .try_into()
            .map_err(|_| PrefError::Corrupt(format!("state {id}: candidates {indices:?}, not 0..{CANDIDATES}")))?;
        let (collection, episode, step, episode_seed, objects_in_scene) = head;
        Ok(StateRecord {
            id,
            state: NewState { collection, episode, step, episode_seed, objects_in_scene, candidates },
        })
    }

    /// The labeler called `name`, created as `kind` if new; an existing labeler of the
    /// other kind is refused (a person cannot label as the oracle or the reverse).
    pub fn labeler(&mut self, name: &LabelerName, kind: LabelerKind) -> PrefResult<Labeler> {
        labeler_row(&self.conn, name, kind)
    }

    /// Every labeler, by name.
    pub fn labelers(&self) -> PrefResult<Vec<Labeler>> {
        let mut st = self.conn.prepare("SELECT id, name, kind FROM labelers ORDER BY name")?;
        let rows = st
            .query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?, r.get::<_, String>(2)?)))?
            .collect::<Result<Vec<_>, _>>()?;
        rows.into_iter()
            .map(|(id, name, kind)| {
                Ok(Labeler {
                    id: LabelerId(id),
                    name: LabelerName::parse(&name)
                        .map_err(|_| PrefError::Corrupt(format!("labeler name {name:?}")))?,
                    kind: kind.parse().map_err(|_| PrefError::Corrupt(format!("labeler kind {kind:?}")))?,
                })
            })
            .collect()
    }

    /// The first state (by id) that `labeler` has not labelled, or `None` when done.
    pub fn next_unlabelled(&self, labeler: LabelerId) -> PrefResult<Option<StateId>> {
        Ok(self
            .conn
            .query_row(
                "SELECT s.id FROM states s WHERE NOT EXISTS
                   (SELECT 1 FROM labels l WHERE l.state_id = s.id AND l.labeler_id = ?1)
                 ORDER BY s.id LIMIT 1",
                [labeler.0],
                |r| Ok(StateId(r.get(0)?)),
            )
            .optional()?)
    }

    /// Commits a label. A second label of the same state by the same labeler is refused.
    pub fn insert_label(&mut self, label: &NewLabel) -> PrefResult<i64> {
        insert_label_row(&self.conn, label, None)
    }

    /// Every label, by state then labeler name.
    pub fn labels(&self) -> PrefResult<Vec<LabelRecord>> {
        let mut st = self.conn.prepare(
            "SELECT l.id, l.state_id, b.name, b.kind, l.verdict, l.rank0, l.rank1, l.rank2, l.rank3,
                    l.deciding_rule, l.duration_ms, l.created_at
             FROM labels l JOIN labelers b ON b.id = l.labeler_id ORDER BY l.state_id, b.name",
        )?;
        let rows = st.query_map([], label_from_row)?.collect::<Result<Result<Vec<_>, _>, _>>()??;
        Ok(rows)
    }

    /// Counts for progress bars.
    pub fn progress(&self) -> PrefResult<Progress> {
        let states = count(&self.conn, "SELECT COUNT(*) FROM states", [])?;
        let labelled = count(&self.conn, "SELECT COUNT(DISTINCT state_id) FROM labels", [])?;
        let mut per_labeler = Vec::new();
        for l in self.labelers()? {
            let n = count(&self.conn, "SELECT COUNT(*) FROM labels WHERE labeler_id = ?1", [l.id.0])?;
            per_labeler.push((l, n));
        }
        Ok(Progress { states, labelled, per_labeler })
    }
}

/// The rows of a state and its candidates, inside the caller's transaction; `created_at`
/// keeps an imported state's time (`None`: now).
pub(crate) fn insert_state_rows(tx: &Connection, s: &NewState, created_at: Option<&str>) -> PrefResult<StateId> {
    tx.execute(
        "INSERT INTO states (collection_id, episode, step, episode_seed, objects_in_scene, created_at)
         VALUES (?1, ?2, ?3, ?4, ?5, COALESCE(?6, strftime('%Y-%m-%dT%H:%M:%fZ', 'now')))",
        params![s.collection.0, s.episode, s.step, s.episode_seed as i64, s.objects_in_scene, created_at],
    )?;
    let id = tx.last_insert_rowid();
    {
        let mut cand = tx.prepare(
            "INSERT INTO candidates (state_id, idx, kind, rotation, row, col, x_m, y_m, z_m, yaw_rad, q_value,
                success, descent_collision, scene_changed, touched, target_object, surface_slope_rad,
                axis_angle_rad, com_distance_m)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19)",
        )?;
        let mut disp = tx.prepare(
            "INSERT INTO displacements (state_id, idx, object, moved_m, rotated_rad, fate)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
        )?;
        for (i, c) in s.candidates.iter().enumerate() {
            let kind: &str = c.kind.into();
            cand.execute(params![
                id,
                i as i64,
                kind,
                c.action.rotation as i64,
                c.action.row as i64,
                c.action.col as i64,
                c.pose.x,
                c.pose.y,
                c.pose.z,
                c.pose.yaw,
                c.q_value,
                c.outcome.success,
                c.outcome.descent_collision,
                c.outcome.scene_changed,
                c.outcome.touched,
                c.geometry.target_object,
                c.geometry.surface_slope_rad,
                c.geometry.axis_angle_rad,
                c.geometry.com_distance_m,
            ])?;
            for d in &c.outcome.displacements {
                let fate: &str = d.fate.into();
                disp.execute(params![id, i as i64, d.object, d.moved_m, d.rotated_rad, fate])?;
            }
        }
    }
    Ok(StateId(id))
}

/// A label row (see [`PrefStore::insert_label`]), on `conn` or inside its transaction;
/// `created_at` keeps an imported label's time (`None`: now).
pub(crate) fn insert_label_row(conn: &Connection, label: &NewLabel, created_at: Option<&str>) -> PrefResult<i64> {
    let ranks: [Option<u8>; CANDIDATES] = match label.verdict {
        Verdict::Ranked(r) => r.ranks().map(Some),
        Verdict::Skip => [None; CANDIDATES],
    };
    let verdict = match label.verdict {
        Verdict::Ranked(_) => "ranked",
        Verdict::Skip => "skip",
    };
    let result = conn.execute(
        "INSERT INTO labels (state_id, labeler_id, verdict, rank0, rank1, rank2, rank3, deciding_rule, duration_ms,
            created_at)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, COALESCE(?10, strftime('%Y-%m-%dT%H:%M:%fZ', 'now')))",
        params![
            label.state.0,
            label.labeler.0,
            verdict,
            ranks[0],
            ranks[1],
            ranks[2],
            ranks[3],
            label.deciding_rule.map(Rule::number),
            label.duration_ms as i64,
            created_at,
        ],
    );
    match result {
        Ok(_) => Ok(conn.last_insert_rowid()),
        Err(rusqlite::Error::SqliteFailure(e, _))
            if e.extended_code.get() == rusqlite::ffi::SQLITE_CONSTRAINT_UNIQUE =>
        {
            let name: String =
                conn.query_row("SELECT name FROM labelers WHERE id = ?1", [label.labeler.0], |r| r.get(0))?;
            Err(PrefError::AlreadyLabelled { state: label.state.0, labeler: name })
        }
        Err(rusqlite::Error::SqliteFailure(e, _))
            if e.extended_code.get() == rusqlite::ffi::SQLITE_CONSTRAINT_FOREIGNKEY =>
        {
            Err(PrefError::NoState(label.state.0))
        }
        Err(e) => Err(e.into()),
    }
}

/// The collection with `spec` on `conn` (or inside its transaction), created if new.
pub(crate) fn collection_id(conn: &Connection, spec: &CollectionSpec) -> PrefResult<CollectionId> {
    let seed = spec.seed as i64;
    let existing: Option<(i64, String)> = conn
        .query_row(
            "SELECT id, model FROM collections WHERE model_sha256 = ?1 AND scenario = ?2 AND seed = ?3",
            params![spec.model_sha256, spec.scenario, seed],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .optional()?;
    if let Some((id, _)) = existing {
        return Ok(CollectionId(id));
    }
    conn.execute(
        "INSERT INTO collections (model, model_sha256, scenario, seed) VALUES (?1, ?2, ?3, ?4)",
        params![spec.model, spec.model_sha256, spec.scenario, seed],
    )?;
    Ok(CollectionId(conn.last_insert_rowid()))
}

/// The labeler `name` on `conn` (or inside its transaction), created as `kind` if new.
pub(crate) fn labeler_row(conn: &Connection, name: &LabelerName, kind: LabelerKind) -> PrefResult<Labeler> {
    let kind_str: &str = kind.into();
    let existing: Option<(i64, String)> = conn
        .query_row("SELECT id, kind FROM labelers WHERE name = ?1", [name.as_str()], |r| Ok((r.get(0)?, r.get(1)?)))
        .optional()?;
    let id = match existing {
        Some((_, k)) if k != kind_str => {
            return Err(PrefError::LabelerKindMismatch {
                name: name.to_string(),
                existing: k,
                requested: kind_str.into(),
            });
        }
        Some((id, _)) => id,
        None => {
            conn.execute("INSERT INTO labelers (name, kind) VALUES (?1, ?2)", params![name.as_str(), kind_str])?;
            conn.last_insert_rowid()
        }
    };
    Ok(Labeler { id: LabelerId(id), name: name.clone(), kind })
}

/// A `COUNT(*)` query.
fn count<P: rusqlite::Params>(conn: &Connection, sql: &str, params: P) -> PrefResult<u64> {
    let n: i64 = conn.query_row(sql, params, |r| r.get(0))?;
    Ok(n.max(0) as u64)
}

/// A non-negative integer column as an index.
fn index(r: &Row<'_>, column: usize) -> rusqlite::Result<usize> {
    let v: i64 = r.get(column)?;
    usize::try_from(v).map_err(|_| corrupt(format!("column {column}: {v} is not an index")))
}

fn corrupt(what: String) -> rusqlite::Error {
    rusqlite::Error::FromSqlConversionFailure(0, rusqlite::types::Type::Text, what.into())
}

fn candidate_from_row(r: &Row<'_>) -> rusqlite::Result<PrefResult<(usize, Candidate)>> {
    let kind: String = r.get(1)?;
    let kind: CandidateKind = kind.parse().map_err(|_| corrupt(format!("candidate kind {kind:?}")))?;
    let pose = GraspCommand { x: r.get(5)?, y: r.get(6)?, z: r.get(7)?, yaw: r.get(8)? };
    let candidate = Candidate {
        kind,
        action: GraspAction { rotation: index(r, 2)?, row: index(r, 3)?, col: index(r, 4)? },
        pose,
        q_value: r.get(9)?,
        outcome: Outcome {
            success: r.get(10)?,
            descent_collision: r.get(11)?,
            scene_changed: r.get(12)?,
            touched: r.get(13)?,
            displacements: Vec::new(),
        },
        geometry: GraspGeometry {
            target_object: r.get(14)?,
            surface_slope_rad: r.get(15)?,
            axis_angle_rad: r.get(16)?,
            com_distance_m: r.get(17)?,
        },
    };
    Ok(Ok((index(r, 0)?, candidate)))
}

fn label_from_row(r: &Row<'_>) -> rusqlite::Result<PrefResult<LabelRecord>> {
    let name: String = r.get(2)?;
    let kind: String = r.get(3)?;
    let verdict: String = r.get(4)?;
    let ranks: [Option<u8>; CANDIDATES] = [r.get(5)?, r.get(6)?, r.get(7)?, r.get(8)?];
    let rule: Option<u8> = r.get(9)?;
    let parsed = (|| {
        let labeler = LabelerName::parse(&name).map_err(|_| PrefError::Corrupt(format!("labeler name {name:?}")))?;
        let labeler_kind = kind.parse().map_err(|_| PrefError::Corrupt(format!("labeler kind {kind:?}")))?;
        let verdict = match (verdict.as_str(), ranks) {
            ("skip", _) => Verdict::Skip,
            ("ranked", [Some(a), Some(b), Some(c), Some(d)]) => Verdict::Ranked(Ranking::new([a, b, c, d])?),
            _ => return Err(PrefError::Corrupt(format!("label verdict {verdict:?} with ranks {ranks:?}"))),
        };
        let deciding_rule = rule.map(Rule::from_number).transpose()?;
        Ok((labeler, labeler_kind, verdict, deciding_rule))
    })();
    let id: i64 = r.get(0)?;
    let state = StateId(r.get(1)?);
    let duration_ms = r.get::<_, i64>(10)?.max(0) as u64;
    let created_at: String = r.get(11)?;
    Ok(parsed.map(|(labeler, labeler_kind, verdict, deciding_rule)| LabelRecord {
        id,
        state,
        labeler,
        labeler_kind,
        verdict,
        deciding_rule,
        duration_ms,
        created_at,
    }))
}

/// Queries for the labelling page's stats view (see [`crate::stats`]).
impl PrefStore {
    /// Every labeler's totals and every pair's agreement, from the stored labels.
    pub fn stats(&self) -> PrefResult<crate::stats::Stats> {
        Ok(crate::stats::compute(&self.labelers()?, &self.labels()?))
    }
}
