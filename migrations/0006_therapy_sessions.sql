-- Therapy sessions: a therapist's time with one patient on this finger. Grasps started and trials
-- logged while one is open belong to it. `therapist` is the account that opened it, by name (an
-- account may be removed later; the record keeps who it was).
CREATE TABLE therapy_sessions (
    id            INTEGER PRIMARY KEY,
    patient_id    INTEGER NOT NULL REFERENCES patients(id),
    therapist     TEXT    NOT NULL,
    affected_side TEXT    NOT NULL CHECK (affected_side IN ('left', 'right')),
    notes         TEXT    NOT NULL DEFAULT '',
    started_at_ms INTEGER NOT NULL,
    ended_at_ms   INTEGER
);
-- At most one session is open at a time.
CREATE UNIQUE INDEX therapy_sessions_one_open ON therapy_sessions ((ended_at_ms IS NULL)) WHERE ended_at_ms IS NULL;
CREATE INDEX therapy_sessions_by_patient ON therapy_sessions (patient_id, started_at_ms);

ALTER TABLE grasps ADD COLUMN session_id INTEGER REFERENCES therapy_sessions(id);
ALTER TABLE trials ADD COLUMN session_id INTEGER REFERENCES therapy_sessions(id);
-- The account that logged the trial (NULL for trials logged before accounts named them).
ALTER TABLE trials ADD COLUMN logged_by TEXT;

-- What kind of object, and its id in the YCB object set where it has one (e.g. `011_banana`).
ALTER TABLE objects ADD COLUMN category TEXT NOT NULL DEFAULT '';
ALTER TABLE objects ADD COLUMN ycb_id TEXT;
