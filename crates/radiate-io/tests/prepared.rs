//! Library-level tests of the prepared-dataset format: write sequences with `SequenceWriter`,
//! read them back through `PreparedDataset`, and check atomicity and validation.

use std::path::Path;

use radiate_io::prepared::{
    ClassMap, FrameFilter, FrameMeta, Grid, PreparedDataset, PreparedError, PreparedObject, PreparedSequence,
    SequenceIndex, SequenceWriter, Stamp, dataset_info, existing_sequences, read_existing_index, remove_stale,
    write_dataset_info,
};

fn small_grid() -> Grid {
    // 1152 / 8 = 144, cropped to 16 x 12 at (64, 66).
    Grid::new((1152, 1152), (576.0, 576.0), 100.0 / 576.0, 8, Some((64, 66, 16, 12))).unwrap()
}

fn meta(seq: &str, frame: u32, split: &str, weather: &str, n_objects: usize) -> FrameMeta {
    FrameMeta {
        sequence: seq.to_string(),
        radar_frame: frame,
        radar_time: Stamp { secs: 1_574_859_771, nanos: frame * 1000 },
        lidar_frame: frame + 17,
        lidar_time: Stamp { secs: 1_574_859_771, nanos: 7 },
        split: split.to_string(),
        weather: weather.to_string(),
        objects: (0..n_objects)
            .map(|k| PreparedObject {
                track_id: k as i64,
                class_id: 0,
                class_name: "vehicle".into(),
                cx: 3.5 + k as f64,
                cy: 4.25,
                w: 2.0,
                h: 4.5,
                angle: 359.5,
            })
            .collect(),
    }
}

fn header(seq: &str, split: &str, weather: &str) -> SequenceIndex {
    SequenceIndex {
        format: String::new(),
        version: 0,
        sequence: seq.to_string(),
        split: split.to_string(),
        weather: weather.to_string(),
        config: serde_json::json!({"downsample": 8}),
        config_hash: "0123456789abcdef".into(),
        source: "/data/".to_string() + seq,
        inputs: vec![],
        grid: small_grid(),
        classes: ClassMap::Vehicle.names(),
        bev_channels: vec![],
        record_bytes: 0,
        n_frames: 0,
        frames: vec![],
        checksums: vec![],
        skipped: vec![],
    }
}

/// Frame planes whose every byte encodes (frame, plane, position) so mix-ups show.
fn planes(frame: u32, g: &Grid) -> (Vec<u8>, Vec<u8>) {
    let n = g.plane_len();
    let radar = (0..n).map(|i| (frame as usize * 31 + i) as u8).collect();
    let bev = (0..3 * n).map(|i| (frame as usize * 7 + i * 3 + 1) as u8).collect();
    (radar, bev)
}

fn write_sequence(root: &Path, seq: &str, split: &str, weather: &str, n: u32) {
    let g = small_grid();
    let mut w = SequenceWriter::create(root, seq, &g).unwrap();
    for f in 1..=n {
        let (radar, bev) = planes(f, &g);
        w.push(meta(seq, f, split, weather, (f % 3) as usize), &radar, &bev).unwrap();
    }
    w.finish(header(seq, split, weather)).unwrap();
}

fn write_info(root: &Path) {
    let names = existing_sequences(root).unwrap();
    let indexes: Vec<SequenceIndex> = names.iter().map(|n| read_existing_index(root, n).unwrap()).collect();
    let refs: Vec<&SequenceIndex> = indexes.iter().collect();
    write_dataset_info(root, &dataset_info(&refs, &small_grid(), &ClassMap::Vehicle.names(), "0123456789abcdef"))
        .unwrap();
}

#[test]
fn written_frames_read_back_identically() {
    let dir = tempfile::tempdir().unwrap();
    write_sequence(dir.path(), "fog_1_0", "test", "fog", 5);
    write_sequence(dir.path(), "city_1_0", "train_good_weather", "city", 3);
    write_info(dir.path());
    let ds = PreparedDataset::open(dir.path()).unwrap();
    assert_eq!(ds.len(), 8);
    assert_eq!(ds.sequences().iter().map(|s| s.name()).collect::<Vec<_>>(), ["city_1_0", "fog_1_0"]);
    let g = small_grid();
    for view in ds.frames() {
        let (radar, bev) = planes(view.meta.radar_frame, &g);
        assert_eq!(view.radar, radar.as_slice());
        assert_eq!(view.bev, bev.as_slice());
        let expected = meta(
            &view.meta.sequence,
            view.meta.radar_frame,
            &view.meta.split,
            &view.meta.weather,
            (view.meta.radar_frame % 3) as usize,
        );
        assert_eq!(view.meta, &expected);
    }
    assert_eq!(ds.select(&FrameFilter::test()).len(), 5);
    assert_eq!(ds.select(&FrameFilter::train_good_and_bad()), vec![0, 1, 2]);
    let foggy_with_objects = FrameFilter { weathers: vec!["fog".into()], require_objects: true, ..FrameFilter::all() };
    // fog frames 1..=5 have 1, 2, 0, 1, 2 objects
    assert_eq!(ds.select(&foggy_with_objects).len(), 4);
    let seq = &ds.sequences()[1];
    assert_eq!(seq.record(0).len(), 4 * 16 * 12);
    assert_eq!(seq.index().record_bytes, 4 * 16 * 12);
}

#[test]
fn an_unfinished_writer_leaves_no_complete_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let g = small_grid();
    {
        let mut w = SequenceWriter::create(dir.path(), "night_1_0", &g).unwrap();
        let (radar, bev) = planes(1, &g);
        w.push(meta("night_1_0", 1, "test", "night", 0), &radar, &bev).unwrap();
        // dropped: as if the process was killed before finish()
    }
    assert!(existing_sequences(dir.path()).unwrap().is_empty());
    assert!(read_existing_index(dir.path(), "night_1_0").is_none());
    let removed = remove_stale(dir.path()).unwrap();
    assert_eq!(removed, vec![dir.path().join("sequences").join(".tmp-night_1_0")]);
    assert!(!removed[0].exists());
}

#[test]
fn finishing_replaces_an_older_sequence() {
    let dir = tempfile::tempdir().unwrap();
    write_sequence(dir.path(), "rain_3_0", "test", "rain", 4);
    write_sequence(dir.path(), "rain_3_0", "test", "rain", 2);
    let seq = PreparedSequence::open(&dir.path().join("sequences/rain_3_0")).unwrap();
    assert_eq!(seq.len(), 2);
    assert_eq!(std::fs::read_dir(dir.path().join("sequences")).unwrap().count(), 1, "no .old- or .tmp- left");
}

#[test]
fn a_truncated_frames_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_sequence(dir.path(), "snow_1_0", "test", "snow", 3);
    let bin = dir.path().join("sequences/snow_1_0/frames.bin");
    let bytes = std::fs::read(&bin).unwrap();
    std::fs::write(&bin, &bytes[..bytes.len() - 10]).unwrap();
    let err = PreparedSequence::open(bin.parent().unwrap()).unwrap_err();
    assert!(matches!(err, PreparedError::Inconsistent { .. }), "{err}");
    assert!(err.to_string().contains("3 frames x 768 bytes"), "{err}");
}

#[test]
fn a_changed_record_fails_its_checksum_and_a_bad_header_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_sequence(dir.path(), "snow_1_0", "test", "snow", 3);
    let seq_dir = dir.path().join("sequences/snow_1_0");
    let bin = seq_dir.join("frames.bin");
    let mut bytes = std::fs::read(&bin).unwrap();
    PreparedSequence::open(&seq_dir).unwrap().verify().unwrap();
    // One byte of record 1 flipped: the file still opens, the record fails verification.
    bytes[32 + 768 + 5] ^= 0x40;
    std::fs::write(&bin, &bytes).unwrap();
    let seq = PreparedSequence::open(&seq_dir).unwrap();
    seq.verify_record(0).unwrap();
    let err = seq.verify_record(1).unwrap_err().to_string();
    assert!(err.contains("record 1") && err.contains("checksum") && err.contains("frames.bin"), "{err}");
    assert!(seq.verify().is_err());
    // The magic changed: not a frames file.
    bytes[0] = b'X';
    std::fs::write(&bin, &bytes).unwrap();
    let err = PreparedSequence::open(&seq_dir).unwrap_err().to_string();
    assert!(err.contains("header"), "{err}");
}

/// A record is hashed the first time it is checked while its sequence is open, not at every
/// read; opening the sequence again checks it again.
#[test]
fn a_record_is_hashed_once_per_open_sequence() {
    let dir = tempfile::tempdir().unwrap();
    write_sequence(dir.path(), "snow_1_0", "test", "snow", 3);
    let seq_dir = dir.path().join("sequences/snow_1_0");
    let bin = seq_dir.join("frames.bin");
    let mut bytes = std::fs::read(&bin).unwrap();
    let seq = PreparedSequence::open(&seq_dir).unwrap();
    seq.verify_record(2).unwrap();
    // Written in place (which radfuse never does): the open mapping sees the change, the
    // record already checked is not hashed again, the one not yet checked is.
    bytes[32 + 2 * 768 + 5] ^= 0x40;
    bytes[32 + 768 + 5] ^= 0x40;
    std::fs::write(&bin, &bytes).unwrap();
    seq.verify_record(2).unwrap();
    assert!(seq.verify_record(1).is_err());
    let reopened = PreparedSequence::open(&seq_dir).unwrap();
    assert!(reopened.verify_record(2).is_err());
}

#[test]
fn edited_grid_fields_are_errors_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    write_sequence(dir.path(), "fog_8_1", "test", "fog", 1);
    let index = dir.path().join("sequences/fog_8_1/index.json");
    let good = std::fs::read_to_string(&index).unwrap();
    for (from, to, what) in [
        ("\"width\": 16", "\"width\": 0", "grid.width = 0"),
        ("\"width\": 16", "\"width\": 4000000000", "grid.width = 4000000000"),
        ("\"downsample\": 8,\n", "\"downsample\": 0,\n", "grid.downsample = 0"),
        ("\"record_bytes\": 768", "\"record_bytes\": 0", "record_bytes 0"),
        ("\"n_frames\": 1", "\"n_frames\": 18446744073709551615", "n_frames"),
        ("\"w\": 2.0", "\"w\": -2.0", "positive sides"),
    ] {
        assert!(good.contains(from), "{from} not in the index");
        std::fs::write(&index, good.replacen(from, to, 1)).unwrap();
        let err = PreparedSequence::open(index.parent().unwrap()).unwrap_err().to_string();
        assert!(err.contains(what), "{to}: {err}");
    }
}

#[test]
fn another_version_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_sequence(dir.path(), "fog_8_1", "test", "fog", 1);
    let index = dir.path().join("sequences/fog_8_1/index.json");
    let text = std::fs::read_to_string(&index).unwrap().replace("\"version\": 2", "\"version\": 99");
    std::fs::write(&index, text).unwrap();
    let err = PreparedSequence::open(index.parent().unwrap()).unwrap_err();
    assert!(err.to_string().contains("version 99, expected \"radfuse-prepared-sequence\" version 2"), "{err}");
}

#[test]
fn an_empty_sequence_opens() {
    let dir = tempfile::tempdir().unwrap();
    write_sequence(dir.path(), "junction_1_0", "train_good_weather", "junction", 0);
    write_info(dir.path());
    let ds = PreparedDataset::open(dir.path()).unwrap();
    assert!(ds.is_empty());
}
