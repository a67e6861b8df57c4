//! Anatomy conventions: the one source of truth for structures, label orders,
//! CHD types, the diagnosis vector and the millimetre <-> network-cube mapping.
//!
//! Internal order is ImageCHD/SDF4CHD: 1 LV, 2 RV, 3 LA, 4 RA, 5 Myo, 6 Ao, 7 PA
//! (0 is background). Every other module speaks in [`Structure`] and internal
//! labels; conversions to other conventions happen only at file boundaries.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

use crate::base::error::{Error, Result};

/// The seven whole-heart structures, in internal (ImageCHD) order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Structure {
    LV,
    RV,
    LA,
    RA,
    Myo,
    Ao,
    PA,
}

impl Structure {
    pub const ALL: [Structure; 7] = [
        Structure::LV,
        Structure::RV,
        Structure::LA,
        Structure::RA,
        Structure::Myo,
        Structure::Ao,
        Structure::PA,
    ];
    /// Number of structures (the model's occupancy channels).
    pub const COUNT: usize = 7;

    /// Internal label value, 1..=7.
    pub fn label(self) -> u8 {
        self as u8 + 1
    }

    /// Zero-based channel index (label - 1).
    pub fn index(self) -> usize {
        self as usize
    }

    pub fn from_label(label: u8) -> Option<Structure> {
        match label {
            1..=7 => Some(Structure::ALL[label as usize - 1]),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Structure::LV => "LV",
            Structure::RV => "RV",
            Structure::LA => "LA",
            Structure::RA => "RA",
            Structure::Myo => "Myo",
            Structure::Ao => "Ao",
            Structure::PA => "PA",
        }
    }

    pub fn long_name(self) -> &'static str {
        match self {
            Structure::LV => "left ventricle",
            Structure::RV => "right ventricle",
            Structure::LA => "left atrium",
            Structure::RA => "right atrium",
            Structure::Myo => "myocardium",
            Structure::Ao => "aorta",
            Structure::PA => "pulmonary artery",
        }
    }

    /// Blood pools are all structures except the myocardium.
    pub fn is_blood_pool(self) -> bool {
        self != Structure::Myo
    }

    /// Display colour (RGB), shared by every picture the tool draws.
    pub fn color(self) -> [u8; 3] {
        match self {
            Structure::LV => [220, 50, 47],
            Structure::RV => [38, 139, 210],
            Structure::LA => [255, 150, 120],
            Structure::RA => [120, 190, 255],
            Structure::Myo => [200, 170, 60],
            Structure::Ao => [170, 40, 140],
            Structure::PA => [40, 170, 120],
        }
    }
}

impl fmt::Display for Structure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Structure {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Structure::ALL
            .into_iter()
            .find(|x| x.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| {
                Error::Parse(format!(
                    "unknown structure '{s}' (expected one of LV, RV, LA, RA, Myo, Ao, PA)"
                ))
            })
    }
}

/// Label conventions found in the wild. Files are converted to the internal
/// order on reading and from it on writing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LabelConvention {
    /// 1 LV, 2 RV, 3 LA, 4 RA, 5 Myo, 6 Ao, 7 PA (internal).
    #[default]
    ImageChd,
    /// 1 Myo, 2 LA, 3 LV, 4 RA, 5 RV, 6 Ao, 7 PA.
    Mmwhs,
    /// Raw MMWHS intensities: 205 Myo, 420 LA, 500 LV, 550 RA, 600 RV, 820 Ao, 850 PA.
    MmwhsRaw,
}

impl LabelConvention {
    pub const ALL: [LabelConvention; 3] = [
        LabelConvention::ImageChd,
        LabelConvention::Mmwhs,
        LabelConvention::MmwhsRaw,
    ];

    pub fn name(self) -> &'static str {
        match self {
            LabelConvention::ImageChd => "imagechd",
            LabelConvention::Mmwhs => "mmwhs",
            LabelConvention::MmwhsRaw => "mmwhs-raw",
        }
    }

    /// The file value that stands for `s` in this convention.
    pub fn value_of(self, s: Structure) -> i64 {
        use Structure::*;
        match self {
            LabelConvention::ImageChd => s.label() as i64,
            LabelConvention::Mmwhs => match s {
                Myo => 1,
                LA => 2,
                LV => 3,
                RA => 4,
                RV => 5,
                Ao => 6,
                PA => 7,
            },
            LabelConvention::MmwhsRaw => match s {
                Myo => 205,
                LA => 420,
                LV => 500,
                RA => 550,
                RV => 600,
                Ao => 820,
                PA => 850,
            },
        }
    }

    /// Internal label (0..=7) for a file value, or `None` if the value is outside the convention.
    pub fn to_internal(self, value: i64) -> Option<u8> {
        if value == 0 {
            return Some(0);
        }
        Structure::ALL
            .into_iter()
            .find(|&s| self.value_of(s) == value)
            .map(Structure::label)
    }

    /// File value for an internal label (0..=7).
    pub fn from_internal(self, label: u8) -> i64 {
        Structure::from_label(label).map_or(0, |s| self.value_of(s))
    }
}

impl FromStr for LabelConvention {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().replace('_', "-").as_str() {
            "imagechd" | "sdf4chd" | "internal" => Ok(LabelConvention::ImageChd),
            "mmwhs" => Ok(LabelConvention::Mmwhs),
            "mmwhs-raw" | "mmwhsraw" | "raw" => Ok(LabelConvention::MmwhsRaw),
            _ => Err(Error::Parse(format!(
                "unknown label convention '{s}' (expected imagechd, mmwhs or mmwhs-raw)"
            ))),
        }
    }
}

impl fmt::Display for LabelConvention {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The six defects, in the reference's diagnosis-vector order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Defect {
    ASD,
    VSD,
    DORV,
    PuA,
    ToF,
    TGA,
}

impl Defect {
    /// Order of the diagnosis vector: [ASD, VSD, DORV, PuA, ToF, TGA].
    pub const ALL: [Defect; 6] = [
        Defect::ASD,
        Defect::VSD,
        Defect::DORV,
        Defect::PuA,
        Defect::ToF,
        Defect::TGA,
    ];
    pub const COUNT: usize = 6;

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            Defect::ASD => "ASD",
            Defect::VSD => "VSD",
            Defect::DORV => "DORV",
            Defect::PuA => "PuA",
            Defect::ToF => "ToF",
            Defect::TGA => "TGA",
        }
    }

    pub fn long_name(self) -> &'static str {
        match self {
            Defect::ASD => "atrial septal defect",
            Defect::VSD => "ventricular septal defect",
            Defect::DORV => "double outlet right ventricle",
            Defect::PuA => "pulmonary atresia",
            Defect::ToF => "tetralogy of Fallot",
            Defect::TGA => "transposition of the great arteries",
        }
    }
}

impl fmt::Display for Defect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A diagnosis: one weight in [0, 1] per defect, in [`Defect::ALL`] order.
/// Binary vectors are CHD types (`VSD+PuA`); fractional ones are the
/// intermediate states used for interpolation. All zeros is Normal.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct Diagnosis(pub [f32; Defect::COUNT]);

impl Diagnosis {
    pub const NORMAL: Diagnosis = Diagnosis([0.0; Defect::COUNT]);

    pub fn from_defects(defects: &[Defect]) -> Diagnosis {
        let mut v = [0.0; Defect::COUNT];
        for d in defects {
            v[d.index()] = 1.0;
        }
        Diagnosis(v)
    }

    /// Builds a diagnosis from weights, each of which must lie in [0, 1].
    pub fn from_weights(weights: [f32; Defect::COUNT]) -> Result<Diagnosis> {
        for (d, w) in Defect::ALL.iter().zip(weights) {
            if !(0.0..=1.0).contains(&w) {
                return Err(Error::Parse(format!(
                    "diagnosis weight for {d} is {w}, outside [0, 1]"
                )));
            }
        }
        Ok(Diagnosis(weights))
    }

    pub fn has(&self, d: Defect) -> bool {
        self.0[d.index()] >= 0.5
    }

    pub fn weight(&self, d: Defect) -> f32 {
        self.0[d.index()]
    }

    pub fn is_binary(&self) -> bool {
        self.0.iter().all(|&w| w == 0.0 || w == 1.0)
    }

    pub fn is_normal(&self) -> bool {
        self.0.iter().all(|&w| w == 0.0)
    }

    /// Defects present (weight >= 0.5), in vector order.
    pub fn defects(&self) -> Vec<Defect> {
        Defect::ALL.into_iter().filter(|&d| self.has(d)).collect()
    }

    /// Linear interpolation between two diagnoses (t in [0, 1]).
    pub fn lerp(&self, other: &Diagnosis, t: f32) -> Diagnosis {
        let mut v = [0.0; Defect::COUNT];
        for (i, x) in v.iter_mut().enumerate() {
            *x = (1.0 - t) * self.0[i] + t * other.0[i];
        }
        Diagnosis(v)
    }

    /// The 0/1 vector as f32, the type encoder's input.
    pub fn vector(&self) -> [f32; Defect::COUNT] {
        self.0
    }
}

impl fmt::Display for Diagnosis {
    /// Binary vectors print as type strings (`Normal`, `VSD+PuA`, in vector
    /// order); fractional ones as `ASD=0.25+VSD=1`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_normal() {
            return f.write_str("Normal");
        }
        let parts: Vec<String> = Defect::ALL
            .iter()
            .filter(|d| self.weight(**d) > 0.0)
            .map(|d| {
                let w = self.weight(*d);
                if w == 1.0 {
                    d.name().to_string()
                } else {
                    format!("{}={}", d.name(), w)
                }
            })
            .collect();
        f.write_str(&parts.join("+"))
    }
}

impl FromStr for Diagnosis {
    type Err = Error;
    /// Parses `Normal`, `VSD`, `ASD+VSD+PuA` (order- and case-insensitive),
    /// weighted terms `ASD=0.3+VSD`, or a comma-separated 6-vector
    /// `0,1,0,0.5,0,0` in [ASD, VSD, DORV, PuA, ToF, TGA] order.
    fn from_str(s: &str) -> Result<Self> {
        let s = s.trim();
        if s.is_empty() {
            return Err(Error::Parse(
                "empty CHD type (use Normal for no defect)".into(),
            ));
        }
        if s.contains(',') {
            return parse_vector(s);
        }
        if s.eq_ignore_ascii_case("normal") || s.eq_ignore_ascii_case("nl") {
            return Ok(Diagnosis::NORMAL);
        }
        let mut v = [0.0f32; Defect::COUNT];
        let mut seen = [false; Defect::COUNT];
        for term in s.split('+') {
            let term = term.trim();
            let (name, weight) = match term.split_once('=') {
                Some((n, w)) => {
                    let w: f32 = w.trim().parse().map_err(|_| {
                        Error::Parse(format!(
                            "CHD type '{s}': weight '{w}' of '{n}' is not a number"
                        ))
                    })?;
                    (n.trim(), w)
                }
                None => (term, 1.0),
            };
            if name.eq_ignore_ascii_case("normal") {
                return Err(Error::Parse(format!(
                    "CHD type '{s}': Normal cannot be combined with defects"
                )));
            }
            let d = Defect::ALL
                .into_iter()
                .find(|d| d.name().eq_ignore_ascii_case(name))
                .ok_or_else(|| {
                    Error::Parse(format!(
                        "CHD type '{s}': unknown defect '{name}' (known: Normal, ASD, VSD, DORV, PuA, ToF, TGA)"
                    ))
                })?;
            if seen[d.index()] {
                return Err(Error::Parse(format!("CHD type '{s}': {d} appears twice")));
            }
            seen[d.index()] = true;
            if !(0.0..=1.0).contains(&weight) {
                return Err(Error::Parse(format!(
                    "CHD type '{s}': weight {weight} of {d} is outside [0, 1]"
                )));
            }
            v[d.index()] = weight;
        }
        Ok(Diagnosis(v))
    }
}

fn parse_vector(s: &str) -> Result<Diagnosis> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != Defect::COUNT {
        return Err(Error::Parse(format!(
            "diagnosis vector '{s}' has {} entries; expected 6 in the order ASD,VSD,DORV,PuA,ToF,TGA",
            parts.len()
        )));
    }
    let mut v = [0.0f32; Defect::COUNT];
    for (i, p) in parts.iter().enumerate() {
        v[i] = p.parse().map_err(|_| {
            Error::Parse(format!(
                "diagnosis vector '{s}': entry '{p}' is not a number"
            ))
        })?;
    }
    Diagnosis::from_weights(v).map_err(|e| Error::Parse(format!("diagnosis vector '{s}': {e}")))
}

/// The one mapping between world millimetres and the network's cube [-1, 1]^3:
/// `cube = (mm - center) / half_extent`, the same scale on every axis (shapes
/// are not distorted). Stored with every model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "CubeMappingFields")]
pub struct CubeMapping {
    /// World point (mm) mapped to the cube's centre.
    pub center_mm: [f64; 3],
    /// Millimetres from the centre to a face of the cube.
    pub half_extent_mm: f64,
}

/// A mapping as written in a file, checked by [`CubeMapping::new`] when read
/// (a negative or zero half extent, or a non-finite centre, is refused).
#[derive(Deserialize)]
struct CubeMappingFields {
    center_mm: [f64; 3],
    half_extent_mm: f64,
}

impl TryFrom<CubeMappingFields> for CubeMapping {
    type Error = Error;
    fn try_from(f: CubeMappingFields) -> Result<CubeMapping> {
        CubeMapping::new(f.center_mm, f.half_extent_mm)
    }
}

impl CubeMapping {
    /// Half extents (mm) a model's cube may have: a foetal heart (10-20 mm
    /// across) fills a 5-10 mm one, and a 1 m cube holds any adult torso. Grids and meshes are sized from it, so a cube beyond would
    /// ask for absurd grids.
    pub const HALF_EXTENT_RANGE_MM: (f64, f64) = (5.0, 1000.0);
    /// Largest |centre coordinate| (mm): 10 m from the scanner's origin.
    pub const MAX_CENTRE_MM: f64 = 1e4;

    pub fn new(center_mm: [f64; 3], half_extent_mm: f64) -> Result<CubeMapping> {
        let (lo, hi) = Self::HALF_EXTENT_RANGE_MM;
        if !(half_extent_mm.is_finite() && (lo..=hi).contains(&half_extent_mm))
            || center_mm
                .iter()
                .any(|c| !(c.is_finite() && c.abs() <= Self::MAX_CENTRE_MM))
        {
            return Err(Error::Parse(format!(
                "invalid cube mapping: centre {center_mm:?} (at most {} mm from the origin), \
                 half extent {half_extent_mm} mm (must be {lo} to {hi} mm)",
                Self::MAX_CENTRE_MM
            )));
        }
        Ok(CubeMapping {
            center_mm,
            half_extent_mm,
        })
    }

    pub fn to_cube(&self, mm: [f64; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for a in 0..3 {
            out[a] = (mm[a] - self.center_mm[a]) / self.half_extent_mm;
        }
        out
    }

    pub fn to_mm(&self, cube: [f64; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for a in 0..3 {
            out[a] = cube[a] * self.half_extent_mm + self.center_mm[a];
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn readings_round_trip_as_text() {
        for text in ["Normal", "VSD+PuA", "not a heart (LA, PA absent)"] {
            let r: Reading = text.parse().unwrap();
            assert_eq!(r.to_string(), text);
        }
        let r: Reading = "not a heart (PA absent)".parse().unwrap();
        assert_eq!(r, Reading::NotAHeart(vec![Structure::PA]));
        assert!(!r.is(&Diagnosis::NORMAL));
        assert!(Reading::Heart(Diagnosis::NORMAL).is(&Diagnosis::NORMAL));
        let open = Reading::Uncertain(Diagnosis::NORMAL, vec![Defect::ASD]);
        assert!(!open.is(&Diagnosis::NORMAL));
        assert_eq!(open.to_string(), "Normal (ASD uncertain)");
        assert_eq!(open.to_string().parse::<Reading>().unwrap(), open);
    }

    #[test]
    fn a_cube_mapping_read_from_a_file_is_checked() {
        let good: CubeMapping =
            serde_json::from_str(r#"{"center_mm":[1,2,3],"half_extent_mm":80}"#).unwrap();
        assert_eq!(good, CubeMapping::new([1.0, 2.0, 3.0], 80.0).unwrap());
        for bad in ["-80", "0", "1e30", "4"] {
            let text = format!(r#"{{"center_mm":[1,2,3],"half_extent_mm":{bad}}}"#);
            let e = serde_json::from_str::<CubeMapping>(&text).unwrap_err();
            assert!(e.to_string().contains("half extent"), "{e}");
        }
    }

    #[test]
    fn labels_round_trip_in_every_convention() {
        for c in LabelConvention::ALL {
            for s in Structure::ALL {
                assert_eq!(c.to_internal(c.value_of(s)), Some(s.label()), "{c} {s}");
                assert_eq!(c.from_internal(s.label()), c.value_of(s));
            }
            assert_eq!(c.to_internal(0), Some(0));
            assert_eq!(c.to_internal(8), None);
        }
        assert_eq!(
            LabelConvention::Mmwhs.to_internal(3),
            Some(Structure::LV.label())
        );
        assert_eq!(
            LabelConvention::MmwhsRaw.to_internal(205),
            Some(Structure::Myo.label())
        );
    }

    #[test]
    fn type_strings_parse_order_insensitively() {
        let a: Diagnosis = "ASD+VSD+PuA".parse().unwrap();
        let b: Diagnosis = "pua+asd+vsd".parse().unwrap();
        assert_eq!(a, b);
        assert_eq!(a.vector(), [1.0, 1.0, 0.0, 1.0, 0.0, 0.0]);
        assert_eq!(a.to_string(), "ASD+VSD+PuA");
        assert_eq!("Normal".parse::<Diagnosis>().unwrap(), Diagnosis::NORMAL);
        assert_eq!(Diagnosis::NORMAL.to_string(), "Normal");
        let tof: Diagnosis = "ToF+VSD".parse().unwrap();
        assert_eq!(tof.to_string(), "VSD+ToF");
    }

    #[test]
    fn fractional_diagnoses() {
        let d: Diagnosis = "VSD=0.5+ToF".parse().unwrap();
        assert_eq!(d.vector(), [0.0, 0.5, 0.0, 0.0, 1.0, 0.0]);
        assert!(!d.is_binary());
        let round: Diagnosis = d.to_string().parse().unwrap();
        assert_eq!(round, d);
        let v: Diagnosis = "0,1,0,0.25,0,0".parse().unwrap();
        assert_eq!(v.weight(Defect::PuA), 0.25);
        let mid = Diagnosis::NORMAL.lerp(&"VSD".parse().unwrap(), 0.5);
        assert_eq!(mid.weight(Defect::VSD), 0.5);
    }

    #[test]
    fn bad_type_strings_are_rejected_with_the_cause() {
        for (s, needle) in [
            ("ToF+XYZ", "unknown defect 'XYZ'"),
            ("", "empty"),
            ("VSD+VSD", "twice"),
            ("Normal+VSD", "cannot be combined"),
            ("VSD=1.5", "outside [0, 1]"),
            ("0,1,0", "6"),
        ] {
            let e = s.parse::<Diagnosis>().unwrap_err().to_string();
            assert!(e.contains(needle), "{s:?}: {e}");
        }
    }

    #[test]
    fn cube_mapping_round_trips_and_is_isotropic() {
        let m = CubeMapping::new([10.0, -20.0, 5.0], 80.0).unwrap();
        let p = [50.0, -100.0, 5.0];
        let c = m.to_cube(p);
        assert_eq!(c, [0.5, -1.0, 0.0]);
        let back = m.to_mm(c);
        for a in 0..3 {
            assert!((back[a] - p[a]).abs() < 1e-12);
        }
        assert!(CubeMapping::new([0.0; 3], 0.0).is_err());
    }
}

/// Serde of a [`Diagnosis`] as its type string (`VSD+ToF`), for records and
/// reports that people read (`#[serde(with = "crate::base::anatomy::diagnosis_text")]`);
/// the derived form is the 6-vector.
pub mod diagnosis_text {
    use serde::{Deserialize, Deserializer, Serializer};

    use super::Diagnosis;

    pub fn serialize<S: Serializer>(d: &Diagnosis, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(d)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Diagnosis, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// What `diagnose` reads a label map as: a heart of some type, a heart
/// whose evidence cannot decide some defects, or not a heart (a structure
/// absent: no type, and it is no type's match). In files as text: the type,
/// `Normal (ASD uncertain)`, or `not a heart (PA absent)`.
#[derive(Clone, Debug, PartialEq)]
pub enum Reading {
    Heart(Diagnosis),
    /// The defects the evidence holds, and those it cannot decide on.
    Uncertain(Diagnosis, Vec<Defect>),
    /// The structures absent, in [`Structure::ALL`] order.
    NotAHeart(Vec<Structure>),
}

impl Reading {
    /// Whether this is a heart of type `d`, with no defect left undecided.
    pub fn is(&self, d: &Diagnosis) -> bool {
        matches!(self, Reading::Heart(x) if x == d)
    }

    /// The type the evidence holds, for a heart.
    pub fn heart(&self) -> Option<&Diagnosis> {
        match self {
            Reading::Heart(d) | Reading::Uncertain(d, _) => Some(d),
            Reading::NotAHeart(_) => None,
        }
    }
}

const NOT_A_HEART: (&str, &str) = ("not a heart (", " absent)");
const UNCERTAIN: (&str, &str) = (" (", " uncertain)");

impl fmt::Display for Reading {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reading::Heart(d) => d.fmt(f),
            Reading::Uncertain(d, open) => {
                let names: Vec<&str> = open.iter().map(|x| x.name()).collect();
                write!(f, "{d}{}{}{}", UNCERTAIN.0, names.join(", "), UNCERTAIN.1)
            }
            Reading::NotAHeart(missing) => {
                let names: Vec<&str> = missing.iter().map(|s| s.name()).collect();
                write!(f, "{}{}{}", NOT_A_HEART.0, names.join(", "), NOT_A_HEART.1)
            }
        }
    }
}

impl FromStr for Reading {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let s = s.trim();
        if let Some(names) = s
            .strip_prefix(NOT_A_HEART.0)
            .and_then(|r| r.strip_suffix(NOT_A_HEART.1))
        {
            return Ok(Reading::NotAHeart(
                names.split(',').map(str::parse).collect::<Result<_>>()?,
            ));
        }
        if let Some((d, open)) = s
            .strip_suffix(UNCERTAIN.1)
            .and_then(|r| r.split_once(UNCERTAIN.0))
        {
            let open = open
                .split(", ")
                .map(|n| {
                    Defect::ALL
                        .into_iter()
                        .find(|x| x.name() == n)
                        .ok_or_else(|| Error::Invalid(format!("unknown defect '{n}' in '{s}'")))
                })
                .collect::<Result<_>>()?;
            return Ok(Reading::Uncertain(d.parse()?, open));
        }
        Ok(Reading::Heart(s.parse()?))
    }
}

impl Serialize for Reading {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Reading {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        String::deserialize(d)?
            .parse()
            .map_err(serde::de::Error::custom)
    }
}

/// [`diagnosis_text`] for an optional diagnosis, `""` standing for none.
pub mod optional_diagnosis_text {
    use serde::{Deserialize, Deserializer, Serializer};

    use super::Diagnosis;

    pub fn serialize<S: Serializer>(d: &Option<Diagnosis>, s: S) -> Result<S::Ok, S::Error> {
        match d {
            Some(d) => s.collect_str(d),
            None => s.serialize_str(""),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Diagnosis>, D::Error> {
        let text = String::deserialize(d)?;
        if text.is_empty() {
            return Ok(None);
        }
        text.parse().map(Some).map_err(serde::de::Error::custom)
    }
}
