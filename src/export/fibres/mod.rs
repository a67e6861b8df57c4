//! Rule-based myocardial fibres (Laplace-Dirichlet rule-based, Bayer et
//! al. 2012) on the ventricular myocardium of a conforming mesh.
//!
//! Four Laplace problems on the myocardium's cells ([`laplace`]), with
//! Dirichlet values on its tagged patches: LV endocardium (Myo|LV), RV
//! endocardium (Myo|RV), epicardium (Myo|background) and base (Myo against
//! the atria and great arteries or, where the myocardium touches none of
//! them, its boundary within 6 mm of the valve planes LV|LA, LV|Ao, RV|RA,
//! RV|PA), plus an apex (the epicardial node farthest from the base). Their gradients give, per cell, an apicobasal
//! and a transmural direction; the fibre turns about the transmural
//! direction by the helix angle, linear in depth from `helix_endo_deg` to
//! `helix_epi_deg`, and the sheet about the fibre by the sheet angle. The
//! septum blends the LV and RV frames, and the wall the endocardial and
//! epicardial ones, by quaternion bi-slerp, as the paper does.
//!
//! The fibres are per cell (svMultiPhysics' `FIB_DIR` and openCARP's
//! `.lon` are per element).

pub mod laplace;
mod rules;

pub use rules::{rule_based_fibres, FibreOptions, Fibres};
