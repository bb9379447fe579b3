//! The `ridesweep` command line: clap definitions and dispatch only.
fn main() {}
