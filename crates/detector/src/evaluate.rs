//! Evaluation of a detector on prepared frames: inference in batches, COCO ground truth and
//! results built in memory, pycocotools-identical rotated COCO stats, breakdowns by weather and
//! class, and the COCO files (results, ground truth) that other tools can check.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use coco_eval::{Category, CocoDt, CocoGt, EvalResult, Evaluator, GtAnnotation, ImageInfo, IouType, Params};
use radiate_io::prepared::{Grid, PreparedDataset};
use rpn_obb::Detection;
use serde_json::{Value, json};

use crate::error::{DetectorError, Result};
use crate::model::Detector;

/// Detections of every frame, in `indices` order, and the inference speed.
pub struct Inference {
    /// Flat dataset indices.
    pub indices: Vec<usize>,
    /// Detections per frame.
    pub detections: Vec<Vec<Detection>>,
    /// Frames per second of the whole loop (input conversion, backbone, head).
    pub fps: f64,
}

/// Runs the detector on whole prepared frames, `batch` at a time, each record checked against
/// its checksum first.
pub fn infer(det: &Detector, dataset: &PreparedDataset, indices: &[usize], batch: usize) -> Result<Inference> {
    let grid = dataset.grid();
    let (w, h) = (grid.width as usize, grid.height as usize);
    let start = Instant::now();
    let mut detections = Vec::with_capacity(indices.len());
    for chunk in indices.chunks(batch.max(1)) {
        let mut radar = Vec::with_capacity(chunk.len() * w * h);
        let mut bev = Vec::with_capacity(chunk.len() * 3 * w * h);
        for &i in chunk {
            dataset.verify_frame(i)?;
            let f = dataset.frame(i);
            radar.extend_from_slice(f.radar);
            bev.extend_from_slice(f.bev);
        }
        let (r, b) = det.inputs(&radar, &bev, chunk.len(), h, w)?;
        for mut dets in det.detect(&r, b.as_ref())? {
            if det.ego_exclusion {
                drop_inside_ego(&mut dets, grid);
            }
            detections.push(dets);
        }
    }
    let secs = start.elapsed().as_secs_f64();
    Ok(Inference { indices: indices.to_vec(), detections, fps: indices.len() as f64 / secs.max(1e-9) })
}

/// The share of a detection's area that may overlap the ego vehicle's outline before it is
/// dropped ([`drop_inside_ego`]). A vehicle alongside the ego touches the outline at most; one
/// a quarter inside it would stand in the ego's own doors.
pub const EGO_OVERLAP_MAX: f32 = 0.25;

/// Drops the detections that overlap the ego vehicle's outline (`radiate_io::radar::EGO_FRONT_M`
/// and its siblings: 1 m ahead of the radar, 5 m behind, 1 m to either side) by more than
/// [`EGO_OVERLAP_MAX`] of their area; `dets` are in the prepared pixels of `grid`.
///
/// Every real RADIATE radar image shows the ego's roof and tailgate as a bright blob behind
/// the sensor, which RADIATE never annotates. Trained on synthetic data only, the demo's models
/// put 10 of their 18 (radar only) and 28 of their 44 (mid fusion) detections at score >= 0.5
/// on the fog_6_0 sample's 18 frames within 5 m of the sensor, centred on the blob or just
/// beside it (docs/SYNTHETIC.md, "The ego vehicle").
pub fn drop_inside_ego(dets: &mut Vec<Detection>, grid: &Grid) {
    use radiate_io::radar::{EGO_FRONT_M, EGO_HALF_WIDTH_M, EGO_REAR_M};
    let m = grid.metres_per_pixel;
    let ego = coco_eval::obb::Obb::new(
        grid.sensor_col as f32,
        (grid.sensor_row + 0.5 * (EGO_REAR_M - EGO_FRONT_M) / m) as f32,
        (2.0 * EGO_HALF_WIDTH_M / m) as f32,
        ((EGO_FRONT_M + EGO_REAR_M) / m) as f32,
        0.0,
    );
    dets.retain(|d| ego_share(&d.obb, &ego) <= EGO_OVERLAP_MAX);
}

/// The share of `b`'s area inside `ego`, from their rotated IoU (coco-eval's one implementation):
/// `inter = iou (A + B) / (1 + iou)`.
fn ego_share(b: &coco_eval::obb::Obb, ego: &coco_eval::obb::Obb) -> f32 {
    let iou = coco_eval::obb::iou_rotated(b, ego);
    let (a_b, a_e) = (b.area(), ego.area());
    if iou <= 0.0 || a_b <= 0.0 {
        return 0.0;
    }
    iou * (a_b + a_e) / (1.0 + iou) / a_b
}

/// COCO ground truth for `indices` (image id = flat index + 1, category id = class id + 1,
/// rotated boxes `[cx, cy, w, h, angle]`), with each image's sequence, frame and weather.
pub fn coco_gt(dataset: &PreparedDataset, indices: &[usize]) -> Result<CocoGt> {
    let mut images = Vec::with_capacity(indices.len());
    let mut annotations = Vec::new();
    for &i in indices {
        let meta = dataset.frame(i).meta;
        let mut attrs = serde_json::Map::new();
        attrs.insert("sequence".into(), json!(meta.sequence));
        attrs.insert("radar_frame".into(), json!(meta.radar_frame));
        attrs.insert("weather".into(), json!(meta.weather));
        attrs.insert("split".into(), json!(meta.split));
        attrs.insert(
            "file_name".into(),
            json!(format!("{}/Navtech_Cartesian/{:06}.png", meta.sequence, meta.radar_frame)),
        );
        images.push(ImageInfo { id: i as i64 + 1, attrs });
        for o in &meta.objects {
            annotations.push(GtAnnotation {
                id: annotations.len() as u64 + 1,
                image_id: i as i64 + 1,
                category_id: i64::from(o.class_id) + 1,
                bbox: [o.cx, o.cy, o.w, o.h, o.angle],
                area: o.w * o.h,
                iscrowd: false,
            });
        }
    }
    let categories = dataset
        .classes()
        .iter()
        .enumerate()
        .map(|(k, name)| Category { id: k as i64 + 1, name: name.clone() })
        .collect();
    Ok(CocoGt::new("prepared dataset", IouType::Rotated, images, categories, annotations)?)
}

/// Detections as COCO results records (image id = flat index + 1, category id = class + 1,
/// rotated boxes `[cx, cy, w, h, angle]`).
fn detection_records(inference: &Inference) -> Vec<coco_eval::Detection> {
    let mut dets = Vec::new();
    for (&i, frame) in inference.indices.iter().zip(&inference.detections) {
        for d in frame {
            let o = d.obb;
            dets.push(coco_eval::Detection {
                image_id: i as i64 + 1,
                category_id: i64::from(d.class) + 1,
                bbox: [o.cx as f64, o.cy as f64, o.w as f64, o.h as f64, o.angle as f64],
                score: d.score as f64,
            });
        }
    }
    dets
}

/// The detections for coco-eval.
pub fn coco_dt(inference: &Inference) -> Result<CocoDt> {
    Ok(CocoDt::new("detections", IouType::Rotated, detection_records(inference))?)
}

/// Range bands (m from the sensor) of [`Evaluation::per_range`]: within 20 m, where the beam
/// passes over low objects and the ego's own returns lie; 20-40 m and 40-70 m, where the
/// HDL-32E's 32 rings grow sparse (1.33 degrees apart, 0.9 m at 40 m); 70-100 m, the radar's
/// last 30 m, where the Lidar has next to nothing (docs/TRAINING.md, "Evaluation by range").
pub const RANGE_BANDS_M: [(f64, f64); 4] = [(0.0, 20.0), (20.0, 40.0), (40.0, 70.0), (70.0, 100.0)];

/// One range band's numbers: pycocotools' summaries with the area ranges read as distances
/// from the sensor ([`coco_eval::SizeMeasure::DistanceFrom`]).
#[derive(Clone, Debug, PartialEq)]
pub struct RangeBand {
    /// `"0-20 m"`, ...
    pub label: String,
    /// Ground truth boxes whose centre lies in the band (all categories).
    pub n_gt: usize,
    /// AP over IoU 0.5:0.95, maxDets 100; -1 without ground truth in the band.
    pub ap: f64,
    /// AP at IoU 0.5.
    pub ap50: f64,
    /// AR over IoU 0.5:0.95, maxDets 100.
    pub ar100: f64,
}

/// COCO stats overall, per weather, per range band and per class.
pub struct Evaluation {
    /// All frames.
    pub overall: EvalResult,
    /// By meta.json `type`.
    pub per_weather: Vec<(String, EvalResult)>,
    /// By the distance of the box centres from the sensor ([`RANGE_BANDS_M`]).
    pub per_range: Vec<RangeBand>,
}

/// Evaluates `inference` against the prepared ground truth (rotated IoU, pycocotools rules).
pub fn evaluate(dataset: &PreparedDataset, inference: &Inference, drop_empty: bool) -> Result<Evaluation> {
    let gt = coco_gt(dataset, &inference.indices)?;
    let dt = coco_dt(inference)?;
    let mut params = Params::new(IouType::Rotated);
    params.drop_images_without_gt = drop_empty;
    let evaluator = Evaluator::new(&gt, &dt, params)?;
    let evals = evaluator.evaluate_images();
    let overall = evaluator.accumulate(&evals, None);
    let per_weather = evaluator.breakdown(&evals, "weather");
    let per_range = per_range(dataset.grid(), &gt, &dt, drop_empty)?;
    Ok(Evaluation { overall, per_weather, per_range })
}

/// AP and AR per [`RANGE_BANDS_M`] band: a second evaluation whose area ranges are the bands in
/// pixels, measured from the grid's sensor to each box centre (ground truth and detections
/// alike: a box outside the band is ignored unless it is a detection matched inside it,
/// pycocotools' rule for areas).
fn per_range(grid: &Grid, gt: &CocoGt, dt: &CocoDt, drop_empty: bool) -> Result<Vec<RangeBand>> {
    let px = |m: f64| m / grid.metres_per_pixel;
    let mut params = Params::new(IouType::Rotated);
    params.drop_images_without_gt = drop_empty;
    let size = coco_eval::SizeMeasure::DistanceFrom { x: grid.sensor_col, y: grid.sensor_row };
    params.size = size;
    let label = |(lo, hi): (f64, f64)| format!("{lo:.0}-{hi:.0} m");
    params.area_ranges = std::iter::once(coco_eval::AreaRange { label: "all".into(), min: 0.0, max: 1e10 })
        .chain(RANGE_BANDS_M.iter().map(|&b| coco_eval::AreaRange { label: label(b), min: px(b.0), max: px(b.1) }))
        .collect();
    let evaluator = Evaluator::new(gt, dt, params)?;
    let result = evaluator.evaluate();
    let evaluated: std::collections::HashSet<i64> = result.img_ids.iter().copied().collect();
    Ok(RANGE_BANDS_M
        .iter()
        .map(|&b| {
            let l = label(b);
            let n_gt = gt
                .annotations
                .iter()
                .filter(|a| evaluated.contains(&a.image_id) && !a.iscrowd)
                .map(|a| size.of(IouType::Rotated, &a.bbox, a.area))
                .filter(|&d| d >= px(b.0) && d <= px(b.1))
                .count();
            RangeBand {
                n_gt,
                ap: result.summarize(true, None, &l, 100),
                ap50: result.summarize(true, Some(0.5), &l, 100),
                ar100: result.summarize(false, None, &l, 100),
                label: l,
            }
        })
        .collect())
}

impl Evaluation {
    /// AP at IoU 0.5 over all frames (the paper's mAP@0.5).
    pub fn ap50(&self) -> f64 {
        self.overall.stats[1]
    }

    /// `{"stats": [...], "ap50", "per_weather": {w: {"stats", "ap50"}}, "per_class": {c: {...}}}`.
    pub fn to_json(&self) -> Value {
        let per_weather: BTreeMap<&str, Value> = self
            .per_weather
            .iter()
            .map(|(w, r)| (w.as_str(), json!({ "stats": r.stats, "ap50": r.stats[1] })))
            .collect();
        let per_class: BTreeMap<&str, Value> = self
            .overall
            .per_category
            .iter()
            .map(|c| {
                (
                    c.name.as_str(),
                    json!({ "ap": c.ap, "ap50": c.ap50, "ap75": c.ap75, "ar": c.ar, "n_gt": c.n_gt, "n_dt": c.n_dt }),
                )
            })
            .collect();
        let per_range: BTreeMap<&str, Value> = self
            .per_range
            .iter()
            .map(|b| (b.label.as_str(), json!({ "n_gt": b.n_gt, "ap": b.ap, "ap50": b.ap50, "ar100": b.ar100 })))
            .collect();
        json!({
            "stats": self.overall.stats,
            "ap50": self.ap50(),
            "per_weather": per_weather,
            "per_range": per_range,
            "per_class": per_class,
        })
    }

    /// The paper's table layout: one row per weather and the overall mAP@0.5, then the COCO
    /// summary.
    pub fn table(&self, title: &str) -> String {
        let mut s = format!("{title}\n{:<24} {:>8} {:>8} {:>8}\n", "weather", "AP", "AP50", "AP75");
        for (w, r) in &self.per_weather {
            s += &format!("{:<24} {:>8.4} {:>8.4} {:>8.4}\n", w, r.stats[0], r.stats[1], r.stats[2]);
        }
        s += &format!(
            "{:<24} {:>8.4} {:>8.4} {:>8.4}\n\n",
            "all", self.overall.stats[0], self.overall.stats[1], self.overall.stats[2]
        );
        if !self.per_range.is_empty() {
            s += &format!("{:<24} {:>8} {:>8} {:>8} {:>8}\n", "range", "GT", "AP", "AP50", "AR100");
            for b in &self.per_range {
                s += &format!("{:<24} {:>8} {:>8.4} {:>8.4} {:>8.4}\n", b.label, b.n_gt, b.ap, b.ap50, b.ar100);
            }
            s += "\n";
        }
        s += &self.overall.summarize_text();
        s
    }
}

/// Writes detections as a COCO results JSON array (rotated boxes) to `path`; values are the
/// detector's f32 numbers.
pub fn write_coco_results(inference: &Inference, path: &Path) -> Result<()> {
    let out: Vec<Value> = detection_records(inference)
        .iter()
        .map(|d| {
            json!({
                "image_id": d.image_id,
                "category_id": d.category_id,
                "bbox": d.bbox.map(|v| v as f32),
                "score": d.score as f32,
            })
        })
        .collect();
    write_json(path, &Value::Array(out))
}

/// Writes the ground truth of `indices` as a COCO file (so pycocotools / detectron2's
/// RotatedCOCOeval can check our numbers).
pub fn write_coco_gt(dataset: &PreparedDataset, indices: &[usize], path: &Path) -> Result<()> {
    let gt = coco_gt(dataset, indices)?;
    let images: Vec<Value> = gt
        .images
        .iter()
        .map(|im| {
            let mut o = im.attrs.clone();
            o.insert("id".into(), json!(im.id));
            o.insert("width".into(), json!(dataset.grid().width));
            o.insert("height".into(), json!(dataset.grid().height));
            Value::Object(o)
        })
        .collect();
    let annotations: Vec<Value> = gt
        .annotations
        .iter()
        .map(|a| json!({ "id": a.id, "image_id": a.image_id, "category_id": a.category_id, "bbox": a.bbox, "area": a.area, "iscrowd": 0 }))
        .collect();
    let categories: Vec<Value> = gt.categories.iter().map(|c| json!({ "id": c.id, "name": c.name })).collect();
    let doc = json!({ "images": images, "annotations": annotations, "categories": categories });
    write_json(path, &doc)
}

fn write_json(path: &Path, doc: &Value) -> Result<()> {
    let bytes = serde_json::to_vec(doc).expect("a JSON value always serialises");
    radiate_io::atomic::write_atomic(path, &bytes)
        .map_err(|source| DetectorError::Write { path: path.to_path_buf(), source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use coco_eval::obb::Obb;

    /// A vehicle-sized detection centred `x` m right of and `y` m ahead of the radar, on `grid`.
    fn car(grid: &Grid, x: f64, y: f64, score: f32) -> Detection {
        let m = grid.metres_per_pixel;
        let (cx, cy) = (grid.sensor_col + x / m, grid.sensor_row - y / m);
        Detection { obb: Obb::new(cx as f32, cy as f32, (1.8 / m) as f32, (4.5 / m) as f32, 0.0), class: 0, score }
    }

    #[test]
    fn range_bands_follow_the_grid_in_metres() {
        // A car found 10 m ahead, one missed 50 m to the right, a false positive 55 m behind:
        // on the full grid and on a down-sampled, cropped one the bands read the same metres.
        let full = Grid::new((1152, 1152), (576.0, 576.0), 0.173611, 1, None).unwrap();
        let half = Grid::new((1152, 1152), (576.0, 576.0), 0.173611, 2, Some((100, 50, 300, 400))).unwrap();
        for grid in [&full, &half] {
            let boxes = [car(grid, 0.0, 10.0, 1.0), car(grid, 50.0, 0.0, 1.0)];
            let anns = boxes
                .iter()
                .enumerate()
                .map(|(k, d)| {
                    let o = d.obb;
                    GtAnnotation {
                        id: k as u64 + 1,
                        image_id: 1,
                        category_id: 1,
                        bbox: [o.cx as f64, o.cy as f64, o.w as f64, o.h as f64, 0.0],
                        area: (o.w * o.h) as f64,
                        iscrowd: false,
                    }
                })
                .collect();
            let images = vec![ImageInfo { id: 1, attrs: Default::default() }];
            let gt = CocoGt::new("gt", IouType::Rotated, images, vec![Category { id: 1, name: "car".into() }], anns)
                .unwrap();
            let dets = [car(grid, 0.0, 10.0, 0.9), car(grid, 0.0, -55.0, 0.8)];
            let records = dets
                .iter()
                .map(|d| {
                    let o = d.obb;
                    coco_eval::Detection {
                        image_id: 1,
                        category_id: 1,
                        bbox: [o.cx as f64, o.cy as f64, o.w as f64, o.h as f64, 0.0],
                        score: d.score as f64,
                    }
                })
                .collect();
            let dt = CocoDt::new("dt", IouType::Rotated, records).unwrap();
            let bands = per_range(grid, &gt, &dt, false).unwrap();
            let labels: Vec<&str> = bands.iter().map(|b| b.label.as_str()).collect();
            assert_eq!(labels, ["0-20 m", "20-40 m", "40-70 m", "70-100 m"]);
            let n: Vec<usize> = bands.iter().map(|b| b.n_gt).collect();
            assert_eq!(n, [1, 0, 1, 0], "grid {grid:?}");
            // Within 20 m: found, and the false positive 55 m away is no concern of that band
            // (AP to pycocotools' eps in tp / (tp + fp + eps)).
            assert!((bands[0].ap50 - 1.0).abs() < 1e-9 && (bands[0].ar100 - 1.0).abs() < 1e-9, "{:?}", bands[0]);
            assert_eq!((bands[1].ap50, bands[3].ap50), (-1.0, -1.0));
            assert_eq!((bands[2].ap50, bands[2].ar100), (0.0, 0.0));
        }
    }

    #[test]
    fn detections_inside_the_ego_are_dropped_and_vehicles_alongside_kept() {
        let full = Grid::new((1152, 1152), (576.0, 576.0), 0.173611, 1, None).unwrap();
        // Half resolution, cropped: the same metres must give the same verdicts.
        let half = Grid::new((1152, 1152), (576.0, 576.0), 0.173611, 2, Some((100, 50, 300, 400))).unwrap();
        for grid in [&full, &half] {
            let mut dets = vec![
                car(grid, 0.0, -2.5, 0.9),  // on the ego's roof: dropped
                car(grid, 1.3, -2.5, 0.8),  // a third of it inside the outline: dropped
                car(grid, 2.0, -2.5, 0.7),  // alongside, touching at most: kept
                car(grid, 0.0, -8.0, 0.6),  // following 5.75 m behind the tailgate: kept
                car(grid, -3.5, 20.0, 0.5), // ahead in the next lane: kept
            ];
            drop_inside_ego(&mut dets, grid);
            let kept: Vec<f32> = dets.iter().map(|d| d.score).collect();
            assert_eq!(kept, vec![0.7, 0.6, 0.5], "grid {grid:?}");
        }
        // The share is exact for axis-aligned boxes: 0.6 m of 1.8 m across, the whole length.
        let ego = Obb::new(0.0, 2.0, 2.0, 6.0, 0.0);
        let share = ego_share(&Obb::new(1.3, 2.5, 1.8, 4.5, 0.0), &ego);
        assert!((share - 0.6 / 1.8).abs() < 1e-5, "{share}");
    }
}
