//! Who may use the service: accounts with a role, sign-in sessions, API tokens, the control
//! lease and the sign-in limits. What each role may do is the API's table (`api::access`).
//!
//! Secrets are 32 random bytes in hex. A session cookie or token is stored only as its SHA-256
//! (a secret of that length needs no slow hash); passwords are hashed with Argon2id.

pub mod accounts;
pub mod audit;
pub mod audit_chain;
pub mod lease;
pub mod limits;

pub use accounts::Accounts;

use crate::validate::{in_range, Invalid};
use serde::{Deserialize, Serialize};
use sha2::Digest;

/// What an account or token may do; each role may do everything the ones before it may.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Watches: the live image, the plots, the records. Presses the e-stop.
    Observer,
    /// Moves the finger (with the control lease) and keeps the records.
    Therapist,
    /// A therapist who also manages accounts and reads the audit log.
    Admin,
}

impl Role {
    pub const ALL: [Role; 3] = [Role::Observer, Role::Therapist, Role::Admin];

    pub fn as_str(self) -> &'static str {
        match self {
            Role::Observer => "observer",
            Role::Therapist => "therapist",
            Role::Admin => "admin",
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Role {
    type Err = String;
    fn from_str(s: &str) -> Result<Role, String> {
        Role::ALL
            .into_iter()
            .find(|r| r.as_str() == s)
            .ok_or_else(|| format!("unknown role \"{s}\": use admin, therapist or observer"))
    }
}

/// How a caller proved who they are: a sign-in session or an API token (by row id).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Credential {
    Session(i64),
    Token(i64),
}

/// Who makes a request.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Principal {
    pub credential: Credential,
    /// The account's user name, or the token's name.
    pub name: String,
    pub role: Role,
    /// False for the first-run admin until they choose a password.
    pub has_password: bool,
}

impl Principal {
    /// How the audit log and the lease name the caller: `alice`, or `token:ward-script`.
    pub fn label(&self) -> String {
        match self.credential {
            Credential::Session(_) => self.name.clone(),
            Credential::Token(_) => format!("token:{}", self.name),
        }
    }
}

/// `[auth]`: sessions and sign-in limits.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// A session ends after this long without a request (an open dashboard keeps it alive).
    pub session_idle_minutes: u32,
    /// Failed sign-ins allowed per account within `lockout_seconds`; from one address, four
    /// times as many (a ward PC shared by several therapists).
    pub max_failed_sign_ins: u32,
    /// How long failed sign-ins count, and so how long a locked account waits.
    pub lockout_seconds: u32,
}

impl Default for Config {
    fn default() -> Self {
        Config { session_idle_minutes: 60, max_failed_sign_ins: 5, lockout_seconds: 300 }
    }
}

impl Config {
    pub fn validate(&self) -> Result<(), Invalid> {
        in_range("session_idle_minutes", self.session_idle_minutes, 1, 7 * 24 * 60)?;
        in_range("max_failed_sign_ins", self.max_failed_sign_ins, 1, 100)?;
        in_range("lockout_seconds", self.lockout_seconds, 1, 24 * 3600)
    }

    pub fn idle(&self) -> std::time::Duration {
        std::time::Duration::from_secs(self.session_idle_minutes as u64 * 60)
    }
}

/// A new secret: 32 random bytes as hex, after `prefix` (`sf_` marks API tokens).
pub fn new_secret(prefix: &str) -> String {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes).expect("the operating system's random source works");
    let mut s = String::with_capacity(prefix.len() + 64);
    s.push_str(prefix);
    for b in bytes {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

/// What the database keeps of a secret.
pub fn digest(secret: &str) -> String {
    sha2::Sha256::digest(secret.as_bytes()).iter().map(|b| format!("{b:02x}")).collect()
}

/// Shortest and longest password accepted.
pub const PASSWORD_LENGTH: (usize, usize) = (8, 256);

/// The Argon2id hash (PHC string) of `password`. Slow by design: call it off the async threads.
pub fn hash_password(password: &str) -> String {
    use argon2::password_hash::{PasswordHasher, SaltString};
    let mut salt = [0u8; 16];
    getrandom::fill(&mut salt).expect("the operating system's random source works");
    let salt = SaltString::encode_b64(&salt).expect("16 bytes make a valid salt");
    argon2::Argon2::default().hash_password(password.as_bytes(), &salt).expect("Argon2id hashes any input").to_string()
}

/// Whether `password` matches `hash`. Without a hash (no such account, no password yet) a
/// dummy hash is checked anyway, so that the answer takes as long either way.
pub fn verify_password(hash: Option<&str>, password: &str) -> bool {
    use argon2::password_hash::{PasswordHash, PasswordVerifier};
    static DUMMY: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    let dummy = DUMMY.get_or_init(|| hash_password("not a password anybody has"));
    let Ok(parsed) = PasswordHash::new(hash.unwrap_or(dummy)) else { return false };
    argon2::Argon2::default().verify_password(password.as_bytes(), &parsed).is_ok() && hash.is_some()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_are_ranked_and_spelled_as_in_the_database() {
        assert!(Role::Observer < Role::Therapist && Role::Therapist < Role::Admin);
        for r in Role::ALL {
            assert_eq!(r.as_str().parse::<Role>().unwrap(), r);
        }
        assert!("root".parse::<Role>().unwrap_err().contains("admin, therapist or observer"));
    }

    #[test]
    fn a_password_verifies_only_against_its_own_hash() {
        let h = hash_password("correct horse");
        assert!(h.starts_with("$argon2id$"), "{h}");
        assert!(verify_password(Some(&h), "correct horse"));
        assert!(!verify_password(Some(&h), "correct horsE"));
        assert!(!verify_password(None, "not a password anybody has"), "no account, no sign-in");
        assert!(!verify_password(Some("garbage"), "x"));
    }

    #[test]
    fn secrets_are_fresh_and_stored_as_their_digest() {
        let (a, b) = (new_secret("sf_"), new_secret("sf_"));
        assert_ne!(a, b);
        assert!(a.starts_with("sf_") && a.len() == 67, "{a}");
        assert_eq!(digest(&a), digest(&a));
        assert_eq!(digest(&a).len(), 64);
        assert_ne!(digest(&a), digest(&b));
    }
}
