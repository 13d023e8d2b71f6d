//! The supervisor: starts, watches, restarts and stops the pipeline; journal; reports
