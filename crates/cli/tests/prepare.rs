//! `radfuse prepare` and `radfuse bev` end to end through the binary, on synthetic sequences
//! (written by `radfuse synth` into a tempdir); prepared frames are read back with
//! `radiate_io::prepared::PreparedDataset` and checked against an independent recomputation.

use std::path::{Path, PathBuf};
use std::process::Command;

use lidar_bev::{BevConfig, Point, rasterise};
use radiate_io::prepared::PreparedDataset;
use radiate_io::{Sequence, SyncConfig};

const BIN: &str = env!("CARGO_BIN_EXE_radfuse");

fn radfuse(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(BIN).args(args).output().expect("radfuse runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

/// Two synthetic sequences of 4 radar frames in `dir/src`.
fn synth(dir: &Path) -> PathBuf {
    let src = dir.join("src");
    let (code, _, err) =
        radfuse(&["synth", "--out", src.to_str().unwrap(), "--sequences", "2", "--frames", "4", "--synced-lidar-only"]);
    assert_eq!(code, 0, "{err}");
    src
}

fn prepare(src: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["prepare", "--radiate", src.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let (code, stdout, err) = radfuse(&args);
    assert_eq!(code, 0, "stdout: {stdout}\nstderr: {err}");
    assert!(stdout.starts_with("prepared "), "one-line summary: {stdout}");
    serde_json::from_str(&std::fs::read_to_string(out.join("prepare-report.json")).unwrap()).unwrap()
}

/// Block average of a 1152x1152 image by `f`, rounded half up, computed independently.
fn block_average(data: &[u8], f: usize) -> Vec<u8> {
    let n = 1152 / f;
    let mut out = vec![0u8; n * n];
    for r in 0..n {
        for c in 0..n {
            let mut sum = 0u32;
            for dy in 0..f {
                for dx in 0..f {
                    sum += u32::from(data[(r * f + dy) * 1152 + c * f + dx]);
                }
            }
            out[r * n + c] = ((sum as f64 / (f * f) as f64) + 0.5).floor() as u8;
        }
    }
    out
}

/// Every prepared frame equals the source recomputed: radar by block average, BEV by
/// rasterising the synced CSV on the coarse grid, vehicle boxes scaled by 1/f.
pub fn check_against_source(ds: &PreparedDataset, src_root: &Path, f: usize) {
    let coarse = BevConfig::default().coarsened(f).unwrap();
    for view in ds.frames() {
        let m = view.meta;
        let seq_dir =
            if src_root.join("meta.json").exists() { src_root.to_path_buf() } else { src_root.join(&m.sequence) };
        let seq = Sequence::open(&seq_dir).unwrap();
        let synced = seq.sync_frame(m.radar_frame, &SyncConfig::default()).unwrap();
        assert_eq!(synced.lidar.map(|l| l.0), Some(m.lidar_frame), "{} {}", m.sequence, m.radar_frame);
        let frame = seq.load(&synced).unwrap();
        assert_eq!(
            view.radar,
            block_average(frame.radar.as_raw(), f).as_slice(),
            "radar {} {}",
            m.sequence,
            m.radar_frame
        );
        let points: Vec<Point> = frame.points.iter().map(|p| Point::new(p.x, p.y, p.z, p.intensity)).collect();
        assert_eq!(view.bev, rasterise(&points, &coarse).data.as_slice(), "bev {} {}", m.sequence, m.radar_frame);
        let n = (1152 / f) as f64;
        let expected: Vec<(i64, f64, f64, f64, f64, f64)> = frame
            .objects
            .iter()
            .filter(|o| o.class.is_vehicle())
            .map(|o| {
                (
                    o.track_id,
                    o.bbox.cx / f as f64,
                    o.bbox.cy / f as f64,
                    o.bbox.w / f as f64,
                    o.bbox.h / f as f64,
                    o.bbox.angle,
                )
            })
            .filter(|b| b.1 >= 0.0 && b.1 < n && b.2 >= 0.0 && b.2 < n)
            .collect();
        let got: Vec<(i64, f64, f64, f64, f64, f64)> =
            m.objects.iter().map(|o| (o.track_id, o.cx, o.cy, o.w, o.h, o.angle)).collect();
        assert_eq!(got, expected, "boxes {} {}", m.sequence, m.radar_frame);
        assert!(m.objects.iter().all(|o| o.class_id == 0 && o.class_name == "vehicle"));
        assert_eq!(m.split, seq.meta().set);
        assert_eq!(m.weather, seq.meta().kind);
    }
}

#[test]
fn synthetic_prepare_reads_back_the_same_pixels_and_boxes_and_reruns_reuse() {
    let tmp = tempfile::tempdir().unwrap();
    let src = synth(tmp.path());
    let out = tmp.path().join("prepared");
    let report = prepare(&src, &out, &["--downsample", "4"]);
    assert_eq!(report["prepared"], 8);
    assert_eq!(report["skipped"].as_array().unwrap().len(), 0, "{report}");
    let ds = PreparedDataset::open(&out).unwrap();
    assert_eq!(ds.len(), 8);
    assert_eq!((ds.grid().width, ds.grid().height, ds.grid().downsample), (288, 288, 4));
    assert!(ds.frames().any(|v| !v.meta.objects.is_empty()), "the synthetic scenes have vehicles");
    check_against_source(&ds, &src, 4);
    drop(ds);

    // Rerun: nothing redone.
    let report = prepare(&src, &out, &["--downsample", "4"]);
    assert_eq!(report["prepared"], 0);
    assert_eq!(report["reused"], serde_json::json!(["city_1_0", "rain_1_0"]));
    // A changed input redoes its sequence only.
    let ann = src.join("rain_1_0/annotations/annotations.json");
    let text = std::fs::read_to_string(&ann).unwrap();
    std::fs::write(&ann, format!("{text}\n")).unwrap();
    let report = prepare(&src, &out, &["--downsample", "4"]);
    assert_eq!(report["prepared"], 4);
    assert_eq!(report["reused"], serde_json::json!(["city_1_0"]));
    // A changed config is refused: the output holds another config's set.
    let args = ["prepare", "--radiate", src.to_str().unwrap(), "--out", out.to_str().unwrap(), "--downsample", "8"];
    let (code, _, err) = radfuse(&args);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("another config") && err.contains("--force"), "{err}");
    assert_eq!(PreparedDataset::open(&out).unwrap().grid().width, 288, "the old set is untouched");
    // --force redoes everything.
    let report = prepare(&src, &out, &["--downsample", "8", "--force"]);
    assert_eq!(report["prepared"], 8);
    assert_eq!(PreparedDataset::open(&out).unwrap().grid().width, 144);
}

#[test]
fn a_failing_or_missing_source_keeps_its_prepared_copy_unless_pruned() {
    let tmp = tempfile::tempdir().unwrap();
    let src = synth(tmp.path());
    let out = tmp.path().join("prepared");
    prepare(&src, &out, &["--downsample", "4"]);
    // A truncated annotations.json: the sequence fails to open; its prepared copy stays.
    let ann = src.join("rain_1_0/annotations/annotations.json");
    let text = std::fs::read_to_string(&ann).unwrap();
    std::fs::write(&ann, &text[..text.len() / 2]).unwrap();
    let args = ["prepare", "--radiate", src.to_str().unwrap(), "--out", out.to_str().unwrap(), "--downsample", "4"];
    let (code, _, err) = radfuse(&args);
    assert_eq!(code, 2, "a failed sequence is reported as bad input: {err}");
    assert!(err.contains("rain_1_0"), "{err}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("prepare-report.json")).unwrap()).unwrap();
    assert_eq!(report["failed_sequences"][0]["sequence"], "rain_1_0");
    assert_eq!(report["kept"][0]["sequence"], "rain_1_0");
    assert_eq!(report["removed"], serde_json::json!([]));
    assert_eq!(PreparedDataset::open(&out).unwrap().len(), 8, "both sequences are still in the dataset");
    std::fs::write(&ann, &text).unwrap();
    // A source folder that is gone: kept (and reported) unless --prune.
    std::fs::rename(src.join("rain_1_0"), tmp.path().join("rain_1_0.moved")).unwrap();
    let report = prepare(&src, &out, &["--downsample", "4"]);
    assert_eq!(report["kept"][0]["sequence"], "rain_1_0", "{report}");
    assert!(report["kept"][0]["reason"].as_str().unwrap().contains("--prune"));
    assert_eq!(PreparedDataset::open(&out).unwrap().len(), 8);
    let report = prepare(&src, &out, &["--downsample", "4", "--prune"]);
    assert_eq!(report["removed"], serde_json::json!(["rain_1_0"]));
    assert_eq!(PreparedDataset::open(&out).unwrap().len(), 4);
}

#[test]
fn verify_checks_every_record_and_reuse_redoes_a_damaged_one() {
    let tmp = tempfile::tempdir().unwrap();
    let src = synth(tmp.path());
    let out = tmp.path().join("prepared");
    prepare(&src, &out, &["--downsample", "4"]);
    let (code, stdout, err) = radfuse(&["prepare", "--verify", "--out", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("8 frames"), "{stdout}");
    // One byte of city_1_0's records changed: verify names the file and the record; a rerun
    // prepares that sequence again instead of reusing it.
    let bin = out.join("sequences/city_1_0/frames.bin");
    let mut bytes = std::fs::read(&bin).unwrap();
    bytes[32 + 2 * 4 * 288 * 288 + 17] ^= 1;
    std::fs::write(&bin, &bytes).unwrap();
    let (code, _, err) = radfuse(&["prepare", "--verify", "--out", out.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("city_1_0/frames.bin") && err.contains("record 2"), "{err}");
    let report = prepare(&src, &out, &["--downsample", "4"]);
    assert_eq!(report["reused"], serde_json::json!(["rain_1_0"]));
    assert_eq!(report["prepared"], 4);
    let (code, _, err) = radfuse(&["prepare", "--verify", "--out", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn bad_frames_are_skipped_with_their_reason() {
    let tmp = tempfile::tempdir().unwrap();
    let src = synth(tmp.path());
    let city = src.join("city_1_0");
    let seq = Sequence::open(&city).unwrap();
    let synced = seq.sync(&SyncConfig::default());
    // Frame 2: corrupt radar PNG. Frame 3: a bad CSV line in its Lidar scan. Frame 4: its scan
    // deleted; the nearest remaining scan (frame 3's, ~0.25 s away) is beyond the 0.1 s gap
    // set below, so it has no Lidar.
    std::fs::write(seq.radar_cartesian_path(2), b"\x89PNG\r\n\x1a\nnot really").unwrap();
    let csv3 = seq.lidar_path(synced[2].lidar.unwrap().0);
    let mut text = std::fs::read_to_string(&csv3).unwrap();
    text.push_str("1.0,2.0,oops,4,5\n");
    std::fs::write(&csv3, text).unwrap();
    std::fs::remove_file(seq.lidar_path(synced[3].lidar.unwrap().0)).unwrap();
    let config = tmp.path().join("gap.toml");
    std::fs::write(&config, "downsample = 4\n[sync]\nmax_lidar_gap_s = 0.1\n").unwrap();
    let out = tmp.path().join("prepared");
    let report = prepare(&src, &out, &["--config", config.to_str().unwrap()]);
    let skipped: Vec<(u64, String)> = report["skipped"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["sequence"] == "city_1_0")
        .map(|s| (s["radar_frame"].as_u64().unwrap(), s["reason"].as_str().unwrap().to_string()))
        .collect();
    assert_eq!(skipped.iter().map(|s| s.0).collect::<Vec<_>>(), vec![2, 3, 4], "{report}");
    assert!(skipped[0].1.contains("000002.png"), "{}", skipped[0].1);
    assert!(skipped[1].1.contains(&format!("{:06}.csv", synced[2].lidar.unwrap().0)), "{}", skipped[1].1);
    assert!(skipped[1].1.contains("oops"), "{}", skipped[1].1);
    assert!(skipped[2].1.contains("no Lidar scan within 0.1 s"), "{}", skipped[2].1);
    assert_eq!(report["prepared"], 5);
    let ds = PreparedDataset::open(&out).unwrap();
    assert_eq!(ds.len(), 5);
    let city_frames: Vec<u32> =
        ds.frames().filter(|v| v.meta.sequence == "city_1_0").map(|v| v.meta.radar_frame).collect();
    assert_eq!(city_frames, vec![1]);
    // The index keeps the reasons, so a reuse still reports them.
    let again = prepare(&src, &out, &["--config", config.to_str().unwrap()]);
    assert_eq!(again["reused"].as_array().unwrap().len(), 2);
    assert_eq!(again["skipped"], report["skipped"]);
}

#[test]
fn an_interrupted_run_recovers() {
    let tmp = tempfile::tempdir().unwrap();
    let src = synth(tmp.path());
    let out = tmp.path().join("prepared");
    prepare(&src, &out, &["--downsample", "4"]);
    let seqs = out.join("sequences");
    // Simulate a run killed mid-write: a temp folder left behind, a sequence folder whose
    // index is missing (half-written), and one killed between the two renames of a replacement
    // (the complete old copy waiting as `.old-`).
    std::fs::create_dir_all(seqs.join(".tmp-city_1_0")).unwrap();
    std::fs::write(seqs.join(".tmp-city_1_0/frames.bin"), vec![0u8; 1000]).unwrap();
    std::fs::remove_file(seqs.join("rain_1_0/index.json")).unwrap();
    std::fs::rename(seqs.join("city_1_0"), seqs.join(".old-city_1_0")).unwrap();
    assert!(PreparedDataset::open(&out).is_err(), "a half-written sequence does not look complete");
    let report = prepare(&src, &out, &["--downsample", "4"]);
    assert_eq!(report["reused"], serde_json::json!(["city_1_0"]));
    assert_eq!(report["prepared"], 4);
    assert!(!seqs.join(".tmp-city_1_0").exists());
    let names: Vec<String> =
        std::fs::read_dir(&seqs).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(names.len(), 2, "{names:?}");
    let ds = PreparedDataset::open(&out).unwrap();
    assert_eq!(ds.len(), 8);
    check_against_source(&ds, &src, 4);
}

#[test]
fn config_file_crop_classes_and_fog() {
    let tmp = tempfile::tempdir().unwrap();
    let src = synth(tmp.path());
    let config = tmp.path().join("prepare.toml");
    let base = "downsample = 2\nclass_map = \"radiate8\"\nsplits = [\"train_good_weather\"]\n[crop]\nwidth = 200\nheight = 100\n";
    std::fs::write(&config, format!("{base}[fog]\nbeta = 0.05\nseed = 7\n")).unwrap();
    let out = tmp.path().join("foggy");
    let report = prepare(&src, &out, &["--config", config.to_str().unwrap()]);
    assert_eq!(report["prepared"], 4, "only the train_good_weather sequence: {report}");
    let ds = PreparedDataset::open(&out).unwrap();
    let g = ds.grid();
    // Centred crop of the 576x576 down-sampled image: col0 = (576 - 200) / 2 = 188, row0 = 238.
    assert_eq!(
        (g.width, g.height, g.crop_col0, g.crop_row0, g.sensor_col, g.sensor_row),
        (200, 100, 188, 238, 100.0, 50.0)
    );
    assert_eq!(ds.classes().len(), 8);
    for v in ds.frames() {
        assert!(v.meta.objects.iter().all(|o| o.cx >= 0.0 && o.cx < 200.0 && o.cy >= 0.0 && o.cy < 100.0));
    }
    // Same seed, same fog: a second dataset from the same config is byte-identical.
    let out2 = tmp.path().join("foggy2");
    prepare(&src, &out2, &["--config", config.to_str().unwrap()]);
    let ds2 = PreparedDataset::open(&out2).unwrap();
    assert!((0..ds.len()).all(|i| ds.frame(i).bev == ds2.frame(i).bev));
    // Fog removes far returns (beyond d_max = 35 m at beta 0.05 for intensity 50): over the
    // whole image, fewer occupied cells than the clear preparation.
    let count_occupied = |fog: &str, name: &str| -> usize {
        std::fs::write(&config, format!("downsample = 4\nsplits = [\"train_good_weather\"]\n{fog}")).unwrap();
        let dir = tmp.path().join(name);
        prepare(&src, &dir, &["--config", config.to_str().unwrap()]);
        let d = PreparedDataset::open(&dir).unwrap();
        d.frames().map(|v| v.bev[..288 * 288].iter().filter(|&&b| b == 255).count()).sum()
    };
    let (foggy, clear) = (count_occupied("[fog]\nbeta = 0.05\n", "f"), count_occupied("", "c"));
    assert!(foggy < clear, "{foggy} vs {clear}");
}

#[test]
fn bad_config_is_a_bad_input_error() {
    let tmp = tempfile::tempdir().unwrap();
    let src = synth(tmp.path());
    let config = tmp.path().join("bad.toml");
    let out = tmp.path().join("o");
    for (text, expected) in [("downsample = 5\n", "downsample 5"), ("downsampel = 2\n", "downsampel")] {
        std::fs::write(&config, text).unwrap();
        let (code, _, err) = radfuse(&[
            "prepare",
            "--radiate",
            src.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
        ]);
        assert_eq!(code, 2, "{err}");
        assert!(err.contains(expected), "{err}");
    }
}

#[test]
fn bev_command_writes_the_three_channel_png() {
    let tmp = tempfile::tempdir().unwrap();
    let csv = tmp.path().join("scan.csv");
    // Four points (no header): one on the ego's roof (within 1.8 m: dropped), one 2.05 m to the
    // right, one 10 m ahead, one on the ground (dropped).
    std::fs::write(&csv, "0.05,0.05,0.5,200,10\n2.05,0.05,0.5,200,10\n0.05,10.0,2.5,17,20\n5.0,5.0,-1.8,90,0\n")
        .unwrap();
    let png = tmp.path().join("bev.png");
    let (code, stdout, err) = radfuse(&["bev", csv.to_str().unwrap(), "--out", png.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("4 points, 2 occupied cells"), "{stdout}");
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height, info.color_type), (1152, 1152, png::ColorType::Rgb));
    let px = |row: usize, col: usize| buf[(row * 1152 + col) * 3..(row * 1152 + col) * 3 + 3].to_vec();
    // (2.05, 0.05): col floor(11.808 + 576) = 587, row floor(576 - 0.288) = 575; z 0.5 m -> 128.
    assert_eq!(px(575, 587), [255, 128, 200]);
    // (0.05, 0.05) is the ego's own return: its cell stays empty.
    assert_eq!(px(575, 576), [0, 0, 0]);
    // (0.05, 10.0): row floor(576 - 57.6) = 518; z 2.5 m -> 255.
    assert_eq!(px(518, 576), [255, 255, 17]);
    // An existing output is not overwritten without --force.
    let (code, _, err) = radfuse(&["bev", csv.to_str().unwrap(), "--out", png.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("already exists") && err.contains("--force"), "{err}");
    // Bad input: exit code 2 and file:line named.
    std::fs::write(&csv, "0,0,0,1,2\n1,2,x,4,5\n").unwrap();
    let (code, _, err) = radfuse(&["bev", csv.to_str().unwrap(), "--out", png.to_str().unwrap(), "--force"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("scan.csv:2"), "{err}");
}

#[test]
fn real_fixture_prepares_its_three_frames_and_reports_the_missing_ones() {
    // The vendored trimmed tiny_foggy (real RADIATE fog_6_0): radar PNGs 1, 7, 11 and the Lidar
    // scans the SDK rule picks for them (18, 30, 40); the other 15 listed radar frames have no file.
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../radiate-io/tests/fixtures/tiny_foggy");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("prepared");
    let report = prepare(&src, &out, &[]);
    assert_eq!(report["prepared"], 3);
    let skipped = report["skipped"].as_array().unwrap();
    assert_eq!(skipped.len(), 15, "{report}");
    assert!(skipped.iter().all(|s| {
        s["sequence"] == "tiny_foggy"
            && s["reason"].as_str().unwrap().contains("listed in Navtech_Cartesian.txt but the file is missing")
    }));
    let ds = PreparedDataset::open(&out).unwrap();
    let frames: Vec<(u32, u32)> = ds.frames().map(|v| (v.meta.radar_frame, v.meta.lidar_frame)).collect();
    assert_eq!(frames, vec![(1, 18), (7, 30), (11, 40)]);
    let first = ds.frame(0).meta;
    // Navtech_Cartesian.txt line 1 and velo_lidar.txt line 1, verbatim.
    assert_eq!((first.radar_time.secs, first.radar_time.nanos), (1_574_859_771, 744_660_272));
    assert_eq!((first.lidar_time.secs, first.lidar_time.nanos), (1_574_859_771, 700_975_000));
    assert_eq!((first.split.as_str(), first.weather.as_str()), ("test", "fog"));
    // Radar frames 1-18 have 2-3 boxes each (one bus and one or two cars): all vehicles.
    assert!(ds.frames().all(|v| (2..=3).contains(&v.meta.objects.len())));
    check_against_source(&ds, &src, 1);
}

#[test]
fn render_draws_a_prepared_frame_side_by_side() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../radiate-io/tests/fixtures/tiny_foggy");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("prepared");
    prepare(&src, &out, &["--downsample", "4"]);
    let png = tmp.path().join("frame.png");
    let (code, stdout, err) =
        radfuse(&["render", out.to_str().unwrap(), "--frame", "2", "--out", png.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("tiny_foggy 000011"), "{stdout}");
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
    let info = decoder.read_info().unwrap();
    // Three 288 x 288 panels with 8 px gaps, under a 44 px caption strip.
    assert_eq!((info.info().width, info.info().height), (3 * 288 + 16, 288 + 44));
    let (code, _, err) =
        radfuse(&["render", out.to_str().unwrap(), "--frame", "3", "--out", png.to_str().unwrap(), "--force"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("has 3 frames"), "{err}");
}
