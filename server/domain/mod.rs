//! What the control thread, the store and the API all speak: the therapist's grasp settings, the
//! trial records and success rates. It imports only the units it is written in, so each side can use it
//! without importing the others.

pub mod rate;
pub mod settings;
pub mod trial;
