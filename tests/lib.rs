//! Helpers shared by the end-to-end tests (locating binaries, temporary run directories).
