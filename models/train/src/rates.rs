//! The paper's three rates (grasp success, completion, collision) of a controller
//! evaluation with their 95 % intervals, and the cells the tables print them in
//! (`crate::table1`, `crate::table2`).

use serde::{Deserialize, Serialize};

use crate::eval::ControllerEval;

/// The 95 % Wilson score interval of `k` successes in `n` trials, percent.
pub fn wilson_95(k: u64, n: u64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 100.0);
    }
    let (z, n_f) = (1.959_963_984_540_054_f64, n as f64);
    let p = k as f64 / n_f;
    let denom = 1.0 + z * z / n_f;
    let centre = (p + z * z / (2.0 * n_f)) / denom;
    let half = z * (p * (1.0 - p) / n_f + z * z / (4.0 * n_f * n_f)).sqrt() / denom;
    (100.0 * (centre - half).max(0.0), 100.0 * (centre + half).min(1.0))
}

/// 95 % Wilson intervals of an evaluation's rates, percent: success and collision over
/// attempts, completion over episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RateIntervals {
    pub success_ci: (f64, f64),
    pub completion_ci: (f64, f64),
    pub collision_ci: (f64, f64),
}

impl RateIntervals {
    /// The intervals of `e` (its rates are counts over its attempts or episodes).
    pub fn of(e: &ControllerEval) -> Self {
        let count = |rate: f64, n: u64| (rate * n as f64).round() as u64;
        Self {
            success_ci: wilson_95(count(e.grasp_success_rate, e.attempts), e.attempts),
            completion_ci: wilson_95(count(e.completion_rate, e.episodes), e.episodes),
            collision_ci: wilson_95(count(e.collision_rate, e.attempts), e.attempts),
        }
    }
}

/// The paper's figures of one row: (grasp success %, completion %, collision %).
pub type PaperRates = (f64, f64, f64);

/// The Markdown header of the metric columns (after the row's own label columns).
pub const MD_METRIC_HEADER: &str = "grasp success % | (95 % CI) | paper | completion % | (95 % CI) | paper | collision % | (95 % CI) | paper | attempts |";
/// Their alignment row.
pub const MD_METRIC_ALIGN: &str = "---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|";
/// The HTML header cells of the metric columns.
pub const HTML_METRIC_HEADER: &str = "<th>grasp success %</th><th>paper</th><th>completion %</th><th>paper</th><th>collision %</th><th>paper</th><th>attempts</th>";
/// The tables' style sheet.
pub const HTML_STYLE: &str = "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:4px 8px;text-align:right}td:first-child,th:first-child{text-align:left}.ci{color:#777;font-size:85%}";

/// (value, interval, paper) of success, completion and collision, formatted.
fn cells(e: &ControllerEval, ci: &RateIntervals, paper: PaperRates) -> [(String, String, f64); 3] {
    let pct = |v: f64| format!("{:.2}", 100.0 * v);
    let interval = |c: (f64, f64)| format!("{:.1}–{:.1}", c.0, c.1);
    [
        (pct(e.grasp_success_rate), interval(ci.success_ci), paper.0),
        (pct(e.completion_rate), interval(ci.completion_ci), paper.1),
        (pct(e.collision_rate), interval(ci.collision_ci), paper.2),
    ]
}

/// The metric cells of a Markdown row (from the first metric on, ending the row).
pub fn md_metric_cells(e: &ControllerEval, ci: &RateIntervals, paper: PaperRates) -> String {
    let mut md = String::new();
    for (value, interval, paper) in cells(e, ci, paper) {
        md.push_str(&format!(" {value} | {interval} | {paper:.2} |"));
    }
    md.push_str(&format!(" {} |\n", e.attempts));
    md
}

/// The metric cells of an HTML row (from the first metric on, ending the row).
pub fn html_metric_cells(e: &ControllerEval, ci: &RateIntervals, paper: PaperRates) -> String {
    let mut html = String::new();
    for (value, interval, paper) in cells(e, ci, paper) {
        html.push_str(&format!("<td>{value} <span class=ci>({interval})</span></td><td>{paper:.2}</td>"));
    }
    html.push_str(&format!("<td>{}</td></tr>", e.attempts));
    html
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_matches_a_textbook_value() {
        // Newcombe (1998), Table I, example 81/263: the Wilson score interval 0.2553–0.3662.
        let (lo, hi) = wilson_95(81, 263);
        assert!((lo - 25.53).abs() < 0.01 && (hi - 36.62).abs() < 0.01, "{lo} {hi}");
        assert_eq!(wilson_95(0, 0), (0.0, 100.0));
        let (lo, hi) = wilson_95(10, 10);
        assert!(hi > 99.999 && hi <= 100.0 && (lo - 72.25).abs() < 0.01, "{lo} {hi}");
    }
}
