//! The control lease: at most one caller moves the finger at a time. A therapist's first
//! control action takes a free lease; another therapist must take it over explicitly, and the
//! holder's page shows that it happened. The lease lives in memory: a restart frees it, as it
//! ends every grasp.

use super::{Credential, Principal};
use crate::units::unix_ms_now;
use serde::Serialize;
use std::sync::{Arc, Mutex};

#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Holder {
    #[serde(skip)]
    pub credential: Credential,
    /// The holder as the audit log names them (`alice`, `token:ward-script`).
    pub name: String,
    pub role: super::Role,
    pub since_ms: i64,
}

/// How a caller came to hold the lease.
#[derive(Debug, PartialEq, Eq)]
pub enum Taken {
    AlreadyTheirs,
    Free,
    /// From this holder, who loses it.
    TookOver(Holder),
}

#[derive(Clone, Default)]
pub struct Lease(Arc<Mutex<Option<Holder>>>);

impl Lease {
    pub fn holder(&self) -> Option<Holder> {
        self.0.lock().expect("lease lock").clone()
    }

    /// Gives `p` the lease if it is free or theirs, or from another holder with `take_over`;
    /// else says who holds it.
    pub fn take(&self, p: &Principal, take_over: bool) -> Result<Taken, Holder> {
        let mut held = self.0.lock().expect("lease lock");
        let taken = match held.take() {
            Some(h) if h.credential == p.credential => {
                *held = Some(h);
                return Ok(Taken::AlreadyTheirs);
            }
            Some(h) if !take_over => {
                *held = Some(h.clone());
                return Err(h);
            }
            Some(h) => Taken::TookOver(h),
            None => Taken::Free,
        };
        *held = Some(Holder { credential: p.credential, name: p.label(), role: p.role, since_ms: unix_ms_now() });
        Ok(taken)
    }

    /// Frees the lease if `credential` holds it; says whether it did.
    pub fn give_back(&self, credential: Credential) -> bool {
        let mut held = self.0.lock().expect("lease lock");
        if held.as_ref().is_some_and(|h| h.credential == credential) {
            *held = None;
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::Role;

    fn therapist(id: i64, name: &str) -> Principal {
        Principal { credential: Credential::Session(id), name: name.into(), role: Role::Therapist, has_password: true }
    }

    #[test]
    fn one_holder_at_a_time_and_taking_over_is_explicit() {
        let lease = Lease::default();
        let (alice, bob) = (therapist(1, "alice"), therapist(2, "bob"));
        assert_eq!(lease.take(&alice, false), Ok(Taken::Free));
        assert_eq!(lease.take(&alice, false), Ok(Taken::AlreadyTheirs));
        let held = lease.take(&bob, false).unwrap_err();
        assert_eq!(held.name, "alice");
        assert!(!lease.give_back(bob.credential), "only the holder gives it back");
        assert!(matches!(lease.take(&bob, true), Ok(Taken::TookOver(h)) if h.name == "alice"));
        assert_eq!(lease.holder().unwrap().name, "bob");
        assert!(lease.give_back(bob.credential));
        assert_eq!(lease.holder(), None);
    }
}
