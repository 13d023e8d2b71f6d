//! The record side of a run: what the supervisor (or the in-process runner) makes of the
//! messages of a run for the person who reads the run directory afterwards.
//!
//! - [`recorder`]: [`Recorder`] takes every message of a run and writes `episodes.csv`,
//!   `queries.csv` and `summary.json` (true reward, fraction of the reward ceiling, correct
//!   option per episode; checkpoints per 50 rollouts).
//! - [`report`]: learning curves over a group of runs (mean ± std), rendered to SVG.
//!
//! It needs only the messages (protocol), the configuration and the task crates' pure parts
//! (the ball's reward ceiling): no simulator, no ICP, no GP, no IPC.

pub mod recorder;
pub mod report;

pub use recorder::{Recorder, ScoreSplit, Summary};
