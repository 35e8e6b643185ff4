//! Footprints and prisms, the 2-D ray casting both sensor models share, road centrelines and
//! angle helpers.

use super::*;

/// A footprint on the ground plane.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Shape {
    /// Oriented rectangle: centre, heading (rad, CCW from +x), half length along the heading,
    /// half width across it.
    Rect { c: [f64; 2], yaw: f64, half_len: f64, half_wid: f64 },
    /// Circle.
    Disc { c: [f64; 2], r: f64 },
}

/// A prism: a footprint extruded from `z0` to `z1` metres above the ground.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Solid {
    /// Fixed once built ([`Solid::new`] caches its bounding radius).
    pub shape: Shape,
    pub z0: f64,
    pub z1: f64,
    pub material: Material,
    /// Per-object factor on the material's returns (paint, shape, size variations).
    pub reflect: f64,
    /// Radius of the bounding circle, computed once: [`cast`] asks for it for every solid on
    /// every ray (a `hypot` each time was 8% of `radfuse synth`).
    bound_r: f64,
}

impl Solid {
    pub(crate) fn new(shape: Shape, z0: f64, z1: f64, material: Material, reflect: f64) -> Self {
        let bound_r = match shape {
            Shape::Rect { half_len, half_wid, .. } => half_len.hypot(half_wid),
            Shape::Disc { r, .. } => r,
        };
        Solid { shape, z0, z1, material, reflect, bound_r }
    }

    /// Centre and radius of a bounding circle.
    #[inline]
    pub(crate) fn bound(&self) -> ([f64; 2], f64) {
        match self.shape {
            Shape::Rect { c, .. } | Shape::Disc { c, .. } => (c, self.bound_r),
        }
    }

    /// Entry distance, exit distance and cosine of the incidence angle at entry of the ray
    /// `o + t dir` (`dir` a unit vector), for `t > 0`; `None` when it misses.
    #[inline]
    pub(crate) fn intersect(&self, o: [f64; 2], dir: [f64; 2]) -> Option<(f64, f64, f64)> {
        match self.shape {
            Shape::Rect { c, yaw, half_len, half_wid } => {
                let (s, co) = yaw.sin_cos();
                let rel = [o[0] - c[0], o[1] - c[1]];
                // Box axes: u along the heading, v across.
                let ou = rel[0] * co + rel[1] * s;
                let ov = -rel[0] * s + rel[1] * co;
                let du = dir[0] * co + dir[1] * s;
                let dv = -dir[0] * s + dir[1] * co;
                let (mut t_in, mut t_out) = (f64::NEG_INFINITY, f64::INFINITY);
                let mut cos_in = 0.0;
                for (oo, dd, half) in [(ou, du, half_len), (ov, dv, half_wid)] {
                    if dd.abs() < 1e-12 {
                        if oo.abs() > half {
                            return None;
                        }
                        continue;
                    }
                    let t1 = (-half - oo) / dd;
                    let t2 = (half - oo) / dd;
                    let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                    if lo > t_in {
                        t_in = lo;
                        cos_in = dd.abs();
                    }
                    t_out = t_out.min(hi);
                }
                if t_in >= t_out || t_in <= 0.0 {
                    return None;
                }
                Some((t_in, t_out, cos_in))
            }
            Shape::Disc { c, r } => {
                let rel = [c[0] - o[0], c[1] - o[1]];
                let b = rel[0] * dir[0] + rel[1] * dir[1];
                if b <= 0.0 {
                    return None;
                }
                let p2 = rel[0] * rel[0] + rel[1] * rel[1] - b * b;
                let r2 = r * r;
                if p2 >= r2 {
                    return None;
                }
                let half = (r2 - p2).sqrt();
                if b - half <= 0.0 {
                    return None;
                }
                Some((b - half, b + half, half / r))
            }
        }
    }
}

impl Solid {
    /// Outward unit normal of the face nearest the point `p` on (or near) the footprint's
    /// boundary: the box face whose side `p` lies beyond the most (relative to the half sizes),
    /// the radius through `p` for a disc.
    pub(crate) fn normal_at(&self, p: [f64; 2]) -> [f64; 2] {
        match self.shape {
            Shape::Rect { c, yaw, half_len, half_wid } => {
                let (s, co) = yaw.sin_cos();
                let rel = [p[0] - c[0], p[1] - c[1]];
                let u = rel[0] * co + rel[1] * s;
                let v = -rel[0] * s + rel[1] * co;
                if u.abs() / half_len.max(1e-9) >= v.abs() / half_wid.max(1e-9) {
                    let sign = u.signum();
                    [co * sign, s * sign]
                } else {
                    let sign = v.signum();
                    [-s * sign, co * sign]
                }
            }
            Shape::Disc { c, .. } => {
                let rel = [p[0] - c[0], p[1] - c[1]];
                let n = rel[0].hypot(rel[1]).max(1e-12);
                [rel[0] / n, rel[1] / n]
            }
        }
    }
}

/// One crossing of a ray with a solid.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Hit {
    pub d_in: f64,
    pub d_out: f64,
    pub cos_in: f64,
    pub z0: f64,
    pub z1: f64,
    pub material: Material,
    pub reflect: f64,
    /// Index of the solid in the slice cast against.
    pub solid: usize,
}

/// Every crossing of the ray `o + t dir` with `solids`, sorted by entry distance, into `out`.
pub(crate) fn cast(o: [f64; 2], dir: [f64; 2], max_d: f64, solids: &[Solid], out: &mut Vec<Hit>) {
    out.clear();
    for (index, solid) in solids.iter().enumerate() {
        let (c, r) = solid.bound();
        let rel = [c[0] - o[0], c[1] - o[1]];
        let along = rel[0] * dir[0] + rel[1] * dir[1];
        if along + r < 0.0 || along - r > max_d {
            continue;
        }
        let across = rel[0] * dir[1] - rel[1] * dir[0];
        if across.abs() > r {
            continue;
        }
        if let Some((d_in, d_out, cos_in)) = solid.intersect(o, dir) {
            if d_in < max_d {
                out.push(Hit {
                    d_in,
                    d_out,
                    cos_in,
                    z0: solid.z0,
                    z1: solid.z1,
                    material: solid.material,
                    reflect: solid.reflect,
                    solid: index,
                });
            }
        }
    }
    out.sort_unstable_by(|a, b| a.d_in.total_cmp(&b.d_in));
}

/// A road centreline sampled every metre of arc length.
#[derive(Debug, Clone)]
pub(crate) struct Path {
    /// Arc length of the first sample.
    pub(crate) s_start: f64,
    pub(crate) pts: Vec<[f64; 2]>,
    pub(crate) heading: Vec<f64>,
}

/// Sample spacing of [`Path`] (m).
pub(crate) const PATH_STEP: f64 = 1.0;

impl Path {
    /// A path through `origin` (at s = 0) with heading `heading(s)` for s in [s_lo, s_hi].
    pub(crate) fn new(origin: [f64; 2], s_lo: f64, s_hi: f64, heading: impl Fn(f64) -> f64) -> Path {
        let n_back = (-s_lo / PATH_STEP).ceil().max(0.0) as usize;
        let n_fwd = (s_hi / PATH_STEP).ceil().max(0.0) as usize;
        // Integrate forward and backward from the origin with the midpoint rule.
        let mut fwd = vec![origin];
        for k in 0..n_fwd {
            let s_mid = (k as f64 + 0.5) * PATH_STEP;
            let h = heading(s_mid);
            let p = fwd[k];
            fwd.push([p[0] + h.cos() * PATH_STEP, p[1] + h.sin() * PATH_STEP]);
        }
        let mut back = vec![origin];
        for k in 0..n_back {
            let s_mid = -(k as f64 + 0.5) * PATH_STEP;
            let h = heading(s_mid);
            let p = back[k];
            back.push([p[0] - h.cos() * PATH_STEP, p[1] - h.sin() * PATH_STEP]);
        }
        back.reverse();
        back.pop();
        let pts: Vec<[f64; 2]> = back.into_iter().chain(fwd).collect();
        let s_start = -(n_back as f64) * PATH_STEP;
        let heading = (0..pts.len()).map(|k| heading(s_start + k as f64 * PATH_STEP)).collect();
        Path { s_start, pts, heading }
    }

    /// Point and heading at arc length `s` plus `lateral` metres to the left; clamped to the
    /// sampled range.
    pub(crate) fn at(&self, s: f64, lateral: f64) -> ([f64; 2], f64) {
        let u = ((s - self.s_start) / PATH_STEP).clamp(0.0, (self.pts.len() - 1) as f64);
        let k = (u.floor() as usize).min(self.pts.len() - 2);
        let f = u - k as f64;
        let (a, b) = (self.pts[k], self.pts[k + 1]);
        let h = self.heading[k] * (1.0 - f) + self.heading[k + 1] * f;
        let p = [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f];
        let (sn, cs) = h.sin_cos();
        ([p[0] - sn * lateral, p[1] + cs * lateral], h)
    }

    /// Arc length range.
    pub(crate) fn s_range(&self) -> (f64, f64) {
        (self.s_start, self.s_start + (self.pts.len() - 1) as f64 * PATH_STEP)
    }

    /// Nearest sample: (arc length, signed lateral offset, positive to the left).
    pub(crate) fn project(&self, p: [f64; 2]) -> (f64, f64) {
        let mut best = (f64::INFINITY, 0usize);
        for (k, q) in self.pts.iter().enumerate() {
            let d = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
            if d < best.0 {
                best = (d, k);
            }
        }
        let k = best.1;
        let (sn, cs) = self.heading[k].sin_cos();
        let rel = [p[0] - self.pts[k][0], p[1] - self.pts[k][1]];
        let along = rel[0] * cs + rel[1] * sn;
        let lateral = -rel[0] * sn + rel[1] * cs;
        (self.s_start + k as f64 * PATH_STEP + along, lateral)
    }
}

/// Whether two oriented rectangles (centre, heading, half length, half width) overlap
/// (separating-axis test on their four edge normals).
pub(crate) fn rects_overlap(a: ([f64; 2], f64, f64, f64), b: ([f64; 2], f64, f64, f64)) -> bool {
    let axes = |yaw: f64| {
        let (s, c) = yaw.sin_cos();
        [[c, s], [-s, c]]
    };
    let (aa, ba) = (axes(a.1), axes(b.1));
    let d = [b.0[0] - a.0[0], b.0[1] - a.0[1]];
    for axis in aa.iter().chain(ba.iter()) {
        let proj = |ax: &[[f64; 2]; 2], hl: f64, hw: f64| {
            hl * (ax[0][0] * axis[0] + ax[0][1] * axis[1]).abs() + hw * (ax[1][0] * axis[0] + ax[1][1] * axis[1]).abs()
        };
        let dist = (d[0] * axis[0] + d[1] * axis[1]).abs();
        if dist > proj(&aa, a.2, a.3) + proj(&ba, b.2, b.3) {
            return false;
        }
    }
    true
}

/// Normalises an angle to [0, 2 pi).
pub(crate) fn wrap_tau(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w >= TAU { 0.0 } else { w }
}
