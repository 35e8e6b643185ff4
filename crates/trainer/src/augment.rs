//! Training augmentation on prepared frames: random flips with box transforms, random scale and
//! random crop (the paper's augmentation), plus optional random rotations about the image
//! centre (quarter turns, or any angle in a range), applied jointly to the radar plane, the BEV
//! planes and the oriented boxes.

use std::borrow::Cow;

use coco_eval::obb::Obb;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::TrainError;

/// Augmentation settings. The paper names random flips, random scaling and random cropping
/// without parameters; the ranges below are radfuse's choice (docs/TRAINING.md).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AugmentConfig {
    /// Probability of a left-right flip (x -> W - x, angle -> -angle; detectron2 HFlipTransform).
    #[serde(default = "half")]
    pub hflip_prob: f64,
    /// Probability of an up-down flip (y -> H - y, angle -> 180 - angle). The radar sees all
    /// around the vehicle, so an up-down flip is as plausible as a left-right one.
    #[serde(default = "half")]
    pub vflip_prob: f64,
    /// Scale factor drawn uniformly from this range (1.0, 1.0 disables scaling).
    #[serde(default = "default_scale")]
    pub scale_range: (f64, f64),
    /// Rotation about the image centre, degrees counter-clockwise as displayed, drawn uniformly
    /// from this range ((0, 0) disables it; not in the paper). On a whole prepared frame the
    /// centre is the sensor, so a rotation is the same scene seen with another ego heading:
    /// it shows the detector every orientation of traffic (crossing roads at junctions) that a
    /// training set driven mostly along one road direction lacks.
    #[serde(default)]
    pub rotate_range: (f64, f64),
    /// Probability of a quarter turn about the image centre, +90 or -90 degrees with equal odds,
    /// on top of `rotate_range` (0 disables it; not in the paper). Exact on square images
    /// (pixel centres land on pixel centres, no interpolation): it turns traffic along the road
    /// into crossing traffic, which junction scenes have and most training roads lack.
    #[serde(default)]
    pub quarter_turn_prob: f64,
    /// Random crops of a frame with objects contain at least one object's centre (mmdetection's
    /// `RandomCrop(allow_negative_crop=False)`): pick an object, then an offset uniformly among
    /// those that keep its centre inside. Without it, small crops of sparse RADIATE frames are
    /// mostly empty.
    #[serde(default = "yes")]
    pub crop_contains_object: bool,
}

fn yes() -> bool {
    true
}

fn half() -> f64 {
    0.5
}
fn default_scale() -> (f64, f64) {
    (0.9, 1.1)
}

impl AugmentConfig {
    /// Checks every value: probabilities in [0, 1], a scale range `0 < lo <= hi <= 10`, a
    /// rotation range `lo <= hi` within +-360 degrees, all finite; the error names the key.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |key: &str, value: String, expected: &str| {
            Err(TrainError::Config(format!("augment.{key} = {value}: expected {expected}")))
        };
        for (key, p) in [
            ("hflip_prob", self.hflip_prob),
            ("vflip_prob", self.vflip_prob),
            ("quarter_turn_prob", self.quarter_turn_prob),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return bad(key, p.to_string(), "a probability in [0, 1]");
            }
        }
        let (lo, hi) = self.scale_range;
        if !(lo > 0.0 && lo <= hi && hi <= 10.0) {
            return bad("scale_range", format!("[{lo}, {hi}]"), "0 < min <= max <= 10");
        }
        let (lo, hi) = self.rotate_range;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi && lo >= -360.0 && hi <= 360.0) {
            return bad("rotate_range", format!("[{lo}, {hi}]"), "min <= max within +-360 degrees");
        }
        Ok(())
    }
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            hflip_prob: half(),
            vflip_prob: half(),
            scale_range: default_scale(),
            rotate_range: (0.0, 0.0),
            quarter_turn_prob: 0.0,
            crop_contains_object: true,
        }
    }
}

/// A frame in training form: one radar plane and the BEV planes, channel-planar, with its boxes.
/// The planes are borrowed from the memory-mapped prepared set on the way in and owned on the
/// way out.
#[derive(Clone, Debug)]
pub struct Sample<'a> {
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// Radar plane, (H, W) u8.
    pub radar: Cow<'a, [u8]>,
    /// BEV planes, (3, H, W) u8 (occupancy, height, intensity); empty for radar-only data.
    pub bev: Cow<'a, [u8]>,
    /// Oriented boxes in this sample's pixels.
    pub boxes: Vec<Obb>,
    /// Class index of each box.
    pub classes: Vec<u32>,
}

/// Draws an augmentation and applies it, producing an `out_w x out_h` sample: flip, rotate
/// about the image centre, scale by `s`, then a random crop (zero padding where the scaled
/// image is smaller). Boxes whose centre leaves the crop are dropped. Without scaling the crop
/// offsets are whole pixels (detectron2's `RandomCrop` draws integers), so flips, quarter turns
/// and crops copy pixels exactly, as the test images are seen, with no resampling blur.
pub fn augment<R: Rng>(
    sample: &Sample<'_>,
    out_w: usize,
    out_h: usize,
    cfg: &AugmentConfig,
    rng: &mut R,
) -> Sample<'static> {
    let hflip = rng.random_bool(cfg.hflip_prob.clamp(0.0, 1.0));
    let vflip = rng.random_bool(cfg.vflip_prob.clamp(0.0, 1.0));
    let (lo, hi) = cfg.scale_range;
    let scale = if hi > lo { rng.random_range(lo..hi) } else { lo };
    let (rlo, rhi) = cfg.rotate_range;
    let mut rotate = if rhi > rlo { rng.random_range(rlo..rhi) } else { rlo };
    if rng.random_bool(cfg.quarter_turn_prob.clamp(0.0, 1.0)) {
        rotate += if rng.random_bool(0.5) { 90.0 } else { -90.0 };
    }
    let scaled_w = sample.width as f64 * scale;
    let scaled_h = sample.height as f64 * scale;
    let max_ox = (scaled_w - out_w as f64).max(0.0);
    let max_oy = (scaled_h - out_h as f64).max(0.0);
    let whole_pixels = scale == 1.0;
    // Offsets in [lo, hi] along one axis; `centre` (scaled pixels) narrows them to those that
    // keep that point inside the crop. Whole pixels when `whole_pixels`.
    let draw = |rng: &mut R, max_o: f64, scaled: f64, out: usize, centre: Option<f64>| -> f64 {
        if max_o <= 0.0 {
            let o = (scaled - out as f64) / 2.0;
            return if whole_pixels { o.floor() } else { o };
        }
        let (mut lo, mut hi) = (0.0, max_o);
        if let Some(c) = centre {
            let (l, h) = ((c - out as f64 + 1e-3).max(0.0), c.min(max_o));
            if l < h {
                (lo, hi) = (l, h);
            }
        }
        if whole_pixels {
            // Integers o with lo <= o < hi (the centre stays inside); lo itself if none.
            let (a, b) = (lo.ceil(), (hi - 1e-9).floor());
            return if a <= b { rng.random_range(a as i64..=b as i64) as f64 } else { lo.ceil().min(max_o.floor()) };
        }
        rng.random_range(lo..hi)
    };
    let centre = if cfg.crop_contains_object && !sample.boxes.is_empty() {
        let b = &sample.boxes[rng.random_range(0..sample.boxes.len())];
        let probe = Affine { hflip, vflip, rotate, scale, ox: 0.0, oy: 0.0 }.map_box(b, sample.width, sample.height);
        Some((probe.cx as f64, probe.cy as f64))
    } else {
        None
    };
    let ox = draw(rng, max_ox, scaled_w, out_w, centre.map(|c| c.0));
    let oy = draw(rng, max_oy, scaled_h, out_h, centre.map(|c| c.1));
    let t = Affine { hflip, vflip, rotate, scale, ox, oy };
    apply(sample, out_w, out_h, &t)
}

/// Flip, rotation, scale and offset of one augmentation: output pixel (u, v) shows the flipped,
/// rotated, scaled input at (u + ox, v + oy). Coordinates are continuous pixels (pixel `i` spans
/// `[i, i + 1)`), as the boxes.
#[derive(Clone, Copy, Debug)]
pub struct Affine {
    pub hflip: bool,
    pub vflip: bool,
    /// Degrees counter-clockwise as displayed, about the input image centre (after the flips).
    pub rotate: f64,
    pub scale: f64,
    pub ox: f64,
    pub oy: f64,
}

impl Affine {
    /// The identity-resampling centre crop (or pad) to `out_w x out_h`.
    #[cfg(test)]
    pub fn centre(width: usize, height: usize, out_w: usize, out_h: usize) -> Self {
        Self {
            hflip: false,
            vflip: false,
            rotate: 0.0,
            scale: 1.0,
            ox: (width as f64 - out_w as f64) / 2.0,
            oy: (height as f64 - out_h as f64) / 2.0,
        }
    }

    /// Maps an input box into output pixels.
    pub fn map_box(&self, b: &Obb, width: usize, height: usize) -> Obb {
        let mut cx = b.cx as f64;
        let mut cy = b.cy as f64;
        let mut angle = b.angle as f64;
        if self.hflip {
            cx = width as f64 - cx;
            angle = -angle;
        }
        if self.vflip {
            cy = height as f64 - cy;
            angle = 180.0 - angle;
        }
        if self.rotate != 0.0 {
            (cx, cy) = rotate_about_centre(cx, cy, width, height, self.rotate);
            angle += self.rotate;
        }
        Obb {
            cx: (cx * self.scale - self.ox) as f32,
            cy: (cy * self.scale - self.oy) as f32,
            w: (b.w as f64 * self.scale) as f32,
            h: (b.h as f64 * self.scale) as f32,
            angle: wrap_degrees(angle) as f32,
        }
    }
}

/// `(x, y)` (continuous pixels, y down) rotated by `degrees` counter-clockwise as displayed
/// about the centre of a `width x height` image: a direction at angle `a`, `(cos a, -sin a)`,
/// goes to `a + degrees`.
fn rotate_about_centre(x: f64, y: f64, width: usize, height: usize, degrees: f64) -> (f64, f64) {
    Rotation::new(degrees, width, height).apply(x, y)
}

/// A rotation about an image centre with its sine and cosine computed once (the per-pixel loop
/// of [`apply`] would otherwise pay a `sin_cos` per pixel). Multiples of 90 degrees get exact
/// 0 / +-1 coefficients, so quarter turns move pixel centres onto pixel centres.
#[derive(Clone, Copy)]
struct Rotation {
    s: f64,
    c: f64,
    mx: f64,
    my: f64,
}

impl Rotation {
    fn new(degrees: f64, width: usize, height: usize) -> Self {
        let quarter = degrees / 90.0;
        let (s, c) = if quarter == quarter.round() {
            [(0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0)][(quarter as i64).rem_euclid(4) as usize]
        } else {
            degrees.to_radians().sin_cos()
        };
        Self { s, c, mx: width as f64 / 2.0, my: height as f64 / 2.0 }
    }

    fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.mx, y - self.my);
        (self.mx + dx * self.c + dy * self.s, self.my - dx * self.s + dy * self.c)
    }
}

/// Angle wrapped to [-180, 180).
fn wrap_degrees(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

/// Applies `t` to `sample`. Radar is resampled bilinearly; BEV planes by nearest neighbour so
/// occupancy stays binary and maxima stay maxima.
pub fn apply(sample: &Sample<'_>, out_w: usize, out_h: usize, t: &Affine) -> Sample<'static> {
    let (w, h) = (sample.width, sample.height);
    let plane = w * h;
    let out_plane = out_w * out_h;
    let mut radar = vec![0u8; out_plane];
    let n_bev = sample.bev.len() / plane.max(1);
    let mut bev = vec![0u8; n_bev * out_plane];
    let map = SourceMap::new(t, w, h);
    // Whole-pixel offsets, no scaling and a multiple of 90 degrees (on the square prepared
    // images): every output pixel centre lands on an input pixel centre, so the radar is copied
    // (what bilinear sampling gives there) instead of interpolated.
    let exact = t.scale == 1.0
        && t.ox.fract() == 0.0
        && t.oy.fract() == 0.0
        && t.rotate.rem_euclid(90.0) == 0.0
        && (t.rotate.rem_euclid(180.0) == 0.0 || w == h);
    if exact {
        // The map is then integer and affine: source = origin + u * du + v * dv, with each
        // step one of (+-1, 0), (0, +-1). Walking it with integer steps gives the pixels the
        // per-pixel rounding gives (`exact_per_pixel`; test
        // `exact_copies_walk_the_pixels_rounding_picks`), one clipped run per output row and
        // plane: a slice copy when the row runs along the source's rows.
        let at = |u: usize, v: usize| {
            let (x, y) = map.at(u, v);
            (x.round() as i64, y.round() as i64)
        };
        let origin = at(0, 0);
        let (du, dv) = ((at(1, 0).0 - origin.0, at(1, 0).1 - origin.1), (at(0, 1).0 - origin.0, at(0, 1).1 - origin.1));
        debug_assert!(du.0.abs() + du.1.abs() == 1 && dv.0.abs() + dv.1.abs() == 1, "unit steps {du:?} {dv:?}");
        let planes = std::iter::once((&sample.radar[..], &mut radar[..]))
            .chain(sample.bev.chunks_exact(plane).zip(bev.chunks_exact_mut(out_plane)));
        for (src, dst) in planes {
            for v in 0..out_h {
                let (x0, y0) = (origin.0 + dv.0 * v as i64, origin.1 + dv.1 * v as i64);
                let (xs, xe) = inside_run(x0, du.0, w, out_w);
                let (ys, ye) = inside_run(y0, du.1, h, out_w);
                let (lo, hi) = (xs.max(ys), xe.min(ye));
                if lo >= hi {
                    continue;
                }
                let row = &mut dst[v * out_w..][lo..hi];
                let first = (y0 + du.1 * lo as i64) as usize * w + (x0 + du.0 * lo as i64) as usize;
                let step = du.1 * w as i64 + du.0;
                if step == 1 {
                    row.copy_from_slice(&src[first..first + row.len()]);
                } else {
                    for (k, out) in row.iter_mut().enumerate() {
                        *out = src[(first as i64 + step * k as i64) as usize];
                    }
                }
            }
        }
    } else {
        for v in 0..out_h {
            for u in 0..out_w {
                let (sx_f, sy_f) = map.at(u, v);
                let o = v * out_w + u;
                radar[o] = bilinear(&sample.radar, w, h, sx_f, sy_f);
                let (nx, ny) = (sx_f.round(), sy_f.round());
                if n_bev > 0 && nx >= 0.0 && ny >= 0.0 && (nx as usize) < w && (ny as usize) < h {
                    let i = ny as usize * w + nx as usize;
                    for c in 0..n_bev {
                        bev[c * out_plane + o] = sample.bev[c * plane + i];
                    }
                }
            }
        }
    }
    let mut boxes = Vec::with_capacity(sample.boxes.len());
    let mut classes = Vec::with_capacity(sample.boxes.len());
    for (b, &c) in sample.boxes.iter().zip(&sample.classes) {
        let m = t.map_box(b, w, h);
        if m.cx >= 0.0 && m.cy >= 0.0 && m.cx < out_w as f32 && m.cy < out_h as f32 {
            boxes.push(m);
            classes.push(c);
        }
    }
    Sample { width: out_w, height: out_h, radar: radar.into(), bev: bev.into(), boxes, classes }
}

/// Where `t` takes each output pixel from in a `w x h` input: the continuous source position
/// (pixel centres at integers) of output pixel (u, v), through the inverse scale and rotation,
/// then the flips undone. The one statement of that map, for [`apply`] and
/// [`exact_per_pixel`].
struct SourceMap<'a> {
    t: &'a Affine,
    inv: f64,
    inverse: Option<Rotation>,
    w: usize,
    h: usize,
}

impl<'a> SourceMap<'a> {
    fn new(t: &'a Affine, w: usize, h: usize) -> Self {
        Self { t, inv: 1.0 / t.scale, inverse: (t.rotate != 0.0).then(|| Rotation::new(-t.rotate, w, h)), w, h }
    }

    fn at(&self, u: usize, v: usize) -> (f64, f64) {
        let t = self.t;
        let (rx, ry) = ((u as f64 + 0.5 + t.ox) * self.inv, (v as f64 + 0.5 + t.oy) * self.inv);
        let (fx, fy) = self.inverse.map_or((rx, ry), |r| r.apply(rx, ry));
        (if t.hflip { self.w as f64 - fx } else { fx } - 0.5, if t.vflip { self.h as f64 - fy } else { fy } - 0.5)
    }
}

/// The outputs `u` in `[0, m)` whose source coordinate `a + d * u` (`d` in -1, 0, 1) lies in
/// `[0, n)`, as a half-open run `(lo, hi)` (empty when `lo >= hi`).
fn inside_run(a: i64, d: i64, n: usize, m: usize) -> (usize, usize) {
    let (n, m) = (n as i64, m as i64);
    let (lo, hi) = match d {
        0 if (0..n).contains(&a) => (0, m),
        0 => (0, 0),
        1 => (-a, n - a),
        _ => (a - n + 1, a + 1),
    };
    (lo.clamp(0, m) as usize, hi.clamp(0, m) as usize)
}

/// The rule [`apply`]'s exact path walks with integer steps, computed per pixel as `apply` did
/// before session 35: each output pixel takes the input pixel nearest its source position
/// ([`SourceMap`]), 0 outside. Returns the radar plane and the BEV planes. The reference of the tests and of the
/// `augment_exact` benchmark (benches/augment.rs); valid only for the transforms `apply` copies
/// exactly (no scaling, whole-pixel offsets, quarter turns on square frames).
#[doc(hidden)]
pub fn exact_per_pixel(sample: &Sample<'_>, out_w: usize, out_h: usize, t: &Affine) -> (Vec<u8>, Vec<u8>) {
    let (w, h) = (sample.width, sample.height);
    let (plane, out_plane) = (w * h, out_w * out_h);
    let n_bev = sample.bev.len() / plane.max(1);
    let (mut radar, mut bev) = (vec![0u8; out_plane], vec![0u8; n_bev * out_plane]);
    let map = SourceMap::new(t, w, h);
    for v in 0..out_h {
        for u in 0..out_w {
            let (sx, sy) = map.at(u, v);
            let (sx, sy) = (sx.round(), sy.round());
            if sx >= 0.0 && sy >= 0.0 && (sx as usize) < w && (sy as usize) < h {
                let (o, i) = (v * out_w + u, sy as usize * w + sx as usize);
                radar[o] = sample.radar[i];
                for c in 0..n_bev {
                    bev[c * out_plane + o] = sample.bev[c * plane + i];
                }
            }
        }
    }
    (radar, bev)
}

/// Bilinear sample of a u8 plane at (x, y) (pixel centres at integers), 0 outside.
fn bilinear(img: &[u8], w: usize, h: usize, x: f64, y: f64) -> u8 {
    if x <= -1.0 || y <= -1.0 || x >= w as f64 || y >= h as f64 {
        return 0;
    }
    let x0 = x.floor();
    let y0 = y.floor();
    let fx = x - x0;
    let fy = y - y0;
    let px = |xi: f64, yi: f64| -> f64 {
        if xi < 0.0 || yi < 0.0 || xi >= w as f64 || yi >= h as f64 {
            0.0
        } else {
            img[yi as usize * w + xi as usize] as f64
        }
    };
    let top = px(x0, y0) * (1.0 - fx) + px(x0 + 1.0, y0) * fx;
    let bottom = px(x0, y0 + 1.0) * (1.0 - fx) + px(x0 + 1.0, y0 + 1.0) * fx;
    (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_with_dot(w: usize, h: usize, x: usize, y: usize, b: Obb) -> Sample<'static> {
        let mut radar = vec![0u8; w * h];
        radar[y * w + x] = 200;
        let mut bev = vec![0u8; 3 * w * h];
        bev[y * w + x] = 255;
        Sample { width: w, height: h, radar: radar.into(), bev: bev.into(), boxes: vec![b], classes: vec![0] }
    }

    fn argmax(plane: &[u8], w: usize) -> (usize, usize) {
        let i = plane.iter().enumerate().max_by_key(|(_, v)| **v).unwrap().0;
        (i % w, i / w)
    }

    #[test]
    fn exact_copies_walk_the_pixels_rounding_picks() {
        // The integer walk of `apply`'s exact path against the per-pixel rule it replaces
        // (`exact_per_pixel`), for every flip, every quarter turn and crops inside, across and
        // beyond the frame.
        let (w, h) = (12, 12);
        let radar: Vec<u8> = (0..w * h).map(|i| (i * 37 % 251 + 1) as u8).collect();
        let bev: Vec<u8> = (0..2 * w * h).map(|i| (i * 13 % 241 + 1) as u8).collect();
        let s = Sample { width: w, height: h, radar: radar.into(), bev: bev.into(), boxes: vec![], classes: vec![] };
        for (out_w, out_h) in [(5, 7), (12, 12), (16, 14)] {
            for rotate in [0.0, 90.0, -90.0, 180.0] {
                for (ox, oy) in [(0.0, 0.0), (3.0, 5.0), (-4.0, 2.0), (9.0, -3.0)] {
                    for (hflip, vflip) in [(false, false), (true, false), (false, true), (true, true)] {
                        let t = Affine { hflip, vflip, rotate, scale: 1.0, ox, oy };
                        let out = apply(&s, out_w, out_h, &t);
                        let (radar, bev) = exact_per_pixel(&s, out_w, out_h, &t);
                        assert_eq!(&out.radar[..], &radar[..], "{t:?}");
                        assert_eq!(&out.bev[..], &bev[..], "{t:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn unscaled_crops_copy_whole_pixels_exactly() {
        use rand::SeedableRng;
        // A 32x32 frame of scattered 0 / 200 pixels, one box; flips and quarter turns on, no
        // scaling. Interpolation at a sub-pixel offset would give values in between.
        let (w, h) = (32, 32);
        let radar: Vec<u8> = (0..w * h).map(|i| if i * 7919 % 13 < 6 { 200 } else { 0 }).collect();
        let bev: Vec<u8> = (0..3 * w * h).map(|i| (i * 13 % 241) as u8).collect();
        let b = Obb { cx: 12.5, cy: 20.5, w: 4.0, h: 2.0, angle: 0.0 };
        let s = Sample {
            width: w,
            height: h,
            radar: radar.clone().into(),
            bev: bev.into(),
            boxes: vec![b],
            classes: vec![0],
        };
        let cfg = AugmentConfig { scale_range: (1.0, 1.0), quarter_turn_prob: 0.5, ..AugmentConfig::default() };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..50 {
            let out = augment(&s, 16, 16, &cfg, &mut rng);
            // Every output value is an input pixel's (nothing interpolated) ...
            assert!(out.radar.iter().all(|&v| v == 0 || v == 200));
            // ... and the box keeps its centre on a pixel centre, inside the crop.
            assert_eq!(out.boxes.len(), 1, "the crop keeps the object's centre");
            let c = out.boxes[0];
            assert!((c.cx - 0.5).fract() == 0.0 && (c.cy - 0.5).fract() == 0.0, "{c:?}");
        }
        // Without rotation or flips, the crop is the source window itself.
        let plain =
            AugmentConfig { hflip_prob: 0.0, vflip_prob: 0.0, scale_range: (1.0, 1.0), ..AugmentConfig::default() };
        for _ in 0..20 {
            let out = augment(&s, 16, 16, &plain, &mut rng);
            let c = out.boxes[0];
            let (ox, oy) = ((b.cx - c.cx) as usize, (b.cy - c.cy) as usize);
            for v in 0..16 {
                assert_eq!(&out.radar[v * 16..][..16], &radar[(v + oy) * w + ox..][..16]);
            }
        }
    }

    #[test]
    fn identity_keeps_pixels_and_boxes() {
        let b = Obb { cx: 5.5, cy: 3.5, w: 2.0, h: 4.0, angle: 30.0 };
        let s = sample_with_dot(16, 8, 5, 3, b);
        let out = apply(&s, 16, 8, &Affine::centre(16, 8, 16, 8));
        assert_eq!(out.radar, s.radar);
        assert_eq!(out.bev, s.bev);
        assert_eq!(out.boxes, s.boxes);
    }

    #[test]
    fn hflip_moves_pixels_and_boxes_together() {
        // Pixel 5 (centre 5.5) maps to 16 - 5.5 = 10.5, i.e. pixel 10.
        let b = Obb { cx: 5.5, cy: 3.5, w: 2.0, h: 4.0, angle: 30.0 };
        let s = sample_with_dot(16, 8, 5, 3, b);
        let t = Affine { hflip: true, ..Affine::centre(16, 8, 16, 8) };
        let out = apply(&s, 16, 8, &t);
        assert_eq!(argmax(&out.radar, 16), (10, 3));
        assert_eq!(argmax(&out.bev[..128], 16), (10, 3));
        assert_eq!(out.boxes[0], Obb { cx: 10.5, cy: 3.5, w: 2.0, h: 4.0, angle: -30.0 });
    }

    #[test]
    fn vflip_maps_heading() {
        let b = Obb { cx: 5.5, cy: 2.5, w: 2.0, h: 4.0, angle: 30.0 };
        let s = sample_with_dot(16, 8, 5, 2, b);
        let t = Affine { vflip: true, ..Affine::centre(16, 8, 16, 8) };
        let out = apply(&s, 16, 8, &t);
        assert_eq!(argmax(&out.radar, 16), (5, 5));
        assert_eq!(out.boxes[0], Obb { cx: 5.5, cy: 5.5, w: 2.0, h: 4.0, angle: 150.0 });
    }

    #[test]
    fn flipped_box_corners_are_the_mirrored_corners() {
        // The set of corners after an hflip equals the mirror image of the original corners.
        let b = Obb { cx: 7.0, cy: 4.0, w: 3.0, h: 6.0, angle: 25.0 };
        let t = Affine { hflip: true, ..Affine::centre(16, 8, 16, 8) };
        let m = t.map_box(&b, 16, 8);
        let mut want: Vec<(f32, f32)> = b.corners().iter().map(|&(x, y)| (16.0 - x, y)).collect();
        let mut got = m.corners().to_vec();
        let key = |p: &(f32, f32)| ((p.0 * 1000.0).round() as i64, (p.1 * 1000.0).round() as i64);
        want.sort_by_key(key);
        got.sort_by_key(key);
        for (g, w) in got.iter().zip(&want) {
            assert!((g.0 - w.0).abs() < 1e-4 && (g.1 - w.1).abs() < 1e-4, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn rotation_moves_pixels_and_boxes_together() {
        // 16x16, centre (8, 8). Pixel (11, 4) has centre (11.5, 4.5): 3.5 right of and 3.5 above
        // the centre. A quarter turn counter-clockwise as displayed puts it 3.5 left of and 3.5
        // above the centre, (4.5, 4.5), i.e. pixel (4, 4); the box's angle grows by 90.
        let b = Obb { cx: 11.5, cy: 4.5, w: 2.0, h: 4.0, angle: 10.0 };
        let s = sample_with_dot(16, 16, 11, 4, b);
        let t = Affine { rotate: 90.0, ..Affine::centre(16, 16, 16, 16) };
        let out = apply(&s, 16, 16, &t);
        assert_eq!(argmax(&out.radar, 16), (4, 4));
        assert_eq!(argmax(&out.bev[..256], 16), (4, 4));
        let m = out.boxes[0];
        assert!((m.cx - 4.5).abs() < 1e-5 && (m.cy - 4.5).abs() < 1e-5, "{m:?}");
        assert_eq!((m.w, m.h), (2.0, 4.0));
        assert!((m.angle - 100.0).abs() < 1e-4, "{m:?}");
    }

    #[test]
    fn rotated_box_corners_are_the_rotated_corners() {
        // Any angle, with a flip first: the mapped box's corners are the original corners put
        // through the same point map.
        let b = Obb { cx: 7.0, cy: 5.0, w: 3.0, h: 6.0, angle: 25.0 };
        let t = Affine { hflip: true, rotate: -37.0, ..Affine::centre(20, 12, 20, 12) };
        let m = t.map_box(&b, 20, 12);
        let mut want: Vec<(f32, f32)> = b
            .corners()
            .iter()
            .map(|&(x, y)| {
                let (x, y) = rotate_about_centre(20.0 - x as f64, y as f64, 20, 12, -37.0);
                (x as f32, y as f32)
            })
            .collect();
        let mut got = m.corners().to_vec();
        let key = |p: &(f32, f32)| ((p.0 * 100.0).round() as i64, (p.1 * 100.0).round() as i64);
        want.sort_by_key(key);
        got.sort_by_key(key);
        for (g, w) in got.iter().zip(&want) {
            assert!((g.0 - w.0).abs() < 1e-3 && (g.1 - w.1).abs() < 1e-3, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn quarter_turns_are_exact_and_keep_boxes_on_their_pixels() {
        use rand::SeedableRng;
        // A 2x4 box (long along y) around a bright 2x4 patch of an 8x8 image.
        let b = Obb { cx: 3.0, cy: 4.0, w: 2.0, h: 4.0, angle: 0.0 };
        let mut s = sample_with_dot(8, 8, 2, 2, b);
        for y in 2..6 {
            for x in 2..4 {
                s.radar.to_mut()[y * 8 + x] = 200;
            }
        }
        let cfg = AugmentConfig {
            hflip_prob: 0.0,
            vflip_prob: 0.0,
            scale_range: (1.0, 1.0),
            quarter_turn_prob: 1.0,
            ..AugmentConfig::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut seen = std::collections::HashSet::new();
        for _ in 0..20 {
            let out = augment(&s, 8, 8, &cfg, &mut rng);
            // Every pixel value is an input pixel value (no interpolation) ...
            assert!(out.radar.iter().all(|&v| v == 0 || v == 200), "{:?}", out.radar);
            let bright: Vec<(usize, usize)> =
                (0..64).filter(|&i| out.radar[i] == 200).map(|i| (i % 8, i / 8)).collect();
            assert_eq!(bright.len(), 8);
            // ... the patch now lies across (4 wide, 2 high), and the box is on it.
            let (xs, ys): (Vec<_>, Vec<_>) = bright.iter().copied().unzip();
            let (x0, x1) = (*xs.iter().min().unwrap(), *xs.iter().max().unwrap());
            let (y0, y1) = (*ys.iter().min().unwrap(), *ys.iter().max().unwrap());
            assert_eq!((x1 - x0, y1 - y0), (3, 1));
            let m = out.boxes[0];
            assert!(
                (m.cx - (x0 + x1 + 1) as f32 / 2.0).abs() < 1e-4 && (m.cy - (y0 + y1 + 1) as f32 / 2.0).abs() < 1e-4,
                "{m:?}"
            );
            assert!((m.angle.abs() - 90.0).abs() < 1e-4 && (m.w, m.h) == (2.0, 4.0), "{m:?}");
            seen.insert(m.angle as i32);
        }
        assert_eq!(seen.len(), 2, "both turn directions are drawn: {seen:?}");
    }

    #[test]
    fn crops_keep_an_object_when_asked() {
        use rand::SeedableRng;
        let b = Obb { cx: 60.0, cy: 5.0, w: 2.0, h: 2.0, angle: 0.0 };
        let s = sample_with_dot(64, 64, 60, 5, b);
        let cfg = AugmentConfig::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..50 {
            let out = augment(&s, 16, 16, &cfg, &mut rng);
            assert_eq!(out.boxes.len(), 1, "the only object must stay in the crop");
        }
        let free = AugmentConfig { crop_contains_object: false, ..AugmentConfig::default() };
        let kept = (0..50).filter(|_| !augment(&s, 16, 16, &free, &mut rng).boxes.is_empty()).count();
        assert!(kept < 25, "unconstrained 16x16 crops of a 64x64 frame rarely hold a given point ({kept}/50)");
    }

    #[test]
    fn scale_and_crop_move_boxes_and_drop_outside() {
        let b = Obb { cx: 4.0, cy: 4.0, w: 2.0, h: 2.0, angle: 0.0 };
        let mut s = sample_with_dot(16, 16, 4, 4, b);
        s.boxes.push(Obb { cx: 14.0, cy: 14.0, w: 2.0, h: 2.0, angle: 0.0 });
        s.classes.push(1);
        let t = Affine { hflip: false, vflip: false, rotate: 0.0, scale: 2.0, ox: 4.0, oy: 4.0 };
        let out = apply(&s, 8, 8, &t);
        assert_eq!(out.boxes, vec![Obb { cx: 4.0, cy: 4.0, w: 4.0, h: 4.0, angle: 0.0 }]);
        assert_eq!(out.classes, vec![0]);
    }
}
