-- The clinic's records: who, what, every grasp with its event log, and the trial outcome.
-- Times are Unix milliseconds (UTC).

CREATE TABLE patients (
    id            INTEGER PRIMARY KEY,
    -- A pseudonymous code, never a name: the database may leave the clinic for analysis.
    code          TEXT    NOT NULL UNIQUE,
    notes         TEXT    NOT NULL DEFAULT '',
    created_at_ms INTEGER NOT NULL
);

CREATE TABLE objects (
    id            INTEGER PRIMARY KEY,
    name          TEXT    NOT NULL UNIQUE,
    mass_g        REAL,
    notes         TEXT    NOT NULL DEFAULT '',
    created_at_ms INTEGER NOT NULL
);

-- One row per grasp, written when it starts; ended_at_ms stays NULL until it ends, so a grasp
-- cut short by a crash is found (and marked aborted) at the next start.
CREATE TABLE grasps (
    id              INTEGER PRIMARY KEY,
    object_id       INTEGER REFERENCES objects(id),
    patient_id      INTEGER REFERENCES patients(id),
    started_at_ms   INTEGER NOT NULL,
    ended_at_ms     INTEGER,
    end_reason      TEXT,
    peak_current_ma INTEGER,
    slip_count      INTEGER,
    settings_json   TEXT    NOT NULL
);

CREATE TABLE grasp_events (
    id         INTEGER PRIMARY KEY,
    grasp_id   INTEGER NOT NULL REFERENCES grasps(id),
    at_ms      INTEGER NOT NULL,
    kind       TEXT    NOT NULL,
    message    TEXT    NOT NULL,
    current_ma INTEGER
);
CREATE INDEX grasp_events_by_grasp ON grasp_events (grasp_id, id);

-- The therapist's verdict on one grasp.
CREATE TABLE trials (
    id            INTEGER PRIMARY KEY,
    grasp_id      INTEGER NOT NULL UNIQUE REFERENCES grasps(id),
    object_id     INTEGER NOT NULL REFERENCES objects(id),
    patient_id    INTEGER REFERENCES patients(id),
    outcome       TEXT    NOT NULL CHECK (outcome IN ('success', 'failure')),
    notes         TEXT    NOT NULL DEFAULT '',
    created_at_ms INTEGER NOT NULL
);
CREATE INDEX trials_by_object ON trials (object_id);

-- The therapist's grasp settings, kept across restarts (a single row).
CREATE TABLE settings (
    id            INTEGER PRIMARY KEY CHECK (id = 1),
    json          TEXT    NOT NULL,
    updated_at_ms INTEGER NOT NULL
);
