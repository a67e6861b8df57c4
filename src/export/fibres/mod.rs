//! Rule-based myocardial fibres (Laplace-Dirichlet rule-based, Bayer et
//! al. 2012) on the ventricular myocardium of a conforming mesh.
//!
//! Four Laplace problems on the myocardium's cells ([`laplace`]), with
//! Dirichlet values on the solid's faces, the same ones the exports name
//! ([`crate::volume::conforming::domains::SolidFace::of_facet`]): LV
//! endocardium (Myo|LV), RV endocardium (Myo|RV), epicardium and base
//! (Myo against the atria and great arteries, and the epicardium within
//! 6 mm of a valve plane), plus an apex (the epicardial node farthest from
//! the base). Their gradients give, per cell, an apicobasal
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
