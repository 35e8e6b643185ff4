//! The COCO evaluator: pycocotools' `COCOeval.evaluate / accumulate / summarize`, step for step,
//! for axis-aligned boxes and (as detectron2's `RotatedCOCOeval`) oriented boxes.
//!
//! What is kept exactly (pycocotools 2.0.11 `cocoeval.py`): thresholds from numpy's `linspace`;
//! images and categories sorted by id; per (image, category) detections stably sorted by
//! descending score and cut to the largest maxDet; ground truth with `_ignore` (crowd, or area
//! outside the range, bounds inclusive) stably sorted last; greedy matching per threshold where a
//! detection takes the unmatched ground truth of the highest IoU >= `min(t, 1 - 1e-10)` (a later
//! one wins ties), stops at ignored ground truth once matched to a regular one, and crowd ground
//! truth matches many; unmatched detections outside the area range are ignored. Accumulation
//! concatenates images in id order, stably sorts by score, `precision = tp / (tp + fp + eps)`
//! with `eps = np.spacing(1)`, made monotone from the right, sampled at the recall thresholds by
//! a left `searchsorted`; settings with no ground truth stay -1 and are left out of the means.
//! Rotated IoU values are float32 and, as in `RotatedCOCOeval` (torch tensors), compared with the
//! thresholds in float32.

use std::collections::{BTreeMap, HashMap};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::dataset::{CocoDt, CocoGt, IouType};
use crate::obb::{Obb, iou_aabb, iou_rotated_matrix};

/// An object-area range `[min, max]` (inclusive, as pycocotools) with its summary label.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AreaRange {
    /// Label used by the summary (`all`, `small`, `medium`, `large`).
    pub label: String,
    /// Smallest area in the range.
    pub min: f64,
    /// Largest area in the range.
    pub max: f64,
}

/// What [`Params::area_ranges`] are compared with, for ground truth and detections alike.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum SizeMeasure {
    /// The box's area, as pycocotools: the annotation's `area`, a detection's `w * h`.
    #[default]
    Area,
    /// The distance (pixels) of the box's centre from the point `(x, y)`: with range bands as
    /// the "area" ranges, AP and AR by range from a sensor at that point. The same as running
    /// pycocotools with every annotation's and every detection's `area` set to that distance:
    /// ground truth outside a band is ignored, and so are the unmatched detections outside it.
    DistanceFrom {
        /// Column of the point.
        x: f64,
        /// Row of the point.
        y: f64,
    },
}

impl SizeMeasure {
    /// The size of a box (`bbox` in `layout`, `area` its area) under this measure.
    pub fn of(self, layout: IouType, bbox: &[f64; 5], area: f64) -> f64 {
        match self {
            SizeMeasure::Area => area,
            SizeMeasure::DistanceFrom { x, y } => {
                let (cx, cy) = match layout {
                    IouType::Bbox => (bbox[0] + bbox[2] / 2.0, bbox[1] + bbox[3] / 2.0),
                    IouType::Rotated => (bbox[0], bbox[1]),
                };
                (cx - x).hypot(cy - y)
            }
        }
    }
}

/// Evaluation parameters; [`Params::new`] gives pycocotools' defaults for boxes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Params {
    /// Box layout and overlap.
    pub iou_type: IouType,
    /// IoU thresholds (pycocotools: `np.linspace(.5, 0.95, 10)`).
    pub iou_thrs: Vec<f64>,
    /// Recall thresholds (pycocotools: `np.linspace(.0, 1.00, 101)`).
    pub rec_thrs: Vec<f64>,
    /// Maximum detections per image (pycocotools: `[1, 10, 100]`); sorted before use.
    pub max_dets: Vec<usize>,
    /// Area ranges (pycocotools: all `[0, 1e10]`, small `[0, 32^2]`, medium `[32^2, 96^2]`,
    /// large `[96^2, 1e10]`).
    pub area_ranges: Vec<AreaRange>,
    /// Evaluate only these images (pycocotools' `params.imgIds`); `None` = every GT image.
    pub img_ids: Option<Vec<i64>>,
    /// Drop images without any ground truth box before evaluating (the RADIATE baseline drops
    /// frames without a vehicle). Off in pycocotools.
    pub drop_images_without_gt: bool,
    /// What the area ranges measure (pycocotools: the area).
    #[serde(default)]
    pub size: SizeMeasure,
}

impl Params {
    /// pycocotools' `Params(iouType='bbox').setDetParams()` defaults, for either IoU type.
    pub fn new(iou_type: IouType) -> Self {
        Self {
            iou_type,
            iou_thrs: linspace(0.5, 0.95, ((0.95f64 - 0.5) / 0.05).round() as usize + 1),
            rec_thrs: linspace(0.0, 1.0, ((1.0f64 - 0.0) / 0.01).round() as usize + 1),
            max_dets: vec![1, 10, 100],
            area_ranges: vec![
                AreaRange { label: "all".into(), min: 0.0, max: 1e5f64.powi(2) },
                AreaRange { label: "small".into(), min: 0.0, max: 32.0 * 32.0 },
                AreaRange { label: "medium".into(), min: 32.0 * 32.0, max: 96.0 * 96.0 },
                AreaRange { label: "large".into(), min: 96.0 * 96.0, max: 1e5f64.powi(2) },
            ],
            img_ids: None,
            drop_images_without_gt: false,
            size: SizeMeasure::Area,
        }
    }

    /// The same parameters with other IoU thresholds (e.g. MVDNet's `[0.5, 0.65, 0.8]`).
    pub fn with_iou_thrs(mut self, thrs: &[f64]) -> Self {
        self.iou_thrs = thrs.to_vec();
        self
    }
}

/// `numpy.linspace(start, stop, num, endpoint=True)` with numpy's exact values:
/// `i * ((stop - start) / (num - 1)) + start`, the last element set to `stop`.
pub fn linspace(start: f64, stop: f64, num: usize) -> Vec<f64> {
    if num == 0 {
        return Vec::new();
    }
    if num == 1 {
        return vec![start];
    }
    let div = (num - 1) as f64;
    let delta = stop - start;
    let step = delta / div;
    let mut y: Vec<f64> = if step == 0.0 {
        (0..num).map(|i| i as f64 / div * delta + start).collect()
    } else {
        (0..num).map(|i| i as f64 * step + start).collect()
    };
    y[num - 1] = stop;
    y
}

/// Ground truth and detections that do not fit together, or unusable parameters.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Ground truth and detections were loaded for different IoU types.
    #[error("ground truth {gt} holds {gt_type:?} boxes but detections {dt} hold {dt_type:?} boxes")]
    IouTypeMismatch {
        /// Ground truth label.
        gt: String,
        /// Its IoU type.
        gt_type: IouType,
        /// Detections label.
        dt: String,
        /// Their IoU type.
        dt_type: IouType,
    },
    /// A detection refers to an image the ground truth does not have (pycocotools: "Results do
    /// not correspond to current coco set").
    #[error("{source_name}: [{index}].image_id: image {image_id} is not in the ground truth images")]
    UnknownImage {
        /// Detections label.
        source_name: String,
        /// Index of the detection.
        index: usize,
        /// Its image id.
        image_id: i64,
    },
    /// A detection refers to a category the ground truth does not have.
    #[error("{source_name}: [{index}].category_id: category {category_id} is not in the ground truth categories")]
    UnknownCategory {
        /// Detections label.
        source_name: String,
        /// Index of the detection.
        index: usize,
        /// Its category id.
        category_id: i64,
    },
    /// `params.img_ids` names an image the ground truth does not have.
    #[error("params.img_ids: image {0} is not in the ground truth images")]
    UnknownParamImage(i64),
    /// A parameter list is empty or out of range.
    #[error("params.{field}: {message}")]
    BadParams {
        /// The parameter.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// One category's share of the result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CategoryResult {
    /// Category id.
    pub id: i64,
    /// Category name.
    pub name: String,
    /// Ground truth boxes that count (not crowd) in the evaluated images.
    pub n_gt: usize,
    /// Detections in the evaluated images.
    pub n_dt: usize,
    /// AP averaged over the IoU thresholds (area all, the largest maxDet); -1 without GT.
    pub ap: f64,
    /// AP at IoU 0.5 when 0.5 is among the thresholds, else -1.
    pub ap50: f64,
    /// AP at IoU 0.75 when 0.75 is among the thresholds, else -1.
    pub ap75: f64,
    /// AR (area all, the largest maxDet) averaged over the thresholds; -1 without GT.
    pub ar: f64,
    /// AP at each IoU threshold of the parameters, in their order.
    pub ap_per_iou: Vec<f64>,
}

/// The accumulated evaluation: pycocotools' `eval['precision']`, `eval['recall']`,
/// `eval['scores']`, the 12 `stats`, and per-category numbers.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalResult {
    /// The parameters used (max_dets sorted).
    pub params: Params,
    /// Evaluated images, sorted.
    pub img_ids: Vec<i64>,
    /// Evaluated categories, sorted by id.
    pub cat_ids: Vec<i64>,
    /// Precision, shape `(T, R, K, A, M)` row-major; -1 where a setting has no ground truth.
    pub precision: Vec<f64>,
    /// Recall, shape `(T, K, A, M)`; -1 where a setting has no ground truth.
    pub recall: Vec<f64>,
    /// Score at each precision sample, shape `(T, R, K, A, M)`.
    pub scores: Vec<f64>,
    /// pycocotools' 12 numbers: AP, AP50, AP75, APs, APm, APl, AR1, AR10, AR100, ARs, ARm, ARl.
    pub stats: [f64; 12],
    /// Per category, in `cat_ids` order.
    pub per_category: Vec<CategoryResult>,
}

/// The labels of the 12 stats, in order.
pub const STAT_NAMES: [&str; 12] =
    ["AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl"];

impl EvalResult {
    /// `(T, R, K, A, M)`.
    pub fn dims(&self) -> (usize, usize, usize, usize, usize) {
        let p = &self.params;
        (p.iou_thrs.len(), p.rec_thrs.len(), self.cat_ids.len(), p.area_ranges.len(), p.max_dets.len())
    }

    /// `precision[t, r, k, a, m]`.
    pub fn precision_at(&self, t: usize, r: usize, k: usize, a: usize, m: usize) -> f64 {
        let (_, nr, nk, na, nm) = self.dims();
        self.precision[(((t * nr + r) * nk + k) * na + a) * nm + m]
    }

    /// `recall[t, k, a, m]`.
    pub fn recall_at(&self, t: usize, k: usize, a: usize, m: usize) -> f64 {
        let (_, _, nk, na, nm) = self.dims();
        self.recall[((t * nk + k) * na + a) * nm + m]
    }

    /// pycocotools' `summarize()` output: the 12 lines it prints, identical in layout.
    pub fn summarize_text(&self) -> String {
        let p = &self.params;
        let md = summary_max_dets(p);
        let rows: [(bool, Option<f64>, &str, usize); 12] = [
            (true, None, "all", 100),
            (true, Some(0.5), "all", md[2]),
            (true, Some(0.75), "all", md[2]),
            (true, None, "small", md[2]),
            (true, None, "medium", md[2]),
            (true, None, "large", md[2]),
            (false, None, "all", md[0]),
            (false, None, "all", md[1]),
            (false, None, "all", md[2]),
            (false, None, "small", md[2]),
            (false, None, "medium", md[2]),
            (false, None, "large", md[2]),
        ];
        let mut out = String::new();
        for (i, (ap, iou_thr, area, max_det)) in rows.iter().enumerate() {
            let title = if *ap { "Average Precision" } else { "Average Recall" };
            let kind = if *ap { "(AP)" } else { "(AR)" };
            let iou = match iou_thr {
                None => format!(
                    "{:.2}:{:.2}",
                    p.iou_thrs.first().copied().unwrap_or(f64::NAN),
                    p.iou_thrs.last().copied().unwrap_or(f64::NAN)
                ),
                Some(t) => format!("{t:.2}"),
            };
            out.push_str(&format!(
                " {title:<18} {kind} @[ IoU={iou:<9} | area={area:>6} | maxDets={max_det:>3} ] = {:.3}\n",
                self.stats[i]
            ));
        }
        out
    }

    /// AP (area all, the largest maxDet) at one IoU threshold of the parameters, averaged over
    /// categories with ground truth; `None` when `thr` is not among the thresholds (exact match,
    /// as pycocotools' `np.where(iouThr == p.iouThrs)`).
    pub fn ap_at_iou(&self, thr: f64) -> Option<f64> {
        let t = self.params.iou_thrs.iter().position(|&x| x == thr)?;
        let a = self.params.area_ranges.iter().position(|r| r.label == "all")?;
        let m = self.params.max_dets.len() - 1;
        let (_, nr, nk, _, _) = self.dims();
        Some(mean_valid(
            (0..nr).flat_map(|r| (0..nk).map(move |k| (r, k))).map(|(r, k)| self.precision_at(t, r, k, a, m)),
        ))
    }

    /// `(threshold, AP)` for every IoU threshold of the parameters.
    pub fn ap_per_iou(&self) -> Vec<(f64, f64)> {
        self.params.iou_thrs.iter().map(|&t| (t, self.ap_at_iou(t).unwrap_or(-1.0))).collect()
    }

    /// Precision-recall curves as CSV (`category_id,category,iou_thr,recall,precision`): COCO's
    /// interpolated precision at each recall threshold, area all, the largest maxDet, every IoU
    /// threshold and category. Rows with precision -1 (no ground truth) are left out.
    pub fn pr_curve_csv(&self) -> String {
        let mut out = String::from("category_id,category,iou_thr,recall,precision\n");
        let Some(a) = self.params.area_ranges.iter().position(|r| r.label == "all") else {
            return out;
        };
        let m = self.params.max_dets.len() - 1;
        for (k, cat) in self.per_category.iter().enumerate() {
            for (t, thr) in self.params.iou_thrs.iter().enumerate() {
                for (r, rec) in self.params.rec_thrs.iter().enumerate() {
                    let p = self.precision_at(t, r, k, a, m);
                    if p > -1.0 {
                        out.push_str(&format!("{},{},{thr},{rec},{p}\n", cat.id, csv_field(&cat.name)));
                    }
                }
            }
        }
        out
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

/// The three maxDets the summary uses (pycocotools indexes `maxDets[0..3]`; shorter lists
/// repeat their last entry).
fn summary_max_dets(p: &Params) -> [usize; 3] {
    let md = &p.max_dets;
    let get = |i: usize| md.get(i).or(md.last()).copied().unwrap_or(0);
    [get(0), get(1), get(2)]
}

/// Mean of the entries > -1, or -1 when there are none (pycocotools `np.mean(s[s > -1])`).
fn mean_valid(values: impl Iterator<Item = f64>) -> f64 {
    let valid: Vec<f64> = values.filter(|&v| v > -1.0).collect();
    if valid.is_empty() { -1.0 } else { pairwise_sum(&valid) / valid.len() as f64 }
}

/// numpy's pairwise summation (`DOUBLE_pairwise_sum`, blocks of 8, leaves of <= 128), so means
/// round as `np.mean` does.
fn pairwise_sum(a: &[f64]) -> f64 {
    let n = a.len();
    if n < 8 {
        let mut res = 0.0;
        for &x in a {
            res += x;
        }
        res
    } else if n <= 128 {
        let mut r = [0.0f64; 8];
        r.copy_from_slice(&a[..8]);
        let mut i = 8;
        while i < n - n % 8 {
            for j in 0..8 {
                r[j] += a[i + j];
            }
            i += 8;
        }
        let mut res = (r[0] + r[1] + (r[2] + r[3])) + (r[4] + r[5] + (r[6] + r[7]));
        while i < n {
            res += a[i];
            i += 1;
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        pairwise_sum(&a[..n2]) + pairwise_sum(&a[n2..])
    }
}

/// Bit flags of one detection at one IoU threshold (pycocotools' `dtMatches != 0`, `dtIgnore`).
const MATCHED: u8 = 1;
const IGNORED: u8 = 2;

/// pycocotools' `evalImgs` entry for one (image, category), all area ranges, maxDet = the largest.
#[derive(Clone, Debug)]
pub struct ImageCategoryEval {
    /// Scores of the kept detections, highest first.
    pub scores: Vec<f64>,
    /// Per area range: count of non-ignored GT and the flags `(D, T)`.
    areas: Vec<AreaEval>,
}

#[derive(Clone, Debug)]
struct AreaEval {
    n_gt_regular: usize,
    flags: Vec<u8>,
}

/// The per-image results of [`Evaluator::evaluate_images`], indexed `[k * I + i]` as
/// pycocotools' `evalImgs` (None where an image has neither GT nor detections of a category).
#[derive(Clone, Debug)]
pub struct ImageEvals {
    n_images: usize,
    entries: Vec<Option<ImageCategoryEval>>,
}

/// Evaluates one set of detections against one ground truth.
#[derive(Debug)]
pub struct Evaluator<'a> {
    gt: &'a CocoGt,
    dt: &'a CocoDt,
    params: Params,
    img_ids: Vec<i64>,
    cat_ids: Vec<i64>,
    /// GT annotation indices grouped by bucket `i * K + k`, file order within a bucket.
    gt_offsets: Vec<usize>,
    gt_items: Vec<u32>,
    dt_offsets: Vec<usize>,
    dt_items: Vec<u32>,
}

impl<'a> Evaluator<'a> {
    /// Checks that detections and parameters fit the ground truth and groups boxes by image and
    /// category. A detection on an image or category the ground truth lacks is an error.
    pub fn new(gt: &'a CocoGt, dt: &'a CocoDt, mut params: Params) -> Result<Self, EvalError> {
        if gt.iou_type != dt.iou_type || gt.iou_type != params.iou_type {
            return Err(EvalError::IouTypeMismatch {
                gt: gt.source_name.clone(),
                gt_type: gt.iou_type,
                dt: dt.source_name.clone(),
                dt_type: if dt.iou_type != gt.iou_type { dt.iou_type } else { params.iou_type },
            });
        }
        if params.iou_thrs.is_empty() || params.iou_thrs.iter().any(|t| !(0.0..=1.0).contains(t)) {
            return Err(EvalError::BadParams {
                field: "iou_thrs",
                message: format!("expected values in [0, 1], found {:?}", params.iou_thrs),
            });
        }
        if params.rec_thrs.is_empty() || params.rec_thrs.windows(2).any(|w| w[0] > w[1]) {
            return Err(EvalError::BadParams {
                field: "rec_thrs",
                message: "expected a non-empty ascending list".into(),
            });
        }
        if params.max_dets.is_empty() || params.area_ranges.is_empty() {
            return Err(EvalError::BadParams {
                field: "max_dets/area_ranges",
                message: "expected non-empty lists".into(),
            });
        }
        params.max_dets.sort_unstable();
        let gt_images: HashMap<i64, ()> = gt.images.iter().map(|im| (im.id, ())).collect();
        let cat_set: HashMap<i64, ()> = gt.categories.iter().map(|c| (c.id, ())).collect();
        for (index, d) in dt.detections.iter().enumerate() {
            if !gt_images.contains_key(&d.image_id) {
                return Err(EvalError::UnknownImage {
                    source_name: dt.source_name.clone(),
                    index,
                    image_id: d.image_id,
                });
            }
            if !cat_set.contains_key(&d.category_id) {
                return Err(EvalError::UnknownCategory {
                    source_name: dt.source_name.clone(),
                    index,
                    category_id: d.category_id,
                });
            }
        }
        let mut img_ids: Vec<i64> = match &params.img_ids {
            Some(ids) => {
                if let Some(bad) = ids.iter().find(|id| !gt_images.contains_key(id)) {
                    return Err(EvalError::UnknownParamImage(*bad));
                }
                ids.clone()
            }
            None => gt.images.iter().map(|im| im.id).collect(),
        };
        if params.drop_images_without_gt {
            let with_gt: HashMap<i64, ()> = gt.annotations.iter().map(|a| (a.image_id, ())).collect();
            img_ids.retain(|id| with_gt.contains_key(id));
        }
        img_ids.sort_unstable();
        img_ids.dedup();
        let mut cat_ids: Vec<i64> = gt.categories.iter().map(|c| c.id).collect();
        cat_ids.sort_unstable();
        let img_index: HashMap<i64, usize> = img_ids.iter().enumerate().map(|(i, &id)| (id, i)).collect();
        let cat_index: HashMap<i64, usize> = cat_ids.iter().enumerate().map(|(k, &id)| (id, k)).collect();
        let n_buckets = img_ids.len() * cat_ids.len();
        let bucket = |image_id: i64, category_id: i64| -> Option<usize> {
            Some(img_index.get(&image_id)? * cat_ids.len() + cat_index[&category_id])
        };
        let (gt_offsets, gt_items) = group(n_buckets, gt.annotations.iter().map(|a| bucket(a.image_id, a.category_id)));
        let (dt_offsets, dt_items) = group(n_buckets, dt.detections.iter().map(|d| bucket(d.image_id, d.category_id)));
        Ok(Self { gt, dt, params, img_ids, cat_ids, gt_offsets, gt_items, dt_offsets, dt_items })
    }

    /// The parameters in use (max_dets sorted).
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The evaluated image ids, sorted.
    pub fn img_ids(&self) -> &[i64] {
        &self.img_ids
    }

    /// pycocotools `evaluate()` then `accumulate()` then the summary numbers.
    pub fn evaluate(&self) -> EvalResult {
        let evals = self.evaluate_images();
        self.accumulate(&evals, None)
    }

    /// pycocotools' `evaluate()`: per (image, category) matching at every area range and IoU
    /// threshold, images in parallel.
    pub fn evaluate_images(&self) -> ImageEvals {
        let n_img = self.img_ids.len();
        let n_cat = self.cat_ids.len();
        let per_image: Vec<Vec<Option<ImageCategoryEval>>> = (0..n_img)
            .into_par_iter()
            .map(|i| (0..n_cat).map(|k| self.evaluate_bucket(i * n_cat + k)).collect())
            .collect();
        let mut entries = vec![None; n_img * n_cat];
        for (i, row) in per_image.into_iter().enumerate() {
            for (k, e) in row.into_iter().enumerate() {
                entries[k * n_img + i] = e;
            }
        }
        ImageEvals { n_images: n_img, entries }
    }

    /// pycocotools' `evaluateImg` for one bucket, at every area range, maxDet = the largest.
    fn evaluate_bucket(&self, b: usize) -> Option<ImageCategoryEval> {
        let gts = &self.gt_items[self.gt_offsets[b]..self.gt_offsets[b + 1]];
        let dts_all = &self.dt_items[self.dt_offsets[b]..self.dt_offsets[b + 1]];
        if gts.is_empty() && dts_all.is_empty() {
            return None;
        }
        let p = &self.params;
        let max_det = *p.max_dets.last().expect("max_dets checked non-empty");
        // Detections: stable sort by descending score (numpy mergesort of -score), cut.
        let mut dts: Vec<u32> = dts_all.to_vec();
        dts.sort_by(|&x, &y| {
            let (sx, sy) = (self.dt.detections[x as usize].score, self.dt.detections[y as usize].score);
            sy.partial_cmp(&sx).expect("scores are finite")
        });
        dts.truncate(max_det);
        let n_d = dts.len();
        let n_g = gts.len();
        let ious = self.ious(&dts, gts);
        let rotated = p.iou_type == IouType::Rotated;
        // Effective thresholds: min(t, 1 - 1e-10), rounded to f32 for rotated (torch compares a
        // float32 tensor with a Python float in float32).
        let thr_eff: Vec<f64> = p
            .iou_thrs
            .iter()
            .map(|&t| {
                let e = t.min(1.0 - 1e-10);
                if rotated { f64::from(e as f32) } else { e }
            })
            .collect();
        let thr_min = thr_eff.iter().copied().fold(f64::INFINITY, f64::min);
        let crowd: Vec<bool> = gts.iter().map(|&g| self.gt.annotations[g as usize].iscrowd).collect();
        let layout = p.iou_type;
        let dt_area: Vec<f64> = dts
            .iter()
            .map(|&d| {
                let det = &self.dt.detections[d as usize];
                p.size.of(layout, &det.bbox, det.area())
            })
            .collect();
        let gt_size: Vec<f64> = gts
            .iter()
            .map(|&g| {
                let a = &self.gt.annotations[g as usize];
                p.size.of(layout, &a.bbox, a.area)
            })
            .collect();
        let n_t = p.iou_thrs.len();
        let mut areas = Vec::with_capacity(p.area_ranges.len());
        let mut order: Vec<usize> = Vec::with_capacity(n_g);
        let mut cand_offsets: Vec<usize> = Vec::with_capacity(n_d + 1);
        let mut cands: Vec<usize> = Vec::new();
        let mut gt_matched = vec![false; n_g];
        for rng in &p.area_ranges {
            let ignore: Vec<bool> = gts
                .iter()
                .zip(&gt_size)
                .map(|(&g, &size)| self.gt.annotations[g as usize].iscrowd || size < rng.min || size > rng.max)
                .collect();
            // GT order: stable sort by ignore flag (regular first).
            order.clear();
            order.extend((0..n_g).filter(|&g| !ignore[g]));
            let n_gt_regular = order.len();
            order.extend((0..n_g).filter(|&g| ignore[g]));
            // Per detection, the GT (in sorted order) that can match at the lowest threshold.
            cand_offsets.clear();
            cands.clear();
            cand_offsets.push(0);
            for d in 0..n_d {
                for (pos, &g) in order.iter().enumerate() {
                    if ious[d * n_g + g] >= thr_min {
                        cands.push(pos);
                    }
                }
                cand_offsets.push(cands.len());
            }
            let mut flags = vec![0u8; n_t * n_d];
            if n_g > 0 && n_d > 0 {
                for (t, &thr) in thr_eff.iter().enumerate() {
                    gt_matched.iter_mut().for_each(|m| *m = false);
                    for d in 0..n_d {
                        let mut best = thr;
                        let mut m: Option<usize> = None;
                        for &pos in &cands[cand_offsets[d]..cand_offsets[d + 1]] {
                            let g = order[pos];
                            if gt_matched[pos] && !crowd[g] {
                                continue;
                            }
                            if let Some(mp) = m {
                                if !ignore[order[mp]] && ignore[g] {
                                    break;
                                }
                            }
                            let iou = ious[d * n_g + g];
                            if iou < best {
                                continue;
                            }
                            best = iou;
                            m = Some(pos);
                        }
                        if let Some(mp) = m {
                            let ig = if ignore[order[mp]] { IGNORED } else { 0 };
                            flags[d * n_t + t] = MATCHED | ig;
                            gt_matched[mp] = true;
                        }
                    }
                }
            }
            // Unmatched detections outside the area range are ignored.
            for d in 0..n_d {
                if dt_area[d] < rng.min || dt_area[d] > rng.max {
                    for t in 0..n_t {
                        if flags[d * n_t + t] & MATCHED == 0 {
                            flags[d * n_t + t] |= IGNORED;
                        }
                    }
                }
            }
            areas.push(AreaEval { n_gt_regular, flags });
        }
        let scores = dts.iter().map(|&d| self.dt.detections[d as usize].score).collect();
        Some(ImageCategoryEval { scores, areas })
    }

    /// IoU of the sorted detections against the bucket's GT, row-major `(D, G)`, in f64 (bbox:
    /// pycocotools `bbIou`; rotated: detectron2's float32 IoU widened).
    fn ious(&self, dts: &[u32], gts: &[u32]) -> Vec<f64> {
        match self.params.iou_type {
            IouType::Bbox => {
                let mut out = Vec::with_capacity(dts.len() * gts.len());
                for &d in dts {
                    let db = &self.dt.detections[d as usize].bbox;
                    let db = [db[0], db[1], db[2], db[3]];
                    for &g in gts {
                        let ann = &self.gt.annotations[g as usize];
                        let gb = [ann.bbox[0], ann.bbox[1], ann.bbox[2], ann.bbox[3]];
                        out.push(iou_aabb(&db, &gb, ann.iscrowd));
                    }
                }
                out
            }
            IouType::Rotated => {
                let to_obb = |b: &[f64; 5]| Obb::new(b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32, b[4] as f32);
                let a: Vec<Obb> = dts.iter().map(|&d| to_obb(&self.dt.detections[d as usize].bbox)).collect();
                let g: Vec<Obb> = gts.iter().map(|&g| to_obb(&self.gt.annotations[g as usize].bbox)).collect();
                iou_rotated_matrix(&a, &g).into_iter().map(f64::from).collect()
            }
        }
    }

    /// pycocotools' `accumulate()` and `summarize()` over the per-image results, for every
    /// evaluated image or only `subset` (image ids; the per-image results do not depend on which
    /// other images are evaluated, so this equals evaluating with `img_ids = subset`).
    pub fn accumulate(&self, evals: &ImageEvals, subset: Option<&[i64]>) -> EvalResult {
        let p = &self.params;
        let (n_t, n_r, n_k, n_a, n_m) =
            (p.iou_thrs.len(), p.rec_thrs.len(), self.cat_ids.len(), p.area_ranges.len(), p.max_dets.len());
        let image_slots: Vec<usize> = match subset {
            None => (0..evals.n_images).collect(),
            Some(ids) => {
                let mut slots: Vec<usize> = ids.iter().filter_map(|id| self.img_ids.binary_search(id).ok()).collect();
                slots.sort_unstable();
                slots.dedup();
                slots
            }
        };
        let mut precision = vec![-1.0; n_t * n_r * n_k * n_a * n_m];
        let mut recall = vec![-1.0; n_t * n_k * n_a * n_m];
        let mut scores = vec![-1.0; n_t * n_r * n_k * n_a * n_m];
        // One task per (category, maxDet): the score sort is shared by the area ranges.
        let tasks: Vec<(usize, usize)> = (0..n_k).flat_map(|k| (0..n_m).map(move |m| (k, m))).collect();
        let results: Vec<(usize, usize, Vec<Option<AccumCell>>)> =
            tasks.par_iter().map(|&(k, m)| (k, m, self.accumulate_cell(evals, &image_slots, k, m))).collect();
        for (k, m, per_area) in results {
            for (a, cell) in per_area.into_iter().enumerate() {
                let Some(cell) = cell else { continue };
                for t in 0..n_t {
                    recall[((t * n_k + k) * n_a + a) * n_m + m] = cell.recall[t];
                    for r in 0..n_r {
                        let idx = (((t * n_r + r) * n_k + k) * n_a + a) * n_m + m;
                        precision[idx] = cell.precision[t * n_r + r];
                        scores[idx] = cell.scores[t * n_r + r];
                    }
                }
            }
        }
        let img_ids: Vec<i64> = image_slots.iter().map(|&i| self.img_ids[i]).collect();
        let mut result = EvalResult {
            params: p.clone(),
            img_ids,
            cat_ids: self.cat_ids.clone(),
            precision,
            recall,
            scores,
            stats: [-1.0; 12],
            per_category: Vec::new(),
        };
        result.stats = summarize_stats(&result);
        result.per_category = self.per_category(&result, &image_slots);
        result
    }

    fn accumulate_cell(&self, evals: &ImageEvals, slots: &[usize], k: usize, m: usize) -> Vec<Option<AccumCell>> {
        let p = &self.params;
        let (n_t, n_r, n_a) = (p.iou_thrs.len(), p.rec_thrs.len(), p.area_ranges.len());
        let max_det = p.max_dets[m];
        let n_img = evals.n_images;
        let e_list: Vec<&ImageCategoryEval> =
            slots.iter().filter_map(|&i| evals.entries[k * n_img + i].as_ref()).collect();
        if e_list.is_empty() {
            return vec![None; n_a];
        }
        // Concatenate the first maxDet detections of each image in image order, stable sort.
        let mut entries: Vec<(f64, u32, u32)> = Vec::new();
        for (e, ev) in e_list.iter().enumerate() {
            for (d, &s) in ev.scores.iter().take(max_det).enumerate() {
                entries.push((s, e as u32, d as u32));
            }
        }
        entries.sort_by(|x, y| y.0.partial_cmp(&x.0).expect("scores are finite"));
        let nd = entries.len();
        let mut rc = vec![0.0f64; nd];
        let mut pr = vec![0.0f64; nd];
        let mut out = Vec::with_capacity(n_a);
        for a in 0..n_a {
            let npig: usize = e_list.iter().map(|ev| ev.areas[a].n_gt_regular).sum();
            if npig == 0 {
                out.push(None);
                continue;
            }
            let mut cell =
                AccumCell { precision: vec![0.0; n_t * n_r], scores: vec![0.0; n_t * n_r], recall: vec![0.0; n_t] };
            // The flags of the sorted detections, gathered once: (nd, T), contiguous.
            let mut gathered = Vec::with_capacity(nd * n_t);
            for &(_, e, d) in &entries {
                let d = d as usize;
                gathered.extend_from_slice(&e_list[e as usize].areas[a].flags[d * n_t..(d + 1) * n_t]);
            }
            for t in 0..n_t {
                let (mut tp, mut fp) = (0.0f64, 0.0f64);
                for j in 0..nd {
                    let f = gathered[j * n_t + t];
                    if f & IGNORED == 0 {
                        if f & MATCHED != 0 {
                            tp += 1.0;
                        } else {
                            fp += 1.0;
                        }
                    }
                    rc[j] = tp / npig as f64;
                    pr[j] = tp / (fp + tp + f64::EPSILON);
                }
                cell.recall[t] = if nd > 0 { rc[nd - 1] } else { 0.0 };
                for i in (1..nd).rev() {
                    if pr[i] > pr[i - 1] {
                        pr[i - 1] = pr[i];
                    }
                }
                for (ri, &thr) in p.rec_thrs.iter().enumerate() {
                    let pi = rc.partition_point(|&r| r < thr);
                    if pi >= nd {
                        break;
                    }
                    cell.precision[t * n_r + ri] = pr[pi];
                    cell.scores[t * n_r + ri] = entries[pi].0;
                }
            }
            out.push(Some(cell));
        }
        out
    }

    fn per_category(&self, result: &EvalResult, slots: &[usize]) -> Vec<CategoryResult> {
        let p = &self.params;
        let (n_t, n_r, _, _, n_m) = result.dims();
        let a_all = p.area_ranges.iter().position(|r| r.label == "all").unwrap_or(0);
        let m = n_m - 1;
        let evaluated: HashMap<i64, ()> = slots.iter().map(|&i| (self.img_ids[i], ())).collect();
        let mut n_gt: BTreeMap<i64, usize> = BTreeMap::new();
        let mut n_dt: BTreeMap<i64, usize> = BTreeMap::new();
        for a in &self.gt.annotations {
            if !a.iscrowd && evaluated.contains_key(&a.image_id) {
                *n_gt.entry(a.category_id).or_default() += 1;
            }
        }
        for d in &self.dt.detections {
            if evaluated.contains_key(&d.image_id) {
                *n_dt.entry(d.category_id).or_default() += 1;
            }
        }
        let names: HashMap<i64, &str> = self.gt.categories.iter().map(|c| (c.id, c.name.as_str())).collect();
        let t_of = |thr: f64| p.iou_thrs.iter().position(|&x| x == thr);
        self.cat_ids
            .iter()
            .enumerate()
            .map(|(k, &id)| {
                let ap_t = |t: usize| mean_valid((0..n_r).map(|r| result.precision_at(t, r, k, a_all, m)));
                CategoryResult {
                    id,
                    name: names[&id].to_string(),
                    n_gt: n_gt.get(&id).copied().unwrap_or(0),
                    n_dt: n_dt.get(&id).copied().unwrap_or(0),
                    ap: mean_valid(
                        (0..n_t)
                            .flat_map(|t| (0..n_r).map(move |r| (t, r)))
                            .map(|(t, r)| result.precision_at(t, r, k, a_all, m)),
                    ),
                    ap50: t_of(0.5).map_or(-1.0, ap_t),
                    ap75: t_of(0.75).map_or(-1.0, ap_t),
                    ar: mean_valid((0..n_t).map(|t| result.recall_at(t, k, a_all, m))),
                    ap_per_iou: (0..n_t).map(ap_t).collect(),
                }
            })
            .collect()
    }

    /// Evaluates each group of images sharing a value of the image attribute `attr` (a key of
    /// COCO `images[i]`, e.g. `"weather"` or `"sequence"`), reusing the per-image results.
    /// Values are rendered as text (strings unquoted); images without the key form the group
    /// `"(missing)"`. Groups are sorted by value.
    pub fn breakdown(&self, evals: &ImageEvals, attr: &str) -> Vec<(String, EvalResult)> {
        let mut groups: BTreeMap<String, Vec<i64>> = BTreeMap::new();
        let evaluated: HashMap<i64, ()> = self.img_ids.iter().map(|&id| (id, ())).collect();
        for im in &self.gt.images {
            if !evaluated.contains_key(&im.id) {
                continue;
            }
            let key = match im.attrs.get(attr) {
                None => "(missing)".to_string(),
                Some(serde_json::Value::String(s)) => s.clone(),
                Some(v) => v.to_string(),
            };
            groups.entry(key).or_default().push(im.id);
        }
        groups.into_iter().map(|(value, ids)| (value, self.accumulate(evals, Some(&ids)))).collect()
    }

    /// Ground truth and detections of one category in the evaluated images, for VOC AP.
    pub(crate) fn category_boxes(&self, k: usize) -> Vec<(Vec<u32>, Vec<u32>)> {
        let n_k = self.cat_ids.len();
        (0..self.img_ids.len())
            .map(|i| {
                let b = i * n_k + k;
                (
                    self.gt_items[self.gt_offsets[b]..self.gt_offsets[b + 1]].to_vec(),
                    self.dt_items[self.dt_offsets[b]..self.dt_offsets[b + 1]].to_vec(),
                )
            })
            .collect()
    }

    pub(crate) fn gt(&self) -> &CocoGt {
        self.gt
    }

    pub(crate) fn dt(&self) -> &CocoDt {
        self.dt
    }

    pub(crate) fn cat_ids(&self) -> &[i64] {
        &self.cat_ids
    }

    pub(crate) fn pair_ious(&self, dts: &[u32], gts: &[u32]) -> Vec<f64> {
        self.ious(dts, gts)
    }
}

#[derive(Clone, Debug)]
struct AccumCell {
    precision: Vec<f64>,
    scores: Vec<f64>,
    recall: Vec<f64>,
}

/// Groups item indices by bucket (counting sort, stable): `(offsets, items)`.
fn group(n_buckets: usize, keys: impl Iterator<Item = Option<usize>> + Clone) -> (Vec<usize>, Vec<u32>) {
    let mut offsets = vec![0usize; n_buckets + 1];
    for b in keys.clone().flatten() {
        offsets[b + 1] += 1;
    }
    for b in 0..n_buckets {
        offsets[b + 1] += offsets[b];
    }
    let mut fill = offsets.clone();
    let mut items = vec![0u32; offsets[n_buckets]];
    for (idx, key) in keys.enumerate() {
        if let Some(b) = key {
            items[fill[b]] = idx as u32;
            fill[b] += 1;
        }
    }
    (offsets, items)
}

/// pycocotools' `_summarizeDets`: the 12 stats from the precision and recall arrays.
fn summarize_stats(res: &EvalResult) -> [f64; 12] {
    let md = summary_max_dets(&res.params);
    let summarize =
        |ap: bool, iou_thr: Option<f64>, area: &str, max_det: usize| res.summarize(ap, iou_thr, area, max_det);
    [
        summarize(true, None, "all", 100),
        summarize(true, Some(0.5), "all", md[2]),
        summarize(true, Some(0.75), "all", md[2]),
        summarize(true, None, "small", md[2]),
        summarize(true, None, "medium", md[2]),
        summarize(true, None, "large", md[2]),
        summarize(false, None, "all", md[0]),
        summarize(false, None, "all", md[1]),
        summarize(false, None, "all", md[2]),
        summarize(false, None, "small", md[2]),
        summarize(false, None, "medium", md[2]),
        summarize(false, None, "large", md[2]),
    ]
}

impl EvalResult {
    /// pycocotools' `_summarize(ap, iouThr, areaRng, maxDets)`: the mean precision (`ap`) or
    /// recall over the valid cells of one area range (by label), one maxDet and one IoU threshold
    /// (`None`: all of them); -1 when no cell is valid (no ground truth there).
    pub fn summarize(&self, ap: bool, iou_thr: Option<f64>, area: &str, max_det: usize) -> f64 {
        let res = self;
        let p = &res.params;
        let (n_t, n_r, n_k, _, _) = res.dims();
        let a_idx: Vec<usize> =
            p.area_ranges.iter().enumerate().filter(|(_, r)| r.label == area).map(|(i, _)| i).collect();
        let m_idx: Vec<usize> = p.max_dets.iter().enumerate().filter(|(_, m)| **m == max_det).map(|(i, _)| i).collect();
        let t_idx: Vec<usize> = match iou_thr {
            None => (0..n_t).collect(),
            Some(thr) => (0..n_t).filter(|&t| p.iou_thrs[t] == thr).collect(),
        };
        let mut values = Vec::new();
        // numpy order of s[t][:, :, aind, mind]: t, r, k, a, m.
        for &t in &t_idx {
            if ap {
                for r in 0..n_r {
                    for k in 0..n_k {
                        for &a in &a_idx {
                            for &m in &m_idx {
                                values.push(res.precision_at(t, r, k, a, m));
                            }
                        }
                    }
                }
            } else {
                for k in 0..n_k {
                    for &a in &a_idx {
                        for &m in &m_idx {
                            values.push(res.recall_at(t, k, a, m));
                        }
                    }
                }
            }
        }
        mean_valid(values.into_iter())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Category, CocoGt, Detection, GtAnnotation, ImageInfo};

    #[test]
    fn thresholds_are_numpy_linspace() {
        let p = Params::new(IouType::Bbox);
        // Values printed by numpy 2.4.6: np.linspace(.5, 0.95, 10).
        assert_eq!(p.iou_thrs[8], 0.8999999999999999);
        assert_eq!(p.iou_thrs[5], 0.75);
        assert_eq!(p.iou_thrs[9], 0.95);
        assert_eq!(p.rec_thrs.len(), 101);
        assert_eq!(p.rec_thrs[7], 0.07);
        assert_eq!(p.rec_thrs[100], 1.0);
    }

    #[test]
    fn pairwise_sum_matches_naive_on_exact_values() {
        let v: Vec<f64> = (0..1000).map(|i| i as f64).collect();
        assert_eq!(pairwise_sum(&v), 499500.0);
    }

    fn gt_one_image(boxes: &[[f64; 4]]) -> CocoGt {
        let anns = boxes
            .iter()
            .enumerate()
            .map(|(i, b)| GtAnnotation {
                id: i as u64 + 1,
                image_id: 1,
                category_id: 1,
                bbox: [b[0], b[1], b[2], b[3], 0.0],
                area: b[2] * b[3],
                iscrowd: false,
            })
            .collect();
        CocoGt::new(
            "gt",
            IouType::Bbox,
            vec![ImageInfo { id: 1, attrs: Default::default() }],
            vec![Category { id: 1, name: "car".into() }],
            anns,
        )
        .unwrap()
    }

    #[test]
    fn perfect_detections_score_one() {
        let gt = gt_one_image(&[[0., 0., 10., 10.], [50., 50., 20., 20.]]);
        let dets = vec![
            Detection { image_id: 1, category_id: 1, bbox: [0., 0., 10., 10., 0.], score: 0.9 },
            Detection { image_id: 1, category_id: 1, bbox: [50., 50., 20., 20., 0.], score: 0.8 },
        ];
        let dt = CocoDt::new("dt", IouType::Bbox, dets).unwrap();
        let r = Evaluator::new(&gt, &dt, Params::new(IouType::Bbox)).unwrap().evaluate();
        // Both GT small (area < 1024): AP = APs = 1, APm = APl = -1; AR1 = 0.5 (one of two).
        assert_eq!(r.stats, [1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 0.5, 1.0, 1.0, 1.0, -1.0, -1.0]);
        let text = r.summarize_text();
        assert!(
            text.starts_with(" Average Precision  (AP) @[ IoU=0.50:0.95 | area=   all | maxDets=100 ] = 1.000\n"),
            "{text}"
        );
        assert!(
            text.contains(" Average Recall     (AR) @[ IoU=0.50:0.95 | area=medium | maxDets=100 ] = -1.000\n"),
            "{text}"
        );
        assert_eq!(r.per_category[0].ap, 1.0);
    }

    #[test]
    fn range_bands_are_area_ranges_over_the_distance_from_the_sensor() {
        // Sensor at (100, 100). A car 10 px away, found (score 0.9); one 50 px away, missed, and
        // a false positive 50 px away (0.8) and a small one far from both (0.7, 90 px).
        let gt = gt_one_image(&[[105., 95., 10., 10.], [145., 95., 10., 10.]]);
        let dets = vec![
            Detection { image_id: 1, category_id: 1, bbox: [105., 95., 10., 10., 0.], score: 0.9 },
            Detection { image_id: 1, category_id: 1, bbox: [95., 145., 10., 10., 0.], score: 0.8 },
            Detection { image_id: 1, category_id: 1, bbox: [185., 95., 10., 10., 0.], score: 0.7 },
        ];
        let dt = CocoDt::new("dt", IouType::Bbox, dets).unwrap();
        let mut params = Params::new(IouType::Bbox);
        params.size = SizeMeasure::DistanceFrom { x: 100.0, y: 100.0 };
        params.area_ranges = vec![
            AreaRange { label: "all".into(), min: 0.0, max: 1e10 },
            AreaRange { label: "near".into(), min: 0.0, max: 20.0 },
            AreaRange { label: "mid".into(), min: 20.0, max: 60.0 },
            AreaRange { label: "far".into(), min: 60.0, max: 1e10 },
        ];
        let r = Evaluator::new(&gt, &dt, params).unwrap().evaluate();
        // All: the 0.9 TP, then two FPs; recall 1/2 at precision 1 (recall thresholds 0..0.5,
        // 51 of 101, pycocotools' interpolation), so AP50 = 51 / 101.
        assert!((r.summarize(true, Some(0.5), "all", 100) - 51.0 / 101.0).abs() < 1e-12);
        // Near: only the found car counts; the FPs lie outside the band and match nothing, so
        // they are ignored: AP50 = 1 (to pycocotools' eps in tp / (tp + fp + eps)), AR = 1.
        assert!((r.summarize(true, Some(0.5), "near", 100) - 1.0).abs() < 1e-12);
        assert_eq!(r.summarize(false, None, "near", 100), 1.0);
        // Mid: the missed car and the FP 50 px away: AP 0, AR 0.
        assert_eq!(r.summarize(true, Some(0.5), "mid", 100), 0.0);
        assert_eq!(r.summarize(false, None, "mid", 100), 0.0);
        // Far: no ground truth, so -1, whatever the detections there.
        assert_eq!(r.summarize(true, Some(0.5), "far", 100), -1.0);
        // The default measure is the area: the same boxes are all "small" (100 px^2).
        let r = Evaluator::new(&gt, &dt, Params::new(IouType::Bbox)).unwrap().evaluate();
        assert!((r.stats[1] - 51.0 / 101.0).abs() < 1e-12);
        assert_eq!(r.summarize(true, Some(0.5), "small", 100), r.stats[1]);
    }

    #[test]
    fn unknown_image_is_an_error() {
        let gt = gt_one_image(&[[0., 0., 10., 10.]]);
        let dt = CocoDt::new(
            "dt.json",
            IouType::Bbox,
            vec![Detection { image_id: 7, category_id: 1, bbox: [0.; 5], score: 0.5 }],
        )
        .unwrap();
        let e = Evaluator::new(&gt, &dt, Params::new(IouType::Bbox)).unwrap_err().to_string();
        assert_eq!(e, "dt.json: [0].image_id: image 7 is not in the ground truth images");
    }
}
