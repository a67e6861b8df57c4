//! The template stage's coarse-to-fine evaluation against a dense grid of
//! the same field, on analytic occupancy fields (no network).

use std::cell::Cell;

use chdmesh::base::anatomy::CubeMapping;
use chdmesh::model::samples::CHANNELS;
use chdmesh::model::template::{
    decision_margin, occupancy_label, refine_coarse_to_fine, REFINE_MARGIN,
};

const MAPPING: CubeMapping = CubeMapping {
    center_mm: [0.0; 3],
    half_extent_mm: 1.0,
};

/// A ramp from 0 to 1 over `width` around distance 0 of a signed distance `d` (inside > 0).
fn ramp(d: f32, width: f32) -> f32 {
    (0.5 + d / width).clamp(0.0, 1.0)
}

/// Seven overlapping balls with smooth occupancy ramps.
fn blobs(p: &[f32; 3]) -> [f32; CHANNELS] {
    std::array::from_fn(|c| {
        let a = c as f32 * 0.9;
        let centre = [0.45 * a.cos(), 0.45 * a.sin(), 0.3 * (a * 0.7).sin()];
        let r = 0.22 + 0.03 * c as f32;
        let dist =
            ((p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2) + (p[2] - centre[2]).powi(2))
                .sqrt();
        ramp(r - dist, 0.15)
    })
}

/// A ball cut by a background slab `|x - x0| < t` thinner than half a
/// voxel of a 16^3 grid, placed midway between two of its voxel centres.
fn slab_ball(p: &[f32; 3]) -> [f32; CHANNELS] {
    let (x0, t) = (0.0, 0.03);
    let ball = ramp(0.7 - (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt(), 0.2);
    let mut row = [0.0; CHANNELS];
    row[0] = ball.min(ramp((p[0] - x0).abs() - t, 0.4));
    row
}

/// The field's labels at every voxel centre of a `size`^3 grid over [-1, 1]^3 (x fastest).
fn dense_labels(field: fn(&[f32; 3]) -> [f32; CHANNELS], size: usize) -> Vec<u8> {
    let c = |i: usize| (i as f32 + 0.5) / size as f32 * 2.0 - 1.0;
    (0..size.pow(3))
        .map(|v| {
            occupancy_label(&field(&[
                c(v % size),
                c((v / size) % size),
                c(v / (size * size)),
            ]))
        })
        .collect()
}

fn refined(
    field: fn(&[f32; 3]) -> [f32; CHANNELS],
    coarse: usize,
    levels: usize,
    margin: f32,
) -> (Vec<u8>, usize, usize) {
    let calls = Cell::new(0usize);
    let mut evaluate = |pts: &[[f32; 3]]| {
        calls.set(calls.get() + pts.len());
        pts.iter().map(field).collect()
    };
    let r = refine_coarse_to_fine(&mut evaluate, &MAPPING, coarse, levels, margin);
    assert_eq!(r.map.dims, [coarse << levels; 3]);
    (r.map.data, r.evaluations, calls.get())
}

#[test]
fn refinement_matches_the_dense_grid_on_smooth_blobs_with_a_fraction_of_the_evaluations() {
    let dense = dense_labels(blobs, 64);
    for (coarse, levels) in [(16, 2), (32, 1)] {
        let (labels, evaluations, calls) = refined(blobs, coarse, levels, REFINE_MARGIN);
        assert_eq!(
            evaluations, calls,
            "the reported count is the points evaluated"
        );
        let differ = labels.iter().zip(&dense).filter(|(a, b)| a != b).count();
        assert_eq!(
            differ, 0,
            "{coarse}^3 x{levels}: {differ} voxels differ from the dense grid"
        );
        assert!(
            evaluations * 3 < 64usize.pow(3),
            "{coarse}^3 x{levels}: {evaluations} evaluations, not under a third of the dense grid's"
        );
    }
}

#[test]
fn a_margin_above_one_evaluates_every_voxel_and_zero_only_label_changes() {
    let (_, all, _) = refined(blobs, 16, 1, 2.0);
    assert_eq!(all, 16usize.pow(3) + 32usize.pow(3));
    let (_, labels_only, _) = refined(blobs, 16, 1, 0.0);
    let (_, with_margin, _) = refined(blobs, 16, 1, REFINE_MARGIN);
    assert!(
        labels_only < with_margin && with_margin < all,
        "{labels_only} {with_margin} {all}"
    );
}

#[test]
fn the_margin_finds_a_slab_that_no_coarse_voxel_centre_sees() {
    let dense = dense_labels(slab_ball, 64);
    let ball = |p: &[f32; 3]| {
        [
            ramp(0.7 - (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt(), 0.2),
            0.,
            0.,
            0.,
            0.,
            0.,
            0.,
        ]
    };
    let slab_voxels = dense
        .iter()
        .zip(&dense_labels(ball, 64))
        .filter(|(a, b)| a != b)
        .count();
    assert!(slab_voxels > 0);
    // The coarse grid alone does not see the slab: every coarse label is the ball's or background's.
    let coarse = dense_labels(slab_ball, 16);
    assert_eq!(
        coarse,
        dense_labels(ball, 16),
        "the slab must be invisible at 16^3 for this test to mean anything"
    );
    let (labels_only, _, _) = refined(slab_ball, 16, 2, 0.0);
    assert_ne!(labels_only, dense, "label changes alone miss the slab");
    let (with_margin, _, _) = refined(slab_ball, 16, 2, REFINE_MARGIN);
    assert_eq!(with_margin, dense, "the margin test finds it");
}

#[test]
fn decision_margin_is_the_distance_to_the_cut_off_or_the_runner_up() {
    let mut row = [0.0f32; CHANNELS];
    row[2] = 0.3;
    assert!(
        (decision_margin(&row) - 0.2).abs() < 1e-6,
        "background: 0.5 - top"
    );
    row[4] = 0.9;
    assert!(
        (decision_margin(&row) - 0.4).abs() < 1e-6,
        "top 0.9: above the cut-off by 0.4"
    );
    row[1] = 0.8;
    assert!((decision_margin(&row) - 0.1).abs() < 1e-6, "runner-up 0.8");
}
