//! The subcommands of the `sixthfinger` binary beside `serve`, one module each.

pub mod admin;
pub mod devices;
pub mod eval;
