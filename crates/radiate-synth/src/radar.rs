//! The Navtech CTS350-X model: one polar sweep per frame (each azimuth rendered at the time it is
//! swept), and the polar -> Cartesian resampling with a precomputed lookup table.

use std::f64::consts::TAU;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use radiate_io::radar::{EGO_REAR_M, inside_ego};

use super::scene::{self, Ground, Hit, Material, Solid, World};
use super::weather::WeatherEffects;

/// Range bin size (m) (RADIATE SDK config.yaml `radar_calib.range_res`).
pub const RANGE_RES_M: f64 = 0.173611;
/// Range bins = polar image rows (config.yaml `range_cells`; 576 x 0.173611 m = 100 m).
pub const RANGE_BINS: usize = 576;
/// Azimuths = polar image columns (config.yaml `azimuth_cells`; 0.9 degrees each).
pub const AZIMUTHS: usize = 400;
/// Side of the Cartesian image (px); the sensor sits at pixel (576, 576) (data-specs/radiate.md).
pub const CART_SIZE: usize = 1152;

/// Sub-rays per azimuth column (the beam is integrated over the column).
const SUB_RAYS: usize = 4;
/// Range of the reference for the range law (m): a target there keeps its material power.
const R_REF: f64 = 20.0;
/// Exponent of the range law of the displayed power, `(R_REF / r)^RANGE_EXP`: 0.5, the Navtech
/// output range-compensated for all but a square root of the range. [fit] with the elevation
/// pattern ([`ELEVATION_SIGMA_DEG`]) to the real sample's bright pixels per range band
/// (`radar.bright_5_20m` ... `radar.bright_70_100m`). Session 23 had fitted 0 (0.6, fitted to
/// the far-range mean grey alone before the elevation pattern, left the 40-70 m band with half
/// the real sample's bright pixels). Once the range skirts (which grow with the range) and the
/// ghosts were in, 0 left the 70-100 m band with 1.86x the real share; 0.5 gives 1.06x there, and
/// 0.96x, 0.73x and 1.25x in the nearer bands (0.35: 1.27x at 70-100 m; 0.75: 0.62x at 40-70 m;
/// 8 x 12 synthetic frames, docs/SYNTHETIC.md, session 34).
const RANGE_EXP: f64 = 0.5;
/// Main-lobe Gaussian sigma of the two-way power pattern, in columns (0.9 degrees each): the
/// CTS350-X datasheet's horizontal beamwidth of 1.8 degrees is the one-way -3 dB width, so the
/// two-way pattern is 1.8 / sqrt(2) = 1.27 degrees = 1.41 columns FWHM, sigma = 1.41 / 2.355.
/// The real sample's point response agrees: a peak's grey drops by 55 three azimuths away
/// (`radar.peak_drop_azimuth_3`; 51 with this sigma, 33 with 0.85, the two-way reading of 1.8
/// degrees used until session 24).
const MAIN_LOBE_SIGMA: f64 = 0.6;
/// Side-lobe level at 3 columns off the beam axis, falling as 1/k^1.2 to 25 columns: 0.001
/// (-35 dB at 3 columns). A two-way pattern squares the one-way side lobes of the antenna
/// (-20 to -30 dB for a slotted waveguide), so they lie far below the main lobe: the real
/// sample's peaks fall to the background 8 azimuths away (`radar.peak_drop_azimuth_8`: 80 real,
/// 80 synthetic at 0.001, 52 at 0.1). Session 23 had fitted 0.1 (-15 dB) to the background's
/// azimuth correlation, which drew bright bars of +-25 columns through every strong return; that
/// correlation belongs to the receiver's noise ([`NOISE_AZIMUTH`]).
const SIDE_LOBE: f64 = 0.001;
/// Half width of the azimuth kernel (columns).
const KERNEL_HALF: usize = 25;
/// Objects lower than this (m) shadow only part of the beam (antenna height ~1.9 m).
const LOW_OBJECT_M: f64 = 1.7;
/// Grey levels per dB of displayed power and the grey level of the mean receiver noise ([fit]
/// to the histogram of the real sample, docs/SYNTHETIC.md).
const GREY_PER_DB: f64 = 3.4;
const NOISE_GREY: f64 = 23.0;
/// Mean receiver noise power, in the units of the scene's backscatter (each sequence's
/// `randomise.noise_floor` factor times this): 0.7, 1.5 dB under the level the scene's units were
/// first scaled to. [fit] to the real sample's background once the ground's textured clutter,
/// the range skirts and the ghosts had been added on top of it: at 1.0 the background was
/// brighter and less spiky than the real one (`radar.grey_p50` 24 against 21,
/// `radar.speckle_k_shape` 1.12 against 0.76); at 0.7 the textured ground shows through the
/// noise as the real clutter does (19.9 and 0.80 on 8 x 12 synthetic frames; docs/SYNTHETIC.md,
/// session 34).
const NOISE_POWER: f64 = 0.7;
/// Per-column receiver gain jitter (dB, standard deviation): the vertical streaks of real polar
/// images.
const COLUMN_JITTER_DB: f64 = 0.8;

/// Renders one sweep ending at `t_end` (scene seconds), of duration `sweep`, as the polar image
/// (row-major, `RANGE_BINS` rows x `AZIMUTHS` columns).
pub(crate) fn render_polar(
    world: &World,
    t_end: f64,
    sweep: f64,
    weather: &WeatherEffects,
    rng: &mut ChaCha8Rng,
) -> Vec<u8> {
    let t_mid = t_end - sweep / 2.0;
    let (ego_mid, _) = world.ego_pose(t_mid);
    let reach = RANGE_BINS as f64 * RANGE_RES_M;
    let statics = world.static_near(ego_mid, reach + 15.0);
    let movers = world.tracks_near(ego_mid, t_mid, reach + 20.0);
    let mut power = vec![0f64; RANGE_BINS * AZIMUTHS];
    let mut solids: Vec<Solid> = Vec::with_capacity(statics.len() + movers.len() * 4);
    let mut hits: Vec<Hit> = Vec::new();
    let mut ghost_hits: Vec<Hit> = Vec::new();
    let mut profile = vec![0f64; RANGE_BINS];
    let gain: Vec<f64> =
        (0..RANGE_BINS).map(|b| (R_REF / ((b as f64 + 0.5) * RANGE_RES_M).max(4.0)).powf(RANGE_EXP)).collect();
    // The elevation pattern's gain on the ground, per range bin (the same for every ray).
    let ground_el: Vec<f64> =
        (0..RANGE_BINS).map(|b| elevation_gain(0.0, 0.0, (b as f64 + 0.5) * RANGE_RES_M)).collect();

    for col in 0..AZIMUTHS {
        let t = t_end - sweep + (col as f64 + 0.5) / AZIMUTHS as f64 * sweep;
        let (o, heading) = world.ego_pose(t);
        solids.clear();
        solids.extend_from_slice(&statics);
        for &k in &movers {
            world.tracks[k].push_solids(t, &world.roads, &mut solids);
        }
        profile.iter_mut().for_each(|p| *p = 0.0);
        for sub in 0..SUB_RAYS {
            let az = (col as f64 + (sub as f64 + 0.5) / SUB_RAYS as f64 - 0.5) * TAU / AZIMUTHS as f64;
            let dir = world_dir(heading, az);
            ego_body(az, &mut profile);
            scene::cast(o, dir, reach, &solids, &mut hits);
            trace(world, o, dir, &hits, weather, &ground_el, &mut profile);
            ghosts(&world.domain, o, dir, &hits, &solids, &mut ghost_hits, &mut profile);
        }
        for (b, p) in profile.iter().enumerate() {
            power[b * AZIMUTHS + col] = p / SUB_RAYS as f64 * gain[b];
        }
    }

    to_grey(&power, weather, &world.domain, rng)
}

/// The ego vehicle's body around the antenna: its outline is `radiate_io::radar`'s
/// ([`radiate_io::radar::EGO_FRONT_M`]: 1 m ahead, 1 m to either side, 5 m behind); behind, the return is full to
/// [`EGO_REAR_FULL_M`] and falls linearly to nothing at the outline's end (the rear window and
/// the tailgate drop away below the antenna). Measured on the real fog_6_0 sample's polar images
/// (18 frames): within +-15 degrees of straight behind, the grey stays at 61-78 out to 3.6 m and
/// falls to the background (26) over 3.6-5.7 m; the bright sector is about +-20 degrees wide at
/// 2.6 m, the width of a car (`radar.ego_rear`, docs/SYNTHETIC.md).
const EGO_REAR_FULL_M: f64 = 3.5;
/// Power per metre of ray over the ego's body (noise units at R_REF): the roof, roof rails and
/// tailgate below the antenna, seen through the elevation pattern at a few metres. [fit] to
/// `radar.ego_rear` of the real sample.
const EGO_POWER_PER_M: f64 = 300.0;

/// Adds the ego body's return to one sub-ray's `profile` (the ray at azimuth `az`, rad clockwise
/// from forward): a return along the ray, per range bin, wherever the bin's centre lies over the
/// body ([`radiate_io::radar::EGO_FRONT_M`]). Every real RADIATE image carries it; RADIATE never annotates the ego,
/// so a detector has to learn that the blob behind the sensor is no vehicle.
fn ego_body(az: f64, profile: &mut [f64]) {
    let (s, c) = az.sin_cos();
    for (b, v) in profile.iter_mut().enumerate() {
        let r = (b as f64 + 0.5) * RANGE_RES_M;
        let (ahead, side) = (r * c, r * s);
        if !inside_ego(side, ahead) {
            break;
        }
        let behind = -ahead;
        let w = if behind <= EGO_REAR_FULL_M { 1.0 } else { (EGO_REAR_M - behind) / (EGO_REAR_M - EGO_REAR_FULL_M) };
        *v += EGO_POWER_PER_M * w * RANGE_RES_M;
    }
}

/// World direction of the radar azimuth `az` (rad, clockwise from forward) for an ego heading
/// `heading` (rad, CCW from +x).
#[inline]
pub(crate) fn world_dir(heading: f64, az: f64) -> [f64; 2] {
    let (sh, ch) = heading.sin_cos();
    let (sa, ca) = az.sin_cos();
    // forward = (ch, sh), right = (sh, -ch).
    [ca * ch + sa * sh, ca * sh - sa * ch]
}

/// Adds one ray's returns to `profile` (linear power per range bin, noise units at R_REF);
/// `ground_el` is the elevation gain of the ground per range bin.
fn trace(
    world: &World,
    o: [f64; 2],
    dir: [f64; 2],
    hits: &[Hit],
    weather: &WeatherEffects,
    ground_el: &[f64],
    profile: &mut [f64],
) {
    let bin_of = |d: f64| (d / RANGE_RES_M) as usize;
    let mut trans = 1.0f64;
    let mut next = 0usize;
    // Active volume objects: (exit distance, power per metre, extinction per metre, transmit).
    let mut volumes: Vec<(f64, f64, f64, f64)> = Vec::new();
    let step_att = (-weather.radar_attenuation_per_m * RANGE_RES_M).exp();
    for b in 0..RANGE_BINS {
        let r_hi = (b + 1) as f64 * RANGE_RES_M;
        let r_mid = (b as f64 + 0.5) * RANGE_RES_M;
        while next < hits.len() && hits[next].d_in < r_hi {
            let h = &hits[next];
            next += 1;
            let props = h.material.props();
            let c = h.cos_in;
            let reflect = h.reflect * world.domain.reflectivity[h.material.index()];
            // The elevation pattern dims what lies below (or above) the beam: low objects and
            // the ground near the sensor.
            let (z0, z1) = return_span(h);
            let g_el = elevation_gain(z0, z1, h.d_in);
            let ret = g_el * reflect * (props.radar_facing * c.powi(props.facing_exp) + props.radar_diffuse * c);
            if ret > 0.0 {
                // A surface return spreads over the bin it starts in and the next one.
                // Rough surfaces (facades, fences) return from a few tens of cm behind the
                // face as well.
                let bb = bin_of(h.d_in).min(RANGE_BINS - 1);
                let tail: &[f64] = match h.material {
                    Material::Building | Material::Wall | Material::Barrier => &[0.5, 0.3, 0.15, 0.08, 0.04],
                    _ => &[0.7, 0.3],
                };
                for (k, w) in tail.iter().enumerate() {
                    if bb + k < RANGE_BINS {
                        profile[bb + k] += w * ret * trans;
                    }
                }
            }
            // What the object lets through (low objects shadow only part of the beam).
            let (transmit, extinction) = passage(h);
            if props.radar_volume > 0.0 {
                volumes.push((h.d_out, props.radar_volume * reflect * g_el, extinction, transmit));
            } else {
                trans *= transmit;
            }
        }
        // Volume scattering inside vegetation and vehicles; extinction dims what lies behind.
        if !volumes.is_empty() {
            let mut k = 0;
            while k < volumes.len() {
                let (d_out, density, ext, transmit) = volumes[k];
                if r_mid > d_out {
                    trans *= transmit;
                    volumes.swap_remove(k);
                    continue;
                }
                profile[b] += density * RANGE_RES_M * trans;
                trans *= (-ext * RANGE_RES_M).exp();
                k += 1;
            }
        }
        if trans < 1e-4 {
            break;
        }
        // Ground backscatter, falling with the grazing angle (~ sensor height / range).
        let q = [o[0] + dir[0] * r_mid, o[1] + dir[1] * r_mid];
        let (kind, tex) = world.ground.sample(q);
        let sigma = match kind {
            Ground::Road => 0.03,
            Ground::Kerb => KERB_SIGMA,
            Ground::Pavement => 0.4,
            Ground::Verge => VERGE_SIGMA * tex,
        } * world.ground.grain(q);
        let grazing = (10.0 / r_mid.max(2.0)).min(2.0);
        profile[b] += sigma * grazing * ground_el[b] * trans;
        trans *= step_att;
    }
}

/// Two-way power of a multipath ghost relative to the direct return of the same object: the
/// path sensor -> facade -> object -> facade -> sensor reflects twice off the facade
/// (|reflection coefficient| 0.3-0.5 for concrete, brick and plaster at millimetre waves:
/// Langen, Lober and Herzig, "Reflection and transmission behaviour of building materials at
/// 60 GHz", IEEE PIMRC 1994): 0.02 = 0.14 per bounce, -17 dB, the middle of that range. The top
/// of it (0.25 per bounce, 0.06) left the 70-100 m band with 1.66x the real sample's bright
/// pixels (`radar.bright_70_100m`; 1.37 without ghosts, 1.47 at 0.02), docs/SYNTHETIC.md.
const GHOST_GAIN: f64 = 0.02;

/// Multipath ghosts: where the beam ends on a building or a wall that stands in it, the facade
/// mirrors it. What the mirrored ray meets shows up behind the facade, at the length of the
/// whole path (the mirror image of the object, the classic ghost behind a wall; Kamann et al.,
/// "Automotive radar multipath propagation in uncertain environments", IEEE ITSC 2018), dimmed
/// by [`GHOST_GAIN`] and by whatever the direct ray passed through on its way to the facade.
/// Surfaces and volumes are mirrored (vehicles, poles, foliage, other facades); the ground and
/// the single-bounce paths (object -> facade -> sensor, at the mean of the two lengths) are not.
fn ghosts(
    domain: &scene::Domain,
    o: [f64; 2],
    dir: [f64; 2],
    hits: &[Hit],
    solids: &[Solid],
    scratch: &mut Vec<Hit>,
    profile: &mut [f64],
) {
    let reach = RANGE_BINS as f64 * RANGE_RES_M;
    let mut trans = 1.0f64;
    for h in hits {
        let mirror = matches!(h.material, Material::Building | Material::Wall) && h.z1 > ANTENNA_HEIGHT_M;
        if !mirror {
            trans *= crossing(h);
            if trans < 1e-3 {
                return;
            }
            continue;
        }
        let left = reach - h.d_in;
        if left <= 1.0 {
            return;
        }
        let p = [o[0] + dir[0] * h.d_in, o[1] + dir[1] * h.d_in];
        let n = solids[h.solid].normal_at(p);
        let dn = dir[0] * n[0] + dir[1] * n[1];
        if dn >= 0.0 {
            return;
        }
        let r = [dir[0] - 2.0 * dn * n[0], dir[1] - 2.0 * dn * n[1]];
        scene::cast([p[0] + r[0] * 0.05, p[1] + r[1] * 0.05], r, left, solids, scratch);
        let mut t = trans * GHOST_GAIN;
        for g in scratch.iter().filter(|g| g.solid != h.solid) {
            let d = h.d_in + g.d_in;
            let b = (d / RANGE_RES_M) as usize;
            if b >= RANGE_BINS {
                break;
            }
            let gp = g.material.props();
            let c = g.cos_in;
            let reflect = g.reflect * domain.reflectivity[g.material.index()];
            let depth = g.d_out - g.d_in;
            let volume = if gp.radar_volume <= 0.0 {
                0.0
            } else if gp.radar_extinction > 0.0 {
                gp.radar_volume * (1.0 - (-gp.radar_extinction * depth).exp()) / gp.radar_extinction
            } else {
                gp.radar_volume * depth
            };
            let (z0, z1) = return_span(g);
            let ret = elevation_gain(z0, z1, d)
                * reflect
                * (gp.radar_facing * c.powi(gp.facing_exp) + gp.radar_diffuse * c + volume);
            profile[b] += ret * t;
            t *= crossing(g);
            if t < 1e-3 * GHOST_GAIN {
                break;
            }
        }
        return;
    }
}

/// What an object lets through: the power transmission at its far side and the extinction per
/// metre inside it (volumes). The antenna sits ~1.9 m up and sees over low objects (cars, garden
/// walls, hedges), which then shadow only part of the beam.
fn passage(h: &Hit) -> (f64, f64) {
    let props = h.material.props();
    let low = h.z1 < LOW_OBJECT_M;
    let transmit = if low { props.radar_transmit.max(0.6) } else { props.radar_transmit };
    let extinction =
        if low && h.material == Material::Vegetation { props.radar_extinction * 0.3 } else { props.radar_extinction };
    (transmit, extinction)
}

/// The power left after crossing the whole of an object ([`passage`]; the extinction over its
/// depth for volumes).
fn crossing(h: &Hit) -> f64 {
    let (transmit, extinction) = passage(h);
    if h.material.props().radar_volume > 0.0 { transmit * (-extinction * (h.d_out - h.d_in)).exp() } else { transmit }
}

/// Top of the heights a car returns from (m): its radar scattering centres are the bumpers,
/// the wheel houses, the lamps and the lower edges of the body (Buhren and Yang, "Simulation of
/// automotive radar target lists using a novel approach of object representation", IEEE IV
/// 2006; Schuler, Becker and Wiesbeck, "Extraction of virtual scattering centers of vehicles by
/// ray-tracing simulations", IEEE Trans. Antennas Propag. 2008), not the roofline, which a
/// radar 1.9 m up sees at grazing incidence. Seen through the elevation pattern that dims a
/// near car most: at 10 m its return falls by 8 dB against one taken at the roof, at 60 m by
/// 0.5 dB. The real sample's cars: box 95th-percentile grey 64 / 73 / 104 within 20 m / 20-40 m
/// / 40-70 m, synthetic 95 / 111 / 113 with the roofline and 80 / 100 / 110 with this
/// (docs/SYNTHETIC.md, session 33).
const VEHICLE_SCATTER_TOP_M: f64 = 1.0;

/// The heights an object returns from, for the elevation pattern: a vehicle lower than the
/// antenna (a car) returns from [`VEHICLE_SCATTER_TOP_M`] down; taller vehicles (vans, buses,
/// trucks) and every other object from their whole height.
fn return_span(h: &Hit) -> (f64, f64) {
    if h.material == Material::Vehicle && h.z1 < ANTENNA_HEIGHT_M {
        (h.z0, h.z1.min(VEHICLE_SCATTER_TOP_M))
    } else {
        (h.z0, h.z1)
    }
}

/// Height of the antenna above the road (m; the sensor on the car's roof).
const ANTENNA_HEIGHT_M: f64 = 1.9;
/// Two-way elevation pattern: a Gaussian main lobe around the horizon of this sigma (degrees)
/// over a floor (the side lobes and the beam's spill). [fit] with the range law
/// ([`RANGE_EXP`]) in session 23 (2 degrees with the weaker side lobes of then), kept with the
/// beam of session 24, to the real sample's bright pixels per range band (`radar.bright_5_20m` ... `_70_100m`,
/// docs/SYNTHETIC.md): without it the ground and the low objects within 20 m of the sensor took
/// the full beam and that band held twice the real sample's bright pixels, the 40-70 m band
/// half.
const ELEVATION_SIGMA_DEG: f64 = 1.5;
const ELEVATION_FLOOR: f64 = 0.05;

/// Gain of the elevation pattern for an object spanning heights `z0..z1` (m) at distance `d`:
/// the pattern at the object's elevation nearest the beam axis, so 1 when the span crosses the
/// antenna's height and [`ELEVATION_FLOOR`] far off the beam (the road 5 m from the sensor lies
/// 21 degrees below it; a car's roof at 10 m, 2.3 degrees).
fn elevation_gain(z0: f64, z1: f64, d: f64) -> f64 {
    let dz = if z1 < ANTENNA_HEIGHT_M {
        z1 - ANTENNA_HEIGHT_M
    } else if z0 > ANTENNA_HEIGHT_M {
        z0 - ANTENNA_HEIGHT_M
    } else {
        0.0
    };
    let e = dz.atan2(d.max(0.5)) / ELEVATION_SIGMA_DEG.to_radians();
    ELEVATION_FLOOR + (1.0 - ELEVATION_FLOOR) * (-0.5 * e * e).exp()
}

/// Kerb backscatter (noise units at R_REF, times the grazing factor): 10, down from 30, which
/// made the 5-20 m band 1.5 times brighter than the real sample's dark road corridor
/// (`radar.range_5_20m` of `radfuse synth-report`, docs/SYNTHETIC.md).
const KERB_SIGMA: f64 = 10.0;
/// Verge (grass, soil) backscatter times its value-noise texture: 12, up from 6, for the
/// moderate clutter between the speckle and the structures (`radar.grey_p90` 46 real, 43
/// synthetic before; `radar.bright_fraction` 0.032 against 0.022).
const VERGE_SIGMA: f64 = 12.0;

/// Range point response, power sigma in bins (~0.37 m FWHM): the FMCW range FFT's windowed main
/// lobe spreads a point target over neighbouring bins. 0.9 bins is the width whose speckle
/// reproduces the real sample's correlation of neighbouring range bins (`radar.speckle_corr_range`
/// of `radfuse synth-report`: 0.731 real, 0.75 synthetic; 1.05 bins, fitted before the range
/// skirts were added, now gives 0.79) and the shoulder of its point response along the range
/// (`radar.peak_drop_range_3`: 36.5 real, 37 synthetic, 32 at 1.05), docs/SYNTHETIC.md, session 34.
const RANGE_SIGMA_BINS: f64 = 0.9;
/// Half width of the range main lobe's kernel (bins).
const RANGE_HALF: usize = 12;

/// The range skirt of a return: power `SKIRT_LEVEL * (3 / k)^SKIRT_DECAY` of the main lobe's
/// total `k` bins either side, from 3 to [`SKIRT_HALF`] bins, times `(r / SKIRT_REF_M)^SKIRT_RANGE_EXP`
/// for a return at range `r`: the radial streaks real images show around strong returns. The
/// chirp's phase noise and the range window's side lobes spread a return's power along the range
/// (Stove, "Linear FMCW radar techniques", IEE Proc. F 1992). What is left of the phase noise
/// after dechirping grows with the echo's delay (the range correlation effect: the beat signal
/// carries the phase noise filtered by `4 sin^2(pi f tau)`, about `tau^2` for short delays; Budge
/// and Burt, "Range correlation effects in radars", IEEE National Radar Conference 1993), so near
/// returns carry weaker streaks. [fit] level, decay, reach and range exponent to the real
/// sample's range tails (`radar.range_tail_16`, `_32`, `_64`: the grey 2.8, 5.6 and 11.1 m along
/// the range from its brightest peaks over the background, 21.5 / 13.5 / 11.0; 13 / 3.5 / 1.5
/// with session 24's flat -22 dB skirt to 12 bins) and to how they grow with the peak's range
/// (5 grey at 32 bins for peaks within 20 m, 15 at 20-60 m, 40 at 80-100 m); the small-delay law's
/// exponent 2 overshot the far peaks' tails. docs/SYNTHETIC.md, session 32.
const SKIRT_LEVEL: f64 = 0.004;
/// See [`SKIRT_LEVEL`].
const SKIRT_DECAY: f64 = 0.5;
/// Reach of the skirt (bins either side): 96, 16.7 m.
const SKIRT_HALF: usize = 96;
/// See [`SKIRT_LEVEL`].
const SKIRT_RANGE_EXP: f64 = 1.5;
/// Range at which the skirt has [`SKIRT_LEVEL`] (m).
const SKIRT_REF_M: f64 = 50.0;

/// Receiver noise across neighbouring azimuths, as an amplitude kernel over -2..=2 columns (before
/// unit-energy scaling). White noise per azimuth would not correlate neighbouring columns at
/// all, but the real sample's far background (90-100 m, where the scene's return is under the
/// noise floor) correlates 0.19 between neighbouring azimuths in log grey (0.32 over 5-90 m,
/// and still 0.16 two azimuths apart): the sensor's own azimuth processing. [fit]
/// [0.25, 0.3, 1, 0.3, 0.25] reproduces both lags with the session-24 beam
/// (`radar.speckle_corr_azimuth` 0.32 / 0.32, `radar.speckle_corr_azimuth_2` 0.16 / 0.16, real /
/// synthetic, docs/SYNTHETIC.md); [0.3, 1, 0.3] gave 0.05 at lag 2.
const NOISE_AZIMUTH: [f64; 5] = [0.25, 0.3, 1.0, 0.3, 0.25];

/// A power pattern as the amplitude kernel that produces it: `sqrt(w)`, scaled to unit energy
/// (`sum h^2 = 1`), so that mean power is kept while neighbouring cells' speckle is correlated.
fn amplitude_kernel(power: &[f64]) -> Vec<f64> {
    let sum: f64 = power.iter().sum();
    power.iter().map(|w| (w / sum).sqrt()).collect()
}

/// The range main lobe as a power pattern over `-RANGE_HALF..=RANGE_HALF` bins
/// ([`RANGE_SIGMA_BINS`]).
fn range_kernel() -> Vec<f64> {
    (0..=2 * RANGE_HALF)
        .map(|i| {
            let k = i as f64 - RANGE_HALF as f64;
            (-0.5 * (k / RANGE_SIGMA_BINS).powi(2)).exp()
        })
        .collect()
}

/// Power of the range skirt `k` bins from a return at [`SKIRT_REF_M`], relative to the main
/// lobe's total ([`SKIRT_LEVEL`]).
fn skirt_power(k: usize) -> f64 {
    if (3..=SKIRT_HALF).contains(&k) { SKIRT_LEVEL * (3.0 / k as f64).powf(SKIRT_DECAY) } else { 0.0 }
}

/// The skirt as an amplitude kernel over `-SKIRT_HALF..=SKIRT_HALF` bins, on the scale of the
/// main lobe's unit-energy kernel (`amplitude_kernel(&range_kernel())`).
fn skirt_kernel() -> Vec<f64> {
    let main: f64 = range_kernel().iter().sum();
    (0..=2 * SKIRT_HALF).map(|i| (skirt_power(i.abs_diff(SKIRT_HALF)) / main).sqrt()).collect()
}

/// The range response of the scene's complex field (`RANGE_BINS` x `AZIMUTHS`, row-major): the
/// main lobe, plus the skirt of each range bin's field scaled by `(r / SKIRT_REF_M)^(SKIRT_RANGE_EXP / 2)`
/// in amplitude ([`SKIRT_LEVEL`]). `h_main` is the main lobe's amplitude kernel,
/// `amplitude_kernel(&range_kernel())`.
fn range_response(re: &mut [f64], im: &mut [f64], h_main: &[f64]) {
    let (mut t_re, mut t_im) = (re.to_vec(), im.to_vec());
    for (b, (row_re, row_im)) in t_re.chunks_exact_mut(AZIMUTHS).zip(t_im.chunks_exact_mut(AZIMUTHS)).enumerate() {
        let r = (b as f64 + 0.5) * RANGE_RES_M;
        let g = (r / SKIRT_REF_M).powf(SKIRT_RANGE_EXP / 2.0);
        row_re.iter_mut().chain(row_im.iter_mut()).for_each(|v| *v *= g);
    }
    convolve_range(re, im, h_main);
    convolve_range(&mut t_re, &mut t_im, &skirt_kernel());
    for (v, t) in re.iter_mut().zip(&t_re).chain(im.iter_mut().zip(&t_im)) {
        *v += t;
    }
}

/// The two-way azimuth antenna pattern (main lobe + side lobes) as a power pattern over
/// `-KERNEL_HALF..=KERNEL_HALF` columns, normalised to unit sum.
fn azimuth_kernel() -> Vec<f64> {
    let mut w: Vec<f64> = (0..=2 * KERNEL_HALF)
        .map(|i| {
            let k = i as f64 - KERNEL_HALF as f64;
            let main = (-0.5 * (k / MAIN_LOBE_SIGMA).powi(2)).exp();
            let side = if k.abs() >= 3.0 { SIDE_LOBE / k.abs().powf(1.2) * 3f64.powf(1.2) / 3.0 } else { 0.0 };
            main + side
        })
        .collect();
    let sum: f64 = w.iter().sum();
    w.iter_mut().for_each(|v| *v /= sum);
    w
}

/// A unit-power circular complex Gaussian sample (Marsaglia's polar method: a uniform point of
/// the unit disc scaled by `sqrt(-ln s / s)`, so `|z|^2 = -ln s` is Exp(1); no trigonometry).
#[inline]
fn complex_normal(rng: &mut ChaCha8Rng) -> (f64, f64) {
    loop {
        let u = 2.0 * rng.random::<f64>() - 1.0;
        let v = 2.0 * rng.random::<f64>() - 1.0;
        let s = u * u + v * v;
        if s > 0.0 && s < 1.0 {
            let f = (-s.ln() / s).sqrt();
            return (u * f, v * f);
        }
    }
}

/// One output of a complex FIR filter: `sum_k h[k] * (re[k], im[k])`, taps in order.
#[inline]
fn taps(h: &[f64], re: &[f64], im: &[f64]) -> (f64, f64) {
    let (mut r, mut i) = (0.0, 0.0);
    for ((w, x), y) in h.iter().zip(re).zip(im) {
        r += w * x;
        i += w * y;
    }
    (r, i)
}

/// Convolves every azimuth column of a complex field (`re`, `im`: `RANGE_BINS` x `AZIMUTHS`,
/// row-major) with the amplitude kernel `h` (centred; zero beyond the first and last bins).
///
/// Row by row: each output row accumulates `h[k]` times the input row `k - half` away, for
/// every column at once (contiguous, vectorised), in the tap order of [`taps`], so every value is
/// bit for bit that of the column-by-column form ([`convolve_range_columns`], 1.4x slower in
/// `cargo bench -p radiate-synth`: a strided walk and a serial sum per output).
pub fn convolve_range(re: &mut [f64], im: &mut [f64], h: &[f64]) {
    let half = h.len() / 2;
    // Zero rows above and below; the middle is refilled with each field in turn.
    let mut padded = vec![0f64; (RANGE_BINS + 2 * half) * AZIMUTHS];
    for field in [re, im] {
        padded[half * AZIMUTHS..(half + RANGE_BINS) * AZIMUTHS].copy_from_slice(field);
        for (b, out) in field.chunks_exact_mut(AZIMUTHS).enumerate() {
            fir_blocks(h, &padded, b * AZIMUTHS, AZIMUTHS, out);
        }
    }
}

/// Outputs per register block of the convolutions: 16 accumulators stay in registers over all the
/// taps (`AZIMUTHS` is a multiple of it).
const LANES: usize = 16;
const _: () = assert!(AZIMUTHS % LANES == 0);

/// `out[a] = sum_k h[k] * src[base + k * stride + a]` for every `a`, the sum in tap order from
/// 0.0 (the order of [`taps`]), `LANES` outputs at a time in registers. `stride` is one row of
/// the field for the range convolution and one azimuth for the azimuth one.
#[inline]
fn fir_blocks(h: &[f64], src: &[f64], base: usize, stride: usize, out: &mut [f64]) {
    for (j, out) in out.chunks_exact_mut(LANES).enumerate() {
        let mut acc = [0f64; LANES];
        for (k, &w) in h.iter().enumerate() {
            let at = base + k * stride + j * LANES;
            for (a, &x) in acc.iter_mut().zip(&src[at..at + LANES]) {
                *a += w * x;
            }
        }
        out.copy_from_slice(&acc);
    }
}

/// [`convolve_range`] column by column through [`taps`]: the slow path it replaces, kept as
/// its reference (tests, `cargo bench -p radiate-synth`).
pub fn convolve_range_columns(re: &mut [f64], im: &mut [f64], h: &[f64]) {
    let half = h.len() / 2;
    let mut col_re = vec![0f64; RANGE_BINS + 2 * half];
    let mut col_im = vec![0f64; RANGE_BINS + 2 * half];
    for col in 0..AZIMUTHS {
        for b in 0..RANGE_BINS {
            col_re[b + half] = re[b * AZIMUTHS + col];
            col_im[b + half] = im[b * AZIMUTHS + col];
        }
        for b in 0..RANGE_BINS {
            let (r, i) = taps(h, &col_re[b..], &col_im[b..]);
            re[b * AZIMUTHS + col] = r;
            im[b * AZIMUTHS + col] = i;
        }
    }
}

/// Circular convolution of every range row of a complex field with the amplitude kernel `h`
/// (centred); rows that are zero stay zero.
///
/// Each row accumulates tap by tap over all its azimuths at once (vectorised), in the order of
/// [`taps`]: bit for bit the output-by-output form ([`convolve_azimuth_taps`]), whose serial sum
/// per output waits on the latency of every add.
pub fn convolve_azimuth(re: &mut [f64], im: &mut [f64], h: &[f64]) {
    let half = h.len() / 2;
    let mut ext = vec![0f64; AZIMUTHS + 2 * half];
    for b in 0..RANGE_BINS {
        let row = b * AZIMUTHS..(b + 1) * AZIMUTHS;
        if re[row.clone()].iter().chain(&im[row.clone()]).all(|&v| v == 0.0) {
            continue;
        }
        for field in [&mut *re, &mut *im] {
            let out = &mut field[row.clone()];
            // The row wrapped by `half` on either side (circular in azimuth).
            ext[..half].copy_from_slice(&out[AZIMUTHS - half..]);
            ext[half..half + AZIMUTHS].copy_from_slice(out);
            ext[half + AZIMUTHS..].copy_from_slice(&out[..half]);
            fir_blocks(h, &ext, 0, 1, out);
        }
    }
}

/// [`convolve_azimuth`] output by output through [`taps`]: the slow path it replaces, kept as
/// its reference (tests, `cargo bench -p radiate-synth`).
pub fn convolve_azimuth_taps(re: &mut [f64], im: &mut [f64], h: &[f64]) {
    let half = h.len() / 2;
    let mut ext_re = vec![0f64; AZIMUTHS + 2 * half];
    let mut ext_im = vec![0f64; AZIMUTHS + 2 * half];
    for b in 0..RANGE_BINS {
        let row = b * AZIMUTHS..(b + 1) * AZIMUTHS;
        if re[row.clone()].iter().chain(&im[row.clone()]).all(|&v| v == 0.0) {
            continue;
        }
        for i in 0..ext_re.len() {
            let a = (i + AZIMUTHS - half) % AZIMUTHS;
            ext_re[i] = re[b * AZIMUTHS + a];
            ext_im[i] = im[b * AZIMUTHS + a];
        }
        for a in 0..AZIMUTHS {
            let (r, i) = taps(h, &ext_re[a..], &ext_im[a..]);
            re[b * AZIMUTHS + a] = r;
            im[b * AZIMUTHS + a] = i;
        }
    }
}

/// Speckle, receiver noise, precipitation clutter, column gain and the dB -> grey mapping.
///
/// `power` is the scene's mean backscatter per polar cell (before the antenna and the range
/// window). Each cell returns a complex amplitude `sqrt(P) z`, z circular complex Gaussian
/// (fully developed speckle: many scatterers per cell, Goodman, "Speckle Phenomena in Optics",
/// 2007, ch. 2); the field is then seen through the range point response (main lobe and
/// range-dependent skirt, [`range_response`]) and the two-way azimuth pattern as amplitude
/// kernels, so the mean power is blurred by the power patterns and the speckle of neighbouring
/// cells is correlated as in a real sensor. Receiver noise is complex Gaussian, seen through the
/// range window's main lobe (it is no echo, so it carries no phase-noise skirt) and a short
/// azimuth kernel ([`NOISE_AZIMUTH`]).
fn to_grey(power: &[f64], weather: &WeatherEffects, domain: &scene::Domain, rng: &mut ChaCha8Rng) -> Vec<u8> {
    let jitter: Vec<f64> = (0..AZIMUTHS)
        .map(|_| {
            // Box-Muller on two uniforms (one normal per column is enough).
            let (u1, u2): (f64, f64) = (rng.random(), rng.random());
            let n = (-2.0 * (1.0 - u1).ln()).sqrt() * (TAU * u2).cos();
            10f64.powf((n * COLUMN_JITTER_DB + domain.gain_db) / 10.0)
        })
        .collect();
    let h_range = amplitude_kernel(&range_kernel());
    let h_azimuth = amplitude_kernel(&azimuth_kernel());
    let n = RANGE_BINS * AZIMUTHS;
    // The scene's field, precipitation (volume clutter) included.
    let (mut s_re, mut s_im) = (vec![0f64; n], vec![0f64; n]);
    for b in 0..RANGE_BINS {
        let r = (b as f64 + 0.5) * RANGE_RES_M;
        let precip = weather.radar_volume_clutter * (-r / 35.0).exp();
        for a in 0..AZIMUTHS {
            let k = b * AZIMUTHS + a;
            let amp = (power[k] + precip).max(0.0).sqrt();
            let (zr, zi) = complex_normal(rng);
            s_re[k] = amp * zr;
            s_im[k] = amp * zi;
        }
    }
    range_response(&mut s_re, &mut s_im, &h_range);
    convolve_azimuth(&mut s_re, &mut s_im, &h_azimuth);
    // Receiver noise: flat, a sensor-leakage ring at the first bins, dimmer past 80 m.
    let (mut n_re, mut n_im) = (vec![0f64; n], vec![0f64; n]);
    for b in 0..RANGE_BINS {
        let r = (b as f64 + 0.5) * RANGE_RES_M;
        let floor = NOISE_POWER
            * domain.noise_floor
            * (1.0 + 40.0 * (-(b as f64) / 2.5).exp() - if r > 80.0 { 0.45 * (r - 80.0) / 20.0 } else { 0.0 });
        let amp = floor.max(0.0).sqrt();
        for a in 0..AZIMUTHS {
            let k = b * AZIMUTHS + a;
            let (zr, zi) = complex_normal(rng);
            n_re[k] = amp * zr;
            n_im[k] = amp * zi;
        }
    }
    convolve_range(&mut n_re, &mut n_im, &h_range);
    let norm = NOISE_AZIMUTH.iter().map(|w| w * w).sum::<f64>().sqrt();
    let h_noise: Vec<f64> = NOISE_AZIMUTH.iter().map(|w| w / norm).collect();
    convolve_azimuth(&mut n_re, &mut n_im, &h_noise);
    let mut out = vec![0u8; n];
    for b in 0..RANGE_BINS {
        for (a, &gain) in jitter.iter().enumerate() {
            let k = b * AZIMUTHS + a;
            let (re, im) = (s_re[k] + n_re[k], s_im[k] + n_im[k]);
            let p = re * re + im * im;
            let db = 10.0 * (p * gain).max(1e-6).log10();
            out[k] = (NOISE_GREY + GREY_PER_DB * db).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// Polar -> Cartesian resampling table: for each Cartesian pixel, the polar cell of the range
/// bin nearest to it and of its azimuth's first neighbour, and the fixed-point (x256) fraction
/// in azimuth. Linear in azimuth, nearest in range: that is how the real sample's Cartesian
/// images relate to its polar ones. The correlation of neighbouring Cartesian pixels along the
/// line of sight (`radar.cart_corr_radial` of `radfuse synth-report`) is 0.655 on its 18 shipped
/// Cartesian images; its polar images resampled bilinearly give 0.740 (a mean of two range bins
/// correlates its neighbours more), nearest in range 0.669. Two pixels across the line of sight
/// (`radar.cart_corr_tangential`): 0.559 shipped, 0.583 and 0.546. docs/SYNTHETIC.md, session 34.
pub struct CartesianLut {
    entries: Vec<LutEntry>,
}

#[derive(Clone, Copy)]
struct LutEntry {
    /// Polar index (row * AZIMUTHS + col) of the first azimuth neighbour in the nearest range
    /// bin; u32::MAX = outside 100 m.
    base: u32,
    /// Column of the second azimuth neighbour (wraps to 0 after 399).
    col1: u16,
    /// Azimuth fraction x256.
    fa: u16,
}

/// The polar cell a Cartesian pixel reads: its nearest range bin and its azimuth's first
/// neighbour, with the fraction towards the second; `None` outside the last range bin. Pixel
/// (col, row) is at x = (col - 576) * res (right), y = (576 - row) * res (forward); polar row i
/// is centred at (i + 0.5) * res, polar column j at j * 0.9 degrees clockwise from forward.
fn polar_cell(row: usize, col: usize) -> Option<(usize, usize, f64)> {
    let c = (CART_SIZE / 2) as f64;
    let x = col as f64 - c;
    let y = c - row as f64;
    let rr = (x * x + y * y).sqrt() - 0.5;
    if rr >= (RANGE_BINS - 1) as f64 {
        return None;
    }
    let r0 = rr.max(0.0).round() as usize;
    let az = scene::wrap_tau(x.atan2(y)) / TAU * AZIMUTHS as f64;
    Some((r0, (az.floor() as usize) % AZIMUTHS, az - az.floor()))
}

impl CartesianLut {
    /// The table for the SDK geometry ([`polar_cell`]).
    pub fn new() -> Self {
        let mut entries = Vec::with_capacity(CART_SIZE * CART_SIZE);
        for row in 0..CART_SIZE {
            for col in 0..CART_SIZE {
                entries.push(match polar_cell(row, col) {
                    None => LutEntry { base: u32::MAX, col1: 0, fa: 0 },
                    Some((r0, a0, fa)) => LutEntry {
                        base: (r0 * AZIMUTHS + a0) as u32,
                        col1: ((a0 + 1) % AZIMUTHS) as u16,
                        fa: (fa * 256.0).round() as u16,
                    },
                });
            }
        }
        CartesianLut { entries }
    }

    /// Resamples a polar image (`RANGE_BINS` x `AZIMUTHS`) to the Cartesian image.
    pub fn resample(&self, polar: &[u8]) -> Vec<u8> {
        let mut out = vec![0u8; CART_SIZE * CART_SIZE];
        for (o, e) in out.iter_mut().zip(&self.entries) {
            if e.base == u32::MAX {
                continue;
            }
            let base = e.base as usize;
            let row0 = base - base % AZIMUTHS;
            let p0 = polar[base] as u32;
            let p1 = polar[row0 + e.col1 as usize] as u32;
            let fa = e.fa as u32;
            *o = ((p0 * (256 - fa) + p1 * fa + 128) >> 8) as u8;
        }
        out
    }
}

impl Default for CartesianLut {
    fn default() -> Self {
        Self::new()
    }
}

/// The same resampling without the table: per pixel, the square root, `atan2` and the azimuth
/// weights in f64 (the slow path [`CartesianLut`] replaces; kept for its test and bench).
/// Differs from the table by at most one grey level (fixed-point fractions).
pub fn resample_direct(polar: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; CART_SIZE * CART_SIZE];
    for row in 0..CART_SIZE {
        for col in 0..CART_SIZE {
            if let Some((r0, a0, fa)) = polar_cell(row, col) {
                let p = |a: usize| polar[r0 * AZIMUTHS + a] as f64;
                out[row * CART_SIZE + col] = (p(a0) * (1.0 - fa) + p((a0 + 1) % AZIMUTHS) * fa).round() as u8;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_car_returns_from_its_lower_body_and_a_bus_from_its_whole_height() {
        let hit =
            |material, z1| Hit { d_in: 10.0, d_out: 14.5, cos_in: 1.0, z0: 0.0, z1, material, reflect: 1.0, solid: 0 };
        assert_eq!(return_span(&hit(Material::Vehicle, 1.5)), (0.0, VEHICLE_SCATTER_TOP_M));
        assert_eq!(return_span(&hit(Material::Vehicle, 3.2)), (0.0, 3.2));
        assert_eq!(return_span(&hit(Material::Wall, 1.2)), (0.0, 1.2));
        // The car's return 10 m away, against its roofline's: the elevation pattern at 5.1
        // degrees below the beam (0.9 m down) instead of 2.3 (0.4 m down).
        let (low, roof) = (elevation_gain(0.0, 1.0, 10.0), elevation_gain(0.0, 1.5, 10.0));
        assert!(low < 0.25 * roof, "{low} {roof}");
        let (low, roof) = (elevation_gain(0.0, 1.0, 60.0), elevation_gain(0.0, 1.5, 60.0));
        assert!(low > 0.6 * roof, "{low} {roof}");
    }

    #[test]
    fn ego_body_lies_behind_the_antenna_within_the_car_outline() {
        let along = |az_deg: f64| {
            let mut p = vec![0f64; RANGE_BINS];
            ego_body(az_deg.to_radians(), &mut p);
            p
        };
        let full = EGO_POWER_PER_M * RANGE_RES_M;
        let bin = |m: f64| (m / RANGE_RES_M) as usize;
        // Straight behind: full to 3.5 m, half at 4.25 m, nothing from 5 m.
        let rear = along(180.0);
        assert!((rear[0] - full).abs() < 1e-9 && (rear[bin(3.4)] - full).abs() < 1e-9);
        let mid = (bin(4.25) as f64 + 0.5) * RANGE_RES_M;
        assert!((rear[bin(4.25)] - full * (5.0 - mid) / 1.5).abs() < 1e-9);
        assert!(rear[bin(5.05)..].iter().all(|&v| v == 0.0));
        // Ahead the roof ends at 1 m; to the side at 1 m; 30 degrees off the rear at 2 m
        // (1 m / sin 30).
        let ahead = along(0.0);
        assert!(ahead[bin(0.9)] > 0.0 && ahead[bin(1.1)..].iter().all(|&v| v == 0.0));
        let side = along(90.0);
        assert!(side[bin(0.9)] > 0.0 && side[bin(1.1)..].iter().all(|&v| v == 0.0));
        let oblique = along(150.0);
        assert!(oblique[bin(1.9)] > 0.0 && oblique[bin(2.1)..].iter().all(|&v| v == 0.0));
    }

    #[test]
    fn lut_matches_the_direct_resampling() {
        // A deterministic pseudo-random polar image (LCG).
        let mut state = 12345u32;
        let polar: Vec<u8> = (0..RANGE_BINS * AZIMUTHS)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (state >> 24) as u8
            })
            .collect();
        let fast = CartesianLut::new().resample(&polar);
        let slow = resample_direct(&polar);
        let worst = fast.iter().zip(&slow).map(|(a, b)| (*a as i32 - *b as i32).abs()).max().unwrap();
        assert!(worst <= 1, "LUT and direct resampling differ by {worst} grey levels");
    }

    /// A complex field of pseudo-random values (LCG), with every 7th range row zero (the rows
    /// the azimuth convolution skips).
    fn field(seed: u64) -> (Vec<f64>, Vec<f64>) {
        let mut state = seed;
        let mut next = || {
            state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let n = RANGE_BINS * AZIMUTHS;
        let (mut re, mut im): (Vec<f64>, Vec<f64>) = (0..n).map(|_| (next(), next())).unzip();
        for b in (0..RANGE_BINS).step_by(7) {
            re[b * AZIMUTHS..(b + 1) * AZIMUTHS].fill(0.0);
            im[b * AZIMUTHS..(b + 1) * AZIMUTHS].fill(0.0);
        }
        (re, im)
    }

    #[test]
    fn blocked_convolutions_equal_the_tap_by_tap_forms_bit_for_bit() {
        let kernels = [
            amplitude_kernel(&range_kernel()),
            amplitude_kernel(&azimuth_kernel()),
            NOISE_AZIMUTH.to_vec(),
            vec![0.5, -0.25, 1.0],
        ];
        for (k, h) in kernels.iter().enumerate() {
            let (re, im) = field(k as u64 + 1);
            let (mut fast_re, mut fast_im, mut slow_re, mut slow_im) = (re.clone(), im.clone(), re.clone(), im);
            convolve_range(&mut fast_re, &mut fast_im, h);
            convolve_range_columns(&mut slow_re, &mut slow_im, h);
            assert!(fast_re.iter().zip(&slow_re).all(|(a, b)| a.to_bits() == b.to_bits()), "range, kernel {k}");
            assert!(fast_im.iter().zip(&slow_im).all(|(a, b)| a.to_bits() == b.to_bits()), "range, kernel {k}");
            convolve_azimuth(&mut fast_re, &mut fast_im, h);
            convolve_azimuth_taps(&mut slow_re, &mut slow_im, h);
            assert!(fast_re.iter().zip(&slow_re).all(|(a, b)| a.to_bits() == b.to_bits()), "azimuth, kernel {k}");
            assert!(fast_im.iter().zip(&slow_im).all(|(a, b)| a.to_bits() == b.to_bits()), "azimuth, kernel {k}");
        }
        // The convolutions did something: a row zeroed above stays zero, the others change.
        let (re, mut im) = field(9);
        let mut out = re.clone();
        convolve_azimuth(&mut out, &mut im, &kernels[1]);
        assert!(out[..AZIMUTHS].iter().all(|&v| v == 0.0));
        assert!(out[AZIMUTHS..2 * AZIMUTHS] != re[AZIMUTHS..2 * AZIMUTHS]);
    }

    #[test]
    fn the_range_skirt_falls_with_the_offset_and_grows_with_the_range() {
        // One unit return per range bin 60 (10.5 m), 288 (50.1 m) and 460 (80 m), each in its
        // own column: the power k bins away over the power at the return is the skirt's
        // `SKIRT_LEVEL (3 / k)^SKIRT_DECAY (r / SKIRT_REF_M)^SKIRT_RANGE_EXP` wherever the main
        // lobe has died out (k >= 16; its Gaussian is below 1e-50 there).
        let n = RANGE_BINS * AZIMUTHS;
        let (mut re, mut im) = (vec![0f64; n], vec![0f64; n]);
        let returns = [(60usize, 10usize), (288, 200), (460, 390)];
        for &(b, c) in &returns {
            re[b * AZIMUTHS + c] = 1.0;
        }
        range_response(&mut re, &mut im, &amplitude_kernel(&range_kernel()));
        let power = |b: usize, c: usize| re[b * AZIMUTHS + c].powi(2) + im[b * AZIMUTHS + c].powi(2);
        for &(b, c) in &returns {
            let r = (b as f64 + 0.5) * RANGE_RES_M;
            let at = power(b, c);
            for k in [16usize, 32, 64, 96] {
                let want = SKIRT_LEVEL * (3.0 / k as f64).powf(SKIRT_DECAY) * (r / SKIRT_REF_M).powf(SKIRT_RANGE_EXP);
                let sides = [b.checked_sub(k), Some(b + k).filter(|&x| x < RANGE_BINS)];
                for got in sides.into_iter().flatten().map(|x| power(x, c)) {
                    assert!((got / at / want - 1.0).abs() < 1e-9, "bin {b}, offset {k}: {} against {want}", got / at);
                }
            }
            // Nothing beyond the skirt's reach, nothing in the other columns.
            assert_eq!(power(b + SKIRT_HALF + 1, c), 0.0);
            assert_eq!(power(b, c + 1), 0.0);
        }
        // Streaks of near returns are weaker: 32 bins away, 10.5 m against 80 m.
        let near = power(60 + 32, 10) / power(60, 10);
        let far = power(460 + 32, 390) / power(460, 390);
        assert!(far > 20.0 * near, "{far} against {near}");
    }

    #[test]
    fn a_facade_mirrors_what_stands_in_front_of_it() {
        // The ray runs along +x into a panel 20 m away (face at x = 19.9); a pole of radius
        // 0.1 m stands at x = 12 on the way. The mirrored ray runs back along -x and meets the
        // pole again 7.8 m from the face: a ghost at 19.9 + 7.8 = 27.7 m, behind the facade.
        use crate::scene::{Shape, Solid};
        let pole = Solid::new(Shape::Disc { c: [12.0, 0.0], r: 0.1 }, 0.0, 4.0, Material::Pole, 1.0);
        // The ghost profile of the ray with a panel of this height and material behind the pole.
        let ghost_profile = |z1: f64, material: Material| {
            let panel = Shape::Rect { c: [20.0, 0.0], yaw: 0.0, half_len: 0.1, half_wid: 10.0 };
            let solids = [Solid::new(panel, 0.0, z1, material, 1.0), pole];
            let (o, dir) = ([0.0, 0.0], [1.0, 0.0]);
            let (mut hits, mut scratch) = (Vec::new(), Vec::new());
            scene::cast(o, dir, 100.0, &solids, &mut hits);
            let mut profile = vec![0.0; RANGE_BINS];
            ghosts(&scene::Domain::neutral(), o, dir, &hits, &solids, &mut scratch, &mut profile);
            profile
        };
        let profile = ghost_profile(8.0, Material::Building);
        let lit: Vec<usize> = (0..RANGE_BINS).filter(|&b| profile[b] > 0.0).collect();
        assert_eq!(lit, vec![(27.7 / RANGE_RES_M) as usize], "one ghost bin");
        // Its power: the pole's direct return (facing 5200, cos 1, elevation gain at 27.7 m)
        // times the ghost gain and the pole's transmission on the way in.
        let direct = elevation_gain(0.0, 4.0, 27.7) * Material::Pole.props().radar_facing;
        let expected = direct * GHOST_GAIN * Material::Pole.props().radar_transmit;
        assert!((profile[lit[0]] - expected).abs() < 1e-6 * expected, "{} vs {expected}", profile[lit[0]]);
        // A garden wall below the antenna mirrors nothing.
        assert!(ghost_profile(1.2, Material::Wall).iter().all(|&p| p == 0.0));
    }

    #[test]
    fn world_dir_forward_and_right() {
        // Heading north (pi/2): azimuth 0 = north, azimuth 90 deg (clockwise) = east.
        let d0 = world_dir(std::f64::consts::FRAC_PI_2, 0.0);
        let d90 = world_dir(std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2);
        assert!(d0[0].abs() < 1e-12 && (d0[1] - 1.0).abs() < 1e-12);
        assert!((d90[0] - 1.0).abs() < 1e-12 && d90[1].abs() < 1e-12);
    }

    #[test]
    fn lut_takes_the_nearest_range_bin_and_interpolates_azimuth() {
        // Range bins alternately 0 and 200, the same over every azimuth: each pixel takes one
        // bin's value, never their mean, and the pixel at distance d (px) from the sensor the
        // bin centred nearest to it (bin i spans i..i+1 px).
        let polar: Vec<u8> =
            (0..RANGE_BINS * AZIMUTHS).map(|k| if (k / AZIMUTHS) % 2 == 0 { 0 } else { 200 }).collect();
        let cart = CartesianLut::new().resample(&polar);
        for d in 1..500usize {
            let want = if ((d as f64 - 0.5).round() as usize) % 2 == 0 { 0 } else { 200 };
            assert_eq!(cart[(576 - d) * CART_SIZE + 576], want, "straight ahead, {d} px");
        }
        assert!(cart.iter().all(|&g| g == 0 || g == 200));
        // Azimuth columns alternately 0 and 200, the same over every range: a pixel halfway
        // between two columns' directions takes their mean.
        let polar: Vec<u8> = (0..RANGE_BINS * AZIMUTHS).map(|k| if k % 2 == 0 { 0 } else { 200 }).collect();
        let cart = CartesianLut::new().resample(&polar);
        // 0.45 degrees clockwise from forward at 400 px: x = 400 sin, y = 400 cos.
        let a = (0.45f64).to_radians();
        let (col, row) = ((576.0 + 400.0 * a.sin()).round() as usize, (576.0 - 400.0 * a.cos()).round() as usize);
        let g = cart[row * CART_SIZE + col];
        assert!((80..=120).contains(&g), "between two azimuths: {g}");
    }

    #[test]
    fn lut_puts_forward_column_straight_up() {
        // A polar image bright only in column 0 shows up on the column of pixels above the
        // sensor (x = 0, y > 0), and nowhere below it.
        let mut polar = vec![0u8; RANGE_BINS * AZIMUTHS];
        for r in 0..RANGE_BINS {
            polar[r * AZIMUTHS] = 200;
        }
        let cart = CartesianLut::new().resample(&polar);
        assert_eq!(cart[100 * CART_SIZE + 576], 200);
        assert_eq!(cart[1000 * CART_SIZE + 576], 0);
        assert_eq!(cart[576 * CART_SIZE + 1000], 0);
        // Outside the 100 m circle: black.
        assert_eq!(cart[0], 0);
    }
}
