//! Server-rendered pages (askama templates in `web/templates`).

use super::{AppError, AppState};
use askama::Template;
use askama_web::WebTemplate;
use axum::extract::State;

const VERSION: &str = env!("CARGO_PKG_VERSION");

#[derive(Template, WebTemplate)]
#[template(path = "dashboard.html")]
pub struct Dashboard {
    version: &'static str,
    sim: bool,
}

pub struct StatRow {
    pub name: String,
    pub attempts: i64,
    pub successes: i64,
    pub failures: i64,
    pub rate: String,
}

#[derive(Template, WebTemplate)]
#[template(path = "stats.html")]
pub struct StatsPage {
    version: &'static str,
    sim: bool,
    rows: Vec<StatRow>,
}

pub async fn dashboard(State(s): State<AppState>) -> Dashboard {
    Dashboard { version: VERSION, sim: s.sim.is_some() }
}

pub async fn stats(State(s): State<AppState>) -> Result<StatsPage, AppError> {
    let rows = s
        .store
        .object_stats()
        .await?
        .into_iter()
        .map(|o| StatRow {
            rate: o.success_rate.map(|r| format!("{:.0} %", r * 100.0)).unwrap_or_else(|| "—".into()),
            name: o.name,
            attempts: o.attempts,
            successes: o.successes,
            failures: o.failures,
        })
        .collect();
    Ok(StatsPage { version: VERSION, sim: s.sim.is_some(), rows })
}
