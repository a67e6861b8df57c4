//! Which interfaces between two blood pools are open to flow in the fluid
//! domain. Two pools touch either through a real connection (a valve plane,
//! a VSD, an ASD) or through tissue too thin to segment (LA|RA in a normal
//! heart, RA|Ao, Ao|PA); the second kind must be a wall, or a flow solver
//! sees a shunt.

use std::collections::BTreeSet;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::base::anatomy::Structure;
use crate::base::error::{Error, Result};
use crate::diagnose::{PairWhy, TopologyReport};

/// Which passages the mesh of a label map opens.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum PassageChoice {
    /// As `diagnose` reads the map ([`Passages::of_heart`]).
    #[default]
    Auto,
    /// No shunt ([`Passages::without_shunts`]): only the heart's valves.
    None,
    /// Exactly these pairs; each must touch in the map.
    List(Passages),
}

impl std::str::FromStr for PassageChoice {
    type Err = Error;
    /// `auto`, `none`, or pairs such as `LA|LV,RA|RV,LV|Ao,RV|PA`.
    fn from_str(s: &str) -> Result<PassageChoice> {
        match s.trim() {
            "auto" => Ok(PassageChoice::Auto),
            "none" => Ok(PassageChoice::None),
            list => {
                let names: Vec<String> = list.split(',').map(|n| n.trim().to_string()).collect();
                Passages::from_names(&names).map(PassageChoice::List)
            }
        }
    }
}

/// Who opened a passage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum OpenedBy {
    /// The reading of the map ([`PassageChoice::Auto`], or a valve kept by
    /// [`PassageChoice::None`]).
    Diagnosis,
    /// The user's list, where the diagnosis reads no passage.
    User,
}

/// Why a passage is open: the contact the diagnosis saw there, and what
/// makes that evidence weak (a decision within a factor of two of one of
/// its thresholds, or a passage the diagnosis does not read).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PassageEvidence {
    pub passage: String,
    /// What the passage is in the heart (`atrioventricular valve`, `VSD`).
    pub reading: String,
    pub opened_by: OpenedBy,
    pub contact_mm2: f64,
    /// The part of the contact in the bulk of both pools (for the pairs
    /// whose rule uses it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub core_mm2: Option<f64>,
    /// For a great artery's valve: the ventricle's share of the artery's
    /// ventricular contact.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub share: Option<f64>,
    /// Why the evidence is weak; empty when it is not.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub weak: Vec<String>,
}

/// The pool pairs open in the fluid, each with the smaller label first
/// (the order of [`crate::volume::conforming::Patch`]). In JSON: `["LA|LV", ...]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Passages {
    open: BTreeSet<(Structure, Structure)>,
}

fn ordered(a: Structure, b: Structure) -> (Structure, Structure) {
    if a <= b {
        (a, b)
    } else {
        (b, a)
    }
}

impl Passages {
    /// The heart's connections as `diagnose` reads them from the label map
    /// the mesh was made from: the atrioventricular valves (LA|LV, RA|RV),
    /// each great artery's valve on the ventricle or ventricles it leaves,
    /// LV|RV when it reads a VSD and LA|RA when it reads an ASD. Every
    /// other contact is closed.
    pub fn of_heart(r: &TopologyReport) -> Passages {
        use Structure::{Ao, LA, LV, PA, RA, RV};
        let mut open: BTreeSet<_> = [(LV, LA), (RV, RA)].into_iter().collect();
        if r.why.vsd.counts {
            open.insert((LV, RV));
        }
        if r.why.asd.counts {
            open.insert((LA, RA));
        }
        for (artery, from) in [(Ao, &r.aorta_from), (PA, &r.pulmonary_from)] {
            open.extend(from.iter().map(|&v| ordered(v, artery)));
        }
        Passages { open }
    }

    /// Without a reading of the map (a volume read back): every ventricle
    /// against an atrium, a great artery or the other ventricle, and atrium
    /// against atrium, open; an atrium or artery against an artery closed.
    pub fn by_kind() -> Passages {
        use Structure::{Ao, LA, LV, PA, RA, RV};
        let mut open = BTreeSet::new();
        for v in [LV, RV] {
            for other in [LV, RV, LA, RA, Ao, PA] {
                if other != v {
                    open.insert(ordered(v, other));
                }
            }
        }
        open.insert((LA, RA));
        Passages { open }
    }

    /// The heart's valves only, no shunt: the atrioventricular valves, and
    /// each great artery's valve on the ventricle holding the larger share
    /// of its ventricular contact (none for an artery the diagnosis
    /// finds on no ventricle: an atretic PA).
    pub fn without_shunts(r: &TopologyReport) -> Passages {
        use Structure::{Ao, LA, LV, PA, RA, RV};
        let mut open: BTreeSet<_> = [(LV, LA), (RV, RA)].into_iter().collect();
        for (artery, why) in [(Ao, &r.why.aorta), (PA, &r.why.pulmonary)] {
            if why.from.is_empty() {
                continue;
            }
            let main = if why.lv_share >= why.rv_share { LV } else { RV };
            open.insert(ordered(main, artery));
        }
        Passages { open }
    }

    /// The passages `choice` opens on the map `r` reads; a listed pair
    /// that does not touch there is [`Error::PassageWithoutContact`].
    pub fn chosen(choice: &PassageChoice, r: &TopologyReport) -> Result<Passages> {
        match choice {
            PassageChoice::Auto => Ok(Passages::of_heart(r)),
            PassageChoice::None => Ok(Passages::without_shunts(r)),
            PassageChoice::List(p) => {
                for &(a, b) in &p.open {
                    let contact_mm2 = r.contact(a, b);
                    if contact_mm2 <= 0.0 {
                        return Err(Error::PassageWithoutContact {
                            passage: format!("{}|{}", a.name(), b.name()),
                            a: a.name(),
                            b: b.name(),
                            contact_mm2,
                        });
                    }
                }
                Ok(p.clone())
            }
        }
    }

    /// The evidence for each open passage on the map `r` reads (label
    /// order).
    pub fn evidence(&self, r: &TopologyReport) -> Vec<PassageEvidence> {
        let read = Passages::of_heart(r);
        self.open
            .iter()
            .map(|&(a, b)| evidence_of(a, b, r, read.is_open(a, b)))
            .collect()
    }

    /// Whether flow passes between pools `a` and `b`.
    pub fn is_open(&self, a: Structure, b: Structure) -> bool {
        self.open.contains(&ordered(a, b))
    }

    /// `LA|LV` for each open pair, in label order.
    pub fn names(&self) -> Vec<String> {
        self.open
            .iter()
            .map(|(a, b)| format!("{}|{}", a.name(), b.name()))
            .collect()
    }

    /// The inverse of [`Self::names`].
    pub fn from_names(names: &[String]) -> Result<Passages> {
        let structure = |n: &str| {
            Structure::ALL
                .into_iter()
                .find(|s| s.name() == n && s.is_blood_pool())
        };
        let mut open = BTreeSet::new();
        for name in names {
            let pair = name
                .split_once('|')
                .and_then(|(a, b)| Some((structure(a)?, structure(b)?)))
                .filter(|(a, b)| a != b)
                .ok_or_else(|| {
                    Error::Invalid(format!(
                        "passage '{name}' is not two different blood pools as A|B"
                    ))
                })?;
            open.insert(ordered(pair.0, pair.1));
        }
        Ok(Passages { open })
    }
}

/// What the passage `a|b` is, and the contact and share its rule used.
fn reading_of(a: Structure, b: Structure, r: &TopologyReport) -> (String, PairWhy, Option<f64>) {
    use Structure::{Ao, LA, LV, PA, RA, RV};
    let w = &r.why;
    let valve = |artery: &crate::diagnose::ArteryWhy, v: Structure, name: &str| {
        let (pair, share) = if v == LV {
            (artery.lv, artery.lv_share)
        } else {
            (artery.rv, artery.rv_share)
        };
        let over = artery.from.len() == 2;
        let reading = if over {
            format!("{name} valve over both ventricles (overriding)")
        } else {
            format!("{name} valve")
        };
        (reading, pair, Some(share))
    };
    match ordered(a, b) {
        (LV, RV) => ("ventricular septal defect (VSD)".into(), w.vsd, None),
        (LA, RA) => ("atrial septal defect (ASD)".into(), w.asd, None),
        (v @ (LV | RV), Ao) => valve(&w.aorta, v, "aortic"),
        (v @ (LV | RV), PA) => valve(&w.pulmonary, v, "pulmonary"),
        (x, y) => {
            let contact_mm2 = r.contact(x, y);
            let pair = PairWhy {
                contact_mm2,
                core_mm2: f64::NAN,
                counts: contact_mm2 >= w.min_contact_mm2,
                rim: None,
            };
            let av = matches!((x, y), (LV, LA) | (RV, RA));
            let reading = if av {
                "atrioventricular valve"
            } else {
                "a contact that is no passage in the heart's reading"
            };
            (reading.into(), pair, None)
        }
    }
}

/// [`PassageEvidence`] of the open passage `a|b`; `read`: whether the
/// diagnosis opens it.
fn evidence_of(a: Structure, b: Structure, r: &TopologyReport, read: bool) -> PassageEvidence {
    let (reading, pair, share) = reading_of(a, b, r);
    let min = r.why.min_contact_mm2;
    let mut weak = Vec::new();
    if !read {
        weak.push("the diagnosis reads no passage here: opened by the user's list".to_string());
    }
    if pair.contact_mm2 < 2.0 * min {
        weak.push(format!(
            "the contact, {:.1} mm^2, is within a factor 2 of the {min} mm^2 that counts",
            pair.contact_mm2
        ));
    }
    if pair.core_mm2 < min {
        weak.push(format!(
            "only {:.1} mm^2 of it lies in the bulk of both pools (under {min} mm^2)",
            pair.core_mm2
        ));
    }
    let min_share = r.why.min_origin_share;
    if let Some(sh) = share.filter(|&sh| sh < 2.0 * min_share) {
        weak.push(format!(
            "the ventricle holds {:.0} % of the artery's ventricular contact, within a factor 2 of the {:.0} % that makes an origin",
            100.0 * sh,
            100.0 * min_share
        ));
    }
    let core = ordered(a, b);
    PassageEvidence {
        passage: format!("{}|{}", core.0.name(), core.1.name()),
        reading,
        opened_by: if read {
            OpenedBy::Diagnosis
        } else {
            OpenedBy::User
        },
        contact_mm2: pair.contact_mm2,
        core_mm2: pair.core_mm2.is_finite().then_some(pair.core_mm2),
        share,
        weak,
    }
}

impl Default for Passages {
    fn default() -> Passages {
        Passages::by_kind()
    }
}

impl Serialize for Passages {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        self.names().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Passages {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Passages, D::Error> {
        let names = Vec::<String>::deserialize(d)?;
        Passages::from_names(&names).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_bad_names_are_refused() {
        let p = Passages::by_kind();
        assert_eq!(Passages::from_names(&p.names()).unwrap(), p);
        assert!(p.is_open(Structure::RV, Structure::LV));
        assert!(!p.is_open(Structure::Ao, Structure::PA));
        for bad in ["LA", "LA|LA", "LA|Myo", "LA|XX"] {
            assert!(Passages::from_names(&[bad.to_string()]).is_err(), "{bad}");
        }
    }

    /// An overriding aorta (LV 76 %, RV 24 % of its ventricular contact),
    /// a VSD and an LA|RA contact the diagnosis does not count.
    fn tof_reading() -> TopologyReport {
        use Structure::{LA, LV, RA, RV};
        let map = crate::labelmap::LabelMap::new([2, 2, 2], nalgebra::Matrix4::identity());
        let mut r = crate::diagnose::analyse(&map, 8.0);
        let mut touch = |a: Structure, b: Structure, mm2: f64| {
            r.contact_mm2
                .get_mut(a.name())
                .unwrap()
                .insert(b.name().into(), mm2);
            r.contact_mm2
                .get_mut(b.name())
                .unwrap()
                .insert(a.name().into(), mm2);
        };
        for (a, b, mm2) in [
            (LV, LA, 900.0),
            (RV, RA, 1500.0),
            (LV, RV, 60.0),
            (LA, RA, 5.0),
        ] {
            touch(a, b, mm2);
        }
        let pair = |contact_mm2: f64, core_mm2: f64| PairWhy {
            contact_mm2,
            core_mm2,
            counts: true,
            rim: None,
        };
        r.why.vsd = pair(60.0, 30.0);
        r.why.asd = PairWhy {
            counts: false,
            ..pair(5.0, 0.0)
        };
        r.why.aorta.lv = pair(270.0, 110.0);
        r.why.aorta.rv = pair(86.0, 12.0);
        (r.why.aorta.lv_share, r.why.aorta.rv_share) = (0.76, 0.24);
        r.why.aorta.from = vec![LV, RV];
        r.why.pulmonary.rv = pair(500.0, 400.0);
        (r.why.pulmonary.lv_share, r.why.pulmonary.rv_share) = (0.0, 1.0);
        r.why.pulmonary.from = vec![RV];
        r.aorta_from = r.why.aorta.from.clone();
        r.pulmonary_from = r.why.pulmonary.from.clone();
        r
    }

    #[test]
    fn each_choice_opens_what_it_says_and_weak_evidence_is_named() {
        let r = tof_reading();
        let auto = Passages::chosen(&PassageChoice::Auto, &r).unwrap();
        assert_eq!(
            auto.names(),
            ["LV|RV", "LV|LA", "LV|Ao", "RV|RA", "RV|Ao", "RV|PA"]
        );
        let none = Passages::chosen(&PassageChoice::None, &r).unwrap();
        assert_eq!(none.names(), ["LV|LA", "LV|Ao", "RV|RA", "RV|PA"]);
        let weak: Vec<(String, usize)> = auto
            .evidence(&r)
            .into_iter()
            .map(|e| (e.passage, e.weak.len()))
            .collect();
        // The RV's 24 % share is within a factor 2 of 15 %; everything else is clear.
        let weak_ones: Vec<&str> = weak
            .iter()
            .filter(|w| w.1 > 0)
            .map(|w| w.0.as_str())
            .collect();
        assert_eq!(weak_ones, ["RV|Ao"]);
        // A listed pair the diagnosis does not read: opened by the user, weak.
        let list: PassageChoice = "LV|LA,RV|RA,LA|RA".parse().unwrap();
        let chosen = Passages::chosen(&list, &r).unwrap();
        let asd = chosen
            .evidence(&r)
            .into_iter()
            .find(|e| e.passage == "LA|RA")
            .unwrap();
        assert_eq!(asd.opened_by, OpenedBy::User);
        // Not read, a contact under twice the threshold, no core.
        assert_eq!(asd.weak.len(), 3, "{:?}", asd.weak);
        // A pair that does not touch is refused.
        let apart: PassageChoice = "LV|LA,LA|PA".parse().unwrap();
        match Passages::chosen(&apart, &r) {
            Err(Error::PassageWithoutContact { passage, .. }) => assert_eq!(passage, "LA|PA"),
            other => panic!("{other:?}"),
        }
        assert!("LV|Myo".parse::<PassageChoice>().is_err());
    }
}
