//! What every stage shares: the anatomy's conventions ([`anatomy`]), vector
//! maths ([`geom`]), the seeded random streams ([`rng`]), the records' JSON
//! conventions ([`json`]), atomic writes and output-folder ownership
//! ([`fsutil`]), and the error type ([`error`]).

pub mod anatomy;
pub mod error;
pub mod fsutil;
pub mod geom;
pub mod json;
pub mod rng;
