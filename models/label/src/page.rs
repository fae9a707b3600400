//! The labelling pages: the start page (enter a name), the page that shows one state's
//! four candidates to rank, and the page for a labeler with nothing left to label.
//!
//! The ranking page works from the keyboard: `1`-`4` in order of preference (the first
//! press is the most preferred), `Backspace` undoes the last press, `S` skips the state,
//! `Enter` submits once all four are ranked; `Shift`+`1`-`6` (or a click) marks the
//! guideline that decided. The ranking row below the candidates can also be reordered by
//! dragging; a drop sets the whole row as the ranking. The script measures the time from
//! showing the page to submitting, posts the label to `/api/labels` and loads the next
//! state. A click on a picture shows it enlarged (Esc closes). Plain HTML and a small
//! inline script: no build step.

use hpsg_prefs::{CANDIDATES, CandidateKind, LabelerName, Rule, StateRecord};
use serde::{Deserialize, Serialize};
use strum::IntoEnumIterator;

use crate::html::{escape, page, progress_bar};

/// Progress as the pages show it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProgressView {
    /// States in the database.
    pub states: u64,
    /// States with at least one label, by anyone (skips included).
    pub labelled: u64,
    /// States this labeler has labelled (skips included).
    pub mine: u64,
}

fn header(name: Option<&LabelerName>, progress: &ProgressView) -> String {
    let who = name.map_or_else(String::new, |n| {
        format!(
            "<span>Labeler: <span class=\"who\">{}</span> (<a href=\"/\">change</a>)</span>{}",
            escape(n.as_str()),
            progress_bar("You", progress.mine, progress.states)
        )
    });
    format!(
        "<header><h1>HPSG grasp preferences</h1>{who}{all}<a href=\"/stats\">Labeler statistics</a></header>",
        all = progress_bar("States with a label", progress.labelled, progress.states)
    )
}

/// The start page: a name field, with `error` shown above it when the last try failed.
pub fn login_page(error: Option<&str>, progress: &ProgressView) -> String {
    let error = error.map_or_else(String::new, |e| format!("<p class=\"error\" id=\"error\">{}</p>", escape(e)));
    let body = format!(
        "{header}<main class=\"narrow\"><h1>Label grasp preferences</h1>\
         <p>Each state shows the four grasp candidates the policy tried. Rank them by the six \
         guidelines, best first. Enter your name to get the next state you have not labelled.</p>\
         {error}<form method=\"get\" action=\"/label\">\
         <label>Name <input type=\"text\" name=\"name\" id=\"name\" autofocus required maxlength=\"{max}\" \
         pattern=\"[A-Za-z0-9][A-Za-z0-9_.\\-]*\" autocomplete=\"username\"></label> \
         <button class=\"primary\" type=\"submit\" id=\"start\">Start labelling</button></form>\
         <p class=\"help\">1 to {max} letters, digits, <code>_</code>, <code>-</code> or <code>.</code>, \
         starting with a letter or digit.</p></main>",
        header = header(None, progress),
        max = LabelerName::MAX_LEN
    );
    page("HPSG labelling", &body)
}

/// The page for a labeler who has labelled every state.
pub fn done_page(name: &LabelerName, progress: &ProgressView) -> String {
    let body = format!(
        "{header}<main class=\"narrow\" id=\"done\"><h1>All done</h1><p>You have labelled all {n} states. \
         Thank you! New states appear here as they are collected.</p>\
         <p><a href=\"/label?name={q}\">Check again</a> &middot; <a href=\"/stats\">Labeler statistics</a></p></main>",
        header = header(Some(name), progress),
        n = progress.states,
        q = escape(name.as_str())
    );
    page("HPSG labelling: done", &body)
}

/// The ranking page for `state`.
pub fn label_page(name: &LabelerName, state: &StateRecord, progress: &ProgressView) -> String {
    let id = state.id.0;
    let stored = &state.state;
    let mut cards = String::new();
    for (i, c) in stored.candidates.iter().enumerate() {
        let kind = match c.kind {
            CandidateKind::Argmax => "argmax",
            CandidateKind::Explore => "explore",
        };
        cards.push_str(&format!(
            "<section class=\"card\" id=\"card{i}\" data-candidate=\"{i}\">\
             <div class=\"top\"><span class=\"key\">{key}</span><span class=\"place\" id=\"place{i}\"></span>\
             <span class=\"facts\">{kind}<br>Q {q:.3}</span></div>\
             <figure><img src=\"/picture/{id}/{i}/before\" alt=\"candidate {key}: grasp on the heightmap\" \
             width=\"224\" height=\"224\"><figcaption>grasp</figcaption></figure>\
             <figure><img src=\"/picture/{id}/{i}/after\" alt=\"candidate {key}: after the attempt\" \
             width=\"224\" height=\"224\"><figcaption>after</figcaption></figure>\
             <figure><img class=\"strip\" src=\"/picture/{id}/{i}/front\" alt=\"candidate {key}: front view\">\
             <figcaption>front view</figcaption></figure></section>",
            key = i + 1,
            q = c.q_value
        ));
    }
    let mut rules = String::new();
    for r in Rule::iter() {
        rules.push_str(&format!(
            "<li data-rule=\"{n}\" id=\"rule{n}\" title=\"Shift+{n}: this guideline decided\">\
             <span class=\"n\">{n}.</span>{text}</li>",
            n = r.number(),
            text = escape(r.text())
        ));
    }
    let body = format!(
        "{header}<main id=\"labeler\" data-name=\"{name}\" data-state=\"{id}\" data-candidates=\"{CANDIDATES}\">\
         <p class=\"help\">State {id} &middot; collection {coll}, episode {ep}, step {step} &middot; \
         {objects} objects in the scene</p>\
         <div class=\"layout\"><div><div class=\"rankbar\"><span class=\"label\">Your ranking, best first:</span><ol id=\"order\"></ol>\
         <button id=\"undo\" type=\"button\">Undo <kbd>&#9003;</kbd></button>\
         <button id=\"skip\" type=\"button\">Skip <kbd>S</kbd></button>\
         <button id=\"submit\" class=\"primary\" type=\"button\" disabled>Submit <kbd>Enter</kbd></button>\
         <span id=\"status\" role=\"status\"></span></div>\
         <div class=\"cards\">{cards}</div>\
         <p class=\"help\">Press <kbd>1</kbd>&ndash;<kbd>4</kbd> in order of preference (first press = best), \
         <kbd>Backspace</kbd> to undo a press, <kbd>S</kbd> to skip, <kbd>Enter</kbd> to submit. \
         Or drag the chips in the ranking row into your order. Click a picture to enlarge it.</p></div>\
         <aside><h2>Guidelines, by priority</h2><ol id=\"rules\">{rules}</ol>\
         <p class=\"hint\">Optional: mark the guideline that decided with <kbd>Shift</kbd>+<kbd>1</kbd>&ndash;<kbd>6</kbd> \
         or a click. A skip counts as guideline 6 unless you mark another.</p></aside></div></main>\
         <div id=\"zoom\" hidden><img id=\"zoomimg\" alt=\"enlarged picture\"><p>Esc or a click closes</p></div>\
         <script>{SCRIPT}</script>",
        header = header(Some(name), progress),
        name = escape(name.as_str()),
        coll = stored.collection.0,
        ep = stored.episode,
        step = stored.step,
        objects = stored.objects_in_scene,
    );
    page(&format!("State {id} - HPSG labelling"), &body)
}

/// The ranking page's script (see the module docs).
const SCRIPT: &str = r#"
(() => {
  const main = document.getElementById('labeler');
  const NAME = main.dataset.name, STATE = Number(main.dataset.state), N = Number(main.dataset.candidates);
  const shownAt = performance.now();
  const statusEl = document.getElementById('status');
  const orderEl = document.getElementById('order');
  const submitBtn = document.getElementById('submit');
  const PLACES = ['1st', '2nd', '3rd', '4th'];
  let order = [];      // candidate indices, most preferred first
  let rule = null;     // the deciding guideline, 1-6, or null
  let busy = false;
  let dragged = null;

  function say(text, error) { statusEl.textContent = text; statusEl.className = error ? 'error' : ''; }

  function render() {
    for (let i = 0; i < N; i++) {
      const p = order.indexOf(i);
      document.getElementById('card' + i).classList.toggle('ranked', p >= 0);
      document.getElementById('place' + i).textContent = p >= 0 ? PLACES[p] : '';
    }
    const row = order.concat([...Array(N).keys()].filter(i => !order.includes(i)));
    orderEl.replaceChildren(...row.map((c, k) => {
      const li = document.createElement('li');
      li.className = 'chip' + (k < order.length ? ' ranked' : '');
      li.draggable = true;
      li.dataset.candidate = c;
      li.id = 'chip' + c;
      li.textContent = (k < order.length ? PLACES[k] + ': ' : '') + 'candidate ' + (c + 1);
      li.addEventListener('dragstart', e => { dragged = c; e.dataTransfer.setData('text/plain', String(c)); e.dataTransfer.effectAllowed = 'move'; });
      li.addEventListener('dragover', e => { e.preventDefault(); li.classList.add('over'); });
      li.addEventListener('dragleave', () => li.classList.remove('over'));
      li.addEventListener('drop', e => {
        e.preventDefault();
        const from = dragged !== null ? dragged : Number(e.dataTransfer.getData('text/plain'));
        dragged = null;
        if (!(from >= 0 && from < N) || from === c) { render(); return; }
        const full = row.filter(x => x !== from);
        full.splice(full.indexOf(c) + (row.indexOf(from) < row.indexOf(c) ? 1 : 0), 0, from);
        order = full;
        render();
      });
      return li;
    }));
    submitBtn.disabled = busy || order.length !== N;
    for (const li of document.querySelectorAll('#rules li')) li.classList.toggle('chosen', Number(li.dataset.rule) === rule);
    if (!busy) say(order.length === N ? 'Ready: press Enter to submit.' : (N - order.length) + ' left to rank.');
  }

  function toggleRule(n) { rule = rule === n ? null : n; render(); }

  async function submit(skip) {
    if (busy || (!skip && order.length !== N)) return;
    busy = true;
    const body = {
      name: NAME, state: STATE, skip: skip, order: skip ? null : order,
      deciding_rule: rule !== null ? rule : (skip ? 6 : null),
      duration_ms: Math.round(performance.now() - shownAt),
    };
    render();
    say(skip ? 'Skipping...' : 'Submitting...');
    try {
      const r = await fetch('/api/labels', { method: 'POST', headers: { 'content-type': 'application/json' }, body: JSON.stringify(body) });
      if (r.ok) { location.replace('/label?name=' + encodeURIComponent(NAME)); return; }
      const text = await r.text();
      if (r.status === 409) { say(text + ' Loading the next state...', true); setTimeout(() => location.replace('/label?name=' + encodeURIComponent(NAME)), 1500); return; }
      busy = false; render(); say('Not saved: ' + text, true);
    } catch (e) {
      busy = false; render(); say('Not saved (is the server running?): ' + e, true);
    }
  }

  const zoom = document.getElementById('zoom'), zoomImg = document.getElementById('zoomimg');
  for (const img of document.querySelectorAll('figure img')) img.addEventListener('click', () => { zoomImg.src = img.src; zoom.hidden = false; });
  zoom.addEventListener('click', () => { zoom.hidden = true; });

  document.addEventListener('keydown', e => {
    if (!zoom.hidden && e.key === 'Escape') { zoom.hidden = true; e.preventDefault(); return; }
    if (busy || e.ctrlKey || e.altKey || e.metaKey) return;
    const digit = /^Digit([1-9])$/.exec(e.code);
    if (e.shiftKey && digit && Number(digit[1]) <= 6) { toggleRule(Number(digit[1])); e.preventDefault(); return; }
    if (!e.shiftKey && e.key >= '1' && e.key <= String(N) && e.key.length === 1) {
      const c = Number(e.key) - 1;
      if (!order.includes(c)) order.push(c);
      render(); e.preventDefault();
    } else if (e.key === 'Backspace') {
      order.pop(); render(); e.preventDefault();
    } else if (e.key === 's' || e.key === 'S') {
      e.preventDefault(); submit(true);
    } else if (e.key === 'Enter') {
      e.preventDefault(); submit(false);
    }
  });
  document.getElementById('undo').addEventListener('click', () => { if (!busy) { order.pop(); render(); } });
  document.getElementById('skip').addEventListener('click', () => submit(true));
  submitBtn.addEventListener('click', () => submit(false));
  for (const li of document.querySelectorAll('#rules li')) li.addEventListener('click', () => { if (!busy) toggleRule(Number(li.dataset.rule)); });
  render();
  main.dataset.ready = '1';
})();
"#;
