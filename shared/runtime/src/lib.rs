//! The one place that opens iceoryx2 nodes and services, waits, sends heartbeats, installs tracing
