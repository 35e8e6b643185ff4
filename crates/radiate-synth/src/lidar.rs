//! The Velodyne HDL-32E model: 32 beams ray-cast against the ground, the solids and the tracks,
//! with occlusion, intensity, ring index and weather, in the radar frame (x right, y forward,
//! z up).

use std::f64::consts::TAU;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::radar::world_dir;
use super::scene::{self, Ground, Hit, Material, Solid, World};
use super::weather::{FogOutcome, WeatherEffects, fog_point};

/// Scale from the material intensities to the reported 0-255 values: 0.6 brings the synthetic
/// fog sequence's mean intensity (5.9 before) to the real fog_6_0 sample's 3.5
/// (`lidar.intensity_mean` of `radfuse synth-report`, docs/SYNTHETIC.md); the relative
/// reflectivities of the materials are unchanged.
const INTENSITY_GAIN: f64 = 0.6;

/// Beams (HDL-32E user manual: 32 lasers).
pub const BEAMS: usize = 32;
/// Lowest beam elevation (degrees; HDL-32E: -30.67 to +10.67 in 1.33 degree steps).
pub const ELEVATION_MIN_DEG: f64 = -30.67;
/// Highest beam elevation (degrees).
pub const ELEVATION_MAX_DEG: f64 = 10.67;
/// Firings per revolution: HDL-32E fires all lasers every 46.08 us, ~2170 times per turn at
/// 10 Hz (0.166 degrees).
pub const FIRINGS: usize = 2170;
/// Revolution period (s) at 10 Hz.
pub const SWEEP_S: f64 = 0.1;

/// One Lidar return, as written to the CSV.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub intensity: u8,
    pub ring: u8,
}

/// Parameters of one scan.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ScanSetup {
    /// Sensor height above the ground (m).
    pub height: f64,
    /// Maximum range (m).
    pub max_range: f64,
    /// Fog extinction (1/m) of the SeeingThroughFog model; 0 = no fog.
    pub fog_beta: f64,
}

/// Elevation of ring `k` (0 = lowest), degrees.
pub(crate) fn elevation_deg(ring: usize) -> f64 {
    ELEVATION_MIN_DEG + ring as f64 * (ELEVATION_MAX_DEG - ELEVATION_MIN_DEG) / (BEAMS - 1) as f64
}

/// One revolution starting at `t_start` (the scan's time stamp marks the start of the
/// revolution), firing from forward, clockwise; points in firing order, rings ascending.
pub(crate) fn scan(
    world: &World,
    t_start: f64,
    setup: &ScanSetup,
    weather: &WeatherEffects,
    rng: &mut ChaCha8Rng,
) -> Vec<Point> {
    let t_mid = t_start + SWEEP_S / 2.0;
    let (ego_mid, _) = world.ego_pose(t_mid);
    let statics = world.static_near(ego_mid, setup.max_range + 10.0);
    let movers = world.tracks_near(ego_mid, t_mid, setup.max_range + 15.0);
    let tans: Vec<f64> = (0..BEAMS).map(|k| elevation_deg(k).to_radians().tan()).collect();
    let beta = if setup.fog_beta > 0.0 { setup.fog_beta } else { weather.lidar_beta };
    let particle_p = weather.lidar_particles as f64 / (FIRINGS * BEAMS) as f64;
    let mut solids: Vec<Solid> = Vec::with_capacity(statics.len() + movers.len() * 4);
    let mut hits: Vec<Hit> = Vec::new();
    let mut points = Vec::with_capacity(FIRINGS * BEAMS * 3 / 4);
    // The free-running scanner is not phase-locked to the stamp: a random start within a firing.
    let phase: f64 = rng.random();
    for a in 0..FIRINGS {
        let t = t_start + (a as f64 + 0.5) / FIRINGS as f64 * SWEEP_S;
        let az = (a as f64 + phase) / FIRINGS as f64 * TAU;
        let (o, heading) = world.ego_pose(t);
        solids.clear();
        solids.extend_from_slice(&statics);
        for &k in &movers {
            world.tracks[k].push_solids(t, &world.roads, &mut solids);
        }
        let dir = world_dir(heading, az);
        scene::cast(o, dir, setup.max_range, &solids, &mut hits);
        let (sa, ca) = az.sin_cos();
        for (ring, &tan_e) in tans.iter().enumerate() {
            if on_roof(sa, ca, tan_e) {
                continue;
            }
            let Some((mut d, intensity)) = first_return(world, o, dir, tan_e, &hits, setup, weather, rng) else {
                continue;
            };
            let mut intensity = intensity * INTENSITY_GAIN;
            // Precipitation: a drop or flake in front of the target answers first.
            if particle_p > 0.0 && rng.random_bool(particle_p.min(1.0)) {
                let dp = rng.random_range(0.8..weather.lidar_particle_range_m.max(1.0));
                if dp < d {
                    d = dp;
                    intensity = rng.random_range(0.0..6.0);
                }
            }
            if weather.lidar_dropout > 0.0 && rng.random_bool(weather.lidar_dropout) {
                continue;
            }
            let sec = (1.0 + tan_e * tan_e).sqrt();
            let mut range = d * sec;
            if beta > 0.0 {
                let (u1, u2, u3) = (rng.random(), rng.random(), rng.random());
                match fog_point(range, intensity / 255.0, beta, u1, u2, u3) {
                    FogOutcome::Lost => continue,
                    FogOutcome::Kept { range: r, intensity: i } => {
                        range = r;
                        intensity = i * 255.0;
                    }
                }
            }
            // Range noise (HDL-32E accuracy +-2 cm).
            range += (rng.random::<f64>() - 0.5) * 0.04;
            let horiz = range / sec;
            points.push(Point {
                x: horiz * sa,
                y: horiz * ca,
                z: horiz * tan_e,
                intensity: intensity.round().clamp(0.0, 255.0) as u8,
                ring: ring as u8,
            });
        }
    }
    points
}

/// Height of the ego's roof below the Lidar (m). A downward beam meets the roof plane
/// `ROOF_BELOW_M / tan(-elevation)` away; where that lies inside the ego's outline
/// (`radiate_io::radar::EGO_FRONT_M`: 1 m ahead and to either side, 5 m behind) the roof stops
/// it, and it gives no scene point ([`on_roof`]). [fit] to the real fog_6_0 sample's points per
/// ring beyond 1.8 m: rings 0-7 (-30.7 to -21.3 degrees) return 8-190 points per scan against
/// 600-1,100 for rings 12-31, ring 8 (-20.0 degrees) 591, and within 45 degrees of straight
/// behind nothing below ring 13 and 0-74 per ring up to ring 19 (-5.3 degrees) against 223 on
/// ring 20 (docs/SYNTHETIC.md, "The ego vehicle"). 0.375 m stops rings 0-7 all round (they
/// meet the roof within 0.96 m), ring 8 within 76 degrees of straight back, and straight back
/// every ring up to 19 (4.0 m out).
const ROOF_BELOW_M: f64 = 0.375;

/// Whether the beam at azimuth (sin, cos) `sa`, `ca` (clockwise from forward) with elevation
/// tangent `tan_e` ends on the ego's own roof ([`ROOF_BELOW_M`]).
fn on_roof(sa: f64, ca: f64, tan_e: f64) -> bool {
    if tan_e >= 0.0 {
        return false;
    }
    let d = ROOF_BELOW_M / -tan_e;
    radiate_io::radar::inside_ego(d * sa, d * ca)
}

/// Horizontal distance and intensity (0-255) of the first return of the beam with elevation
/// tangent `tan_e` along the 2-D ray, or `None`.
#[allow(clippy::too_many_arguments)]
fn first_return(
    world: &World,
    o: [f64; 2],
    dir: [f64; 2],
    tan_e: f64,
    hits: &[Hit],
    setup: &ScanSetup,
    weather: &WeatherEffects,
    rng: &mut ChaCha8Rng,
) -> Option<(f64, f64)> {
    let h = setup.height;
    let max_d = setup.max_range / (1.0 + tan_e * tan_e).sqrt();
    let sin_e = (tan_e / (1.0 + tan_e * tan_e).sqrt()).abs();
    let mut best: Option<(f64, f64)> = None;
    for hit in hits {
        if hit.d_in >= max_d {
            break;
        }
        let zb = hit.z0 - h;
        let zt = hit.z1 - h;
        let z_in = tan_e * hit.d_in;
        let z_out = tan_e * hit.d_out;
        let face = if z_in >= zb && z_in <= zt {
            Some((hit.d_in, hit.cos_in))
        } else if tan_e < 0.0 && z_in > zt && z_out <= zt {
            Some((zt / tan_e, sin_e))
        } else if tan_e > 0.0 && z_in < zb && z_out >= zb {
            Some((zb / tan_e, sin_e))
        } else {
            None
        };
        let Some((d, cos_inc)) = face else { continue };
        let props = hit.material.props();
        if props.lidar_solid < 1.0 && !rng.random_bool(props.lidar_solid) {
            continue;
        }
        let mut i = props.lidar_intensity * hit.reflect * (0.35 + 0.65 * cos_inc);
        // Retro-reflectors (number plates, signs) on vehicles and poles.
        if matches!(hit.material, Material::Vehicle | Material::Pole) && rng.random_bool(0.01) {
            i = rng.random_range(90.0..130.0);
        }
        best = Some((d, i));
        break;
    }
    // The ground, if the beam points down and reaches it before any solid.
    if tan_e < 0.0 {
        let dg = h / -tan_e;
        let lost = weather.lidar_ground_dropout > 0.0 && rng.random_bool((dg / weather.lidar_ground_dropout).min(1.0));
        if dg < max_d && best.is_none_or(|(d, _)| dg < d) && !lost {
            let q = [o[0] + dir[0] * dg, o[1] + dir[1] * dg];
            let (kind, tex) = world.ground.sample(q);
            let base = match kind {
                Ground::Road => 7.0,
                Ground::Kerb => 14.0,
                Ground::Pavement => 16.0,
                Ground::Verge => 12.0 + 10.0 * tex.min(3.0),
            };
            best = Some((dg, base * weather.ground_intensity_scale * (0.45 + 0.55 * sin_e)));
        }
    }
    let (d, i) = best?;
    // Weak returns fade out towards the maximum range.
    let range = d * (1.0 + tan_e * tan_e).sqrt();
    let p_detect = ((setup.max_range - range) / (0.35 * setup.max_range) + i / 60.0).clamp(0.0, 1.0);
    if p_detect < 1.0 && !rng.random_bool(p_detect) {
        return None;
    }
    Some((d, (i + (rng.random::<f64>() - 0.5) * 3.0).max(0.0)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_roof_stops_the_lowest_rings_all_round_and_ring_8_behind() {
        let tan = |k: usize| elevation_deg(k).to_radians().tan();
        for az_deg in [0.0f64, 45.0, 90.0, 180.0, 270.0] {
            let (sa, ca) = az_deg.to_radians().sin_cos();
            assert!((0..8).all(|k| on_roof(sa, ca, tan(k))), "rings 0-7 at {az_deg} degrees");
            // Ring 16 (-9.3 degrees) meets the roof plane 2.3 m out: only behind is that roof.
            assert_eq!(on_roof(sa, ca, tan(16)), az_deg == 180.0, "ring 16 at {az_deg} degrees");
            // Ring 20 (-4.0 degrees): 5.4 m out, beyond the tailgate; upward rings never.
            assert!(!on_roof(sa, ca, tan(20)) && !on_roof(sa, ca, tan(31)), "rings 20, 31 at {az_deg}");
        }
        let ring8 = |az_deg: f64| {
            let (sa, ca) = az_deg.to_radians().sin_cos();
            on_roof(sa, ca, tan(8))
        };
        assert!(ring8(180.0) && ring8(120.0) && !ring8(90.0) && !ring8(0.0));
    }

    #[test]
    fn hdl32e_elevations() {
        assert!((elevation_deg(0) + 30.67).abs() < 1e-9);
        assert!((elevation_deg(31) - 10.67).abs() < 1e-9);
        assert!((elevation_deg(1) - elevation_deg(0) - 1.3333).abs() < 1e-3);
    }
}
