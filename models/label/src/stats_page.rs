//! The stats page: per labeler the number of labels, the median time per label and how
//! often each guideline decided; per pair of labelers (people and oracles) the pairwise
//! agreement and Kendall's tau-b over the states both ranked. The numbers come from
//! [`hpsg_prefs::stats`]; this file only lays them out.

use std::fmt::Write;

use hpsg_prefs::stats::Stats;
use hpsg_prefs::{LabelerKind, LabelerName, Rule};
use strum::IntoEnumIterator;

use crate::html::{decimal, escape, page, percent, seconds};

/// The whole stats page.
pub fn stats_page(stats: &Stats, states: u64) -> String {
    let mut body = String::from(
        "<header><h1>HPSG grasp preferences: labeler statistics</h1><a href=\"/\">Label</a>\
         <a href=\"/api/stats\">JSON</a></header><main id=\"stats\">",
    );
    let _ = write!(body, "<p>{states} states in the database.</p>");
    body.push_str(&labelers_table(stats));
    body.push_str(&agreement_table(stats));
    body.push_str("</main>");
    page("Labeler statistics - HPSG labelling", &body)
}

fn kind_name(kind: LabelerKind) -> &'static str {
    match kind {
        LabelerKind::Human => "person",
        LabelerKind::Oracle => "oracle",
    }
}

fn labelers_table(stats: &Stats) -> String {
    let mut s = String::from(
        "<h2>Labelers</h2><table id=\"labelers\"><thead><tr><th class=\"name\">labeler</th><th class=\"name\">kind</th>\
         <th>labels</th><th>ranked</th><th>skipped</th><th>median time</th>",
    );
    for r in Rule::iter() {
        let _ = write!(s, "<th title=\"{}\">rule {}</th>", escape(r.text()), r.number());
    }
    s.push_str("<th>no rule given</th></tr></thead><tbody>");
    for l in &stats.labelers {
        let _ = write!(
            s,
            "<tr><td class=\"name\">{}</td><td class=\"name\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td>",
            escape(l.name.as_str()),
            kind_name(l.kind),
            l.labels,
            l.ranked,
            l.skipped,
            seconds(l.median_ms)
        );
        for r in &l.rules {
            let _ = write!(s, "<td>{}</td>", r.count);
        }
        let _ = write!(s, "<td>{}</td></tr>", l.no_rule);
    }
    if stats.labelers.is_empty() {
        s.push_str("<tr><td class=\"name\" colspan=\"13\">No labelers yet.</td></tr>");
    }
    s.push_str("</tbody></table>");
    s
}

fn agreement_table(stats: &Stats) -> String {
    let mut s = String::from(
        "<h2>Agreement over the states both ranked</h2>\
         <p class=\"help\">Pairwise agreement: of the candidate pairs both labelers ordered, the share they ordered \
         alike. Kendall's tau-b: -1 (reversed) to 1 (identical), ties counted. Skips are left out.</p>\
         <table id=\"agreement\"><thead><tr><th class=\"name\">labeler</th><th class=\"name\">with</th>\
         <th class=\"name\">pair of</th><th>shared states</th><th>pairs decided by both</th>\
         <th>pairwise agreement</th><th>Kendall tau-b</th></tr></thead><tbody>",
    );
    let kind_of = |name: &LabelerName| stats.labelers.iter().find(|l| &l.name == name).map(|l| l.kind);
    for p in &stats.agreement {
        let kinds = [kind_of(&p.a), kind_of(&p.b)];
        let with = if kinds.contains(&Some(LabelerKind::Oracle)) {
            if kinds.contains(&Some(LabelerKind::Human)) { "person and oracle" } else { "oracles" }
        } else {
            "people"
        };
        let _ = write!(
            s,
            "<tr><td class=\"name\">{}</td><td class=\"name\">{}</td><td class=\"name\">{with}</td><td>{}</td><td>{}</td>\
             <td>{}</td><td>{}</td></tr>",
            escape(p.a.as_str()),
            escape(p.b.as_str()),
            p.counts.states,
            p.counts.concordant + p.counts.discordant,
            percent(p.pairwise_agreement),
            decimal(p.kendall_tau_b)
        );
    }
    if stats.agreement.is_empty() {
        s.push_str("<tr><td class=\"name\" colspan=\"7\">Agreement needs two labelers.</td></tr>");
    }
    s.push_str("</tbody></table>");
    s
}
