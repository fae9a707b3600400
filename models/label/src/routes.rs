//! The HTTP routes and their handlers. Handlers parse the request, run their database
//! work in one [`AppState::with_store`] call and render; errors answer through
//! [`LabelError`] / [`HtmlError`] (see [`crate::error`]).
//!
//! | route | what |
//! |---|---|
//! | `GET /` | start page: enter a name |
//! | `GET /label?name=N` | the next state `N` has not labelled, to rank (or "all done") |
//! | `GET /api/next?name=N` | the same as JSON |
//! | `POST /api/labels` | submit a label ([`SubmitLabel`]); 201, 409 if already labelled |
//! | `GET /stats`, `GET /api/stats` | labeler statistics, HTML and JSON |
//! | `GET /picture/{state}/{candidate}/{kind}` | a candidate's picture (see [`crate::pictures`]) |
//! | `GET /heightmap/{state}/{kind}` | the state's heightmap |

use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use hpsg_prefs::pictures::Picture;
use hpsg_prefs::stats::Stats;
use hpsg_prefs::{
    CANDIDATES, CandidateKind, LabelerKind, LabelerName, NewLabel, PrefStore, Ranking, Rule, StateId, StateRecord,
    Verdict,
};
use serde::{Deserialize, Serialize};

use crate::error::{HtmlError, LabelError, LabelResult};
use crate::page::{self, ProgressView};
use crate::pictures;
use crate::state::{AppState, blocking};
use crate::stats_page::stats_page;

/// The longest time a label may report (a week): anything longer is a broken clock.
pub const MAX_DURATION_MS: u64 = 7 * 24 * 3600 * 1000;

/// The whole application.
pub fn router(state: AppState) -> Router {
    Router::new()
        .route("/", get(start))
        .route("/label", get(label))
        .route("/api/next", get(api_next))
        .route("/api/labels", post(api_submit))
        .route("/stats", get(stats_html))
        .route("/api/stats", get(stats_json))
        .route("/picture/{state}/{candidate}/{kind}", get(candidate_picture))
        .route("/heightmap/{state}/{kind}", get(heightmap_picture))
        .fallback(not_found)
        .with_state(state)
}

/// `?name=`: absent and invalid names are the handler's to report.
#[derive(Debug, Deserialize)]
pub struct NameQuery {
    pub name: Option<String>,
}

/// A label as the page posts it.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SubmitLabel {
    pub name: String,
    pub state: i64,
    /// Skip the state (guideline 6); then `order` must be absent.
    #[serde(default)]
    pub skip: bool,
    /// Candidate indices, most preferred first (a strict ranking).
    #[serde(default)]
    pub order: Option<[usize; CANDIDATES]>,
    /// The guideline that decided, 1 to 6.
    #[serde(default)]
    pub deciding_rule: Option<u8>,
    /// Time from showing the state to submitting.
    pub duration_ms: u64,
}

/// The answer to a submitted label.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Submitted {
    pub label_id: i64,
    pub next_state: Option<i64>,
    pub progress: ProgressView,
}

/// One candidate as `/api/next` describes it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CandidateJson {
    pub index: usize,
    pub kind: CandidateKind,
    pub q_value: f32,
    pub before: String,
    pub after: String,
    pub front: String,
}

/// `/api/next`'s answer.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NextJson {
    pub labeler: String,
    /// `None` when the labeler has labelled every state.
    pub state: Option<i64>,
    pub candidates: Vec<CandidateJson>,
    pub progress: ProgressView,
}

/// Parses a labeler's name (surrounding white space dropped).
pub fn parse_name(raw: Option<&str>) -> LabelResult<LabelerName> {
    let raw = raw.map(str::trim).unwrap_or_default();
    if raw.is_empty() {
        return Err(LabelError::BadRequest("enter a name to label under".into()));
    }
    Ok(LabelerName::parse(raw)?)
}

impl SubmitLabel {
    /// The verdict and deciding rule, validated.
    pub fn verdict(&self) -> LabelResult<(Verdict, Option<Rule>)> {
        let verdict = match (self.skip, self.order) {
            (true, None) => Verdict::Skip,
            (false, Some(order)) => Verdict::Ranked(Ranking::from_order(order)?),
            (true, Some(_)) => return Err(LabelError::BadRequest("a skip has no order".into())),
            (false, None) => {
                return Err(LabelError::BadRequest("give the order of all four candidates, or skip".into()));
            }
        };
        let rule = self
            .deciding_rule
            .map(|n| Rule::from_number(n).map_err(|_| LabelError::BadRequest(format!("no guideline {n}: 1 to 6"))))
            .transpose()?;
        if self.duration_ms > MAX_DURATION_MS {
            return Err(LabelError::BadRequest(format!("duration_ms {} is over a week", self.duration_ms)));
        }
        Ok((verdict, rule))
    }
}

/// Progress for the labeler with `name` (0 of their own if they are new).
fn progress_for(store: &PrefStore, name: Option<&LabelerName>) -> LabelResult<ProgressView> {
    let p = store.progress()?;
    let mine = name.and_then(|n| p.per_labeler.iter().find(|(l, _)| &l.name == n)).map_or(0, |(_, n)| *n);
    Ok(ProgressView { states: p.states, labelled: p.labelled, mine })
}

/// The labeler's next state (created as a person if new) and their progress.
fn next_for(store: &mut PrefStore, name: &LabelerName) -> LabelResult<(Option<StateRecord>, ProgressView)> {
    let labeler = store.labeler(name, LabelerKind::Human)?;
    let state = store.next_unlabelled(labeler.id)?.map(|id| store.state(id)).transpose()?;
    Ok((state, progress_for(store, Some(name))?))
}

async fn start(State(app): State<AppState>) -> Result<Html<String>, HtmlError> {
    let progress = app.with_store(|s| progress_for(s, None)).await?;
    Ok(Html(page::login_page(None, &progress)))
}

async fn label(State(app): State<AppState>, Query(q): Query<NameQuery>) -> Result<Response, HtmlError> {
    let name = match parse_name(q.name.as_deref()) {
        Ok(name) => name,
        Err(e) => {
            let progress = app.with_store(|s| progress_for(s, None)).await?;
            let body = page::login_page(Some(&e.to_string()), &progress);
            return Ok((e.status(), Html(body)).into_response());
        }
    };
    let (state, progress, name) = app
        .with_store(move |s| {
            let (state, progress) = next_for(s, &name)?;
            Ok((state, progress, name))
        })
        .await?;
    let body = match &state {
        Some(state) => page::label_page(&name, state, &progress),
        None => page::done_page(&name, &progress),
    };
    Ok(Html(body).into_response())
}

async fn api_next(State(app): State<AppState>, Query(q): Query<NameQuery>) -> LabelResult<Json<NextJson>> {
    let name = parse_name(q.name.as_deref())?;
    let labeler = name.to_string();
    let (state, progress) = app.with_store(move |s| next_for(s, &name)).await?;
    let candidates = state
        .as_ref()
        .map(|st| {
            st.state
                .candidates
                .iter()
                .enumerate()
                .map(|(i, c)| CandidateJson {
                    index: i,
                    kind: c.kind,
                    q_value: c.q_value,
                    before: format!("/picture/{}/{i}/before", st.id),
                    after: format!("/picture/{}/{i}/after", st.id),
                    front: format!("/picture/{}/{i}/front", st.id),
                })
                .collect()
        })
        .unwrap_or_default();
    Ok(Json(NextJson { labeler, state: state.map(|s| s.id.0), candidates, progress }))
}

async fn api_submit(
    State(app): State<AppState>,
    Json(submit): Json<SubmitLabel>,
) -> LabelResult<(StatusCode, Json<Submitted>)> {
    let name = parse_name(Some(&submit.name))?;
    let (verdict, deciding_rule) = submit.verdict()?;
    let state = StateId(submit.state);
    let submitted = app
        .with_store(move |s| {
            let labeler = s.labeler(&name, LabelerKind::Human)?;
            let label_id = s.insert_label(&NewLabel {
                state,
                labeler: labeler.id,
                verdict,
                deciding_rule,
                duration_ms: submit.duration_ms,
            })?;
            let next_state = s.next_unlabelled(labeler.id)?.map(|id| id.0);
            Ok(Submitted { label_id, next_state, progress: progress_for(s, Some(&name))? })
        })
        .await?;
    Ok((StatusCode::CREATED, Json(submitted)))
}

async fn load_stats(app: &AppState) -> LabelResult<(Stats, u64)> {
    app.with_store(|s| Ok((s.stats()?, s.progress()?.states))).await
}

async fn stats_html(State(app): State<AppState>) -> Result<Html<String>, HtmlError> {
    let (stats, states) = load_stats(&app).await?;
    Ok(Html(stats_page(&stats, states)))
}

async fn stats_json(State(app): State<AppState>) -> LabelResult<Json<Stats>> {
    Ok(Json(load_stats(&app).await?.0))
}

async fn candidate_picture(
    State(app): State<AppState>,
    Path((state, candidate, kind)): Path<(String, String, String)>,
) -> LabelResult<Response> {
    let state = pictures::parse_state(&state)?;
    let picture = pictures::candidate_picture(&candidate, &kind)?;
    serve_picture(&app, StateId(state), picture).await
}

async fn heightmap_picture(
    State(app): State<AppState>,
    Path((state, kind)): Path<(String, String)>,
) -> LabelResult<Response> {
    let state = pictures::parse_state(&state)?;
    let picture = pictures::heightmap_picture(&kind)?;
    serve_picture(&app, StateId(state), picture).await
}

/// Reads a picture the store names (never a path from the request) and answers it as PNG.
async fn serve_picture(app: &AppState, state: StateId, picture: Picture) -> LabelResult<Response> {
    let path = app
        .with_store(move |s| {
            let path = s
                .picture_path(state, picture)?
                .ok_or_else(|| LabelError::NotFound(format!("state {state} has no such picture")))?;
            // Built from the state's integers under the root; checked anyway.
            if !path.starts_with(s.pictures_root()) {
                return Err(LabelError::NotFound(format!("state {state} has no such picture")));
            }
            Ok(path)
        })
        .await?;
    let bytes = blocking(move || match std::fs::read(&path) {
        Ok(bytes) => Ok(bytes),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let file = path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
            Err(LabelError::NotFound(format!("state {state} has no picture {file}")))
        }
        Err(source) => Err(LabelError::Io { path: path.display().to_string(), source }),
    })
    .await?;
    Ok(([(header::CONTENT_TYPE, "image/png"), (header::CACHE_CONTROL, "private, max-age=3600")], bytes).into_response())
}

async fn not_found() -> LabelError {
    LabelError::NotFound("no such page: see / for the labelling page and /stats for the statistics".into())
}
