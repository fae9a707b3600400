//! `report.html`: one self-contained page (inline CSS and SVG, no scripts) with the
//! metrics, the safety counters, latency, every episode and every attempt.

use super::*;

// ---------------------------------------------------------------------------------------
// HTML

/// Text escaped for HTML element content and quoted attribute values.
pub struct Esc<'a>(&'a str);

impl fmt::Display for Esc<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut rest = self.0;
        while let Some(i) = rest.find(['&', '<', '>', '"', '\'']) {
            f.write_str(&rest[..i])?;
            f.write_str(match rest.as_bytes()[i] {
                b'&' => "&amp;",
                b'<' => "&lt;",
                b'>' => "&gt;",
                b'"' => "&quot;",
                _ => "&#39;",
            })?;
            rest = &rest[i + 1..];
        }
        f.write_str(rest)
    }
}

/// `s` escaped for HTML text and (quoted) attribute values (`& < > " '`), as a value to
/// format (`write!(h, "<td>{}</td>", html_escape(msg))`) or `.to_string()`.
pub fn html_escape(s: &str) -> Esc<'_> {
    Esc(s)
}

/// A relative file path as a URL path: every byte outside `A-Z a-z 0-9 - . _ ~ /` is
/// percent-encoded (so `a b#1.png` stays a file name and `x:y.png` is not a URL scheme).
/// Backslashes become `/`.
pub(super) fn url_path(path: &str) -> String {
    let mut out = String::with_capacity(path.len());
    for b in path.bytes() {
        match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'.' | b'_' | b'~' | b'/' => out.push(b as char),
            b'\\' => out.push('/'),
            _ => {
                let _ = write!(out, "%{b:02X}");
            }
        }
    }
    out
}

/// A number of milliseconds for a label: three significant digits or so.
pub(super) fn fmt_ms(v: f64) -> String {
    if !v.is_finite() {
        "–".to_string()
    } else if v.abs() < 1.0 {
        format!("{v:.3}")
    } else if v.abs() < 10.0 {
        format!("{v:.2}")
    } else if v.abs() < 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.0}")
    }
}

pub(super) fn fmt_f(v: f64, decimals: usize) -> String {
    if v.is_finite() { format!("{v:.decimals$}") } else { "–".to_string() }
}

pub(super) fn yes_no(v: bool) -> &'static str {
    if v { "yes" } else { "no" }
}

pub(super) const CSS: &str = "\
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:2em auto;max-width:1200px;\
padding:0 1em;color:#222;line-height:1.4}
h1{margin-bottom:.2em}h2{margin-top:1.8em;border-bottom:1px solid #ddd;padding-bottom:.2em}
.meta{color:#555;margin-top:0}.note{color:#666;font-size:.9em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
th,td{border:1px solid #ddd;padding:.25em .55em;text-align:right;vertical-align:top}
th{background:#f3f4f6;text-align:center}td.l,th.l{text-align:left}
tbody tr:nth-child(even){background:#fafafa}
table.metrics td,table.metrics th{font-size:1.05em;padding:.4em .9em}
.ok{color:#1a7f37}.bad{color:#c62828;font-weight:600}.muted{color:#888}
td.disagree{background:#fff3cd}
.fault{font-family:ui-monospace,monospace;color:#c62828}
small.msg{color:#555;display:block;max-width:28em;text-align:left;white-space:pre-wrap}
img.thumb{width:96px;height:auto;border:1px solid #ccc;display:block}
svg{display:block;margin:.6em 0;max-width:100%;height:auto}
svg text{font-family:system-ui,sans-serif;font-size:12px;fill:#333}
.legend span{display:inline-block;width:.9em;height:.9em;margin:0 .3em 0 1em;vertical-align:middle}
footer{margin-top:3em;color:#888;font-size:.85em}
";

/// Bar colours: p50, p99, max.
pub(super) const BAR_COLOURS: [&str; 3] = ["#4e79a7", "#f28e2b", "#e15759"];

pub(super) fn render_html(
    report: &RunReport,
    s: &RunSummary,
    picture_exists: &dyn Fn(&str) -> bool,
) -> Result<String, fmt::Error> {
    let mut h = String::with_capacity(16 * 1024 + report.attempts.len() * 600);
    let title = html_escape(&report.title);
    writeln!(h, "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">")?;
    writeln!(h, "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">")?;
    writeln!(h, "<title>{title}</title>\n<style>\n{CSS}</style>\n</head>\n<body>")?;
    writeln!(h, "<header>\n<h1>{title}</h1>")?;
    // Header facts; empty ones are left out.
    let mut meta = Vec::new();
    for (label, value) in [
        ("model", &report.model),
        ("cell", &report.cell),
        ("scene", &report.scene),
        ("devices", &report.devices),
        ("started", &report.started_utc),
    ] {
        if !value.is_empty() {
            meta.push(format!("{label} <b>{}</b>", html_escape(value)));
        }
    }
    if report.wall_s.is_finite() {
        meta.push(format!("wall time {} s", fmt_f(report.wall_s, 1)));
    }
    writeln!(h, "<p class=\"meta\">{}</p>\n</header>", meta.join(" · "))?;
    metrics_section(&mut h, s)?;
    safety_section(&mut h, report)?;
    latency_section(&mut h, report)?;
    if let Some(info) = report.merge {
        shards_section(&mut h, info)?;
    }
    episodes_section(&mut h, report.episodes)?;
    attempts_section(&mut h, report.attempts, picture_exists)?;
    writeln!(
        h,
        "<footer>Written by {GENERATOR}. Machine-readable: <a href=\"{JSON_FILE}\">{JSON_FILE}</a> \
         (format {REPORT_FORMAT} v{REPORT_VERSION}).</footer>\n</body>\n</html>"
    )?;
    Ok(h)
}

pub(super) fn metrics_section(h: &mut String, s: &RunSummary) -> fmt::Result {
    writeln!(h, "<section id=\"metrics\">\n<h2>Metrics</h2>\n<table class=\"metrics\">")?;
    writeln!(
        h,
        "<thead><tr><th class=\"l\">outcome from</th><th>grasp success rate</th><th>completion rate</th>\
         <th>collision rate</th><th>episodes</th><th>attempts</th></tr></thead>\n<tbody>"
    )?;
    if s.ground_truth {
        writeln!(
            h,
            "<tr><td class=\"l\">ground truth (simulator)</td><td><b>{}</b></td><td><b>{}</b></td><td><b>{}</b></td>\
             <td>{}</td><td>{}</td></tr>",
            html_escape(&pct_of(s.grasp_success_rate, s.successes, s.attempts)),
            html_escape(&pct_of(s.completion_rate, s.completed_episodes, s.episodes)),
            html_escape(&pct_of(s.collision_rate, s.collisions, s.attempts)),
            s.episodes,
            s.attempts
        )?;
    } else {
        writeln!(
            h,
            "<tr><td class=\"l\">ground truth</td><td class=\"muted\">n/a</td><td class=\"muted\">n/a</td>\
             <td class=\"muted\">n/a</td><td>{}</td><td>{}</td></tr>",
            s.episodes, s.attempts
        )?;
    }
    writeln!(
        h,
        "<tr><td class=\"l\">device view (object flag)</td><td>{}</td><td class=\"muted\">n/a</td>\
         <td class=\"muted\">n/a</td><td>{}</td><td>{}</td></tr>\n</tbody>\n</table>",
        html_escape(&pct_of(s.device_success_rate, Some(s.device_successes), s.attempts)),
        s.episodes,
        s.attempts
    )?;
    writeln!(h, "<table>\n<tbody>")?;
    let row = |h: &mut String, k: &str, v: &str| {
        writeln!(h, "<tr><th class=\"l\">{}</th><td class=\"l\">{}</td></tr>", html_escape(k), html_escape(v))
    };
    let mean = s.mean_attempts_per_episode.map_or("n/a".to_string(), |m| fmt_f(m, 2));
    row(h, "mean attempts per episode", &mean)?;
    row(h, "attempts without motion", &s.attempts_without_motion.to_string())?;
    if s.ground_truth {
        row(h, "grasp success rate, mean of episodes", &pct(s.grasp_success_rate_episode_mean))?;
        row(h, "collision rate, mean of episodes", &pct(s.collision_rate_episode_mean))?;
        let d = s.device_truth_disagreements.map_or("n/a".to_string(), |d| d.to_string());
        row(h, "device verdict ≠ ground truth", &d)?;
        row(
            h,
            "cleared rate (workspace empty, pushed-out objects included)",
            &pct_of(s.cleared_rate, s.cleared_episodes, s.episodes),
        )?;
    }
    row(h, "gripper closes that timed out", &s.gripper_close_timeouts.to_string())?;
    row(
        h,
        "attempts run with a fallback candidate (selected action unplannable)",
        &format!("{} ({} candidates refused)", s.fallback_attempts, s.refused_candidates),
    )?;
    let or_none = |m: &BTreeMap<&'static str, usize>| if m.is_empty() { "none".to_string() } else { counts_text(m) };
    row(h, "episode ends", &or_none(&s.episode_ends))?;
    row(h, "faults on attempts", &or_none(&s.faults))?;
    row(h, "faults that stopped the run", &or_none(&s.stop_faults))?;
    writeln!(h, "</tbody>\n</table>")?;
    writeln!(
        h,
        "<p class=\"note\">Grasp success rate = successful grasps / attempts; completion rate = episodes in which \
         every object was grasped successfully / episodes (the paper's definition; the cleared rate also counts \
         objects pushed out of the workspace); collision rate = attempts with a collision during the descent / \
         attempts (pooled over the run). Every record except <code>no_action</code> is an attempt; \
         <code>unplannable</code> ones are failed attempts with no motion. The three metrics come from the \
         simulator's ground truth and are n/a without it; the device view uses the gripper's object flag.</p>\n\
         </section>"
    )
}

pub(super) fn safety_section(h: &mut String, r: &RunReport) -> fmt::Result {
    writeln!(h, "<section id=\"safety\">\n<h2>Safety and frames</h2>")?;
    let class = if r.envelope_refusals == 0 { "ok" } else { "bad" };
    writeln!(
        h,
        "<p>Envelope refusals: <span class=\"{class}\">{}</span> of {} commands checked (should be 0: the \
         planner must never produce a pose outside the envelope).</p>",
        r.envelope_refusals, r.commands_checked
    )?;
    writeln!(h, "<p>Frames accepted: {}.", r.frames_accepted)?;
    let kinds = &r.frames_rejected;
    writeln!(h, " Rejected: {}.</p>", kinds.values().sum::<u64>())?;
    if !kinds.is_empty() {
        writeln!(h, "<table>\n<thead><tr><th class=\"l\">rejected, by kind</th><th>frames</th></tr></thead>\n<tbody>")?;
        for (kind, &count) in kinds {
            let class = if count > 0 { " class=\"bad\"" } else { "" };
            writeln!(h, "<tr><td class=\"l\">{}</td><td{class}>{count}</td></tr>", html_escape(kind))?;
        }
        writeln!(h, "</tbody>\n</table>")?;
    }
    writeln!(h, "</section>")
}

pub(super) fn latency_section(h: &mut String, r: &RunReport) -> fmt::Result {
    writeln!(h, "<section id=\"latency\">\n<h2>Latency</h2>")?;
    if r.stages.is_empty() {
        writeln!(h, "<p class=\"note\">No stage latencies recorded.</p>")?;
    } else {
        writeln!(
            h,
            "<table>\n<thead><tr><th class=\"l\">stage</th><th>samples</th><th>p50 ms</th><th>p99 ms</th>\
             <th>max ms</th><th>mean ms</th><th>budget misses</th></tr></thead>\n<tbody>"
        )?;
        for st in r.stages {
            let class = if st.budget_misses > 0 { " class=\"bad\"" } else { "" };
            writeln!(
                h,
                "<tr><td class=\"l\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td{class}>{}</td></tr>",
                html_escape(st.stage.name()),
                st.count,
                fmt_ms(st.p50_ms),
                fmt_ms(st.p99_ms),
                fmt_ms(st.max_ms),
                fmt_ms(st.mean_ms),
                st.budget_misses
            )?;
        }
        writeln!(h, "</tbody>\n</table>")?;
        stage_bar_chart(h, r.stages)?;
    }
    frame_to_grasp_plot(h, r.attempts, r.stages)?;
    writeln!(h, "</section>")
}

pub(super) fn episodes_section(h: &mut String, episodes: &[EpisodeRecord]) -> fmt::Result {
    writeln!(h, "<section id=\"episodes\">\n<h2>Episodes</h2>")?;
    if episodes.is_empty() {
        return writeln!(h, "<p class=\"note\">No episodes.</p>\n</section>");
    }
    writeln!(
        h,
        "<table>\n<thead><tr><th>episode</th><th>seed</th><th>objects at start</th><th class=\"l\">end</th>\
         <th>attempts</th><th>successes</th><th>collisions</th><th class=\"l\">stop fault</th></tr></thead>\n<tbody>"
    )?;
    for e in episodes {
        let end_class = match e.end {
            EpisodeEnd::Cleared => " ok",
            EpisodeEnd::Stopped => " bad",
            EpisodeEnd::Interrupted => " bad",
            _ => "",
        };
        let objects = e.objects_at_start.map_or("–".to_string(), |n| n.to_string());
        let stop = e.stop_fault.map_or(String::new(), |f| format!("<span class=\"fault\">{}</span>", f.name()));
        writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{objects}</td><td class=\"l{end_class}\">{}</td><td>{}</td><td>{}</td>\
             <td>{}</td><td class=\"l\">{stop}</td></tr>",
            e.episode,
            e.seed,
            e.end.name(),
            e.attempts,
            e.successes,
            e.collisions
        )?;
    }
    writeln!(
        h,
        "</tbody>\n</table>\n<p class=\"note\">Successes and collisions per episode as the supervisor counted \
         them (ground truth where known, else the device view).</p>\n</section>"
    )
}

pub(super) fn attempts_section(
    h: &mut String,
    attempts: &[AttemptRecord],
    picture_exists: &dyn Fn(&str) -> bool,
) -> fmt::Result {
    writeln!(h, "<section id=\"attempts\">\n<h2>Attempts</h2>")?;
    if attempts.is_empty() {
        return writeln!(h, "<p class=\"note\">No attempts.</p>\n</section>");
    }
    writeln!(
        h,
        "<table>\n<thead><tr><th>ep</th><th>att</th><th>rot</th><th>row</th><th>col</th><th>Q</th>\
         <th class=\"l\">selection</th><th>x m</th><th>y m</th><th>z m</th><th>yaw °</th><th>device success</th>\
         <th>truth success</th><th>truth collision</th><th>objects left</th><th class=\"l\">fault</th>\
         <th>wall s</th><th>picture</th></tr></thead>\n<tbody>"
    )?;
    for a in attempts {
        let counted = is_attempt(a);
        let row_class = if counted { "" } else { " class=\"muted\"" };
        write!(h, "<tr{row_class}><td>{}</td><td>{}</td>", a.episode, a.attempt)?;
        match a.action {
            Some([rot, row, col, q]) => write!(
                h,
                "<td>{}</td><td>{}</td><td>{}</td><td>{}</td>",
                fmt_f(rot, 0),
                fmt_f(row, 0),
                fmt_f(col, 0),
                fmt_f(q, 3)
            )?,
            None => write!(h, "<td colspan=\"4\" class=\"muted\">–</td>")?,
        }
        write!(h, "<td class=\"l\">{}</td>", html_escape(a.selection.map_or("", crate::cell::GraspSelection::name)))?;
        match &a.command {
            Some(c) => write!(
                h,
                "<td>{}</td><td>{}</td><td>{}</td><td>{}</td>",
                fmt_f(c.x, 3),
                fmt_f(c.y, 3),
                fmt_f(c.z, 3),
                fmt_f(c.yaw.to_degrees(), 1)
            )?,
            None => write!(h, "<td colspan=\"4\" class=\"muted\">no motion</td>")?,
        }
        let disagree = a.truth.as_ref().is_some_and(|t| t.success != a.device_success);
        let dev_class = match (disagree, a.device_success) {
            (true, _) => "disagree",
            (false, true) => "ok",
            (false, false) => "",
        };
        write!(h, "<td class=\"{dev_class}\">{}</td>", yes_no(a.device_success))?;
        match &a.truth {
            Some(t) => write!(
                h,
                "<td class=\"{}\">{}</td><td class=\"{}\">{}</td><td>{}</td>",
                if t.success { "ok" } else { "" },
                yes_no(t.success),
                if t.collision { "bad" } else { "" },
                yes_no(t.collision),
                t.objects_remaining
            )?,
            None => write!(h, "<td class=\"muted\">–</td><td class=\"muted\">–</td><td class=\"muted\">–</td>")?,
        }
        write!(h, "<td class=\"l\">")?;
        if let Some(f) = a.fault {
            write!(h, "<span class=\"fault\">{}</span>", f.name())?;
            if !counted {
                write!(h, " (not an attempt)")?;
            }
        }
        if let Some(msg) = a.fault_message.as_deref().filter(|m| !m.is_empty()) {
            write!(h, "<small class=\"msg\">{}</small>", html_escape(msg))?;
        }
        write!(h, "</td><td>{}</td><td>", fmt_f(a.wall_s, 2))?;
        if let Some(p) = a.picture.as_deref().filter(|p| !p.is_empty()) {
            if picture_exists(p) {
                let url = url_path(p);
                write!(
                    h,
                    "<a href=\"{}\"><img class=\"thumb\" src=\"{}\" alt=\"episode {} attempt {}\" loading=\"lazy\"></a>",
                    html_escape(&url),
                    html_escape(&url),
                    a.episode,
                    a.attempt
                )?;
            } else {
                write!(h, "<span class=\"muted\" title=\"{}\">missing</span>", html_escape(p))?;
            }
        }
        writeln!(h, "</td></tr>")?;
    }
    writeln!(
        h,
        "</tbody>\n</table>\n<p class=\"note\">Action: rotation bin (22.5° steps), heightmap row and column, and Q. \
         Command: TCP target in the base frame (m) and gripper yaw. Highlighted: the device verdict differs from \
         the ground truth.</p>\n</section>"
    )
}

/// A merged report's shards: seeds, tries (a retried shard shows why), node.
fn shards_section(h: &mut String, info: &MergeInfo) -> fmt::Result {
    writeln!(h, "<section>\n<h2>Shards</h2>")?;
    writeln!(
        h,
        "<p>Merged from {} shards ({} retried tries in all; only each shard's final try is counted). Stage \
         latencies: {}.</p>",
        info.shards.len(),
        info.retries(),
        html_escape(&info.stage_percentiles)
    )?;
    writeln!(
        h,
        "<table>\n<thead><tr><th class=\"l\">shard</th><th class=\"l\">seeds</th><th>attempts</th><th>wall s</th>\
         <th>tries</th><th class=\"l\">node</th><th class=\"l\">earlier failures</th></tr></thead>\n<tbody>"
    )?;
    for s in &info.shards {
        let seeds = match (s.seeds.first(), s.seeds.last()) {
            (Some(a), Some(b)) if a != b => format!("{a}..{b} ({})", s.seeds.len()),
            (Some(a), _) => a.to_string(),
            _ => "none".into(),
        };
        let class = if s.log.tries > 1 { " class=\"bad\"" } else { "" };
        writeln!(
            h,
            "<tr><td class=\"l\">{}</td><td class=\"l\">{}</td><td>{}</td><td>{}</td><td{class}>{}</td>\
             <td class=\"l\">{}</td><td class=\"l\">{}</td></tr>",
            html_escape(&s.report),
            html_escape(&seeds),
            s.attempts,
            fmt_f(s.wall_s, 1),
            s.log.tries,
            html_escape(s.log.node.as_deref().unwrap_or("")),
            html_escape(&s.log.failures.join("; "))
        )?;
    }
    writeln!(h, "</tbody>\n</table>\n</section>")
}
