//! Rotated anchors as detectron2's `RotatedAnchorGenerator`, laid on one feature map.
//!
//! Cell anchors: for each size `s`, ratio `r`, angle `a` (angle innermost), `w = sqrt(s^2 / r)`,
//! `h = r w`, centred at 0. Grid: the cell anchors shifted to `(stride (x + offset), stride (y +
//! offset))` for every feature-map location, row-major over `(y, x)`, so anchor
//! `(y * W + x) * A + k` is cell anchor `k` at location `(y, x)`. This is the order of the RPN
//! head's outputs after `(B, A, H, W) -> (B, H, W, A)`.
//!
//! With `centres_per_side = n > 1` (radfuse's extension; detectron2 has one centre per
//! location) every location holds `n x n` copies of the cell anchors, centred at
//! `stride (x + offset + (j + 0.5) / n - 0.5)` for `j` in `0..n` along each axis: `A` counts them
//! all, sub-centre outermost (row-major over `(j_y, j_x)`), then the cell anchors' order.

use serde::{Deserialize, Serialize};

use coco_eval::obb::Obb;

/// Anchor shapes and placement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorConfig {
    /// Anchor sizes (square roots of the areas) in image pixels. RADIATE baseline:
    /// `MODEL.ANCHOR_GENERATOR.SIZES = [[8, 16, 32, 64, 128]]` (radiate_sdk
    /// vehicle_detection/train.py). With one inner list detectron2 broadcasts the same five sizes
    /// to every FPN level, so a single stride-16 map keeping all five is that configuration.
    #[serde(default = "default_sizes")]
    pub sizes: Vec<f32>,
    /// Height / width ratios (RADIATE baseline `ASPECT_RATIOS: [[0.5, 1.0, 2.0]]`).
    #[serde(default = "default_ratios")]
    pub aspect_ratios: Vec<f32>,
    /// Angles in degrees, counter-clockwise (RADIATE baseline `ANGLES: [[0, 30, 60, 90]]`).
    #[serde(default = "default_angles")]
    pub angles: Vec<f32>,
    /// Anchor centre offset in strides (detectron2 `ANCHOR_GENERATOR.OFFSET` = 0.0).
    #[serde(default)]
    pub offset: f32,
    /// Anchor centres per feature-map cell along each axis (`n x n` per location; 1 =
    /// detectron2). A stride-16 map puts a centre up to 8 px from a box's, which for RADIATE's
    /// ~15 x 30 px cars holds the best anchor's mean rotated IoU near 0.45; two per side halve
    /// that distance (measured coverage and training runs: docs/FUSION_ANALYSIS.md, section 5).
    #[serde(default = "default_centres_per_side")]
    pub centres_per_side: usize,
}

fn default_centres_per_side() -> usize {
    1
}

fn default_sizes() -> Vec<f32> {
    vec![8.0, 16.0, 32.0, 64.0, 128.0]
}
fn default_ratios() -> Vec<f32> {
    vec![0.5, 1.0, 2.0]
}
fn default_angles() -> Vec<f32> {
    vec![0.0, 30.0, 60.0, 90.0]
}

impl Default for AnchorConfig {
    fn default() -> Self {
        Self {
            sizes: default_sizes(),
            aspect_ratios: default_ratios(),
            angles: default_angles(),
            offset: 0.0,
            centres_per_side: default_centres_per_side(),
        }
    }
}

impl AnchorConfig {
    /// Anchors per location, `A = centres_per_side^2 x sizes x ratios x angles`.
    pub fn num_anchors(&self) -> usize {
        self.centres_per_side * self.centres_per_side * self.num_shapes()
    }

    /// Anchor shapes per centre, `sizes x ratios x angles`.
    pub fn num_shapes(&self) -> usize {
        self.sizes.len() * self.aspect_ratios.len() * self.angles.len()
    }

    /// The anchor centres of one location in strides from its nominal centre, row-major
    /// (`(0, 0)` alone when `centres_per_side` is 1).
    pub fn sub_centres(&self) -> Vec<(f32, f32)> {
        let n = self.centres_per_side;
        let at = |j: usize| (j as f32 + 0.5) / n as f32 - 0.5;
        (0..n).flat_map(|jy| (0..n).map(move |jx| (at(jx), at(jy)))).collect()
    }

    /// The cell anchor shapes centred at the origin, size outermost, angle innermost (one
    /// centre's; [`AnchorGrid`] repeats them at every sub-centre).
    pub fn cell_anchors(&self) -> Vec<Obb> {
        let mut out = Vec::with_capacity(self.num_shapes());
        for &size in &self.sizes {
            let area = size * size;
            for &ratio in &self.aspect_ratios {
                let w = (area / ratio).sqrt();
                let h = ratio * w;
                for &angle in &self.angles {
                    out.push(Obb::new(0.0, 0.0, w, h, angle));
                }
            }
        }
        out
    }

    /// Checks that the lists are non-empty and the values positive and finite.
    pub fn validate(&self) -> Result<(), String> {
        if self.num_shapes() == 0 {
            return Err("anchors: sizes, aspect_ratios and angles must all be non-empty".into());
        }
        if !(1..=4).contains(&self.centres_per_side) {
            return Err(format!("anchors: centres_per_side must be 1 to 4, found {}", self.centres_per_side));
        }
        if self.sizes.iter().chain(&self.aspect_ratios).any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(format!(
                "anchors: sizes {:?} and aspect_ratios {:?} must be positive",
                self.sizes, self.aspect_ratios
            ));
        }
        if self.angles.iter().any(|a| !a.is_finite()) || !self.offset.is_finite() {
            return Err("anchors: angles and offset must be finite".into());
        }
        Ok(())
    }
}

/// All anchors of one `(H, W)` feature map with the given stride.
#[derive(Clone, Debug)]
pub struct AnchorGrid {
    /// `H * W * A` anchors, index `(y * W + x) * A + k`.
    pub anchors: Vec<Obb>,
    /// Feature-map height `H`.
    pub height: usize,
    /// Feature-map width `W`.
    pub width: usize,
    /// Anchors per location `A`.
    pub per_location: usize,
    /// Feature stride in image pixels.
    pub stride: f32,
    /// Centre offset in strides.
    pub offset: f32,
    /// The largest distance from an anchor's centre to any point of its hull.
    reach: f32,
}

impl AnchorGrid {
    /// Lays `cfg`'s cell anchors on an `(height, width)` map of stride `stride`.
    pub fn new(cfg: &AnchorConfig, height: usize, width: usize, stride: f32) -> Self {
        let cell = cfg.cell_anchors();
        let subs = cfg.sub_centres();
        let per_location = cell.len() * subs.len();
        let mut anchors = Vec::with_capacity(height * width * per_location);
        for y in 0..height {
            for x in 0..width {
                for &(sx, sy) in &subs {
                    let cx = stride * (x as f32 + cfg.offset + sx);
                    let cy = stride * (y as f32 + cfg.offset + sy);
                    anchors.extend(cell.iter().map(|a| Obb::new(cx, cy, a.w, a.h, a.angle)));
                }
            }
        }
        // The farthest hull point from a location's nominal centre: a sub-centre's distance
        // plus the largest half-diagonal.
        let sub_reach = subs.iter().map(|&(sx, sy)| stride * sx.hypot(sy)).fold(0.0, f32::max);
        let reach = sub_reach + cell.iter().map(|a| 0.5 * (a.w * a.w + a.h * a.h).sqrt()).fold(0.0, f32::max);
        Self { anchors, height, width, per_location, stride, offset: cfg.offset, reach }
    }

    /// Indices of the anchors whose axis-aligned hull may meet the rectangle
    /// `[x0, y0, x1, y1]` (a superset: every anchor centred within reach of it).
    pub fn near(&self, hull: [f32; 4]) -> impl Iterator<Item = usize> + '_ {
        let margin = self.reach + 1.0;
        let to_range = |lo: f32, hi: f32, n: usize| -> (usize, usize) {
            let lo = ((lo - margin) / self.stride - self.offset).floor().max(0.0);
            let hi = ((hi + margin) / self.stride - self.offset).ceil();
            if !(lo.is_finite() && hi.is_finite()) || hi < 0.0 {
                return (0, 0);
            }
            ((lo as usize).min(n), ((hi as usize) + 1).min(n))
        };
        let (x_lo, x_hi) = to_range(hull[0], hull[2], self.width);
        let (y_lo, y_hi) = to_range(hull[1], hull[3], self.height);
        let a = self.per_location;
        (y_lo..y_hi).flat_map(move |y| {
            (x_lo..x_hi).flat_map(move |x| {
                let base = (y * self.width + x) * a;
                base..base + a
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_anchor_shapes_and_order() {
        let cfg = AnchorConfig::default();
        assert_eq!(cfg.num_anchors(), 60);
        let cell = cfg.cell_anchors();
        // First size 8, ratio 0.5: w = sqrt(64 / 0.5) = 11.3137, h = 5.6569; angles innermost.
        for (k, angle) in [0.0, 30.0, 60.0, 90.0].iter().enumerate() {
            assert!((cell[k].w - 11.313708).abs() < 1e-4 && (cell[k].h - 5.656854).abs() < 1e-4);
            assert_eq!(cell[k].angle, *angle);
        }
        // Index 4 = size 8, ratio 1: an 8x8 square.
        assert_eq!((cell[4].w, cell[4].h, cell[4].angle), (8.0, 8.0, 0.0));
        // Index 12 = size 16, ratio 0.5; the last one = size 128, ratio 2, angle 90.
        assert!((cell[12].w - 22.627417).abs() < 1e-4);
        let last = cell[59];
        assert!((last.w - 90.50967).abs() < 1e-3 && (last.h - 181.01934).abs() < 1e-3 && last.angle == 90.0);
        for a in &cell {
            assert!((a.w * a.h - cell_area(a, &cfg)).abs() < 1e-2);
        }
    }

    fn cell_area(a: &Obb, cfg: &AnchorConfig) -> f32 {
        // Each anchor's area is one of the sizes squared.
        *cfg.sizes
            .iter()
            .map(|s| s * s)
            .collect::<Vec<_>>()
            .iter()
            .min_by(|x, y| (*x - a.w * a.h).abs().total_cmp(&(*y - a.w * a.h).abs()))
            .unwrap()
    }

    #[test]
    fn grid_layout_row_major_with_stride_and_offset() {
        let cfg = AnchorConfig {
            sizes: vec![16.0],
            aspect_ratios: vec![1.0, 2.0],
            angles: vec![0.0],
            offset: 0.5,
            centres_per_side: 1,
        };
        let grid = AnchorGrid::new(&cfg, 2, 3, 16.0);
        assert_eq!(grid.anchors.len(), 2 * 3 * 2);
        // Anchor (y=1, x=2, k=1) at index (1*3 + 2)*2 + 1 = 11, centred at (16*2.5, 16*1.5).
        let a = grid.anchors[11];
        assert_eq!((a.cx, a.cy), (40.0, 24.0));
        assert!((a.h / a.w - 2.0).abs() < 1e-6);
        let zero = AnchorGrid::new(&AnchorConfig::default(), 4, 4, 16.0);
        assert_eq!((zero.anchors[0].cx, zero.anchors[0].cy), (0.0, 0.0));
        assert_eq!((zero.anchors[60].cx, zero.anchors[60].cy), (16.0, 0.0));
    }

    #[test]
    fn sub_centres_split_each_cell() {
        let cfg = AnchorConfig {
            sizes: vec![16.0],
            aspect_ratios: vec![1.0, 2.0],
            angles: vec![0.0],
            offset: 0.0,
            centres_per_side: 2,
        };
        assert_eq!(cfg.num_anchors(), 8);
        let grid = AnchorGrid::new(&cfg, 2, 3, 16.0);
        assert_eq!((grid.anchors.len(), grid.per_location), (2 * 3 * 8, 8));
        // Location (y=1, x=2): sub-centres (-4, -4), (+4, -4), (-4, +4), (+4, +4) px around
        // (32, 16), each with the two shapes.
        let base = (3 + 2) * 8;
        let centres: Vec<(f32, f32)> =
            (0..4).map(|j| (grid.anchors[base + 2 * j].cx, grid.anchors[base + 2 * j].cy)).collect();
        assert_eq!(centres, vec![(28.0, 12.0), (36.0, 12.0), (28.0, 20.0), (36.0, 20.0)]);
        assert!((grid.anchors[base + 1].h / grid.anchors[base + 1].w - 2.0).abs() < 1e-6);
        assert!(AnchorConfig { centres_per_side: 0, ..cfg.clone() }.validate().is_err());
        assert!(AnchorConfig { centres_per_side: 5, ..cfg }.validate().is_err());
    }

    #[test]
    fn near_is_a_superset_of_overlapping_anchors() {
        for centres_per_side in [1, 2, 3] {
            let cfg = AnchorConfig { centres_per_side, ..AnchorConfig::default() };
            let grid = AnchorGrid::new(&cfg, 40, 42, 16.0);
            let target = Obb::new(270.0, 290.0, 15.0, 33.0, 20.0);
            let th = target.hull();
            let near: std::collections::HashSet<usize> = grid.near(th).collect();
            for (i, a) in grid.anchors.iter().enumerate() {
                let h = a.hull();
                let overlap = h[0] < th[2] && th[0] < h[2] && h[1] < th[3] && th[1] < h[3];
                if overlap {
                    assert!(near.contains(&i), "anchor {i} {a:?} overlaps but is not near");
                }
            }
            assert!(near.len() < grid.anchors.len());
            assert_eq!(grid.near([1e6, 1e6, 1e6 + 1.0, 1e6 + 1.0]).count(), 0);
        }
    }
}
