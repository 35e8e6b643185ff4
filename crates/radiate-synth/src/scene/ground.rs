//! The ground raster around the ego's path: road, kerb, pavement and verge, with a texture.

use super::*;

/// Ground surface kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Ground {
    Road,
    Kerb,
    Pavement,
    Verge,
}

/// A raster of the ground around the ego's path: signed distance to the nearest kerb (negative
/// on a carriageway) and a texture factor for vegetation and surface roughness.
#[derive(Debug, Clone)]
pub(crate) struct GroundMap {
    pub(crate) x0: f64,
    pub(crate) y0: f64,
    pub(crate) nx: usize,
    pub(crate) ny: usize,
    pub(crate) edge: Vec<f32>,
    pub(crate) tex: Vec<f32>,
    /// Pavement width beyond the kerb (m).
    pub sidewalk: f64,
    /// [`grain_cell`] of every world-aligned 0.5 m cell that overlaps the raster: the radar asks
    /// for it at every range bin of every sub-ray (its `ln` was 6% of `radfuse synth`).
    grain: Vec<f64>,
    /// World cell indices (`floor(2 x)`, `floor(2 y)`) of `grain[0]`, and its columns and rows.
    grain_i0: i64,
    grain_j0: i64,
    grain_ni: usize,
    grain_nj: usize,
}

/// Cell size of the [`GroundMap`] (m).
pub(crate) const GROUND_CELL: f64 = 0.5;

impl GroundMap {
    /// The cell index of a world point, if inside.
    #[inline]
    pub(crate) fn index(&self, p: [f64; 2]) -> Option<usize> {
        let cx = (p[0] - self.x0) / GROUND_CELL;
        let cy = (p[1] - self.y0) / GROUND_CELL;
        if cx < 0.0 || cy < 0.0 {
            return None;
        }
        let (ix, iy) = (cx as usize, cy as usize);
        (ix < self.nx && iy < self.ny).then_some(iy * self.nx + ix)
    }

    /// Lower-left and upper-right corners of the raster (m).
    pub(crate) fn extent(&self) -> ([f64; 2], [f64; 2]) {
        let hi = [self.x0 + self.nx as f64 * GROUND_CELL, self.y0 + self.ny as f64 * GROUND_CELL];
        ([self.x0, self.y0], hi)
    }

    /// Whether a point is inside the raster.
    pub(crate) fn contains(&self, p: [f64; 2]) -> bool {
        self.index(p).is_some()
    }

    /// Signed distance to the nearest kerb (m; negative on a carriageway; far = large).
    pub(crate) fn edge(&self, p: [f64; 2]) -> f64 {
        self.index(p).map_or(1e3, |k| self.edge[k] as f64)
    }

    /// [`grain_cell`] of the world-aligned 0.5 m cell holding `q`, from the table where the
    /// raster has it.
    #[inline]
    pub(crate) fn grain(&self, q: [f64; 2]) -> f64 {
        let (i, j) = ((q[0] * 2.0).floor() as i64, (q[1] * 2.0).floor() as i64);
        let (di, dj) = (i - self.grain_i0, j - self.grain_j0);
        if di >= 0 && dj >= 0 && (di as usize) < self.grain_ni && (dj as usize) < self.grain_nj {
            self.grain[dj as usize * self.grain_ni + di as usize]
        } else {
            grain_cell(i, j)
        }
    }

    /// Surface kind and texture factor (mean ~1) at a point.
    #[inline]
    pub(crate) fn sample(&self, p: [f64; 2]) -> (Ground, f64) {
        match self.index(p) {
            None => (Ground::Verge, 1.0),
            Some(k) => {
                let e = self.edge[k] as f64;
                let kind = if e < -0.15 {
                    Ground::Road
                } else if e < 0.15 {
                    Ground::Kerb
                } else if e < self.sidewalk {
                    Ground::Pavement
                } else {
                    Ground::Verge
                };
                (kind, self.tex[k] as f64)
            }
        }
    }
}

/// The ground raster: the region the radar can see from any ego position.
pub(crate) fn build_ground(roads: &[Road], ego: &Ego, duration: f64, sidewalk: f64, rng: &mut ChaCha8Rng) -> GroundMap {
    let reach = 105.0;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let n_steps = 64;
    for k in 0..=n_steps {
        let t = duration * k as f64 / n_steps as f64;
        let (q, _) = roads[0].path.at(ego.s0 + ego.speed * t, ego.lateral);
        for a in 0..2 {
            lo[a] = lo[a].min(q[a] - reach);
            hi[a] = hi[a].max(q[a] + reach);
        }
    }
    let nx = ((hi[0] - lo[0]) / GROUND_CELL).ceil() as usize;
    let ny = ((hi[1] - lo[1]) / GROUND_CELL).ceil() as usize;
    let far = 40.0f32;
    let mut edge = vec![far; nx * ny];
    // Paint each road: for each centreline sample, the cells within `far` of the kerb. A cell
    // keeps the minimum over samples, which no order changes: every 8th sample goes first, so
    // that in the full pass most cells are already nearer than the sample at hand and a squared
    // distance rules them out before the costly `hypot` (the 1 mm slack keeps that test
    // conservative: the raster is bit for bit that of `hypot` on every cell and sample).
    for road in roads {
        let (s_lo, s_hi) = road.path.s_range();
        let paint_r = road.half_width + far as f64;
        let mut samples = Vec::new();
        let mut s = s_lo;
        while s <= s_hi {
            let (c, _) = road.path.at(s, 0.0);
            s += GROUND_CELL;
            if c[0] < lo[0] - paint_r || c[0] > hi[0] + paint_r || c[1] < lo[1] - paint_r || c[1] > hi[1] + paint_r {
                continue;
            }
            samples.push(c);
        }
        for &c in samples.iter().step_by(8).chain(&samples) {
            let ix0 = (((c[0] - paint_r - lo[0]) / GROUND_CELL).floor().max(0.0)) as usize;
            let ix1 = (((c[0] + paint_r - lo[0]) / GROUND_CELL).ceil().max(0.0) as usize).min(nx);
            let iy0 = (((c[1] - paint_r - lo[1]) / GROUND_CELL).floor().max(0.0)) as usize;
            let iy1 = (((c[1] + paint_r - lo[1]) / GROUND_CELL).ceil().max(0.0) as usize).min(ny);
            for iy in iy0..iy1 {
                let y = lo[1] + (iy as f64 + 0.5) * GROUND_CELL;
                for ix in ix0..ix1 {
                    let x = lo[0] + (ix as f64 + 0.5) * GROUND_CELL;
                    let cell = &mut edge[iy * nx + ix];
                    let (dx, dy) = (x - c[0], y - c[1]);
                    let reach = *cell as f64 + road.half_width + 1e-3;
                    if reach > 0.0 && dx * dx + dy * dy > reach * reach {
                        continue;
                    }
                    let d = (dx.hypot(dy) - road.half_width) as f32;
                    if d < *cell {
                        *cell = d;
                    }
                }
            }
        }
    }
    // Texture: two octaves of value noise (8 m and 2 m), log-normal-ish, mean ~1.
    let tex = value_noise(nx, ny, rng);
    // The radar's grain over every world cell the raster touches.
    let (grain_i0, grain_j0) = ((lo[0] * 2.0).floor() as i64, (lo[1] * 2.0).floor() as i64);
    let grain_ni = ((lo[0] + nx as f64 * GROUND_CELL) * 2.0).floor() as i64 - grain_i0 + 1;
    let grain_nj = ((lo[1] + ny as f64 * GROUND_CELL) * 2.0).floor() as i64 - grain_j0 + 1;
    let (grain_ni, grain_nj) = (grain_ni.max(0) as usize, grain_nj.max(0) as usize);
    let mut grain = Vec::with_capacity(grain_ni * grain_nj);
    for dj in 0..grain_nj as i64 {
        for di in 0..grain_ni as i64 {
            grain.push(grain_cell(grain_i0 + di, grain_j0 + dj));
        }
    }
    GroundMap { x0: lo[0], y0: lo[1], nx, ny, edge, tex, sidewalk, grain, grain_i0, grain_j0, grain_ni, grain_nj }
}

/// Radar texture of the ground clutter, fixed in the world per 0.5 m cell (`i = floor(2 x)`,
/// `j = floor(2 y)`): Exp(1), unit mean. Times the per-pixel speckle of the radar model, the
/// ground's return is K-distributed with shape 1, the compound model of textured clutter
/// (Jakeman and Pusey, IEEE Trans. Antennas Propag. 1976; Ward, Electronics Letters 1981); the
/// real sample's background measures nu ~0.8 (`radar.speckle_k_shape`), pure speckle would have
/// none.
pub(crate) fn grain_cell(i: i64, j: i64) -> f64 {
    let (i, j) = (i as u64, j as u64);
    let h = crate::splitmix(i ^ j.rotate_left(32) ^ 0x6772_6f75_6e64);
    let u = ((h >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    -u.ln()
}

/// A positive noise texture over an `nx` x `ny` raster of [`GROUND_CELL`] cells.
pub(crate) fn value_noise(nx: usize, ny: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let octave = |scale: usize, rng: &mut ChaCha8Rng| {
        let gx = nx / scale + 2;
        let gy = ny / scale + 2;
        let grid: Vec<f32> = (0..gx * gy).map(|_| rng.random_range(-1.0..1.0)).collect();
        move |ix: usize, iy: usize| {
            let fx = ix as f32 / scale as f32;
            let fy = iy as f32 / scale as f32;
            let (x0, y0) = (fx as usize, fy as usize);
            let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
            let g = |x: usize, y: usize| grid[y * gx + x];
            let a = g(x0, y0) * (1.0 - tx) + g(x0 + 1, y0) * tx;
            let b = g(x0, y0 + 1) * (1.0 - tx) + g(x0 + 1, y0 + 1) * tx;
            a * (1.0 - ty) + b * ty
        }
    };
    let coarse = octave(16, rng);
    let fine = octave(4, rng);
    let mut out = vec![0f32; nx * ny];
    for iy in 0..ny {
        for ix in 0..nx {
            let v = 1.1 * coarse(ix, iy) + 0.5 * fine(ix, iy);
            out[iy * nx + ix] = (v * 1.2).exp() * 0.6;
        }
    }
    out
}
