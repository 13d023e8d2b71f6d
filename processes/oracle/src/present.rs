//! What the person is shown, built from the [`HumanOracle`]'s state alone (pure: no I/O): the
//! web page's state ([`PageState`], sent to the browser as JSON) and the terminal's text
//! ([`query_text`]). Both show the same things: the two rollouts drawn ([`crate::draw`]), the
//! outcome numbers with which way each is better, why the query was asked, how many queries
//! wait, and how the run goes.

use prefhrl_ball::BallParams;
use prefhrl_config::{Config, Task};
use prefhrl_grasp::GraspParams;
use prefhrl_protocol::Query;
use serde::Serialize;

use crate::draw::{self, DrawError, Figure};
use crate::human::{HumanOracle, Recorded, Refusal, Rollout, outcome_dims};

/// The task constants the drawings need.
#[derive(Debug, Clone)]
pub struct Drawer {
    task: Task,
    ball: BallParams,
    grasp: GraspParams,
}

impl Drawer {
    pub fn new(config: &Config) -> Self {
        Drawer { task: config.run.task, ball: config.ball_params(), grasp: GraspParams::default() }
    }

    /// The figure of one rollout.
    pub fn figure(&self, r: &Rollout) -> Result<Figure, DrawError> {
        let omega = &r.executed_omega[..(r.omega_len as usize).min(r.executed_omega.len())];
        match self.task {
            Task::BallThrow => {
                let scene = draw::ball_scene(&self.ball, r.option, omega, r.view[0])?;
                Ok(draw::ball_figure(&self.ball, &scene))
            }
            Task::Grasp => Ok(draw::grasp_figure(&draw::grasp_scene(&self.grasp, r.option, omega, &r.view)?)),
        }
    }

    /// The name of option k.
    pub fn option_name(&self, k: u32) -> String {
        match self.task {
            Task::BallThrow => match k {
                0 => "left arm".into(),
                1 => "right arm".into(),
                k => format!("option {k}"),
            },
            Task::Grasp => prefhrl_grasp::GraspType::from_index(k as usize).map_or(format!("option {k}"), |t| format!("{} grasp", t.name())),
        }
    }

    /// What the grasp rollout handled (object name), for the caption.
    fn subject(&self, r: &Rollout) -> Option<String> {
        (self.task == Task::Grasp).then(|| {
            let id = r.view[prefhrl_protocol::GroundTruth::GRASP_VIEW.scene];
            prefhrl_grasp::object(id as u32).map(|o| o.name.to_string()).unwrap_or_default()
        })
    }
}

/// One outcome number of both rollouts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OutcomeRow {
    pub name: &'static str,
    pub a: f64,
    pub b: f64,
    /// "lower is better", …
    pub better: &'static str,
    /// "A", "B" or "=": which rollout is better on this number.
    pub winner: &'static str,
}

/// One side (A or B) of a query.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SideView {
    pub label: &'static str,
    pub episode: u64,
    pub caption: String,
    /// The drawing, or why there is none.
    pub svg: Option<String>,
    pub note: Option<String>,
}

/// The query on screen.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QueryView {
    pub query_id: u64,
    /// Its position among the run's queries (1-based).
    pub ordinal: usize,
    pub reason: String,
    pub bootstrap: bool,
    pub sides: [SideView; 2],
    pub rows: Vec<OutcomeRow>,
}

/// The page's state, polled by the browser.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PageState {
    /// Changes whenever anything shown changes.
    pub version: u64,
    pub task: &'static str,
    pub query: Option<QueryView>,
    /// Unanswered queries (the one shown included).
    pub unanswered: usize,
    pub max_pending: u32,
    /// More than `max_pending` unanswered: the robot waits for the person.
    pub robot_waiting: bool,
    pub episodes_done: u64,
    pub total_episodes: u64,
    pub queries_asked: usize,
    pub queries_answered: usize,
    /// Answered and not skipped: what the reward model learns from.
    pub preferences: usize,
    pub answered_here: u64,
    pub skipped_here: u64,
    /// The latest expected information gain, nats.
    pub latest_gain: Option<f64>,
    /// The outcome of the person's last answer (recorded, or refused and why).
    pub message: Option<String>,
    pub message_is_error: bool,
    /// The run is over (or the oracle detached): nothing more will be asked here.
    pub finished: bool,
}

/// The query view of `q`, with both rollouts drawn `width` pixels wide.
pub fn query_view(h: &HumanOracle, drawer: &Drawer, q: &Query, width: f64) -> QueryView {
    let side = |label: &'static str, episode: u64| {
        let (svg, note, caption) = match h.rollout(episode) {
            Some(r) => {
                let caption = match drawer.subject(r) {
                    Some(obj) => format!("{label}: episode {episode}, {} of the {obj}", drawer.option_name(r.option)),
                    None => format!("{label}: episode {episode}, {}", drawer.option_name(r.option)),
                };
                match drawer.figure(r) {
                    Ok(f) => (Some(draw::to_svg(&f, width, label)), None, caption),
                    Err(e) => (None, Some(format!("cannot draw this rollout: {e}")), caption),
                }
            }
            None => (None, Some("the rollout's record has not arrived (yet)".into()), format!("{label}: episode {episode}")),
        };
        SideView { label, episode, caption, svg, note }
    };
    let reason = h.reason(q);
    QueryView {
        query_id: q.query_id,
        ordinal: h.ordinal(q.query_id).unwrap_or(0),
        bootstrap: matches!(reason, crate::human::Reason::Bootstrap { .. }),
        reason: reason.describe(),
        sides: [side("A", q.first), side("B", q.second)],
        rows: outcome_rows(h.task(), q),
    }
}

/// The outcome numbers of a query with which way each is better.
pub fn outcome_rows(task: Task, q: &Query) -> Vec<OutcomeRow> {
    outcome_dims(task)
        .iter()
        .enumerate()
        .take(q.outcome_len as usize)
        .map(|(i, (name, better))| {
            let (a, b) = (q.first_outcome[i], q.second_outcome[i]);
            OutcomeRow {
                name,
                a,
                b,
                better: better.phrase(),
                winner: match better.first_is_better(a, b) {
                    Some(true) => "A",
                    Some(false) => "B",
                    None => "=",
                },
            }
        })
        .collect()
}

/// The page state (without a query view: [`PageState::query`] is filled by the caller, which
/// caches the drawings per query).
pub fn page_state(h: &HumanOracle, version: u64, query: Option<QueryView>, message: Option<(String, bool)>, finished: bool) -> PageState {
    let (done, total) = h.progress();
    let (here, skipped) = h.session_counts();
    let (message, message_is_error) = match message {
        Some((m, e)) => (Some(m), e),
        None => (None, false),
    };
    PageState {
        version,
        task: match h.task() {
            Task::BallThrow => "ball",
            Task::Grasp => "grasp",
        },
        query,
        unanswered: h.unanswered(),
        max_pending: h.max_pending(),
        robot_waiting: h.robot_waiting(),
        episodes_done: done,
        total_episodes: total,
        queries_asked: h.asked_count(),
        queries_answered: h.answered_count(),
        preferences: h.preferences(),
        answered_here: here,
        skipped_here: skipped,
        latest_gain: h.latest_gain().map(|g| g.1),
        message,
        message_is_error,
        finished,
    }
}

/// What to tell the person after an answer.
pub fn answer_message(query_id: u64, r: &Result<Recorded, Refusal>) -> (String, bool) {
    match r {
        Ok(rec) if rec.skipped => (format!("query {query_id}: skipped"), false),
        Ok(rec) => (format!("query {query_id}: episode {} better than episode {} — recorded", rec.winner, rec.loser), false),
        Err(e) => (e.to_string(), true),
    }
}

/// The terminal's view of a query: both rollouts as text drawings, the outcome numbers with
/// which way is better, why it was asked, and the progress line.
pub fn query_text(h: &HumanOracle, drawer: &Drawer, q: &Query, columns: usize) -> String {
    let v = query_view(h, drawer, q, 600.0);
    let mut s = String::new();
    let (done, total) = h.progress();
    s.push_str(&format!(
        "\n━━ Question {} of {} asked so far (query {}) — {}\n",
        v.ordinal,
        h.asked_count(),
        q.query_id,
        v.reason
    ));
    for (side, episode) in [("A", q.first), ("B", q.second)] {
        let caption = v.sides.iter().find(|x| x.label == side).map(|x| x.caption.clone()).unwrap_or_default();
        s.push_str(&format!("{caption}\n"));
        match h.rollout(episode).map(|r| drawer.figure(r)) {
            Some(Ok(fig)) => s.push_str(&draw::to_text(&fig, columns.clamp(40, 160))),
            Some(Err(e)) => s.push_str(&format!("  (cannot draw this rollout: {e})\n")),
            None => s.push_str("  (the rollout's record has not arrived yet)\n"),
        }
    }
    if h.task() == Task::BallThrow {
        s.push_str("  legend: = arm at release, . flight, X hit point, G goal, # ground, B the arm's base\n");
    } else {
        s.push_str("  legend: @ object, : where it lay, H palm, h fingers, ' approach\n");
    }
    let width = v.rows.iter().map(|r| r.name.chars().count()).max().unwrap_or(0);
    s.push_str(&format!("{:width$}   {:>10}   {:>10}   \n", "", "A", "B"));
    for r in &v.rows {
        let pad = width - r.name.chars().count();
        let mark = |side: &str| if r.winner == side { "◀" } else { " " };
        s.push_str(&format!(
            "{}{:pad$}   {:>10.3}{} {:>10.3}{}  ({}{})\n",
            r.name,
            "",
            r.a,
            mark("A"),
            r.b,
            mark("B"),
            r.better,
            if r.winner == "=" { "; equal" } else { "" }
        ));
    }
    s.push_str(&format!(
        "run: episode {done} of {total}; {} queries unanswered (the robot {} at more than {}); {} answers so far, {} preferences for the reward model{}\n",
        h.unanswered(),
        if h.robot_waiting() { "is waiting" } else { "waits" },
        h.max_pending(),
        h.answered_count(),
        h.preferences(),
        h.latest_gain().map(|g| format!(", latest criterion {:.3} nats", g.1)).unwrap_or_default()
    ));
    s.push_str("Which rollout is better? [a/b, s = skip, q = quit]: ");
    s
}
