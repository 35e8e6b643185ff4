//! Where things go: the scenario parameters, and the placement of buildings, walls, vegetation,
//! background clutter, parked vehicles and moving traffic along the roads.

use super::*;

/// Physical (width, length, height) in metres of an object of `class`, drawn from ranges
/// typical of UK traffic.
pub(crate) fn draw_dims(class: Class, rng: &mut ChaCha8Rng) -> (f64, f64, f64) {
    match class {
        Class::Car => (rng.random_range(1.8..2.1), rng.random_range(4.3..5.0), 1.5),
        Class::Van => (rng.random_range(1.95..2.15), rng.random_range(5.0..6.2), 2.4),
        Class::Truck => (2.5, rng.random_range(7.5..12.0), 3.6),
        Class::Bus => (2.55, rng.random_range(10.5..12.5), 3.1),
        Class::Motorbike => (0.8, 2.1, 1.3),
        Class::Bicycle => (0.6, 1.8, 1.7),
        Class::Pedestrian => (0.6, 0.6, rng.random_range(1.6..1.9)),
        Class::GroupOfPedestrians => (rng.random_range(1.6..3.0), rng.random_range(1.2..2.5), 1.75),
    }
}

/// Scenario parameters.
pub(crate) struct Params {
    pub(crate) lanes: usize,
    pub(crate) lane_w: f64,
    pub(crate) parking: bool,
    pub(crate) shoulder: f64,
    pub(crate) sidewalk: f64,
    pub(crate) ego_speed: (f64, f64),
    pub(crate) building_density: f64,
    pub(crate) frontage: (f64, f64),
    pub(crate) gap: (f64, f64),
    pub(crate) setback: (f64, f64),
    pub(crate) depth: (f64, f64),
    pub(crate) height: (f64, f64),
    pub(crate) second_row: bool,
    pub(crate) front_walls: f64,
    pub(crate) hedges: f64,
    pub(crate) trees_per_100m: f64,
    pub(crate) patches_per_100m: f64,
    pub(crate) pole_spacing: f64,
    pub(crate) small_per_100m: f64,
    pub(crate) fences_per_100m: f64,
    pub(crate) parked_prob: f64,
    /// Background objects (copses, sheds, houses, fences) per hectare away from the roads, and
    /// the shares of vegetation and buildings among them (the rest are fences).
    pub(crate) background_per_ha: f64,
    pub(crate) background_veg: f64,
    pub(crate) background_building: f64,
    /// Gap between vehicles in a lane (m, plus 0.8 s of headway). The traffic densities (this,
    /// `parked_prob`, `walker_gap`, `cyclist_gap`) put 3-7 annotated objects in a frame: RADIATE
    /// averages 4.6 per radar image (Sheeny et al., ICRA 2021: about 200k objects in 44k
    /// images) and the vendored fog_6_0 frames hold 2-3 (`radfuse synth-report`).
    pub(crate) lane_gap: (f64, f64),
    /// Gap between pedestrians (or groups) in a walking lane, and between cyclists (m).
    pub(crate) walker_gap: (f64, f64),
    pub(crate) cyclist_gap: (f64, f64),
    pub(crate) lane_speed: (f64, f64),
    pub(crate) pedestrians: bool,
    pub(crate) barriers: bool,
    pub(crate) heavy_share: f64,
}

pub(crate) fn params(scenario: Scenario) -> Params {
    let city = Params {
        lanes: 1,
        lane_w: 3.4,
        parking: true,
        shoulder: 0.0,
        sidewalk: 3.5,
        ego_speed: (6.0, 10.0),
        building_density: 0.7,
        frontage: (10.0, 30.0),
        gap: (2.0, 15.0),
        setback: (0.3, 3.0),
        depth: (10.0, 25.0),
        height: (8.0, 20.0),
        second_row: true,
        front_walls: 0.5,
        hedges: 0.0,
        trees_per_100m: 1.0,
        patches_per_100m: 1.0,
        pole_spacing: 25.0,
        small_per_100m: 15.0,
        fences_per_100m: 1.5,
        parked_prob: 0.02,
        background_per_ha: 40.0,
        background_veg: 0.35,
        background_building: 0.5,
        lane_gap: (200.0, 700.0),
        walker_gap: (600.0, 2000.0),
        cyclist_gap: (1000.0, 3000.0),
        lane_speed: (7.0, 12.0),
        pedestrians: true,
        barriers: false,
        heavy_share: 0.12,
    };
    match scenario {
        Scenario::City => city,
        Scenario::Junction => Params { ego_speed: (0.0, 0.0), ..city },
        Scenario::Motorway => Params {
            lanes: 3,
            lane_w: 3.6,
            parking: false,
            shoulder: 3.0,
            sidewalk: 0.0,
            ego_speed: (20.0, 27.0),
            building_density: 0.15,
            frontage: (20.0, 60.0),
            gap: (20.0, 80.0),
            setback: (15.0, 50.0),
            depth: (20.0, 50.0),
            height: (6.0, 15.0),
            second_row: false,
            front_walls: 0.0,
            hedges: 0.0,
            trees_per_100m: 10.0,
            patches_per_100m: 4.0,
            pole_spacing: 40.0,
            small_per_100m: 6.0,
            fences_per_100m: 3.0,
            parked_prob: 0.0,
            background_per_ha: 30.0,
            background_veg: 0.7,
            background_building: 0.15,
            lane_gap: (250.0, 800.0),
            walker_gap: (600.0, 2000.0),
            cyclist_gap: (1000.0, 3000.0),
            lane_speed: (22.0, 31.0),
            pedestrians: false,
            barriers: true,
            heavy_share: 0.28,
        },
        Scenario::Suburban => Params {
            sidewalk: 2.6,
            ego_speed: (7.0, 11.0),
            building_density: 0.45,
            frontage: (8.0, 14.0),
            gap: (4.0, 14.0),
            setback: (4.0, 10.0),
            depth: (8.0, 12.0),
            height: (6.0, 9.0),
            second_row: false,
            front_walls: 0.4,
            hedges: 0.35,
            trees_per_100m: 10.0,
            patches_per_100m: 6.0,
            pole_spacing: 30.0,
            small_per_100m: 12.0,
            fences_per_100m: 3.0,
            parked_prob: 0.015,
            background_per_ha: 50.0,
            background_veg: 0.55,
            background_building: 0.3,
            lane_gap: (250.0, 800.0),
            ..city
        },
    }
}

pub(crate) fn uniform(rng: &mut ChaCha8Rng, range: (f64, f64)) -> f64 {
    if range.1 > range.0 { rng.random_range(range.0..range.1) } else { range.0 }
}

/// Whether a rectangle lies entirely off every carriageway and pavement (checked on the ground
/// raster at its corners, edge midpoints and centre); false when any of it is outside the raster.
pub(crate) fn clear_of_roads(
    world: &World,
    c: [f64; 2],
    yaw: f64,
    half_len: f64,
    half_wid: f64,
    min_edge: f64,
) -> bool {
    let (sn, cs) = yaw.sin_cos();
    for (a, b) in [
        (-1.0, -1.0),
        (-1.0, 1.0),
        (1.0, -1.0),
        (1.0, 1.0),
        (0.0, 0.0),
        (1.0, 0.0),
        (-1.0, 0.0),
        (0.0, 1.0),
        (0.0, -1.0),
    ] {
        let (u, v) = (a * half_len, b * half_wid);
        let q = [c[0] + cs * u - sn * v, c[1] + sn * u + cs * v];
        if !world.ground.contains(q) || world.ground.edge(q) < min_edge {
            return false;
        }
    }
    true
}

/// Buildings, walls, hedges, street lights and trees along both sides of a road.
pub(crate) fn place_static(world: &mut World, road_idx: usize, p: &Params, rng: &mut ChaCha8Rng) {
    let road = world.roads[road_idx].clone();
    let (s_lo, s_hi) = road.path.s_range();
    let sidewalk = p.sidewalk;
    for side in [1.0f64, -1.0] {
        // Buildings with walls or hedges in the gaps.
        let mut s = s_lo;
        while s < s_hi {
            let front = uniform(rng, p.frontage);
            let gap = uniform(rng, p.gap);
            let probe = road.path.at(s, side * (road.half_width + 5.0)).0;
            if world.ground.contains(probe) {
                if rng.random_bool(p.building_density) {
                    let setback = uniform(rng, p.setback);
                    let depth = uniform(rng, p.depth);
                    let height = uniform(rng, p.height);
                    let lat = side * (road.half_width + sidewalk + setback + depth / 2.0);
                    let (c, h) = road.path.at(s + front / 2.0, lat);
                    if clear_of_roads(world, c, h, front / 2.0, depth / 2.0, sidewalk + 0.2) {
                        let reflect = rng.random_range(0.5..1.5);
                        world.solids.push(Solid::new(
                            Shape::Rect { c, yaw: h, half_len: front / 2.0, half_wid: depth / 2.0 },
                            0.0,
                            height,
                            Material::Building,
                            reflect,
                        ));
                        if p.second_row && rng.random_bool(0.7) {
                            let depth2 = uniform(rng, p.depth);
                            let lat2 = lat + side * (depth / 2.0 + rng.random_range(3.0..12.0) + depth2 / 2.0);
                            let (c2, h2) = road.path.at(s + front / 2.0 + rng.random_range(-5.0..5.0), lat2);
                            if clear_of_roads(world, c2, h2, front / 2.0, depth2 / 2.0, sidewalk + 0.2) {
                                world.solids.push(Solid::new(
                                    Shape::Rect { c: c2, yaw: h2, half_len: front / 2.0, half_wid: depth2 / 2.0 },
                                    0.0,
                                    uniform(rng, p.height) * 1.2,
                                    Material::Building,
                                    rng.random_range(0.5..1.5),
                                ));
                            }
                        }
                        // Front garden wall or hedge.
                        if setback > 2.0 && rng.random_bool(p.front_walls.max(p.hedges)) {
                            let hedge = rng.random_bool(p.hedges / (p.hedges + p.front_walls).max(1e-9));
                            let lat_w = side * (road.half_width + sidewalk + 0.5);
                            let (cw, hw) = road.path.at(s + front / 2.0, lat_w);
                            let (material, thick, height) = if hedge {
                                (Material::Vegetation, 0.8, rng.random_range(1.0..2.0))
                            } else {
                                (Material::Wall, 0.3, rng.random_range(0.6..1.5))
                            };
                            if clear_of_roads(world, cw, hw, front / 2.0, thick / 2.0, sidewalk + 0.1) {
                                world.solids.push(Solid::new(
                                    Shape::Rect { c: cw, yaw: hw, half_len: front / 2.0, half_wid: thick / 2.0 },
                                    0.0,
                                    height,
                                    material,
                                    rng.random_range(0.6..1.3),
                                ));
                            }
                        }
                    }
                } else if p.front_walls > 0.0 && rng.random_bool(0.5) {
                    // A long boundary wall along the plot.
                    let lat_w = side * (road.half_width + sidewalk + 0.6);
                    let (cw, hw) = road.path.at(s + front / 2.0, lat_w);
                    if clear_of_roads(world, cw, hw, front / 2.0, 0.15, sidewalk + 0.1) {
                        world.solids.push(Solid::new(
                            Shape::Rect { c: cw, yaw: hw, half_len: front / 2.0, half_wid: 0.15 },
                            0.0,
                            rng.random_range(1.2..2.5),
                            Material::Wall,
                            rng.random_range(0.6..1.3),
                        ));
                    }
                }
            }
            s += front + gap;
        }

        // Street lights at the kerb.
        let mut s = s_lo + rng.random_range(0.0..p.pole_spacing);
        while s < s_hi {
            let lat = side * (road.half_width + if p.barriers { 1.5 } else { 0.3 });
            let (c, _) = road.path.at(s, lat);
            if world.ground.contains(c) && world.ground.edge(c) > 0.0 {
                world.solids.push(Solid::new(
                    Shape::Disc { c, r: 0.12 },
                    0.0,
                    rng.random_range(6.0..9.0),
                    Material::Pole,
                    rng.random_range(0.7..1.4),
                ));
            }
            s += p.pole_spacing * rng.random_range(0.8..1.2);
        }

        // Street furniture (bins, bollards, signs, posts) behind the pavement: point scatterers.
        let n_small = ((s_hi - s_lo) / 100.0 * p.small_per_100m).round() as usize;
        for _ in 0..n_small {
            let s = rng.random_range(s_lo..s_hi);
            let off = road.half_width + p.sidewalk + rng.random_range(0.4..if p.barriers { 20.0 } else { 6.0 });
            let (c, _) = road.path.at(s, side * off);
            if world.ground.contains(c) && world.ground.edge(c) > p.sidewalk + 0.3 {
                world.solids.push(Solid::new(
                    Shape::Disc { c, r: rng.random_range(0.08..0.35) },
                    0.0,
                    rng.random_range(0.8..2.8),
                    Material::Pole,
                    rng.random_range(0.15..1.0),
                ));
            }
        }

        // Fences and low walls across the open ground, roughly parallel to the road.
        let n_fences = ((s_hi - s_lo) / 100.0 * p.fences_per_100m).round() as usize;
        for _ in 0..n_fences {
            let s = rng.random_range(s_lo..s_hi);
            let off = road.half_width + p.sidewalk + rng.random_range(4.0..60.0);
            let half_len = rng.random_range(10.0..45.0);
            let (c, h) = road.path.at(s, side * off);
            let yaw = h + if rng.random_bool(0.3) { FRAC_PI_2 } else { rng.random_range(-0.1..0.1) };
            if clear_of_roads(world, c, yaw, half_len, 0.1, p.sidewalk + 0.5) {
                world.solids.push(Solid::new(
                    Shape::Rect { c, yaw, half_len, half_wid: 0.1 },
                    0.0,
                    rng.random_range(1.0..2.0),
                    Material::Wall,
                    rng.random_range(0.3..1.0),
                ));
            }
        }

        // Motorway guard rails: segments following the road, at both kerbs and (from one side
        // only) in the central reservation.
        if p.barriers {
            let lats: &[f64] = if side > 0.0 { &[0.0, 1.0] } else { &[1.0] };
            for &frac in lats {
                let lat = side * (frac * (road.half_width + 0.8) + (1.0 - frac) * 0.3);
                let mut s = s_lo;
                while s < s_hi {
                    let (c, h) = road.path.at(s + 2.0, lat);
                    if world.ground.contains(c) {
                        world.solids.push(Solid::new(
                            Shape::Rect { c, yaw: h, half_len: 2.0, half_wid: 0.1 },
                            0.3,
                            0.8,
                            Material::Barrier,
                            1.0,
                        ));
                    }
                    s += 4.0;
                }
            }
        }

        // Trees in the verge.
        let n_trees = ((s_hi - s_lo) / 100.0 * p.trees_per_100m).round() as usize;
        for _ in 0..n_trees {
            let s = rng.random_range(s_lo..s_hi);
            let off = road.half_width + p.sidewalk + rng.random_range(1.5..if p.barriers { 30.0 } else { 10.0 });
            let (c, _) = road.path.at(s, side * off);
            if !world.ground.contains(c) || world.ground.edge(c) < p.sidewalk + 1.0 {
                continue;
            }
            let crown = rng.random_range(1.5..3.5);
            if world.ground.edge(c) < p.sidewalk + crown * 0.5 {
                continue;
            }
            world.solids.push(Solid::new(Shape::Disc { c, r: 0.25 }, 0.0, 3.0, Material::Pole, 0.4));
            world.solids.push(Solid::new(
                Shape::Disc { c, r: crown },
                2.5,
                2.5 + crown * 2.2,
                Material::Vegetation,
                rng.random_range(0.6..1.4),
            ));
        }
    }
}

/// Large vegetation patches (bushes, copses) away from the roads: the diffuse blobs of real
/// radar images.
pub(crate) fn place_patches(world: &mut World, p: &Params, rng: &mut ChaCha8Rng) {
    let (s_lo, s_hi) = world.roads[0].path.s_range();
    let n = ((s_hi - s_lo) / 100.0 * p.patches_per_100m * 2.0).round() as usize;
    for _ in 0..n {
        let s = rng.random_range(s_lo..s_hi);
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let off = world.roads[0].half_width + rng.random_range(12.0..90.0);
        let (c, h) = world.roads[0].path.at(s, side * off);
        let half_len = rng.random_range(3.0..12.0);
        let half_wid = rng.random_range(2.0..8.0);
        let yaw = h + rng.random_range(-0.5..0.5);
        if !clear_of_roads(world, c, yaw, half_len, half_wid, p.sidewalk + 1.0) {
            continue;
        }
        // Keep patches out of buildings (a quick bounding-circle test).
        let r = half_len.hypot(half_wid);
        let overlaps = world.solids.iter().any(|s| {
            let (bc, br) = s.bound();
            s.material == Material::Building && (bc[0] - c[0]).hypot(bc[1] - c[1]) < br + r
        });
        if overlaps {
            continue;
        }
        let height = rng.random_range(1.5..6.0);
        push_copse(world, c, yaw, half_len, half_wid, height, rng);
    }
}

/// A copse or shrubbery filling the rectangle (centre `c`, heading `yaw`, half sizes) with 2-6
/// overlapping discs of vegetation: the irregular blobs of real radar images.
pub(crate) fn push_copse(
    world: &mut World,
    c: [f64; 2],
    yaw: f64,
    half_len: f64,
    half_wid: f64,
    height: f64,
    rng: &mut ChaCha8Rng,
) {
    let (sn, cs) = yaw.sin_cos();
    let n = rng.random_range(2..=6usize);
    let reflect = rng.random_range(0.5..1.6);
    for _ in 0..n {
        let r = rng.random_range(0.5..1.0) * half_wid.max(1.0);
        let u = rng.random_range(-1.0..1.0) * (half_len - r).max(0.0);
        let v = rng.random_range(-1.0..1.0) * (half_wid - r).max(0.0);
        let q = [c[0] + cs * u - sn * v, c[1] + sn * u + cs * v];
        world.solids.push(Solid::new(
            Shape::Disc { c: q, r },
            0.0,
            height * rng.random_range(0.7..1.0),
            Material::Vegetation,
            reflect * rng.random_range(0.8..1.25),
        ));
    }
}

/// Objects scattered over the whole visible area away from the roads: the clutter a real
/// radar image is full of (gardens, copses, sheds, houses, fences).
pub(crate) fn place_background(world: &mut World, p: &Params, rng: &mut ChaCha8Rng) {
    let (lo, hi) = world.ground.extent();
    let area_ha = (hi[0] - lo[0]) * (hi[1] - lo[1]) / 10_000.0;
    let n = (area_ha * p.background_per_ha).round() as usize;
    let mut placed: Vec<([f64; 2], f64)> =
        world.solids.iter().filter(|s| s.material == Material::Building).map(|s| s.bound()).collect();
    for _ in 0..n {
        let c = [rng.random_range(lo[0]..hi[0]), rng.random_range(lo[1]..hi[1])];
        let yaw = rng.random_range(0.0..PI);
        let u: f64 = rng.random();
        let (material, half_len, half_wid, height) = if u < p.background_veg {
            (Material::Vegetation, rng.random_range(2.0..10.0), rng.random_range(1.5..6.0), rng.random_range(1.5..8.0))
        } else if u < p.background_veg + p.background_building {
            (Material::Building, rng.random_range(2.5..12.0), rng.random_range(2.5..8.0), rng.random_range(2.5..10.0))
        } else {
            (Material::Wall, rng.random_range(5.0..25.0), 0.1, rng.random_range(1.0..2.0))
        };
        if !clear_of_roads(world, c, yaw, half_len, half_wid, p.sidewalk + 2.0) {
            continue;
        }
        let r = half_len.hypot(half_wid);
        if placed.iter().any(|(bc, br)| (bc[0] - c[0]).hypot(bc[1] - c[1]) < br + r) {
            continue;
        }
        placed.push((c, r));
        if material == Material::Vegetation {
            push_copse(world, c, yaw, half_len, half_wid, height, rng);
            continue;
        }
        world.solids.push(Solid::new(
            Shape::Rect { c, yaw, half_len, half_wid },
            0.0,
            height,
            material,
            rng.random_range(0.4..1.5),
        ));
    }
}

/// Draws a vehicle class with the scenario's share of heavy vehicles.
pub(crate) fn vehicle_class(rng: &mut ChaCha8Rng, heavy_share: f64) -> Class {
    let u: f64 = rng.random();
    if u < heavy_share * 0.6 {
        Class::Truck
    } else if u < heavy_share {
        Class::Bus
    } else if u < heavy_share + 0.13 {
        Class::Van
    } else if u < heavy_share + 0.2 {
        Class::Motorbike
    } else {
        Class::Car
    }
}

pub(crate) fn new_track(class: Class, motion: Motion, rng: &mut ChaCha8Rng) -> Track {
    let (width, length, height) = draw_dims(class, rng);
    let mut members = Vec::new();
    if class == Class::GroupOfPedestrians {
        let n = rng.random_range(2..=5usize);
        // Members spread over the group's footprint, at least 0.6 m apart.
        let mut tries = 0;
        while members.len() < n && tries < 200 {
            tries += 1;
            let m = [
                rng.random_range(-(length / 2.0 - 0.3)..(length / 2.0 - 0.3)),
                rng.random_range(-(width / 2.0 - 0.3)..(width / 2.0 - 0.3)),
            ];
            if members.iter().all(|q: &[f64; 2]| (q[0] - m[0]).hypot(q[1] - m[1]) > 0.65) {
                members.push(m);
            }
        }
    }
    Track { class, width, length, height, motion, members, reflect: rng.random_range(0.6..1.5) }
}

/// Parked cars and vans in the kerbside parking strips.
pub(crate) fn place_parked(world: &mut World, road_idx: usize, p: &Params, rng: &mut ChaCha8Rng) {
    if !p.parking || p.parked_prob <= 0.0 {
        return;
    }
    let road = world.roads[road_idx].clone();
    let (s_lo, s_hi) = road.path.s_range();
    let ego_start = world.ego_pose(0.0).0;
    for side in [1.0f64, -1.0] {
        let mut s = s_lo;
        while s < s_hi {
            let class = if rng.random_bool(0.8) { Class::Car } else { Class::Van };
            let mut track = new_track(class, Motion::Parked { c: [0.0; 2], yaw: 0.0 }, rng);
            let slot = track.length + rng.random_range(0.8..2.5);
            let place = rng.random_bool(p.parked_prob);
            let (c, h) = road.path.at(s + slot / 2.0, side * (road.half_width - 1.1));
            s += slot;
            if !place || !world.ground.contains(c) {
                continue;
            }
            // Not inside another road's carriageway (the junction) or on the parked ego.
            let in_other = world.roads.iter().enumerate().any(|(k, other)| {
                k != road_idx && {
                    let (_, lat) = other.path.project(c);
                    lat.abs() < other.half_width + track.length
                }
            });
            let on_ego = world.ego.speed == 0.0 && (c[0] - ego_start[0]).hypot(c[1] - ego_start[1]) < 8.0;
            if in_other || on_ego {
                continue;
            }
            let yaw = if rng.random_bool(0.8) == (side > 0.0) { h } else { h + PI };
            track.motion = Motion::Parked { c, yaw };
            world.tracks.push(track);
        }
    }
}

/// Moving traffic in every lane, cyclists and pedestrians on the pavements.
pub(crate) fn place_movers(world: &mut World, road_idx: usize, p: &Params, duration: f64, rng: &mut ChaCha8Rng) {
    let road = world.roads[road_idx].clone();
    let (s_lo, s_hi) = road.path.s_range();
    let t_mid = duration / 2.0;
    let ego_mid = world.ego_pose(t_mid).0;
    // Arc length of this road nearest to the ego at mid-sequence.
    let (s_ego_mid, _) = road.path.project(ego_mid);
    let ego_s_along = |t: f64| world.ego.s0 + world.ego.speed * t;
    let on_main = road_idx == 0;

    // Lanes: dir +1 on the left of the centreline (UK traffic keeps left), -1 on the right.
    for dir in [1.0f64, -1.0] {
        for lane in 0..road.lanes {
            let lateral = dir * (lane as f64 + 0.5) * road.lane_w;
            let ego_lane = on_main && dir > 0.0 && (lateral - world.ego.lateral).abs() < 0.5;
            let speed = if ego_lane && world.ego.speed > 0.0 {
                world.ego.speed
            } else {
                uniform(rng, p.lane_speed) * if lane + 1 == road.lanes && road.lanes > 1 { 0.85 } else { 1.0 }
            };
            let rel = (speed * dir - if on_main { world.ego.speed } else { 0.0 }).abs();
            let reach = 130.0 + rel * t_mid;
            let mut s = s_ego_mid - reach + rng.random_range(0.0..p.lane_gap.1);
            while s < s_ego_mid + reach {
                let class = vehicle_class(rng, p.heavy_share);
                let track = new_track(class, Motion::Parked { c: [0.0; 2], yaw: 0.0 }, rng);
                let s0 = s - dir * speed * t_mid;
                s += track.length + uniform(rng, p.lane_gap) + speed * 0.8;
                if s0 < s_lo || s0 > s_hi {
                    continue;
                }
                if ego_lane
                    && ((s0 - ego_s_along(0.0)).abs() < 20.0
                        || world.ego.speed == 0.0 && (s0 - ego_s_along(0.0)).abs() < 25.0)
                {
                    continue;
                }
                let mut track = track;
                track.motion = Motion::Lane { road: road_idx, s0, ds_dt: dir * speed, lateral };
                world.tracks.push(track);
            }
        }
    }

    if !p.pedestrians {
        return;
    }
    // Pavements: cyclists 0.9 m from the kerb, two walking lanes further in.
    for side in [1.0f64, -1.0] {
        let base = road.half_width;
        let subs = [
            (0.9, Class::Bicycle, (4.0, 6.5), p.cyclist_gap),
            (p.sidewalk * 0.6, Class::Pedestrian, (1.1, 1.6), p.walker_gap),
            (p.sidewalk * 0.85, Class::Pedestrian, (1.0, 1.5), p.walker_gap),
        ];
        for (k, (off, class, speed_range, gap)) in subs.into_iter().enumerate() {
            let dir = if k == 2 {
                -1.0
            } else if rng.random_bool(0.5) {
                1.0
            } else {
                -1.0
            };
            let speed = uniform(rng, speed_range);
            let lateral = side * (base + off);
            let rel = (speed * dir - if on_main { world.ego.speed } else { 0.0 }).abs();
            let reach = 120.0 + rel * t_mid;
            let mut s = s_ego_mid - reach + rng.random_range(0.0..gap.1);
            while s < s_ego_mid + reach {
                let class =
                    if class == Class::Pedestrian && rng.random_bool(0.25) { Class::GroupOfPedestrians } else { class };
                let s0 = s - dir * speed * t_mid;
                let mut track = new_track(class, Motion::Parked { c: [0.0; 2], yaw: 0.0 }, rng);
                s += track.length + uniform(rng, gap);
                // Groups fill the pavement: centre them on it.
                let lat = if class == Class::GroupOfPedestrians {
                    side * (base + p.sidewalk * 0.6).max(base + track.width / 2.0 + 0.1)
                } else {
                    lateral
                };
                if s0 < s_lo || s0 > s_hi {
                    continue;
                }
                track.motion = Motion::Lane { road: road_idx, s0, ds_dt: dir * speed, lateral: lat };
                world.tracks.push(track);
            }
        }
    }
}
