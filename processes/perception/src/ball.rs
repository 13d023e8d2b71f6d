//! Ball throwing: the global and local contexts coincide (paper Sec. IV-A), so each option gets
//! the one candidate s = s̃ with d_ICP = 0.

use prefhrl_config::Config;
use prefhrl_protocol::*;

/// The perception state machine of the ball-throwing task.
pub struct BallPerception {
    n_options: u32,
    done: u64,
}

impl BallPerception {
    pub fn new(config: &Config, _run_id: u64) -> anyhow::Result<Self> {
        Ok(BallPerception { n_options: config.dims().options, done: 0 })
    }
}

impl StateMachine for BallPerception {
    fn process(&self) -> ProcessId {
        ProcessId::Perception
    }

    fn subscriptions(&self) -> &'static [Topic] {
        &[Topic::Scene]
    }

    fn handle<O: Outbox>(&mut self, input: Input<'_>, out: &mut O) {
        let Input::Scene(scene) = input else { return };
        let e = scene.header.episode;
        let s = scene.global_context[0];
        let n_options = self.n_options;
        out.publish::<Candidates>(e, |m| {
            m.set_forced(scene.forced());
            m.n = n_options;
            for k in 0..n_options as usize {
                m.items[k].option = k as u32;
                m.items[k].context_len = 1;
                m.items[k].context[0] = s;
                m.items[k].d_icp = 0.0;
            }
        });
        self.done = e + 1;
    }

    fn last_episode(&self) -> u64 {
        self.done
    }
}
