//! Diagnostics of a trained detector on prepared frames (`radfuse analyze`,
//! docs/FUSION_ANALYSIS.md): the attention gates' values on and off objects per weather, the best
//! IoU the anchors can reach for each object size, and recall by object size.

use std::collections::BTreeMap;

use coco_eval::obb::{Obb, iou_rotated};
use radiate_io::prepared::PreparedDataset;
use rpn_obb::anchors::{AnchorConfig, AnchorGrid};
use serde_json::{Value, json};

use crate::error::Result;
use crate::evaluate::Inference;
use crate::model::Detector;

/// Box-area bins in prepared pixels², `[lo, hi)`: under 300 (bicycles, motorbikes at 0.17 m/px),
/// 300-1000 (cars), 1000 and over (vans, trucks, buses).
pub const AREA_BINS: [(f64, f64); 3] = [(0.0, 300.0), (300.0, 1000.0), (1000.0, f64::INFINITY)];

/// The bin name of `[lo, hi)`.
fn bin_name((lo, hi): (f64, f64)) -> String {
    if hi.is_finite() { format!("{lo:.0}-{hi:.0}") } else { format!(">={lo:.0}") }
}

fn bin_of(area: f64) -> usize {
    AREA_BINS.iter().position(|&(lo, hi)| area >= lo && area < hi).unwrap_or(AREA_BINS.len() - 1)
}

/// Running mean and a 10-bin histogram over [0, 1].
#[derive(Clone, Default)]
struct Values {
    sum: f64,
    n: u64,
    hist: [u64; 10],
}

impl Values {
    fn push(&mut self, v: f32) {
        self.sum += f64::from(v);
        self.n += 1;
        self.hist[((v.clamp(0.0, 1.0) * 10.0) as usize).min(9)] += 1;
    }

    fn to_json(&self) -> Value {
        let mean = if self.n > 0 { self.sum / self.n as f64 } else { f64::NAN };
        json!({"mean": if mean.is_finite() { json!(mean) } else { Value::Null }, "cells": self.n, "histogram": self.hist})
    }
}

/// The mid-fusion gates' values (`alpha`, docs/FUSION_NET.md) over `indices`, per weather and
/// in all: for each gate the cells on an object (a cell whose centre lies in an annotated box,
/// or that holds a box's centre) and the others. With `blank_lidar` the BEV planes are zeroed
/// first (what the gates compute from the radar alone). `None` when the model has no gates.
pub fn gate_statistics(
    det: &Detector,
    dataset: &PreparedDataset,
    indices: &[usize],
    blank_lidar: bool,
) -> Result<Option<Value>> {
    if det.backbone.config().fusion != fusion_net::Fusion::Mid {
        return Ok(None);
    }
    let grid = dataset.grid();
    let (w, h) = (grid.width as usize, grid.height as usize);
    let stride = det.backbone.stride() as f32;
    // (weather, gate, on object) -> values
    let mut stats: BTreeMap<(String, usize, bool), Values> = BTreeMap::new();
    for &i in indices {
        dataset.verify_frame(i)?;
        let f = dataset.frame(i);
        let (radar, bev) = det.inputs(f.radar, f.bev, 1, h, w)?;
        let bev = bev.expect("mid fusion reads the BEV");
        let bev = if blank_lidar { bev.zeros_like()? } else { bev };
        let Some((a1, a2)) = det.backbone.gate_maps(&radar, &bev)? else { return Ok(None) };
        let boxes: Vec<Obb> = f
            .meta
            .objects
            .iter()
            .map(|o| Obb::new(o.cx as f32, o.cy as f32, o.w as f32, o.h as f32, o.angle as f32))
            .collect();
        for (gate, alpha) in [a1, a2].iter().enumerate() {
            let (_, _, fh, fw) = alpha.dims4()?;
            let values = alpha.flatten_all()?.to_vec1::<f32>()?;
            let mut on = vec![false; fh * fw];
            for (k, flag) in on.iter_mut().enumerate() {
                let (cx, cy) = (((k % fw) as f32 + 0.5) * stride, ((k / fw) as f32 + 0.5) * stride);
                *flag = boxes.iter().any(|b| b.contains(cx, cy));
            }
            for b in &boxes {
                let (col, row) = ((b.cx / stride).floor(), (b.cy / stride).floor());
                if col >= 0.0 && row >= 0.0 && (col as usize) < fw && (row as usize) < fh {
                    on[row as usize * fw + col as usize] = true;
                }
            }
            for (v, is_on) in values.iter().zip(&on) {
                for weather in [f.meta.weather.as_str(), "all"] {
                    stats.entry((weather.to_string(), gate + 1, *is_on)).or_default().push(*v);
                }
            }
        }
    }
    let mut out = serde_json::Map::new();
    for ((weather, gate, is_on), v) in &stats {
        let entry = out.entry(weather.clone()).or_insert_with(|| json!({}));
        entry[format!("gate{gate}")][if *is_on { "on_object" } else { "off_object" }] = v.to_json();
    }
    Ok(Some(Value::Object(out)))
}

/// For every annotated box of `indices`, the best rotated IoU any anchor of `anchors` reaches
/// (anchors on the stride-`stride` map of a whole frame, as the RPN lays them), summarised per
/// area bin: boxes, mean best IoU, and the shares at 0.3, 0.5 and 0.7 (the RPN's positive
/// threshold).
pub fn anchor_coverage(anchors: &AnchorConfig, stride: usize, dataset: &PreparedDataset, indices: &[usize]) -> Value {
    let grid = dataset.grid();
    let (w, h) = (grid.width as usize, grid.height as usize);
    let k = stride;
    let map = AnchorGrid::new(anchors, h.saturating_sub(k) / k + 1, w.saturating_sub(k) / k + 1, stride as f32);
    let mut best: Vec<Vec<f32>> = vec![Vec::new(); AREA_BINS.len()];
    for &i in indices {
        for o in &dataset.frame(i).meta.objects {
            let b = Obb::new(o.cx as f32, o.cy as f32, o.w as f32, o.h as f32, o.angle as f32);
            let iou = map.near(b.hull()).map(|a| iou_rotated(&map.anchors[a], &b)).fold(0.0f32, f32::max);
            best[bin_of(o.w * o.h)].push(iou);
        }
    }
    let bins: Vec<Value> = AREA_BINS
        .iter()
        .zip(&best)
        .map(|(&bin, ious)| {
            let n = ious.len().max(1) as f64;
            let share = |t: f32| ious.iter().filter(|&&v| v >= t).count() as f64 / n;
            json!({
                "area_px2": bin_name(bin), "boxes": ious.len(),
                "mean_best_iou": ious.iter().map(|&v| f64::from(v)).sum::<f64>() / n,
                "share_best_iou_0.3": share(0.3), "share_best_iou_0.5": share(0.5), "share_best_iou_0.7": share(0.7),
            })
        })
        .collect();
    json!({"anchor_sizes": anchors.sizes, "aspect_ratios": anchors.aspect_ratios, "angles": anchors.angles, "bins": bins})
}

/// Recall per area bin: the share of annotated boxes that some detection of the same class
/// overlaps at rotated IoU 0.3 and 0.5 (every detection the model kept, as COCO's AR counts
/// up to 100 per image).
pub fn recall_by_size(dataset: &PreparedDataset, inference: &Inference) -> Value {
    let mut hits: Vec<[u64; 3]> = vec![[0; 3]; AREA_BINS.len()];
    for (&i, dets) in inference.indices.iter().zip(&inference.detections) {
        for o in &dataset.frame(i).meta.objects {
            let b = Obb::new(o.cx as f32, o.cy as f32, o.w as f32, o.h as f32, o.angle as f32);
            let best = dets
                .iter()
                .take(100)
                .filter(|d| d.class == o.class_id)
                .map(|d| iou_rotated(&d.obb, &b))
                .fold(0.0f32, f32::max);
            let bin = &mut hits[bin_of(o.w * o.h)];
            bin[0] += 1;
            bin[1] += u64::from(best >= 0.3);
            bin[2] += u64::from(best >= 0.5);
        }
    }
    let bins: Vec<Value> = AREA_BINS
        .iter()
        .zip(&hits)
        .map(|(&bin, &[n, r3, r5])| {
            let n_f = n.max(1) as f64;
            json!({"area_px2": bin_name(bin), "boxes": n, "recall_0.3": r3 as f64 / n_f, "recall_0.5": r5 as f64 / n_f})
        })
        .collect();
    Value::Array(bins)
}

/// What each sensor shows of the annotated objects, per weather: the share of boxes with at
/// least one occupied BEV cell inside (the Lidar saw the object), the mean number of occupied
/// cells per box, and the radar's mean intensity inside the boxes against the whole image
/// (the contrast a detector works with). Read from the prepared planes, no model involved.
pub fn sensor_signal(dataset: &PreparedDataset, indices: &[usize]) -> Result<Value> {
    let grid = dataset.grid();
    let (w, h) = (grid.width as usize, grid.height as usize);
    #[derive(Default)]
    struct Acc {
        boxes: u64,
        seen: u64,
        occupied: u64,
        inside_sum: f64,
        inside_px: u64,
        image_sum: f64,
        image_px: u64,
    }
    let mut acc: BTreeMap<String, Acc> = BTreeMap::new();
    for &i in indices {
        dataset.verify_frame(i)?;
        let f = dataset.frame(i);
        let occupancy = &f.bev[..w * h];
        let image_sum: f64 = f.radar.iter().map(|&v| f64::from(v)).sum();
        for weather in [f.meta.weather.as_str(), "all"] {
            let a = acc.entry(weather.to_string()).or_default();
            a.image_sum += image_sum;
            a.image_px += (w * h) as u64;
        }
        for o in &f.meta.objects {
            let b = Obb::new(o.cx as f32, o.cy as f32, o.w as f32, o.h as f32, o.angle as f32);
            let [x0, y0, x1, y1] = b.hull();
            let (mut occ, mut sum, mut px) = (0u64, 0f64, 0u64);
            for row in (y0.floor().max(0.0) as usize)..(y1.ceil().max(0.0) as usize).min(h) {
                for col in (x0.floor().max(0.0) as usize)..(x1.ceil().max(0.0) as usize).min(w) {
                    if b.contains(col as f32 + 0.5, row as f32 + 0.5) {
                        let k = row * w + col;
                        occ += u64::from(occupancy[k] != 0);
                        sum += f64::from(f.radar[k]);
                        px += 1;
                    }
                }
            }
            for weather in [f.meta.weather.as_str(), "all"] {
                let a = acc.entry(weather.to_string()).or_default();
                a.boxes += 1;
                a.seen += u64::from(occ > 0);
                a.occupied += occ;
                a.inside_sum += sum;
                a.inside_px += px;
            }
        }
    }
    let out: serde_json::Map<String, Value> = acc
        .into_iter()
        .map(|(weather, a)| {
            let boxes = a.boxes.max(1) as f64;
            let inside = a.inside_sum / a.inside_px.max(1) as f64;
            let image = a.image_sum / a.image_px.max(1) as f64;
            (
                weather,
                json!({
                    "boxes": a.boxes, "lidar_seen_share": a.seen as f64 / boxes,
                    "lidar_cells_per_box": a.occupied as f64 / boxes,
                    "radar_mean_in_boxes": inside, "radar_mean_image": image,
                    "radar_contrast": if image > 0.0 { json!(inside / image) } else { Value::Null },
                }),
            )
        })
        .collect();
    Ok(Value::Object(out))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn areas_fall_in_their_bins() {
        assert_eq!((bin_of(36.0), bin_of(300.0), bin_of(999.0), bin_of(5e4)), (0, 1, 1, 2));
        assert_eq!(bin_name(AREA_BINS[2]), ">=1000");
    }

    #[test]
    fn histogram_and_mean() {
        let mut v = Values::default();
        for x in [0.05, 0.95, 1.0, 0.5] {
            v.push(x);
        }
        let j = v.to_json();
        assert_eq!(j["cells"], 4);
        assert_eq!(j["histogram"], json!([1, 0, 0, 0, 0, 1, 0, 0, 0, 2]));
        assert!((j["mean"].as_f64().unwrap() - 0.625).abs() < 1e-6);
    }
}
