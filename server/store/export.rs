//! The clinic's records as CSV, one row a trial or a grasp, patients by their pseudonymous codes
//! only. The columns are documented in `docs/api.md` ("CSV exports") and are an interface:
//! new ones go at the end.

use super::{Result, Store};

/// `GET /api/v1/trials.csv`: one row per trial, oldest first.
pub const TRIAL_COLUMNS: [&str; 17] = [
    "trial_id",
    "grasp_id",
    "session_id",
    "patient",
    "object",
    "object_category",
    "ycb_id",
    "outcome",
    "started_at",
    "duration_ms",
    "end_reason",
    "peak_current_ma",
    "slip_count",
    "slip_reaction_ms",
    "logged_by",
    "detectors",
    "notes",
];

/// `GET /api/v1/grasps.csv`: one row per grasp, oldest first.
pub const GRASP_COLUMNS: [&str; 13] = [
    "grasp_id",
    "session_id",
    "patient",
    "object",
    "started_at",
    "ended_at",
    "end_reason",
    "peak_current_ma",
    "slip_count",
    "slip_reaction_ms",
    "trial_id",
    "outcome",
    "detectors",
];

/// A field as CSV writes it: quoted where it holds a comma, a quote or a line break; a field
/// that a spreadsheet would run as a formula (`=`, `+`, `-`, `@` first) gets a leading `'`.
fn field(v: &str) -> String {
    let v = match v.chars().next() {
        Some('=' | '+' | '-' | '@' | '\t' | '\r') if v.parse::<f64>().is_err() => format!("'{v}"),
        _ => v.to_string(),
    };
    if v.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", v.replace('"', "\"\""))
    } else {
        v
    }
}

fn line(out: &mut String, fields: &[String]) {
    let cells: Vec<String> = fields.iter().map(|f| field(f)).collect();
    out.push_str(&cells.join(","));
    out.push_str("\r\n");
}

/// Unix milliseconds as ISO 8601 UTC (`2026-12-25T09:30:00.250Z`).
pub fn iso(ms: i64) -> String {
    let t = time::OffsetDateTime::from_unix_timestamp_nanos(ms as i128 * 1_000_000)
        .unwrap_or(time::OffsetDateTime::UNIX_EPOCH);
    let (d, c) = (t.date(), t.time());
    format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z",
        d.year(),
        d.month() as u8,
        d.day(),
        c.hour(),
        c.minute(),
        c.second(),
        c.millisecond()
    )
}

fn opt<T: ToString>(v: Option<T>) -> String {
    v.map(|v| v.to_string()).unwrap_or_default()
}

/// The first slip event's time → the first force step after it, within a grasp: the reaction
/// as the event log has it (ms, to the log's millisecond).
const REACTION: &str = "(SELECT MIN(f.at_ms) - s.at_ms FROM grasp_events s JOIN grasp_events f \
     ON f.grasp_id = s.grasp_id AND f.kind = 'force_step' AND f.at_ms >= s.at_ms \
     WHERE s.grasp_id = g.id AND s.kind = 'slip' AND s.id = (SELECT MIN(id) FROM grasp_events \
     WHERE grasp_id = g.id AND kind = 'slip'))";

/// One trial as `trials.csv` has it.
#[derive(sqlx::FromRow)]
struct TrialRow {
    id: i64,
    grasp_id: i64,
    session_id: Option<i64>,
    patient: Option<String>,
    object: String,
    category: String,
    ycb_id: Option<String>,
    outcome: String,
    started_at_ms: i64,
    duration_ms: Option<i64>,
    end_reason: Option<String>,
    peak_current_ma: Option<i64>,
    slip_count: Option<i64>,
    reaction_ms: Option<i64>,
    logged_by: Option<String>,
    detectors: Option<String>,
    notes: String,
}

impl Store {
    /// Every trial as CSV ([`TRIAL_COLUMNS`]), and how many rows.
    pub async fn trials_csv(&self) -> Result<(String, usize)> {
        let rows: Vec<TrialRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
            "SELECT t.id, t.grasp_id, t.session_id, p.code AS patient, o.name AS object, o.category, o.ycb_id, \
             t.outcome, g.started_at_ms, g.ended_at_ms - g.started_at_ms AS duration_ms, g.end_reason, \
             g.peak_current_ma, g.slip_count, {REACTION} AS reaction_ms, t.logged_by, g.detectors, t.notes \
             FROM trials t JOIN grasps g ON g.id = t.grasp_id JOIN objects o ON o.id = t.object_id \
             LEFT JOIN patients p ON p.id = t.patient_id ORDER BY t.id"
        )))
        .fetch_all(&self.pool)
        .await?;
        let mut out = String::new();
        line(&mut out, &TRIAL_COLUMNS.map(String::from));
        for r in &rows {
            line(
                &mut out,
                &[
                    r.id.to_string(),
                    r.grasp_id.to_string(),
                    opt(r.session_id),
                    opt(r.patient.clone()),
                    r.object.clone(),
                    r.category.clone(),
                    opt(r.ycb_id.clone()),
                    r.outcome.clone(),
                    iso(r.started_at_ms),
                    opt(r.duration_ms),
                    opt(r.end_reason.clone()),
                    opt(r.peak_current_ma),
                    opt(r.slip_count),
                    opt(r.reaction_ms),
                    opt(r.logged_by.clone()),
                    opt(r.detectors.clone()),
                    r.notes.clone(),
                ],
            );
        }
        Ok((out, rows.len()))
    }

    /// Every grasp as CSV ([`GRASP_COLUMNS`]), and how many rows.
    pub async fn grasps_csv(&self) -> Result<(String, usize)> {
        type Row = (
            i64,
            Option<i64>,
            Option<String>,
            Option<String>,
            i64,
            Option<i64>,
            Option<String>,
            Option<i64>,
            Option<i64>,
            Option<i64>,
            Option<i64>,
            Option<String>,
            Option<String>,
        );
        let rows: Vec<Row> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
            "SELECT g.id, g.session_id, p.code, o.name, g.started_at_ms, g.ended_at_ms, g.end_reason, \
             g.peak_current_ma, g.slip_count, {REACTION}, t.id, t.outcome, g.detectors \
             FROM grasps g LEFT JOIN trials t ON t.grasp_id = g.id LEFT JOIN objects o ON o.id = g.object_id \
             LEFT JOIN patients p ON p.id = g.patient_id ORDER BY g.id"
        )))
        .fetch_all(&self.pool)
        .await?;
        let mut out = String::new();
        line(&mut out, &GRASP_COLUMNS.map(String::from));
        for r in &rows {
            line(
                &mut out,
                &[
                    r.0.to_string(),
                    opt(r.1),
                    opt(r.2.clone()),
                    opt(r.3.clone()),
                    iso(r.4),
                    opt(r.5.map(iso)),
                    opt(r.6.clone()),
                    opt(r.7),
                    opt(r.8),
                    opt(r.9),
                    opt(r.10),
                    opt(r.11.clone()),
                    opt(r.12.clone()),
                ],
            );
        }
        Ok((out, rows.len()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_are_quoted_and_formulas_defused() {
        assert_eq!(field("plain"), "plain");
        assert_eq!(field("a,b"), "\"a,b\"");
        assert_eq!(field("say \"hi\""), "\"say \"\"hi\"\"\"");
        assert_eq!(field("=HYPERLINK(\"x\")"), "\"'=HYPERLINK(\"\"x\"\")\"");
        assert_eq!(field("-12.5"), "-12.5", "a negative number stays a number");
        assert_eq!(iso(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(iso(1_798_191_000_250), "2026-12-25T09:30:00.250Z");
    }
}
