//! Weather kinds of the synthetic sequences and what each does to the radar and the Lidar.

use serde::{Deserialize, Serialize};

/// The weather kinds of RADIATE (`meta.json` `type` of the synthetic sequences).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Weather {
    /// Clear: clean radar and Lidar.
    Sunny,
    /// Clean radar and Lidar, like sunny (the difference is in the cameras, which are omitted).
    Overcast,
    /// Clean radar and Lidar (radar and Lidar are active sensors; darkness only affects cameras).
    Night,
    /// Radar volume clutter from the drops; Lidar drop-outs, attenuation and drop returns.
    Rain,
    /// Like rain, stronger: more radar clutter, more Lidar drop-outs and flake returns.
    Snow,
    /// Lidar range collapses (SeeingThroughFog model, see [`fog_point`]); radar nearly unaffected.
    Fog,
}

impl Weather {
    /// Every weather kind, in the order the generator cycles through them.
    pub const ALL: [Weather; 6] =
        [Weather::Sunny, Weather::Rain, Weather::Fog, Weather::Overcast, Weather::Night, Weather::Snow];

    /// The name written to `meta.json` `type` and used in sequence names.
    pub fn name(self) -> &'static str {
        match self {
            Weather::Sunny => "sunny",
            Weather::Overcast => "overcast",
            Weather::Night => "night",
            Weather::Rain => "rain",
            Weather::Snow => "snow",
            Weather::Fog => "fog",
        }
    }

    /// The sensor effects of this weather kind.
    pub(crate) fn effects(self) -> WeatherEffects {
        let clean = WeatherEffects {
            radar_volume_clutter: 0.0,
            radar_attenuation_per_m: 0.0,
            lidar_dropout: 0.0,
            lidar_beta: 0.0,
            lidar_particles: 0,
            lidar_particle_range_m: 0.0,
            ground_intensity_scale: 1.0,
            lidar_ground_dropout: 0.0,
        };
        match self {
            Weather::Sunny | Weather::Overcast | Weather::Night => clean,
            // Rain: 77 GHz one-way attenuation of a few dB/km in heavy rain (ITU-R P.838), i.e.
            // ~1e-3 /m two-way at most; drop backscatter raises the near-range floor. Lidar loses
            // returns on a wet, specular road and sees drops close to the sensor.
            Weather::Rain => WeatherEffects {
                radar_volume_clutter: 1.2,
                radar_attenuation_per_m: 6e-4,
                lidar_dropout: 0.08,
                lidar_beta: 0.008,
                lidar_particles: 600,
                lidar_particle_range_m: 8.0,
                ground_intensity_scale: 0.6,
                lidar_ground_dropout: 0.0,
            },
            Weather::Snow => WeatherEffects {
                radar_volume_clutter: 2.0,
                radar_attenuation_per_m: 8e-4,
                lidar_dropout: 0.15,
                lidar_beta: 0.015,
                lidar_particles: 2500,
                lidar_particle_range_m: 15.0,
                ground_intensity_scale: 1.4,
                lidar_ground_dropout: 0.0,
            },
            // Fog: the Lidar is handled by the per-sequence beta of the SeeingThroughFog model;
            // fog droplets are far smaller than the 3.9 mm radar wavelength (negligible effect).
            // Ground dropout over 12 m: with it the synthetic fog scans hold about as many points
            // as the real fog_6_0 scans (~21k; 52k without it) with their median range
            // (`lidar.points_per_scan`, `lidar.range_p50_m` of `radfuse synth-report`).
            Weather::Fog => WeatherEffects {
                radar_volume_clutter: 0.1,
                radar_attenuation_per_m: 1e-4,
                lidar_ground_dropout: 12.0,
                ..clean
            },
        }
    }
}

/// What a weather kind does to the sensors (linear radar units are multiples of the receiver
/// noise power).
#[derive(Debug, Clone, Copy)]
pub(crate) struct WeatherEffects {
    /// Radar backscatter of precipitation, per range bin near the sensor (noise units).
    pub radar_volume_clutter: f64,
    /// Two-way radar power attenuation coefficient (1/m).
    pub radar_attenuation_per_m: f64,
    /// Fraction of Lidar returns lost at random.
    pub lidar_dropout: f64,
    /// Lidar extinction coefficient (1/m) for the SeeingThroughFog model; 0 = off. Fog gets the
    /// sequence's own beta instead.
    pub lidar_beta: f64,
    /// Precipitation returns per scan (drops or flakes close to the sensor).
    pub lidar_particles: usize,
    /// Farthest range of those returns (m).
    pub lidar_particle_range_m: f64,
    /// Factor on the Lidar intensity of the ground (wet road darker, snow brighter).
    pub ground_intensity_scale: f64,
    /// Range (m) over which the Lidar's ground returns are lost: a ground return at horizontal
    /// distance d is dropped with probability min(1, d / this), 0 = never (a wet, misty road
    /// mirrors the beam away, the more so the flatter it meets the road).
    pub lidar_ground_dropout: f64,
}

/// SeeingThroughFog constants as MVDNet uses them (MVDNet, Qian et al. CVPR 2021, its "Lidar fog
/// simulation"): detector noise level n = 0.02, intensity offset g = 0.45, d_min = 2 m, random
/// scatter fraction 0.05.
pub(crate) const FOG_N: f64 = 0.02;
/// See [`FOG_N`].
pub(crate) const FOG_G: f64 = 0.45;
/// See [`FOG_N`].
pub(crate) const FOG_D_MIN: f64 = 2.0;
/// See [`FOG_N`].
pub(crate) const FOG_SCATTER_FRACTION: f64 = 0.05;

/// What the fog model does to one Lidar return.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum FogOutcome {
    /// The point is lost.
    Lost,
    /// The point stays (possibly moved to a new range) with a new intensity, both given.
    Kept { range: f64, intensity: f64 },
}

/// The SeeingThroughFog / MVDNet fog model for one point of range `d` (m) and intensity `i`
/// (0..1), with extinction `beta` (1/m). `u_lost`, `u_scatter`, `u_range` are uniform draws in
/// [0, 1) (the caller owns the RNG, so results are reproducible):
/// `d_max = -ln(n / (i + g)) / (2 beta)`; d <= d_min: lost; d < d_max: kept, i *= exp(-beta d);
/// otherwise lost with probability 1 - exp(-beta d_max), else scattered to
/// d_new = -ln(0.5) / beta with i *= exp(-beta d_new). A fraction 0.05 of the kept points is
/// instead a random scatter return at range U(d_min, min(d_max, d)).
pub(crate) fn fog_point(d: f64, i: f64, beta: f64, u_lost: f64, u_scatter: f64, u_range: f64) -> FogOutcome {
    if d <= FOG_D_MIN {
        return FogOutcome::Lost;
    }
    let d_max = -(FOG_N / (i + FOG_G)).ln() / (2.0 * beta);
    let (range, intensity) = if d < d_max {
        (d, i * (-beta * d).exp())
    } else if u_lost < 1.0 - (-beta * d_max).exp() {
        return FogOutcome::Lost;
    } else {
        let d_new = -(0.5f64).ln() / beta;
        (d_new, i * (-beta * d_new).exp())
    };
    if u_scatter < FOG_SCATTER_FRACTION {
        let hi = d_max.min(d).max(FOG_D_MIN);
        let d_new = FOG_D_MIN + u_range * (hi - FOG_D_MIN);
        return FogOutcome::Kept { range: d_new, intensity: i * (-beta * d_new).exp() };
    }
    FogOutcome::Kept { range, intensity }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fog_keeps_near_points_and_attenuates_them() {
        // i = 0.5: d_max = -ln(0.02 / 0.95) / 0.1 = 38.6 m at beta 0.05.
        match fog_point(10.0, 0.5, 0.05, 0.9, 0.9, 0.0) {
            FogOutcome::Kept { range, intensity } => {
                assert_eq!(range, 10.0);
                assert!((intensity - 0.5 * (-0.5f64).exp()).abs() < 1e-12);
            }
            FogOutcome::Lost => panic!("a 10 m point must survive beta 0.05"),
        }
    }

    #[test]
    fn fog_drops_or_scatters_far_points() {
        // d = 60 m > d_max = 38.6 m: lost when u_lost < 1 - exp(-0.05 * 38.6) = 0.855.
        assert_eq!(fog_point(60.0, 0.5, 0.05, 0.5, 0.9, 0.0), FogOutcome::Lost);
        match fog_point(60.0, 0.5, 0.05, 0.95, 0.9, 0.0) {
            FogOutcome::Kept { range, .. } => {
                assert!((range - 0.5f64.ln().abs() / 0.05).abs() < 1e-9)
            }
            FogOutcome::Lost => panic!("u_lost above the loss probability keeps the point"),
        }
        assert_eq!(fog_point(1.5, 0.5, 0.05, 0.9, 0.9, 0.0), FogOutcome::Lost);
    }
}
