-- Who may use the service: accounts with a role, their sign-in sessions, API tokens for
-- scripts, and the audit log of every control action and account change.
-- Secrets (session cookies, tokens) are stored as SHA-256 hashes, passwords as Argon2id.

CREATE TABLE users (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    username      TEXT    NOT NULL UNIQUE,
    role          TEXT    NOT NULL CHECK (role IN ('admin', 'therapist', 'observer')),
    -- An Argon2id PHC string; NULL for the first-run admin until they choose a password.
    password_hash TEXT,
    created_at_ms INTEGER NOT NULL
);

CREATE TABLE sessions (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    secret_hash   TEXT    NOT NULL UNIQUE,
    -- Removing a user ends their sessions at once.
    user_id       INTEGER NOT NULL REFERENCES users(id) ON DELETE CASCADE,
    address       TEXT    NOT NULL,
    created_at_ms INTEGER NOT NULL,
    last_seen_ms  INTEGER NOT NULL
);
CREATE INDEX sessions_by_user ON sessions (user_id);

CREATE TABLE api_tokens (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    name          TEXT    NOT NULL UNIQUE,
    role          TEXT    NOT NULL CHECK (role IN ('admin', 'therapist', 'observer')),
    secret_hash   TEXT    NOT NULL UNIQUE,
    created_at_ms INTEGER NOT NULL,
    last_used_ms  INTEGER
);

-- Append-only: who did what, when, from where, and how it ended (the HTTP status, or NULL for
-- a change made on the command line).
CREATE TABLE audit (
    id      INTEGER PRIMARY KEY AUTOINCREMENT,
    at_ms   INTEGER NOT NULL,
    actor   TEXT    NOT NULL,
    role    TEXT,
    address TEXT    NOT NULL,
    action  TEXT    NOT NULL,
    detail  TEXT    NOT NULL DEFAULT '',
    status  INTEGER
);
