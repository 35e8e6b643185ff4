//! The synthetic generator end to end: byte reproducibility, RADIATE's exact layout, read-back
//! through the reader, radar-Lidar sync and the weather's effect on the Lidar.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use radiate_io::{Sequence, SyncConfig};
use radiate_synth::{self as synth, LidarFiles, SynthConfig, SynthSummary};

fn config(sequences: usize, frames: usize, seed: u64, lidar_files: LidarFiles) -> SynthConfig {
    SynthConfig { sequences, frames, seed, lidar_files, ..SynthConfig::default() }
}

fn generate(dir: &Path, cfg: &SynthConfig) -> SynthSummary {
    synth::generate(dir, cfg).expect("generation succeeds")
}

/// Every file under `root`, relative path -> bytes.
fn tree(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for entry in fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                out.insert(path.strip_prefix(root).unwrap().to_path_buf(), fs::read(&path).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(root, root, &mut out);
    out
}

#[test]
fn same_seed_same_bytes_on_any_thread_count_and_another_seed_differs() {
    let cfg = config(1, 3, 11, LidarFiles::All);
    let (a, b, c) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    generate(a.path(), &cfg);
    // The second run on a single thread: the bytes must not depend on rayon's scheduling.
    let single = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    single.install(|| generate(b.path(), &cfg));
    generate(c.path(), &SynthConfig { seed: 12, ..cfg.clone() });
    let (ta, tb, tc) = (tree(a.path()), tree(b.path()), tree(c.path()));
    assert!(ta.len() > 20, "only {} files", ta.len());
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>());
    for (path, bytes) in &ta {
        assert!(bytes == &tb[path], "{} differs between two runs with the same seed", path.display());
    }
    let radar = PathBuf::from("city_1_0/Navtech_Polar/000001.png");
    assert_ne!(ta[&radar], tc[&radar], "seed 12 must give another radar image");
}

fn png_header(path: &Path) -> (u32, u32, png::ColorType, png::BitDepth) {
    let decoder = png::Decoder::new(std::io::BufReader::new(fs::File::open(path).unwrap()));
    let reader = decoder.read_info().unwrap();
    let info = reader.info();
    (info.width, info.height, info.color_type, info.bit_depth)
}

#[test]
fn layout_is_radiate_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let summary = generate(dir.path(), &config(1, 3, 0, LidarFiles::All));
    let seq = &summary.sequences[0];
    assert_eq!(seq.name, "city_1_0");
    let root = dir.path().join("city_1_0");
    for folder in ["Navtech_Cartesian", "Navtech_Polar", "velo_lidar", "GPS_IMU_Twist", "annotations"] {
        assert!(root.join(folder).is_dir(), "{folder} missing");
    }
    for i in 1..=3 {
        let name = format!("{i:06}.png");
        let cart = png_header(&root.join("Navtech_Cartesian").join(&name));
        assert_eq!(cart, (1152, 1152, png::ColorType::Grayscale, png::BitDepth::Eight));
        let polar = png_header(&root.join("Navtech_Polar").join(&name));
        assert_eq!(polar, (400, 576, png::ColorType::Grayscale, png::BitDepth::Eight));
    }
    assert!(!root.join("Navtech_Cartesian/000004.png").exists());

    // Timestamp lists: `Frame: NNNNNN Time: S.NNNNNNNNN`, frames from 000001, increasing.
    for (list, n_expected) in [
        ("Navtech_Cartesian.txt", Some(3)),
        ("Navtech_Polar.txt", Some(3)),
        ("velo_lidar.txt", Some(seq.lidar_scans)),
        ("GPS_IMU_Twist.txt", None),
    ] {
        let text = fs::read_to_string(root.join(list)).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        if let Some(n) = n_expected {
            assert_eq!(lines.len(), n, "{list}");
        }
        let mut last = 0.0;
        for (k, line) in lines.iter().enumerate() {
            let rest = line.strip_prefix("Frame: ").unwrap_or_else(|| panic!("{list}: {line:?}"));
            let (frame, time) = rest.split_once(" Time: ").unwrap();
            assert_eq!(frame, format!("{:06}", k + 1));
            let (secs, nanos) = time.split_once('.').unwrap();
            assert!(secs.len() == 10 && secs.bytes().all(|b| b.is_ascii_digit()), "{line}");
            assert!(nanos.len() == 9 && nanos.bytes().all(|b| b.is_ascii_digit()), "{line}");
            let t: f64 = time.parse().unwrap();
            assert!(t > last, "{list}: times must increase");
            last = t;
        }
    }

    // Lidar CSVs: one per listed scan, 5 fields, integer intensity 0-255 and ring 0-31.
    let lidar_files: Vec<_> = fs::read_dir(root.join("velo_lidar")).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(lidar_files.len(), seq.lidar_scans);
    let csv = fs::read_to_string(root.join("velo_lidar/000001.csv")).unwrap();
    let mut n = 0;
    for line in csv.lines() {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), 5, "{line}");
        for f in &fields[..3] {
            f.parse::<f64>().unwrap_or_else(|_| panic!("{line}"));
        }
        assert!(fields[3].parse::<u8>().is_ok(), "{line}");
        assert!(fields[4].parse::<u8>().unwrap() < 32, "{line}");
        n += 1;
    }
    assert!((15_000..=80_000).contains(&n), "{n} points in a clear-weather scan");

    // GPS files: 18 comma-separated lines each, one per listed stamp.
    let gps = fs::read_to_string(root.join("GPS_IMU_Twist/000001.txt")).unwrap();
    assert_eq!(gps.lines().count(), 18);
    assert!(gps.lines().all(|l| l.contains(',') && l.ends_with(' ')));

    // meta.json and annotations.json, with the keys and layout of the real files.
    let meta: serde_json::Value = serde_json::from_str(&fs::read_to_string(root.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["name"], "city_1_0");
    assert_eq!(meta["type"], "sunny");
    assert_eq!(meta["set"], "train_good_weather");
    assert!(meta["version"].is_string() && meta["date_created"].is_string());
    let ann: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(root.join("annotations/annotations.json")).unwrap()).unwrap();
    let tracks = ann.as_array().unwrap();
    assert!(!tracks.is_empty());
    for t in tracks {
        assert!(t["id"].is_i64() && t["class_name"].is_string());
        let boxes = t["bboxes"].as_array().unwrap();
        assert_eq!(boxes.len(), 3, "one entry per radar frame");
        for b in boxes {
            if let Some(arr) = b.as_array() {
                assert!(arr.is_empty());
            } else {
                assert_eq!(b["position"].as_array().unwrap().len(), 4);
                let r = b["rotation"].as_f64().unwrap();
                assert!((0.0..360.0).contains(&r));
            }
        }
    }
}

#[test]
fn reader_gets_back_the_generated_objects_and_synced_lidar() {
    let dir = tempfile::tempdir().unwrap();
    let summary = generate(dir.path(), &config(3, 3, 5, LidarFiles::Synced));
    let sync = SyncConfig::default();
    let mut classes = std::collections::BTreeSet::new();
    for s in &summary.sequences {
        let seq = Sequence::open(&s.dir).unwrap();
        assert_eq!(seq.meta().name, s.name);
        assert_eq!(seq.radar_frames().len(), s.radar_frames);
        assert_eq!(seq.lidar_frames().len(), s.lidar_files, "available = listed with a file");
        let mut n_objects = 0;
        for frame in 1..=s.radar_frames as u32 {
            let read = seq.objects(frame);
            let written = &s.objects[frame as usize - 1];
            assert_eq!(read.len(), written.len(), "{} frame {frame}", s.name);
            for (r, w) in read.iter().zip(written) {
                assert_eq!((r.track_id, r.class), (w.track_id, w.class));
                // The JSON holds shortest round-trip decimals; allow the reader's float parsing
                // one ulp.
                for (a, b) in [
                    (r.bbox.cx, w.bbox.cx),
                    (r.bbox.cy, w.bbox.cy),
                    (r.bbox.w, w.bbox.w),
                    (r.bbox.h, w.bbox.h),
                    (r.bbox.angle, w.bbox.angle),
                ] {
                    assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0), "{a} vs {b}");
                }
                classes.insert(r.class);
                n_objects += 1;
            }
            // Every radar frame has its synced scan on disk, within 0.1 s of t_radar - 0.25 s.
            let synced = seq.sync_frame(frame, &sync).unwrap();
            let (lidar_frame, lidar_time) = synced.lidar.expect("a synced Lidar scan");
            let gap = synced.radar_time.seconds_since(lidar_time) - 0.25;
            assert!(gap.abs() < 0.1, "{} frame {frame}: Lidar {lidar_frame} is {gap} s off", s.name);
            assert!(seq.lidar_path(lidar_frame).is_file());
            // Objects are inside the 100 m radar image.
            for o in seq.objects(frame) {
                let r = (o.bbox.cx - 576.0).hypot(o.bbox.cy - 576.0) * 0.173611;
                assert!(r < 100.0, "object at {r} m");
            }
        }
        assert!(n_objects > 0, "{} has no objects", s.name);
    }
    assert!(classes.len() >= 3, "classes seen: {classes:?}");
}

/// Lidar points farther than `range` metres (horizontal) in a CSV.
fn far_points(path: &Path, range: f64) -> usize {
    fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| {
            let v: Vec<f64> = l.split(',').take(2).map(|f| f.parse().unwrap()).collect();
            v[0].hypot(v[1]) > range
        })
        .count()
}

#[test]
fn fog_collapses_lidar_range_but_not_radar() {
    // Plan: sequence 0 is sunny city, 2 is fog (MVDNet's fog model, beta 0.05-0.08).
    let dir = tempfile::tempdir().unwrap();
    let summary = generate(dir.path(), &config(3, 1, 3, LidarFiles::Synced));
    let (sunny, fog) = (&summary.sequences[0], &summary.sequences[2]);
    assert_eq!(fog.weather, synth::Weather::Fog);
    assert!((0.05..=0.08).contains(&fog.fog_beta));
    let csv = |s: &synth::SequenceSummary| {
        let seq = Sequence::open(&s.dir).unwrap();
        let f = seq.sync_frame(1, &SyncConfig::default()).unwrap();
        seq.lidar_path(f.lidar.unwrap().0)
    };
    let (far_sunny, far_fog) = (far_points(&csv(sunny), 40.0), far_points(&csv(fog), 40.0));
    assert!(far_sunny > 500, "sunny: {far_sunny} points beyond 40 m");
    assert!(far_fog * 20 < far_sunny, "fog: {far_fog} points beyond 40 m vs sunny {far_sunny}");
    assert!(fog.mean_lidar_points < sunny.mean_lidar_points, "fog loses points");
    // Radar: the fog image is as bright as a clear one (mean grey within 30%).
    let mean = |s: &synth::SequenceSummary| {
        let img = radiate_io::read_radar_cartesian(&s.dir.join("Navtech_Cartesian/000001.png")).unwrap();
        img.as_raw().iter().map(|&v| v as f64).sum::<f64>() / img.as_raw().len() as f64
    };
    let (m_sunny, m_fog) = (mean(sunny), mean(fog));
    assert!((m_fog / m_sunny - 1.0).abs() < 0.3, "radar mean grey sunny {m_sunny} fog {m_fog}");
}

#[test]
fn annotated_objects_per_frame_are_radiate_like() {
    // RADIATE averages 4.6 annotated objects per radar image (Sheeny et al., ICRA 2021) and the
    // vendored fog_6_0 frames hold 2-3; the generator aims at ~3 over its eight scene layouts.
    let dir = tempfile::tempdir().unwrap();
    let summary = generate(dir.path(), &config(8, 1, 0, LidarFiles::Synced));
    let boxes: usize = summary.sequences.iter().map(|s| s.objects[0].len()).sum();
    let per_frame = boxes as f64 / 8.0;
    assert!((1.0..=7.0).contains(&per_frame), "{per_frame} objects per frame");
}
