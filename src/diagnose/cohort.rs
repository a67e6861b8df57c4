//! The cohort diagnosis report (`chdmesh diagnose --cohort`): every subject
//! of a cohort folder diagnosed against its table.

use crate::base::anatomy::{Diagnosis, Structure};
use crate::base::error::Result;
use crate::base::fsutil::write_atomic;
use crate::diagnose::{analyse, TopologyReport};
use crate::labelmap::dataset::{CohortDir, CohortRow, Split};

/// The cohort diagnosis report's files (written into the cohort folder).
pub const DIAGNOSE_REPORT_CSV: &str = "diagnose_report.csv";
pub const DIAGNOSE_REPORT_JSON: &str = "diagnose_report.json";

/// One subject of `diagnose --cohort`: its table row and what the
/// topology checker reads from its label map.
pub struct DiagnosedSubject {
    pub row: CohortRow,
    pub truth: Diagnosis,
    pub report: TopologyReport,
}

impl DiagnosedSubject {
    /// The checker's diagnosis is the table's.
    pub fn matches(&self) -> bool {
        self.report.is(&self.truth)
    }
}

/// Diagnoses every subject of a cohort folder (in parallel) against its
/// table, and writes [`DIAGNOSE_REPORT_CSV`] and [`DIAGNOSE_REPORT_JSON`]
/// into the folder. `progress` is called with (done, total).
pub fn diagnose_cohort(
    folder: &CohortDir,
    min_contact_mm2: f64,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<DiagnosedSubject>> {
    use rayon::prelude::*;
    let rows = folder.read_table()?;
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<DiagnosedSubject> = rows
        .par_iter()
        .map(|row| {
            let map = folder.read_subject(&row.subject)?;
            let report = analyse(&map, min_contact_mm2);
            progress(
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                rows.len(),
            );
            Ok(DiagnosedSubject {
                truth: row.diagnosis,
                row: row.clone(),
                report,
            })
        })
        .collect::<Result<_>>()?;
    write_atomic(
        &folder.root().join(DIAGNOSE_REPORT_CSV),
        diagnose_csv(&results).as_bytes(),
    )?;
    let json: Vec<serde_json::Value> = results
        .iter()
        .map(|r| {
            serde_json::json!({
                "subject": r.row.subject,
                "split": split_name(r.row.split),
                "truth": r.truth.to_string(),
                "report": r.report,
            })
        })
        .collect();
    write_atomic(
        &folder.root().join(DIAGNOSE_REPORT_JSON),
        &serde_json::to_vec_pretty(&json)?,
    )?;
    Ok(results)
}

/// A split as the table writes it (empty when there is none).
fn split_name(s: Option<Split>) -> &'static str {
    s.map_or("", Split::name)
}

fn diagnose_csv(results: &[DiagnosedSubject]) -> String {
    use Structure::*;
    let mut csv = String::from(
        "subject,split,truth,diagnosed,match,LV_RV_mm2,LA_RA_mm2,aorta_from,pulmonary_from\n",
    );
    let join = |v: &[Structure]| v.iter().map(|x| x.name()).collect::<Vec<_>>().join("+");
    for r in results {
        csv.push_str(&format!(
            "{},{},{},{},{},{:.1},{:.1},{},{}\n",
            r.row.subject,
            split_name(r.row.split),
            r.truth,
            r.report.diagnosis_text(),
            r.matches(),
            r.report.contact(LV, RV),
            r.report.contact(LA, RA),
            join(&r.report.aorta_from),
            join(&r.report.pulmonary_from)
        ));
    }
    csv
}
