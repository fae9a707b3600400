//! One pass of the guideline oracle over a store: every state the oracle labeler has not
//! labelled yet gets its label, one committed row at a time (a killed pass resumes).

use std::collections::BTreeMap;

use serde::Serialize;

use crate::error::PrefResult;
use crate::oracle::{OracleConfig, OracleNoise, noisy_label};
use crate::record::{LabelerKind, LabelerName, NewLabel, Rule, Verdict};
use crate::store::PrefStore;

/// What a pass did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct OraclePass {
    pub labelled: u64,
    pub ranked: u64,
    pub skipped: u64,
    /// Labels of this pass by deciding rule.
    pub by_rule: BTreeMap<Rule, u64>,
}

/// Labels every state `name` has not labelled, with `noise` if given.
pub fn label_unlabelled(
    store: &mut PrefStore,
    name: &LabelerName,
    cfg: &OracleConfig,
    noise: Option<&OracleNoise>,
) -> PrefResult<OraclePass> {
    let labeler = store.labeler(name, LabelerKind::Oracle)?;
    let mut pass = OraclePass::default();
    while let Some(id) = store.next_unlabelled(labeler.id)? {
        let state = store.state(id)?;
        let l = noisy_label(&state.state.candidates, cfg, noise, id);
        store.insert_label(&NewLabel {
            state: id,
            labeler: labeler.id,
            verdict: l.verdict,
            deciding_rule: Some(l.deciding_rule),
            duration_ms: 0,
        })?;
        pass.labelled += 1;
        match l.verdict {
            Verdict::Ranked(_) => pass.ranked += 1,
            Verdict::Skip => pass.skipped += 1,
        }
        *pass.by_rule.entry(l.deciding_rule).or_default() += 1;
    }
    Ok(pass)
}
