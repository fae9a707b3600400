//! `hpsg-label`: the labelling page of HPSG stage 2a (paper section III-C.1-2). People
//! rank the four executed grasp candidates of each collected state by the six
//! guidelines; the labels go into the preference record ([`hpsg_prefs::PrefStore`]).
//!
//! * [`routes`]: the HTTP routes and handlers;
//! * [`page`]: the start page and the ranking page (HTML and its inline script);
//! * [`stats_page`]: the labeler statistics page;
//! * [`pictures`]: the picture routes' parameters, parsed from a fixed set;
//! * [`state`]: the shared store and the blocking pool it is used on;
//! * [`error`]: the error type and its mapping to HTTP responses;
//! * [`html`]: escaping and the shared page frame.
//!
//! Never a dependency of the deploy binary (`controller/`).

pub mod error;
pub mod html;
pub mod page;
pub mod pictures;
pub mod routes;
pub mod state;
pub mod stats_page;

pub use error::{LabelError, LabelResult};
pub use routes::router;
pub use state::AppState;

/// Serves the labelling page on `listener` until the process ends.
pub async fn serve(listener: tokio::net::TcpListener, state: AppState) -> std::io::Result<()> {
    axum::serve(listener, router(state)).await
}
