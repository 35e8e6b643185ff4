//! The synthetic RADIATE generator: writes sequences in RADIATE's exact on-disk layout (radar
//! polar and Cartesian PNGs, Lidar CSVs, timestamp lists, GPS/IMU files, annotations.json,
//! meta.json) from a seeded scene, sensor and weather simulation. docs/SYNTHETIC.md describes
//! the models, their parameters and how the data differ from real RADIATE.
//!
//! Same seed, same bytes: every random draw comes from a ChaCha8 stream derived from (seed,
//! sequence, purpose, frame), so the rayon parallelism over frames cannot change the output.

mod lidar;
mod radar;
/// The realism report: named radar and Lidar statistics of real and synthetic sequences compared.
pub mod realism;
mod scene;
mod weather;
mod writer;

use std::f64::consts::PI;
use std::fs;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use weather::Weather;

/// The generator's hot kernels next to the slow paths they replace, public for the criterion
/// bench (`benches/synth.rs`) and for tests.
pub mod kernels {
    pub use super::radar::{
        AZIMUTHS, CartesianLut, RANGE_BINS, convolve_azimuth, convolve_azimuth_taps, convolve_range,
        convolve_range_columns, resample_direct,
    };
    pub use super::writer::{g5_via_format, push_g5};
}

use radiate_io::annotations::{Object, RadarBox};
use scene::{Class, Material, RoadKind, Scenario, Track, World};
use writer::{BoxPx, Stamp, TrackOut};

/// Errors of the generator.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A file or folder could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A configuration value is out of range.
    #[error("synth config: {0}")]
    Config(String),
}

impl SynthError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        SynthError::Io { path: path.to_path_buf(), source }
    }
}

/// Which Lidar scans get a CSV file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LidarFiles {
    /// Every listed 10 Hz scan, as in RADIATE (about 2.5 CSVs per radar frame).
    #[default]
    All,
    /// Only the scans the SDK sync picks for some radar frame (nearest to t_radar - 0.25 s);
    /// `velo_lidar.txt` still lists every scan, the others are "listed but missing", a case
    /// real RADIATE also has. Saves ~60% of the disk and time.
    Synced,
}

/// Generator settings (TOML/JSON via serde; every field has a default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthConfig {
    /// Number of sequences. The first six cover the six weather kinds and all three splits;
    /// eight cover every scene layout (see [`plan_sequences`]).
    #[serde(default = "default_sequences")]
    pub sequences: usize,
    /// Radar frames per sequence.
    #[serde(default = "default_frames")]
    pub frames: usize,
    /// Master seed: same seed, same bytes.
    #[serde(default)]
    pub seed: u64,
    /// Unix time (s) of the first sequence's scene start; sequence k starts k hours later.
    /// Default 1574859771 = the first radar stamp of RADIATE's tiny_foggy sample.
    #[serde(default = "default_start_time")]
    pub start_time: u64,
    /// Radar frame interval (s): Navtech at ~4 Hz, 0.2464 s measured on RADIATE (data-specs/radiate.md).
    #[serde(default = "default_radar_dt")]
    pub radar_dt_s: f64,
    /// Which Lidar scans get a CSV file.
    #[serde(default)]
    pub lidar_files: LidarFiles,
    /// Lidar maximum range (m): HDL-32E datasheet "up to 80-100 m"; 80 m keeps the last 20 m
    /// of the radar image radar-only.
    #[serde(default = "default_lidar_range")]
    pub lidar_max_range_m: f64,
    /// Lidar height above the ground (m): [fit] mean z of ground points in tiny_foggy is
    /// -1.95 m (the SDK's config.yaml uses sensors_height -1.8 for projections).
    #[serde(default = "default_lidar_height")]
    pub lidar_height_m: f64,
    /// Fog extinction coefficient range (1/m) drawn once per fog sequence: MVDNet evaluates at
    /// 0.05 and trains up to 0.08 (MVDNet's fog settings, docs/LIDAR_BEV.md).
    #[serde(default = "default_fog_beta")]
    pub fog_beta: [f64; 2],
    /// Domain randomisation: ranges of what the real world varies and the generator cannot
    /// know, drawn once per sequence.
    #[serde(default)]
    pub randomise: Randomise,
}

/// Domain randomisation ranges (`[lo, hi]`, drawn uniformly once per sequence from its own
/// seeded stream; `lo == hi` fixes the value, so `[1, 1]` and `[0, 0]` turn an entry off).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Randomise {
    /// Receiver gain offset (dB) on returns and noise alike. +-1 dB = +-3 grey levels, about the
    /// frame-to-frame spread of the real sample's mean grey (23.3-27.1, docs/SYNTHETIC.md).
    #[serde(default = "default_gain_db")]
    pub gain_db: [f64; 2],
    /// Noise floor factor (+-1 dB) on the receiver noise power (`radar::NOISE_POWER`): receiver
    /// noise differs between units and temperatures.
    #[serde(default = "default_noise_floor")]
    pub noise_floor: [f64; 2],
    /// Factor on the density of static clutter (background objects, fences, street furniture,
    /// trees, vegetation): streets differ; the scenario tables give the mean.
    #[serde(default = "default_density")]
    pub clutter_density: [f64; 2],
    /// Factor on traffic density (lane gaps / factor, kerbside parking occupancy x factor).
    #[serde(default = "default_density")]
    pub traffic_density: [f64; 2],
    /// Radar reflectivity factor, drawn per material (+-2 dB): the radar cross-section of a
    /// class of object varies by several dB with its make, shape and surface.
    #[serde(default = "default_density")]
    pub reflectivity: [f64; 2],
}

fn default_gain_db() -> [f64; 2] {
    [-1.0, 1.0]
}
fn default_noise_floor() -> [f64; 2] {
    [0.8, 1.25]
}
fn default_density() -> [f64; 2] {
    [0.63, 1.6]
}

impl Default for Randomise {
    fn default() -> Self {
        Randomise {
            gain_db: default_gain_db(),
            noise_floor: default_noise_floor(),
            clutter_density: default_density(),
            traffic_density: default_density(),
            reflectivity: default_density(),
        }
    }
}

impl Randomise {
    fn validate(&self) -> Result<(), SynthError> {
        let ranges = [
            ("gain_db", self.gain_db, -20.0, 20.0),
            ("noise_floor", self.noise_floor, 0.01, 100.0),
            ("clutter_density", self.clutter_density, 0.0, 10.0),
            ("traffic_density", self.traffic_density, 0.01, 10.0),
            ("reflectivity", self.reflectivity, 0.0, 100.0),
        ];
        for (name, [lo, hi], min, max) in ranges {
            if !(lo >= min && hi >= lo && hi <= max) {
                return Err(SynthError::Config(format!(
                    "randomise.{name} must be [lo, hi] with {min} <= lo <= hi <= {max}, got [{lo}, {hi}]"
                )));
            }
        }
        Ok(())
    }

    /// The values of one sequence.
    fn draw(&self, rng: &mut ChaCha8Rng) -> scene::Domain {
        let mut u = |[lo, hi]: [f64; 2]| if hi > lo { rng.random_range(lo..hi) } else { lo };
        let gain_db = u(self.gain_db);
        let noise_floor = u(self.noise_floor);
        let clutter = u(self.clutter_density);
        let traffic = u(self.traffic_density);
        let reflectivity = Material::ALL.map(|_| u(self.reflectivity));
        scene::Domain { gain_db, noise_floor, clutter, traffic, reflectivity }
    }
}

fn default_sequences() -> usize {
    8
}
fn default_frames() -> usize {
    40
}
fn default_start_time() -> u64 {
    1_574_859_771
}
fn default_radar_dt() -> f64 {
    0.2464
}
fn default_lidar_range() -> f64 {
    80.0
}
fn default_lidar_height() -> f64 {
    1.95
}
fn default_fog_beta() -> [f64; 2] {
    [0.05, 0.08]
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            sequences: default_sequences(),
            frames: default_frames(),
            seed: 0,
            start_time: default_start_time(),
            radar_dt_s: default_radar_dt(),
            lidar_files: LidarFiles::All,
            lidar_max_range_m: default_lidar_range(),
            lidar_height_m: default_lidar_height(),
            fog_beta: default_fog_beta(),
            randomise: Randomise::default(),
        }
    }
}

impl SynthConfig {
    fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: String| Err(SynthError::Config(m));
        if self.sequences == 0 || self.sequences > MAX_SEQUENCES {
            return bad(format!("sequences must be in 1..={MAX_SEQUENCES}, got {}", self.sequences));
        }
        if self.frames == 0 || self.frames > 999_999 {
            return bad(format!("frames must be in 1..=999999, got {}", self.frames));
        }
        if !(0.05..=1.0).contains(&self.radar_dt_s) {
            return bad(format!("radar_dt_s must be in [0.05, 1], got {}", self.radar_dt_s));
        }
        if !(5.0..=200.0).contains(&self.lidar_max_range_m) {
            return bad(format!("lidar_max_range_m must be in [5, 200], got {}", self.lidar_max_range_m));
        }
        if !(0.3..=5.0).contains(&self.lidar_height_m) {
            return bad(format!("lidar_height_m must be in [0.3, 5], got {}", self.lidar_height_m));
        }
        let [lo, hi] = self.fog_beta;
        if !(lo > 0.0 && hi >= lo && hi <= 1.0) {
            return bad(format!("fog_beta must be 0 < lo <= hi <= 1, got [{lo}, {hi}]"));
        }
        self.randomise.validate()
    }
}

/// The most sequences one run writes (RADIATE has 61; a bound keeps a typo from filling a disk).
pub const MAX_SEQUENCES: usize = 1000;

/// What one generated sequence holds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequenceSummary {
    /// Sequence name (folder name and meta.json `name`), e.g. `fog_1_0`.
    pub name: String,
    /// Folder written.
    pub dir: PathBuf,
    /// meta.json `type`.
    pub weather: Weather,
    /// meta.json `set`.
    pub set: String,
    /// Radar frames written (polar and Cartesian).
    pub radar_frames: usize,
    /// Lidar scans listed in velo_lidar.txt.
    pub lidar_scans: usize,
    /// Lidar CSVs written.
    pub lidar_files: usize,
    /// Mean points per written Lidar scan.
    pub mean_lidar_points: f64,
    /// Tracks in annotations.json.
    pub tracks: usize,
    /// Non-empty boxes in annotations.json.
    pub boxes: usize,
    /// Fog extinction used for the Lidar (1/m), 0 for other weather.
    pub fog_beta: f64,
    /// The objects written to annotations.json, per radar frame (entry i = frame i + 1), in
    /// track order, with boxes as a reader computes them from the written numbers.
    #[serde(skip)]
    pub objects: Vec<Vec<Object>>,
}

/// What [`generate`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SynthSummary {
    /// One entry per sequence, in order.
    pub sequences: Vec<SequenceSummary>,
}

/// The name, weather, split and scene of one planned sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct SequencePlan {
    /// Sequence name, RADIATE-style (`prefix_N_K`).
    pub name: String,
    /// Weather kind (meta.json `type`).
    pub weather: Weather,
    /// Split (meta.json `set`).
    pub set: &'static str,
    scenario: Scenario,
    road: RoadKind,
}

/// The repeating plan: any 6 consecutive entries from the start cover the six weather kinds and
/// the three splits; the 8 cover city, junction, motorway and suburban scenes and straight,
/// curved and crossing roads. Two of the three test sequences are junctions, so two of the five
/// training sequences are too (`rain_1`, `junction_1`): crossing traffic must be in training.
const PLAN: [(&str, Weather, &str, Scenario, RoadKind); 8] = [
    ("city_1", Weather::Sunny, "train_good_weather", Scenario::City, RoadKind::Curve),
    ("rain_1", Weather::Rain, "train_good_and_bad_weather", Scenario::Suburban, RoadKind::Junction),
    ("fog_1", Weather::Fog, "test", Scenario::Suburban, RoadKind::Junction),
    ("motorway_1", Weather::Overcast, "train_good_weather", Scenario::Motorway, RoadKind::Straight),
    ("night_1", Weather::Night, "train_good_and_bad_weather", Scenario::Motorway, RoadKind::Curve),
    ("snow_1", Weather::Snow, "test", Scenario::Suburban, RoadKind::Curve),
    ("junction_1", Weather::Sunny, "train_good_weather", Scenario::Junction, RoadKind::Junction),
    ("city_2", Weather::Overcast, "test", Scenario::City, RoadKind::Junction),
];

/// The plan of the first `n` sequences: entry k is `PLAN[k % 8]` with suffix `_{k / 8}`.
pub fn plan_sequences(n: usize) -> Vec<SequencePlan> {
    (0..n)
        .map(|k| {
            let (prefix, weather, set, scenario, road) = PLAN[k % PLAN.len()];
            SequencePlan { name: format!("{prefix}_{}", k / PLAN.len()), weather, set, scenario, road }
        })
        .collect()
}

/// Purposes of the random streams.
#[derive(Clone, Copy)]
enum Stream {
    Scene = 1,
    Timing = 2,
    Radar = 3,
    Lidar = 4,
    /// Domain randomisation (its own stream, so the other streams draw as before).
    Domain = 5,
}

/// The ChaCha8 stream for (seed, sequence, purpose, index).
fn stream(seed: u64, sequence: usize, purpose: Stream, index: usize) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    let words = [seed, sequence as u64, purpose as u64, index as u64];
    for (k, w) in words.iter().enumerate() {
        key[k * 8..k * 8 + 8].copy_from_slice(&splitmix(w ^ splitmix(k as u64 + 0x5eed)).to_le_bytes());
    }
    ChaCha8Rng::from_seed(key)
}

fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Margin added to a track's physical width and length for its annotation box (m): RADIATE's
/// boxes enclose the radar blob, which the beam and range spread make larger than the vehicle
/// (a 1.9 x 4.6 m car is annotated ~2.6 x 5.7 m, data-specs/radiate.md).
const BOX_MARGIN_M: f64 = 0.6;
/// SDK sync offset of the Lidar (config.yaml `sync.lidar`).
const LIDAR_SYNC_OFFSET_S: f64 = 0.25;
/// How long before the first radar stamp the Lidar stream starts (s).
const LIDAR_LEAD_S: f64 = 0.55;
/// Scene time of the first radar stamp (s).
const FIRST_RADAR_T: f64 = 0.8;
/// GPS/IMU rate (Hz).
const GPS_HZ: f64 = 20.0;

/// Writes `config.sequences` synthetic sequences into `out_dir` (created if needed; existing
/// files of the same names are overwritten).
pub fn generate(out_dir: &Path, config: &SynthConfig) -> Result<SynthSummary, SynthError> {
    config.validate()?;
    fs::create_dir_all(out_dir).map_err(|e| SynthError::io(out_dir, e))?;
    let lut = radar::CartesianLut::new();
    let mut sequences = Vec::new();
    for (k, plan) in plan_sequences(config.sequences).into_iter().enumerate() {
        sequences.push(generate_sequence(out_dir, config, k, &plan, &lut)?);
    }
    Ok(SynthSummary { sequences })
}

/// The stamps (scene seconds) of one sequence's sensors.
struct Timeline {
    radar: Vec<f64>,
    lidar: Vec<f64>,
    gps: Vec<f64>,
}

fn timeline(config: &SynthConfig, rng: &mut ChaCha8Rng) -> Timeline {
    let mut radar = Vec::with_capacity(config.frames);
    let mut t = FIRST_RADAR_T + rng.random_range(0.0..0.05);
    for _ in 0..config.frames {
        radar.push(t);
        t += config.radar_dt_s + rng.random_range(-0.003..0.003);
    }
    let last_needed = radar[radar.len() - 1] - LIDAR_SYNC_OFFSET_S + 0.1;
    let mut lidar = Vec::new();
    let t0 = radar[0] - LIDAR_LEAD_S;
    let mut k = 0;
    loop {
        let t = t0 + k as f64 * 0.1 + rng.random_range(-2e-4..2e-4);
        if t > last_needed {
            break;
        }
        lidar.push(t);
        k += 1;
    }
    let mut gps = Vec::new();
    let mut t = t0;
    while t <= radar[radar.len() - 1] {
        gps.push(t);
        t += 1.0 / GPS_HZ;
    }
    Timeline { radar, lidar, gps }
}

/// The SDK's sync rule: index of the stamp nearest to `t` (first on ties).
fn nearest(stamps: &[f64], t: f64) -> usize {
    let mut best = 0;
    for (i, s) in stamps.iter().enumerate() {
        if (s - t).abs() < (stamps[best] - t).abs() {
            best = i;
        }
    }
    best
}

fn generate_sequence(
    out_dir: &Path,
    config: &SynthConfig,
    seq: usize,
    plan: &SequencePlan,
    lut: &radar::CartesianLut,
) -> Result<SequenceSummary, SynthError> {
    let seed = config.seed;
    let times = timeline(config, &mut stream(seed, seq, Stream::Timing, 0));
    let duration = times.radar[times.radar.len() - 1] + 0.3;
    let mut scene_rng = stream(seed, seq, Stream::Scene, 0);
    let domain = config.randomise.draw(&mut stream(seed, seq, Stream::Domain, 0));
    let world = scene::build(plan.scenario, plan.road, duration, domain, &mut scene_rng);
    let fog_beta = if plan.weather == Weather::Fog {
        scene_rng.random_range(config.fog_beta[0]..=config.fog_beta[1])
    } else {
        0.0
    };
    let effects = plan.weather.effects();
    let base_secs = config.start_time + seq as u64 * 3600;

    let dir = out_dir.join(&plan.name);
    let sub = |name: &str| -> Result<PathBuf, SynthError> {
        let p = dir.join(name);
        fs::create_dir_all(&p).map_err(|e| SynthError::io(&p, e))?;
        Ok(p)
    };
    let cart_dir = sub("Navtech_Cartesian")?;
    let polar_dir = sub("Navtech_Polar")?;
    let lidar_dir = sub("velo_lidar")?;
    let gps_dir = sub("GPS_IMU_Twist")?;
    let ann_dir = sub("annotations")?;

    // Which Lidar scans get a file.
    let synced: Vec<usize> = times.radar.iter().map(|&t| nearest(&times.lidar, t - LIDAR_SYNC_OFFSET_S)).collect();
    let lidar_jobs: Vec<usize> = match config.lidar_files {
        LidarFiles::All => (0..times.lidar.len()).collect(),
        LidarFiles::Synced => {
            let mut v = synced.clone();
            v.dedup();
            v
        }
    };

    enum Job {
        Radar(usize),
        Lidar(usize),
    }
    let jobs: Vec<Job> =
        (0..times.radar.len()).map(Job::Radar).chain(lidar_jobs.iter().map(|&k| Job::Lidar(k))).collect();
    let setup = lidar::ScanSetup { height: config.lidar_height_m, max_range: config.lidar_max_range_m, fog_beta };
    let point_counts: Vec<usize> = jobs
        .par_iter()
        .map(|job| -> Result<usize, SynthError> {
            match *job {
                Job::Radar(i) => {
                    let sweep = if i == 0 { config.radar_dt_s } else { times.radar[i] - times.radar[i - 1] };
                    let mut rng = stream(seed, seq, Stream::Radar, i);
                    let polar = radar::render_polar(&world, times.radar[i], sweep, &effects, &mut rng);
                    let cart = lut.resample(&polar);
                    let name = writer::frame_name(i, "png");
                    writer::write_gray_png(&polar_dir.join(&name), radar::AZIMUTHS, radar::RANGE_BINS, &polar)?;
                    writer::write_gray_png(&cart_dir.join(&name), radar::CART_SIZE, radar::CART_SIZE, &cart)?;
                    Ok(0)
                }
                Job::Lidar(k) => {
                    let mut rng = stream(seed, seq, Stream::Lidar, k);
                    let points = lidar::scan(&world, times.lidar[k], &setup, &effects, &mut rng);
                    writer::write_file(&lidar_dir.join(writer::frame_name(k, "csv")), &writer::lidar_csv(&points))?;
                    Ok(points.len())
                }
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    let n_points: usize = point_counts.iter().sum();

    // GPS / IMU.
    for (k, &t) in times.gps.iter().enumerate() {
        let rec = gps_record(&world, t);
        writer::write_file(&gps_dir.join(writer::frame_name(k, "txt")), writer::gps_file(&rec).as_bytes())?;
    }

    // Timestamp lists.
    let stamps = |ts: &[f64]| ts.iter().map(|&t| Stamp::at(base_secs, t)).collect::<Vec<_>>();
    let radar_list = writer::timestamp_list(&stamps(&times.radar));
    writer::write_file(&dir.join("Navtech_Cartesian.txt"), radar_list.as_bytes())?;
    writer::write_file(&dir.join("Navtech_Polar.txt"), radar_list.as_bytes())?;
    writer::write_file(&dir.join("velo_lidar.txt"), writer::timestamp_list(&stamps(&times.lidar)).as_bytes())?;
    writer::write_file(&dir.join("GPS_IMU_Twist.txt"), writer::timestamp_list(&stamps(&times.gps)).as_bytes())?;

    // Annotations.
    let tracks = annotate_all(&world, &times.radar, config.radar_dt_s);
    let n_boxes = tracks.iter().map(|t| t.boxes.iter().flatten().count()).sum();
    let mut objects = vec![Vec::new(); times.radar.len()];
    for t in &tracks {
        for (i, b) in t.boxes.iter().enumerate() {
            if let Some(b) = b {
                objects[i].push(Object {
                    track_id: t.id as i64,
                    class: t.class,
                    bbox: RadarBox::from_position_rotation([b.x, b.y, b.w, b.h], b.rotation),
                });
            }
        }
    }
    writer::write_file(&ann_dir.join("annotations.json"), writer::annotations_json(&tracks).as_bytes())?;
    writer::write_file(
        &dir.join("meta.json"),
        writer::meta_json(&plan.name, plan.weather.name(), plan.set, base_secs + 86_400 * 90).as_bytes(),
    )?;

    Ok(SequenceSummary {
        name: plan.name.clone(),
        dir,
        weather: plan.weather,
        set: plan.set.to_string(),
        radar_frames: times.radar.len(),
        lidar_scans: times.lidar.len(),
        lidar_files: lidar_jobs.len(),
        mean_lidar_points: n_points as f64 / lidar_jobs.len().max(1) as f64,
        tracks: tracks.len(),
        boxes: n_boxes,
        fog_beta,
        objects,
    })
}

/// A GPS/IMU record of the ego at time `t` (Edinburgh, where RADIATE was recorded).
fn gps_record(world: &World, t: f64) -> writer::GpsRecord {
    let h = 0.05;
    let (p, yaw) = world.ego_pose(t);
    let (p0, yaw0) = world.ego_pose(t - h);
    let (p1, _) = world.ego_pose(t + h);
    let vel = [(p1[0] - p0[0]) / (2.0 * h), (p1[1] - p0[1]) / (2.0 * h)];
    let yaw_rate = (yaw - yaw0) / h;
    let speed = vel[0].hypot(vel[1]);
    let lat0 = 55.892_359_288_186_39_f64;
    let lon0 = -3.321673745285121f64;
    writer::GpsRecord {
        lat: lat0 + p[1] / 111_320.0,
        lon: lon0 + p[0] / (111_320.0 * lat0.to_radians().cos()),
        alt: 209.238_311_767_578_12,
        cov: [0.0269, 0.0403, 0.1469],
        yaw,
        yaw_rate,
        // Centripetal acceleration of the turn (the ego drives at constant speed).
        accel: [0.0, speed * yaw_rate],
        vel,
    }
}

/// Annotation boxes of every track over the radar frames, tracks that never appear dropped and
/// the rest numbered from 1 in creation order.
fn annotate_all(world: &World, radar: &[f64], dt: f64) -> Vec<TrackOut> {
    let mut out = Vec::new();
    let statics_per_frame: Vec<(usize, Vec<scene::Solid>)> = radar
        .iter()
        .enumerate()
        .map(|(i, &t)| {
            let (ego, _) = world.ego_pose(t - dt / 2.0);
            let opaque: Vec<scene::Solid> = world
                .static_near(ego, 115.0)
                .into_iter()
                .filter(|s| matches!(s.material, Material::Building | Material::Wall) && s.z1 > 1.2)
                .collect();
            (i, opaque)
        })
        .collect();
    for track in &world.tracks {
        let boxes: Vec<Option<BoxPx>> = statics_per_frame
            .iter()
            .map(|(i, opaque)| {
                let sweep = if *i == 0 { dt } else { radar[*i] - radar[i - 1] };
                annotate(world, track, radar[*i], sweep, opaque)
            })
            .collect();
        if boxes.iter().any(Option::is_some) {
            out.push(TrackOut { id: out.len() as u32 + 1, class: track.class, boxes });
        }
    }
    out
}

/// The annotation of `track` in the sweep ending at `t_end`: its pose when the radar beam
/// crosses it (the sweep runs clockwise from forward over `sweep` seconds), in radar pixels;
/// `None` outside the 100 m image or hidden behind a building or a wall.
fn annotate(world: &World, track: &Track, t_end: f64, sweep: f64, opaque: &[scene::Solid]) -> Option<BoxPx> {
    let local = |t: f64| {
        let (ego, heading) = world.ego_pose(t);
        let (c, yaw) = track.pose(t, &world.roads);
        let rel = [c[0] - ego[0], c[1] - ego[1]];
        let (sh, ch) = heading.sin_cos();
        // right = (sh, -ch), forward = (ch, sh).
        let x = rel[0] * sh - rel[1] * ch;
        let y = rel[0] * ch + rel[1] * sh;
        (x, y, yaw - heading, ego, rel)
    };
    let mut t = t_end - sweep / 2.0;
    for _ in 0..3 {
        let (x, y, ..) = local(t);
        let az = scene::wrap_tau(x.atan2(y));
        t = t_end - sweep + az / (2.0 * PI) * sweep;
    }
    let (x, y, rel_yaw, ego, rel) = local(t);
    let range = x.hypot(y);
    let limit = radar::RANGE_BINS as f64 * radar::RANGE_RES_M;
    if range >= limit - 0.5 || range < 1.0 {
        return None;
    }
    // Hidden: a building or wall crosses the line of sight well before the object.
    let dir = [rel[0] / range, rel[1] / range];
    let mut hits = Vec::new();
    scene::cast(ego, dir, range, opaque, &mut hits);
    if hits.iter().any(|h| h.d_in < range - track.length.max(track.width) / 2.0 - 0.3) {
        return None;
    }
    let res = radar::RANGE_RES_M;
    let cx = radar::CART_SIZE as f64 / 2.0 + x / res;
    let cy = radar::CART_SIZE as f64 / 2.0 - y / res;
    let (w, h) = match track.class {
        Class::Pedestrian | Class::GroupOfPedestrians | Class::Bicycle | Class::Motorbike => {
            ((track.width + BOX_MARGIN_M) / res, (track.length + BOX_MARGIN_M) / res)
        }
        _ => ((track.width + BOX_MARGIN_M) / res, (track.length + BOX_MARGIN_M) / res),
    };
    let mut rotation = scene::wrap_tau(rel_yaw).to_degrees();
    if rotation >= 360.0 {
        rotation = 0.0;
    }
    Some(BoxPx { x: cx - w / 2.0, y: cy - h / 2.0, w, h, rotation })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_covers_splits_and_weather() {
        let plan = plan_sequences(6);
        let sets: std::collections::HashSet<_> = plan.iter().map(|p| p.set).collect();
        let kinds: std::collections::HashSet<_> = plan.iter().map(|p| p.weather).collect();
        assert_eq!(sets.len(), 3);
        assert_eq!(kinds.len(), 6);
        assert_eq!(plan_sequences(9)[8].name, "city_1_1");
    }

    #[test]
    fn streams_differ_and_repeat() {
        let a: u64 = stream(1, 0, Stream::Radar, 3).random();
        let b: u64 = stream(1, 0, Stream::Radar, 3).random();
        let c: u64 = stream(1, 0, Stream::Radar, 4).random();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn config_defaults_fill_missing_fields() {
        let cfg: SynthConfig = serde_json::from_str(r#"{"frames": 3, "lidar_files": "synced"}"#).unwrap();
        assert_eq!(cfg, SynthConfig { frames: 3, lidar_files: LidarFiles::Synced, ..SynthConfig::default() });
        assert!(serde_json::from_str::<SynthConfig>(r#"{"frame": 3}"#).is_err(), "unknown fields are errors");
    }

    #[test]
    fn randomise_draws_within_its_ranges_and_fixed_ranges_turn_it_off() {
        let r = Randomise::default();
        let draws: Vec<scene::Domain> = (0..16).map(|seq| r.draw(&mut stream(0, seq, Stream::Domain, 0))).collect();
        for d in &draws {
            assert!((-1.0..1.0).contains(&d.gain_db) && (0.8..1.25).contains(&d.noise_floor), "{d:?}");
            assert!((0.63..1.6).contains(&d.clutter) && (0.63..1.6).contains(&d.traffic), "{d:?}");
            assert!(d.reflectivity.iter().all(|f| (0.63..1.6).contains(f)), "{d:?}");
        }
        assert_ne!(draws[0], draws[1], "sequences draw their own values");
        assert_ne!(draws[0].reflectivity[0], draws[0].reflectivity[1], "one factor per material");
        let one = [1.0, 1.0];
        let off = Randomise {
            gain_db: [0.0, 0.0],
            noise_floor: one,
            clutter_density: one,
            traffic_density: one,
            reflectivity: one,
        };
        assert_eq!(off.draw(&mut stream(0, 0, Stream::Domain, 0)), scene::Domain::neutral());
        let bad = SynthConfig {
            randomise: Randomise { gain_db: [1.0, -1.0], ..Randomise::default() },
            ..SynthConfig::default()
        };
        let err = bad.validate().unwrap_err().to_string();
        assert!(err.contains("randomise.gain_db"), "{err}");
    }

    #[test]
    fn bad_config_is_an_error() {
        let cfg = SynthConfig { frames: 0, ..SynthConfig::default() };
        assert!(matches!(cfg.validate(), Err(SynthError::Config(_))));
    }
}
