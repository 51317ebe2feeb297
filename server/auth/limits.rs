//! Failed sign-ins are limited per account and per address: after too many within the window,
//! further attempts are refused (also with the right password) until the oldest failure ages
//! out. A success clears the account's count.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Keys kept at most; beyond it, account keys (which anybody can invent) are dropped first.
const MAX_KEYS: usize = 10_000;

#[derive(Clone)]
pub struct SignInLimits {
    failures: Arc<Mutex<HashMap<String, VecDeque<Instant>>>>,
    per_account: usize,
    window: Duration,
}

fn account_key(username: &str) -> String {
    format!("user:{username}")
}

fn address_key(address: &str) -> String {
    format!("addr:{address}")
}

impl SignInLimits {
    pub fn new(config: &super::Config) -> SignInLimits {
        SignInLimits {
            failures: Arc::default(),
            per_account: config.max_failed_sign_ins as usize,
            window: Duration::from_secs(config.lockout_seconds as u64),
        }
    }

    /// `Err(wait)` while `username` or `address` has had too many failures.
    pub fn check(&self, username: &str, address: &str, now: Instant) -> Result<(), Duration> {
        let mut f = self.failures.lock().expect("limits lock");
        let mut wait = Duration::ZERO;
        for (key, max) in [(account_key(username), self.per_account), (address_key(address), self.per_account * 4)] {
            if let Some(times) = f.get_mut(&key) {
                times.retain(|t| now.duration_since(*t) < self.window);
                if times.len() >= max {
                    wait = wait.max(self.window - now.duration_since(times[0]));
                }
            }
        }
        if wait.is_zero() {
            Ok(())
        } else {
            Err(wait.max(Duration::from_secs(1)))
        }
    }

    pub fn failed(&self, username: &str, address: &str, now: Instant) {
        let mut f = self.failures.lock().expect("limits lock");
        if f.len() >= MAX_KEYS {
            f.retain(|_, times| times.back().is_some_and(|t| now.duration_since(*t) < self.window));
            if f.len() >= MAX_KEYS {
                f.retain(|k, _| k.starts_with("addr:"));
            }
        }
        for key in [account_key(username), address_key(address)] {
            f.entry(key).or_default().push_back(now);
        }
    }

    pub fn succeeded(&self, username: &str) {
        self.failures.lock().expect("limits lock").remove(&account_key(username));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_account_locks_after_too_many_failures_and_unlocks_after_the_window() {
        let config = crate::auth::Config { max_failed_sign_ins: 3, lockout_seconds: 60, ..Default::default() };
        let limits = SignInLimits::new(&config);
        let t0 = Instant::now();
        for i in 0..3 {
            assert!(limits.check("alice", "10.0.0.5", t0).is_ok(), "attempt {i}");
            limits.failed("alice", "10.0.0.5", t0 + Duration::from_secs(i));
        }
        let wait = limits.check("alice", "10.0.0.9", t0 + Duration::from_secs(10)).unwrap_err();
        assert_eq!(wait, Duration::from_secs(50), "the oldest failure ages out 60 s after it");
        assert!(limits.check("bob", "10.0.0.5", t0 + Duration::from_secs(10)).is_ok(), "another account");
        assert!(limits.check("alice", "10.0.0.5", t0 + Duration::from_secs(61)).is_ok());
        limits.succeeded("alice");
        assert!(limits.check("alice", "10.0.0.5", t0 + Duration::from_secs(61)).is_ok());
    }

    #[test]
    fn one_address_trying_many_accounts_is_limited_too() {
        let config = crate::auth::Config { max_failed_sign_ins: 2, lockout_seconds: 60, ..Default::default() };
        let limits = SignInLimits::new(&config);
        let t0 = Instant::now();
        for i in 0..8 {
            limits.failed(&format!("user{i}"), "10.0.0.7", t0);
        }
        assert!(limits.check("user99", "10.0.0.7", t0).is_err(), "4 x 2 failures from one address");
        assert!(limits.check("user99", "10.0.0.8", t0).is_ok());
    }
}
