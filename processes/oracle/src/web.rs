//! The web face of the human oracle: `oracle web --run RUN_DIR --token T` serves one page on 127.0.0.1.
//!
//! * [`WebOracle`] is the state machine the runtime runs: the pure [`HumanOracle`] plus the
//!   page's state ([`PageState`], rebuilt when something shown changes and handed to the server
//!   as JSON) and the answers the server forwards ([`WebCommand`], taken in `on_tick`, each
//!   replied to with what was recorded or why it was refused).
//! * [`serve`] runs the HTTP server (axum on a one-thread tokio runtime, on its own thread). It
//!   listens on loopback only, and every request must carry the run's attach token (`?token=…`,
//!   the token `supervisor start` printed and `oracle web` was given, in the URL it prints on
//!   start): without it the answer is 403 Forbidden, whatever the path.
//!
//! Routes: `GET /` the page, `GET /state` the page state (JSON), `POST /answer` with
//! `{"query_id": N, "answer": "a" | "b" | "s"}`: 200 and the message when recorded, 409 and the
//! reason when refused (a query already answered, e.g. from a second tab, or never asked).

use std::net::{Ipv4Addr, SocketAddr, TcpListener};
use std::sync::mpsc::{Receiver, Sender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Router;
use axum::extract::{Json, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use prefhrl_protocol::*;
use serde::Deserialize;

use crate::human::{Answer, HumanOracle};
use crate::present::{Drawer, PageState, QueryView, answer_message, page_state, query_view};

/// Width of each rollout's drawing on the page, px.
pub const DRAWING_WIDTH: f64 = 620.0;

/// An answer from the page, with where to send the result.
pub struct WebCommand {
    pub query_id: u64,
    pub answer: Answer,
    pub reply: tokio::sync::oneshot::Sender<(bool, String)>,
}

/// What the server and the machine share: the page state as JSON.
#[derive(Default)]
pub struct Shared {
    state_json: Mutex<String>,
}

impl Shared {
    pub fn state_json(&self) -> String {
        self.state_json.lock().map(|s| s.clone()).unwrap_or_default()
    }
}

pub struct WebOracle {
    inner: HumanOracle,
    drawer: Drawer,
    commands: Receiver<WebCommand>,
    shared: Arc<Shared>,
    version: u64,
    /// The drawn query, keyed by (query id, whether each side's rollout was known).
    cached: Option<((u64, bool, bool), QueryView)>,
    message: Option<(String, bool)>,
    shown: Option<PageState>,
}

impl WebOracle {
    pub fn new(inner: HumanOracle, drawer: Drawer, commands: Receiver<WebCommand>, shared: Arc<Shared>) -> Self {
        let mut w = WebOracle { inner, drawer, commands, shared, version: 0, cached: None, message: None, shown: None };
        w.refresh();
        w
    }

    pub fn inner(&self) -> &HumanOracle {
        &self.inner
    }

    /// The page state now (what `GET /state` returns).
    pub fn state(&self) -> Option<&PageState> {
        self.shown.as_ref()
    }

    /// Takes one answer from the page: publishes it or refuses it; returns (recorded, message).
    pub fn take_answer<O: Outbox>(&mut self, query_id: u64, answer: Answer, out: &mut O) -> (bool, String) {
        let r = self.inner.answer(query_id, answer, out);
        let (m, err) = answer_message(query_id, &r);
        self.message = Some((m.clone(), err));
        self.refresh();
        (!err, m)
    }

    /// Rebuilds the page state if anything shown changed.
    fn refresh(&mut self) {
        let query = self.inner.current().copied().map(|q| {
            let key = (q.query_id, self.inner.rollout(q.first).is_some(), self.inner.rollout(q.second).is_some());
            match &self.cached {
                Some((k, v)) if *k == key => v.clone(),
                _ => {
                    let v = query_view(&self.inner, &self.drawer, &q, DRAWING_WIDTH);
                    self.cached = Some((key, v.clone()));
                    v
                }
            }
        });
        let (done, total) = self.inner.progress();
        let finished = done >= total && self.inner.unanswered() == 0;
        let mut next = page_state(&self.inner, self.version, query, self.message.clone(), finished);
        if self.shown.as_ref() == Some(&next) {
            return;
        }
        self.version += 1;
        next.version = self.version;
        if let Ok(json) = serde_json::to_string(&next)
            && let Ok(mut s) = self.shared.state_json.lock()
        {
            *s = json;
        }
        self.shown = Some(next);
    }
}

impl StateMachine for WebOracle {
    fn process(&self) -> ProcessId {
        ProcessId::Oracle
    }

    fn subscriptions(&self) -> &'static [Topic] {
        self.inner.subscriptions()
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        self.inner.handle(input, out);
        self.refresh();
    }

    fn on_tick<O: Outbox>(&mut self, out: &mut O) {
        self.inner.on_tick(out);
        loop {
            match self.commands.try_recv() {
                Ok(cmd) => {
                    let r = self.take_answer(cmd.query_id, cmd.answer, out);
                    let _ = cmd.reply.send(r);
                }
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => break,
            }
        }
        self.refresh();
    }

    fn last_episode(&self) -> u64 {
        self.inner.last_episode()
    }
}

/// Binds 127.0.0.1:`port` (0: a free port chosen by the kernel).
pub fn bind_loopback(port: u16) -> std::io::Result<TcpListener> {
    let l = TcpListener::bind(SocketAddr::from((Ipv4Addr::LOCALHOST, port)))?;
    l.set_nonblocking(true)?;
    Ok(l)
}

#[derive(Clone)]
struct AppState {
    token: Arc<String>,
    shared: Arc<Shared>,
    commands: Sender<WebCommand>,
}

#[derive(Deserialize)]
struct AnswerBody {
    query_id: u64,
    answer: String,
}

/// Whether the request's query string carries `token=<token>` (compared in constant time).
pub fn has_token(query: Option<&str>, token: &str) -> bool {
    let Some(q) = query else { return false };
    q.split('&').filter_map(|kv| kv.strip_prefix("token=")).any(|t| {
        t.len() == token.len() && t.bytes().zip(token.bytes()).fold(0u8, |acc, (a, b)| acc | (a ^ b)) == 0
    })
}

async fn require_token(State(app): State<AppState>, req: Request, next: Next) -> Response {
    if has_token(req.uri().query(), &app.token) {
        next.run(req).await
    } else {
        (StatusCode::FORBIDDEN, "403 Forbidden: this page needs the run's token (the URL `oracle web` printed)\n").into_response()
    }
}

async fn page() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8"), (header::CACHE_CONTROL, "no-store")], PAGE)
}

async fn state(State(app): State<AppState>) -> Response {
    let json = app.shared.state_json();
    let code = if json.is_empty() { StatusCode::SERVICE_UNAVAILABLE } else { StatusCode::OK };
    (code, [(header::CONTENT_TYPE, "application/json"), (header::CACHE_CONTROL, "no-store")], json).into_response()
}

async fn answer(State(app): State<AppState>, Json(body): Json<AnswerBody>) -> Response {
    let a = match body.answer.as_str() {
        "a" => Answer::First,
        "b" => Answer::Second,
        "s" => Answer::Skip,
        other => {
            let msg = format!("answer must be \"a\", \"b\" or \"s\", not {other:?}");
            return (StatusCode::BAD_REQUEST, Json(serde_json::json!({"recorded": false, "message": msg}))).into_response();
        }
    };
    let (tx, rx) = tokio::sync::oneshot::channel();
    if app.commands.send(WebCommand { query_id: body.query_id, answer: a, reply: tx }).is_err() {
        let msg = "the oracle has stopped; the answer was not recorded";
        return (StatusCode::SERVICE_UNAVAILABLE, Json(serde_json::json!({"recorded": false, "message": msg}))).into_response();
    }
    match tokio::time::timeout(Duration::from_secs(20), rx).await {
        Ok(Ok((recorded, message))) => {
            let code = if recorded { StatusCode::OK } else { StatusCode::CONFLICT };
            (code, Json(serde_json::json!({"recorded": recorded, "message": message}))).into_response()
        }
        Ok(Err(_)) => {
            let msg = "the oracle stopped before it took the answer (the run is over, or it detached); the answer was not recorded";
            (StatusCode::SERVICE_UNAVAILABLE, Json(serde_json::json!({"recorded": false, "message": msg}))).into_response()
        }
        Err(_) => {
            let msg = "the oracle did not take the answer in time; reload and look whether it was recorded";
            (StatusCode::SERVICE_UNAVAILABLE, Json(serde_json::json!({"recorded": false, "message": msg}))).into_response()
        }
    }
}

/// The router: every route behind the token check (also the fallback: an unknown path without
/// the token is 403, with it 404).
pub fn router(token: String, shared: Arc<Shared>, commands: Sender<WebCommand>) -> Router {
    let app = AppState { token: Arc::new(token), shared, commands };
    Router::new()
        .route("/", get(page))
        .route("/state", get(state))
        .route("/answer", post(answer))
        .fallback(|| async { (StatusCode::NOT_FOUND, "404 Not Found\n") })
        .layer(middleware::from_fn_with_state(app.clone(), require_token))
        .with_state(app)
}

/// Serves `router` on `listener` from a new thread (a one-thread tokio runtime).
pub fn serve(listener: TcpListener, router: Router) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_io().enable_time().build()?;
    let handle = std::thread::Builder::new().name("web".into()).spawn(move || {
        rt.block_on(async move {
            match tokio::net::TcpListener::from_std(listener) {
                Ok(l) => {
                    if let Err(e) = axum::serve(l, router).await {
                        tracing::error!("web server: {e}");
                    }
                }
                Err(e) => tracing::error!("web server: {e}"),
            }
        });
    })?;
    Ok(handle)
}

/// The page: polls `/state`, draws the query, sends answers (keys A / B / S or the buttons).
pub const PAGE: &str = r##"<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>prefhrl — which rollout is better?</title>
<style>
 body { font-family: system-ui, sans-serif; margin: 16px 20px; color: #222; background: #fff; }
 h1 { font-size: 20px; margin: 0 0 4px 0; }
 #status { color: #444; margin-bottom: 10px; font-size: 14px; }
 #status b { color: #000; }
 #reason { font-size: 14px; color: #555; margin: 4px 0 10px 0; }
 .bootstrap { background: #fff4d6; padding: 2px 6px; border-radius: 4px; }
 #sides { display: flex; gap: 18px; align-items: flex-start; }
 .side { border: 2px solid #ccd; border-radius: 8px; padding: 8px; background: #fbfcfe; }
 .side h2 { font-size: 16px; margin: 0 0 6px 0; }
 table { border-collapse: collapse; margin-top: 12px; font-size: 14px; }
 td, th { padding: 4px 12px; border-bottom: 1px solid #e3e3e8; text-align: right; }
 td:first-child, th:first-child { text-align: left; }
 td.win { background: #dff5e3; font-weight: bold; }
 td.dir { color: #666; text-align: left; }
 #buttons { margin: 14px 0 6px 0; display: flex; gap: 12px; }
 button { font-size: 16px; padding: 8px 18px; border-radius: 6px; border: 1px solid #889; background: #eef2fa; cursor: pointer; }
 button:disabled { opacity: 0.4; cursor: default; }
 kbd { border: 1px solid #999; border-radius: 3px; padding: 0 4px; font-size: 13px; background: #f6f6f6; }
 #message { min-height: 20px; font-size: 14px; margin: 6px 0; }
 #message.error { color: #b00020; font-weight: bold; }
 #message.ok { color: #186a2a; }
 #idle { font-size: 16px; color: #555; margin: 30px 0; }
 .note { color: #a33; font-size: 13px; }
</style></head>
<body>
<h1>Which rollout is better?</h1>
<div id="status">connecting…</div>
<div id="query" data-query-id="">
 <div id="reason"></div>
 <div id="sides"></div>
 <table id="outcomes"></table>
 <div id="buttons">
  <button id="answer-a" disabled>A is better <kbd>A</kbd></button>
  <button id="answer-b" disabled>B is better <kbd>B</kbd></button>
  <button id="answer-s" disabled>Skip (no preference) <kbd>S</kbd></button>
 </div>
</div>
<div id="idle" hidden></div>
<div id="message"></div>
<script>
const token = new URLSearchParams(location.search).get('token') || '';
let shownVersion = -1, shownQuery = null, busy = false;
const $ = id => document.getElementById(id);
function esc(s) { return String(s).replace(/[&<>"]/g, c => ({'&':'&amp;','<':'&lt;','>':'&gt;','"':'&quot;'}[c])); }
function fmt(x) { return Number(x).toFixed(3); }
function render(s) {
  const q = s.query;
  const pend = s.robot_waiting ? `<b>the robot is waiting for you</b> (it runs on while at most ${s.max_pending} are unanswered)`
                               : `the robot runs on while at most ${s.max_pending} are unanswered`;
  $('status').innerHTML = `run: episode <b>${s.episodes_done}</b> of ${s.total_episodes} · ` +
    `<b id="waiting">${s.unanswered}</b> ${s.unanswered == 1 ? 'query waits' : 'queries wait'} (${pend}) · ` +
    `reward model: <b>${s.preferences}</b> preferences from ${s.queries_answered} answers of ${s.queries_asked} queries` +
    (s.latest_gain != null ? `, latest criterion ${fmt(s.latest_gain)} nats` : '') +
    ` · this session: ${s.answered_here} answered, ${s.skipped_here} skipped`;
  if (s.message) { $('message').textContent = s.message; $('message').className = s.message_is_error ? 'error' : 'ok'; }
  if (!q) {
    $('query').hidden = true; $('idle').hidden = false;
    $('idle').textContent = s.finished ? 'All rollouts are done and every query is answered: the run is finishing. Thank you!'
                                       : 'No query waiting; the robot keeps rolling out. The next query appears here by itself.';
    $('query').dataset.queryId = ''; shownQuery = null;
    for (const k of ['a','b','s']) $('answer-' + k).disabled = true;
    return;
  }
  $('query').hidden = false; $('idle').hidden = true;
  if (shownQuery !== JSON.stringify([q.query_id, q.sides.map(x => x.svg != null)])) {
    shownQuery = JSON.stringify([q.query_id, q.sides.map(x => x.svg != null)]);
    $('query').dataset.queryId = q.query_id;
    $('reason').innerHTML = `Question ${q.ordinal} (query ${q.query_id}) — ` + (q.bootstrap ? `<span class="bootstrap">${esc(q.reason)}</span>` : esc(q.reason));
    $('sides').innerHTML = q.sides.map(x => `<div class="side" id="side-${x.label.toLowerCase()}"><h2>${esc(x.caption)}</h2>` +
       (x.svg ? x.svg : '') + (x.note ? `<div class="note">${esc(x.note)}</div>` : '') + '</div>').join('');
    $('outcomes').innerHTML = '<tr><th>outcome</th><th>A</th><th>B</th><th style="text-align:left">which way is better</th></tr>' +
       q.rows.map(r => `<tr><td>${esc(r.name)}</td><td class="${r.winner == 'A' ? 'win' : ''}">${fmt(r.a)}</td>` +
         `<td class="${r.winner == 'B' ? 'win' : ''}">${fmt(r.b)}</td><td class="dir">${esc(r.better)}</td></tr>`).join('');
  }
  for (const k of ['a','b','s']) $('answer-' + k).disabled = busy;
}
async function poll() {
  try {
    const r = await fetch('/state?token=' + encodeURIComponent(token), {cache: 'no-store'});
    if (!r.ok) throw new Error('HTTP ' + r.status);
    const s = await r.json();
    if (s.version !== shownVersion) { shownVersion = s.version; render(s); }
  } catch (e) {
    $('status').textContent = 'The oracle has stopped (the run is over, or it was detached): ' + e.message;
    for (const k of ['a','b','s']) $('answer-' + k).disabled = true;
  }
}
async function answer(a) {
  const id = $('query').dataset.queryId;
  if (busy || id === '') return;
  busy = true; for (const k of ['a','b','s']) $('answer-' + k).disabled = true;
  try {
    const r = await fetch('/answer?token=' + encodeURIComponent(token), {method: 'POST', headers: {'Content-Type': 'application/json'},
      body: JSON.stringify({query_id: Number(id), answer: a})});
    const j = await r.json();
    $('message').textContent = j.message; $('message').className = j.recorded ? 'ok' : 'error';
  } catch (e) {
    $('message').textContent = 'the answer could not be sent: ' + e.message; $('message').className = 'error';
  }
  busy = false; shownVersion = -1; await poll();
}
for (const k of ['a','b','s']) $('answer-' + k).addEventListener('click', () => answer(k));
document.addEventListener('keydown', e => {
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  const k = e.key.toLowerCase();
  if (k === 'a' || k === 'b' || k === 's') { e.preventDefault(); answer(k); }
});
poll(); setInterval(poll, 400);
</script>
</body></html>
"##;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::human::tests_support::query;
    use prefhrl_config::Config;

    fn ground_truth(e: u64) -> GroundTruth {
        let mut g = *GroundTruth::boxed_zeroed();
        g.header.episode = e;
        g.option = (e % 2) as u32;
        g.omega_len = 6;
        g.executed_omega[..6].copy_from_slice(&[1.2, -0.5, -0.4, 2.0, 1.0, 1.0]);
        g.view[0] = 3.0;
        g
    }

    #[test]
    fn the_page_state_follows_queries_answers_and_refusals() {
        let (_tx, rx) = std::sync::mpsc::channel();
        let shared = Arc::new(Shared::default());
        let config = Config::default();
        let mut w = WebOracle::new(HumanOracle::new(&config, 0).unwrap(), Drawer::new(&config), rx, shared.clone());
        let mut out = SentLog::default();
        assert!(w.state().unwrap().query.is_none());
        for e in 0..3 {
            w.handle(Input::GroundTruth(&ground_truth(e)), &mut out);
        }
        w.handle(Input::Query(&query(2, 2, 1)), &mut out);
        let s = w.state().unwrap().clone();
        let q = s.query.as_ref().expect("a query on the page");
        assert_eq!((q.query_id, s.unanswered, s.episodes_done), (2, 1, 3));
        assert!(q.sides.iter().all(|x| x.svg.as_ref().is_some_and(|svg| svg.contains("-hit"))), "both rollouts drawn");
        assert_eq!(q.rows[0].winner, "A", "1.25 m from the goal beats 4.0 m");
        let json: serde_json::Value = serde_json::from_str(&shared.state_json()).unwrap();
        assert_eq!(json["query"]["query_id"], 2);
        assert_eq!(json["version"].as_u64(), Some(s.version));
        // Answer it, then answer it again (a second tab): refused with a message.
        assert_eq!(w.take_answer(2, Answer::Second, &mut out).0, true);
        let (ok, msg) = w.take_answer(2, Answer::First, &mut out);
        assert!(!ok && msg.contains("already answered"), "{msg}");
        let s = w.state().unwrap();
        assert!(s.query.is_none() && s.message_is_error && s.answered_here == 1);
        assert_eq!(out.of::<Preference>().count(), 1);
    }

    #[test]
    fn tokens() {
        assert!(has_token(Some("token=abc"), "abc"));
        assert!(has_token(Some("x=1&token=abc"), "abc"));
        assert!(!has_token(Some("token=abd"), "abc"));
        assert!(!has_token(Some("token=ab"), "abc"));
        assert!(!has_token(None, "abc"));
    }
}
