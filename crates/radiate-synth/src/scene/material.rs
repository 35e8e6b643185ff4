//! Surface materials and their radar and Lidar response.

/// Surface kinds, with their radar and Lidar response.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Material {
    Building,
    Wall,
    Barrier,
    Pole,
    Vehicle,
    Person,
    Vegetation,
}

/// Radar and Lidar response of a material. Radar powers are in receiver-noise units at the
/// reference range (see radar.rs); they were set so that the synthetic histograms match the real
/// sample (docs/SYNTHETIC.md).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Props {
    /// Peak return of a surface seen face-on (specular lobe, `cos(incidence)^facing_exp`).
    pub radar_facing: f64,
    /// Exponent of the specular lobe.
    pub facing_exp: i32,
    /// Diffuse return (times `cos(incidence)`).
    pub radar_diffuse: f64,
    /// Volume return per metre inside the object (vegetation, vehicle multipath).
    pub radar_volume: f64,
    /// Power extinction per metre inside the object (volume objects).
    pub radar_extinction: f64,
    /// Fraction of power passing behind a surface object.
    pub radar_transmit: f64,
    /// Lidar intensity (0-255) at normal incidence.
    pub lidar_intensity: f64,
    /// Probability that a Lidar beam crossing the object is returned by it.
    pub lidar_solid: f64,
}

impl Material {
    /// Every material, in [`Material::index`] order.
    pub(crate) const ALL: [Material; 7] = [
        Material::Building,
        Material::Wall,
        Material::Barrier,
        Material::Pole,
        Material::Vehicle,
        Material::Person,
        Material::Vegetation,
    ];

    /// Position in [`Material::ALL`].
    pub(crate) fn index(self) -> usize {
        self as usize
    }

    pub(crate) fn props(self) -> Props {
        let base = Props {
            radar_facing: 0.0,
            facing_exp: 16,
            radar_diffuse: 0.0,
            radar_volume: 0.0,
            radar_extinction: 0.0,
            radar_transmit: 0.0,
            lidar_intensity: 20.0,
            lidar_solid: 1.0,
        };
        match self {
            Material::Building => {
                // Diffuse 2500 (was 1500): facades return along their whole length at grazing
                // incidence (windows, drainpipes, corners), the continuous lines of real street
                // images (`radar.linear_fraction`, docs/SYNTHETIC.md). Every static surface
                // doubled (+3 dB) with the elevation pattern and the flat range law (radar.rs):
                // the 40-70 m band's bright pixels (`radar.bright_40_70m`). Every static surface
                // and the foliage x1.3 (+1.1 dB) with the narrower beam of session 24 (radar.rs,
                // `MAIN_LOBE_SIGMA`), which concentrates a return on fewer cells: the same band
                // 0.70 -> 0.80 of the real sample's bright pixels.
                Props { radar_facing: 20800.0, facing_exp: 10, radar_diffuse: 6500.0, lidar_intensity: 22.0, ..base }
            }
            Material::Wall => Props {
                radar_facing: 7800.0,
                radar_diffuse: 780.0,
                radar_transmit: 0.05,
                lidar_intensity: 28.0,
                ..base
            },
            Material::Barrier => Props {
                radar_facing: 10400.0,
                facing_exp: 30,
                radar_diffuse: 390.0,
                radar_transmit: 0.35,
                lidar_intensity: 45.0,
                ..base
            },
            Material::Pole => Props {
                radar_facing: 5200.0,
                facing_exp: 2,
                radar_diffuse: 0.0,
                radar_transmit: 0.3,
                lidar_intensity: 60.0,
                ..base
            },
            // Everything x0.4 (-4 dB; 20000 / 3000 / 800 until session 24): with the narrower
            // beam and weaker side lobes of session 24 the vehicles' surround got darker and
            // the synthetic boxes stood out 2.1x from it against the real sample's 1.5x (all 18
            // frames of the SDK's fog_6_0 slice; `radar.object_contrast` 1.43 -> 1.28 of the
            // real at 8 x 12 frames, 1.33 at x0.5, 1.22 at x0.25).
            Material::Vehicle => Props {
                radar_facing: 8000.0,
                facing_exp: 6,
                radar_diffuse: 1200.0,
                // Volume 800 /m (was 2500; x0.4 above): a vehicle returns mostly from the faces
                // towards the sensor, an L or a single edge by aspect, not a filled box (the real
                // sample's boxes are 1.4x their surround against 1.8x synthetic before,
                // `radar.object_contrast`).
                radar_volume: 320.0,
                radar_extinction: 0.35,
                radar_transmit: 0.1,
                lidar_intensity: 18.0,
                ..base
            },
            Material::Person => Props { radar_diffuse: 80.0, radar_transmit: 0.6, lidar_intensity: 14.0, ..base },
            // Volume 1500 /m (x1.3 since session 24, with the other statics) and extinction
            // 0.2 /m (were 1000 and 0.1): foliage returns from a
            // rim facing the sensor and dims what lies inside, the thin arcs of real polar images
            // (`radar.linear_fraction` 0.65 -> 0.75 of the real sample's), with the bright
            // pixels per range band kept (docs/SYNTHETIC.md).
            Material::Vegetation => Props {
                radar_diffuse: 390.0,
                radar_volume: 1950.0,
                radar_extinction: 0.2,
                radar_transmit: 1.0,
                lidar_intensity: 30.0,
                lidar_solid: 0.55,
                ..base
            },
        }
    }
}
