//! The realism report on real data (the vendored RADIATE fixture) and on a tiny generated set:
//! what it counts is what the files hold, every statistic is measurable on both, and a sample
//! compared with itself matches exactly.

use std::path::{Path, PathBuf};

use radiate_synth::realism::{self, RealismConfig, STATISTICS};
use radiate_synth::{LidarFiles, SynthConfig};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../radiate-io/tests/fixtures/tiny_foggy")
}

#[test]
fn measures_the_real_fixture() {
    let m = realism::measure(&[fixture()], &RealismConfig::default()).unwrap();
    // The fixture keeps radar frames 1, 7, 11 and the three CSVs the sync picks for them
    // (tests/fixtures/tiny_foggy/README.md).
    assert_eq!((m.radar_frames, m.lidar_scans), (3, 3));
    // annotations.json: frames 1 and 7 hold a bus and a car, frame 11 a bus and two cars.
    assert!((m.values["radar.objects_per_frame"] - 7.0 / 3.0).abs() < 1e-9);
    assert_eq!(m.boxes, 7);
    // `wc -l` of velo_lidar/000018.csv, 000030.csv, 000040.csv: 20265, 21882, 20392, of which
    // 5781, 5744, 5570 lie within 1.8 m of the Lidar (the ego's own returns, not counted; numpy:
    // `x * x + y * y < 1.8f32 ** 2` in float64 of the float32 values).
    assert!((m.values["lidar.points_per_scan"] - (14484.0 + 16138.0 + 14822.0) / 3.0).abs() < 1e-6);
    let rings = m.values["lidar.rings_per_scan"];
    assert!(rings > 20.0 && rings <= 32.0, "rings {rings}");
    // The median grey of these frames is 20-23 (docs/SYNTHETIC.md histogram table).
    let p50 = m.values["radar.grey_p50"];
    assert!((19.0..=24.0).contains(&p50), "median grey {p50}");
    // Cars and buses are brighter than their surround; the facades make linear structure.
    assert!(m.values["radar.object_contrast"] > 1.2, "{:?}", m.values);
    assert!(m.values["radar.linear_fraction"] > 0.0);
    // The polar frames 000001 and 000007: neighbouring range bins' speckle correlates strongly
    // (the range window), neighbouring azimuths less. An independent numpy computation of the
    // same definition (15x15 local mean removed, grey < 70, bins 29..518; mean of the two
    // frames' coefficients rather than pooled) gives 0.736 and 0.329.
    let (cr, ca) = (m.values["radar.speckle_corr_range"], m.values["radar.speckle_corr_azimuth"]);
    assert!((0.71..0.76).contains(&cr) && (0.30..0.36).contains(&ca), "correlations {cr} {ca}");
    // The Cartesian images: along the line of sight less correlated than the polar range bins
    // (nearest range bin, not a mean of two), across it spread by the azimuth interpolation.
    // tests/oracle/cart_corr.py (numpy, the same definition) gives 0.6615 and 0.5695.
    let (along, across) = (m.values["radar.cart_corr_radial"], m.values["radar.cart_corr_tangential"]);
    assert!((along - 0.6615).abs() < 5e-4 && (across - 0.5695).abs() < 5e-4, "Cartesian {along} {across}");
    for def in STATISTICS {
        assert!(m.values.contains_key(def.name), "{} not measured on the real fixture", def.name);
    }
    let report = realism::compare(m.clone(), m, &RealismConfig::default());
    assert!(report.rows.iter().all(|r| r.ratio == Some(1.0) && r.within == Some(true)));
}

#[test]
fn compares_a_generated_set_with_the_fixture() {
    let dir = tempfile::tempdir().unwrap();
    // Two sequences of two frames: the first sequence of seed 0 can start with an empty road,
    // and the object statistics need at least one box.
    let cfg = SynthConfig { sequences: 2, frames: 2, lidar_files: LidarFiles::Synced, ..SynthConfig::default() };
    let summary = radiate_synth::generate(dir.path(), &cfg).unwrap();
    let config = RealismConfig { frames_per_sequence: 2, ..RealismConfig::default() };
    let synth = realism::measure(&[dir.path().to_path_buf()], &config).unwrap();
    assert_eq!((synth.radar_frames, synth.lidar_scans), (4, 4));
    let boxes: usize = summary.sequences.iter().flat_map(|s| s.objects.iter()).map(Vec::len).sum();
    assert!(boxes > 0, "the generated set has no annotated object");
    assert!((synth.values["radar.objects_per_frame"] - boxes as f64 / 4.0).abs() < 1e-9);
    // The generator's speckle is seen through the range window and the azimuth pattern: its
    // neighbouring cells correlate like a real sensor's (white speckle measures ~0.1 on both).
    let (cr, ca) = (synth.values["radar.speckle_corr_range"], synth.values["radar.speckle_corr_azimuth"]);
    assert!(cr > 0.6 && ca > 0.2 && cr > ca, "synthetic speckle correlations {cr} {ca}");
    let real = realism::measure(&[fixture()], &config).unwrap();
    let report = realism::compare(real, synth, &config);
    assert_eq!(report.rows.len(), STATISTICS.len());
    for row in &report.rows {
        let (r, s, q) = (row.real.unwrap(), row.synth.unwrap(), row.ratio.unwrap());
        assert!((q - s / r).abs() < 1e-12, "{}: ratio {q} != {s} / {r}", row.name);
    }
    let table = realism::format_table(&report);
    assert!(table.contains("radar.linear_fraction") && table.contains("lidar.points_per_scan"), "{table}");
    // By kind: the two sequences are of two kinds (sunny city_1_0, rainy rain_1_0), each
    // measured alone against the same real measurement; together they hold the pooled frames.
    let names: Vec<&str> = summary.sequences.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["city_1_0", "rain_1_0"]);
    let kinds = ["rain".to_string(), "sunny".to_string()];
    let by_kind = realism::compare_by_kind(&report.real, &[dir.path().to_path_buf()], &config).unwrap();
    let got: Vec<&str> = by_kind.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(got, kinds.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(by_kind.len(), 2);
    for (kind, r) in &by_kind {
        assert_eq!(r.synth.kinds, vec![kind.clone()]);
        assert_eq!((r.synth.sequences.len(), r.synth.radar_frames), (1, 2), "{kind}");
        assert_eq!(r.real, report.real);
    }
    assert_eq!(by_kind.iter().map(|(_, r)| r.synth.radar_frames).sum::<usize>(), report.synth.radar_frames);
    let text = realism::format_by_kind(&by_kind);
    assert!(text.starts_with("ratio by kind") && text.contains(&kinds[0]) && text.contains("within x1.5"), "{text}");
    assert_eq!(text.lines().count(), STATISTICS.len() + 3, "{text}");
}

#[test]
fn a_folder_without_sequences_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let err = realism::measure(&[dir.path().to_path_buf()], &RealismConfig::default()).unwrap_err();
    assert!(err.to_string().contains("no RADIATE sequence"), "{err}");
    let bad = RealismConfig { frames_per_sequence: 0, ..RealismConfig::default() };
    assert!(realism::measure(&[fixture()], &bad).unwrap_err().to_string().contains("frames_per_sequence"));
}

#[test]
fn same_weather_keeps_the_sequences_of_the_real_kinds() {
    let config = RealismConfig { frames_per_sequence: 2, ..RealismConfig::default() };
    let fog = realism::measure_kinds(&[fixture()], &config, Some(&["fog".to_string()])).unwrap();
    assert_eq!(fog.kinds, vec!["fog".to_string()]);
    assert_eq!(fog, realism::measure(&[fixture()], &config).unwrap());
    let err = realism::measure_kinds(&[fixture()], &config, Some(&["city".to_string(), "snow".to_string()]))
        .unwrap_err()
        .to_string();
    assert!(err.contains("no sequence of kind city or snow"), "{err}");
}
