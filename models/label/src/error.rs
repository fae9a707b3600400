//! The server's one error type, and the one place where errors become HTTP responses.
//!
//! [`LabelError::status`] maps every error to its status code; [`LabelError`] answers as
//! plain text (what the page's script shows) and [`HtmlError`] as a small HTML page for
//! the routes a person opens in the browser. Internal errors are logged to stderr and
//! answered with their message: the server is bound to 127.0.0.1 for the labelers of one
//! cell, so there is no one to hide a database path from.

use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use hpsg_prefs::PrefError;

use crate::html;

/// Everything a request can fail with.
#[derive(Debug, thiserror::Error)]
pub enum LabelError {
    #[error(transparent)]
    Pref(#[from] PrefError),
    #[error("{0}")]
    BadRequest(String),
    #[error("{0}")]
    NotFound(String),
    #[error("the database lock is poisoned by an earlier failure; restart hpsg-label")]
    Poisoned,
    #[error("a database task failed: {0}")]
    Task(String),
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}

pub type LabelResult<T> = Result<T, LabelError>;

impl LabelError {
    /// The status code of every error (the only such mapping).
    pub fn status(&self) -> StatusCode {
        match self {
            LabelError::BadRequest(_) => StatusCode::BAD_REQUEST,
            LabelError::NotFound(_) => StatusCode::NOT_FOUND,
            LabelError::Pref(e) => match e {
                PrefError::InvalidLabelerName(_) | PrefError::InvalidRanking(_) => StatusCode::BAD_REQUEST,
                PrefError::NoState(_) => StatusCode::NOT_FOUND,
                PrefError::AlreadyLabelled { .. } | PrefError::LabelerKindMismatch { .. } => StatusCode::CONFLICT,
                _ => StatusCode::INTERNAL_SERVER_ERROR,
            },
            LabelError::Poisoned | LabelError::Task(_) | LabelError::Io { .. } => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    fn logged_status(&self) -> StatusCode {
        let status = self.status();
        if status.is_server_error() {
            eprintln!("hpsg-label: {self}");
        }
        status
    }
}

impl IntoResponse for LabelError {
    fn into_response(self) -> Response {
        let status = self.logged_status();
        (status, [(header::CONTENT_TYPE, "text/plain; charset=utf-8")], self.to_string()).into_response()
    }
}

/// A [`LabelError`] answered as an HTML page with a way back to the start page.
#[derive(Debug)]
pub struct HtmlError(pub LabelError);

impl From<LabelError> for HtmlError {
    fn from(e: LabelError) -> Self {
        HtmlError(e)
    }
}

impl From<PrefError> for HtmlError {
    fn from(e: PrefError) -> Self {
        HtmlError(e.into())
    }
}

impl IntoResponse for HtmlError {
    fn into_response(self) -> Response {
        let status = self.0.logged_status();
        let body = html::error_page(status, &self.0.to_string());
        (status, [(header::CONTENT_TYPE, "text/html; charset=utf-8")], body).into_response()
    }
}
