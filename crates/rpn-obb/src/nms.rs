//! Rotated non-maximum suppression (detectron2 `nms_rotated` / `batched_nms_rotated`
//! semantics) with a spatial grid and an axis-aligned bound check in front of the exact IoU.
//!
//! Semantics: boxes are visited by descending score (a stable sort, so equal scores keep their
//! input order); each box not yet suppressed is kept and suppresses every later box whose
//! rotated IoU with it is `>= iou_threshold` (`coco_eval::obb::iou_rotated`). The fast path only
//! skips pairs that cannot reach the threshold: hulls apart (IoU 0), or the upper bound
//! `I / (A1 + A2 - I)` with `I = min(A1, A2, hull overlap area)` below it. It returns exactly
//! what [`nms_rotated_naive`] (every pair, exact IoU) returns whenever `iou_threshold > 0`.
//!
//! Per-class NMS ([`batched_nms_rotated`]) runs the greedy pass within each class and merges the
//! kept boxes by score. detectron2 gets the same result on the GPU by offsetting each class's
//! centres far apart so boxes of different classes never overlap; grouping gives that result
//! directly and keeps coordinates unshifted (no float precision lost to large offsets).

use coco_eval::obb::Obb;
use coco_eval::obb::iou_rotated;

/// Indices of the boxes kept, in descending score order.
///
/// `boxes` and `scores` have the same length; NaN scores sort last; a box with a non-finite
/// coordinate never suppresses or is suppressed by another (its IoU is NaN).
pub fn nms_rotated(boxes: &[Obb], scores: &[f32], iou_threshold: f32) -> Vec<usize> {
    nms_rotated_top(boxes, scores, iou_threshold, usize::MAX)
}

/// The first `max_keep` indices of [`nms_rotated`], found without visiting the boxes after the
/// `max_keep`-th kept one: the greedy pass keeps boxes in score order, so what it keeps later
/// cannot change what it kept before, and the boxes below the last one it needs cannot change
/// it either. The RPN takes 500 (`tiny`; detectron2 2000) of 2000
/// proposals, and at its IoU 0.7 the full pass keeps about 1,850 of them.
pub fn nms_rotated_top(boxes: &[Obb], scores: &[f32], iou_threshold: f32, max_keep: usize) -> Vec<usize> {
    assert_eq!(boxes.len(), scores.len(), "nms_rotated: {} boxes but {} scores", boxes.len(), scores.len());
    if max_keep == 0 {
        return Vec::new();
    }
    let order = score_order(scores);
    if iou_threshold <= 0.0 {
        return greedy_all_pairs(boxes, &order, iou_threshold, max_keep);
    }
    // Suppression only runs from higher scores to lower, so the pass over the best `p` boxes
    // decides those `p` exactly. Start with twice `max_keep` (the grid is then built for that
    // prefix only) and widen it until `max_keep` boxes are kept or every box is in.
    let mut p = if max_keep < order.len() / 2 { 2 * max_keep } else { order.len() };
    loop {
        let keep = greedy_grid(boxes, &order[..p], iou_threshold, max_keep);
        if keep.len() == max_keep || p == order.len() {
            return keep;
        }
        p = (2 * p).min(order.len());
    }
}

/// [`nms_rotated`] separately within each class; kept indices merged in descending score order.
pub fn batched_nms_rotated(boxes: &[Obb], scores: &[f32], classes: &[u32], iou_threshold: f32) -> Vec<usize> {
    assert_eq!(boxes.len(), classes.len(), "batched_nms_rotated: {} boxes but {} classes", boxes.len(), classes.len());
    assert_eq!(boxes.len(), scores.len(), "batched_nms_rotated: {} boxes but {} scores", boxes.len(), scores.len());
    let mut by_class: std::collections::BTreeMap<u32, Vec<usize>> = Default::default();
    for (i, &c) in classes.iter().enumerate() {
        by_class.entry(c).or_default().push(i);
    }
    let mut kept = Vec::new();
    for members in by_class.values() {
        let sub_boxes: Vec<Obb> = members.iter().map(|&i| boxes[i]).collect();
        let sub_scores: Vec<f32> = members.iter().map(|&i| scores[i]).collect();
        kept.extend(nms_rotated(&sub_boxes, &sub_scores, iou_threshold).into_iter().map(|k| members[k]));
    }
    let key = |i: usize| sort_key(scores[i]);
    kept.sort_by(|&a, &b| key(b).total_cmp(&key(a)).then(a.cmp(&b)));
    kept
}

/// The slow path the fast one replaces: greedy NMS computing the exact IoU of every remaining
/// pair. Kept for tests and the benchmark.
pub fn nms_rotated_naive(boxes: &[Obb], scores: &[f32], iou_threshold: f32) -> Vec<usize> {
    assert_eq!(boxes.len(), scores.len(), "nms_rotated_naive: {} boxes but {} scores", boxes.len(), scores.len());
    greedy_all_pairs(boxes, &score_order(scores), iou_threshold, usize::MAX)
}

fn sort_key(s: f32) -> f32 {
    if s.is_nan() { f32::NEG_INFINITY } else { s }
}

/// Indices sorted by descending score, stable.
fn score_order(scores: &[f32]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| sort_key(scores[b]).total_cmp(&sort_key(scores[a])));
    order
}

/// Greedy NMS over every pair, in `order`, stopping at `max_keep` (>= 1) kept boxes.
fn greedy_all_pairs(boxes: &[Obb], order: &[usize], thr: f32, max_keep: usize) -> Vec<usize> {
    let mut suppressed = vec![false; order.len()];
    let mut keep = Vec::new();
    for k in 0..order.len() {
        if suppressed[k] {
            continue;
        }
        let i = order[k];
        keep.push(i);
        if keep.len() == max_keep {
            break;
        }
        for m in k + 1..order.len() {
            if !suppressed[m] && iou_rotated(&boxes[i], &boxes[order[m]]) >= thr {
                suppressed[m] = true;
            }
        }
    }
    keep
}

/// Greedy NMS where each kept box only visits the later boxes sharing a grid cell with its
/// hull, and only computes the exact IoU when the hulls meet; it stops at `max_keep` (>= 1)
/// kept boxes.
fn greedy_grid(boxes: &[Obb], order: &[usize], thr: f32, max_keep: usize) -> Vec<usize> {
    let n = order.len();
    // Hulls in visiting order, padded by a hair so that float noise cannot hide a touching pair.
    let hulls: Vec<[f32; 4]> = order
        .iter()
        .map(|&i| {
            let b = &boxes[i];
            let h = b.hull();
            let pad = 1e-4 * (1.0 + b.w.abs().max(b.h.abs())) + 1e-6 * (b.cx.abs() + b.cy.abs());
            [h[0] - pad, h[1] - pad, h[2] + pad, h[3] + pad]
        })
        .collect();
    let frames: Vec<BoxFrame> = order.iter().map(|&i| BoxFrame::new(&boxes[i])).collect();
    let areas: Vec<f32> = order.iter().map(|&i| (boxes[i].w * boxes[i].h).abs()).collect();
    let finite: Vec<bool> = hulls.iter().map(|h| h.iter().all(|v| v.is_finite())).collect();
    let mut lo = [f32::INFINITY; 2];
    let mut hi = [f32::NEG_INFINITY; 2];
    let mut sides: Vec<f32> = Vec::with_capacity(n);
    for (h, _) in hulls.iter().zip(&finite).filter(|(_, f)| **f) {
        lo = [lo[0].min(h[0]), lo[1].min(h[1])];
        hi = [hi[0].max(h[2]), hi[1].max(h[3])];
        sides.push((h[2] - h[0]).max(h[3] - h[1]));
    }
    let mut suppressed = vec![false; n];
    let mut keep = Vec::new();
    if sides.is_empty() {
        // No finite box: nothing can overlap anything.
        return order.iter().copied().take(max_keep).collect();
    }
    // Cell side: the median hull side, enlarged until the grid has at most ~4n cells.
    let mid = sides.len() / 2;
    let mut cell = *sides.select_nth_unstable_by(mid, f32::total_cmp).1;
    cell = cell.max(1e-3);
    let extent = [(hi[0] - lo[0]).max(cell), (hi[1] - lo[1]).max(cell)];
    while ((extent[0] / cell).ceil() * (extent[1] / cell).ceil()) > (4 * n).max(16) as f32 {
        cell *= 2.0;
    }
    // A few large boxes among many small ones would each be entered into most of those cells:
    // up to n x 4n entries, gigabytes for the thousands of proposals of a barely trained model
    // whose median box is degenerate. Enlarge the cell until all boxes together occupy at most
    // 16n cells (at a cell as large as the extent each box occupies at most 2 x 2).
    let occupancy = |cell: f32| -> f64 {
        let span = |a: f32, b: f32, o: f32| ((b - o) / cell).floor() as f64 - ((a - o) / cell).floor() as f64 + 1.0;
        hulls
            .iter()
            .zip(&finite)
            .filter(|(_, f)| **f)
            .map(|(h, _)| span(h[0], h[2], lo[0]) * span(h[1], h[3], lo[1]))
            .sum()
    };
    while occupancy(cell) > (16 * n).max(64) as f64 {
        cell *= 2.0;
    }
    let gw = ((extent[0] / cell).ceil() as usize).max(1);
    let gh = ((extent[1] / cell).ceil() as usize).max(1);
    let cell_range = |h: &[f32; 4]| -> (usize, usize, usize, usize) {
        let c = |v: f32, o: f32, n: usize| (((v - o) / cell).floor().max(0.0) as usize).min(n - 1);
        (c(h[0], lo[0], gw), c(h[1], lo[1], gh), c(h[2], lo[0], gw), c(h[3], lo[1], gh))
    };
    let mut cells: Vec<Vec<u32>> = vec![Vec::new(); gw * gh];
    for (k, h) in hulls.iter().enumerate() {
        if !finite[k] {
            continue;
        }
        let (x0, y0, x1, y1) = cell_range(h);
        for y in y0..=y1 {
            for x in x0..=x1 {
                cells[y * gw + x].push(k as u32);
            }
        }
    }
    let mut visited_by = vec![u32::MAX; n];
    for k in 0..n {
        if suppressed[k] {
            continue;
        }
        keep.push(order[k]);
        if keep.len() == max_keep {
            break;
        }
        if !finite[k] {
            continue;
        }
        let hk = hulls[k];
        let bk = &boxes[order[k]];
        let (x0, y0, x1, y1) = cell_range(&hk);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let list = &cells[y * gw + x];
                // Entries are ascending: skip everything visited before k.
                let start = list.partition_point(|&m| m as usize <= k);
                for &m in &list[start..] {
                    let m = m as usize;
                    if suppressed[m] || visited_by[m] == k as u32 {
                        continue;
                    }
                    visited_by[m] = k as u32;
                    let hm = &hulls[m];
                    if hm[0] > hk[2] || hk[0] > hm[2] || hm[1] > hk[3] || hk[1] > hm[3] {
                        continue;
                    }
                    // IoU = I / (A1 + A2 - I) grows with I, and I <= min(A1, A2, hull overlap,
                    // overlap of each box with the other's hull in its own frame):
                    // skip pairs whose bound is below the threshold (0.1% margin for rounding).
                    let (ak, am) = (areas[k], areas[m]);
                    let overlap = (hk[2].min(hm[2]) - hk[0].max(hm[0])) * (hk[3].min(hm[3]) - hk[1].max(hm[1]));
                    let i_max = overlap
                        .min(ak)
                        .min(am)
                        .min(frames[k].overlap_bound(&frames[m]))
                        .min(frames[m].overlap_bound(&frames[k]));
                    if i_max / (ak + am - i_max) * 1.001 < thr {
                        continue;
                    }
                    if iou_rotated(bk, &boxes[order[m]]) >= thr {
                        suppressed[m] = true;
                    }
                }
            }
        }
    }
    keep
}

/// A box's centre, axes and corners, for the in-frame overlap bound.
struct BoxFrame {
    c: (f32, f32),
    /// The box x axis `(cos a, -sin a)` and y axis `(sin a, cos a)` in image coordinates.
    u: (f32, f32),
    v: (f32, f32),
    half: (f32, f32),
    corners: [(f32, f32); 4],
}

impl BoxFrame {
    fn new(b: &Obb) -> Self {
        let (sin, cos) = (f64::from(b.angle).to_radians() as f32).sin_cos();
        Self {
            c: (b.cx, b.cy),
            u: (cos, -sin),
            v: (sin, cos),
            half: (b.w.abs() / 2.0, b.h.abs() / 2.0),
            corners: b.corners(),
        }
    }

    /// An upper bound of the area of `self` intersected with `other`: the overlap of `self`
    /// (a rectangle in its own frame) with the bounding rectangle of `other`'s corners in that
    /// frame, padded by a hair for rounding.
    fn overlap_bound(&self, other: &BoxFrame) -> f32 {
        let (mut lo_x, mut hi_x, mut lo_y, mut hi_y) =
            (f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY, f32::NEG_INFINITY);
        for &(x, y) in &other.corners {
            let (dx, dy) = (x - self.c.0, y - self.c.1);
            let lx = dx * self.u.0 + dy * self.u.1;
            let ly = dx * self.v.0 + dy * self.v.1;
            lo_x = lo_x.min(lx);
            hi_x = hi_x.max(lx);
            lo_y = lo_y.min(ly);
            hi_y = hi_y.max(ly);
        }
        let pad = 1e-3 * (1.0 + self.half.0 + self.half.1);
        let ox = (hi_x.min(self.half.0) - lo_x.max(-self.half.0) + pad).max(0.0);
        let oy = (hi_y.min(self.half.1) - lo_y.max(-self.half.1) + pad).max(0.0);
        ox * oy
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn obb(cx: f32, cy: f32, w: f32, h: f32, a: f32) -> Obb {
        Obb::new(cx, cy, w, h, a)
    }

    fn check(boxes: &[Obb], scores: &[f32], thr: f32, want: &[usize]) {
        assert_eq!(nms_rotated(boxes, scores, thr), want, "fast");
        assert_eq!(nms_rotated_naive(boxes, scores, thr), want, "naive");
    }

    #[test]
    fn identical_boxes_keep_the_best() {
        let b = obb(10.0, 10.0, 4.0, 8.0, 30.0);
        check(&[b, b, b], &[0.2, 0.9, 0.5], 0.5, &[1]);
    }

    #[test]
    fn equal_scores_keep_input_order() {
        let b = obb(10.0, 10.0, 4.0, 8.0, 30.0);
        check(&[b, b], &[0.5, 0.5], 0.5, &[0]);
    }

    #[test]
    fn disjoint_boxes_all_kept() {
        check(
            &[obb(0.0, 0.0, 4.0, 4.0, 0.0), obb(10.0, 0.0, 4.0, 4.0, 45.0), obb(0.0, 10.0, 4.0, 4.0, 0.0)],
            &[0.1, 0.3, 0.2],
            0.1,
            &[1, 2, 0],
        );
    }

    #[test]
    fn contained_box_depends_on_the_threshold() {
        // A 2x2 inside a 4x4: IoU = 4/16 = 0.25.
        let boxes = [obb(0.0, 0.0, 4.0, 4.0, 0.0), obb(0.5, 0.5, 2.0, 2.0, 0.0)];
        check(&boxes, &[0.9, 0.8], 0.25, &[0]);
        check(&boxes, &[0.9, 0.8], 0.3, &[0, 1]);
    }

    #[test]
    fn squares_at_90_degrees_and_the_plus_minus_90_equivalence() {
        // A square turned by 90 degrees is the same square; a w x h box at +90 is the h x w box
        // at 0 and at -90.
        check(&[obb(5.0, 5.0, 6.0, 6.0, 0.0), obb(5.0, 5.0, 6.0, 6.0, 90.0)], &[0.9, 0.8], 0.99, &[0]);
        check(
            &[obb(5.0, 5.0, 4.0, 10.0, 90.0), obb(5.0, 5.0, 10.0, 4.0, 0.0), obb(5.0, 5.0, 4.0, 10.0, -90.0)],
            &[0.9, 0.8, 0.7],
            0.99,
            &[0],
        );
        // ... but a 4x10 box at 0 and at 90 only share a 4x4 square: IoU = 16/64.
        check(&[obb(5.0, 5.0, 4.0, 10.0, 0.0), obb(5.0, 5.0, 4.0, 10.0, 90.0)], &[0.9, 0.8], 0.3, &[0, 1]);
    }

    #[test]
    fn angle_wrap_is_the_same_box() {
        check(
            &[obb(5.0, 5.0, 4.0, 10.0, 179.0), obb(5.0, 5.0, 4.0, 10.0, -181.0), obb(5.0, 5.0, 4.0, 10.0, -1.0)],
            &[0.9, 0.8, 0.7],
            0.99,
            &[0],
        );
    }

    #[test]
    fn per_class_boxes_do_not_suppress_each_other() {
        let b = obb(10.0, 10.0, 4.0, 8.0, 0.0);
        let keep = batched_nms_rotated(&[b, b, b, b], &[0.9, 0.8, 0.7, 0.95], &[0, 0, 1, 1], 0.5);
        assert_eq!(keep, vec![3, 0]);
    }

    #[test]
    fn fast_equals_naive_on_random_clusters() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for round in 0..5 {
            let centres: Vec<(f32, f32)> =
                (0..20).map(|_| (rng.random_range(0.0..500.0), rng.random_range(0.0..500.0))).collect();
            let boxes: Vec<Obb> = (0..600)
                .map(|_| {
                    let (x, y) = centres[rng.random_range(0..centres.len())];
                    obb(
                        x + rng.random_range(-8.0..8.0),
                        y + rng.random_range(-8.0..8.0),
                        rng.random_range(5.0..60.0),
                        rng.random_range(5.0..60.0),
                        rng.random_range(-180.0..180.0),
                    )
                })
                .collect();
            let scores: Vec<f32> = (0..boxes.len()).map(|_| rng.random_range(0.0..1.0)).collect();
            for thr in [0.2, 0.5, 0.7] {
                assert_eq!(
                    nms_rotated(&boxes, &scores, thr),
                    nms_rotated_naive(&boxes, &scores, thr),
                    "round {round} thr {thr}"
                );
            }
        }
    }

    /// The first k of the full pass, for k below, at and above the number kept, on both paths
    /// (grid, and every pair at threshold 0).
    #[test]
    fn top_k_is_the_first_k_of_the_full_pass() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        // Clusters of near-copies (as an RPN's proposals around an object) among scattered boxes.
        let centres: Vec<(f32, f32)> =
            (0..15).map(|_| (rng.random_range(0.0..300.0), rng.random_range(0.0..300.0))).collect();
        let boxes: Vec<Obb> = (0..400)
            .map(|i| {
                if i % 2 == 0 {
                    let (x, y) = centres[rng.random_range(0..centres.len())];
                    obb(
                        x + rng.random_range(-1.5..1.5),
                        y + rng.random_range(-1.5..1.5),
                        30.0,
                        15.0,
                        rng.random_range(-4.0..4.0),
                    )
                } else {
                    obb(
                        rng.random_range(0.0..300.0),
                        rng.random_range(0.0..300.0),
                        rng.random_range(5.0..40.0),
                        rng.random_range(5.0..40.0),
                        rng.random_range(-90.0..90.0),
                    )
                }
            })
            .collect();
        let scores: Vec<f32> = (0..boxes.len()).map(|_| rng.random_range(0.0..1.0)).collect();
        for thr in [0.0, 0.3, 0.7] {
            let full = nms_rotated(&boxes, &scores, thr);
            assert!(full.len() > 10 && full.len() < boxes.len() || thr == 0.0, "thr {thr}: {} kept", full.len());
            for k in [0, 1, 7, full.len() / 2, full.len(), full.len() + 5, usize::MAX] {
                let want = &full[..k.min(full.len())];
                assert_eq!(nms_rotated_top(&boxes, &scores, thr, k), want, "thr {thr} k {k}");
            }
        }
    }

    /// A barely trained model's proposals: most boxes tiny (the median side far below a pixel),
    /// a few as large as the image. The grid must not enter every large box into thousands of
    /// cells, and the result is still the naive one. (Sides stay above 1e-3: below it
    /// detectron2's tolerances, which `iou_rotated` reproduces, can give far-apart specks an
    /// IoU above 1, which the naive path follows and the grid, rightly, does not.)
    #[test]
    fn degenerate_and_huge_boxes_together_equal_naive() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let boxes: Vec<Obb> = (0..2000)
            .map(|i| {
                let (x, y) = (rng.random_range(0.0..1152.0), rng.random_range(0.0..1152.0));
                if i % 10 == 0 {
                    obb(
                        x,
                        y,
                        rng.random_range(600.0..1152.0),
                        rng.random_range(600.0..1152.0),
                        rng.random_range(-90.0..90.0),
                    )
                } else {
                    obb(x, y, rng.random_range(0.01..0.1), rng.random_range(0.01..0.1), rng.random_range(-90.0..90.0))
                }
            })
            .collect();
        let scores: Vec<f32> = (0..boxes.len()).map(|_| rng.random_range(0.0..1.0)).collect();
        for thr in [0.2, 0.7] {
            assert_eq!(nms_rotated(&boxes, &scores, thr), nms_rotated_naive(&boxes, &scores, thr), "thr {thr}");
        }
    }

    #[test]
    fn nan_scores_and_boxes_do_not_panic() {
        let boxes = [obb(0.0, 0.0, 4.0, 4.0, 0.0), obb(f32::NAN, 0.0, 4.0, 4.0, 0.0), obb(0.0, 0.0, 4.0, 4.0, 0.0)];
        let keep = nms_rotated(&boxes, &[f32::NAN, 0.5, 0.4], 0.5);
        assert_eq!(keep, vec![1, 2]);
    }
}
