//! Tests of the synthetic world: ray casting, placement, overlaps and the scenarios.

use super::*;
use rand::SeedableRng;

#[test]
fn rect_intersection_face_on() {
    let s = Solid::new(
        Shape::Rect { c: [10.0, 0.0], yaw: 0.0, half_len: 1.0, half_wid: 2.0 },
        0.0,
        1.0,
        Material::Wall,
        1.0,
    );
    let (d_in, d_out, cos_in) = s.intersect([0.0, 0.0], [1.0, 0.0]).unwrap();
    assert!((d_in - 9.0).abs() < 1e-12 && (d_out - 11.0).abs() < 1e-12 && (cos_in - 1.0).abs() < 1e-12);
    assert!(s.intersect([0.0, 0.0], [0.0, 1.0]).is_none());
}

#[test]
fn box_and_disc_normals_point_out_of_the_face_hit() {
    let b = Solid::new(
        Shape::Rect { c: [0.0, 0.0], yaw: std::f64::consts::FRAC_PI_2, half_len: 2.0, half_wid: 1.0 },
        0.0,
        2.0,
        Material::Vehicle,
        1.0,
    );
    // Heading north: the long axis runs along y, the face at x = -1 looks west.
    let n = b.normal_at([-1.0, 0.3]);
    assert!((n[0] + 1.0).abs() < 1e-12 && n[1].abs() < 1e-12, "{n:?}");
    let n = b.normal_at([0.2, 2.0]);
    assert!(n[0].abs() < 1e-12 && (n[1] - 1.0).abs() < 1e-12, "{n:?}");
    let d = Solid::new(Shape::Disc { c: [1.0, 1.0], r: 2.0 }, 0.0, 2.0, Material::Vegetation, 1.0);
    let n = d.normal_at([1.0, -1.0]);
    assert!(n[0].abs() < 1e-12 && (n[1] + 1.0).abs() < 1e-12, "{n:?}");
}

#[test]
fn disc_intersection() {
    let s = Solid::new(Shape::Disc { c: [0.0, 5.0], r: 1.0 }, 0.0, 1.0, Material::Pole, 1.0);
    let (d_in, d_out, cos_in) = s.intersect([0.0, 0.0], [0.0, 1.0]).unwrap();
    assert!((d_in - 4.0).abs() < 1e-12 && (d_out - 6.0).abs() < 1e-12 && (cos_in - 1.0).abs() < 1e-12);
}

#[test]
fn path_follows_heading_and_lateral_is_left() {
    let path = Path::new([0.0, 0.0], -10.0, 10.0, |_| FRAC_PI_2);
    let (p, h) = path.at(5.0, 2.0);
    // Heading north: 5 m north, 2 m to the left = west.
    assert!((p[0] + 2.0).abs() < 1e-9 && (p[1] - 5.0).abs() < 1e-9 && (h - FRAC_PI_2).abs() < 1e-12);
    let (s, lat) = path.project([-2.0, 5.0]);
    assert!((s - 5.0).abs() < 1e-9 && (lat - 2.0).abs() < 1e-9);
}

#[test]
fn rect_overlap_test() {
    let a = ([0.0, 0.0], 0.0, 2.0, 1.0);
    assert!(rects_overlap(a, ([3.5, 0.0], 0.0, 2.0, 1.0)));
    assert!(!rects_overlap(a, ([4.5, 0.0], 0.0, 2.0, 1.0)));
    // Rotated by 90 degrees: half length 2 now runs along y.
    assert!(!rects_overlap(a, ([3.5, 0.0], FRAC_PI_2, 2.0, 1.0)));
    assert!(rects_overlap(a, ([2.8, 0.0], FRAC_PI_2, 2.0, 1.0)));
    assert!(!rects_overlap(a, ([0.0, 2.5], 0.0, 2.0, 1.0)));
    assert!(rects_overlap(a, ([0.0, 2.5], FRAC_PI_2, 2.0, 1.0)));
}

#[test]
fn moving_tracks_never_overlap() {
    // RADIATE-like traffic (a few objects per frame) leaves some junctions without crossing
    // traffic: the seeds together must exercise it, not each one.
    let mut crossing = 0;
    for seed in 0..8 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let w = build(Scenario::Suburban, RoadKind::Junction, 12.0, Domain::neutral(), &mut rng);
        crossing += w.tracks.iter().filter(|t| matches!(t.motion, Motion::Lane { road: 1, .. })).count();
        for step in 0..120 {
            let t = step as f64 * 0.1;
            for (i, a) in w.tracks.iter().enumerate() {
                for b in &w.tracks[i + 1..] {
                    let (pa, pb) = (a.pose(t, &w.roads).0, b.pose(t, &w.roads).0);
                    // Circles inscribed in the footprints must never intersect.
                    let min_gap = 0.5 * (a.width.min(a.length) + b.width.min(b.length));
                    assert!(
                        (pa[0] - pb[0]).hypot(pa[1] - pb[1]) >= min_gap,
                        "seed {seed}: {:?} and {:?} overlap at t = {t}",
                        a.class,
                        b.class
                    );
                }
            }
        }
    }
    assert!(crossing >= 2, "only {crossing} tracks on the crossing road over 8 seeds");
}

#[test]
fn every_scenario_builds_with_tracks() {
    for (scenario, kind) in [
        (Scenario::City, RoadKind::Curve),
        (Scenario::Junction, RoadKind::Junction),
        (Scenario::Motorway, RoadKind::Straight),
        (Scenario::Suburban, RoadKind::Junction),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let w = build(scenario, kind, 5.0, Domain::neutral(), &mut rng);
        assert!(!w.tracks.is_empty(), "{scenario:?}");
        assert!(w.solids.len() > 20, "{scenario:?}: {} solids", w.solids.len());
    }
}

#[test]
fn traffic_and_clutter_factors_scale_the_world() {
    let count = |factor: f64| {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let domain = Domain { traffic: factor, clutter: factor, ..Domain::neutral() };
        let w = build(Scenario::City, RoadKind::Straight, 10.0, domain, &mut rng);
        (w.tracks.len(), w.solids.len())
    };
    let ((tracks_lo, solids_lo), (tracks_hi, solids_hi)) = (count(0.5), count(2.0));
    assert!(tracks_hi > tracks_lo, "traffic x4: {tracks_lo} -> {tracks_hi} tracks");
    assert!(solids_hi > solids_lo, "clutter x4: {solids_lo} -> {solids_hi} solids");
}

#[test]
fn the_kerb_raster_is_the_plain_minimum_over_centreline_samples() {
    // The raster of `build_ground` (every 8th sample first, squared distances ruling out cells
    // before `hypot`) against the direct form: every sample, every cell of its square, `hypot`.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let world = build(Scenario::Junction, RoadKind::Junction, 7.5, Domain::neutral(), &mut rng);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let curved = build(Scenario::Suburban, RoadKind::Curve, 7.5, Domain::neutral(), &mut rng);
    for world in [world, curved] {
        let g = &world.ground;
        let far = 40.0f32;
        let mut edge = vec![far; g.nx * g.ny];
        for road in &world.roads {
            let (s_lo, s_hi) = road.path.s_range();
            let paint_r = road.half_width + far as f64;
            let (lo, hi) = g.extent();
            let mut s = s_lo;
            while s <= s_hi {
                let (c, _) = road.path.at(s, 0.0);
                s += GROUND_CELL;
                if c[0] < lo[0] - paint_r || c[0] > hi[0] + paint_r || c[1] < lo[1] - paint_r || c[1] > hi[1] + paint_r
                {
                    continue;
                }
                let ix0 = (((c[0] - paint_r - lo[0]) / GROUND_CELL).floor().max(0.0)) as usize;
                let ix1 = (((c[0] + paint_r - lo[0]) / GROUND_CELL).ceil().max(0.0) as usize).min(g.nx);
                let iy0 = (((c[1] - paint_r - lo[1]) / GROUND_CELL).floor().max(0.0)) as usize;
                let iy1 = (((c[1] + paint_r - lo[1]) / GROUND_CELL).ceil().max(0.0) as usize).min(g.ny);
                for iy in iy0..iy1 {
                    let y = lo[1] + (iy as f64 + 0.5) * GROUND_CELL;
                    for ix in ix0..ix1 {
                        let x = lo[0] + (ix as f64 + 0.5) * GROUND_CELL;
                        let d = ((x - c[0]).hypot(y - c[1]) - road.half_width) as f32;
                        let cell = &mut edge[iy * g.nx + ix];
                        *cell = cell.min(d);
                    }
                }
            }
        }
        assert_eq!(edge.len(), g.edge.len());
        let differ = edge.iter().zip(&g.edge).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        assert_eq!(differ, 0, "{differ} of {} cells differ", edge.len());
        assert!(g.edge.iter().any(|&d| d < 0.0) && g.edge.contains(&far), "a carriageway and open ground");
    }
}

#[test]
fn the_grain_table_holds_the_grain_of_its_cells() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let world = build(Scenario::City, RoadKind::Straight, 2.0, Domain::neutral(), &mut rng);
    let (lo, hi) = world.ground.extent();
    let mut state = 11u64;
    let mut unit = || {
        state = crate::splitmix(state);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for k in 0..20_000 {
        // Inside the raster, and (one in four) up to 30 m beyond it, where the table has no cell.
        let pad = if k % 4 == 0 { 30.0 } else { 0.0 };
        let q =
            [lo[0] - pad + unit() * (hi[0] - lo[0] + 2.0 * pad), lo[1] - pad + unit() * (hi[1] - lo[1] + 2.0 * pad)];
        let want = grain_cell((q[0] * 2.0).floor() as i64, (q[1] * 2.0).floor() as i64);
        assert_eq!(world.ground.grain(q).to_bits(), want.to_bits(), "at {q:?}");
    }
}
