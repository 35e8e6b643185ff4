//! The synthetic world of one sequence: roads, ground, static clutter, parked and moving tracks
//! and the ego trajectory, in world metres (x east, y north, z up from the ground), plus the 2-D
//! ray casting that both sensor models share.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use rand::Rng;
use rand_chacha::ChaCha8Rng;

pub(crate) use radiate_io::Class;

/// Footprints, prisms, ray casting, road centrelines.
mod geometry;
/// The ground raster.
mod ground;
/// Surface materials and their sensor response.
mod material;
/// Where things go: scenario parameters and placement.
mod place;
#[cfg(test)]
mod tests;

pub(crate) use geometry::*;
pub(crate) use ground::*;
pub(crate) use material::*;
pub(crate) use place::*;

/// Scene layouts, named after RADIATE's sequence prefixes (data-specs/radiate.md, The official split: junction = parked
/// ego, city/rural = urban, motorway = motorway, night/rain/fog/snow = suburban or motorway).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Scenario {
    /// Dense buildings, parked cars, pedestrians, one lane each way.
    City,
    /// City-like crossroads; the ego is parked at the kerb (as in RADIATE's junction sequences).
    Junction,
    /// Three lanes each way, barriers, fast traffic, trees, sparse large buildings.
    Motorway,
    /// Houses with front gardens, hedges, trees, fewer parked cars.
    Suburban,
}

/// Road geometry of the main road.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum RoadKind {
    /// A straight road.
    Straight,
    /// A straight road, an arc, a straight road.
    Curve,
    /// A straight road crossed by a perpendicular one ahead of the ego.
    Junction,
}

/// A road: its centreline and cross-section.
#[derive(Debug, Clone)]
pub(crate) struct Road {
    pub path: Path,
    /// Lanes in each direction.
    pub lanes: usize,
    /// Lane width (m).
    pub lane_w: f64,
    /// Half width of the carriageway from the centreline to the kerb (lanes + parking strip or
    /// hard shoulder).
    pub half_width: f64,
}

/// How a track moves.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Motion {
    /// Parked: fixed centre and heading.
    Parked { c: [f64; 2], yaw: f64 },
    /// Along road `road` from arc length `s0` at `ds_dt` m/s (negative = against the path),
    /// `lateral` metres left of the centreline.
    Lane { road: usize, s0: f64, ds_dt: f64, lateral: f64 },
}

/// An annotated object.
#[derive(Debug, Clone)]
pub(crate) struct Track {
    pub class: Class,
    pub width: f64,
    pub length: f64,
    pub height: f64,
    pub motion: Motion,
    /// Members of a group: (along, across) offsets of each person from the group centre.
    pub members: Vec<[f64; 2]>,
    pub reflect: f64,
}

impl Track {
    /// Centre and facing direction (rad, CCW from +x) at time `t`.
    pub(crate) fn pose(&self, t: f64, roads: &[Road]) -> ([f64; 2], f64) {
        match self.motion {
            Motion::Parked { c, yaw } => (c, yaw),
            Motion::Lane { road, s0, ds_dt, lateral } => {
                let (p, h) = roads[road].path.at(s0 + ds_dt * t, lateral);
                (p, if ds_dt < 0.0 { h + PI } else { h })
            }
        }
    }

    /// The solids of this track at time `t`.
    pub(crate) fn push_solids(&self, t: f64, roads: &[Road], out: &mut Vec<Solid>) {
        let (c, yaw) = self.pose(t, roads);
        match self.class {
            Class::Pedestrian => {
                out.push(Solid::new(Shape::Disc { c, r: 0.3 }, 0.0, self.height, Material::Person, self.reflect))
            }
            Class::GroupOfPedestrians => {
                let (sn, cs) = yaw.sin_cos();
                for m in &self.members {
                    let p = [c[0] + cs * m[0] - sn * m[1], c[1] + sn * m[0] + cs * m[1]];
                    out.push(Solid::new(
                        Shape::Disc { c: p, r: 0.3 },
                        0.0,
                        self.height,
                        Material::Person,
                        self.reflect,
                    ));
                }
            }
            Class::Bicycle | Class::Motorbike => {
                out.push(Solid::new(
                    Shape::Rect { c, yaw, half_len: self.length / 2.0, half_wid: 0.2 },
                    0.2,
                    self.height,
                    Material::Vehicle,
                    self.reflect * if self.class == Class::Bicycle { 0.15 } else { 0.4 },
                ));
            }
            _ => out.push(Solid::new(
                Shape::Rect { c, yaw, half_len: self.length / 2.0, half_wid: self.width / 2.0 },
                0.25,
                self.height,
                Material::Vehicle,
                self.reflect,
            )),
        }
    }
}

/// The ego vehicle's trajectory: along road 0.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Ego {
    pub s0: f64,
    pub speed: f64,
    pub lateral: f64,
}

/// The values domain randomisation drew for one sequence (see `SynthConfig::randomise`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Domain {
    /// Receiver gain offset (dB) on every return and the noise floor.
    pub gain_db: f64,
    /// Noise floor factor.
    pub noise_floor: f64,
    /// Factor on the density of static clutter (background objects, fences, street furniture,
    /// trees, vegetation patches).
    pub clutter: f64,
    /// Factor on traffic density (lane gaps divided by it, parking occupancy times it).
    pub traffic: f64,
    /// Radar reflectivity factor per material ([`Material::index`]).
    pub reflectivity: [f64; 7],
}

impl Domain {
    /// No randomisation: every factor 1, no gain offset.
    #[cfg(test)]
    pub(crate) fn neutral() -> Self {
        Domain { gain_db: 0.0, noise_floor: 1.0, clutter: 1.0, traffic: 1.0, reflectivity: [1.0; 7] }
    }
}

/// A whole synthetic scene.
#[derive(Debug, Clone)]
pub(crate) struct World {
    pub roads: Vec<Road>,
    pub ground: GroundMap,
    pub solids: Vec<Solid>,
    pub tracks: Vec<Track>,
    pub ego: Ego,
    pub domain: Domain,
}

impl World {
    /// Ego position and heading (rad, CCW from +x) at time `t`.
    pub(crate) fn ego_pose(&self, t: f64) -> ([f64; 2], f64) {
        self.roads[0].path.at(self.ego.s0 + self.ego.speed * t, self.ego.lateral)
    }

    /// Static solids whose bounding circle comes within `radius` of `p`.
    pub(crate) fn static_near(&self, p: [f64; 2], radius: f64) -> Vec<Solid> {
        self.solids
            .iter()
            .filter(|s| {
                let (c, r) = s.bound();
                (c[0] - p[0]).hypot(c[1] - p[1]) < radius + r
            })
            .copied()
            .collect()
    }

    /// Indices of the tracks within `radius` of `p` at time `t`.
    pub(crate) fn tracks_near(&self, p: [f64; 2], t: f64, radius: f64) -> Vec<usize> {
        (0..self.tracks.len())
            .filter(|&k| {
                let (c, _) = self.tracks[k].pose(t, &self.roads);
                (c[0] - p[0]).hypot(c[1] - p[1]) < radius + self.tracks[k].length
            })
            .collect()
    }
}

/// Builds the world of one sequence of `duration` seconds.
pub(crate) fn build(
    scenario: Scenario,
    road_kind: RoadKind,
    duration: f64,
    domain: Domain,
    rng: &mut ChaCha8Rng,
) -> World {
    let mut p = params(scenario);
    for density in [
        &mut p.background_per_ha,
        &mut p.fences_per_100m,
        &mut p.small_per_100m,
        &mut p.trees_per_100m,
        &mut p.patches_per_100m,
    ] {
        *density *= domain.clutter;
    }
    p.parked_prob = (p.parked_prob * domain.traffic).min(1.0);
    p.lane_gap = (p.lane_gap.0 / domain.traffic, p.lane_gap.1 / domain.traffic);
    let ego_speed =
        if p.ego_speed.1 > p.ego_speed.0 { rng.random_range(p.ego_speed.0..p.ego_speed.1) } else { p.ego_speed.0 };
    let travel = ego_speed * duration;
    let margin = 140.0 + p.lane_speed.1 * duration;
    let theta0 = rng.random_range(0.0..TAU);
    let half_width = p.lanes as f64 * p.lane_w + if p.parking { 2.2 } else { p.shoulder };

    // Main road.
    let heading: Box<dyn Fn(f64) -> f64> = match road_kind {
        RoadKind::Straight | RoadKind::Junction => Box::new(move |_| theta0),
        RoadKind::Curve => {
            let radius = if scenario == Scenario::Motorway {
                rng.random_range(400.0..800.0)
            } else {
                rng.random_range(50.0..140.0)
            };
            let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let turn = rng.random_range(0.6..1.6f64).min(travel.max(60.0) / radius);
            let s_c = travel * 0.5 - radius * turn * 0.5 + rng.random_range(-20.0..20.0);
            let arc = radius * turn;
            Box::new(move |s: f64| theta0 + sign * (s - s_c).clamp(0.0, arc) / radius)
        }
    };
    let main_path = Path::new([0.0, 0.0], -margin, travel + margin, heading);
    let mut roads = vec![Road { path: main_path, lanes: p.lanes, lane_w: p.lane_w, half_width }];
    let ego_lateral = if ego_speed == 0.0 {
        half_width - 1.1
    } else if p.lanes >= 3 {
        1.5 * p.lane_w
    } else {
        0.5 * p.lane_w
    };
    let ego = Ego { s0: 0.0, speed: ego_speed, lateral: ego_lateral };

    if road_kind == RoadKind::Junction {
        let s_j =
            if ego_speed == 0.0 { rng.random_range(15.0..32.0) } else { travel * 0.5 + rng.random_range(5.0..30.0) };
        let (c, h) = roads[0].path.at(s_j, 0.0);
        let cross = Path::new(c, -margin, margin, move |_| h + FRAC_PI_2);
        roads.push(Road { path: cross, ..roads[0].clone() });
    }

    // Ground raster around the ego's path.
    let ground = build_ground(&roads, &ego, duration, p.sidewalk, rng);

    let mut world = World { roads, ground, solids: Vec::new(), tracks: Vec::new(), ego, domain };
    for road_idx in 0..world.roads.len() {
        place_static(&mut world, road_idx, &p, rng);
    }
    place_patches(&mut world, &p, rng);
    place_background(&mut world, &p, rng);
    for road_idx in 0..world.roads.len() {
        place_parked(&mut world, road_idx, &p, rng);
        place_movers(&mut world, road_idx, &p, duration, rng);
    }
    remove_overlaps(&mut world, duration);
    world
}

/// Lanes are collision-free by construction (one speed per lane), but crossing roads, the two
/// walking lanes and the cycle lane are not coordinated: drop every moving track whose
/// footprint would overlap an earlier track's at some time of the sequence (sampled every
/// 0.1 s), so that no two objects ever share space.
fn remove_overlaps(world: &mut World, duration: f64) {
    let n_steps = (duration / 0.1).ceil() as usize + 1;
    let times: Vec<f64> = (0..n_steps).map(|k| k as f64 * 0.1).collect();
    let poses: Vec<Vec<([f64; 2], f64)>> =
        world.tracks.iter().map(|t| times.iter().map(|&time| t.pose(time, &world.roads)).collect()).collect();
    let radius = |t: &Track| 0.5 * t.length.hypot(t.width);
    let moving = |t: &Track| matches!(t.motion, Motion::Lane { .. });
    let mut keep = vec![true; world.tracks.len()];
    for i in 0..world.tracks.len() {
        let ti = &world.tracks[i];
        for j in 0..i {
            let tj = &world.tracks[j];
            if !keep[j] || !(moving(ti) || moving(tj)) {
                continue;
            }
            let reach = radius(ti) + radius(tj);
            let overlap = poses[i].iter().zip(&poses[j]).any(|(&(pi, yi), &(pj, yj))| {
                (pi[0] - pj[0]).hypot(pi[1] - pj[1]) < reach
                    && rects_overlap(
                        (pi, yi, ti.length / 2.0, ti.width / 2.0),
                        (pj, yj, tj.length / 2.0, tj.width / 2.0),
                    )
            });
            if overlap {
                keep[i] = false;
                break;
            }
        }
    }
    let mut k = 0;
    world.tracks.retain(|_| {
        k += 1;
        keep[k - 1]
    });
}
