//! How often a sign-in may be tried. Every attempt counts as a failure from the moment it
//! starts, before its password is checked, so that parallel guesses cannot all slip under the
//! limit; a success takes its own attempt back and clears its account's failures from that
//! address.
//!
//! - **An account from one address**: after `max_failed_sign_ins` failures within the window,
//!   that address is refused for that account until the oldest ages out.
//! - **One address, any account**: four times as many, and the address is refused for all.
//! - **An account from everywhere**: past `max_failed_sign_ins` failures in all, each address
//!   that has not signed in to it before must wait a delay that doubles with every further
//!   failure, up to [`MAX_DELAY`], between two attempts. An address that has signed in to the
//!   account (its owner's PC) is never slowed by failures from elsewhere, so strangers cannot
//!   lock a therapist out.
//!
//! Argon2id takes 19 MiB and most of a core per check: at most [`ARGON2_AT_ONCE`] run at once,
//! [`ARGON2_QUEUE`] more wait, and beyond that a sign-in is answered "busy" at once.

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Keys kept at most; beyond it, account keys (which anybody can invent) are dropped first.
const MAX_KEYS: usize = 10_000;
/// The longest an address new to an account waits between two attempts while it is attacked.
pub const MAX_DELAY: Duration = Duration::from_secs(4);
/// Password checks that run at once.
pub const ARGON2_AT_ONCE: usize = 2;
/// Sign-ins that may wait for a check; a further one is answered "busy".
pub const ARGON2_QUEUE: usize = 6;

#[derive(Default)]
struct State {
    /// Failure times (attempts under way included) by key: `acct:NAME`, `addr:ADDR`,
    /// `pair:NAME ADDR`.
    failures: HashMap<String, VecDeque<Instant>>,
    /// The last attempt of each address at each account (`pair:` keys).
    last_attempt: HashMap<String, Instant>,
    /// The addresses each account has signed in from.
    known: HashMap<String, HashSet<String>>,
}

#[derive(Clone)]
pub struct SignInLimits {
    state: Arc<Mutex<State>>,
    per_account: usize,
    window: Duration,
    argon2: Arc<tokio::sync::Semaphore>,
    /// Sign-ins waiting for or running a password check.
    checking: Arc<AtomicUsize>,
}

fn account_key(username: &str) -> String {
    format!("acct:{username}")
}

fn address_key(address: &str) -> String {
    format!("addr:{address}")
}

fn pair_key(username: &str, address: &str) -> String {
    format!("pair:{username} {address}")
}

/// Too many password checks are under way: try again in a moment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Busy;

/// An attempt counted as a failure until [`SignInLimits::succeeded`] takes it back.
#[derive(Debug)]
pub struct Attempt {
    username: String,
    address: String,
    at: Instant,
}

/// A place among the password checks; dropping it gives the place up.
pub struct CheckPermit {
    _permit: tokio::sync::OwnedSemaphorePermit,
    _slot: Slot,
}

struct Slot(Arc<AtomicUsize>);

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

impl SignInLimits {
    pub fn new(config: &super::Config) -> SignInLimits {
        SignInLimits {
            state: Arc::default(),
            per_account: config.max_failed_sign_ins as usize,
            window: Duration::from_secs(config.lockout_seconds as u64),
            argon2: Arc::new(tokio::sync::Semaphore::new(ARGON2_AT_ONCE)),
            checking: Arc::default(),
        }
    }

    /// Counts an attempt of `username` from `address` as a failure now, or refuses it with how
    /// long to wait.
    pub fn begin(&self, username: &str, address: &str, now: Instant) -> Result<Attempt, Duration> {
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let window = self.window;
        let mut recent = |key: String| -> VecDeque<Instant> {
            let times = s.failures.entry(key).or_default();
            times.retain(|t| now.duration_since(*t) < window);
            times.clone()
        };
        let (pair, addr, acct) =
            (recent(pair_key(username, address)), recent(address_key(address)), recent(account_key(username)));
        let mut wait = Duration::ZERO;
        for (times, max) in [(&pair, self.per_account), (&addr, self.per_account * 4)] {
            if times.len() >= max {
                wait = wait.max(window.saturating_sub(now.duration_since(times[0])));
            }
        }
        let known = s.known.get(username).is_some_and(|a| a.contains(address));
        if !known && acct.len() >= self.per_account {
            let doublings = (acct.len() - self.per_account).min(8) as u32;
            let delay = (Duration::from_millis(500) * 2u32.pow(doublings)).min(MAX_DELAY);
            if let Some(last) = s.last_attempt.get(&pair_key(username, address)) {
                wait = wait.max(delay.saturating_sub(now.duration_since(*last)));
            }
        }
        if !wait.is_zero() {
            return Err(wait.max(Duration::from_secs(1)));
        }
        if s.failures.len() >= MAX_KEYS {
            s.failures.retain(|_, times| times.back().is_some_and(|t| now.duration_since(*t) < window));
            s.last_attempt.retain(|_, t| now.duration_since(*t) < window);
            if s.failures.len() >= MAX_KEYS {
                s.failures.retain(|k, _| k.starts_with("addr:"));
                s.last_attempt.clear();
            }
        }
        for key in [pair_key(username, address), address_key(address), account_key(username)] {
            s.failures.entry(key).or_default().push_back(now);
        }
        s.last_attempt.insert(pair_key(username, address), now);
        Ok(Attempt { username: username.to_string(), address: address.to_string(), at: now })
    }

    /// The attempt was right: it is no failure, its account's failures from its address are
    /// forgotten, and its address is known to the account from now on.
    pub fn succeeded(&self, attempt: Attempt) {
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        s.failures.remove(&pair_key(&attempt.username, &attempt.address));
        take_back(&mut s, &attempt);
        if s.known.len() < MAX_KEYS {
            s.known.entry(attempt.username).or_default().insert(attempt.address);
        }
    }

    /// The attempt's password was never checked (the checks were busy): it is no failure, so
    /// that a flood that keeps them busy cannot count the owner's own attempts against them.
    pub fn unchecked(&self, attempt: Attempt) {
        take_back(&mut self.state.lock().unwrap_or_else(|e| e.into_inner()), &attempt);
    }

    /// Waits for a place among the password checks, or answers [`Busy`] at once when the queue
    /// is full.
    pub async fn check_permit(&self) -> Result<CheckPermit, Busy> {
        if self.checking.fetch_add(1, Ordering::SeqCst) >= ARGON2_AT_ONCE + ARGON2_QUEUE {
            self.checking.fetch_sub(1, Ordering::SeqCst);
            return Err(Busy);
        }
        let slot = Slot(self.checking.clone());
        let permit = self.argon2.clone().acquire_owned().await.expect("the semaphore is never closed");
        Ok(CheckPermit { _permit: permit, _slot: slot })
    }
}

/// Removes `attempt` from the failures it was counted in.
fn take_back(s: &mut State, attempt: &Attempt) {
    let keys =
        [pair_key(&attempt.username, &attempt.address), address_key(&attempt.address), account_key(&attempt.username)];
    for key in keys {
        if let Some(times) = s.failures.get_mut(&key) {
            if let Some(i) = times.iter().position(|t| *t == attempt.at) {
                times.remove(i);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits(max: u32) -> SignInLimits {
        SignInLimits::new(&crate::auth::Config { max_failed_sign_ins: max, lockout_seconds: 60, ..Default::default() })
    }

    const S: Duration = Duration::from_secs(1);

    #[test]
    fn an_address_is_refused_for_an_account_after_too_many_failures_until_the_window_passes() {
        let limits = limits(3);
        let t0 = Instant::now();
        for i in 0..3 {
            limits.begin("alice", "10.0.0.5", t0 + i * S).unwrap_or_else(|e| panic!("attempt {i}: {e:?}"));
        }
        assert_eq!(limits.begin("alice", "10.0.0.5", t0 + 10 * S).unwrap_err(), 50 * S);
        assert!(limits.begin("bob", "10.0.0.5", t0 + 10 * S).is_ok(), "another account");
        assert!(limits.begin("alice", "10.0.0.5", t0 + 61 * S).is_ok(), "the oldest failure aged out");
    }

    #[test]
    fn attempts_count_before_their_password_is_checked() {
        // Forty guesses at once: none has been checked yet when the others arrive.
        let limits = limits(5);
        let t0 = Instant::now();
        let passed = (0..40).filter(|_| limits.begin("alice", "10.0.0.66", t0).is_ok()).count();
        assert_eq!(passed, 5);
    }

    #[test]
    fn strangers_cannot_lock_the_owner_out_from_the_address_she_signs_in_from() {
        let limits = limits(5);
        let t0 = Instant::now();
        let mine = limits.begin("alice", "127.0.0.1", t0).unwrap();
        limits.succeeded(mine);
        // Twelve wrong passwords from another address, then twelve more from a third.
        for i in 0..12 {
            let _ = limits.begin("alice", "127.0.0.2", t0 + i * S);
            let _ = limits.begin("alice", "127.0.0.3", t0 + i * S);
        }
        assert!(limits.begin("alice", "127.0.0.2", t0 + 13 * S).is_err(), "the attacker's address is refused");
        let mine = limits.begin("alice", "127.0.0.1", t0 + 13 * S).expect("the owner's address is not");
        limits.succeeded(mine);
        // A new address of the owner's waits at most the longest delay between attempts.
        let first = limits.begin("alice", "10.1.1.1", t0 + 14 * S).expect("a first attempt from a new address");
        drop(first);
        match limits.begin("alice", "10.1.1.1", t0 + 14 * S) {
            Err(w) => assert!(w <= MAX_DELAY, "{w:?}"),
            other => panic!("a second attempt at once is slowed: {other:?}"),
        }
        assert!(limits.begin("alice", "10.1.1.1", t0 + 14 * S + MAX_DELAY).is_ok());
    }

    #[test]
    fn one_address_trying_many_accounts_is_limited_too() {
        let limits = limits(2);
        let t0 = Instant::now();
        for i in 0..8 {
            limits.begin(&format!("user{i}"), "10.0.0.7", t0).unwrap();
        }
        assert!(limits.begin("user99", "10.0.0.7", t0).is_err(), "4 x 2 failures from one address");
        assert!(limits.begin("user99", "10.0.0.8", t0).is_ok());
    }

    #[test]
    fn a_success_takes_its_attempt_back() {
        let limits = limits(2);
        let t0 = Instant::now();
        for i in 0..5 {
            let a = limits.begin("alice", "10.0.0.5", t0 + i * S).unwrap();
            limits.succeeded(a);
        }
        assert!(limits.begin("alice", "10.0.0.5", t0 + 6 * S).is_ok());
    }

    #[test]
    fn an_attempt_never_checked_is_no_failure() {
        let limits = limits(2);
        let t0 = Instant::now();
        for i in 0..5 {
            let a = limits.begin("alice", "10.0.0.5", t0 + i * S).unwrap();
            limits.unchecked(a);
        }
        assert!(limits.begin("alice", "10.0.0.5", t0 + 6 * S).is_ok(), "five busy answers lock nobody out");
    }

    #[tokio::test]
    async fn password_checks_run_two_at_once_behind_a_short_queue() {
        let limits = limits(5);
        let mut held = Vec::new();
        for _ in 0..ARGON2_AT_ONCE {
            held.push(limits.check_permit().await.expect("a free place"));
        }
        let waiting: Vec<_> = (0..ARGON2_QUEUE)
            .map(|_| {
                let l = limits.clone();
                tokio::spawn(async move { l.check_permit().await.map(drop) })
            })
            .collect();
        // The queue fills (the spawned ones wait on the semaphore), then a further one is busy.
        while limits.checking.load(Ordering::SeqCst) < ARGON2_AT_ONCE + ARGON2_QUEUE {
            tokio::task::yield_now().await;
        }
        assert_eq!(limits.check_permit().await.err(), Some(Busy));
        drop(held);
        for w in waiting {
            assert!(w.await.unwrap().is_ok(), "the queued ones get their turn");
        }
        assert_eq!(limits.checking.load(Ordering::SeqCst), 0);
        assert!(limits.check_permit().await.is_ok());
    }
}
