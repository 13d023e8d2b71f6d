//! The restart budget of one process: at most `max` restarts within any window of `window`
//! (e.g. 5 in a minute), not `max` per run — a long run with a few kills now and then never
//! spends it, a process that crashes in a loop does at once. The backoff before a restart
//! doubles with the restarts inside the window: `backoff · 2^recent`.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

#[derive(Debug, Clone)]
pub struct RestartBudget {
    max: u32,
    window: Duration,
    /// Times of the restarts inside the window, oldest first.
    recent: VecDeque<Instant>,
    /// Restarts over the whole run (for `status`).
    total: u32,
}

impl RestartBudget {
    pub fn new(max: u32, window: Duration) -> Self {
        RestartBudget { max, window, recent: VecDeque::new(), total: 0 }
    }

    fn forget_old(&mut self, now: Instant) {
        while let Some(&t) = self.recent.front() {
            if now.duration_since(t) >= self.window {
                self.recent.pop_front();
            } else {
                break;
            }
        }
    }

    /// Whether another restart may happen at `now`.
    pub fn allows(&mut self, now: Instant) -> bool {
        self.forget_old(now);
        (self.recent.len() as u32) < self.max
    }

    /// The delay before the next restart: `backoff · 2^(restarts inside the window)`.
    pub fn delay(&mut self, now: Instant, backoff: Duration) -> Duration {
        self.forget_old(now);
        backoff.saturating_mul(1u32 << (self.recent.len() as u32).min(16))
    }

    /// Counts a restart at `now`.
    pub fn record(&mut self, now: Instant) {
        self.forget_old(now);
        self.recent.push_back(now);
        self.total += 1;
    }

    /// Restarts inside the window ending at `now`.
    pub fn in_window(&mut self, now: Instant) -> u32 {
        self.forget_old(now);
        self.recent.len() as u32
    }

    /// Restarts over the whole run.
    pub fn total(&self) -> u32 {
        self.total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_budget_is_per_window_not_per_run() {
        let t0 = Instant::now();
        let mut b = RestartBudget::new(3, Duration::from_secs(60));
        for i in 0..3 {
            assert!(b.allows(t0 + Duration::from_secs(i)));
            b.record(t0 + Duration::from_secs(i));
        }
        assert!(!b.allows(t0 + Duration::from_secs(10)), "a fourth restart within the minute is refused");
        // A minute after the first restart one slot is free again, and so on: 20 restarts
        // spread over 20 minutes never spend the budget.
        assert!(b.allows(t0 + Duration::from_secs(60)));
        let mut b = RestartBudget::new(3, Duration::from_secs(60));
        for i in 0..20 {
            let t = t0 + Duration::from_secs(60 * i);
            assert!(b.allows(t), "restart {i}");
            b.record(t);
        }
        assert_eq!(b.total(), 20);
    }

    #[test]
    fn the_backoff_doubles_with_the_restarts_inside_the_window() {
        let t0 = Instant::now();
        let base = Duration::from_millis(100);
        let mut b = RestartBudget::new(5, Duration::from_secs(60));
        assert_eq!(b.delay(t0, base), base);
        b.record(t0);
        b.record(t0 + Duration::from_secs(1));
        assert_eq!(b.delay(t0 + Duration::from_secs(2), base), 4 * base);
        assert_eq!(b.delay(t0 + Duration::from_millis(60_500), base), 2 * base, "the first restart left the window");
        assert_eq!(b.delay(t0 + Duration::from_secs(120), base), base);
    }
}
