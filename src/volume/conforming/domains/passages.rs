//! Which interfaces between two blood pools are open to flow in the fluid
//! domain. Two pools touch either through a real connection (a valve plane,
//! a VSD, an ASD) or through tissue too thin to segment (LA|RA in a normal
//! heart, RA|Ao, Ao|PA); the second kind must be a wall, or a flow solver
//! sees a shunt.

use std::collections::BTreeSet;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::base::anatomy::Structure;
use crate::base::error::{Error, Result};
use crate::diagnose::TopologyReport;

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
}
