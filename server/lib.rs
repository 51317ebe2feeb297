//! sixthfinger: the control software of a wearable soft robotic extra finger. A control thread
//! owns the tactile sensor and the servo, detects touch and slip, and raises the grip on slip;
//! an axum server streams its state to a browser dashboard and keeps every trial in SQLite.
//!
//! Data flows one way: `sensor → perception → control → servo`; `api` and `store` observe and
//! command through the control thread's channels. The modules import one way, in the layers of
//! `tests/layers.rs`; see `docs/architecture.md`.

#[cfg(test)]
mod alloc_count;
pub mod api;
pub mod app;
pub mod auth;
pub mod clock;
pub mod closed_loop;
pub mod config;
pub mod control;
pub mod domain;
pub mod eval;
pub mod http;
pub mod os;
pub mod perception;
pub mod private_files;
pub mod provenance;
pub mod sensor;
pub mod servo;
pub mod sim;
pub mod store;
pub mod supervisor;
pub mod trigger;
pub mod units;
pub mod validate;
