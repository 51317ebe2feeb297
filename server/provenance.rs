//! Which detectors judged a grasp, down to the bytes of their model files: the state, each
//! grasp's recording and its database row carry it, so a trial can always say which model
//! version decided it. Plain data, below every module that records or shows it.

use sha2::Digest;
use std::path::Path;

/// The detectors that judge a grasp and the exact files behind them: in the state, in each
/// grasp's recording and in its database row.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Provenance {
    /// The detector set by name (`baseline`, `model`, `timesformer`, `fused`).
    pub set: String,
    /// The touch and slip detectors by name.
    pub touch: String,
    pub slip: String,
    /// Each model file and sidecar loaded, in the set's order; none for the baselines.
    pub models: Vec<ModelFile>,
}

/// One file of the models folder, by its name and content.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ModelFile {
    pub file: String,
    /// SHA-256 of the file's bytes, in lower-case hex.
    pub sha256: String,
}

impl ModelFile {
    /// The file at `path`, named by its file name and hashed.
    pub fn hash(path: &Path) -> std::io::Result<ModelFile> {
        let bytes = std::fs::read(path)?;
        let sha256 = sha2::Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
        let file = path.file_name().unwrap_or_default().to_string_lossy().into_owned();
        Ok(ModelFile { file, sha256 })
    }
}
