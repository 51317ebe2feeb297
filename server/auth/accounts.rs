//! The accounts, sessions, API tokens and audit log, in the service's database. Every check
//! reads the database, so that a logout, an expiry, a removed account or a revoked token takes
//! effect at once, also when the change was made by another process (the `user` and `token`
//! commands while the service runs).

use super::{digest, hash_password, new_secret, verify_password, Credential, Principal, Role, PASSWORD_LENGTH};
use crate::store::{unique, Result, StoreError};
use crate::units::unix_ms_now;
use serde::Serialize;
use sqlx::SqlitePool;
use std::time::Duration;

/// A session ends this long after its sign-in, however active: a dashboard left signed in on a
/// ward PC does not stay so for days.
pub const SESSION_LIFETIME: Duration = Duration::from_secs(12 * 3600);

/// A session's last-seen time is written at most this often.
const TOUCH_EVERY_MS: i64 = 30_000;

#[derive(Clone)]
pub struct Accounts {
    pub(super) pool: SqlitePool,
}

#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct User {
    pub username: String,
    pub role: String,
    pub has_password: bool,
    pub created_at_ms: i64,
    /// Open sign-in sessions.
    pub sessions: i64,
}

#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct Token {
    pub name: String,
    pub role: String,
    pub created_at_ms: i64,
    pub last_used_ms: Option<i64>,
    /// Who added it: an account's name, or `cli:USER`; null for tokens older than owners.
    pub owner: Option<String>,
    /// When it stops working; null: never.
    pub expires_at_ms: Option<i64>,
    /// Its owner's account has been removed: review it, and revoke it if nobody needs it.
    pub orphaned: bool,
}

/// Longest life of a token, days.
pub const MAX_TOKEN_DAYS: u32 = 3650;

fn invalid(field: &'static str, message: impl Into<String>) -> StoreError {
    StoreError::Invalid { field, message: message.into() }
}

/// A user or token name: 1 to 64 letters, digits, `.`, `_` or `-`, starting with a letter or digit.
pub fn check_name(field: &'static str, name: &str) -> Result<String> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
        && name.starts_with(|c: char| c.is_ascii_alphanumeric());
    if !ok {
        return Err(invalid(
            field,
            "must be 1 to 64 letters, digits, '.', '_' or '-', starting with a letter or digit",
        ));
    }
    Ok(name.to_string())
}

pub fn check_password(password: &str) -> Result<()> {
    let n = password.chars().count();
    let (lo, hi) = PASSWORD_LENGTH;
    if n < lo || n > hi {
        return Err(invalid("password", format!("must be {lo} to {hi} characters long (got {n})")));
    }
    if password.chars().any(char::is_control) {
        return Err(invalid("password", "must not contain control characters"));
    }
    Ok(())
}

fn role_of(text: &str) -> Role {
    text.parse().unwrap_or(Role::Observer)
}

async fn hashed(password: &str) -> String {
    let p = password.to_string();
    tokio::task::spawn_blocking(move || hash_password(&p)).await.expect("hashing does not panic")
}

impl Accounts {
    /// The accounts, sessions, tokens and audit log kept in `store`'s database.
    pub fn of(store: &crate::store::Store) -> Accounts {
        Accounts::new(store.pool().clone())
    }

    pub fn new(pool: SqlitePool) -> Accounts {
        Accounts { pool }
    }

    pub async fn users(&self) -> Result<Vec<User>> {
        Ok(sqlx::query_as(
            "SELECT u.username, u.role, u.password_hash IS NOT NULL AS has_password, u.created_at_ms, \
             (SELECT COUNT(*) FROM sessions s WHERE s.user_id = u.id) AS sessions FROM users u ORDER BY u.username",
        )
        .fetch_all(&self.pool)
        .await?)
    }

    /// Whether an account is named `username`.
    pub async fn user_exists(&self, username: &str) -> Result<bool> {
        let row: Option<(i64,)> =
            sqlx::query_as("SELECT id FROM users WHERE username = ?").bind(username).fetch_optional(&self.pool).await?;
        Ok(row.is_some())
    }

    pub async fn user_count(&self) -> Result<i64> {
        Ok(sqlx::query_as::<_, (i64,)>("SELECT COUNT(*) FROM users").fetch_one(&self.pool).await?.0)
    }

    /// Adds an account; without a password it cannot sign in until one is set (the first-run
    /// admin, who is signed in by the one-time link).
    pub async fn add_user(&self, username: &str, role: Role, password: Option<&str>) -> Result<()> {
        let username = check_name("username", username)?;
        let hash = match password {
            Some(p) => {
                check_password(p)?;
                Some(hashed(p).await)
            }
            None => None,
        };
        let r = sqlx::query("INSERT INTO users (username, role, password_hash, created_at_ms) VALUES (?, ?, ?, ?)")
            .bind(&username)
            .bind(role.as_str())
            .bind(hash)
            .bind(unix_ms_now())
            .execute(&self.pool)
            .await;
        unique(r, "username", || format!("an account named `{username}` already exists")).map(|_| ())
    }

    /// Removes an account and ends its sessions. The last admin stays: somebody must be able to
    /// manage the accounts.
    pub async fn remove_user(&self, username: &str) -> Result<()> {
        // One statement, so that two admins removing each other cannot both succeed.
        let r = sqlx::query(
            "DELETE FROM users WHERE username = ? \
             AND (role != 'admin' OR (SELECT COUNT(*) FROM users WHERE role = 'admin') > 1)",
        )
        .bind(username)
        .execute(&self.pool)
        .await?;
        if r.rows_affected() == 1 {
            return Ok(());
        }
        let exists: Option<(i64,)> =
            sqlx::query_as("SELECT 1 FROM users WHERE username = ?").bind(username).fetch_optional(&self.pool).await?;
        Err(match exists {
            Some(_) => StoreError::Conflict {
                field: "username",
                message: format!("`{username}` is the last admin: add another admin first"),
            },
            None => StoreError::NotFound(format!("no account named `{username}`")),
        })
    }

    /// Sets a password and ends the account's sessions except `keep` (the one that changed it).
    pub async fn set_password(&self, username: &str, password: &str, keep: Option<i64>) -> Result<()> {
        check_password(password)?;
        let hash = hashed(password).await;
        let mut tx = self.pool.begin().await?;
        let r = sqlx::query("UPDATE users SET password_hash = ? WHERE username = ?")
            .bind(hash)
            .bind(username)
            .execute(&mut *tx)
            .await?;
        if r.rows_affected() == 0 {
            return Err(StoreError::NotFound(format!("no account named `{username}`")));
        }
        sqlx::query("DELETE FROM sessions WHERE user_id = (SELECT id FROM users WHERE username = ?) AND id IS NOT ?")
            .bind(username)
            .bind(keep)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Checks a user name and password; on success opens a session and returns its secret (the
    /// cookie's value) with who it is.
    pub async fn sign_in(&self, username: &str, password: &str, address: &str) -> Result<Option<(String, Principal)>> {
        // Checked whether or not the account exists (against a dummy hash), so that the answer
        // takes as long either way.
        if !self.password_matches(username, password).await? {
            return Ok(None);
        }
        let row: Option<(i64,)> =
            sqlx::query_as("SELECT id FROM users WHERE username = ?").bind(username).fetch_optional(&self.pool).await?;
        match row {
            Some((id,)) => self.open_session(id, address).await.map(Some),
            None => Ok(None),
        }
    }

    /// Whether `password` is the password of `username` (false for an account without one).
    pub async fn password_matches(&self, username: &str, password: &str) -> Result<bool> {
        let row: Option<(Option<String>,)> = sqlx::query_as("SELECT password_hash FROM users WHERE username = ?")
            .bind(username)
            .fetch_optional(&self.pool)
            .await?;
        let hash = row.and_then(|r| r.0);
        let p = password.to_string();
        Ok(tokio::task::spawn_blocking(move || verify_password(hash.as_deref(), &p))
            .await
            .expect("verifying does not panic"))
    }

    /// Opens a session for the account `user_id`.
    async fn open_session(&self, user_id: i64, address: &str) -> Result<(String, Principal)> {
        let secret = new_secret("");
        let now = unix_ms_now();
        let (id,): (i64,) = sqlx::query_as(
            "INSERT INTO sessions (secret_hash, user_id, address, created_at_ms, last_seen_ms) VALUES (?, ?, ?, ?, ?) RETURNING id",
        )
        .bind(digest(&secret))
        .bind(user_id)
        .bind(address)
        .bind(now)
        .bind(now)
        .fetch_one(&self.pool)
        .await?;
        let principal = self.session_principal(id).await?.expect("the session was just opened");
        Ok((secret, principal))
    }

    /// Creates the first admin, `username`, without a password, and signs them in — if there
    /// is still no account at all (a second use of the first-run link finds one).
    pub async fn first_admin(&self, username: &str, address: &str) -> Result<Option<(String, Principal)>> {
        let r = sqlx::query(
            "INSERT INTO users (username, role, password_hash, created_at_ms) \
             SELECT ?, 'admin', NULL, ? WHERE NOT EXISTS (SELECT 1 FROM users)",
        )
        .bind(username)
        .bind(unix_ms_now())
        .execute(&self.pool)
        .await?;
        if r.rows_affected() == 0 {
            return Ok(None);
        }
        self.open_session(r.last_insert_rowid(), address).await.map(Some)
    }

    async fn session_principal(&self, id: i64) -> Result<Option<Principal>> {
        let row: Option<(String, String, bool)> = sqlx::query_as(
            "SELECT u.username, u.role, u.password_hash IS NOT NULL FROM sessions s JOIN users u ON u.id = s.user_id \
             WHERE s.id = ?",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.map(|(name, role, has_password)| Principal {
            credential: Credential::Session(id),
            name,
            role: role_of(&role),
            has_password,
        }))
    }

    /// Who a session cookie belongs to, if the session is open and was used within `idle`;
    /// an expired session is deleted. Counts as activity.
    pub async fn session(&self, secret: &str, idle: Duration) -> Result<Option<Principal>> {
        let row: Option<(i64, i64, i64)> =
            sqlx::query_as("SELECT id, created_at_ms, last_seen_ms FROM sessions WHERE secret_hash = ?")
                .bind(digest(secret))
                .fetch_optional(&self.pool)
                .await?;
        let Some((id, created, last_seen)) = row else { return Ok(None) };
        let now = unix_ms_now();
        if now - last_seen > idle.as_millis() as i64 || now - created > SESSION_LIFETIME.as_millis() as i64 {
            self.end_session(id).await?;
            return Ok(None);
        }
        if now - last_seen > TOUCH_EVERY_MS {
            self.touch("UPDATE sessions SET last_seen_ms = ? WHERE id = ?", now, id);
        }
        self.session_principal(id).await
    }

    /// Writes a last-used time in the background: a request never waits on it, nor fails
    /// because the database is busy (the next request writes it again).
    fn touch(&self, sql: &'static str, now: i64, id: i64) {
        let pool = self.pool.clone();
        tokio::spawn(async move {
            if let Err(e) = sqlx::query(sql).bind(now).bind(id).execute(&pool).await {
                tracing::debug!("cannot note a credential's last use: {e}");
            }
        });
    }

    /// Ends the session whose cookie secret is `secret`, if it still exists.
    pub async fn end_session_of(&self, secret: &str) -> Result<()> {
        sqlx::query("DELETE FROM sessions WHERE secret_hash = ?").bind(digest(secret)).execute(&self.pool).await?;
        Ok(())
    }

    pub async fn end_session(&self, id: i64) -> Result<()> {
        sqlx::query("DELETE FROM sessions WHERE id = ?").bind(id).execute(&self.pool).await?;
        Ok(())
    }

    /// Whether a credential still stands: the session is open and not idle past `idle`, or the
    /// token is not revoked. Does not count as activity.
    pub async fn still_valid(&self, credential: Credential, idle: Duration) -> Result<bool> {
        let found: Option<(i64,)> = match credential {
            Credential::Session(id) => {
                sqlx::query_as("SELECT 1 FROM sessions WHERE id = ? AND last_seen_ms >= ?")
                    .bind(id)
                    .bind(unix_ms_now() - idle.as_millis() as i64)
                    .fetch_optional(&self.pool)
                    .await?
            }
            Credential::Token(id) => {
                sqlx::query_as("SELECT 1 FROM api_tokens WHERE id = ? AND (expires_at_ms IS NULL OR expires_at_ms > ?)")
                    .bind(id)
                    .bind(unix_ms_now())
                    .fetch_optional(&self.pool)
                    .await?
            }
        };
        Ok(found.is_some())
    }

    /// Whether a credential still stands, as [`Accounts::still_valid`], counting as activity: an
    /// open live stream keeps its viewer's session alive as their requests would.
    pub async fn keep_alive(&self, credential: Credential, idle: Duration) -> Result<bool> {
        let valid = self.still_valid(credential, idle).await?;
        if let (true, Credential::Session(id)) = (valid, credential) {
            let now = unix_ms_now();
            let seen: Option<(i64,)> = sqlx::query_as("SELECT last_seen_ms FROM sessions WHERE id = ?")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?;
            if seen.is_some_and(|(t,)| now - t > TOUCH_EVERY_MS) {
                self.touch("UPDATE sessions SET last_seen_ms = ? WHERE id = ?", now, id);
            }
        }
        Ok(valid)
    }

    /// Adds an API token and returns its secret, which is shown once and stored only hashed.
    /// Adds a token `name` of `role`, owned by `owner`, working for `expires_days` (or until it
    /// is revoked). Returns its secret, which is stored only hashed.
    pub async fn add_token(&self, name: &str, role: Role, owner: &str, expires_days: Option<u32>) -> Result<String> {
        let name = check_name("name", name)?;
        if let Some(days) = expires_days.filter(|d| !(1..=MAX_TOKEN_DAYS).contains(d)) {
            return Err(invalid("expires_days", format!("must be 1 to {MAX_TOKEN_DAYS} days (got {days})")));
        }
        let secret = new_secret("sf_");
        let now = unix_ms_now();
        let expires = expires_days.map(|d| now + d as i64 * 86_400_000);
        let r = sqlx::query(
            "INSERT INTO api_tokens (name, role, secret_hash, created_at_ms, owner, expires_at_ms) VALUES (?, ?, ?, ?, ?, ?)",
        )
        .bind(&name)
        .bind(role.as_str())
        .bind(digest(&secret))
        .bind(now)
        .bind(owner)
        .bind(expires)
        .execute(&self.pool)
        .await;
        unique(r, "name", || {
            format!("a token named `{name}` already exists: revoke it first, or choose another name")
        })?;
        Ok(secret)
    }

    pub async fn tokens(&self) -> Result<Vec<Token>> {
        Ok(sqlx::query_as(
            "SELECT name, role, created_at_ms, last_used_ms, owner, expires_at_ms, \
             (owner IS NOT NULL AND owner NOT LIKE 'cli:%' \
              AND NOT EXISTS (SELECT 1 FROM users WHERE username = owner)) AS orphaned \
             FROM api_tokens ORDER BY name",
        )
        .fetch_all(&self.pool)
        .await?)
    }

    pub async fn revoke_token(&self, name: &str) -> Result<()> {
        let r = sqlx::query("DELETE FROM api_tokens WHERE name = ?").bind(name).execute(&self.pool).await?;
        if r.rows_affected() == 0 {
            return Err(StoreError::NotFound(format!("no token named `{name}`")));
        }
        Ok(())
    }

    /// Who a bearer token belongs to, if it is not revoked.
    pub async fn token(&self, secret: &str) -> Result<Option<Principal>> {
        let row: Option<(i64, String, String, Option<i64>)> = sqlx::query_as(
            "SELECT id, name, role, last_used_ms FROM api_tokens \
                 WHERE secret_hash = ? AND (expires_at_ms IS NULL OR expires_at_ms > ?)",
        )
        .bind(digest(secret))
        .bind(unix_ms_now())
        .fetch_optional(&self.pool)
        .await?;
        let Some((id, name, role, last_used)) = row else { return Ok(None) };
        let now = unix_ms_now();
        if last_used.is_none_or(|t| now - t > TOUCH_EVERY_MS) {
            self.touch("UPDATE api_tokens SET last_used_ms = ? WHERE id = ?", now, id);
        }
        Ok(Some(Principal { credential: Credential::Token(id), name, role: role_of(&role), has_password: true }))
    }
}
