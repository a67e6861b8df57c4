//! The sweep config (`SWEEP.toml`): model, types and counts, codes, outputs,
//! template options and gates, read strictly (unknown keys are errors, so a
//! misspelt gate cannot silently switch itself off). Relative paths are
//! relative to the config file's folder, so a config works from any
//! working directory (a cluster job's, for one).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::base::anatomy::Diagnosis;
use crate::base::error::{Error, Result};
use crate::generate::{CodeSource, GenerateOptions, TemplateOptions};
use crate::mesh::io::OutputOptions;
use crate::volume::per_structure::MeshingOptions;

/// Most subjects one sweep may ask for (its plan and manifest are held in
/// memory, a few kB each).
pub use crate::generate::MAX_SUBJECTS;

/// Config keys (`table.key` for a table's) that decide no subject's files,
/// left out of [`SweepConfig::run_key`]: where the sweep and its template
/// cache live, how many run at once, which types (a subject's folder name
/// holds its type and index), the gates (they judge, not make), and the
/// contact sheet (a sweep-level picture).
pub const NOT_IN_RUN_KEY: &[&str] = &[
    "model",
    "out",
    "threads",
    "types",
    "gates",
    "template.cache",
    "outputs.contact_sheet",
    "outputs.contact_sheet_columns",
];

#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SweepConfig {
    /// Model directory written by `chdmesh train`.
    pub model: PathBuf,
    /// Output folder: one folder per subject, the manifests, the contact sheet.
    pub out: PathBuf,
    /// Code seed: subject i of a sweep with seed S always gets the same code
    /// (whatever its type, shard or thread).
    #[serde(default)]
    pub seed: u64,
    /// `training-stats`, `training-span`, `prior`, `subject:NAME` or `file:CODES.safetensors`.
    #[serde(default = "default_code")]
    pub code: String,
    #[serde(default = "one")]
    pub sigma: f64,
    /// With a `file:` code: write the subjects in the model's frame, not
    /// the fitted map's (see `generate --model-frame`).
    #[serde(default)]
    pub model_frame: bool,
    /// Subjects generated at once (0: one per core). The network runs with
    /// `cores / threads` torch threads per subject, so the two together fill
    /// the machine without oversubscribing it.
    #[serde(default)]
    pub threads: usize,
    pub types: Vec<TypeCount>,
    #[serde(default)]
    pub outputs: Outputs,
    #[serde(default)]
    pub template: TemplateSettings,
    #[serde(default)]
    pub gates: Gates,
}

/// `n` subjects of one type, code indices `first..first + n`.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TypeCount {
    #[serde(rename = "type", with = "crate::base::anatomy::diagnosis_text")]
    pub type_: Diagnosis,
    pub n: usize,
    #[serde(default)]
    pub first: usize,
}

#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Outputs {
    pub stl: bool,
    pub svmp: bool,
    /// `mesh.msh` per subject (Gmsh 4.1; conforming volumes).
    pub gmsh: bool,
    /// `opencarp/` per subject (with fibres; conforming volumes).
    pub opencarp: bool,
    /// Rule-based fibres per subject (`fibres.vtu`; conforming volumes).
    pub fibres: bool,
    /// How the fibres turn through the wall: `linear` or `bayer`.
    pub fibre_rule: crate::mesh::io::FibreRule,
    /// `contact-sheet.png`: every subject rendered, a row per type.
    pub contact_sheet: bool,
    /// Columns of the contact sheet (subjects shown per type).
    pub contact_sheet_columns: usize,
    /// Voxel size of each subject's rasterised label map (mm).
    pub raster_spacing_mm: f64,
    /// TetGen on each pushed surface instead of pushing the template's tets.
    pub retetrahedralize: bool,
    /// A conforming volume's caps: `flat` (moved onto their planes after
    /// the push) or `as-pushed`.
    pub caps: crate::volume::conforming::caps::CapPlanes,
    /// A synthetic image of each subject's label map (`image.nii.gz`): `ct` or `random`.
    pub image: Option<crate::synth::ImageMode>,
}

impl Default for Outputs {
    fn default() -> Self {
        Outputs {
            stl: false,
            svmp: false,
            gmsh: false,
            opencarp: false,
            fibres: false,
            fibre_rule: crate::mesh::io::FibreRule::Linear,
            contact_sheet: true,
            contact_sheet_columns: 10,
            raster_spacing_mm: 1.25,
            retetrahedralize: false,
            caps: crate::volume::conforming::caps::CapPlanes::Flat,
            image: None,
        }
    }
}

#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TemplateSettings {
    pub coarse: usize,
    pub levels: usize,
    pub target_edge_mm: f64,
    /// `conforming` (one multi-domain mesh, the default) or `per-structure`.
    pub volume: crate::volume::conforming::VolumeKind,
    /// Template cache (default: `$XDG_CACHE_HOME/chdmesh/templates`).
    pub cache: Option<PathBuf>,
}

impl Default for TemplateSettings {
    fn default() -> Self {
        let t = TemplateOptions::default();
        TemplateSettings {
            coarse: t.coarse,
            levels: t.levels,
            target_edge_mm: t.meshing.target_edge_mm,
            volume: crate::volume::conforming::VolumeKind::default(),
            cache: None,
        }
    }
}

/// What every subject must satisfy. A failed gate fails the subject and the
/// sweep's exit status, never the other subjects.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Gates {
    /// Most intersecting face pairs within any one structure's surface (default 0).
    pub max_intersecting_pairs_within: usize,
    /// Most intersecting face pairs between two structures (unset: reported only;
    /// neighbouring structures meshed separately share an interface).
    pub max_intersecting_pairs_between: Option<usize>,
    /// Smallest scaled Jacobian of any volume tet (unset: reported only).
    pub min_scaled_jacobian: Option<f64>,
    /// Most tets with a non-positive volume (unset: 0 for conforming volumes,
    /// after untangling; reported only for per-structure ones).
    pub max_inverted_tets: Option<usize>,
    /// Most crossing face pairs in a conforming volume's patch complex (default 0).
    pub max_complex_crossings: usize,
    /// The rasterised label map must be diagnosed as the requested type.
    pub require_diagnosis: bool,
    /// Largest genus of the myocardium's surface (0: a wall without holes;
    /// unset: reported only). A perforated wall leaks in a solid or EP
    /// model and is no anatomy.
    pub max_myocardium_genus: Option<u32>,
}

fn default_code() -> String {
    "training-stats".into()
}

fn one() -> f64 {
    1.0
}

/// `p` relative to `base` (unless absolute), without `.` components, so
/// printed paths stay readable (`base/./x` -> `base/x`); `.` when nothing
/// is left (a config in the current folder with `out = "."`).
fn relative_to(base: &Path, p: &Path) -> PathBuf {
    let joined = if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    };
    let path: PathBuf = joined
        .components()
        .filter(|c| !matches!(c, std::path::Component::CurDir))
        .collect();
    if path.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        path
    }
}

impl SweepConfig {
    /// Reads and checks `path`; relative paths become relative to its folder.
    pub fn load(path: &Path) -> Result<SweepConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut cfg: SweepConfig =
            toml::from_str(&text).map_err(|e| Error::format(path, e.to_string()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        let resolve = |p: &Path| relative_to(base, p);
        cfg.model = resolve(&cfg.model);
        cfg.out = resolve(&cfg.out);
        cfg.template.cache = cfg.template.cache.as_deref().map(resolve);
        cfg.check()
            .map_err(|e| Error::format(path, e.to_string()))?;
        Ok(cfg)
    }

    /// Values serde cannot check: types parse, counts, ranges, no type twice.
    pub fn check(&self) -> Result<()> {
        if self.types.is_empty() {
            return Err(Error::Invalid("no [[types]] entries".into()));
        }
        let mut seen = Vec::new();
        for t in &self.types {
            let d = t.type_;
            if t.n == 0 {
                return Err(Error::Invalid(format!(
                    "type {}: n must be at least 1",
                    t.type_
                )));
            }
            if seen.contains(&d) {
                return Err(Error::Invalid(format!("type {d} is listed twice")));
            }
            seen.push(d);
        }
        let total = self
            .types
            .iter()
            .try_fold(0usize, |acc, t| acc.checked_add(t.n));
        if total.is_none_or(|n| n > MAX_SUBJECTS) {
            return Err(Error::Invalid(format!(
                "the sweep asks for more than {MAX_SUBJECTS} subjects: split it into several configs"
            )));
        }
        crate::generate::flow::check_sigma(self.sigma)?;
        self.code.parse::<CodeSource>()?;
        if let Some(j) = self.gates.min_scaled_jacobian.filter(|j| !j.is_finite()) {
            return Err(Error::Invalid(format!(
                "gates: min_scaled_jacobian must be a finite number (got {j})"
            )));
        }
        let o = &self.outputs;
        crate::generate::check_raster_spacing(o.raster_spacing_mm, "outputs: raster_spacing_mm")?;
        if o.contact_sheet_columns == 0 {
            return Err(Error::Invalid(
                "outputs: contact_sheet_columns must be at least 1".into(),
            ));
        }
        self.template_options().check()?;
        let outputs = self.generate_options("")?.outputs;
        crate::volume::check_exports(&outputs, Some(self.template.volume))
    }

    pub fn diagnoses(&self) -> Vec<Diagnosis> {
        self.types.iter().map(|t| t.type_).collect()
    }

    pub fn template_options(&self) -> TemplateOptions {
        TemplateOptions {
            coarse: self.template.coarse,
            levels: self.template.levels,
            meshing: MeshingOptions {
                target_edge_mm: self.template.target_edge_mm,
                ..MeshingOptions::default()
            },
            conforming: self
                .template
                .volume
                .template_options(self.template.target_edge_mm),
        }
    }

    pub fn code_source(&self) -> CodeSource {
        self.code
            .parse::<CodeSource>()
            .expect("checked at load")
            .with_sigma(self.sigma)
    }

    /// The generation options of every subject, with `run_key` set to
    /// [`Self::run_key`] for `model_fingerprint` (an error: a `file:` code
    /// without its fit's placement, see [`CodeSource::placement`]).
    pub fn generate_options(&self, model_fingerprint: &str) -> Result<GenerateOptions> {
        if self.model_frame && !matches!(self.code_source(), CodeSource::File(_)) {
            return Err(Error::Invalid(
                "model_frame applies to a file: code only (other codes have no patient frame)"
                    .into(),
            ));
        }
        let placement = self.code_source().placement(self.model_frame)?;
        Ok(GenerateOptions {
            code: self.code_source(),
            placement,
            seed: self.seed,
            raster_spacing_mm: self.outputs.raster_spacing_mm,
            outputs: OutputOptions {
                stl: self.outputs.stl,
                svmp: self.outputs.svmp,
                gmsh: self.outputs.gmsh,
                opencarp: self.outputs.opencarp,
                fibres: self.outputs.fibres,
                fibre_rule: self.outputs.fibre_rule,
            },
            retetrahedralize: self.outputs.retetrahedralize,
            cap_planes: self.outputs.caps,
            image: self.outputs.image,
            run_key: self.run_key(model_fingerprint, placement.as_ref()),
            ..GenerateOptions::default()
        })
    }

    /// SHA-256 of everything that decides a subject's files besides its type
    /// and index (which its folder name holds): the config as serialised,
    /// less [`NOT_IN_RUN_KEY`], with the model's fingerprint for its path,
    /// the template options as the library resolves them (defaults the
    /// config does not name included) and the fit's placement of a `file:`
    /// code. A new config field is in the key unless it is listed there, so
    /// none can be forgotten; changing a gate re-judges finished subjects
    /// without redoing them.
    pub fn run_key(
        &self,
        model_fingerprint: &str,
        placement: Option<&crate::model::fit::PlacementRecord>,
    ) -> String {
        let mut config = serde_json::to_value(self).expect("a sweep config serialises");
        for path in NOT_IN_RUN_KEY {
            let (parent, key) = match path.split_once('.') {
                Some((table, key)) => (config.get_mut(table), key),
                None => (Some(&mut config), *path),
            };
            if let Some(serde_json::Value::Object(m)) = parent {
                m.remove(key);
            }
        }
        let key = serde_json::json!({
            "config": config,
            "model_fingerprint": model_fingerprint,
            "template_options": self.template_options().key_text(),
            "placement": placement,
        });
        let text = format!("chdmesh-sweep-v2\n{key}");
        format!("{:x}", Sha256::digest(text.as_bytes()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(extra: &str) -> SweepConfig {
        let text =
            format!("model = \"m\"\nout = \"o\"\n{extra}\n[[types]]\ntype = \"Normal\"\nn = 1\n");
        toml::from_str(&text).unwrap()
    }

    /// Every setting that decides a subject's files changes the run key;
    /// the ones listed in NOT_IN_RUN_KEY do not.
    #[test]
    fn relative_paths_resolve_against_the_configs_folder() {
        assert_eq!(relative_to(Path::new(""), Path::new(".")), Path::new("."));
        assert_eq!(
            relative_to(Path::new("a/b"), Path::new("./x")),
            Path::new("a/b/x")
        );
        assert_eq!(
            relative_to(Path::new("a"), Path::new("/abs/y")),
            Path::new("/abs/y")
        );
    }

    #[test]
    fn the_run_key_holds_every_setting_that_makes_files() {
        let base = config("").run_key("fp", None);
        assert_eq!(base, config("").run_key("fp", None), "deterministic");
        assert_ne!(base, config("").run_key("other model", None));
        for changed in [
            "seed = 1",
            "code = \"prior\"",
            "sigma = 0.5",
            "[template]\ncoarse = 16",
            "[template]\nlevels = 1",
            "[template]\ntarget_edge_mm = 3.0",
            "[template]\nvolume = \"per-structure\"",
            "[outputs]\nstl = true",
            "[outputs]\nsvmp = true",
            "[outputs]\ngmsh = true",
            "[outputs]\nopencarp = true",
            "[outputs]\nfibres = true",
            "[outputs]\nfibre_rule = \"bayer\"",
            "[outputs]\nraster_spacing_mm = 2.0",
            "[outputs]\nretetrahedralize = true",
            "[outputs]\ncaps = \"as-pushed\"",
            "[outputs]\nimage = \"ct\"",
        ] {
            assert_ne!(config(changed).run_key("fp", None), base, "{changed}");
        }
        for same in [
            "threads = 3",
            "[template]\ncache = \"elsewhere\"",
            "[outputs]\ncontact_sheet = false",
            "[outputs]\ncontact_sheet_columns = 3",
            "[gates]\nrequire_diagnosis = true",
        ] {
            assert_eq!(config(same).run_key("fp", None), base, "{same}");
        }
        let mut more = config("");
        more.types[0].n = 5;
        more.out = "elsewhere".into();
        assert_eq!(more.run_key("fp", None), base);
    }
}
