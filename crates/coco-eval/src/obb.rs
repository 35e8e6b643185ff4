//! Oriented boxes (detectron2 XYWHA) and the workspace's one rotated IoU, ported from detectron2.
//!
//! Convention (detectron2 `BoxMode.XYWHA_ABS`, RADIATE annotations): `(cx, cy, w, h, angle)`,
//! angle in degrees, counter-clockwise as displayed with the image y axis pointing down. The
//! corner at offset `(dx, dy)` from the centre of the unrotated box is
//! `(cx + cos(a) dx + sin(a) dy, cy - sin(a) dx + cos(a) dy)`.
//!
//! [`iou_rotated`] is a line-by-line port of detectron2's `single_box_iou_rotated`
//! (`detectron2/layers/csrc/box_iou_rotated/box_iou_rotated_utils.h`, CPU path, `T = float`),
//! keeping its float32 arithmetic, its double-precision comparisons against `EPS = 1e-5`, and the
//! exact element order of libstdc++'s `std::sort` used in its Graham scan, so that IoU values at
//! threshold boundaries fall on the same side as in detectron2's `RotatedCOCOeval`. For speed some
//! double comparisons run as the provably equivalent float ones, sin/cos come from a table whose
//! float results are checked to equal libm's, and the pair path has an AVX2 build; none of this
//! changes a bit of any result (tests: detectron2-port fixtures, libm, portable vs AVX2).
//! [`iou_aabb`] is pycocotools' `bbIou` (maskApi.c) on `[x, y, w, h]` boxes in f64.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// An oriented box in detectron2's XYWHA convention (pixels, degrees counter-clockwise as
/// displayed, image y down).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Obb {
    /// Centre x.
    pub cx: f32,
    /// Centre y.
    pub cy: f32,
    /// Width: the extent along the box's own x axis (angle 0 = image x).
    pub w: f32,
    /// Height: the extent along the box's own y axis (RADIATE: the vehicle's length).
    pub h: f32,
    /// Rotation in degrees, counter-clockwise as displayed. Any value; not normalised.
    pub angle: f32,
}

impl Obb {
    /// A box from its centre, size and angle (degrees).
    pub fn new(cx: f32, cy: f32, w: f32, h: f32, angle: f32) -> Self {
        Self { cx, cy, w, h, angle }
    }

    /// From `[cx, cy, w, h, angle]` (the layout of detectron2 tensors and of rotated COCO results).
    pub fn from_array(a: [f32; 5]) -> Self {
        Self::new(a[0], a[1], a[2], a[3], a[4])
    }

    /// To `[cx, cy, w, h, angle]`.
    pub fn to_array(&self) -> [f32; 5] {
        [self.cx, self.cy, self.w, self.h, self.angle]
    }

    /// An unrotated box from COCO's `[x, y, w, h]` (top-left corner and size), as detectron2's
    /// `BoxMode.convert(XYWH_ABS -> XYWHA_ABS)`: centre `(x + w/2, y + h/2)`, angle 0.
    pub fn from_xywh_aabb(xywh: [f32; 4]) -> Self {
        let [x, y, w, h] = xywh;
        Self::new(x + w / 2.0, y + h / 2.0, w, h, 0.0)
    }

    /// The four corners in detectron2's order: offsets `(w/2, h/2)`, `(w/2, -h/2)`,
    /// `(-w/2, -h/2)`, `(-w/2, h/2)` from the centre, each rotated by the angle. Computed as
    /// detectron2's `get_rotated_vertices` (float32, angle converted in f64).
    pub fn corners(&self) -> [(f32, f32); 4] {
        let p = rotated_vertices(self.cx, self.cy, self.w, self.h, self.angle);
        [(p[0].x, p[0].y), (p[1].x, p[1].y), (p[2].x, p[2].y), (p[3].x, p[3].y)]
    }

    /// Whether the point `(x, y)` lies inside the box or on its border.
    pub fn contains(&self, x: f32, y: f32) -> bool {
        let c = self.corners();
        let mut sign = 0.0f32;
        for k in 0..4 {
            let (a, b) = (c[k], c[(k + 1) % 4]);
            let cross = (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
            if cross != 0.0 {
                if sign != 0.0 && cross.signum() != sign {
                    return false;
                }
                sign = cross.signum();
            }
        }
        true
    }

    /// Area `w * h` (what detectron2 compares against its 1e-14 threshold).
    pub fn area(&self) -> f32 {
        self.w * self.h
    }

    /// The axis-aligned hull of the corners, `[x0, y0, x1, y1]`.
    pub fn hull(&self) -> [f32; 4] {
        let c = self.corners();
        let mut hull = [c[0].0, c[0].1, c[0].0, c[0].1];
        for &(x, y) in &c[1..] {
            hull[0] = hull[0].min(x);
            hull[1] = hull[1].min(y);
            hull[2] = hull[2].max(x);
            hull[3] = hull[3].max(y);
        }
        hull
    }
}

/// Rotated IoU of two oriented boxes, exactly as detectron2's `single_box_iou_rotated` computes
/// it in float32 on the CPU. Boxes with area `w * h < 1e-14` give 0.
#[inline]
pub fn iou_rotated(a: &Obb, b: &Obb) -> f32 {
    // A quick look first: centres closer (in x and y) than half the sum of all sides, which
    // bounds the sum of the circumradii, go straight to the polygon path. It only decides
    // whether to examine the pair further, so its float rounding cannot change any result.
    let near = 0.5 * (a.w.abs() + a.h.abs() + b.w.abs() + b.h.abs());
    if !((a.cx - b.cx).abs() <= near && (a.cy - b.cy).abs() <= near) && surely_apart(a, b) {
        return 0.0;
    }
    iou_rotated_with_trig(a, b, half_trig(a.angle), half_trig(b.angle))
}

/// Whether the circumscribed circles of two boxes are apart by more than detectron2's
/// tolerances, so that it can find no intersection point: their IoU is 0 (what NMS meets most
/// of the time), without the trigonometry.
fn surely_apart(a: &Obb, b: &Obb) -> bool {
    let margin = f64::from(Prepared::margin_of(a).max(Prepared::margin_of(b)));
    // Circumradii in double: the squares of float sides are exact, the sum and the root round
    // once each (far inside the margin); non-finite sides give an infinite or NaN reach, which
    // never rejects.
    let diag = |o: &Obb| (f64::from(o.w) * f64::from(o.w) + f64::from(o.h) * f64::from(o.h)).sqrt();
    let reach = 0.5 * (diag(a) + diag(b)) + margin;
    let (dx, dy) = (f64::from(a.cx) - f64::from(b.cx), f64::from(a.cy) - f64::from(b.cy));
    dx * dx + dy * dy > reach * reach
}

/// `(cos(theta) / 2, sin(theta) / 2)` as detectron2's `get_rotated_vertices` computes them:
/// `theta = a * 0.01745329251` in double, cos/sin in double, cast to float, halved in float.
#[inline(always)]
fn half_trig(angle: f32) -> (f32, f32) {
    let theta = f64::from(angle) * 0.01745329251;
    let (cos, sin) = cos_sin_as_f32(theta);
    (cos * 0.5, sin * 0.5)
}

/// `(theta.cos() as f32, theta.sin() as f32)`, bit for bit, mostly without calling libm (whose
/// two calls were a third of the pair's time).
///
/// Only the float roundings of the double values matter. [`cos_sin_near`] is within
/// [`TRIG_ERR`] of the true values, and so is libm (within an ulp). When every double within
/// `2 * TRIG_ERR` of the estimate rounds to the same float, libm's double, which lies in that
/// interval, rounds to it as well, and the estimate's rounding is returned. Otherwise (rarely:
/// values within about 1e-14 of a float rounding boundary, or so small that 1e-14 is a float ulp,
/// as for angles on multiples of 90 degrees), and for `|theta| > 64`, libm is asked.
#[inline(always)]
fn cos_sin_as_f32(theta: f64) -> (f32, f32) {
    if theta == 0.0 {
        // cos(±0) = 1, sin(±0) = ±0.
        return (1.0, theta as f32);
    }
    if theta.abs() <= 64.0 {
        let (c, s) = cos_sin_near(theta);
        const D: f64 = 2.0 * TRIG_ERR;
        let c32 = c as f32;
        let s32 = s as f32;
        if ((c - D) as f32 == (c + D) as f32) & ((s - D) as f32 == (s + D) as f32) {
            return (c32, s32);
        }
    }
    (theta.cos() as f32, theta.sin() as f32)
}

/// Bound on the absolute error of [`cos_sin_near`] (and of libm), with a wide margin: the table
/// entries, the reduction and the short series each contribute a few 1e-16 (the test
/// `fast_trig_matches_libm` measures the distance to libm over millions of angles).
const TRIG_ERR: f64 = 2e-15;

/// Table steps per turn for [`cos_sin_near`].
const TRIG_STEPS: usize = 256;

/// `(cos, sin)` of `i * 2 pi / TRIG_STEPS`, computed at compile time from Taylor series on the
/// first octant and the symmetries (each within about 2e-16).
static TRIG_TABLE: [(f64, f64); TRIG_STEPS] = trig_table();

const fn trig_table() -> [(f64, f64); TRIG_STEPS] {
    // sin and cos of x in [0, pi/4] by Taylor series to x^25 (terms far below 1e-17).
    const fn series(x: f64) -> (f64, f64) {
        let z = x * x;
        let (mut s, mut c) = (0.0, 0.0);
        let mut k = 13;
        while k > 0 {
            // s = x (1 - z/(2*3) (1 - z/(4*5) ...)), c = 1 - z/(1*2) (1 - z/(3*4) ...)
            let ks = (2 * k) as f64 * (2 * k + 1) as f64;
            let kc = (2 * k - 1) as f64 * (2 * k) as f64;
            s = 1.0 - z / ks * s;
            c = 1.0 - z / kc * c;
            k -= 1;
        }
        (c, x * s)
    }
    let mut t = [(0.0, 0.0); TRIG_STEPS];
    let eighth = TRIG_STEPS / 8;
    let mut i = 0;
    while i < TRIG_STEPS {
        // i = 8ths of a turn (octant) plus j steps into it.
        let octant = i / eighth;
        let j = i % eighth;
        let step = std::f64::consts::PI / (TRIG_STEPS / 2) as f64;
        // In odd octants measure from the octant's end so the series argument stays <= pi/4.
        let (c, s) = if octant % 2 == 0 {
            series(j as f64 * step)
        } else {
            let (c, s) = series((eighth - j) as f64 * step);
            (s, c)
        };
        // Rotate by octant / 2 quarter turns.
        t[i] = match (octant / 2) % 4 {
            0 => (c, s),
            1 => (-s, c),
            2 => (-c, -s),
            _ => (s, -c),
        };
        i += 1;
    }
    t
}

/// cos and sin of `|theta| <= 64` within [`TRIG_ERR`]: `theta = k h + d` with the step
/// `h = 2 pi / TRIG_STEPS` (split in two so `k h` loses nothing), `|d| <= h / 2 < 0.0123`, the
/// table's `(cos, sin)(k h)` and short series for `d` (remainders below 1e-17), combined by the
/// angle-sum formulas.
#[inline(always)]
fn cos_sin_near(theta: f64) -> (f64, f64) {
    const TOINT: f64 = 1.5 / f64::EPSILON;
    const INV_H: f64 = TRIG_STEPS as f64 / (2.0 * std::f64::consts::PI);
    // h = H1 + H2, H1 with its low 24 bits clear (so k * H1 is exact for |k| < 2^24).
    const H: f64 = 2.0 * std::f64::consts::PI / TRIG_STEPS as f64;
    const H1: f64 = f64::from_bits(H.to_bits() & !0xff_ffff);
    const H2: f64 = 2.449_293_598_294_706_4e-16 / TRIG_STEPS as f64 + (H - H1);
    let kf = (theta * INV_H + TOINT) - TOINT;
    let d = (theta - kf * H1) - kf * H2;
    let (ck, sk) = TRIG_TABLE[(kf as i64 as usize) & (TRIG_STEPS - 1)];
    let z = d * d;
    let sin_d = d - d * z * (1.0 / 6.0 - z * (1.0 / 120.0));
    let cos_d = 1.0 - z * (0.5 - z * (1.0 / 24.0 - z * (1.0 / 720.0)));
    (ck * cos_d - sk * sin_d, sk * cos_d + ck * sin_d)
}

/// [`iou_rotated`] with each box's [`half_trig`] already computed (the matrix caches them).
///
/// On x86-64 CPUs with AVX2 the same code is compiled a second time with AVX2 enabled (its VEX
/// forms need fewer instructions) and chosen at run time. Floating-point results cannot differ:
/// each operation is the same IEEE operation, and Rust never contracts into FMA.
fn iou_rotated_with_trig(a: &Obb, b: &Obb, trig_a: (f32, f32), trig_b: (f32, f32)) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { iou_rotated_avx2(a, b, trig_a, trig_b) };
    }
    iou_rotated_core(a, b, trig_a, trig_b)
}

/// [`iou_rotated_core`] compiled with AVX2 (no FMA).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn iou_rotated_avx2(a: &Obb, b: &Obb, trig_a: (f32, f32), trig_b: (f32, f32)) -> f32 {
    iou_rotated_core(a, b, trig_a, trig_b)
}

/// The body of [`iou_rotated_with_trig`], detectron2's `single_box_iou_rotated` after its trig.
#[inline(always)]
fn iou_rotated_core(a: &Obb, b: &Obb, trig_a: (f32, f32), trig_b: (f32, f32)) -> f32 {
    // Shift both centres by their mean for precision: the sum is float, the halving and the
    // subtraction are double (`auto center_shift_x = (box1_raw[0] + box2_raw[0]) / 2.0;`).
    let shift_x = f64::from(a.cx + b.cx) / 2.0;
    let shift_y = f64::from(a.cy + b.cy) / 2.0;
    let ax = (f64::from(a.cx) - shift_x) as f32;
    let ay = (f64::from(a.cy) - shift_y) as f32;
    let bx = (f64::from(b.cx) - shift_x) as f32;
    let by = (f64::from(b.cy) - shift_y) as f32;
    let area1 = a.w * a.h;
    let area2 = b.w * b.h;
    if f64::from(area1) < 1e-14 || f64::from(area2) < 1e-14 {
        return 0.0;
    }
    let pts1 = vertices_with_trig(ax, ay, a.w, a.h, trig_a);
    let pts2 = vertices_with_trig(bx, by, b.w, b.h, trig_b);
    let intersection = intersection_area(&pts1, &pts2);
    intersection / (area1 + area2 - intersection)
}

/// The rotated IoU of every pair, row-major `(a.len(), b.len())`: element `i * b.len() + j` is
/// `iou_rotated(&a[i], &b[j])`. Pairs whose axis-aligned hulls are apart by more than
/// detectron2's tolerances are 0 without the polygon work; rows run on rayon for large inputs.
pub fn iou_rotated_matrix(a: &[Obb], b: &[Obb]) -> Vec<f32> {
    let mut out = vec![0.0f32; a.len() * b.len()];
    if b.is_empty() {
        return out;
    }
    let pre_b: Vec<Prepared> = b.iter().map(Prepared::new).collect();
    let row = |(i, row): (usize, &mut [f32])| {
        let pa = Prepared::new(&a[i]);
        for (j, value) in row.iter_mut().enumerate() {
            let pb = &pre_b[j];
            *value = if pa.surely_disjoint(pb) { 0.0 } else { iou_rotated_with_trig(&a[i], &b[j], pa.trig, pb.trig) };
        }
    };
    if a.len() * b.len() >= 4096 {
        out.par_chunks_mut(b.len()).enumerate().for_each(row);
    } else {
        out.chunks_mut(b.len()).enumerate().for_each(row);
    }
    out
}

/// pycocotools' `bbIou` (maskApi.c) for one pair of `[x, y, w, h]` boxes, in f64. With `crowd`
/// the union is the detection's area alone (pycocotools' iscrowd rule for the ground truth box).
pub fn iou_aabb(dt: &[f64; 4], gt: &[f64; 4], crowd: bool) -> f64 {
    let ga = gt[2] * gt[3];
    let da = dt[2] * dt[3];
    let w = (dt[2] + dt[0]).min(gt[2] + gt[0]) - dt[0].max(gt[0]);
    if w <= 0.0 {
        return 0.0;
    }
    let h = (dt[3] + dt[1]).min(gt[3] + gt[1]) - dt[1].max(gt[1]);
    if h <= 0.0 {
        return 0.0;
    }
    let i = w * h;
    let u = if crowd { da } else { da + ga - i };
    i / u
}

/// [`iou_aabb`] for every pair, row-major `(dt.len(), gt.len())`, as pycocotools'
/// `maskUtils.iou(dt, gt, iscrowd)` (`gt_crowd[j]` applies to column `j`).
pub fn iou_aabb_matrix(dt: &[[f64; 4]], gt: &[[f64; 4]], gt_crowd: &[bool]) -> Vec<f64> {
    assert_eq!(gt.len(), gt_crowd.len(), "iou_aabb_matrix: {} gt boxes, {} crowd flags", gt.len(), gt_crowd.len());
    let mut out = Vec::with_capacity(dt.len() * gt.len());
    for d in dt {
        for (g, &crowd) in gt.iter().zip(gt_crowd) {
            out.push(iou_aabb(d, g, crowd));
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// detectron2's algorithm, float32.

#[derive(Clone, Copy, Debug, Default)]
struct Pt {
    x: f32,
    y: f32,
}

impl Pt {
    #[inline(always)]
    fn sub(self, o: Pt) -> Pt {
        Pt { x: self.x - o.x, y: self.y - o.y }
    }
    #[inline(always)]
    fn add(self, o: Pt) -> Pt {
        Pt { x: self.x + o.x, y: self.y + o.y }
    }
    #[inline(always)]
    fn scale(self, k: f32) -> Pt {
        Pt { x: self.x * k, y: self.y * k }
    }
}

#[inline(always)]
fn dot(a: Pt, b: Pt) -> f32 {
    a.x * b.x + a.y * b.y
}

#[inline(always)]
fn cross(a: Pt, b: Pt) -> f32 {
    a.x * b.y - b.x * a.y
}

/// detectron2 `get_rotated_vertices`: float32 corners from the centre, size and [`half_trig`];
/// the last two corners mirror the first two.
fn rotated_vertices(cx: f32, cy: f32, w: f32, h: f32, angle: f32) -> [Pt; 4] {
    vertices_with_trig(cx, cy, w, h, half_trig(angle))
}

#[inline(always)]
fn vertices_with_trig(cx: f32, cy: f32, w: f32, h: f32, (cos2, sin2): (f32, f32)) -> [Pt; 4] {
    let p0 = Pt { x: cx + sin2 * h + cos2 * w, y: cy + cos2 * h - sin2 * w };
    let p1 = Pt { x: cx - sin2 * h + cos2 * w, y: cy - cos2 * h - sin2 * w };
    let p2 = Pt { x: 2.0 * cx - p0.x, y: 2.0 * cy - p0.y };
    let p3 = Pt { x: 2.0 * cx - p1.x, y: 2.0 * cy - p1.y };
    [p0, p1, p2, p3]
}

/// detectron2's tolerance on the intersection parameters and projections (a double).
const EPS: f64 = 1e-5;

/// Capacity of the point buffers: detectron2's 24 (16 edge crossings and 8 corners), rounded up
/// to a power of two so that the branch-free writes below index with a mask.
const BUF: usize = 32;

/// The next float above finite `x` (`f32::next_up`, which is newer than the workspace's MSRV).
const fn next_up(x: f32) -> f32 {
    if x == 0.0 {
        f32::from_bits(1)
    } else if x > 0.0 {
        f32::from_bits(x.to_bits() + 1)
    } else {
        f32::from_bits(x.to_bits() - 1)
    }
}

/// The next float below finite `x`.
const fn next_down(x: f32) -> f32 {
    -next_up(-x)
}

/// The largest float whose double value is `<= v`: for a float `x`, `f64::from(x) <= v` exactly
/// when `x <= largest_f32_at_most(v)` (conversion is exact and monotonic), which lets the
/// tolerance tests below compare in float without changing a single outcome.
const fn largest_f32_at_most(v: f64) -> f32 {
    let mut c = v as f32;
    while c as f64 > v {
        c = next_down(c);
    }
    while next_up(c) as f64 <= v {
        c = next_up(c);
    }
    c
}

/// `f64::from(t) > -EPS` exactly when `t > T_LO`.
const T_LO: f32 = largest_f32_at_most(-EPS);
/// `f64::from(t) < 1 + EPS` exactly when `t < T_HI` (the smallest float at or above `1 + EPS`).
const T_HI: f32 = next_up(largest_f32_at_most(1.0 + EPS));
/// `f64::from(|det|) <= 1e-14` exactly when `|det| <= DET_MIN`.
const DET_MIN: f32 = largest_f32_at_most(1e-14);

/// `[a, a, a, a, b, b, b, b, ...]`: lane `4 i + j` holds `v[i]`.
#[inline(always)]
fn repeat4([a, b, c, d]: [f32; 4]) -> [f32; 16] {
    [a, a, a, a, b, b, b, b, c, c, c, c, d, d, d, d]
}

/// `[a, b, c, d, a, b, c, d, ...]`: lane `4 i + j` holds `v[j]`.
#[inline(always)]
fn tile4([a, b, c, d]: [f32; 4]) -> [f32; 16] {
    [a, b, c, d, a, b, c, d, a, b, c, d, a, b, c, d]
}

/// detectron2 `get_intersection_points`: edge-edge intersections, then corners of each box
/// inside the other. Returns the number of points written.
///
/// Every quantity is the same float32 expression as detectron2's, evaluated for all 16 edge
/// pairs at once in lanes `k = 4 i + j` (so that the products and divisions vectorise), and the
/// crossings are then written in detectron2's order (`i` outer, `j` inner) from a bit mask.
#[inline(always)]
fn intersection_points(pts1: &[Pt; 4], pts2: &[Pt; 4], out: &mut [Pt; BUF]) -> usize {
    let mut vec1 = [Pt::default(); 4];
    let mut vec2 = [Pt::default(); 4];
    for i in 0..4 {
        vec1[i] = pts1[(i + 1) % 4].sub(pts1[i]);
        vec2[i] = pts2[(i + 1) % 4].sub(pts2[i]);
    }
    // Lane k = 4 i + j: edge i of box 1 (repeated) against edge j of box 2 (tiled).
    let p1x = repeat4(pts1.map(|p| p.x));
    let p1y = repeat4(pts1.map(|p| p.y));
    let v1x = repeat4(vec1.map(|p| p.x));
    let v1y = repeat4(vec1.map(|p| p.y));
    let p2x = tile4(pts2.map(|p| p.x));
    let p2y = tile4(pts2.map(|p| p.y));
    let v2x = tile4(vec2.map(|p| p.x));
    let v2y = tile4(vec2.map(|p| p.y));
    let mut t1 = [0.0f32; 16];
    let mut keep = [false; 16];
    for k in 0..16 {
        // det = cross(vec2[j], vec1[i]); vec12 = pts2[j] - pts1[i];
        // t1 = cross(vec2[j], vec12) / det; t2 = cross(vec1[i], vec12) / det.
        let det = v2x[k] * v1y[k] - v1x[k] * v2y[k];
        let dx = p2x[k] - p1x[k];
        let dy = p2y[k] - p1y[k];
        let a = (v2x[k] * dy - dx * v2y[k]) / det;
        let b = (v1x[k] * dy - dx * v1y[k]) / det;
        t1[k] = a;
        // detectron2: `if (fabs(det) <= 1e-14) continue;` then `t1 > -EPS && t1 < 1 + EPS &&
        // t2 > -EPS && t2 < 1 + EPS` (float t against double bounds), as exact float tests. (A
        // NaN det, which detectron2 does not skip, gives NaN t that fail the t tests.)
        keep[k] = (det.abs() > DET_MIN) & (a > T_LO) & (a < T_HI) & (b > T_LO) & (b < T_HI);
    }
    let mut mask = 0u32;
    for (k, &kp) in keep.iter().enumerate() {
        mask |= u32::from(kp) << k;
    }
    let mut num = 0;
    while mask != 0 {
        let k = mask.trailing_zeros() as usize;
        mask &= mask - 1;
        let i = k / 4;
        out[num & (BUF - 1)] = pts1[i].add(vec1[i].scale(t1[k]));
        num += 1;
    }
    num = corners_inside(pts1, pts2, &vec2, out, num);
    corners_inside(pts2, pts1, &vec1, out, num)
}

/// Corners of `pts` inside the rectangle `rect` (edges `vec`), by detectron2's projection test
/// `AP.AB > -EPS && AP.AD > -EPS && AP.AB < AB.AB + EPS && AP.AD < AD.AD + EPS` (float dot
/// products, double comparisons; the lower bounds as the equivalent float comparisons).
#[inline(always)]
fn corners_inside(pts: &[Pt; 4], rect: &[Pt; 4], vec: &[Pt; 4], out: &mut [Pt; BUF], mut num: usize) -> usize {
    let ab = vec[0];
    let da = vec[3];
    let ab_hi = f64::from(dot(ab, ab)) + EPS;
    let ad_hi = f64::from(dot(da, da)) + EPS;
    let mut keep = [false; 4];
    for (k, p) in pts.iter().enumerate() {
        let ap = p.sub(rect[0]);
        let ap_ab = dot(ap, ab);
        let ap_ad = -dot(ap, da);
        keep[k] = (ap_ab > T_LO) & (ap_ad > T_LO) & (f64::from(ap_ab) < ab_hi) & (f64::from(ap_ad) < ad_hi);
    }
    for (k, &kp) in keep.iter().enumerate() {
        if kp {
            out[num & (BUF - 1)] = pts[k];
            num += 1;
        }
    }
    num
}

/// detectron2 `rotated_boxes_intersection`: fewer than 3 points is 0, else hull area.
#[inline(always)]
fn intersection_area(pts1: &[Pt; 4], pts2: &[Pt; 4]) -> f32 {
    let mut points = [Pt::default(); BUF];
    let num = intersection_points(pts1, pts2, &mut points);
    if num <= 2 {
        return 0.0;
    }
    let mut ordered = [Pt::default(); BUF];
    let m = convex_hull_graham(&points, num, &mut ordered);
    polygon_area(&ordered, m)
}

/// The Graham-scan comparator of detectron2's CPU path: by angle (cross product), near-collinear
/// (`|cross| < 1e-6`) by distance to the start point.
#[inline(always)]
fn hull_less(a: &Pt, b: &Pt) -> bool {
    let temp = cross(*a, *b);
    // `f64::from(temp.abs()) < 1e-6`, as the equivalent float test.
    if temp.abs() < COLLINEAR { dot(*a, *a) < dot(*b, *b) } else { temp > 0.0 }
}

/// `f64::from(x) < 1e-6` exactly when `x < COLLINEAR`.
const COLLINEAR: f32 = next_up(largest_f32_at_most(1e-6));

/// libstdc++'s `__insertion_sort` on `q[1..last]` with [`hull_less`]: an element before the
/// first moves everything up by one, any other is `__unguarded_linear_insert`ed (whose scan
/// stops at the first element at the latest, since that test has just failed).
#[inline(always)]
fn hull_insertion_sort(q: &mut [Pt; BUF], last: usize) {
    for i in 2..last {
        let val = q[i];
        let mut j = i;
        if hull_less(&val, &q[1]) {
            while j > 1 {
                q[j] = q[j - 1];
                j -= 1;
            }
        } else {
            while j > 1 && hull_less(&val, &q[j - 1]) {
                q[j] = q[j - 1];
                j -= 1;
            }
        }
        q[j] = val;
    }
}

/// detectron2 `convex_hull_graham` with `shift_to_zero = true` (points relative to the start).
#[inline(always)]
fn convex_hull_graham(p: &[Pt; BUF], num_in: usize, q: &mut [Pt; BUF]) -> usize {
    // Step 1: the lowest point (minimum y, then minimum x).
    let mut t = 0;
    let mut start = p[0];
    for i in 1..num_in {
        let pi = p[i & (BUF - 1)];
        if pi.y < start.y || (pi.y == start.y && pi.x < start.x) {
            t = i;
            start = pi;
        }
    }
    // Step 2: relative coordinates, start point swapped to position 0.
    for i in 0..num_in {
        q[i] = p[i].sub(start);
    }
    q.swap(0, t);
    // Step 3: sort points 1..num_in by angle in libstdc++'s std::sort element order. Up to
    // 16 + 1 points std::sort is its plain insertion sort (always, in practice).
    if num_in - 1 <= CXX_SORT_THRESHOLD {
        hull_insertion_sort(q, num_in);
    } else {
        cxx_sort(&mut q[..num_in], 1, hull_less);
    }
    // Step 4: the first point not on top of the start (detectron2 keeps `dist[i] = dot(q[i],
    // q[i])` for all points; only these are read).
    let mut k = 1;
    while k < num_in {
        let qk = q[k & (BUF - 1)];
        if f64::from(dot(qk, qk)) > 1e-8 {
            break;
        }
        k += 1;
    }
    if k == num_in {
        return 1;
    }
    q[1] = q[k];
    let mut m = 2;
    // Step 5: the scan. detectron2 compares the two products directly (not their difference).
    for i in (k + 1)..num_in {
        while m > 1 {
            let q1 = q[i].sub(q[m - 2]);
            let q2 = q[m - 1].sub(q[m - 2]);
            if q1.x * q2.y >= q2.x * q1.y {
                m -= 1;
            } else {
                break;
            }
        }
        q[m] = q[i];
        m += 1;
    }
    m
}

/// detectron2 `polygon_area`: fan triangulation from the first point, absolute values, float.
#[inline(always)]
fn polygon_area(q: &[Pt; BUF], m: usize) -> f32 {
    if m <= 2 {
        return 0.0;
    }
    let mut area = 0.0f32;
    for i in 1..m - 1 {
        area += cross(q[i].sub(q[0]), q[i + 1].sub(q[0])).abs();
    }
    area / 2.0
}

/// Sorts `v[lo..]` visiting and moving elements exactly as libstdc++'s `std::sort` (introsort,
/// threshold 16, median-of-three pivot, final insertion sort) does, so that a comparator that is
/// not a strict weak order (detectron2's, with its 1e-6 tolerance) yields the same sequence.
/// The unguarded loops of libstdc++ are given bounds that they never reach in correct runs; the
/// element at `lo - 1` (detectron2's start point at the origin) is the sentinel libstdc++ relies on.
fn cxx_sort<T: Copy, F: Fn(&T, &T) -> bool + Copy>(v: &mut [T], lo: usize, less: F) {
    let hi = v.len();
    if hi <= lo + 1 {
        return;
    }
    let n = hi - lo;
    let depth = 2 * (usize::BITS - 1 - n.leading_zeros()) as usize;
    introsort_loop(v, lo, hi, depth, less);
    final_insertion_sort(v, lo, hi, less);
}

const CXX_SORT_THRESHOLD: usize = 16;

fn introsort_loop<T: Copy, F: Fn(&T, &T) -> bool + Copy>(
    v: &mut [T],
    first: usize,
    mut last: usize,
    mut depth: usize,
    less: F,
) {
    while last - first > CXX_SORT_THRESHOLD {
        if depth == 0 {
            heap_sort(v, first, last, less);
            return;
        }
        depth -= 1;
        let cut = unguarded_partition_pivot(v, first, last, less);
        introsort_loop(v, cut, last, depth, less);
        last = cut;
    }
}

fn unguarded_partition_pivot<T: Copy, F: Fn(&T, &T) -> bool + Copy>(
    v: &mut [T],
    first: usize,
    last: usize,
    less: F,
) -> usize {
    let mid = first + (last - first) / 2;
    move_median_to_first(v, first, first + 1, mid, last - 1, less);
    // __unguarded_partition(first + 1, last, first)
    let mut lo = first + 1;
    let mut hi = last;
    loop {
        while lo < last && less(&v[lo], &v[first]) {
            lo += 1;
        }
        hi -= 1;
        while hi > first && less(&v[first], &v[hi]) {
            hi -= 1;
        }
        if lo >= hi {
            return lo;
        }
        v.swap(lo, hi);
        lo += 1;
    }
}

fn move_median_to_first<T: Copy, F: Fn(&T, &T) -> bool + Copy>(
    v: &mut [T],
    result: usize,
    a: usize,
    b: usize,
    c: usize,
    less: F,
) {
    let pick = if less(&v[a], &v[b]) {
        if less(&v[b], &v[c]) {
            b
        } else if less(&v[a], &v[c]) {
            c
        } else {
            a
        }
    } else if less(&v[a], &v[c]) {
        a
    } else if less(&v[b], &v[c]) {
        c
    } else {
        b
    };
    v.swap(result, pick);
}

fn final_insertion_sort<T: Copy, F: Fn(&T, &T) -> bool + Copy>(v: &mut [T], first: usize, last: usize, less: F) {
    if last - first > CXX_SORT_THRESHOLD {
        insertion_sort(v, first, first + CXX_SORT_THRESHOLD, less);
        for i in first + CXX_SORT_THRESHOLD..last {
            unguarded_linear_insert(v, i, less);
        }
    } else {
        insertion_sort(v, first, last, less);
    }
}

fn insertion_sort<T: Copy, F: Fn(&T, &T) -> bool + Copy>(v: &mut [T], first: usize, last: usize, less: F) {
    if first == last {
        return;
    }
    for i in first + 1..last {
        if less(&v[i], &v[first]) {
            let val = v[i];
            v.copy_within(first..i, first + 1);
            v[first] = val;
        } else {
            unguarded_linear_insert(v, i, less);
        }
    }
}

fn unguarded_linear_insert<T: Copy, F: Fn(&T, &T) -> bool + Copy>(v: &mut [T], mut last: usize, less: F) {
    let val = v[last];
    while last > 0 && less(&val, &v[last - 1]) {
        v[last] = v[last - 1];
        last -= 1;
    }
    v[last] = val;
}

fn heap_sort<T: Copy, F: Fn(&T, &T) -> bool + Copy>(v: &mut [T], first: usize, last: usize, less: F) {
    // Unreachable for detectron2's at most 23 points (the depth limit is never exhausted above
    // the threshold); a plain heap sort keeps the function total.
    let slice = &mut v[first..last];
    let n = slice.len();
    let sift = |s: &mut [T], mut root: usize, end: usize| {
        loop {
            let mut child = 2 * root + 1;
            if child >= end {
                break;
            }
            if child + 1 < end && less(&s[child], &s[child + 1]) {
                child += 1;
            }
            if less(&s[root], &s[child]) {
                s.swap(root, child);
                root = child;
            } else {
                break;
            }
        }
    };
    for start in (0..n / 2).rev() {
        sift(slice, start, n);
    }
    for end in (1..n).rev() {
        slice.swap(0, end);
        sift(slice, 0, end);
    }
}

/// A box's axis-aligned hull and the tolerance within which detectron2 could still find
/// intersection points, for the matrix's early exit.
struct Prepared {
    hull: [f32; 4],
    margin: f32,
    trig: (f32, f32),
}

impl Prepared {
    fn new(b: &Obb) -> Self {
        let hull = b.hull();
        let margin = if hull.iter().all(|v| v.is_finite()) { Self::margin_of(b) } else { f32::INFINITY };
        Self { hull, margin, trig: half_trig(b.angle) }
    }

    /// How far beyond a box detectron2 could still place an intersection point: up to 1e-5 of
    /// an edge length past an edge (t tolerance) and 1e-5 / |edge| (projection tolerance), each
    /// taken 10x, plus float noise of the coordinates. Infinite (never skip) for boxes with an
    /// edge under 1e-3 or non-finite values.
    fn margin_of(b: &Obb) -> f32 {
        let max_len = b.w.abs().max(b.h.abs());
        let min_len = b.w.abs().min(b.h.abs());
        let coord = b.cx.abs().max(b.cy.abs()) + max_len;
        let margin = 1e-4 * (1.0 + max_len) + 1e-4 / min_len + 1e-5 * coord;
        if min_len > 1e-3 && margin.is_finite() { margin } else { f32::INFINITY }
    }

    fn surely_disjoint(&self, o: &Prepared) -> bool {
        let m = self.margin.max(o.margin);
        self.hull[2] + m < o.hull[0]
            || o.hull[2] + m < self.hull[0]
            || self.hull[3] + m < o.hull[1]
            || o.hull[3] + m < self.hull[1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obb(cx: f32, cy: f32, w: f32, h: f32, a: f32) -> Obb {
        Obb::new(cx, cy, w, h, a)
    }

    #[test]
    fn contains_follows_the_rotation() {
        // A 2 x 10 box turned 90 degrees lies along x.
        let b = obb(0.0, 0.0, 2.0, 10.0, 90.0);
        assert!(b.contains(4.0, 0.5) && b.contains(0.0, 0.0) && b.contains(5.0, 1.0));
        assert!(!b.contains(0.5, 4.0) && !b.contains(5.5, 0.0));
        // At any angle, each edge's midpoint pulled 1% towards the centre is inside, pushed 1%
        // out is outside.
        for angle in [0.0, 17.0, 45.0, 123.0, 271.0] {
            let d = obb(3.0, -2.0, 2.0, 10.0, angle);
            let c = d.corners();
            for k in 0..4 {
                let (a, b) = (c[k], c[(k + 1) % 4]);
                let m = ((a.0 + b.0) / 2.0 - 3.0, (a.1 + b.1) / 2.0 + 2.0);
                assert!(d.contains(3.0 + 0.99 * m.0, -2.0 + 0.99 * m.1), "angle {angle} edge {k}");
                assert!(!d.contains(3.0 + 1.01 * m.0, -2.0 + 1.01 * m.1), "angle {angle} edge {k}");
            }
        }
    }

    fn check_iou(a: Obb, b: Obb, expected: f32) {
        let got = iou_rotated(&a, &b);
        assert!((got - expected).abs() < 1e-5, "iou({a:?}, {b:?}) = {got}, expected {expected}");
        let sym = iou_rotated(&b, &a);
        assert!((sym - expected).abs() < 1e-5, "iou({b:?}, {a:?}) = {sym}, expected {expected}");
        let m = iou_rotated_matrix(&[a], &[b]);
        assert_eq!(m[0], got, "matrix and pairwise disagree for {a:?} {b:?}");
    }

    #[test]
    fn known_overlaps() {
        // Expected values are exact geometry worked by hand.
        check_iou(obb(0., 0., 2., 2., 0.), obb(0., 0., 2., 2., 0.), 1.0);
        check_iou(obb(0., 0., 2., 2., 0.), obb(5., 0., 2., 2., 0.), 0.0);
        check_iou(obb(0., 0., 2., 2., 0.), obb(1., 0., 2., 2., 0.), 1. / 3.);
        check_iou(obb(0., 0., 2., 2., 0.), obb(0., 1., 2., 2., 0.), 1. / 3.);
        check_iou(obb(0., 0., 4., 4., 0.), obb(0., 0., 2., 2., 0.), 0.25);
        check_iou(obb(0., 0., 4., 4., 33.), obb(0.3, -0.2, 1., 1., 71.), 1. / 16.);
        check_iou(obb(0., 0., 2., 2., 0.), obb(0., 0., 2., 2., 90.), 1.0);
        check_iou(obb(0., 0., 4., 2., 0.), obb(0., 0., 2., 4., 90.), 1.0);
        check_iou(obb(0., 0., 4., 2., 0.), obb(0., 0., 4., 2., 90.), 4. / 12.);
        check_iou(obb(0., 0., 4., 2., 30.), obb(0., 0., 4., 2., 210.), 1.0);
        check_iou(obb(0., 0., 4., 2., 30.), obb(0., 0., 4., 2., -150.), 1.0);
        check_iou(obb(0., 0., 4., 2., 30.), obb(0., 0., 4., 2., 390.), 1.0);
        check_iou(obb(0., 0., 4., 2., 10.), obb(0., 0., 2., 4., -80.), 1.0);
        check_iou(obb(100., 200., 4., 2., 359.), obb(100., 200., 4., 2., -1.), 1.0);
        // A square of side 2 and itself rotated 45 degrees meet in a regular octagon of inradius 1,
        // area 8 tan(22.5) = 8 (sqrt 2 - 1); IoU = I / (8 - I).
        let octagon = 8.0 * (2f32.sqrt() - 1.0);
        check_iou(obb(0., 0., 2., 2., 0.), obb(0., 0., 2., 2., 45.), octagon / (8.0 - octagon));
        // Touching edges and corners have no area.
        check_iou(obb(0., 0., 2., 2., 0.), obb(2., 0., 2., 2., 0.), 0.0);
        check_iou(obb(0., 0., 2., 2., 0.), obb(2., 2., 2., 2., 0.), 0.0);
        // Degenerate boxes (area < 1e-14) give 0, as detectron2.
        check_iou(obb(0., 0., 0., 2., 0.), obb(0., 0., 2., 2., 0.), 0.0);
        check_iou(obb(0., 0., 2., 2., 0.), obb(0., 0., 2., 0., 17.), 0.0);
        // Far from the origin the centre shift keeps precision.
        check_iou(obb(10000., 10000., 2., 2., 0.), obb(10001., 10000., 2., 2., 0.), 1. / 3.);
        // A thin box across a square: I = 2 * 0.5, union = 4 + 3 * 0.5 - 1.
        check_iou(obb(0., 0., 2., 2., 0.), obb(0., 0., 3., 0.5, 0.), 1. / 4.5);
        check_iou(obb(0., 0., 2., 2., 0.), obb(0., 0., 0.5, 3., 90.), 1. / 4.5);
    }

    #[test]
    fn geometry_helpers() {
        let b = obb(10., 20., 4., 2., 90.);
        let c = b.corners();
        // Angle 90: offset (dx, dy) maps to (dy, -dx); corner 0 offset (2, 1) -> (1, -2).
        assert!((c[0].0 - 11.).abs() < 1e-5 && (c[0].1 - 18.).abs() < 1e-5, "{c:?}");
        let hull = b.hull();
        assert!((hull[0] - 9.).abs() < 1e-5 && (hull[1] - 18.).abs() < 1e-5);
        assert!((hull[2] - 11.).abs() < 1e-5 && (hull[3] - 22.).abs() < 1e-5);
        assert_eq!(b.area(), 8.0);
        assert_eq!(Obb::from_array(b.to_array()), b);
        assert_eq!(Obb::from_xywh_aabb([1., 2., 4., 6.]), obb(3., 5., 4., 6., 0.));
        // Counter-clockwise as displayed (y down): rotating by +30 moves the "up" corner to the left.
        let up = obb(0., 0., 0., 2., 30.).corners()[1];
        assert!(up.0 < 0.0 && up.1 < 0.0, "{up:?}");
    }

    #[test]
    fn aabb_iou_like_pycocotools() {
        let a = [0., 0., 2., 2.];
        assert_eq!(iou_aabb(&a, &a, false), 1.0);
        assert!((iou_aabb(&a, &[1., 0., 2., 2.], false) - 1. / 3.).abs() < 1e-15);
        assert_eq!(iou_aabb(&a, &[2., 0., 2., 2.], false), 0.0);
        // Crowd: intersection over the detection's area.
        assert!((iou_aabb(&[1., 0., 2., 2.], &[0., 0., 10., 10.], true) - 1.0).abs() < 1e-15);
        assert!((iou_aabb(&[9., 0., 2., 2.], &[0., 0., 10., 10.], true) - 0.5).abs() < 1e-15);
        let m = iou_aabb_matrix(&[a, [1., 0., 2., 2.]], &[a], &[false]);
        assert_eq!(m.len(), 2);
        assert_eq!(m[0], 1.0);
    }

    #[test]
    fn matrix_matches_pairwise_on_near_touching_boxes() {
        let mut boxes = Vec::new();
        for i in 0..40 {
            let f = i as f32;
            boxes.push(obb(f * 2.0, (f * 0.37).sin() * 3.0, 2.0 + (f * 0.1).cos(), 1.0 + f * 0.05, f * 17.0));
            boxes.push(obb(f * 2.0 + 2.0, 0.0, 2.0, 2.0, 0.0));
        }
        let m = iou_rotated_matrix(&boxes, &boxes);
        for (i, a) in boxes.iter().enumerate() {
            for (j, b) in boxes.iter().enumerate() {
                assert_eq!(m[i * boxes.len() + j], iou_rotated(a, b), "pair {i} {j}");
            }
        }
    }

    #[test]
    fn early_exit_never_changes_the_result() {
        // Pairs from overlapping to just apart (touching edges, gaps around the tolerances), small
        // and large: the circle and hull exits must agree with the full algorithm bit for bit.
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f32 / (1u64 << 53) as f32
        };
        for i in 0..20_000 {
            let scale = [0.002f32, 0.05, 1.0, 30.0, 300.0][i % 5];
            let a =
                obb(next() * 1000.0, next() * 1000.0, scale * (0.2 + next()), scale * (0.2 + next()), next() * 360.0);
            let reach = 0.5 * (a.w.hypot(a.h)) * (0.5 + 2.0 * next());
            let dir = next() * std::f32::consts::TAU;
            let b = obb(
                a.cx + reach * dir.cos(),
                a.cy + reach * dir.sin(),
                scale * (0.2 + next()),
                scale * (0.2 + next()),
                [0.0, 90.0, next() * 360.0][i % 3],
            );
            let full = iou_rotated_with_trig(&a, &b, half_trig(a.angle), half_trig(b.angle));
            assert_eq!(iou_rotated(&a, &b).to_bits(), full.to_bits(), "{a:?} {b:?}");
            assert_eq!(iou_rotated_matrix(&[a], &[b])[0].to_bits(), full.to_bits(), "{a:?} {b:?}");
        }
        // Exactly touching axis-aligned squares (edge and corner contact).
        for (a, b) in
            [(obb(0., 0., 2., 2., 0.), obb(2., 0., 2., 2., 0.)), (obb(0., 0., 2., 2., 0.), obb(2., 2., 2., 2., 0.))]
        {
            let full = iou_rotated_with_trig(&a, &b, half_trig(a.angle), half_trig(b.angle));
            assert_eq!(iou_rotated(&a, &b).to_bits(), full.to_bits());
        }
    }

    #[test]
    fn portable_build_matches_the_dispatched_one() {
        // The AVX2 build (chosen on this CPU when it has AVX2) and the baseline build of the
        // same code must agree bit for bit; the fixtures pin the dispatched one to detectron2.
        let mut seed = 7u64;
        let mut next = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        for i in 0..20_000 {
            let a = obb(next() * 40.0, next() * 40.0, 1.0 + next() * 30.0, 1.0 + next() * 30.0, next() * 720.0 - 360.0);
            let mut b = obb(
                a.cx + next() * 20.0 - 10.0,
                a.cy + next() * 20.0 - 10.0,
                1.0 + next() * 30.0,
                1.0 + next() * 30.0,
                next() * 720.0 - 360.0,
            );
            if i % 4 == 0 {
                // Shared edges and corners (collinear and duplicate points).
                b = obb(a.cx + a.w, a.cy, a.w, a.h * (1.0 + (i % 3) as f32), a.angle + 90.0 * (i % 5) as f32);
            }
            let (ta, tb) = (half_trig(a.angle), half_trig(b.angle));
            assert_eq!(
                iou_rotated_core(&a, &b, ta, tb).to_bits(),
                iou_rotated_with_trig(&a, &b, ta, tb).to_bits(),
                "{a:?} {b:?}"
            );
        }
    }

    #[test]
    fn fast_trig_matches_libm() {
        // The estimate must stay well inside TRIG_ERR of libm (the margin the rounding check
        // relies on), and the float results must be libm's exactly.
        let mut worst = 0.0f64;
        let mut check = |angle: f32| {
            let theta = f64::from(angle) * 0.01745329251;
            if theta.abs() <= 64.0 {
                let (c, s) = cos_sin_near(theta);
                worst = worst.max((c - theta.cos()).abs()).max((s - theta.sin()).abs());
            }
            let (c32, s32) = cos_sin_as_f32(theta);
            assert_eq!(c32.to_bits(), (theta.cos() as f32).to_bits(), "cos {angle}");
            assert_eq!(s32.to_bits(), (theta.sin() as f32).to_bits(), "sin {angle}");
        };
        let mut seed = 3u64;
        for _ in 0..1_000_000 {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            check(((seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 7200.0);
        }
        for i in -72_000..=72_000 {
            check(i as f32 * 0.01);
        }
        for a in [0.0, -0.0, 90.0, -90.0, 180.0, 270.0, 1e-30, -1e-30, 3666.0, 1e6, -1e30] {
            check(a);
        }
        for a in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let theta = f64::from(a) * 0.01745329251;
            assert!(cos_sin_as_f32(theta).0.is_nan() && cos_sin_as_f32(theta).1.is_nan());
        }
        assert!(worst <= TRIG_ERR / 4.0, "max |estimate - libm| = {worst:e}");
    }

    #[test]
    fn float_thresholds_match_the_double_tests() {
        // Each float constant must split the floats exactly where detectron2's double test does.
        for (v, c) in [(-EPS, T_LO), (1e-14, DET_MIN), (1e-6, next_down(COLLINEAR))] {
            assert!(f64::from(c) <= v && f64::from(next_up(c)) > v, "{v} {c}");
        }
        let v = 1.0 + EPS;
        assert!(f64::from(T_HI) >= v && f64::from(next_down(T_HI)) < v);
    }

    #[test]
    fn cxx_sort_sorts_consistent_orders() {
        let mut v: Vec<i32> = (0..40).map(|i| (i * 7919) % 101).collect();
        let mut expected = v.clone();
        expected.sort();
        cxx_sort(&mut v, 0, |a, b| a < b);
        assert_eq!(v, expected);
        let mut w: Vec<i32> = (0..23).rev().collect();
        cxx_sort(&mut w, 1, |a, b| a < b);
        assert_eq!(w[0], 22);
        assert!(w[1..].windows(2).all(|p| p[0] <= p[1]));
    }
}
