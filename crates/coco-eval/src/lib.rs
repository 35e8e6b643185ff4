//! COCO evaluation identical to pycocotools for axis-aligned and oriented boxes, the workspace's
//! one rotated IoU, and the oriented-box conventions (the bottom layer's box geometry).
//!
//! ```no_run
//! use coco_eval::{CocoDt, CocoGt, Evaluator, IouType, Params};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let gt = CocoGt::from_json_str(&std::fs::read_to_string("gt.json")?, "gt.json", IouType::Rotated)?;
//! let dt = CocoDt::from_json_str(&std::fs::read_to_string("dt.json")?, "dt.json", IouType::Rotated)?;
//! let result = Evaluator::new(&gt, &dt, Params::new(IouType::Rotated))?.evaluate();
//! print!("{}", result.summarize_text());
//! # Ok(()) }
//! ```

/// Oriented boxes (detectron2 XYWHA): corners, hull, conversions; rotated IoU (detectron2's
/// algorithm, float32) and pycocotools' axis-aligned IoU. The only polygon-overlap code in the
/// workspace.
pub mod obb;

/// Box conventions: XYWHA normalisation, canonical form, clipping, axis-aligned hulls, mmrotate
/// `le90` and DOTA polygons (docs/BOX_CONVENTIONS.md). Other conventions exist only here.
pub mod boxes;

/// Ground truth (COCO format) and detections (COCO results): loading with field-naming errors,
/// and in-memory constructors.
pub mod dataset;

/// The pycocotools evaluator (evaluate, accumulate, summarize), per-category AP, AP at any IoU
/// thresholds, PR curves, breakdowns by image attribute.
pub mod eval;

/// VOC / DOTA AP (11-point and all-point).
pub mod voc;

pub use dataset::{Category, CocoDt, CocoError, CocoGt, Detection, GtAnnotation, ImageInfo, IouType};
pub use eval::{
    AreaRange, CategoryResult, EvalError, EvalResult, Evaluator, ImageEvals, Params, STAT_NAMES, SizeMeasure,
};
pub use obb::{Obb, iou_aabb, iou_rotated, iou_rotated_matrix};
pub use voc::{VocClassAp, VocMethod};
