//! Detection on a raw RADIATE sequence: every synchronised radar frame prepared exactly as the
//! model's training data was (the checkpoint keeps the preparation config), run through the
//! detector, and its boxes mapped back to source radar pixels; COCO results and a
//! RADIATE-annotation-style document of the whole sequence.

use radiate_io::{RadarBox, Sequence, Timestamp};
use serde_json::{Value, json};

use crate::checkpoint::Checkpoint;
use crate::error::Result;
use crate::model::Detector;

/// One detection in the source radar image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SourceDetection {
    /// The box in source radar pixels (detectron2 XYWHA), angle in `[0, 360)` as RADIATE writes.
    pub bbox: RadarBox,
    /// Class id (index into the checkpoint's classes).
    pub class: u32,
    /// Softmax probability of that class.
    pub score: f32,
}

/// One radar frame's detections.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameDetections {
    /// Radar frame number.
    pub radar_frame: u32,
    /// Radar timestamp.
    pub radar_time: Timestamp,
    /// Detections, best score first.
    pub detections: Vec<SourceDetection>,
}

/// What [`detect_sequence`] reports per radar frame.
#[derive(Clone, Copy, Debug)]
pub enum SequenceEvent<'a> {
    /// A frame was detected.
    Frame(&'a FrameDetections),
    /// A frame could not be prepared (e.g. no Lidar scan within the sync gap).
    Skipped {
        /// Radar frame number.
        radar_frame: u32,
        /// Why.
        reason: &'a str,
    },
}

/// The detections of a whole sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceDetections {
    /// meta.json `name`.
    pub sequence: String,
    /// Class names by id.
    pub classes: Vec<String>,
    /// Detected frames, in radar order.
    pub frames: Vec<FrameDetections>,
    /// Frames that could not be prepared, with the reason.
    pub skipped: Vec<(u32, String)>,
}

/// Runs `det` (loaded from `ckpt`) on every radar frame of `seq`; `on_event` sees each frame as
/// it is done (for rendering or progress) and may stop the run with an error.
pub fn detect_sequence(
    det: &Detector,
    ckpt: &Checkpoint,
    seq: &Sequence,
    on_event: &mut dyn FnMut(SequenceEvent<'_>) -> Result<()>,
) -> Result<SequenceDetections> {
    let plan = prepare::Plan::new(&ckpt.prepare_config()?)?;
    let name = seq.meta().name.clone();
    let grid = plan.grid.clone();
    let (w, h) = (grid.width as usize, grid.height as usize);
    let n = grid.plane_len();
    let f = f64::from(grid.downsample);
    let mut out = SequenceDetections {
        sequence: name.clone(),
        classes: ckpt.state.data.classes.clone(),
        frames: Vec::new(),
        skipped: Vec::new(),
    };
    let (sync, _) = plan.sync_for(seq.dir())?;
    for s in seq.sync(&sync) {
        let (_, record) = match prepare::prepare_frame(&name, seq, &s, &plan, &sync) {
            Ok(r) => r,
            Err(reason) => {
                on_event(SequenceEvent::Skipped { radar_frame: s.radar_frame, reason: &reason })?;
                out.skipped.push((s.radar_frame, reason));
                continue;
            }
        };
        let (radar, bev) = det.inputs(&record[..n], &record[n..], 1, h, w)?;
        let mut dets = det.detect(&radar, bev.as_ref())?.pop().unwrap_or_default();
        if det.ego_exclusion {
            crate::evaluate::drop_inside_ego(&mut dets, &grid);
        }
        let detections = dets
            .iter()
            .map(|d| SourceDetection {
                // Prepared pixels back to source radar pixels (inverse of Grid::transform_box).
                bbox: RadarBox {
                    cx: (f64::from(d.obb.cx) + f64::from(grid.crop_col0)) * f,
                    cy: (f64::from(d.obb.cy) + f64::from(grid.crop_row0)) * f,
                    w: f64::from(d.obb.w) * f,
                    h: f64::from(d.obb.h) * f,
                    angle: f64::from(d.obb.angle).rem_euclid(360.0),
                },
                class: d.class,
                score: d.score,
            })
            .collect();
        let frame = FrameDetections { radar_frame: s.radar_frame, radar_time: s.radar_time, detections };
        on_event(SequenceEvent::Frame(&frame))?;
        out.frames.push(frame);
    }
    Ok(out)
}

impl SequenceDetections {
    /// Detections in total.
    pub fn count(&self) -> usize {
        self.frames.iter().map(|f| f.detections.len()).sum()
    }

    /// COCO results: `[{image_id: radar frame, category_id: class + 1, bbox: [cx, cy, w, h,
    /// angle], score}]`.
    pub fn coco_json(&self) -> Value {
        let mut coco = Vec::with_capacity(self.count());
        for f in &self.frames {
            for d in &f.detections {
                let b = d.bbox;
                coco.push(json!({
                    "image_id": f.radar_frame,
                    "category_id": d.class + 1,
                    "bbox": [b.cx, b.cy, b.w, b.h, b.angle],
                    "score": d.score,
                }));
            }
        }
        Value::Array(coco)
    }

    /// RADIATE-annotation style: per frame, objects with `class_name`, `score`, `position`
    /// `[x, y, w, h]` (top-left of the unrotated box) and `rotation` in degrees.
    pub fn radiate_json(&self) -> Value {
        let frames: Vec<Value> = self
            .frames
            .iter()
            .map(|f| {
                let objects: Vec<Value> = f
                    .detections
                    .iter()
                    .map(|d| {
                        let class_name =
                            self.classes.get(d.class as usize).cloned().unwrap_or_else(|| d.class.to_string());
                        let (position, rotation) = d.bbox.to_position_rotation();
                        json!({ "class_name": class_name, "score": d.score, "position": position, "rotation": rotation })
                    })
                    .collect();
                json!({ "radar_frame": f.radar_frame, "radar_time": f.radar_time.as_secs_f64(), "objects": objects })
            })
            .collect();
        let skipped: Vec<Value> =
            self.skipped.iter().map(|(frame, reason)| json!({ "radar_frame": frame, "reason": reason })).collect();
        json!({ "sequence": self.sequence, "classes": self.classes, "frames": frames, "skipped": skipped })
    }
}
