//! JSON conventions of the crate's records: serde_json writes a non-finite
//! f64 (NaN for "no tetrahedra", infinity for a flat tet's radius-edge
//! ratio) as `null`; these read it back as NaN.

use serde::{Deserialize, Deserializer};

/// An f64 field that may be `null` (read as NaN).
pub fn f64_or_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}
