//! Run configuration: TOML schema, defaults, validation with file, line and field
