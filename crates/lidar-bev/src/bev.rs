//! Rasterising a point cloud into a three-channel bird's-eye-view image on the radar grid.
//!
//! Channels (the paper's: occupancy, maximum height, maximum intensity), each a `u8` plane,
//! stored channel-planar `(3, H, W)`:
//!
//! | plane | value of an occupied cell | empty cell |
//! |---|---|---|
//! | 0 occupancy | 255 | 0 |
//! | 1 height | `round(255 * clamp((z_max - height_min_m) / height_range_m, 0, 1))` | 0 |
//! | 2 intensity | `clamp(round(i_max), 0, 255)` | 0 |
//!
//! `z_max` and `i_max` are the maxima over the points kept in the cell (the two maxima may come
//! from different points). Both encodings are monotone, so the maximum of the encoded values
//! equals the encoding of the maximum, which is what lets [`rasterise`] quantise per point. With
//! ground removal on (the default) only points with `z > -ground_thresh_m` are kept, so a cell
//! whose every point lies at or below the threshold is *empty* (all three planes 0). With ground
//! removal off, such a cell is occupied (255) with height 0: height 0 alone never says "empty",
//! read the occupancy plane for that.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::Point;
use crate::extrinsic::{Extrinsic, apply_matrix};

/// Radar range resolution, metres per Cartesian pixel: 100 m over 576 range bins
/// (Navtech CTS350-X; RADIATE SDK `lidar_bev_image`, `cell_res = 100 / (res / 2)`).
pub const RADAR_CELL_M: f64 = 100.0 / 576.0;

/// Which grid the BEV is drawn on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BevGrid {
    /// The radar Cartesian grid, given by `width`, `height`, `cell_m`, `origin_col`,
    /// `origin_row` (default; the RADIATE SDK's `lidar_bev_image`, aligned pixel for pixel with
    /// the radar image).
    #[default]
    Aligned,
    /// The paper's text taken literally: 576 x 576 cells of 0.174 m (sensor at cell (288, 288)),
    /// then 2x nearest up-sampling to 1152 x 1152. It covers only +-50.1 m at 0.087 m per output
    /// pixel, so it does NOT line up with the radar image (docs/LIDAR_BEV.md). The `width`,
    /// `height`, `cell_m` and origin fields are ignored.
    Paper,
}

/// How to rasterise. Defaults: the RADIATE SDK (`config.yaml` `lidar_bev_image`: res 1152 x 1152,
/// `remove_ground: True`, `ground_thresh: 1.5`) and the encoding of docs/LIDAR_BEV.md.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BevConfig {
    /// Grid variant (default: aligned with the radar image).
    pub grid: BevGrid,
    /// Image width, cells (SDK `lidar_bev_image.res[0]` = 1152).
    pub width: usize,
    /// Image height, cells (SDK `lidar_bev_image.res[1]` = 1152).
    pub height: usize,
    /// Cell size, metres (SDK `100 / (res / 2)` = 100/576 m, the radar's range bin).
    pub cell_m: f64,
    /// Column of the sensor: `col = floor(x / cell_m + origin_col)` (SDK: res / 2 = 576).
    pub origin_col: f64,
    /// Row of the sensor: `row = floor(origin_row - y / cell_m)` (SDK: res / 2 = 576).
    pub origin_row: f64,
    /// Drop ground points, keeping only `z > -ground_thresh_m` (SDK `remove_ground: True`).
    pub remove_ground: bool,
    /// Ground threshold, metres below the sensor (SDK `ground_thresh: 1.5`).
    pub ground_thresh_m: f32,
    /// Height mapped to 0 (-1.5 m: the ground threshold, so kept points start at 0).
    pub height_min_m: f32,
    /// Height span mapped to 0..255 (4 m: z from -1.5 to 2.5 m).
    pub height_range_m: f32,
    /// Lidar-to-radar transform applied before binning (identity: data-specs/radiate.md).
    pub extrinsic: Extrinsic,
    /// Drop the points within this horizontal distance of the Lidar (metres, in the Lidar's
    /// frame, before the extrinsic): the ego vehicle's own returns. RADIATE's HDL-32E sees the
    /// roof and the radar beside it: 5,700 of the ~23,600 points of every scan of the fog_6_0
    /// sample lie 0.25-1.75 m from it, none at 1.75-2.0 m (docs/LIDAR_BEV.md). Left in, they
    /// draw a vehicle-sized blob at the sensor in every real BEV. 1.8 m; 0 keeps every point
    /// (the SDK's `lidar_bev_image`). The nuScenes devkit removes its own car's points the
    /// same way (`LidarPointCloud.remove_close`, radius 1 m).
    pub ego_radius_m: f32,
}

impl Default for BevConfig {
    fn default() -> Self {
        Self {
            grid: BevGrid::Aligned,
            width: 1152,
            height: 1152,
            cell_m: RADAR_CELL_M,
            origin_col: 576.0,
            origin_row: 576.0,
            remove_ground: true,
            ground_thresh_m: 1.5,
            height_min_m: -1.5,
            height_range_m: 4.0,
            extrinsic: Extrinsic::Identity,
            ego_radius_m: EGO_RADIUS_M,
        }
    }
}

/// Default [`BevConfig::ego_radius_m`].
pub const EGO_RADIUS_M: f32 = 1.8;

/// A configuration the rasteriser cannot use.
#[derive(Debug, Error, PartialEq)]
pub enum BevError {
    /// A field out of its range.
    #[error("BEV config: {field} = {value} is invalid: {expected}")]
    InvalidConfig {
        /// The field's name as in the TOML file.
        field: &'static str,
        /// The value given.
        value: String,
        /// What is expected.
        expected: &'static str,
    },
}

/// Paper grid: cells per side (Munir et al., §IV-A: 576 x 576 cells).
const PAPER_CELLS: usize = 576;
/// Paper grid: cell size (Munir et al., §IV-A: 0.174 m cells).
const PAPER_CELL_M: f64 = 0.174;
/// Paper grid: up-sampling factor to the radar image size (Munir et al., §IV-A: up-sampled to the radar image).
const PAPER_UPSAMPLE: usize = 2;

impl BevConfig {
    /// The size of the image [`rasterise`] returns: `(width, height)`.
    pub fn output_size(&self) -> (usize, usize) {
        match self.grid {
            BevGrid::Aligned => (self.width, self.height),
            BevGrid::Paper => (PAPER_CELLS * PAPER_UPSAMPLE, PAPER_CELLS * PAPER_UPSAMPLE),
        }
    }

    /// Checks every field; `rasterise` never fails, but gives a useless image for a bad config.
    pub fn validate(&self) -> Result<(), BevError> {
        let bad = |field, value: String, expected| Err(BevError::InvalidConfig { field, value, expected });
        if self.width == 0 || self.width > 1 << 15 {
            return bad("width", self.width.to_string(), "1..=32768 cells");
        }
        if self.height == 0 || self.height > 1 << 15 {
            return bad("height", self.height.to_string(), "1..=32768 cells");
        }
        if !(self.cell_m.is_finite() && self.cell_m > 0.0) {
            return bad("cell_m", self.cell_m.to_string(), "a positive number of metres");
        }
        if !self.origin_col.is_finite() {
            return bad("origin_col", self.origin_col.to_string(), "a finite column");
        }
        if !self.origin_row.is_finite() {
            return bad("origin_row", self.origin_row.to_string(), "a finite row");
        }
        if !self.ground_thresh_m.is_finite() {
            return bad("ground_thresh_m", self.ground_thresh_m.to_string(), "a finite number of metres");
        }
        if !self.height_min_m.is_finite() {
            return bad("height_min_m", self.height_min_m.to_string(), "a finite number of metres");
        }
        if !(self.ego_radius_m.is_finite() && self.ego_radius_m >= 0.0) {
            return bad("ego_radius_m", self.ego_radius_m.to_string(), "a non-negative number of metres");
        }
        if !(self.height_range_m.is_finite() && self.height_range_m > 0.0) {
            return bad("height_range_m", self.height_range_m.to_string(), "a positive number of metres");
        }
        Ok(())
    }

    /// The same extent on a grid `factor` times coarser: width and height divided by `factor`,
    /// `cell_m` multiplied by it, the origin divided by it. Cell `(r, c)` of the result covers
    /// exactly the `factor x factor` block of cells starting at `(r * factor, c * factor)` of
    /// `self`, so a radar image down-sampled by area averaging stays aligned with it.
    pub fn coarsened(&self, factor: usize) -> Result<Self, BevError> {
        if factor == 0 || self.width % factor != 0 || self.height % factor != 0 {
            return Err(BevError::InvalidConfig {
                field: "downsample",
                value: factor.to_string(),
                expected: "a positive divisor of the BEV width and height",
            });
        }
        if factor != 1 && self.grid == BevGrid::Paper {
            return Err(BevError::InvalidConfig {
                field: "downsample",
                value: factor.to_string(),
                expected: "1 with grid = \"paper\" (the paper grid has a fixed size)",
            });
        }
        let f = factor as f64;
        Ok(Self {
            width: self.width / factor,
            height: self.height / factor,
            cell_m: self.cell_m * f,
            origin_col: self.origin_col / f,
            origin_row: self.origin_row / f,
            ..self.clone()
        })
    }

    /// The window `width x height` starting at cell `(col0, row0)` of this (aligned) grid, as its
    /// own grid: a rasterisation of it equals the same window cut from a full rasterisation.
    pub fn cropped(&self, col0: usize, row0: usize, width: usize, height: usize) -> Result<Self, BevError> {
        if self.grid == BevGrid::Paper {
            return Err(BevError::InvalidConfig {
                field: "crop",
                value: format!("{width}x{height}+{col0}+{row0}"),
                expected: "no crop with grid = \"paper\"; crop the output image instead",
            });
        }
        if width == 0 || height == 0 || col0 + width > self.width || row0 + height > self.height {
            return Err(BevError::InvalidConfig {
                field: "crop",
                value: format!("{width}x{height}+{col0}+{row0}"),
                expected: "a non-empty window inside the grid",
            });
        }
        Ok(Self {
            width,
            height,
            origin_col: self.origin_col - col0 as f64,
            origin_row: self.origin_row - row0 as f64,
            ..self.clone()
        })
    }

    /// The grid the points are binned on, and the up-sampling applied afterwards.
    fn raster(&self) -> Raster {
        match self.grid {
            BevGrid::Aligned => Raster {
                width: self.width,
                height: self.height,
                cell_m: self.cell_m,
                origin_col: self.origin_col,
                origin_row: self.origin_row,
                upsample: 1,
            },
            BevGrid::Paper => Raster {
                width: PAPER_CELLS,
                height: PAPER_CELLS,
                cell_m: PAPER_CELL_M,
                origin_col: (PAPER_CELLS / 2) as f64,
                origin_row: (PAPER_CELLS / 2) as f64,
                upsample: PAPER_UPSAMPLE,
            },
        }
    }
}

/// A BEV image: `data` is channel-planar `(3, height, width)` u8 = occupancy, height, intensity.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Bev {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `3 * height * width` bytes: plane 0 occupancy, 1 height, 2 intensity; row-major planes.
    pub data: Vec<u8>,
}

impl Bev {
    /// Plane `c` (0 occupancy, 1 height, 2 intensity), `height * width` bytes.
    pub fn plane(&self, c: usize) -> &[u8] {
        let n = self.width * self.height;
        &self.data[c * n..(c + 1) * n]
    }

    /// Occupancy plane (255 occupied, 0 empty).
    pub fn occupancy(&self) -> &[u8] {
        self.plane(0)
    }

    /// Height plane (encoded maximum height).
    pub fn max_height(&self) -> &[u8] {
        self.plane(1)
    }

    /// Intensity plane (maximum intensity, 0..255).
    pub fn max_intensity(&self) -> &[u8] {
        self.plane(2)
    }

    /// The three channels of cell `(row, col)`: `[occupancy, height, intensity]`.
    pub fn cell(&self, row: usize, col: usize) -> [u8; 3] {
        let i = row * self.width + col;
        let n = self.width * self.height;
        [self.data[i], self.data[n + i], self.data[2 * n + i]]
    }

    /// Interleaved RGB (R occupancy, G height, B intensity), `height * width * 3` bytes, for PNG.
    pub fn to_rgb(&self) -> Vec<u8> {
        let n = self.width * self.height;
        let mut rgb = vec![0u8; 3 * n];
        for (i, px) in rgb.chunks_exact_mut(3).enumerate() {
            px[0] = self.data[i];
            px[1] = self.data[n + i];
            px[2] = self.data[2 * n + i];
        }
        rgb
    }
}

/// Rasterises `points` with `cfg` (see the module docs for the encoding). Points outside the
/// grid, with a non-finite coordinate, or (with ground removal) at `z <= -ground_thresh_m` are
/// dropped.
pub fn rasterise(points: &[Point], cfg: &BevConfig) -> Bev {
    let (width, height) = cfg.output_size();
    let mut data = vec![0u8; 3 * width * height];
    rasterise_into(points, cfg, &mut data);
    Bev { width, height, data }
}

/// [`rasterise`] into a caller's buffer of `3 * H * W` bytes (`(H, W)` = `cfg.output_size()`),
/// overwriting all of it. Used to write straight into a prepared-dataset record.
pub fn rasterise_into(points: &[Point], cfg: &BevConfig, out: &mut [u8]) {
    let (width, height) = cfg.output_size();
    assert_eq!(
        out.len(),
        3 * width * height,
        "rasterise_into: buffer of {} bytes, expected 3 x {height} x {width}",
        out.len()
    );
    let raster = cfg.raster();
    if raster.upsample == 1 {
        out.fill(0);
        bin_points(points, cfg, &raster, out);
        return;
    }
    let mut small = vec![0u8; 3 * raster.width * raster.height];
    bin_points(points, cfg, &raster, &mut small);
    let f = raster.upsample;
    for c in 0..3 {
        let src = &small[c * raster.width * raster.height..(c + 1) * raster.width * raster.height];
        let dst = &mut out[c * width * height..(c + 1) * width * height];
        for (row, dst_row) in dst.chunks_exact_mut(width).enumerate() {
            let src_row = &src[(row / f) * raster.width..(row / f + 1) * raster.width];
            for (col, px) in dst_row.iter_mut().enumerate() {
                *px = src_row[col / f];
            }
        }
    }
}

/// The straightforward path, kept to check and benchmark [`rasterise`] against: per-cell `f32`
/// accumulators (max z, max intensity, count), then one quantisation pass over every cell, as a
/// numpy implementation does. Same output as [`rasterise`].
pub fn rasterise_reference(points: &[Point], cfg: &BevConfig) -> Bev {
    let raster = cfg.raster();
    let n_cells = raster.width * raster.height;
    let mut z_max = vec![f32::NEG_INFINITY; n_cells];
    let mut i_max = vec![f32::NEG_INFINITY; n_cells];
    let mut count = vec![0u32; n_cells];
    let matrix = cfg.extrinsic.matrix();
    for p in points {
        if is_ego(p, cfg) {
            continue;
        }
        let p = match &matrix {
            Some(m) => apply_matrix(m, *p),
            None => *p,
        };
        if !p.z.is_finite() || (cfg.remove_ground && p.z <= -cfg.ground_thresh_m) {
            continue;
        }
        let Some(idx) = raster.cell_index(p.x, p.y) else {
            continue;
        };
        count[idx] += 1;
        z_max[idx] = z_max[idx].max(p.z);
        i_max[idx] = i_max[idx].max(p.intensity);
    }
    let mut small = vec![0u8; 3 * n_cells];
    for idx in 0..n_cells {
        if count[idx] > 0 {
            small[idx] = 255;
            small[n_cells + idx] = encode_height(z_max[idx], cfg);
            small[2 * n_cells + idx] = encode_intensity(i_max[idx]);
        }
    }
    let (width, height) = cfg.output_size();
    if raster.upsample == 1 {
        return Bev { width, height, data: small };
    }
    let mut data = vec![0u8; 3 * width * height];
    for c in 0..3 {
        for row in 0..height {
            for col in 0..width {
                let src = (row / raster.upsample) * raster.width + col / raster.upsample;
                data[c * width * height + row * width + col] = small[c * n_cells + src];
            }
        }
    }
    Bev { width, height, data }
}

/// `round(255 * clamp((z - height_min_m) / height_range_m, 0, 1))`.
pub fn encode_height(z: f32, cfg: &BevConfig) -> u8 {
    (255.0 * ((z - cfg.height_min_m) / cfg.height_range_m).clamp(0.0, 1.0)).round() as u8
}

/// `clamp(round(i), 0, 255)` (NaN gives 0).
pub fn encode_intensity(i: f32) -> u8 {
    // `as u8` saturates: negatives and NaN give 0, values above 255 give 255.
    i.round() as u8
}

/// The binning grid after resolving the variant.
struct Raster {
    width: usize,
    height: usize,
    cell_m: f64,
    origin_col: f64,
    origin_row: f64,
    upsample: usize,
}

impl Raster {
    /// Row-major index of the cell holding `(x, y)`, `None` outside (or for NaN). The division
    /// is in f64, as numpy computes it, so points exactly on a cell boundary land as the SDK's do.
    #[inline]
    fn cell_index(&self, x: f32, y: f32) -> Option<usize> {
        let col = f64::from(x) / self.cell_m + self.origin_col;
        let row = self.origin_row - f64::from(y) / self.cell_m;
        // Written so NaN fails both tests; the casts below then floor non-negative values.
        if col >= 0.0 && col < self.width as f64 && row >= 0.0 && row < self.height as f64 {
            Some(row as usize * self.width + col as usize)
        } else {
            None
        }
    }
}

/// Whether `p` (Lidar frame) is one of the ego vehicle's own returns ([`BevConfig::ego_radius_m`]).
#[inline]
pub fn is_ego(p: &Point, cfg: &BevConfig) -> bool {
    p.x * p.x + p.y * p.y < cfg.ego_radius_m * cfg.ego_radius_m
}

/// The fast path: quantises each point and keeps per-cell maxima directly in the u8 planes
/// (valid because both encodings are monotone). `out` must be zeroed, `3 * H * W` of `raster`.
fn bin_points(points: &[Point], cfg: &BevConfig, raster: &Raster, out: &mut [u8]) {
    let n_cells = raster.width * raster.height;
    let (occupancy, rest) = out.split_at_mut(n_cells);
    let (heights, intensities) = rest.split_at_mut(n_cells);
    let z_floor = if cfg.remove_ground { -cfg.ground_thresh_m } else { f32::NEG_INFINITY };
    let matrix = cfg.extrinsic.matrix();
    for p in points {
        if is_ego(p, cfg) {
            continue;
        }
        let p = match &matrix {
            Some(m) => apply_matrix(m, *p),
            None => *p,
        };
        // Keeps finite z above the floor: NaN fails the comparison, +-inf is dropped explicitly.
        let keep = p.z > z_floor && p.z != f32::INFINITY;
        if !keep {
            continue;
        }
        let Some(idx) = raster.cell_index(p.x, p.y) else {
            continue;
        };
        occupancy[idx] = 255;
        let h = encode_height(p.z, cfg);
        if h > heights[idx] {
            heights[idx] = h;
        }
        let i = encode_intensity(p.intensity);
        if i > intensities[idx] {
            intensities[idx] = i;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small aligned grid with an exactly representable cell (0.5 m) so boundaries are exact:
    /// 8 x 8 cells, sensor at (4, 4), covering x, y in [-2, 2) m.
    fn small_cfg() -> BevConfig {
        BevConfig {
            width: 8,
            height: 8,
            cell_m: 0.5,
            origin_col: 4.0,
            origin_row: 4.0,
            ego_radius_m: 0.0,
            ..BevConfig::default()
        }
    }

    fn pt(x: f32, y: f32, z: f32, i: f32) -> Point {
        Point::new(x, y, z, i)
    }

    /// The cells that are occupied, as (row, col), sorted.
    fn occupied(bev: &Bev) -> Vec<(usize, usize)> {
        let mut cells = Vec::new();
        for row in 0..bev.height {
            for col in 0..bev.width {
                if bev.cell(row, col)[0] == 255 {
                    cells.push((row, col));
                }
            }
        }
        cells
    }

    fn check_cell(x: f32, y: f32, expected: Option<(usize, usize)>) {
        let bev = rasterise(&[pt(x, y, 0.0, 10.0)], &small_cfg());
        assert_eq!(occupied(&bev), expected.into_iter().collect::<Vec<_>>(), "point ({x}, {y})");
    }

    #[test]
    fn cell_boundaries_follow_floor() {
        // col = floor(x / 0.5 + 4), row = floor(4 - y / 0.5) (SDK formula).
        check_cell(0.0, 0.0, Some((4, 4))); // the sensor cell: x = 0 starts col 4; y = 0 starts row 4
        check_cell(0.5, 0.0, Some((4, 5))); // exactly one cell right: col 5
        check_cell(0.4999, 0.0, Some((4, 4)));
        check_cell(0.0, 0.5, Some((3, 4))); // y = +0.5 is row 4 - 1 = 3 exactly
        check_cell(0.0, 0.4999, Some((3, 4))); // row = floor(3.0002) = 3
        check_cell(0.0, 0.5001, Some((2, 4))); // row = floor(2.9998) = 2
    }

    #[test]
    fn negative_coordinates_floor_downwards() {
        check_cell(-0.0001, 0.0, Some((4, 3))); // floor(3.9998) = 3, not truncation to 4
        check_cell(-0.5, 0.0, Some((4, 3)));
        check_cell(-0.5001, 0.0, Some((4, 2)));
        check_cell(0.0, -0.0001, Some((4, 4))); // row = floor(4.0002) = 4
        check_cell(0.0, -0.5, Some((5, 4)));
        check_cell(-2.0, -1.9999, Some((7, 0))); // the bottom-left corner cell
    }

    #[test]
    fn points_outside_the_grid_are_dropped() {
        check_cell(2.0, 0.0, None); // col 8 = width
        check_cell(-2.0001, 0.0, None); // col -0.0002
        check_cell(0.0, 2.0001, None); // row -0.0002
        check_cell(0.0, -2.0, None); // row 8
        check_cell(f32::NAN, 0.0, None);
        check_cell(0.0, f32::INFINITY, None);
        check_cell(1e30, 0.0, None);
    }

    #[test]
    fn ground_removal_keeps_strictly_above_threshold() {
        let cfg = small_cfg();
        let bev = rasterise(&[pt(0.0, 0.0, -1.5, 9.0), pt(1.0, 0.0, -1.4999, 9.0), pt(-1.0, 0.0, -3.0, 9.0)], &cfg);
        assert_eq!(occupied(&bev), vec![(4, 6)]); // only z = -1.4999 survives
        let no_ground = BevConfig { remove_ground: false, ..small_cfg() };
        let bev = rasterise(&[pt(0.0, 0.0, -1.5, 9.0), pt(-1.0, 0.0, -3.0, 9.0)], &no_ground);
        // Kept without ground removal; heights below height_min clamp to 0 (occupied, height 0).
        assert_eq!(bev.cell(4, 4), [255, 0, 9]);
        assert_eq!(bev.cell(4, 2), [255, 0, 9]);
        let custom = BevConfig { ground_thresh_m: 1.0, ..small_cfg() };
        assert_eq!(occupied(&rasterise(&[pt(0.0, 0.0, -1.2, 1.0)], &custom)), vec![]);
    }

    #[test]
    fn height_encoding_known_answers() {
        let cfg = BevConfig::default();
        // round(255 * clamp((z + 1.5) / 4, 0, 1)), the formula, by hand:
        for (z, expected) in [(-1.5, 0u8), (-1.0, 32), (0.0, 96), (0.5, 128), (2.5, 255), (3.0, 255), (-2.0, 0)] {
            // 0.5/4*255 = 31.875 -> 32; 1.5/4*255 = 95.625 -> 96; 2/4*255 = 127.5 -> 128
            assert_eq!(encode_height(z, &cfg), expected, "z = {z}");
        }
    }

    #[test]
    fn max_semantics_per_channel() {
        let cfg = small_cfg();
        // Three points in cell (4, 4): the highest and the brightest are different points.
        let points = [pt(0.1, 0.1, 0.5, 20.0), pt(0.2, 0.2, -1.0, 200.0), pt(0.3, 0.3, 0.0, 50.0)];
        let bev = rasterise(&points, &cfg);
        assert_eq!(bev.cell(3, 4), [255, 128, 200]); // y = 0.1..0.3 is row floor(3.8..3.4) = 3
        assert_eq!(occupied(&bev), vec![(3, 4)]);
        // Order does not matter.
        let mut reversed = points;
        reversed.reverse();
        assert_eq!(rasterise(&reversed, &cfg), bev);
    }

    #[test]
    fn intensity_clamps_to_255_and_rounds() {
        let cfg = small_cfg();
        let bev = rasterise(&[pt(0.0, 0.0, 0.0, 300.0), pt(1.0, 0.0, 0.0, -5.0), pt(-1.0, 0.0, 0.0, 7.5)], &cfg);
        assert_eq!(bev.cell(4, 4)[2], 255);
        assert_eq!(bev.cell(4, 6), [255, 96, 0]); // negative intensity -> 0, still occupied
        assert_eq!(bev.cell(4, 2)[2], 8); // 7.5 rounds half away from zero
    }

    #[test]
    fn empty_cells_are_all_zero() {
        let bev = rasterise(&[], &BevConfig::default());
        assert_eq!((bev.width, bev.height, bev.data.len()), (1152, 1152, 3 * 1152 * 1152));
        assert!(bev.data.iter().all(|&v| v == 0));
    }

    #[test]
    fn default_grid_is_the_radar_grid() {
        // A point 10 radar pixels right and 20 forward lands at col 586, row 556
        // (x_m = (col - 576) * 0.173611, y_m = (576 - row) * 0.173611; data-specs/radiate.md), centred.
        let cell = RADAR_CELL_M as f32;
        let bev = rasterise(&[pt(10.5 * cell, 19.5 * cell, 0.0, 1.0)], &BevConfig::default());
        assert_eq!(occupied(&bev), vec![(556, 586)]);
        // +-100 m is the half extent: 99.9 m forward is row 0, -99.9 m is row 1151.
        let bev = rasterise(&[pt(0.0, 99.9, 0.0, 1.0), pt(0.0, -99.9, 0.0, 1.0)], &BevConfig::default());
        assert_eq!(occupied(&bev), vec![(0, 576), (1151, 576)]);
    }

    #[test]
    fn fast_path_equals_reference_path() {
        // Deterministic pseudo-random cloud (LCG) covering the grid, ground and out-of-range points.
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 33) as f32) / (1u64 << 31) as f32
        };
        let points: Vec<Point> = (0..20000)
            .map(|_| pt(next() * 240.0 - 120.0, next() * 240.0 - 120.0, next() * 6.0 - 3.0, next() * 300.0))
            .collect();
        for cfg in [
            BevConfig::default(),
            BevConfig { remove_ground: false, ..BevConfig::default() },
            BevConfig { grid: BevGrid::Paper, ..BevConfig::default() },
            BevConfig { extrinsic: Extrinsic::SdkLidarCalib, ..BevConfig::default() },
            BevConfig::default().coarsened(4).unwrap(),
        ] {
            assert_eq!(rasterise(&points, &cfg), rasterise_reference(&points, &cfg), "{cfg:?}");
        }
    }

    #[test]
    fn paper_grid_is_576_cells_upsampled() {
        let cfg = BevConfig { grid: BevGrid::Paper, ego_radius_m: 0.0, ..BevConfig::default() };
        // 1 m right, 1 m forward: paper cell col floor(1/0.174 + 288) = 293, row floor(288 - 5.747) = 282,
        // up-sampled 2x: output pixels rows 564..566, cols 586..588.
        let bev = rasterise(&[pt(1.0, 1.0, 0.0, 3.0)], &cfg);
        assert_eq!((bev.width, bev.height), (1152, 1152));
        assert_eq!(occupied(&bev), vec![(564, 586), (564, 587), (565, 586), (565, 587)]);
        // 60 m forward is outside the paper grid (+-50.1 m) but inside the radar grid.
        assert_eq!(occupied(&rasterise(&[pt(0.0, 60.0, 0.0, 3.0)], &cfg)), vec![]);
    }

    #[test]
    fn ego_returns_are_dropped_within_the_radius_in_the_lidar_frame() {
        let cfg = BevConfig { ego_radius_m: 1.5, ..small_cfg() };
        // 1.49 m and 1.06 m from the Lidar: the ego's own; 1.51 m: kept.
        let points = [pt(1.49, 0.0, 0.0, 10.0), pt(-0.75, 0.75, 0.5, 10.0), pt(0.0, 1.51, 0.0, 10.0)];
        assert_eq!(occupied(&rasterise(&points, &cfg)), vec![(0, 4)]);
        assert_eq!(rasterise_reference(&points, &cfg), rasterise(&points, &cfg));
        // The radius applies before the extrinsic: a point moved next to the sensor by it stays.
        let shifted = BevConfig {
            extrinsic: Extrinsic::Custom { translation_m: [-1.9, 0.0, 0.0], rotation_deg: [0.0; 3] },
            ..cfg.clone()
        };
        assert_eq!(occupied(&rasterise(&[pt(1.9, 0.0, 0.0, 10.0)], &shifted)), vec![(4, 4)]);
        // The SDK's BEV keeps every point; a negative radius is refused.
        let all = BevConfig { ego_radius_m: 0.0, ..cfg.clone() };
        assert_eq!(occupied(&rasterise(&points, &all)).len(), 3);
        assert!(BevConfig { ego_radius_m: -1.0, ..cfg }.validate().is_err());
        assert_eq!(BevConfig::default().ego_radius_m, 1.8);
    }

    #[test]
    fn coarsened_grid_equals_block_max_of_full_grid() {
        let full = small_cfg();
        let coarse = full.coarsened(2).unwrap();
        assert_eq!((coarse.width, coarse.cell_m, coarse.origin_col), (4, 1.0, 2.0));
        let points = [pt(0.1, 0.1, 0.5, 20.0), pt(0.7, -0.2, 1.0, 3.0), pt(-1.9, 1.9, -1.0, 90.0)];
        let a = rasterise(&points, &full);
        let b = rasterise(&points, &coarse);
        for row in 0..4 {
            for col in 0..4 {
                for c in 0..3 {
                    let block = (0..4).map(|k| a.cell(2 * row + k / 2, 2 * col + k % 2)[c]).max().unwrap();
                    assert_eq!(b.cell(row, col)[c], block, "cell ({row}, {col}) channel {c}");
                }
            }
        }
        assert!(full.coarsened(3).is_err());
    }

    #[test]
    fn cropped_grid_equals_window_of_full_grid() {
        let full = small_cfg();
        let crop = full.cropped(2, 3, 4, 5).unwrap();
        let points: Vec<Point> =
            (0..64).map(|k| pt((k % 8) as f32 * 0.5 - 1.75, (k / 8) as f32 * 0.5 - 1.75, 0.0, k as f32)).collect();
        let a = rasterise(&points, &full);
        let b = rasterise(&points, &crop);
        for row in 0..5 {
            for col in 0..4 {
                assert_eq!(b.cell(row, col), a.cell(row + 3, col + 2));
            }
        }
        assert!(full.cropped(6, 0, 4, 4).is_err());
    }

    #[test]
    fn validate_names_the_bad_field() {
        let err = BevConfig { cell_m: 0.0, ..BevConfig::default() }.validate().unwrap_err();
        assert!(err.to_string().contains("cell_m = 0"), "{err}");
        assert!(BevConfig::default().validate().is_ok());
    }

    #[test]
    fn config_reads_from_toml_with_defaults() {
        let cfg: BevConfig =
            toml::from_str("remove_ground = false\n[extrinsic]\nkind = \"sdk_lidar_calib\"\n").unwrap();
        assert_eq!(
            cfg,
            BevConfig { remove_ground: false, extrinsic: Extrinsic::SdkLidarCalib, ..BevConfig::default() }
        );
        let back: BevConfig = toml::from_str(&toml::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back, cfg);
        assert!(toml::from_str::<BevConfig>("cel_m = 1.0").is_err(), "unknown fields are rejected");
    }
}
