//! HPSG stage 2a's data side (paper section III-C.1-2): the preference record, the
//! guideline oracle, labeler agreement, and the pairs the reward model trains on.
//!
//! * [`record`]: the parsed types (a state with its four executed candidates, rankings,
//!   labels, labeler names, the six guidelines);
//! * [`store`]: the SQLite database (WAL, versioned schema in [`schema`]) and the
//!   pictures folder beside it ([`pictures`]);
//! * [`oracle`]: the six rules applied to the simulator's ground truth, with optional
//!   noise;
//! * [`agreement`]: pairwise agreement and Kendall's tau-b between two labelers;
//! * [`export`]: the C(4,2) pairs, their mirror images, and the state-level 9:1 split;
//! * [`sample`]: a small self-contained copy of some states, for tests and examples;
//! * [`merge`]: databases (e.g. collection shards) imported into one, by state key.
//!
//! Collection (which needs the twin) lives in `hpsg-train collect`; the labelling page in
//! `hpsg-label`. Neither this crate nor they are linked into the deploy binary.

pub mod agreement;
pub mod error;
pub mod export;
pub mod merge;
pub mod oracle;
pub mod oracle_pass;
pub mod pictures;
pub mod record;
pub mod sample;
pub mod schema;
pub mod stats;
pub mod store;

pub use error::{PrefError, PrefResult};
pub use record::*;
pub use store::PrefStore;
