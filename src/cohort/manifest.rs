//! Manifest rows (one per subject, from its `record.json`), the sweep's
//! gates applied to them, and the CSV/JSON manifest files.
//!
//! A row is always built from the subject's record as `record.json` holds
//! it, whether the subject was generated in this run or found finished by a
//! resumed one, so both give the same row. Timings are the only fields that differ between two runs
//! of the same sweep; they come last in the CSV and sit under `timings` in
//! the JSON.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::config::Gates;
use crate::base::anatomy::Diagnosis;
use crate::base::error::{Error, Result};
use crate::base::fsutil::write_atomic;
use crate::generate::{StructureRecord, SubjectRecord, SubjectTimes};

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct ManifestRow {
    pub subject: String,
    /// Requested type.
    #[serde(rename = "type", with = "crate::base::anatomy::diagnosis_text")]
    pub type_: Diagnosis,
    pub index: usize,
    pub passed: bool,
    /// Why the subject failed (gates, or the error that stopped it).
    pub failures: Vec<String>,
    /// `None` when the subject failed before it was diagnosed (`""` in the files).
    #[serde(with = "crate::base::anatomy::optional_diagnosis_text")]
    pub diagnosed: Option<Diagnosis>,
    pub diagnosis_matches: bool,
    /// Largest count of intersecting face pairs within one structure.
    pub max_pairs_within: usize,
    /// Largest count between two structures.
    pub max_pairs_between: usize,
    pub inverted_tets: usize,
    /// Crossing face pairs in the patch complex of a conforming volume
    /// (`None`: per-structure volumes).
    #[serde(default)]
    pub complex_crossings: Option<usize>,
    /// Smallest flow Jacobian (pushed tet volume / template tet volume).
    pub min_flow_jacobian: Option<f64>,
    /// Smallest scaled Jacobian (element quality) of any volume tet.
    pub min_scaled_jacobian: Option<f64>,
    pub surface_vertices: usize,
    pub tets: usize,
    /// Per structure: surface faces, and those in an intersecting pair
    /// within the structure (the paper's Table 4 counts these).
    pub structures: Vec<StructureFaces>,
    /// Paths relative to the sweep's output folder.
    pub files: Vec<String>,
    pub timings: Option<SubjectTimes>,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct StructureFaces {
    pub name: String,
    pub faces: usize,
    pub intersected_faces: usize,
    /// The surface's genus (a wall's holes); absent in manifests older
    /// than this field and for a surface that is not a closed manifold.
    #[serde(default)]
    pub genus: Option<u32>,
}

/// Smallest finite value of `of` over the record's structures (a value
/// JSON cannot hold, such as the NaN of a structure without tets, is
/// skipped).
fn min_over_structures(
    r: &SubjectRecord,
    of: impl Fn(&StructureRecord) -> Option<f64>,
) -> Option<f64> {
    r.structures
        .iter()
        .filter_map(of)
        .filter(|x| x.is_finite())
        .reduce(f64::min)
}

impl ManifestRow {
    /// The row of a subject from its record, judged by `gates`.
    pub fn from_record(record: &SubjectRecord, gates: &Gates) -> ManifestRow {
        let structures = &record.structures;
        let closed = structures.iter().all(|s| s.closed_manifold);
        let mut row = ManifestRow {
            subject: record.subject.clone(),
            type_: record.requested,
            index: record.index,
            passed: false,
            failures: Vec::new(),
            diagnosed: Some(record.diagnosed),
            diagnosis_matches: record.diagnosis_matches,
            max_pairs_within: structures
                .iter()
                .map(|s| s.intersecting_pairs)
                .max()
                .unwrap_or(0),
            max_pairs_between: record
                .between
                .iter()
                .map(|p| p.intersecting_pairs)
                .max()
                .unwrap_or(0),
            inverted_tets: record.inverted_tets,
            complex_crossings: record.volume.as_ref().map(|v| v.complex_crossings),
            min_flow_jacobian: match &record.volume {
                Some(v) => Some(v.jacobian.min).filter(|j| j.is_finite()),
                None => min_over_structures(record, |s| s.jacobian.as_ref().map(|j| j.min)),
            },
            min_scaled_jacobian: min_over_structures(record, |s| {
                s.quality.as_ref().map(|q| q.scaled_jacobian.min)
            }),
            surface_vertices: structures.iter().map(|s| s.vertices).sum(),
            tets: structures.iter().map(|s| s.tets).sum(),
            structures: structures
                .iter()
                .map(|s| StructureFaces {
                    name: s.name.clone(),
                    faces: s.faces,
                    intersected_faces: s.intersected_faces,
                    genus: s.genus,
                })
                .collect(),
            files: record
                .files
                .iter()
                .map(|f| format!("{}/{f}", record.subject))
                .collect(),
            timings: Some(record.timings.clone()),
        };
        if !closed {
            row.failures
                .push("a surface is not a closed, consistently oriented 2-manifold".into());
        }
        row.apply_gates(gates);
        let flow = record.fluid_regions.as_deref();
        row.failures
            .extend(flow.and_then(crate::volume::validate::flow_gate_failure));
        row.passed = row.failures.is_empty();
        row
    }

    /// The row of a subject whose generation failed with `error`.
    pub fn failed(subject: &str, type_: &Diagnosis, index: usize, error: &str) -> ManifestRow {
        ManifestRow {
            subject: subject.to_string(),
            type_: *type_,
            index,
            passed: false,
            failures: vec![format!("error: {error}")],
            diagnosed: None,
            diagnosis_matches: false,
            max_pairs_within: 0,
            max_pairs_between: 0,
            inverted_tets: 0,
            complex_crossings: None,
            min_flow_jacobian: None,
            min_scaled_jacobian: None,
            surface_vertices: 0,
            tets: 0,
            structures: Vec::new(),
            files: Vec::new(),
            timings: None,
        }
    }

    /// The genus of the myocardium's surface, when measured.
    fn myocardium_genus(&self) -> Option<u32> {
        let myo = crate::base::anatomy::Structure::Myo.name();
        self.structures.iter().find(|s| s.name == myo)?.genus
    }

    fn apply_gates(&mut self, g: &Gates) {
        let myocardium_genus = self.myocardium_genus();
        let mut fail = |why: String| self.failures.push(why);
        if self.max_pairs_within > g.max_intersecting_pairs_within {
            fail(format!(
                "{} intersecting face pairs within a structure (gate {})",
                self.max_pairs_within, g.max_intersecting_pairs_within
            ));
        }
        if let Some(max) = g
            .max_intersecting_pairs_between
            .filter(|&m| self.max_pairs_between > m)
        {
            fail(format!(
                "{} intersecting face pairs between two structures (gate {max})",
                self.max_pairs_between
            ));
        }
        if let Some(min) = g.min_scaled_jacobian {
            match self.min_scaled_jacobian {
                Some(j) if j >= min => {}
                Some(j) => fail(format!("smallest scaled Jacobian {j} (gate {min})")),
                None => fail(format!("no scaled Jacobian measured (gate {min})")),
            }
        }
        // A conforming volume is a solver input: 0 inverted tets and 0
        // crossings in its complex unless the config says otherwise.
        let conforming = self.complex_crossings.is_some();
        if let Some(c) = self
            .complex_crossings
            .filter(|&c| c > g.max_complex_crossings)
        {
            fail(format!(
                "{c} crossing face pairs in the patch complex (gate {})",
                g.max_complex_crossings
            ));
        }
        let inverted_gate = g.max_inverted_tets.or(conforming.then_some(0));
        if let Some(max) = inverted_gate.filter(|&m| self.inverted_tets > m) {
            fail(format!(
                "{} inverted pushed tets (gate {max})",
                self.inverted_tets
            ));
        }
        if let Some(max) = g.max_myocardium_genus {
            match myocardium_genus {
                Some(genus) if genus <= max => {}
                Some(genus) => fail(format!(
                    "myocardium of genus {genus}: a wall with holes (gate {max})"
                )),
                None => fail(format!("no myocardium genus measured (gate {max})")),
            }
        }
        if g.require_diagnosis && !self.diagnosis_matches {
            fail(format!(
                "diagnosed {} instead of {}",
                diagnosed_text(self.diagnosed),
                self.type_
            ));
        }
        self.passed = self.failures.is_empty();
    }
}

/// The manifest file (JSON): the sweep's identity and its rows in plan order.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Manifest {
    pub run_key: String,
    pub model: String,
    pub model_fingerprint: String,
    /// `Some((i, n))` for a shard's manifest, `None` for a whole sweep.
    pub shard: Option<(usize, usize)>,
    /// Subjects of the plan this manifest covers.
    pub planned: usize,
    pub rows: Vec<ManifestRow>,
}

impl Manifest {
    pub fn failed(&self) -> usize {
        self.rows.iter().filter(|r| !r.passed).count()
    }
}

const CSV_HEADER: &str = "subject,type,index,passed,failures,diagnosed,diagnosis_matches,max_pairs_within,max_pairs_between,\
inverted_tets,complex_crossings,min_flow_jacobian,min_scaled_jacobian,surface_vertices,tets,flow_s,untangle_s,validate_s,rasterize_s,diagnose_s,write_s,total_s\n";

fn opt(x: Option<f64>) -> String {
    x.map(|v| format!("{v:.6}")).unwrap_or_default()
}

/// CSV of the rows (failures joined by `; `, quoted).
pub fn csv(rows: &[ManifestRow]) -> String {
    let mut s = String::from(CSV_HEADER);
    for r in rows {
        let t = r.timings.as_ref();
        let times: Vec<String> = [
            t.map(|t| t.flow_s),
            t.map(|t| t.untangle_s),
            t.map(|t| t.validate_s),
            t.map(|t| t.rasterize_s),
            t.map(|t| t.diagnose_s),
            t.map(|t| t.write_s),
            t.map(|t| t.total_s),
        ]
        .iter()
        .map(|x| x.map(|v| format!("{v:.3}")).unwrap_or_default())
        .collect();
        s.push_str(&format!(
            "{},{},{},{},\"{}\",{},{},{},{},{},{},{},{},{},{},{}\n",
            r.subject,
            r.type_,
            r.index,
            r.passed,
            r.failures.join("; ").replace('"', "'"),
            diagnosed_text(r.diagnosed),
            r.diagnosis_matches,
            r.max_pairs_within,
            r.max_pairs_between,
            r.inverted_tets,
            r.complex_crossings.map_or(String::new(), |c| c.to_string()),
            opt(r.min_flow_jacobian),
            opt(r.min_scaled_jacobian),
            r.surface_vertices,
            r.tets,
            times.join(",")
        ));
    }
    s
}

/// Writes `<dir>/<stem>.json` and `<dir>/<stem>.csv` atomically, and for a
/// whole sweep (not a shard) `<dir>/report.md`.
pub fn write(dir: &Path, stem: &str, m: &Manifest) -> Result<()> {
    let json = serde_json::to_vec_pretty(m).expect("serialisable");
    write_atomic(&dir.join(format!("{stem}.json")), &json)?;
    write_atomic(&dir.join(format!("{stem}.csv")), csv(&m.rows).as_bytes())?;
    if m.shard.is_none() {
        write_atomic(&dir.join("report.md"), report_markdown(m).as_bytes())?;
    }
    Ok(())
}

pub fn read(path: &Path) -> Result<Manifest> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_slice(&bytes).map_err(|e| Error::format(path, e.to_string()))
}

/// A row's diagnosis as the files write it (empty when it has none).
fn diagnosed_text(d: Option<Diagnosis>) -> String {
    d.map_or_else(String::new, |d| d.to_string())
}

/// The rows' types in first-appearance order.
fn types_in_order(rows: &[ManifestRow]) -> Vec<Diagnosis> {
    let mut types: Vec<Diagnosis> = Vec::new();
    for r in rows {
        if !types.contains(&r.type_) {
            types.push(r.type_);
        }
    }
    types
}

/// Per type: subjects, passed, diagnosed as requested, subjects with an
/// inverted tet, the largest within-structure pair count, the smallest
/// flow Jacobian. Types in first-appearance order.
pub fn type_table(rows: &[ManifestRow]) -> String {
    let types = types_in_order(rows);
    let mut s = format!(
        "{:<16} {:>4} {:>7} {:>10} {:>9} {:>15} {:>9} {:>14}\n",
        "type", "n", "passed", "diagnosed", "inverted", "max pairs/str.", "min J", "max Myo genus"
    );
    for t in types {
        let rs: Vec<&ManifestRow> = rows.iter().filter(|r| r.type_ == t).collect();
        let t = t.to_string();
        let n = rs.len();
        let count = |f: &dyn Fn(&ManifestRow) -> bool| rs.iter().filter(|r| f(r)).count();
        let max_pairs = rs.iter().map(|r| r.max_pairs_within).max().unwrap_or(0);
        let min_j = rs
            .iter()
            .filter_map(|r| r.min_flow_jacobian)
            .fold(f64::INFINITY, f64::min);
        // A myocardium without holes has genus 0 (the wall a perforated
        // free wall would make riddled); "-" where no genus is known.
        let genus = rs
            .iter()
            .flat_map(|r| r.structures.iter().filter(|s| s.name == "Myo"))
            .filter_map(|s| s.genus)
            .max()
            .map_or("-".to_string(), |g| g.to_string());
        s.push_str(&format!(
            "{t:<16} {n:>4} {:>7} {:>9.0}% {:>9} {max_pairs:>15} {min_j:>9.3} {genus:>14}\n",
            count(&|r| r.passed),
            100.0 * count(&|r| r.diagnosis_matches) as f64 / n as f64,
            count(&|r| r.inverted_tets > 0),
        ));
    }
    s
}

/// The paper's Table 4 for one sweep: per structure, the percentage of
/// surface faces that intersect another face of the same structure, over
/// every subject of the sweep (and per type). Markdown.
pub fn intersected_faces_table(rows: &[ManifestRow]) -> String {
    let names: Vec<String> = crate::base::anatomy::Structure::ALL
        .iter()
        .map(|s| s.name().to_string())
        .collect();
    let mut out = format!(
        "| type | n | {} |\n|---|---|{}\n",
        names.join(" | "),
        "---|".repeat(names.len())
    );
    let types = types_in_order(rows);
    let line = |label: &str, rs: &[&ManifestRow]| {
        let cells: Vec<String> = names
            .iter()
            .map(|n| {
                let (f, i) = rs
                    .iter()
                    .flat_map(|r| r.structures.iter().filter(|s| &s.name == n))
                    .fold((0usize, 0usize), |(f, i), s| {
                        (f + s.faces, i + s.intersected_faces)
                    });
                if f == 0 {
                    "-".to_string()
                } else {
                    format!("{:.2} %", 100.0 * i as f64 / f as f64)
                }
            })
            .collect();
        format!("| {label} | {} | {} |\n", rs.len(), cells.join(" | "))
    };
    for t in &types {
        let rs: Vec<&ManifestRow> = rows.iter().filter(|r| r.type_ == *t).collect();
        out.push_str(&line(&t.to_string(), &rs));
    }
    let all: Vec<&ManifestRow> = rows.iter().collect();
    out.push_str(&line("all", &all));
    out
}

/// `report.md` of a sweep: gates, the per-type table, Table 4.
pub fn report_markdown(m: &Manifest) -> String {
    let failed = m.failed();
    format!(
        "# Sweep report\n\nModel `{}` (fingerprint `{}`), {} subjects, {} passed the gates, {failed} failed.\n\n\
         ## Per type\n\n```\n{}```\n\n\
         ## Intersected faces within each structure (the paper's Table 4)\n\n{}",
        m.model,
        &m.model_fingerprint[..16.min(m.model_fingerprint.len())],
        m.rows.len(),
        m.rows.len() - failed,
        type_table(&m.rows),
        intersected_faces_table(&m.rows)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row_with_myocardium_genus(genus: Option<u32>) -> ManifestRow {
        let mut row = ManifestRow::failed("s", &Diagnosis::NORMAL, 0, "");
        row.failures.clear();
        row.diagnosis_matches = true;
        row.structures = vec![StructureFaces {
            name: "Myo".into(),
            faces: 10,
            intersected_faces: 0,
            genus,
        }];
        row
    }

    #[test]
    fn the_genus_gate_fails_a_wall_with_holes_and_only_when_set() {
        let gate = Gates {
            max_myocardium_genus: Some(0),
            ..Gates::default()
        };
        for (genus, gates, passes) in [
            (Some(0), &gate, true),
            (Some(19), &gate, false),
            (None, &gate, false),
            (Some(19), &Gates::default(), true),
        ] {
            let mut row = row_with_myocardium_genus(genus);
            row.apply_gates(gates);
            assert_eq!(row.passed, passes, "{genus:?}: {:?}", row.failures);
        }
        let mut row = row_with_myocardium_genus(Some(19));
        row.apply_gates(&gate);
        assert!(row.failures[0].contains("genus 19"), "{:?}", row.failures);
    }
}
