//! Line charts as PNG (training loss and AP curves, precision-recall curves), laid out by
//! `plotters` (axes, ticks, grid, legend) on a [`Canvas`] through [`CanvasBackend`].

use coco_eval::EvalResult;
use plotters::prelude::*;

use crate::backend::CanvasBackend;
use crate::canvas::{Canvas, Rgb};

/// One named series of (x, y) points.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points in data coordinates, drawn in order; a non-finite point (`null` in JSON) breaks
    /// the line, and a point alone between breaks is drawn as a dot.
    #[serde(with = "points_json")]
    pub points: Vec<(f64, f64)>,
    /// Line colour.
    pub color: Rgb,
}

/// A chart: title, axis labels, optional fixed ranges, series. As JSON (`radfuse chart`):
/// `{"title", "x_label", "y_label", "x_range": [a, b] | null, "y_range", "x_names": [..],
/// "series": [{"label", "points": [[x, y] | null, ...], "color": [r, g, b]}]}`.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Chart {
    /// Caption above the plot.
    pub title: String,
    /// Label under the x axis.
    pub x_label: String,
    /// Label beside the y axis.
    pub y_label: String,
    /// Fixed x range; derived from the data when `None`.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range; derived from the data when `None`.
    pub y_range: Option<(f64, f64)>,
    /// Names of the integer x positions 0, 1, 2, ... (a categorical axis); empty for a
    /// numeric axis.
    pub x_names: Vec<String>,
    /// The lines.
    pub series: Vec<Series>,
}

/// JSON form of a point list: `[x, y]` pairs, `null` for a break (JSON has no NaN).
mod points_json {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(points: &[(f64, f64)], s: S) -> Result<S::Ok, S::Error> {
        let v: Vec<Option<[f64; 2]>> =
            points.iter().map(|&(x, y)| (x.is_finite() && y.is_finite()).then_some([x, y])).collect();
        v.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<(f64, f64)>, D::Error> {
        let v: Vec<Option<[f64; 2]>> = Vec::deserialize(d)?;
        Ok(v.into_iter().map(|p| p.map_or((f64::NAN, f64::NAN), |[x, y]| (x, y))).collect())
    }
}

/// Colours for successive series, distinguishable on white.
pub const PALETTE: [Rgb; 6] =
    [[31, 119, 180], [214, 39, 40], [44, 160, 44], [255, 127, 14], [148, 103, 189], [23, 190, 207]];

impl Chart {
    /// Renders the chart to a `width x height` canvas.
    pub fn render(&self, width: u32, height: u32) -> Canvas {
        let mut canvas = Canvas::new(width, height, [255, 255, 255]);
        // The backend cannot fail (its error type is `Infallible`); plotters' own errors are
        // layout ones (a canvas too small for its margins), which leave the canvas as drawn.
        let _ = self.draw(&mut canvas);
        canvas
    }

    /// Renders and writes the chart as PNG.
    pub fn save_png(&self, path: &std::path::Path, width: u32, height: u32) -> std::io::Result<()> {
        self.render(width, height).save_png(path)
    }

    /// The x tick label: the name of position `v` on a categorical axis (blank between
    /// positions), the number otherwise.
    fn x_tick(&self, v: f64) -> String {
        if self.x_names.is_empty() {
            return tick(v);
        }
        let k = v.round();
        if (v - k).abs() > 1e-6 || k < 0.0 {
            return String::new();
        }
        self.x_names.get(k as usize).cloned().unwrap_or_default()
    }

    fn draw(&self, canvas: &mut Canvas) -> Result<(), Box<dyn std::error::Error + '_>> {
        let all = || self.series.iter().flat_map(|s| s.points.iter().copied());
        let (x0, x1) = self.x_range.unwrap_or_else(|| range(all().map(|p| p.0)));
        let (y0, y1) = self.y_range.unwrap_or_else(|| range(all().map(|p| p.1)));
        let root = CanvasBackend::new(canvas).into_drawing_area();
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .label_style(("sans-serif", 8))
            .axis_desc_style(("sans-serif", 8))
            .light_line_style(RGBColor(240, 240, 240))
            .bold_line_style(RGBColor(220, 220, 220))
            .x_label_formatter(&|v| self.x_tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .draw()?;
        for s in &self.series {
            let color = RGBColor(s.color[0], s.color[1], s.color[2]);
            let style = ShapeStyle { color: color.to_rgba(), filled: true, stroke_width: 2 };
            let runs = s.points.split(|p| !(p.0.is_finite() && p.1.is_finite())).filter(|r| !r.is_empty());
            let mut labelled = false;
            for run in runs {
                let drawn = if run.len() == 1 {
                    chart.draw_series(std::iter::once(Circle::new(run[0], 3, style)))?
                } else {
                    chart.draw_series(LineSeries::new(run.iter().copied(), style))?
                };
                if !labelled {
                    drawn.label(s.label.as_str()).legend(move |(x, y)| {
                        Rectangle::new([(x, y - 1), (x + 16, y + 1)], ShapeStyle { stroke_width: 1, ..style })
                    });
                    labelled = true;
                }
            }
        }
        if self.series.iter().any(|s| s.points.iter().any(|p| p.0.is_finite() && p.1.is_finite())) {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(180, 180, 180))
                .label_font(("sans-serif", 8))
                .draw()?;
        }
        root.present()?;
        Ok(())
    }
}

/// Precision-recall curves of a COCO evaluation at IoU 0.5 (or its first threshold), area
/// `all`, the largest maxDets, one series per category with ground truth.
pub fn pr_chart(r: &EvalResult) -> Chart {
    let t = r.params.iou_thrs.iter().position(|&x| x == 0.5).unwrap_or(0);
    let a = r.params.area_ranges.iter().position(|x| x.label == "all").unwrap_or(0);
    let m = r.params.max_dets.len() - 1;
    let series = r
        .per_category
        .iter()
        .enumerate()
        .filter(|(_, c)| c.ap > -1.0)
        .map(|(k, c)| Series {
            label: format!("{} (AP{:.0} {:.3})", c.name, r.params.iou_thrs[t] * 100.0, c.ap_per_iou[t]),
            points: r
                .params
                .rec_thrs
                .iter()
                .enumerate()
                .map(|(ri, &rec)| (rec, r.precision_at(t, ri, k, a, m)))
                .collect(),
            color: PALETTE[k % PALETTE.len()],
        })
        .collect();
    Chart {
        title: format!("Precision-recall, IoU {:.2}", r.params.iou_thrs[t]),
        x_label: "recall".into(),
        y_label: "precision".into(),
        x_range: Some((0.0, 1.0)),
        y_range: Some((0.0, 1.0)),
        series,
        ..Default::default()
    }
}

/// The training chart: the loss parts (`(name, points)`, iteration on x) above, AP50 of the
/// periodic evaluations below, as one 800x700 canvas.
pub fn training_chart(losses: Vec<(String, Vec<(f64, f64)>)>, ap50: Vec<(f64, f64)>) -> Canvas {
    let loss_chart = Chart {
        title: "training loss".into(),
        x_label: "iteration".into(),
        y_label: "loss".into(),
        series: losses
            .into_iter()
            .enumerate()
            .map(|(k, (label, points))| Series { label, points, color: PALETTE[k % PALETTE.len()] })
            .collect(),
        ..Default::default()
    };
    let ap_chart = Chart {
        title: "AP50 (rotated, eval split)".into(),
        x_label: "iteration".into(),
        y_label: "AP50".into(),
        y_range: Some((0.0, 1.0)),
        series: vec![Series { label: "AP50".into(), points: ap50, color: PALETTE[0] }],
        ..Default::default()
    };
    let mut canvas = Canvas::new(800, 700, [255, 255, 255]);
    canvas.blit_canvas(0, 0, &loss_chart.render(800, 400));
    canvas.blit_canvas(0, 400, &ap_chart.render(800, 300));
    canvas
}

/// (min, max) of finite values, widened when degenerate; (0, 1) for no data.
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) =
        values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        (0.0, 1.0)
    } else if hi - lo < 1e-12 {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    }
}

/// A short tick label.
fn tick(v: f64) -> String {
    let a = v.abs();
    if a >= 1000.0 || v == v.round() && a >= 10.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_series_in_their_colour() {
        let chart = Chart {
            title: "t".into(),
            series: vec![Series { label: "a".into(), points: vec![(0.0, 0.0), (1.0, 1.0)], color: PALETTE[1] }],
            ..Default::default()
        };
        let c = chart.render(200, 150);
        let red = c.rgb().chunks(3).filter(|p| *p == PALETTE[1]).count();
        assert!(red > 50, "only {red} pixels of the series colour");
        // Text (title, ticks, legend) is drawn in black by the bitmap font.
        let black = c.rgb().chunks(3).filter(|p| *p == [0, 0, 0]).count();
        assert!(black > 50, "only {black} black pixels: no axes or text");
    }

    #[test]
    fn non_finite_points_break_lines_and_empty_charts_render() {
        let chart = Chart {
            series: vec![Series {
                label: "a".into(),
                points: vec![(0.0, 0.0), (1.0, f64::NAN), (2.0, 1.0), (3.0, 0.5)],
                color: PALETTE[2],
            }],
            ..Default::default()
        };
        let c = chart.render(300, 200);
        assert!(c.rgb().chunks(3).any(|p| p == PALETTE[2]));
        let empty = Chart::default().render(300, 200);
        assert_eq!((empty.width(), empty.height()), (300, 200));
        // Too small for the margins: still a canvas, no panic.
        assert_eq!(Chart::default().render(10, 10).width(), 10);
    }

    #[test]
    fn json_round_trips_breaks_and_names_categories() {
        let text = r#"{"title": "t", "x_names": ["a", "b"],
            "series": [{"label": "s", "points": [[0, 1], null, [1, 0.5]], "color": [1, 2, 3]}]}"#;
        let chart: Chart = serde_json::from_str(text).unwrap();
        assert!(chart.series[0].points[1].0.is_nan());
        assert_eq!(
            (chart.x_tick(1.0), chart.x_tick(0.5), chart.x_tick(7.0)),
            ("b".into(), String::new(), String::new())
        );
        let again: Chart = serde_json::from_str(&serde_json::to_string(&chart).unwrap()).unwrap();
        assert_eq!(again.series[0].points[2], (1.0, 0.5));
        assert!(again.series[0].points[1].1.is_nan());
        assert!(serde_json::from_str::<Chart>(r#"{"titel": "typo"}"#).is_err());
    }
}
