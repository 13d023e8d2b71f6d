//! Tracing: `RUST_LOG` (EnvFilter, default `info`) to stderr, plus one JSON-lines trace file
//! per process in the run directory (`trace/<process>.jsonl`).

use std::path::Path;
use std::sync::Mutex;
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::format::FmtSpan;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

/// Installs the global subscriber. `run_dir` None: stderr only. Safe to call twice (the second
/// call is a no-op).
pub fn init(process: &str, run_dir: Option<&Path>) {
    let filter = || EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let stderr = tracing_subscriber::fmt::layer().with_writer(std::io::stderr).with_target(false).with_filter_boxed(filter());
    let file = run_dir.and_then(|d| {
        let dir = d.join("trace");
        std::fs::create_dir_all(&dir).ok()?;
        let f = std::fs::OpenOptions::new().create(true).append(true).open(dir.join(format!("{process}.jsonl"))).ok()?;
        Some(
            tracing_subscriber::fmt::layer()
                .json()
                .with_span_events(FmtSpan::CLOSE)
                .with_current_span(true)
                .with_writer(Mutex::new(f))
                .with_filter_boxed(filter()),
        )
    });
    let _ = tracing_subscriber::registry().with(stderr).with(file).try_init();
    // iceoryx2's own logger: warnings and errors only unless IOX2_LOG_LEVEL says otherwise.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
}

trait BoxedFilter<S> {
    fn with_filter_boxed(self, f: EnvFilter) -> Box<dyn tracing_subscriber::Layer<S> + Send + Sync>;
}

impl<S, L> BoxedFilter<S> for L
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
    L: tracing_subscriber::Layer<S> + Send + Sync + 'static,
{
    fn with_filter_boxed(self, f: EnvFilter) -> Box<dyn tracing_subscriber::Layer<S> + Send + Sync> {
        Box::new(self.with_filter(f))
    }
}
