//! The realism report: named radar and Lidar statistics measured on RADIATE sequences (real or
//! synthetic, read through radiate-io), and the comparison of two such measurements (real,
//! synthetic, their ratio). `radfuse synth-report` prints it; docs/SYNTHETIC.md explains every
//! statistic and holds its output on the vendored real sample.

use std::collections::BTreeMap;
use std::path::PathBuf;

use coco_eval::obb::Obb;
use radiate_io::{LidarPoint, Object, Sequence, SyncConfig};
use serde::{Deserialize, Serialize};

/// Errors of the realism measurement.
#[derive(Debug, thiserror::Error)]
pub enum RealismError {
    /// A sequence, image or point cloud could not be read.
    #[error("measuring {}: {source}", path.display())]
    Read {
        /// The sequence folder or file.
        path: PathBuf,
        /// What radiate-io reported (boxed: radiate-io's error is large).
        #[source]
        source: Box<radiate_io::Error>,
    },
    /// A root held no RADIATE sequence, or the sequences held no radar frame.
    #[error("{}: {what}", path.display())]
    Empty {
        /// The root given.
        path: PathBuf,
        /// What is missing.
        what: String,
    },
    /// A setting is out of range.
    #[error("realism config: {0}")]
    Config(String),
}

impl RealismError {
    /// Whether the error is about the user's input (a path, a file, a setting), not a failure
    /// of the program.
    pub fn is_bad_input(&self) -> bool {
        true
    }
}

/// Settings of the measurement (TOML/JSON; every field has a default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealismConfig {
    /// Radar frames measured per sequence, evenly spaced over its available frames (all of them
    /// when it has fewer). 12 keeps a 40-frame synthetic sequence quick and covers the whole
    /// real sample (18 frames, 3 in the vendored fixture).
    #[serde(default = "default_frames")]
    pub frames_per_sequence: usize,
    /// Grey level from which a radar pixel is "bright": 70 lies between the real sample's 95th
    /// (57-65) and 99th (86-92) percentiles (docs/SYNTHETIC.md histogram table), so it selects
    /// structure, not speckle.
    #[serde(default = "default_bright")]
    pub bright_grey: u8,
    /// A bright 8-connected component is a "long linear structure" when its principal-axis
    /// length (4 standard deviations along the axis) is at least this (m): 8 m is longer than
    /// any car or van and shorter than a facade, a wall or a fence line.
    #[serde(default = "default_linear_length")]
    pub linear_min_length_m: f64,
    /// ... and its length is at least this many times its width (4 standard deviations across).
    #[serde(default = "default_linear_aspect")]
    pub linear_min_aspect: f64,
    /// Grey levels per dB of the radar display, to turn grey back into power for the K shape:
    /// 3.1, the generator's display law when it was fitted to the real sample's histogram
    /// (docs/SYNTHETIC.md). The same for both sides, so only the comparison matters.
    #[serde(default = "default_grey_per_db")]
    pub grey_per_db: f64,
}

fn default_frames() -> usize {
    12
}
fn default_bright() -> u8 {
    70
}
fn default_linear_length() -> f64 {
    8.0
}
fn default_linear_aspect() -> f64 {
    4.0
}
fn default_grey_per_db() -> f64 {
    3.1
}

impl Default for RealismConfig {
    fn default() -> Self {
        RealismConfig {
            frames_per_sequence: default_frames(),
            bright_grey: default_bright(),
            linear_min_length_m: default_linear_length(),
            linear_min_aspect: default_linear_aspect(),
            grey_per_db: default_grey_per_db(),
        }
    }
}

impl RealismConfig {
    fn validate(&self) -> Result<(), RealismError> {
        let bad = |m: String| Err(RealismError::Config(m));
        if self.frames_per_sequence == 0 {
            return bad("frames_per_sequence must be at least 1".into());
        }
        if !(self.linear_min_length_m > 0.0 && self.linear_min_length_m <= 100.0) {
            return bad(format!("linear_min_length_m must be in (0, 100], got {}", self.linear_min_length_m));
        }
        if self.linear_min_aspect.is_nan() || self.linear_min_aspect < 1.0 {
            return bad(format!("linear_min_aspect must be at least 1, got {}", self.linear_min_aspect));
        }
        if !(self.grey_per_db > 0.0 && self.grey_per_db <= 50.0) {
            return bad(format!("grey_per_db must be in (0, 50], got {}", self.grey_per_db));
        }
        Ok(())
    }
}

/// One named statistic: its name, what it measures, and its unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StatisticDef {
    /// Dotted name, `radar.` or `lidar.` first.
    pub name: &'static str,
    /// One line on what it is.
    pub description: &'static str,
}

/// Range bands of the radar range profile (m): the near-range ring, then four bands to 100 m.
pub const RANGE_BANDS_M: [(f64, f64); 5] = [(0.0, 5.0), (5.0, 20.0), (20.0, 40.0), (40.0, 70.0), (70.0, 100.0)];

/// Every statistic the report measures, in report order.
pub const STATISTICS: [StatisticDef; 44] = [
    StatisticDef { name: "radar.grey_mean", description: "mean grey inside the 100 m disc" },
    StatisticDef { name: "radar.grey_p50", description: "median grey (the background level)" },
    StatisticDef { name: "radar.grey_p90", description: "90th percentile grey" },
    StatisticDef { name: "radar.grey_p99", description: "99th percentile grey" },
    StatisticDef { name: "radar.speckle_std", description: "grey standard deviation of the non-bright pixels" },
    StatisticDef {
        name: "radar.speckle_k_shape",
        description: "K-distribution shape nu of the non-bright pixels' power (grey_per_db), from E[I^2]/E[I]^2 = 2(1 + 1/nu)",
    },
    StatisticDef {
        name: "radar.speckle_corr_range",
        description: "polar image: correlation of neighbouring range bins' grey (local mean removed, non-bright cells 5-90 m)",
    },
    StatisticDef {
        name: "radar.speckle_corr_azimuth",
        description: "polar image: correlation of neighbouring azimuths' grey (local mean removed, non-bright cells 5-90 m)",
    },
    StatisticDef {
        name: "radar.speckle_corr_azimuth_2",
        description: "polar image: the same two azimuths apart (how far the azimuth correlation reaches)",
    },
    StatisticDef {
        name: "radar.cart_corr_radial",
        description: "Cartesian image: correlation of neighbouring pixels' grey along the line of sight (local mean removed, non-bright pixels 15-45 m within 20 degrees of the image axes): how the range bins were resampled",
    },
    StatisticDef {
        name: "radar.cart_corr_tangential",
        description: "Cartesian image: the same two pixels apart across the line of sight (how far the azimuth interpolation spreads a cell)",
    },
    StatisticDef {
        name: "radar.peak_drop_azimuth_3",
        description: "polar image: median grey drop from the brightest local maxima (top 0.5% of cells, 5-90 m) to the cells 3 azimuths either side (the beam's shoulder)",
    },
    StatisticDef {
        name: "radar.peak_drop_azimuth_8",
        description: "polar image: the same 8 azimuths either side (the side lobes: arcs around strong returns)",
    },
    StatisticDef {
        name: "radar.peak_drop_range_3",
        description: "polar image: the same 3 range bins either side (the range response's shoulder)",
    },
    StatisticDef {
        name: "radar.peak_drop_range_8",
        description: "polar image: the same 8 range bins either side (range side lobes: radial streaks)",
    },
    StatisticDef {
        name: "radar.range_tail_16",
        description: "polar image: median over the same peaks of the mean grey 16 range bins (2.8 m) either side, minus those bins' median grey over all azimuths (how far a return reaches along the range)",
    },
    StatisticDef {
        name: "radar.range_tail_32",
        description: "polar image: the same 32 range bins (5.6 m) either side",
    },
    StatisticDef {
        name: "radar.range_tail_64",
        description: "polar image: the same 64 range bins (11.1 m) either side",
    },
    StatisticDef { name: "radar.bright_fraction", description: "fraction of disc pixels at or above bright_grey" },
    StatisticDef {
        name: "radar.linear_fraction",
        description: "fraction of bright pixels in long linear components (length and aspect thresholds)",
    },
    StatisticDef { name: "radar.range_0_5m", description: "mean grey 0-5 m (near-range ring)" },
    StatisticDef {
        name: "radar.ego_rear",
        description: "polar image: mean grey 2.1-4.2 m (range bins 12-23) within 30 degrees of straight behind: the ego vehicle's own body",
    },
    StatisticDef { name: "radar.range_5_20m", description: "mean grey 5-20 m" },
    StatisticDef { name: "radar.range_20_40m", description: "mean grey 20-40 m" },
    StatisticDef { name: "radar.range_40_70m", description: "mean grey 40-70 m" },
    StatisticDef { name: "radar.range_70_100m", description: "mean grey 70-100 m" },
    StatisticDef { name: "radar.bright_5_20m", description: "fraction of pixels at or above bright_grey, 5-20 m" },
    StatisticDef { name: "radar.bright_20_40m", description: "fraction of pixels at or above bright_grey, 20-40 m" },
    StatisticDef { name: "radar.bright_40_70m", description: "fraction of pixels at or above bright_grey, 40-70 m" },
    StatisticDef { name: "radar.bright_70_100m", description: "fraction of pixels at or above bright_grey, 70-100 m" },
    StatisticDef {
        name: "radar.object_peak",
        description: "mean over boxes of the 95th percentile grey inside the box",
    },
    StatisticDef {
        name: "radar.object_contrast",
        description: "mean grey inside boxes / mean grey in the box's surround (box doubled, minus the box)",
    },
    StatisticDef {
        name: "radar.object_contrast_p50",
        description: "median over boxes of each box's own mean grey / its surround's (the typical box; the pooled ratio is led by the brightest)",
    },
    StatisticDef {
        name: "radar.object_surround",
        description: "median over boxes of the mean grey in the box's surround (box doubled, minus the box): the clutter a detector must tell the object from",
    },
    StatisticDef {
        name: "radar.object_context",
        description: "median over boxes of the mean grey within 7 m of the box centre, outside its surround: the kerbs, walls, hedges and vehicles beside it",
    },
    StatisticDef {
        name: "radar.object_return_offset",
        description: "median over boxes of where the return lies along the line of sight: the centroid of the grey above the surround's mean, from the box centre, over the box's half extent (< 0 toward the sensor)",
    },
    StatisticDef { name: "radar.objects_per_frame", description: "annotated objects per radar frame" },
    StatisticDef { name: "lidar.points_per_scan", description: "points per synced Lidar scan" },
    StatisticDef { name: "lidar.range_p50_m", description: "median horizontal range of the points (m)" },
    StatisticDef { name: "lidar.range_p90_m", description: "90th percentile horizontal range (m)" },
    StatisticDef { name: "lidar.rings_per_scan", description: "rings with at least one point per scan" },
    StatisticDef {
        name: "lidar.elevation_std_deg",
        description: "standard deviation of the points' elevation angle (deg)",
    },
    StatisticDef { name: "lidar.intensity_mean", description: "mean intensity (0-255)" },
    StatisticDef { name: "lidar.intensity_p90", description: "90th percentile intensity" },
];

/// What was measured on one set of sequences.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    /// The sequence folders measured, in order.
    pub sequences: Vec<PathBuf>,
    /// Their scene / weather kinds (meta.json `type`), sorted, each once.
    #[serde(default)]
    pub kinds: Vec<String>,
    /// Radar frames measured.
    pub radar_frames: usize,
    /// Lidar scans measured (the synced scans of those frames that have a CSV).
    pub lidar_scans: usize,
    /// Annotated boxes measured.
    pub boxes: usize,
    /// Statistic name -> value; absent when nothing could measure it (no Lidar scan, no box).
    pub values: BTreeMap<String, f64>,
}

/// One row of the comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Statistic name.
    pub name: String,
    /// What it measures.
    pub description: String,
    /// Value on the real sequences.
    pub real: Option<f64>,
    /// Value on the synthetic sequences.
    pub synth: Option<f64>,
    /// synth / real (absent when either is absent or real is 0).
    pub ratio: Option<f64>,
    /// Whether the ratio lies within [1 / tolerance, tolerance].
    pub within: Option<bool>,
}

/// The comparison of a synthetic measurement with a real one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RealismReport {
    /// The settings used.
    pub config: RealismConfig,
    /// The factor a ratio must lie within to count as matched.
    pub tolerance: f64,
    /// The real measurement.
    pub real: Measurement,
    /// The synthetic measurement.
    pub synth: Measurement,
    /// One row per statistic, in [`STATISTICS`] order.
    pub rows: Vec<Row>,
}

/// The factor within which the issue asks every statistic to match (synth / real in [1/1.5, 1.5]).
pub const TOLERANCE: f64 = 1.5;

/// Measures every sequence under each of `roots` (a sequence folder, or a folder of sequence
/// folders, as `radfuse prepare` takes).
pub fn measure(roots: &[PathBuf], config: &RealismConfig) -> Result<Measurement, RealismError> {
    measure_kinds(roots, config, None)
}

/// [`measure`], keeping only the sequences whose kind (meta.json `type`, e.g. `fog`) is one of
/// `kinds` when given: a real sample of one weather is then compared with the synthetic
/// sequences of that weather (`radfuse synth-report --same-weather`). No sequence of those
/// kinds is an error naming them.
pub fn measure_kinds(
    roots: &[PathBuf],
    config: &RealismConfig,
    kinds: Option<&[String]>,
) -> Result<Measurement, RealismError> {
    config.validate()?;
    let dirs = sequence_dirs(roots)?;
    let mut acc = Accumulator::new();
    let sync = SyncConfig::default();
    let mut measured = Vec::new();
    for dir in &dirs {
        let seq =
            Sequence::open(dir).map_err(|source| RealismError::Read { path: dir.clone(), source: Box::new(source) })?;
        if kinds.is_some_and(|k| !k.contains(&seq.meta().kind)) {
            continue;
        }
        measured.push(dir.clone());
        acc.kinds.insert(seq.meta().kind.clone());
        let synced = seq.sync(&sync);
        for k in spaced(synced.len(), config.frames_per_sequence) {
            let frame = seq
                .load(&synced[k])
                .map_err(|source| RealismError::Read { path: dir.clone(), source: Box::new(source) })?;
            let (w, h) = (frame.radar.width() as usize, frame.radar.height() as usize);
            acc.radar(frame.radar.as_raw(), w, h, &frame.objects, config);
            let polar_path = seq.radar_polar_path(synced[k].radar_frame);
            if polar_path.is_file() {
                let polar = radiate_io::read_radar_polar(&polar_path)
                    .map_err(|source| RealismError::Read { path: polar_path.clone(), source: Box::new(source) })?;
                acc.polar(polar.as_raw(), config);
            }
            if frame.lidar_frame.is_some() {
                acc.lidar(&frame.points);
            }
        }
    }
    if let (Some(k), true) = (kinds, measured.is_empty()) {
        return Err(RealismError::Empty {
            path: roots.first().cloned().unwrap_or_default(),
            what: format!("no sequence of kind {} (meta.json `type`)", k.join(" or ")),
        });
    }
    if acc.radar_frames == 0 {
        return Err(RealismError::Empty {
            path: roots.first().cloned().unwrap_or_default(),
            what: "no available radar frame in the sequences found".into(),
        });
    }
    Ok(acc.finish(measured))
}

/// The sequence folders under each of `roots` (a sequence, or a folder of sequences); a root
/// without any is an error naming it.
fn sequence_dirs(roots: &[PathBuf]) -> Result<Vec<PathBuf>, RealismError> {
    let mut dirs = Vec::new();
    for root in roots {
        let found = radiate_io::discover(root)
            .map_err(|source| RealismError::Read { path: root.clone(), source: Box::new(source) })?;
        if found.sequences.is_empty() {
            return Err(RealismError::Empty {
                path: root.clone(),
                what: "no RADIATE sequence (a folder with meta.json) here or in its sub-folders".into(),
            });
        }
        dirs.extend(found.sequences);
    }
    Ok(dirs)
}

/// The kinds (meta.json `type`, e.g. `fog`) of the sequences under `roots`, sorted, each once.
pub fn kinds(roots: &[PathBuf]) -> Result<Vec<String>, RealismError> {
    let mut kinds = std::collections::BTreeSet::new();
    for dir in sequence_dirs(roots)? {
        let seq = Sequence::open(&dir)
            .map_err(|source| RealismError::Read { path: dir.clone(), source: Box::new(source) })?;
        kinds.insert(seq.meta().kind.clone());
    }
    Ok(kinds.into_iter().collect())
}

/// One report per kind of synthetic sequence (`radfuse synth-report --by-kind`): `real`
/// against the sequences of that kind alone. How far each scene and weather departs from the
/// real sample, which the pooled report averages away (on the demo's data the share of bright
/// pixels at 70-100 m ranges from 0.85x to 3.2x the real sample's by sequence, docs/SYNTHETIC.md).
pub fn compare_by_kind(
    real: &Measurement,
    synth_roots: &[PathBuf],
    config: &RealismConfig,
) -> Result<Vec<(String, RealismReport)>, RealismError> {
    kinds(synth_roots)?
        .into_iter()
        .map(|kind| {
            let synth = measure_kinds(synth_roots, config, Some(std::slice::from_ref(&kind)))?;
            Ok((kind, compare(real.clone(), synth, config)))
        })
        .collect()
}

/// The per-kind reports as one text table: statistic, real, then the ratio for each kind
/// (`*` outside the tolerance), and per kind the count within it.
pub fn format_by_kind(reports: &[(String, RealismReport)]) -> String {
    let Some((_, first)) = reports.first() else {
        return String::new();
    };
    let mut out = format!("{:<30} {:>10}", "ratio by kind", "real");
    for (kind, _) in reports {
        out.push_str(&format!(" {kind:>9}"));
    }
    out.push('\n');
    for (i, row) in first.rows.iter().enumerate() {
        out.push_str(&format!("{:<30} {:>10}", row.name, value_cell(row.real)));
        for (_, r) in reports {
            let q = &r.rows[i];
            let cell = match (q.ratio, q.within) {
                (Some(x), Some(true)) => format!("{x:.2} "),
                (Some(x), _) => format!("{x:.2}*"),
                (None, _) => "- ".to_string(),
            };
            out.push_str(&format!(" {cell:>9}"));
        }
        out.push('\n');
    }
    out.push_str(&format!("{:<30} {:>10}", "within x1.5", ""));
    for (_, r) in reports {
        let n = r.rows.iter().filter(|q| q.within == Some(true)).count();
        out.push_str(&format!(" {:>9}", format!("{n}/{} ", r.rows.len())));
    }
    out.push('\n');
    out.push_str(&format!("{:<30} {:>10}", "sequences, radar frames", ""));
    for (_, r) in reports {
        out.push_str(&format!(" {:>9}", format!("{}, {} ", r.synth.sequences.len(), r.synth.radar_frames)));
    }
    out.push('\n');
    out
}

/// Compares a synthetic measurement with a real one, statistic by statistic.
pub fn compare(real: Measurement, synth: Measurement, config: &RealismConfig) -> RealismReport {
    let rows = STATISTICS
        .iter()
        .map(|def| {
            let r = real.values.get(def.name).copied();
            let s = synth.values.get(def.name).copied();
            let ratio = match (r, s) {
                (Some(r), Some(s)) if r != 0.0 => Some(s / r),
                _ => None,
            };
            Row {
                name: def.name.to_string(),
                description: def.description.to_string(),
                real: r,
                synth: s,
                ratio,
                within: ratio.map(|q| (1.0 / TOLERANCE..=TOLERANCE).contains(&q)),
            }
        })
        .collect();
    RealismReport { config: config.clone(), tolerance: TOLERANCE, real, synth, rows }
}

/// `n` indices evenly spaced over `0..len` (all of them when `len <= n`).
fn spaced(len: usize, n: usize) -> Vec<usize> {
    if len <= n {
        return (0..len).collect();
    }
    let mut v: Vec<usize> = (0..n).map(|i| (i * (len - 1) + (n - 1) / 2) / (n - 1).max(1)).collect();
    v.dedup();
    v
}

/// Radar grid: metres per Cartesian pixel (RADIATE SDK config.yaml `radar_calib.range_res`).
const PX_M: f64 = 0.173611;
/// Radius of the radar image's data disc (px): 576 range bins.
const DISC_PX: f64 = 576.0;
/// Radius of an object's context (m): the width of a street's carriageway and footway on
/// either side of a vehicle in its lane, where kerbs, walls, hedges and parked cars stand.
const CONTEXT_M: f64 = 7.0;

/// Range bins of `radar.ego_rear`: 2.1-4.2 m, where the ego's roof and tailgate lie behind the
/// antenna.
const EGO_REAR_BINS: std::ops::Range<usize> = 12..24;
/// Polar columns of `radar.ego_rear`: within 30 degrees (33 columns of 0.9 degrees) of straight
/// behind (column 200 of 400; column 0 looks forward).
const EGO_REAR_COLUMNS: std::ops::Range<usize> = 167..234;

/// Sums over every measured frame; each statistic is a mean over frames (or over boxes, pixels,
/// points where that is what it names).
#[derive(Default)]
struct Accumulator {
    radar_frames: usize,
    lidar_scans: usize,
    boxes: usize,
    /// Grey histogram of the disc pixels over all frames.
    hist: Vec<u64>,
    /// Non-bright pixels: count, sum and sum of squares of grey; sums of power and power^2.
    bg_n: f64,
    bg_sum: f64,
    bg_sq: f64,
    bg_pow: f64,
    bg_pow_sq: f64,
    bright: f64,
    bright_linear: f64,
    band_sum: [f64; 5],
    band_n: [f64; 5],
    /// Polar cells of [`EGO_REAR_BINS`] x [`EGO_REAR_COLUMNS`]: grey sum and count.
    ego_rear_sum: f64,
    ego_rear_n: f64,
    /// Bright pixels per range band: where the structure lies (the mean grey per band hides a
    /// scene of few bright structures on a brighter floor).
    band_bright: [f64; 5],
    object_peak: f64,
    inside_sum: f64,
    inside_n: f64,
    around_sum: f64,
    around_n: f64,
    /// Each box's inside mean / surround mean.
    box_contrasts: Vec<f64>,
    /// Each box's surround mean grey.
    box_surrounds: Vec<f64>,
    /// Each box's context mean grey (within `CONTEXT_M` of its centre, outside its surround).
    box_contexts: Vec<f64>,
    /// Each box's return centroid along the line of sight, over its half extent there.
    box_offsets: Vec<f64>,
    objects: f64,
    points: f64,
    ranges: Vec<f32>,
    rings: f64,
    elev_n: f64,
    elev_sum: f64,
    elev_sq: f64,
    intensity_hist: Vec<u64>,
    intensity_sum: f64,
    /// Polar frames measured, and the pair sums of the neighbour correlations (one range bin,
    /// one azimuth, two azimuths apart).
    polar_frames: usize,
    corr: [PairSums; 3],
    /// Pair sums of the Cartesian correlations: one pixel along the line of sight, two across.
    cart_corr: [PairSums; 2],
    /// Grey drops from the polar images' brightest local maxima to the cells `PEAK_OFFSETS`
    /// away: azimuth 3, azimuth 8, range 3, range 8 (each the mean of both sides).
    peak_drops: [Vec<f32>; 4],
    /// Grey of the cells `RANGE_TAIL_OFFSETS` range bins either side of those maxima over the
    /// median grey of their range bins.
    range_tails: [Vec<f32>; 3],
    kinds: std::collections::BTreeSet<String>,
}

/// Sums for a Pearson correlation over pairs (x, y).
#[derive(Default, Clone, Copy)]
struct PairSums {
    n: f64,
    x: f64,
    y: f64,
    xx: f64,
    yy: f64,
    xy: f64,
}

impl PairSums {
    fn add(&mut self, x: f64, y: f64) {
        self.n += 1.0;
        self.x += x;
        self.y += y;
        self.xx += x * x;
        self.yy += y * y;
        self.xy += x * y;
    }

    fn correlation(&self) -> f64 {
        let (mx, my) = (self.x / self.n, self.y / self.n);
        let cov = self.xy / self.n - mx * my;
        let (vx, vy) = (self.xx / self.n - mx * mx, self.yy / self.n - my * my);
        cov / (vx * vy).sqrt()
    }
}

/// Polar range bins of the speckle correlations: 5-90 m (past the near-range ring, short of
/// the last bins' roll-off).
const CORR_BINS: std::ops::Range<usize> = 29..518;
/// Share of a polar frame's cells (5-90 m) above the peak threshold of the point-response
/// statistics: the brightest 0.5%.
const PEAK_SHARE: f64 = 0.005;
/// Offsets (cells) at which the point-response statistics read the drop from a peak: the main
/// lobe's shoulder and the side lobes.
const PEAK_OFFSETS: [usize; 2] = [3, 8];
/// Range offsets (bins) at which the range-tail statistics read the grey around a peak above
/// its range bins' background: 2.8, 5.6 and 11.1 m, beyond the main lobe and the skirt's start.
const RANGE_TAIL_OFFSETS: [usize; 3] = [16, 32, 64];
/// Side of the local-mean window removed before correlating (cells): structure larger than
/// this (range profile, extended clutter) is not speckle.
const CORR_WINDOW: usize = 15;
/// Ranges (m) of the Cartesian correlations: past the near-range ring, where an azimuth cell is
/// 2.4-7 px wide and a range bin one pixel.
const CART_CORR_M: (f64, f64) = (15.0, 45.0);
/// Half angle (degrees) of the sectors around the image axes in which the line of sight runs
/// along a pixel row or column.
const CART_CORR_SECTOR_DEG: f64 = 20.0;

/// The integral image of `img` (`w` x `h`, row-major): `(w + 1) x (h + 1)`, entry `(r, c)` the
/// sum of the grey over rows `< r` and columns `< c`, for [`high_pass`].
fn integral_image(img: &[u8], w: usize, h: usize) -> Vec<f64> {
    let mut integral = vec![0f64; (w + 1) * (h + 1)];
    for r in 0..h {
        let mut row_sum = 0.0;
        for c in 0..w {
            row_sum += img[r * w + c] as f64;
            integral[(r + 1) * (w + 1) + c + 1] = integral[r * (w + 1) + c + 1] + row_sum;
        }
    }
    integral
}

/// `img[r][c]` minus the mean of the `CORR_WINDOW` square around it (clipped at the borders).
fn high_pass(img: &[u8], integral: &[f64], w: usize, h: usize, r: usize, c: usize) -> f64 {
    let half = CORR_WINDOW / 2;
    let (r0, r1) = (r.saturating_sub(half), (r + half + 1).min(h));
    let (c0, c1) = (c.saturating_sub(half), (c + half + 1).min(w));
    let sum = integral[r1 * (w + 1) + c1] - integral[r0 * (w + 1) + c1] - integral[r1 * (w + 1) + c0]
        + integral[r0 * (w + 1) + c0];
    img[r * w + c] as f64 - sum / ((r1 - r0) * (c1 - c0)) as f64
}

impl Accumulator {
    fn new() -> Self {
        Accumulator { hist: vec![0; 256], intensity_hist: vec![0; 256], ..Accumulator::default() }
    }

    fn radar(&mut self, img: &[u8], w: usize, h: usize, objects: &[Object], config: &RealismConfig) {
        self.radar_frames += 1;
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        let disc = DISC_PX.min(cx).min(cy);
        let mut bright_mask = vec![false; w * h];
        for row in 0..h {
            for col in 0..w {
                let (dx, dy) = (col as f64 + 0.5 - cx, row as f64 + 0.5 - cy);
                let r = dx.hypot(dy);
                if r >= disc {
                    continue;
                }
                let g = img[row * w + col];
                let bright = g >= config.bright_grey;
                self.hist[g as usize] += 1;
                let r_m = r * PX_M;
                if let Some(b) = RANGE_BANDS_M.iter().position(|&(lo, hi)| r_m >= lo && r_m < hi) {
                    self.band_sum[b] += g as f64;
                    self.band_n[b] += 1.0;
                    if bright {
                        self.band_bright[b] += 1.0;
                    }
                }
                if bright {
                    bright_mask[row * w + col] = true;
                } else {
                    let gf = g as f64;
                    self.bg_n += 1.0;
                    self.bg_sum += gf;
                    self.bg_sq += gf * gf;
                    // Back to linear power through the display law, the same for both sides.
                    let p = 10f64.powf(gf / (10.0 * config.grey_per_db));
                    self.bg_pow += p;
                    self.bg_pow_sq += p * p;
                }
            }
        }
        let (n_bright, n_linear) = linear_components(&bright_mask, w, h, config);
        self.bright += n_bright as f64;
        self.bright_linear += n_linear as f64;
        self.cartesian_correlations(img, w, h, config);

        self.objects += objects.len() as f64;
        for o in objects {
            let b = o.bbox;
            let obb = Obb::new(b.cx as f32, b.cy as f32, b.w as f32, b.h as f32, b.angle as f32);
            let big = Obb::new(b.cx as f32, b.cy as f32, 2.0 * b.w as f32, 2.0 * b.h as f32, b.angle as f32);
            let [x0, y0, x1, y1] = big.hull();
            let (x0, y0) = (x0.floor().max(0.0) as usize, y0.floor().max(0.0) as usize);
            let (x1, y1) = ((x1.ceil().max(0.0) as usize).min(w), (y1.ceil().max(0.0) as usize).min(h));
            let mut inside: Vec<u8> = Vec::new();
            // The inside pixels' centres, in `inside`'s order (for `return_offset`).
            let mut inside_at: Vec<(f32, f32)> = Vec::new();
            let (mut around_sum, mut around_n) = (0.0, 0.0);
            for row in y0..y1 {
                for col in x0..x1 {
                    let (px, py) = (col as f32 + 0.5, row as f32 + 0.5);
                    let g = img[row * w + col];
                    if obb.contains(px, py) {
                        inside.push(g);
                        inside_at.push((px, py));
                    } else if big.contains(px, py) {
                        around_sum += g as f64;
                        around_n += 1.0;
                    }
                }
            }
            self.around_sum += around_sum;
            self.around_n += around_n;
            // The context: the disc of CONTEXT_M around the centre, less the surround.
            let r_px = CONTEXT_M / PX_M;
            let (cx0, cy0) = ((b.cx - r_px).floor().max(0.0) as usize, (b.cy - r_px).floor().max(0.0) as usize);
            let (cx1, cy1) =
                (((b.cx + r_px).ceil().max(0.0) as usize).min(w), ((b.cy + r_px).ceil().max(0.0) as usize).min(h));
            let (mut context_sum, mut context_n) = (0.0, 0.0);
            for row in cy0..cy1 {
                for col in cx0..cx1 {
                    let (px, py) = (col as f64 + 0.5, row as f64 + 0.5);
                    if (px - b.cx).hypot(py - b.cy) <= r_px && !big.contains(px as f32, py as f32) {
                        context_sum += img[row * w + col] as f64;
                        context_n += 1.0;
                    }
                }
            }
            if context_n > 0.0 {
                self.box_contexts.push(context_sum / context_n);
            }
            if inside.is_empty() {
                continue;
            }
            self.boxes += 1;
            let inside_sum = inside.iter().map(|&g| g as f64).sum::<f64>();
            self.inside_sum += inside_sum;
            self.inside_n += inside.len() as f64;
            if around_n > 0.0 && around_sum > 0.0 {
                self.box_contrasts.push((inside_sum / inside.len() as f64) / (around_sum / around_n));
                self.box_surrounds.push(around_sum / around_n);
                if let Some(f) = return_offset(&inside, &inside_at, &obb, (cx, cy), around_sum / around_n) {
                    self.box_offsets.push(f);
                }
            }
            inside.sort_unstable();
            self.object_peak += inside[((inside.len() - 1) as f64 * 0.95).round() as usize] as f64;
        }
    }

    /// The Cartesian image's speckle correlations: each non-bright pixel at [`CART_CORR_M`]
    /// within [`CART_CORR_SECTOR_DEG`] of an image axis through the sensor, minus its local mean,
    /// against the pixel one further along the line of sight (the axis) and the pixel two away
    /// across it. How a sensor's software resamples its range bins and azimuths shows here: a
    /// bilinear resampling correlates neighbouring pixels along the range more than the range
    /// bins themselves are.
    fn cartesian_correlations(&mut self, img: &[u8], w: usize, h: usize, config: &RealismConfig) {
        let integral = integral_image(img, w, h);
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        let tan = CART_CORR_SECTOR_DEG.to_radians().tan();
        let (lo, hi) = (CART_CORR_M.0 / PX_M, CART_CORR_M.1 / PX_M);
        let quiet = |r: usize, c: usize| img[r * w + c] < config.bright_grey;
        for row in 0..h.saturating_sub(2) {
            for col in 0..w.saturating_sub(2) {
                let (dx, dy) = (col as f64 + 0.5 - cx, row as f64 + 0.5 - cy);
                let r = dx.hypot(dy);
                if !(lo..hi).contains(&r) || !quiet(row, col) {
                    continue;
                }
                // Left or right of the sensor the line of sight runs along the row; ahead or
                // behind, along the column.
                let (along, across) = if dy.abs() <= dx.abs() * tan {
                    ((row, col + 1), (row + 2, col))
                } else if dx.abs() <= dy.abs() * tan {
                    ((row + 1, col), (row, col + 2))
                } else {
                    continue;
                };
                let x = high_pass(img, &integral, w, h, row, col);
                for (k, (r1, c1)) in [along, across].into_iter().enumerate() {
                    if quiet(r1, c1) {
                        self.cart_corr[k].add(x, high_pass(img, &integral, w, h, r1, c1));
                    }
                }
            }
        }
    }

    /// A polar image (`POLAR_AZIMUTHS` wide, `POLAR_RANGE_BINS` high: row = range bin): the
    /// correlation of each non-bright cell's grey, minus its local mean, with its neighbour one
    /// range bin further, one azimuth clockwise and two azimuths clockwise; and the point
    /// response around its peaks ([`Self::peaks`]).
    fn polar(&mut self, img: &[u8], config: &RealismConfig) {
        let w = radiate_io::radar::POLAR_AZIMUTHS as usize;
        let h = radiate_io::radar::POLAR_RANGE_BINS as usize;
        if img.len() != w * h {
            return;
        }
        self.polar_frames += 1;
        self.peaks(img, w, h);
        for r in EGO_REAR_BINS {
            for c in EGO_REAR_COLUMNS {
                self.ego_rear_sum += img[r * w + c] as f64;
            }
        }
        self.ego_rear_n += (EGO_REAR_BINS.len() * EGO_REAR_COLUMNS.len()) as f64;
        let integral = integral_image(img, w, h);
        let hp = |r: usize, c: usize| high_pass(img, &integral, w, h, r, c);
        let quiet = |r: usize, c: usize| img[r * w + c] < config.bright_grey;
        for r in CORR_BINS.start..CORR_BINS.end.min(h - 1) {
            for c in 0..w {
                if !quiet(r, c) {
                    continue;
                }
                let x = hp(r, c);
                if quiet(r + 1, c) {
                    self.corr[0].add(x, hp(r + 1, c));
                }
                if c + 1 < w && quiet(r, c + 1) {
                    self.corr[1].add(x, hp(r, c + 1));
                }
                if c + 2 < w && quiet(r, c + 2) {
                    self.corr[2].add(x, hp(r, c + 2));
                }
            }
        }
    }

    /// The point-response statistics of a polar image (row = range bin): every local maximum
    /// (no brighter cell among its 8 neighbours) among the frame's brightest [`PEAK_SHARE`] of
    /// cells at 5-90 m (and above its median), and its grey minus the mean of the two cells `PEAK_OFFSETS` away in
    /// azimuth (circular) and in range.
    fn peaks(&mut self, img: &[u8], w: usize, h: usize) {
        let rows = CORR_BINS.start..CORR_BINS.end.min(h - PEAK_OFFSETS[1]);
        let mut hist = [0u64; 256];
        for &g in &img[rows.start * w..rows.end * w] {
            hist[g as usize] += 1;
        }
        // A peak stands above the frame's background too (a flat frame has none).
        let threshold = quantile_hist(&hist, 1.0 - PEAK_SHARE).max(quantile_hist(&hist, 0.5) + 1.0).min(255.0) as u8;
        let at = |r: usize, c: isize| img[r * w + c.rem_euclid(w as isize) as usize];
        // The background of every range bin: its median grey over all azimuths.
        let row_median: Vec<f32> = img
            .chunks_exact(w)
            .map(|row| {
                let mut hist = [0u64; 256];
                row.iter().for_each(|&g| hist[g as usize] += 1);
                quantile_hist(&hist, 0.5) as f32
            })
            .collect();
        for r in rows {
            for c in 0..w as isize {
                let v = at(r, c);
                if v < threshold {
                    continue;
                }
                let local_max = (r - 1..=r + 1).all(|rr| (c - 1..=c + 1).all(|cc| at(rr, cc) <= v));
                if !local_max {
                    continue;
                }
                for (k, &d) in PEAK_OFFSETS.iter().enumerate() {
                    let d = d as isize;
                    let az = (at(r, c - d) as f32 + at(r, c + d) as f32) / 2.0;
                    let range = (img[(r - d as usize) * w + c as usize] as f32
                        + img[(r + d as usize) * w + c as usize] as f32)
                        / 2.0;
                    self.peak_drops[k].push(v as f32 - az);
                    self.peak_drops[2 + k].push(v as f32 - range);
                }
                for (k, &d) in RANGE_TAIL_OFFSETS.iter().enumerate() {
                    if r >= d && r + d < h {
                        let (lo, hi) = ((r - d) * w + c as usize, (r + d) * w + c as usize);
                        let tail = (img[lo] as f32 + img[hi] as f32) / 2.0;
                        self.range_tails[k].push(tail - (row_median[r - d] + row_median[r + d]) / 2.0);
                    }
                }
            }
        }
    }

    /// The scene's points only: those within [`lidar_bev::bev::EGO_RADIUS_M`] of the Lidar are
    /// the ego vehicle's own returns (a quarter of every real RADIATE scan), which the BEV drops
    /// and the generator does not model.
    fn lidar(&mut self, points: &[LidarPoint]) {
        self.lidar_scans += 1;
        let ego2 = (lidar_bev::bev::EGO_RADIUS_M as f64).powi(2);
        let mut rings = [false; 256];
        for p in points {
            let r2 = (p.x as f64).powi(2) + (p.y as f64).powi(2);
            if r2 < ego2 {
                continue;
            }
            self.points += 1.0;
            let r = r2.sqrt();
            self.ranges.push(r as f32);
            rings[p.ring as usize] = true;
            if r > 0.1 {
                let e = (p.z as f64).atan2(r).to_degrees();
                self.elev_n += 1.0;
                self.elev_sum += e;
                self.elev_sq += e * e;
            }
            let i = p.intensity.clamp(0.0, 255.0);
            self.intensity_hist[i.round() as usize] += 1;
            self.intensity_sum += i as f64;
        }
        self.rings += rings.iter().filter(|&&r| r).count() as f64;
    }

    fn finish(mut self, sequences: Vec<PathBuf>) -> Measurement {
        let mut v = BTreeMap::new();
        let mut put = |name: &str, value: f64| {
            if value.is_finite() {
                v.insert(name.to_string(), value);
            }
        };
        let frames = self.radar_frames as f64;
        let n_disc: u64 = self.hist.iter().sum();
        let grey_sum: f64 = self.hist.iter().enumerate().map(|(g, &n)| g as f64 * n as f64).sum();
        put("radar.grey_mean", grey_sum / n_disc as f64);
        put("radar.grey_p50", quantile_hist(&self.hist, 0.5));
        put("radar.grey_p90", quantile_hist(&self.hist, 0.9));
        put("radar.grey_p99", quantile_hist(&self.hist, 0.99));
        let bg_mean = self.bg_sum / self.bg_n;
        put("radar.speckle_std", (self.bg_sq / self.bg_n - bg_mean * bg_mean).max(0.0).sqrt());
        let m1 = self.bg_pow / self.bg_n;
        let m2 = self.bg_pow_sq / self.bg_n;
        let excess = m2 / (m1 * m1) - 2.0;
        // nu from the second normalised moment; a ratio at or below 2 (Rayleigh or narrower)
        // has no finite K shape and is reported as absent.
        if excess > 0.0 {
            put("radar.speckle_k_shape", 2.0 / excess);
        }
        if self.polar_frames > 0 {
            put("radar.speckle_corr_range", self.corr[0].correlation());
            put("radar.speckle_corr_azimuth", self.corr[1].correlation());
            put("radar.speckle_corr_azimuth_2", self.corr[2].correlation());
        }
        if self.cart_corr[0].n > 1.0 {
            put("radar.cart_corr_radial", self.cart_corr[0].correlation());
        }
        if self.cart_corr[1].n > 1.0 {
            put("radar.cart_corr_tangential", self.cart_corr[1].correlation());
        }
        let peak_names = [
            "radar.peak_drop_azimuth_3",
            "radar.peak_drop_azimuth_8",
            "radar.peak_drop_range_3",
            "radar.peak_drop_range_8",
        ];
        let tail_names = ["radar.range_tail_16", "radar.range_tail_32", "radar.range_tail_64"];
        let per_peak = self.peak_drops.iter_mut().zip(peak_names).chain(self.range_tails.iter_mut().zip(tail_names));
        for (values, name) in per_peak {
            if !values.is_empty() {
                values.sort_unstable_by(f32::total_cmp);
                put(name, values[values.len() / 2] as f64);
            }
        }
        put("radar.bright_fraction", self.bright / n_disc as f64);
        if self.bright > 0.0 {
            put("radar.linear_fraction", self.bright_linear / self.bright);
        }
        let band_names = [
            "radar.range_0_5m",
            "radar.range_5_20m",
            "radar.range_20_40m",
            "radar.range_40_70m",
            "radar.range_70_100m",
        ];
        for (k, name) in band_names.iter().enumerate() {
            if self.band_n[k] > 0.0 {
                put(name, self.band_sum[k] / self.band_n[k]);
            }
        }
        if self.ego_rear_n > 0.0 {
            put("radar.ego_rear", self.ego_rear_sum / self.ego_rear_n);
        }
        let bright_names = ["radar.bright_5_20m", "radar.bright_20_40m", "radar.bright_40_70m", "radar.bright_70_100m"];
        for (k, name) in bright_names.iter().enumerate() {
            if self.band_n[k + 1] > 0.0 {
                put(name, self.band_bright[k + 1] / self.band_n[k + 1]);
            }
        }
        if self.boxes > 0 {
            put("radar.object_peak", self.object_peak / self.boxes as f64);
            if self.around_n > 0.0 {
                put("radar.object_contrast", (self.inside_sum / self.inside_n) / (self.around_sum / self.around_n));
            }
            if let Some(m) = median(&mut self.box_contrasts) {
                put("radar.object_contrast_p50", m);
            }
            if let Some(m) = median(&mut self.box_surrounds) {
                put("radar.object_surround", m);
            }
            if let Some(m) = median(&mut self.box_contexts) {
                put("radar.object_context", m);
            }
            if let Some(m) = median(&mut self.box_offsets) {
                put("radar.object_return_offset", m);
            }
        }
        put("radar.objects_per_frame", self.objects / frames);
        if self.lidar_scans > 0 {
            let scans = self.lidar_scans as f64;
            put("lidar.points_per_scan", self.points / scans);
            put("lidar.rings_per_scan", self.rings / scans);
            if !self.ranges.is_empty() {
                self.ranges.sort_unstable_by(f32::total_cmp);
                let q = |f: f64| self.ranges[((self.ranges.len() - 1) as f64 * f).round() as usize] as f64;
                put("lidar.range_p50_m", q(0.5));
                put("lidar.range_p90_m", q(0.9));
                let e_mean = self.elev_sum / self.elev_n;
                put("lidar.elevation_std_deg", (self.elev_sq / self.elev_n - e_mean * e_mean).max(0.0).sqrt());
                put("lidar.intensity_mean", self.intensity_sum / self.points);
                put("lidar.intensity_p90", quantile_hist(&self.intensity_hist, 0.9));
            }
        }
        Measurement {
            sequences,
            kinds: std::mem::take(&mut self.kinds).into_iter().collect(),
            radar_frames: self.radar_frames,
            lidar_scans: self.lidar_scans,
            boxes: self.boxes,
            values: v,
        }
    }
}

/// The median (the mean of the middle two for an even count); `None` when empty.
fn median(v: &mut [f64]) -> Option<f64> {
    v.sort_unstable_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
    }
}

/// Where a box's return lies along the line of sight: the centroid of the grey above
/// `surround` (the mean grey of the box's surround) over the pixels inside `obb` (their greys
/// and, in the same order, their centres `at`), projected on the unit vector from the sensor at
/// `sensor` to the box centre, over the box's half extent along that vector. -1 = at the edge
/// facing the sensor, 0 = centred, 1 = at the far edge. `None` for a box without grey above
/// its surround or within 20 px of the sensor (no line of sight to speak of).
fn return_offset(grey: &[u8], at: &[(f32, f32)], obb: &Obb, sensor: (f64, f64), surround: f64) -> Option<f64> {
    let (bx, by) = (obb.cx as f64, obb.cy as f64);
    let (ex, ey) = (bx - sensor.0, by - sensor.1);
    let r = ex.hypot(ey);
    if r < 20.0 {
        return None;
    }
    let (ex, ey) = (ex / r, ey / r);
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for (&g, &(px, py)) in grey.iter().zip(at) {
        let wt = g as f64 - surround;
        if wt > 0.0 {
            sw += wt;
            sx += wt * (px as f64 - bx);
            sy += wt * (py as f64 - by);
        }
    }
    let half = obb.corners().iter().map(|&(x, y)| (x as f64 - bx) * ex + (y as f64 - by) * ey).fold(0.0, f64::max);
    (sw > 0.0 && half > 0.0).then(|| (sx * ex + sy * ey) / sw / half)
}

/// The `q` quantile of a 256-bin histogram (the smallest value whose cumulative share reaches q).
fn quantile_hist(hist: &[u64], q: f64) -> f64 {
    let total: u64 = hist.iter().sum();
    if total == 0 {
        return f64::NAN;
    }
    let target = (q * total as f64).ceil().max(1.0) as u64;
    let mut cum = 0;
    for (g, &n) in hist.iter().enumerate() {
        cum += n;
        if cum >= target {
            return g as f64;
        }
    }
    255.0
}

/// The 8-connected components of `mask`: (bright pixels, bright pixels in long linear
/// components). A component is linear when its principal-axis length (4 sigma) is at least
/// `linear_min_length_m` and at least `linear_min_aspect` times its width (4 sigma across,
/// at least one pixel).
fn linear_components(mask: &[bool], w: usize, h: usize, config: &RealismConfig) -> (usize, usize) {
    let mut seen = vec![false; mask.len()];
    let mut stack = Vec::new();
    let mut members: Vec<(f64, f64)> = Vec::new();
    let (mut total, mut linear) = (0usize, 0usize);
    let min_len_px = config.linear_min_length_m / PX_M;
    for start in 0..mask.len() {
        if !mask[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        members.clear();
        while let Some(k) = stack.pop() {
            let (row, col) = (k / w, k % w);
            members.push((col as f64, row as f64));
            for dr in -1i64..=1 {
                for dc in -1i64..=1 {
                    let (r, c) = (row as i64 + dr, col as i64 + dc);
                    if r < 0 || c < 0 || r >= h as i64 || c >= w as i64 {
                        continue;
                    }
                    let n = r as usize * w + c as usize;
                    if mask[n] && !seen[n] {
                        seen[n] = true;
                        stack.push(n);
                    }
                }
            }
        }
        total += members.len();
        let n = members.len() as f64;
        let (mx, my) = members.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
        let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
        for &(x, y) in &members {
            sxx += (x - mx) * (x - mx) / n;
            syy += (y - my) * (y - my) / n;
            sxy += (x - mx) * (y - my) / n;
        }
        // Eigenvalues of the 2x2 covariance; a pixel has variance 1/12 along any axis.
        let tr = sxx + syy;
        let det = sxx * syy - sxy * sxy;
        let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
        let (l1, l2) = (tr / 2.0 + disc + 1.0 / 12.0, (tr / 2.0 - disc).max(0.0) + 1.0 / 12.0);
        let (length, width) = (4.0 * l1.sqrt(), (4.0 * l2.sqrt()).max(1.0));
        if length >= min_len_px && length >= config.linear_min_aspect * width {
            linear += members.len();
        }
    }
    (total, linear)
}

/// A measured value as the tables print it: 0, 1 or 3 decimals by its size, `-` when absent.
fn value_cell(v: Option<f64>) -> String {
    match v {
        Some(x) if x.abs() >= 1000.0 => format!("{x:.0}"),
        Some(x) if x.abs() >= 10.0 => format!("{x:.1}"),
        Some(x) => format!("{x:.3}"),
        None => "-".to_string(),
    }
}

/// The report as an aligned text table: statistic, real, synthetic, ratio, and a mark on rows
/// outside the tolerance.
pub fn format_table(report: &RealismReport) -> String {
    let mut out = format!("{:<30} {:>10} {:>10} {:>7}\n", "statistic", "real", "synth", "ratio");
    for row in &report.rows {
        let mark = match row.within {
            Some(true) => "",
            Some(false) => "  outside x1.5",
            None => "  n/a",
        };
        out.push_str(&format!(
            "{:<30} {:>10} {:>10} {:>7}{mark}\n",
            row.name,
            value_cell(row.real),
            value_cell(row.synth),
            row.ratio.map_or("-".to_string(), |q| format!("{q:.2}"))
        ));
    }
    let within = report.rows.iter().filter(|r| r.within == Some(true)).count();
    out.push_str(&format!(
        "{within} of {} statistics within x{}; real: {} sequences, {} radar frames, {} Lidar scans, {} boxes; synth: {} \
         sequences, {} radar frames, {} Lidar scans, {} boxes\n",
        report.rows.len(),
        report.tolerance,
        report.real.sequences.len(),
        report.real.radar_frames,
        report.real.lidar_scans,
        report.real.boxes,
        report.synth.sequences.len(),
        report.synth.radar_frames,
        report.synth.lidar_scans,
        report.synth.boxes,
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 1152;

    fn check_linear(pixels: &[(usize, usize)], expected_linear: usize) {
        let mut mask = vec![false; W * W];
        for &(c, r) in pixels {
            mask[r * W + c] = true;
        }
        let (total, linear) = linear_components(&mask, W, W, &RealismConfig::default());
        assert_eq!((total, linear), (pixels.len(), expected_linear), "pixels {}", pixels.len());
    }

    #[test]
    fn a_wall_line_is_linear_and_a_car_blob_is_not() {
        // 80 px = 13.9 m long, 2 px wide: a facade line.
        let line: Vec<_> = (0..80).flat_map(|c| [(100 + c, 200), (100 + c, 201)]).collect();
        check_linear(&line, line.len());
        // A diagonal line is as linear (PCA, not bounding box).
        let diag: Vec<_> = (0..80).map(|k| (300 + k, 300 + k)).collect();
        check_linear(&diag, diag.len());
        // A 15 x 30 px car blob (2.6 x 5.2 m): too short and too wide.
        let blob: Vec<_> = (0..15).flat_map(|c| (0..30).map(move |r| (500 + c, 500 + r))).collect();
        check_linear(&blob, 0);
        // A 30 px line (5.2 m): long and thin but shorter than 8 m.
        let short: Vec<_> = (0..30).map(|c| (700 + c, 700)).collect();
        check_linear(&short, 0);
        // Both at once: only the line counts.
        let both: Vec<_> = line.iter().chain(&blob).copied().collect();
        check_linear(&both, line.len());
    }

    #[test]
    fn histogram_quantiles() {
        let mut hist = vec![0u64; 256];
        hist[10] = 50;
        hist[20] = 40;
        hist[200] = 10;
        assert_eq!(quantile_hist(&hist, 0.5), 10.0);
        assert_eq!(quantile_hist(&hist, 0.9), 20.0);
        assert_eq!(quantile_hist(&hist, 0.95), 200.0);
    }

    #[test]
    fn spaced_covers_the_ends() {
        assert_eq!(spaced(3, 12), vec![0, 1, 2]);
        assert_eq!(spaced(40, 3), vec![0, 20, 39]);
        assert_eq!(spaced(40, 12).len(), 12);
    }

    /// `n` independent greys uniform over 20..=60 from an LCG seeded with `seed`.
    fn lcg_greys(seed: u64, n: usize) -> Vec<f64> {
        let mut state = seed;
        (0..n)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                20.0 + ((state >> 33) % 41) as f64
            })
            .collect()
    }

    #[test]
    fn polar_speckle_correlations_of_a_built_image() {
        // g(r, c) = (u(r, c) + u(r + 1, c)) / 2 over independent u: neighbouring range bins share
        // half their terms (correlation 1/2), neighbouring azimuths nothing (0).
        let (w, h) = (radiate_io::radar::POLAR_AZIMUTHS as usize, radiate_io::radar::POLAR_RANGE_BINS as usize);
        let u = lcg_greys(7, w * (h + 1));
        let img: Vec<u8> = (0..h)
            .flat_map(|r| (0..w).map(move |c| (r, c)))
            .map(|(r, c)| ((u[r * w + c] + u[(r + 1) * w + c]) / 2.0) as u8)
            .collect();
        let mut acc = Accumulator::new();
        acc.polar(&img, &RealismConfig::default());
        let (range, azimuth) = (acc.corr[0].correlation(), acc.corr[1].correlation());
        assert!((range - 0.5).abs() < 0.05, "range correlation {range}");
        assert!(azimuth.abs() < 0.05, "azimuth correlation {azimuth}");
        let azimuth_2 = acc.corr[2].correlation();
        assert!(azimuth_2.abs() < 0.05, "azimuth correlation at lag 2 {azimuth_2}");
        // Bright cells are left out; an image of the wrong size is not measured.
        let mut acc = Accumulator::new();
        acc.polar(&vec![200u8; w * h], &RealismConfig::default());
        assert_eq!(acc.corr[0].n, 0.0);
        acc.polar(&[10u8; 16], &RealismConfig::default());
        assert_eq!(acc.polar_frames, 1);
    }

    #[test]
    fn cartesian_correlations_of_a_built_image() {
        // g(row, col) = (u(row, col) + u(row, col + 1)) / 2 over independent u: neighbouring
        // pixels of a row share half their terms (correlation 1/2), those of a column nothing.
        // Left and right of the sensor a row is the line of sight; ahead and behind it runs
        // across it. Equal numbers of pairs from both kinds of sector pool to 1/4 along the
        // line of sight, and two pixels apart nothing is shared either way.
        let (w, h) = (600, 600);
        let u = lcg_greys(11, (w + 1) * h);
        let img: Vec<u8> = (0..h)
            .flat_map(|r| (0..w).map(move |c| (r, c)))
            .map(|(r, c)| ((u[r * (w + 1) + c] + u[r * (w + 1) + c + 1]) / 2.0) as u8)
            .collect();
        let mut acc = Accumulator::new();
        acc.cartesian_correlations(&img, w, h, &RealismConfig::default());
        let (along, across) = (acc.cart_corr[0].correlation(), acc.cart_corr[1].correlation());
        assert!((along - 0.25).abs() < 0.04, "along the line of sight {along}");
        assert!(across.abs() < 0.04, "across it {across}");
        // Only the 15-45 m annulus's axis sectors are paired, and bright pixels are left out.
        let pairs = acc.cart_corr[0].n;
        let annulus = std::f64::consts::PI * ((45.0f64 / PX_M).powi(2) - (15.0f64 / PX_M).powi(2));
        let share = pairs / annulus;
        assert!((share - 160.0 / 360.0).abs() < 0.02, "share of the annulus paired {share}");
        let mut acc = Accumulator::new();
        acc.cartesian_correlations(&vec![200u8; w * h], w, h, &RealismConfig::default());
        assert_eq!(acc.cart_corr[0].n, 0.0);
    }

    #[test]
    fn point_response_of_built_peaks() {
        // Crosses on a flat background of 20: a peak of 200 falling along the azimuth to 150 at
        // 3 columns and 60 at 8, along the range to 170 at 3 bins and 30 at 8; one wraps around
        // azimuth 0.
        let (w, h) = (radiate_io::radar::POLAR_AZIMUTHS as usize, radiate_io::radar::POLAR_RANGE_BINS as usize);
        let az = [200u8, 190, 170, 150, 130, 110, 90, 75, 60];
        let range = [200u8, 195, 185, 170, 140, 110, 80, 50, 30];
        let mut img = vec![20u8; w * h];
        let centres = [(60usize, 1usize), (100, 50), (200, 150), (300, 250), (400, 350), (480, 398)];
        for &(r, c) in &centres {
            for d in 0..9 {
                img[r * w + (c + d) % w] = az[d];
                img[r * w + (c + w - d) % w] = az[d];
                img[(r + d) * w + c] = range[d];
                img[(r - d) * w + c] = range[d];
            }
        }
        let mut acc = Accumulator::new();
        acc.polar(&img, &RealismConfig::default());
        assert!(acc.peak_drops.iter().all(|d| d.len() == centres.len()), "one peak per cross");
        let m = acc.finish(vec![]);
        assert_eq!(m.values["radar.peak_drop_azimuth_3"], 50.0);
        assert_eq!(m.values["radar.peak_drop_azimuth_8"], 140.0);
        assert_eq!(m.values["radar.peak_drop_range_3"], 30.0);
        assert_eq!(m.values["radar.peak_drop_range_8"], 170.0);
        // A flat frame has no peaks.
        let mut acc = Accumulator::new();
        acc.polar(&vec![20u8; w * h], &RealismConfig::default());
        assert!(acc.peak_drops.iter().all(Vec::is_empty));
    }

    #[test]
    fn range_tails_of_built_streaks() {
        // Peaks of 200 on a background of 20, each on a radial streak falling by 2 grey per bin
        // to 72 at 64 bins either side (strictly, so no streak cell is a local maximum; a few
        // cells per range bin, so every bin's median stays 20): the tails read 168, 136 and 72
        // minus 20 at 16, 32 and 64 bins. Without the streaks they read 0.
        let (w, h) = (radiate_io::radar::POLAR_AZIMUTHS as usize, radiate_io::radar::POLAR_RANGE_BINS as usize);
        let centres = [(100usize, 10usize), (200, 120), (300, 250), (400, 390)];
        for streak in [true, false] {
            let mut img = vec![20u8; w * h];
            for &(r, c) in &centres {
                if streak {
                    for d in 1..=64 {
                        img[(r - d) * w + c] = (200 - 2 * d) as u8;
                        img[(r + d) * w + c] = (200 - 2 * d) as u8;
                    }
                }
                img[r * w + c] = 200;
            }
            let mut acc = Accumulator::new();
            acc.polar(&img, &RealismConfig::default());
            assert!(acc.range_tails.iter().all(|t| t.len() == centres.len()), "one tail per peak");
            let m = acc.finish(vec![]);
            let names = ["radar.range_tail_16", "radar.range_tail_32", "radar.range_tail_64"];
            for (name, want) in names.into_iter().zip([148.0, 116.0, 52.0]) {
                assert_eq!(m.values[name], if streak { want } else { 0.0 }, "{name}");
            }
        }
    }

    #[test]
    fn return_offset_measures_along_the_line_of_sight() {
        // A 10 x 20 px box 300 px straight ahead of the sensor (image up), lit only in its half
        // nearer the sensor: the centroid sits 5 px towards the sensor, half of the 10 px half
        // length. The same box turned across the line of sight and lit in its left half has its
        // centroid off to the side, not along the line of sight.
        let lit = |rows: std::ops::Range<usize>, cols: std::ops::Range<usize>| {
            let mut img = vec![20u8; W * W];
            for r in rows {
                for c in cols.clone() {
                    img[r * W + c] = 120;
                }
            }
            img
        };
        let run = |img: &[u8], bbox: radiate_io::RadarBox| {
            let objects = [Object { track_id: 1, class: radiate_io::Class::Car, bbox }];
            let mut acc = Accumulator::new();
            acc.radar(img, W, W, &objects, &RealismConfig::default());
            acc.finish(vec![]).values["radar.object_return_offset"]
        };
        let ahead = radiate_io::RadarBox { cx: 576.0, cy: 276.0, w: 10.0, h: 20.0, angle: 0.0 };
        let near_half = run(&lit(276..286, 571..581), ahead);
        assert!((near_half + 0.5).abs() < 1e-9, "{near_half}");
        let far_half = run(&lit(266..276, 571..581), ahead);
        assert!((far_half - 0.5).abs() < 1e-9, "{far_half}");
        let across = radiate_io::RadarBox { cx: 576.0, cy: 276.0, w: 10.0, h: 20.0, angle: 90.0 };
        let lengthwise = run(&lit(271..281, 566..576), across);
        assert!(lengthwise.abs() < 1e-6, "{lengthwise}");
    }

    #[test]
    fn radar_statistics_of_a_built_image() {
        // Background 20 everywhere, a 100 x 2 px bright line (grey 150) at 30 m, and one
        // annotated 10 x 20 px box of grey 120 at 60 m with its surround at the background.
        let mut img = vec![20u8; W * W];
        for c in 600..700 {
            img[(576 - 173) * W + c] = 150;
            img[(576 - 172) * W + c] = 150;
        }
        for r in 200..220 {
            for c in 300..310 {
                img[r * W + c] = 120;
            }
        }
        let bbox = radiate_io::RadarBox { cx: 305.0, cy: 210.0, w: 10.0, h: 20.0, angle: 0.0 };
        let objects = [Object { track_id: 1, class: radiate_io::Class::Car, bbox }];
        let mut acc = Accumulator::new();
        acc.radar(&img, W, W, &objects, &RealismConfig::default());
        let m = acc.finish(vec![]);
        let v = |k: &str| m.values[k];
        assert_eq!(v("radar.grey_p50"), 20.0);
        assert_eq!(v("radar.speckle_std"), 0.0);
        assert_eq!(v("radar.objects_per_frame"), 1.0);
        assert_eq!(v("radar.object_peak"), 120.0);
        assert!((v("radar.object_contrast") - 6.0).abs() < 1e-9, "{}", v("radar.object_contrast"));
        // One box: its own ratio is the pooled one.
        assert!((v("radar.object_contrast_p50") - 6.0).abs() < 1e-9, "{}", v("radar.object_contrast_p50"));
        assert_eq!(v("radar.object_surround"), 20.0);
        assert_eq!(v("radar.object_context"), 20.0);
        // A uniformly bright box returns from its centre.
        assert!(v("radar.object_return_offset").abs() < 1e-9, "{}", v("radar.object_return_offset"));
        // Bright: the line (200 px) and the box (200 px); only the line is linear.
        let disc = m.values["radar.bright_fraction"];
        assert!(disc > 0.0);
        assert!((v("radar.linear_fraction") - 0.5).abs() < 1e-9);
        // Per band: the line lies at 30-37 m, the box at 77-81 m.
        let band_pixels = |lo: f64, hi: f64| {
            let mut n = 0usize;
            for row in 0..W {
                for col in 0..W {
                    let r = (col as f64 + 0.5 - 576.0).hypot(row as f64 + 0.5 - 576.0);
                    n += usize::from(r < DISC_PX && (lo..hi).contains(&(r * PX_M)));
                }
            }
            n as f64
        };
        assert_eq!(v("radar.bright_5_20m"), 0.0);
        assert_eq!(v("radar.bright_40_70m"), 0.0);
        assert!((v("radar.bright_20_40m") - 200.0 / band_pixels(20.0, 40.0)).abs() < 1e-12);
        assert!((v("radar.bright_70_100m") - 200.0 / band_pixels(70.0, 100.0)).abs() < 1e-12);
        assert!(!m.values.contains_key("lidar.points_per_scan"), "no scan, no Lidar statistic");
    }

    #[test]
    fn lidar_statistics_of_built_points() {
        let p = |x: f32, y: f32, z: f32, i: f32, ring: u8| LidarPoint { x, y, z, intensity: i, ring };
        let mut acc = Accumulator { radar_frames: 1, ..Accumulator::new() };
        // The last point is the ego's own return (1.1 m from the Lidar): not counted.
        acc.lidar(&[
            p(3.0, 4.0, 0.0, 10.0, 0),
            p(0.0, 10.0, 0.0, 30.0, 5),
            p(0.0, 20.0, 0.0, 20.0, 5),
            p(-0.8, -0.8, 0.0, 200.0, 9),
        ]);
        let m = acc.finish(vec![]);
        assert_eq!(m.values["lidar.points_per_scan"], 3.0);
        assert_eq!(m.values["lidar.rings_per_scan"], 2.0);
        assert_eq!(m.values["lidar.range_p50_m"], 10.0);
        assert_eq!(m.values["lidar.intensity_mean"], 20.0);
        assert_eq!(m.values["lidar.elevation_std_deg"], 0.0);
    }

    #[test]
    fn compare_takes_ratios_and_flags_gaps() {
        let m = |x: f64| Measurement {
            sequences: vec![],
            kinds: vec![],
            radar_frames: 1,
            lidar_scans: 0,
            boxes: 0,
            values: [("radar.grey_mean".to_string(), x)].into_iter().collect(),
        };
        let report = compare(m(20.0), m(40.0), &RealismConfig::default());
        let row = &report.rows[0];
        assert_eq!((row.ratio, row.within), (Some(2.0), Some(false)));
        assert_eq!(report.rows[1].ratio, None, "absent on both sides");
        let same = compare(m(20.0), m(25.0), &RealismConfig::default());
        assert_eq!(same.rows[0].within, Some(true));
    }
}
