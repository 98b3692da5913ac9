//! `models/checks.json`, read with the models folder: what each shipped file's calibrations were checked against
//! on DUT val (issue 44: every probability and interval served carries its calibration's provenance). The
//! reports that measure them write it (`scripts/conflicts_report.py --write`, `scripts/ellipses_report.py
//! --write`), each entry for one file version: a file that changed since shows no check, since none was made of it.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

pub const FILE: &str = "checks.json";

/// The checks of one file version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValChecks {
    /// The data checked on (`dut val`).
    pub checked_on: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub conflicts: Option<ConflictCheck>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ellipses: Option<EllipseCheck>,
}

/// The conflict probabilities against what happened (models/MODELS.md, "Conflicts"): the Brier skill against
/// always predicting the observed rate (above 0: better than it), calibrated and raw, and the AUC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConflictCheck {
    pub cases: u64,
    pub brier_skill: f64,
    pub brier_skill_raw: f64,
    pub auc: Option<f64>,
}

/// The share of true positions inside the 90% ellipses (models/MODELS.md, "Ellipses"): served, unscaled, and the
/// served step furthest from 0.9.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EllipseCheck {
    pub coverage_90: f64,
    pub coverage_90_unscaled: f64,
    pub worst_step: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Entry {
    version: String,
    #[serde(flatten)]
    checks: ValChecks,
}

/// The file's entries by model name.
#[derive(Debug, Default)]
pub struct Checks(BTreeMap<String, Entry>);

impl Checks {
    /// `dir/checks.json`; none when absent, and an unreadable one is logged and counts for none.
    pub fn read(dir: &Path) -> Checks {
        let path = dir.join(FILE);
        let Ok(text) = std::fs::read_to_string(&path) else { return Checks::default() };
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct File {
            models: BTreeMap<String, Entry>,
        }
        match serde_json::from_str::<File>(&text) {
            Ok(f) => Checks(f.models),
            Err(e) => {
                tracing::error!(checks = %path.display(), "{e}; no model shows the checks of its calibrations");
                Checks::default()
            }
        }
    }

    /// The checks made of model `name`'s file, if they were of its `version`.
    pub fn of(&self, name: &str, version: &str) -> Option<ValChecks> {
        self.0.get(name).filter(|e| e.version == version).map(|e| e.checks.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_check_holds_for_the_version_it_was_made_of_and_a_broken_file_counts_for_none() {
        let dir = tempfile::tempdir().unwrap();
        assert!(Checks::read(dir.path()).0.is_empty(), "absent");
        let entry = r#"{"version": "abc", "checked_on": "dut val", "ellipses": {"coverage_90": 0.9, "coverage_90_unscaled": 0.8, "worst_step": 0.86}}"#;
        std::fs::write(dir.path().join(FILE), format!(r#"{{"models": {{"m": {entry}}}}}"#)).unwrap();
        let checks = Checks::read(dir.path());
        let found = checks.of("m", "abc").unwrap();
        assert_eq!((found.ellipses.unwrap().coverage_90, found.conflicts), (0.9, None));
        assert_eq!(checks.of("m", "def"), None, "another version was not checked");
        std::fs::write(dir.path().join(FILE), r#"{"models": {"m": {"version": "abc"}}}"#).unwrap();
        assert!(Checks::read(dir.path()).0.is_empty(), "an entry without checked_on is refused, the whole file with it");
    }
}
