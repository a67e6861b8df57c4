//! One phantom heart: its parameters (sampled from a seed for a CHD type) and
//! its rasterisation into a label map.
//!
//! Design frame ("local", mm of a reference adult heart): L along the LV long
//! axis (apex -> base), S from the LV toward the RV, T = L x S (anterior-
//! superior). Ventricles lie below the base plane L = `base_level`, atria
//! above it past a thin valve-plane gap; blood pools meet only through
//! explicit *connectors* (valves, outlet roots, septal defects), so the
//! contact graph of every phantom is known by construction. Chamber shapes
//! are ellipsoids; vessels are tubes along polylines laid out in world
//! directions (x patient right, y anterior, z superior) around the LV.

use nalgebra::{Matrix3, Rotation3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::shapes::{cylinder, Ellipsoid, Tube, V3};
use crate::base::anatomy::{Defect, Diagnosis, Structure};
use crate::base::error::{Error, Result};
use crate::labelmap::LabelMap;

/// Apex->base, LV->RV and their cross product in world RAS+ coordinates,
/// measured on the real heart in `data/real` (FACTS.md centroids).
fn base_frame() -> Matrix3<f64> {
    let long = V3::new(0.55, -0.55, 0.63).normalize();
    let sep0 = V3::new(0.74, 0.66, -0.06);
    let sep = (sep0 - long * sep0.dot(&long)).normalize();
    let t = long.cross(&sep);
    Matrix3::from_columns(&[long, sep, t])
}

/// How the voxels of a connector are labelled.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub enum Split {
    /// All voxels get one label.
    Single(Structure),
    /// LV inside the mid-septal surface, RV outside: a septal defect, or an
    /// outlet root that overrides the septum.
    MidSeptum,
    /// `below` where the local coordinate `axis` is < `at`, `above` otherwise.
    Plane {
        axis: usize,
        at: f64,
        below: Structure,
        above: Structure,
    },
}

/// What a connector is, anatomically.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub enum ConnectorKind {
    MitralValve,
    TricuspidValve,
    /// The outflow below the aortic valve (it feeds the aorta).
    AorticRoot,
    /// The outflow below the pulmonary valve when it is not the RV infundibulum.
    PulmonaryRoot,
    VentricularSeptalDefect,
    AtrialSeptalDefect,
}

/// A tube that joins two blood pools (or feeds a vessel) across walls and gaps.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Connector {
    pub kind: ConnectorKind,
    pub tube: Tube,
    pub split: Split,
}

/// Which ventricle(s) an arterial outlet root drains.
fn root_split(lv: bool, rv: bool) -> Split {
    match (lv, rv) {
        (true, true) => Split::MidSeptum,
        (true, false) => Split::Single(Structure::LV),
        _ => Split::Single(Structure::RV),
    }
}

/// Everything that defines one phantom, in design-frame millimetres; saved
/// per subject so every anatomy can be regenerated and inspected.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HeartParams {
    pub diagnosis: String,
    /// Uniform size factor relative to the reference adult heart.
    pub scale: f64,
    /// Small extra rotation of the whole heart (degrees about world x, y, z).
    pub rotation_deg: [f64; 3],
    pub lv: Ellipsoid,
    pub lv_wall_mm: f64,
    pub rv: Ellipsoid,
    pub rv_wall_mm: f64,
    /// Local L of the ventricular base plane.
    pub base_level: f64,
    /// Thickness of the valve-plane and interatrial gaps.
    pub gap_mm: f64,
    pub la: Ellipsoid,
    pub ra: Ellipsoid,
    /// Local S of the interatrial septum.
    pub atrial_septum_s: f64,
    /// Valves, outlet roots and defects (see [`Split`]).
    pub connectors: Vec<Connector>,
    /// RV infundibulum (part of the RV above the base).
    pub infundibulum: Tube,
    pub aorta: Tube,
    pub pulmonary: Vec<Tube>,
    pub pulmonary_veins: Vec<Tube>,
    pub venae_cavae: Vec<Tube>,
    /// Defect size parameters (mm, or a fraction for the stenosis), for the record.
    pub vsd_radius_mm: Option<f64>,
    pub asd_radius_mm: Option<f64>,
    pub pua_gap_mm: Option<f64>,
    pub pulmonary_stenosis: Option<f64>,
    /// Structure pairs whose blood pools touch by construction.
    pub contacts: Vec<(Structure, Structure)>,
}

/// Outlet arrangement of the great arteries, decided by the diagnosis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Outlets {
    Normal,
    OverridingAorta,
    Transposed,
    DoubleOutlet,
    /// DORV with a pulmonary artery overriding the septum (Taussig-Bing).
    DoubleOutletTransposed,
}

/// Checks that a type can be built as a phantom whose contacts identify it.
pub fn check_phantom_type(d: &Diagnosis) -> Result<()> {
    if !d.is_binary() {
        return Err(Error::Invalid(format!(
            "phantoms need a binary CHD type, got '{d}'"
        )));
    }
    let has = |x| d.has(x);
    let fail = |why: &str| {
        Err(Error::Invalid(format!(
            "cannot build a phantom of type '{d}': {why}"
        )))
    };
    if has(Defect::ToF) && (has(Defect::TGA) || has(Defect::DORV)) {
        return fail("ToF excludes TGA and DORV (different great-artery arrangements)");
    }
    if (has(Defect::ToF) || has(Defect::DORV)) && !has(Defect::VSD) {
        return fail(
            "ToF and DORV always carry a VSD (the LV has no other outlet); write e.g. VSD+ToF",
        );
    }
    if has(Defect::TGA) && has(Defect::PuA) {
        return fail("with an atretic pulmonary artery the arterial relation of TGA cannot be told from contacts");
    }
    if has(Defect::TGA) && has(Defect::DORV) && has(Defect::PuA) {
        return fail("Taussig-Bing DORV needs a connected pulmonary artery");
    }
    Ok(())
}

pub(crate) fn outlets(d: &Diagnosis) -> Outlets {
    match (d.has(Defect::ToF), d.has(Defect::TGA), d.has(Defect::DORV)) {
        (true, _, _) => Outlets::OverridingAorta,
        (_, true, true) => Outlets::DoubleOutletTransposed,
        (_, true, false) => Outlets::Transposed,
        (_, false, true) => Outlets::DoubleOutlet,
        _ => Outlets::Normal,
    }
}

/// Small helper for sampling with readable call sites.
struct Draw<'a>(&'a mut ChaCha8Rng);

impl Draw<'_> {
    fn u(&mut self, lo: f64, hi: f64) -> f64 {
        self.0.gen_range(lo..hi)
    }
    /// Zero-mean jitter, clipped to +-2 sd.
    fn jit(&mut self, sd: f64) -> f64 {
        let z: f64 = rand_distr::Distribution::sample(&rand_distr::StandardNormal, self.0);
        sd * z.clamp(-2.0, 2.0)
    }
    fn jit3(&mut self, sd: f64) -> V3 {
        V3::new(self.jit(sd), self.jit(sd), self.jit(sd))
    }
    fn scale3(&mut self, v: V3, lo: f64, hi: f64) -> V3 {
        V3::new(
            v.x * self.u(lo, hi),
            v.y * self.u(lo, hi),
            v.z * self.u(lo, hi),
        )
    }
}

/// World-direction offsets (mm, relative to the LV centre) in the local
/// design frame.
struct World(Matrix3<f64>);

impl World {
    fn at(&self, x: f64, y: f64, z: f64) -> V3 {
        self.0.transpose() * V3::new(x, y, z)
    }
    /// [`World::at`] plus a 2 mm jitter.
    fn jittered(&self, x: f64, y: f64, z: f64, r: &mut Draw) -> V3 {
        self.at(x, y, z) + r.jit3(2.0)
    }
}

/// The four chambers, their walls and the planes between them.
struct Chambers {
    scale: f64,
    rotation_deg: [f64; 3],
    lv: Ellipsoid,
    lv_wall_mm: f64,
    rv: Ellipsoid,
    rv_wall_mm: f64,
    base_level: f64,
    gap_mm: f64,
    la: Ellipsoid,
    ra: Ellipsoid,
    atrial_septum_s: f64,
}

impl Chambers {
    fn sample(d: &Diagnosis, r: &mut Draw) -> Chambers {
        let scale = r.u(0.72, 1.08);
        let rotation_deg = [r.jit(5.0), r.jit(5.0), r.jit(5.0)];
        let lv = Ellipsoid::new(V3::zeros(), r.scale3(V3::new(38.0, 20.0, 20.0), 0.9, 1.1));
        let lv_wall_mm = r.u(8.0, 12.0);
        let rv_wall_mm = if d.has(Defect::ToF) {
            r.u(6.0, 9.0)
        } else {
            r.u(3.0, 5.0)
        };
        let rv = Ellipsoid::new(
            V3::new(-2.0, 22.0, 2.0) + r.jit3(1.5),
            r.scale3(V3::new(36.0, 26.0, 30.0), 0.92, 1.08),
        );
        let base_level = 0.47 * lv.semi_axes.x;
        let gap_mm = 3.0;
        let la = Ellipsoid::new(
            V3::new(40.0, 1.0, -20.0) + r.jit3(1.5),
            r.scale3(V3::new(24.0, 31.0, 26.0), 0.9, 1.1),
        );
        let ra = Ellipsoid::new(
            V3::new(39.0, 50.0, -19.0) + r.jit3(1.5),
            r.scale3(V3::new(27.0, 23.0, 30.0), 0.9, 1.1),
        );
        Chambers {
            scale,
            rotation_deg,
            lv,
            lv_wall_mm,
            rv,
            rv_wall_mm,
            base_level,
            gap_mm,
            la,
            ra,
            atrial_septum_s: 25.0,
        }
    }

    /// Local L where valve connectors switch from ventricle to atrium.
    fn valve_split(&self) -> f64 {
        self.base_level + self.gap_mm / 2.0
    }
}

/// The mitral and tricuspid valves.
fn valves(r: &mut Draw, ch: &Chambers) -> Vec<Connector> {
    let valve_split = ch.valve_split();
    let (vlo, vhi) = (ch.base_level - 4.0, ch.base_level + ch.gap_mm + 3.0);
    vec![
        Connector {
            kind: ConnectorKind::MitralValve,
            tube: cylinder(
                V3::new(vlo, -4.0, -10.0),
                V3::new(vhi, -4.0, -10.0),
                11.0 * r.u(0.9, 1.1),
            ),
            split: Split::Plane {
                axis: 0,
                at: valve_split,
                below: Structure::LV,
                above: Structure::LA,
            },
        },
        Connector {
            kind: ConnectorKind::TricuspidValve,
            tube: cylinder(
                V3::new(vlo, 40.0, -8.0),
                V3::new(vhi, 40.0, -8.0),
                10.5 * r.u(0.9, 1.1),
            ),
            split: Split::Plane {
                axis: 0,
                at: valve_split,
                below: Structure::RV,
                above: Structure::RA,
            },
        },
    ]
}

/// The ventricular outflow: artery radii, the RV infundibulum and the
/// outlet roots below the arterial valves.
struct Outflow {
    stenosis: Option<f64>,
    r_ao: f64,
    r_pa: f64,
    r_branch: f64,
    infundibulum: Tube,
    /// The aortic root connector, `None` when the aorta leaves the infundibulum.
    ao_root: Option<Connector>,
    /// The pulmonary root connector, `None` likewise.
    pa_root: Option<Connector>,
}

impl Outflow {
    fn sample(d: &Diagnosis, arrangement: Outlets, r: &mut Draw, ch: &Chambers) -> Outflow {
        let stenosis = d.has(Defect::ToF).then(|| r.u(0.45, 0.65));
        let r_ao = 11.0 * r.u(0.88, 1.12) * if d.has(Defect::ToF) { 1.12 } else { 1.0 };
        let r_pa = 12.5 * r.u(0.88, 1.12) * if d.has(Defect::PuA) { 0.75 } else { 1.0 };
        let r_branch = 8.5 * r.u(0.85, 1.15);
        let r_inf = 10.0 * stenosis.unwrap_or(1.0).max(0.6);
        let infundibulum = Tube::new(
            vec![
                V3::new(4.0, 30.0, 14.0),
                V3::new(14.0, 22.0, 26.0),
                V3::new(24.0, 10.0, 31.0),
            ],
            vec![r_inf.max(9.0), r_inf, r_inf * stenosis.map_or(1.0, |_| 0.9)],
        );
        let (ao_root, pa_root) = outlet_roots(arrangement, ch, r_ao, r_pa);
        Outflow {
            stenosis,
            r_ao,
            r_pa,
            r_branch,
            infundibulum,
            ao_root,
            pa_root,
        }
    }
}

/// The (aortic, pulmonary) root connectors of an outlet arrangement.
fn outlet_roots(
    arrangement: Outlets,
    ch: &Chambers,
    r_ao: f64,
    r_pa: f64,
) -> (Option<Connector>, Option<Connector>) {
    // Outlet positions in the local (S, T) plane: posterior (the normal
    // aortic valve), septal crest (overriding), right-anterior on the RV.
    let posterior = (10.0, 8.0);
    let crest = (21.0, 6.0);
    let rv_right = (30.0, 16.0);
    let valve_split = ch.valve_split();
    let root = |kind: ConnectorKind, st: (f64, f64), rad: f64, split: Split| Connector {
        kind,
        tube: cylinder(
            V3::new(ch.base_level - 10.0, st.0, st.1),
            V3::new(valve_split, st.0, st.1),
            rad,
        ),
        split,
    };
    let aortic = |st, lv, rv| {
        Some(root(
            ConnectorKind::AorticRoot,
            st,
            r_ao,
            root_split(lv, rv),
        ))
    };
    let pulmonary = |st, lv, rv| {
        Some(root(
            ConnectorKind::PulmonaryRoot,
            st,
            r_pa,
            root_split(lv, rv),
        ))
    };
    match arrangement {
        Outlets::Normal => (aortic(posterior, true, false), None),
        Outlets::OverridingAorta => (aortic(crest, true, true), None),
        Outlets::DoubleOutlet => (aortic(rv_right, false, true), None),
        Outlets::Transposed => (None, pulmonary(posterior, true, false)),
        Outlets::DoubleOutletTransposed => (None, pulmonary(crest, true, true)),
    }
}

/// Where a great artery leaves its valve, and in which direction: collinear
/// with its root, so the two share a full disc; from the infundibulum's end
/// when it has no root.
fn artery_start(root: Option<&Connector>, infundibulum: &Tube) -> (V3, V3) {
    let up = V3::new(1.0, 0.0, 0.0);
    root.map_or((infundibulum.end(), infundibulum.end_direction()), |c| {
        (c.tube.end(), up)
    })
}

/// The aorta from its valve: arching over the PA (transposed, from the
/// infundibulum) or from the normal posterior position.
fn aorta(r: &mut Draw, world: &World, out: &Outflow) -> Tube {
    let (ao_valve, ao_dir) = artery_start(out.ao_root.as_ref(), &out.infundibulum);
    let aorta_path: Vec<V3> = if out.ao_root.is_none() {
        // Transposed: anterior aorta rising parallel to the PA, arching over it.
        vec![
            world.jittered(12.0, 14.0, 56.0, r),
            world.jittered(8.0, -12.0, 72.0, r),
            world.jittered(2.0, -44.0, 64.0, r),
            world.jittered(0.0, -52.0, 22.0, r),
        ]
    } else {
        vec![
            world.jittered(40.0, 2.0, 43.0, r),
            world.jittered(45.0, -3.0, 62.0, r),
            world.jittered(30.0, -30.0, 72.0, r),
            world.jittered(15.0, -52.0, 62.0, r),
            world.jittered(12.0, -56.0, 22.0, r),
        ]
    };
    let mut ao_pts = vec![ao_valve, ao_valve + ao_dir * 6.0];
    ao_pts.extend(aorta_path);
    let n_ao = ao_pts.len();
    let ao_radii: Vec<f64> = (0..n_ao)
        .map(|i| out.r_ao * (1.05 - 0.25 * i as f64 / (n_ao - 1) as f64))
        .collect();
    Tube::new(ao_pts, ao_radii)
}

/// The pulmonary trunk from `pa_start` along `pa_dir`, and its two branches.
fn pulmonary_arteries(
    r: &mut Draw,
    world: &World,
    out: &Outflow,
    pa_start: V3,
    pa_dir: V3,
) -> Vec<Tube> {
    let w = |x: f64, y: f64, z: f64| world.at(x, y, z);
    let r_pa = out.r_pa;
    let (bif, lpa, rpa) = if out.pa_root.is_some() {
        (
            world.jittered(14.0, -6.0, 44.0, r),
            [w(-8.0, -20.0, 50.0), w(-32.0, -36.0, 44.0)],
            [w(30.0, -20.0, 42.0), w(52.0, -26.0, 40.0)],
        )
    } else {
        (
            world.jittered(0.6, 1.2, 56.7, r),
            [w(-20.0, -12.0, 60.0), w(-42.0, -32.0, 50.0)],
            [w(22.0, -14.0, 52.0), w(50.0, -24.0, 46.0)],
        )
    };
    let r_trunk0 = r_pa * out.stenosis.unwrap_or(1.0);
    let trunk = Tube::new(
        vec![pa_start, pa_start + pa_dir * 6.0, bif],
        vec![r_trunk0, r_trunk0, r_pa],
    );
    let trunk_dir = (bif - (pa_start + pa_dir * 6.0)).normalize();
    let branch_start = bif - trunk_dir * (0.6 * r_pa);
    let r_branch = out.r_branch;
    let branch = |pts: [V3; 2], r: &mut Draw| {
        Tube::new(
            vec![branch_start, pts[0] + r.jit3(2.0), pts[1] + r.jit3(2.0)],
            vec![r_branch, r_branch, r_branch * 0.9],
        )
    };
    vec![trunk, branch(lpa, r), branch(rpa, r)]
}

/// The four pulmonary veins and the two venae cavae.
fn veins(r: &mut Draw, world: &World) -> (Vec<Tube>, Vec<Tube>) {
    let w = |x: f64, y: f64, z: f64| world.at(x, y, z);
    let r_pv = 6.0 * r.u(0.85, 1.15);
    let pulmonary_veins = [
        ((14.0, -36.0, 20.0), (-4.0, -46.0, 28.0)),
        ((14.0, -36.0, 4.0), (-4.0, -46.0, -2.0)),
        ((40.0, -38.0, 20.0), (52.0, -50.0, 28.0)),
        ((40.0, -38.0, 4.0), (52.0, -50.0, -2.0)),
    ]
    .iter()
    .map(|&(a, b)| {
        cylinder(
            w(a.0, a.1, a.2) + r.jit3(1.0),
            w(b.0, b.1, b.2) + r.jit3(2.0),
            r_pv,
        )
    })
    .collect();
    let venae_cavae = vec![
        cylinder(
            w(66.0, -4.0, 24.0),
            w(68.0, -8.0, 72.0) + r.jit3(2.0),
            9.0 * r.u(0.85, 1.15),
        ),
        cylinder(
            w(62.0, -2.0, -4.0),
            w(60.0, -8.0, -36.0) + r.jit3(2.0),
            10.0 * r.u(0.85, 1.15),
        ),
    ];
    (pulmonary_veins, venae_cavae)
}

/// Septal defects of the type: their connectors, and the VSD and ASD radii.
struct SeptalDefects {
    connectors: Vec<Connector>,
    vsd_radius_mm: Option<f64>,
    asd_radius_mm: Option<f64>,
}

impl SeptalDefects {
    fn sample(d: &Diagnosis, arrangement: Outlets, r: &mut Draw, ch: &Chambers) -> SeptalDefects {
        let mut out = SeptalDefects {
            connectors: Vec::new(),
            vsd_radius_mm: None,
            asd_radius_mm: None,
        };
        let vsd_inherent = matches!(
            arrangement,
            Outlets::OverridingAorta | Outlets::DoubleOutletTransposed
        );
        if d.has(Defect::VSD) && !vsd_inherent {
            let rad = r.u(4.0, 8.0);
            let (l, t) = (r.u(-6.0, 10.0), r.u(-8.0, 6.0));
            out.vsd_radius_mm = Some(rad);
            out.connectors.push(Connector {
                kind: ConnectorKind::VentricularSeptalDefect,
                tube: cylinder(V3::new(l, 8.0, t), V3::new(l, 36.0, t), rad),
                split: Split::MidSeptum,
            });
        }
        if d.has(Defect::ASD) {
            let rad = r.u(4.0, 9.0);
            let (l, t) = (40.0 + r.jit(2.0), -16.0 + r.jit(2.0));
            out.asd_radius_mm = Some(rad);
            out.connectors.push(Connector {
                kind: ConnectorKind::AtrialSeptalDefect,
                tube: cylinder(V3::new(l, 14.0, t), V3::new(l, 36.0, t), rad),
                split: Split::Plane {
                    axis: 1,
                    at: ch.atrial_septum_s,
                    below: Structure::LA,
                    above: Structure::RA,
                },
            });
        }
        out
    }
}

impl HeartParams {
    /// Samples a heart of type `d` (see [`check_phantom_type`]). The draws
    /// from `rng` come in a fixed order: chambers, valves, outflow, great
    /// arteries, veins, septal defects.
    pub fn sample(d: &Diagnosis, rng: &mut ChaCha8Rng) -> Result<HeartParams> {
        check_phantom_type(d)?;
        let mut r = Draw(rng);
        let world = World(base_frame());
        let arrangement = outlets(d);

        let ch = Chambers::sample(d, &mut r);
        let mut connectors = valves(&mut r, &ch);
        let out = Outflow::sample(d, arrangement, &mut r, &ch);
        let (pa_valve, pa_dir) = artery_start(out.pa_root.as_ref(), &out.infundibulum);
        let pua_gap_mm = d.has(Defect::PuA).then(|| r.u(4.0, 8.0));
        let pa_start = pa_valve + pa_dir * pua_gap_mm.unwrap_or(0.0);
        let aorta_from_infundibulum = out.ao_root.is_none();
        let aorta = aorta(&mut r, &world, &out);
        let pulmonary = pulmonary_arteries(&mut r, &world, &out, pa_start, pa_dir);
        let (pulmonary_veins, venae_cavae) = veins(&mut r, &world);
        let defects = SeptalDefects::sample(d, arrangement, &mut r, &ch);
        connectors.extend(defects.connectors);
        connectors.extend(out.ao_root);
        connectors.extend(out.pa_root);

        let mut params = HeartParams {
            diagnosis: d.to_string(),
            scale: ch.scale,
            rotation_deg: ch.rotation_deg,
            lv: ch.lv,
            lv_wall_mm: ch.lv_wall_mm,
            rv: ch.rv,
            rv_wall_mm: ch.rv_wall_mm,
            base_level: ch.base_level,
            gap_mm: ch.gap_mm,
            la: ch.la,
            ra: ch.ra,
            atrial_septum_s: ch.atrial_septum_s,
            connectors,
            infundibulum: out.infundibulum,
            aorta,
            pulmonary,
            pulmonary_veins,
            venae_cavae,
            vsd_radius_mm: defects.vsd_radius_mm,
            asd_radius_mm: defects.asd_radius_mm,
            pua_gap_mm,
            pulmonary_stenosis: out.stenosis,
            contacts: Vec::new(),
        };
        params.contacts = params.designed_contacts(aorta_from_infundibulum);
        Ok(params)
    }

    /// Pairs of structures that touch by construction: the myocardium with
    /// both ventricles, every two-label connector, and each great artery
    /// with what feeds it (nothing for an atretic pulmonary artery).
    fn designed_contacts(&self, aorta_from_infundibulum: bool) -> Vec<(Structure, Structure)> {
        use Structure::*;
        let mut pairs = vec![(LV, Myo), (RV, Myo)];
        let feeds = |split: &Split| -> Vec<Structure> {
            match split {
                Split::Single(s) => vec![*s],
                Split::MidSeptum => vec![LV, RV],
                Split::Plane { below, above, .. } => vec![*below, *above],
            }
        };
        for c in &self.connectors {
            let f = feeds(&c.split);
            if f.len() == 2 {
                pairs.push((f[0], f[1]));
            }
            if c.kind == ConnectorKind::AorticRoot {
                f.iter().for_each(|&s| pairs.push((s, Ao)));
            }
            if c.kind == ConnectorKind::PulmonaryRoot && self.pua_gap_mm.is_none() {
                f.iter().for_each(|&s| pairs.push((s, PA)));
            }
        }
        if aorta_from_infundibulum {
            pairs.push((RV, Ao));
        } else if !self
            .connectors
            .iter()
            .any(|c| c.kind == ConnectorKind::PulmonaryRoot)
            && self.pua_gap_mm.is_none()
        {
            pairs.push((RV, PA));
        }
        let mut norm: Vec<(Structure, Structure)> = pairs
            .into_iter()
            .map(|(a, b)| if a <= b { (a, b) } else { (b, a) })
            .collect();
        norm.sort();
        norm.dedup();
        norm
    }

    /// Resizes a septal defect (for studies of defect size); returns false
    /// when the heart has no such defect.
    pub fn set_defect_radius(&mut self, kind: ConnectorKind, radius_mm: f64) -> bool {
        let Some(c) = self.connectors.iter_mut().find(|c| c.kind == kind) else {
            return false;
        };
        c.tube = cylinder(c.tube.start(), c.tube.end(), radius_mm);
        match kind {
            ConnectorKind::VentricularSeptalDefect => self.vsd_radius_mm = Some(radius_mm),
            ConnectorKind::AtrialSeptalDefect => self.asd_radius_mm = Some(radius_mm),
            _ => {}
        }
        true
    }

    fn mid_septum(&self) -> Ellipsoid {
        self.lv.grown(self.lv_wall_mm / 2.0)
    }

    /// The structure at a local design-frame point (internal label, 0 = background).
    pub fn classify(&self, p: &V3) -> u8 {
        use Structure::*;
        for c in &self.connectors {
            if c.tube.contains(p) {
                let s = match c.split {
                    Split::Single(s) => s,
                    Split::MidSeptum => {
                        if self.mid_septum().contains(p) {
                            LV
                        } else {
                            RV
                        }
                    }
                    Split::Plane {
                        axis,
                        at,
                        below,
                        above,
                    } => {
                        if p[axis] < at {
                            below
                        } else {
                            above
                        }
                    }
                };
                return s.label();
            }
        }
        let below_base = p.x <= self.base_level;
        let lv_epi = self.lv.grown(self.lv_wall_mm);
        if below_base && self.lv.contains(p) {
            return LV.label();
        }
        if (below_base && self.rv.contains(p) && !lv_epi.contains(p))
            || self.infundibulum.contains(p)
        {
            return RV.label();
        }
        if self.aorta.contains(p) {
            return Ao.label();
        }
        if self.pulmonary.iter().any(|t| t.contains(p)) {
            return PA.label();
        }
        let above_gap = p.x >= self.base_level + self.gap_mm;
        let half = self.gap_mm / 2.0;
        if (above_gap && p.y <= self.atrial_septum_s - half && self.la.contains(p))
            || self.pulmonary_veins.iter().any(|t| t.contains(p))
        {
            return LA.label();
        }
        if (above_gap && p.y >= self.atrial_septum_s + half && self.ra.contains(p))
            || self.venae_cavae.iter().any(|t| t.contains(p))
        {
            return RA.label();
        }
        if below_base && (lv_epi.contains(p) || self.rv.grown(self.rv_wall_mm).contains(p)) {
            return Myo.label();
        }
        0
    }

    /// Local design frame -> world mm (before centring on the grid).
    fn local_to_world(&self) -> Matrix3<f64> {
        let [rx, ry, rz] = self.rotation_deg.map(f64::to_radians);
        let rot = Rotation3::from_euler_angles(rx, ry, rz);
        rot.matrix() * base_frame() * self.scale
    }

    /// Centre (world mm, before centring) of the bounding box of every part.
    fn world_center(&self, m: &Matrix3<f64>) -> V3 {
        let mut lo = V3::repeat(f64::INFINITY);
        let mut hi = V3::repeat(f64::NEG_INFINITY);
        let mut add = |(a, b): (V3, V3)| {
            for corner in 0..8 {
                let c = V3::new(
                    if corner & 1 == 0 { a.x } else { b.x },
                    if corner & 2 == 0 { a.y } else { b.y },
                    if corner & 4 == 0 { a.z } else { b.z },
                );
                let wc = m * c;
                lo = lo.inf(&wc);
                hi = hi.sup(&wc);
            }
        };
        add(self.lv.grown(self.lv_wall_mm).bounds());
        add(self.la.bounds());
        add(self.ra.bounds());
        add(self.aorta.bounds());
        self.pulmonary.iter().for_each(|t| add(t.bounds()));
        (lo + hi) / 2.0
    }

    /// Paints the heart into an isotropic grid centred on it (world origin at
    /// the grid centre). Parallel over z slices.
    pub fn rasterize(&self, dims: [usize; 3], spacing_mm: f64) -> LabelMap {
        let m = self.local_to_world();
        let inv = m
            .try_inverse()
            .expect("rotation times positive scale is invertible");
        let center = self.world_center(&m);
        super::rasterize_centred(dims, spacing_mm, &|world| {
            self.classify(&(inv * (world + center)))
        })
    }
}
