// Placeholder created by the lead so the workspace manifest parses; the runtime engineer replaces it.
fn main() {}
