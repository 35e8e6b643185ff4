//! Known answers on the vendored real RADIATE fixture (tests/fixtures/tiny_foggy, a trimmed
//! copy of the SDK's tiny_foggy = fog_6_0; see its README for attribution and what was kept).

use std::path::{Path, PathBuf};

use radiate_io::lidar::parse_lidar_csv_naive;
use radiate_io::radar::decode_gray_png;
use radiate_io::{Class, Error, LidarPoint, Sensor, Sequence, SyncConfig, Timestamp, discover, read_lidar_csv};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny_foggy")
}

fn open() -> Sequence {
    Sequence::open(&fixture()).unwrap()
}

fn t(secs: i64, nanos: u32) -> Timestamp {
    Timestamp { secs, nanos }
}

#[test]
fn meta_and_discovery() {
    let seq = open();
    assert_eq!(seq.meta().name, "fog_6_0");
    assert_eq!(seq.meta().kind, "fog");
    assert_eq!(seq.meta().set, "test");
    let found = discover(&fixture()).unwrap();
    assert_eq!(found.sequences, vec![fixture()]);
    let found = discover(fixture().parent().unwrap()).unwrap();
    assert_eq!(found.sequences, vec![fixture()]);
    assert_eq!(found.not_sequences, vec![(fixture().parent().unwrap().join("sdk-config"), "no meta.json".to_string())]);
}

#[test]
fn listed_frames_without_files_are_unavailable() {
    let seq = open();
    // Navtech_Cartesian.txt lists 18 frames; only 000001, 000007, 000011 were vendored.
    assert_eq!(seq.listed(Sensor::RadarCartesian).unwrap().len(), 18);
    let radar: Vec<_> = seq.radar_frames().iter().map(|s| (s.frame, s.time)).collect();
    // Times copied from Navtech_Cartesian.txt lines 1, 7 and 11.
    assert_eq!(
        radar,
        vec![(1, t(1574859771, 744660272)), (7, t(1574859773, 185142137)), (11, t(1574859774, 187713708)),]
    );
    // velo_lidar.txt lists 18..=59 (42 lines); CSVs 000018, 000030, 000040 were vendored.
    assert_eq!(seq.listed(Sensor::Lidar).unwrap().len(), 42);
    assert_eq!(seq.listed(Sensor::Lidar).unwrap()[0].frame, 18);
    let lidar: Vec<u32> = seq.lidar_frames().iter().map(|s| s.frame).collect();
    assert_eq!(lidar, vec![18, 30, 40]);
    assert_eq!(seq.available(Sensor::RadarPolar).iter().map(|s| s.frame).collect::<Vec<_>>(), vec![1, 7]);
    assert!(seq.listed(Sensor::CameraLeft).is_none());
    assert!(seq.available(Sensor::GpsImu).is_empty());
}

#[test]
fn objects_per_frame() {
    let seq = open();
    let ann = seq.annotations().unwrap();
    // The fixture's annotations.json (tests/fixtures/tiny_foggy/README.md): 17 tracks, 714
    // frames; radar frames 1-18 have 2-3 boxes, one bus and one or two cars. Track ids per frame
    // read from annotations.json with python.
    assert_eq!(ann.n_tracks(), 17);
    assert_eq!(ann.n_frames(), 714);
    for frame in 1..=18u32 {
        let objects = seq.objects(frame);
        let ids: Vec<i64> = objects.iter().map(|o| o.track_id).collect();
        let expected: &[i64] = match frame {
            1..=10 => &[1, 2],
            11..=14 => &[1, 2, 3],
            15..=16 => &[1, 3],
            _ => &[1, 3, 4],
        };
        assert_eq!(ids, expected, "frame {frame}");
        assert_eq!(objects.iter().filter(|o| o.class == Class::Bus).count(), 1, "frame {frame}");
        assert!(objects.iter().skip(1).all(|o| o.class == Class::Car), "frame {frame}");
    }
    assert!(seq.objects(0).is_empty());
    assert!(seq.objects(715).is_empty());
    // First box of track 1 (bus): position [603.5340471042896, 149.7590074419735,
    // 26.620884098218767, 73.56976270380676], rotation 177.69489304897752.
    let bus = seq.objects(1)[0].bbox;
    assert_eq!(bus.cx, 603.5340471042896 + 26.620884098218767 / 2.0);
    assert_eq!(bus.cy, 149.7590074419735 + 73.56976270380676 / 2.0);
    assert_eq!((bus.w, bus.h, bus.angle), (26.620884098218767, 73.56976270380676, 177.69489304897752));
}

#[test]
fn sync_picks_the_lidar_frame_nearest_to_radar_minus_quarter_second() {
    let seq = open();
    let synced = seq.sync(&SyncConfig::default());
    let picks: Vec<(u32, Option<u32>)> = synced.iter().map(|s| (s.radar_frame, s.lidar.map(|l| l.0))).collect();
    // Available Lidar: 18 @ 1574859771.700975000, 30 @ 772.901996000, 40 @ 773.902848000.
    // Radar 1  @ 771.744660272, target 771.494660272: |18| = 0.206314728, |30| = 1.407, |40| = 2.408 -> 18.
    // Radar 7  @ 773.185142137, target 772.935142137: |18| = 1.234, |30| = 0.033146137, |40| = 0.968 -> 30.
    // Radar 11 @ 774.187713708, target 773.937713708: |30| = 1.036, |40| = 0.034865708 -> 40.
    // (On the full sample the SDK rule gives the same three: 18, 30, 40.)
    assert_eq!(picks, vec![(1, Some(18)), (7, Some(30)), (11, Some(40))]);
    assert_eq!(synced[1].lidar.unwrap().1, t(1574859772, 901996000));
    // With a 0.1 s gap limit, radar frame 1 (0.206 s away from its nearest scan) has none.
    let strict = SyncConfig { max_lidar_gap_s: Some(0.1), ..SyncConfig::default() };
    let picks: Vec<Option<u32>> = seq.sync(&strict).iter().map(|s| s.lidar.map(|l| l.0)).collect();
    assert_eq!(picks, vec![None, Some(30), Some(40)]);
    // A 1 s Lidar offset moves every target back: radar 7 -> target 772.185142137, nearest
    // 18 (|18| = 0.484167137 < |30| = 0.716853863); radar 11 -> 773.187713708, nearest 30
    // (|30| = 0.285717708); radar 1 -> 770.744660272, nearest 18.
    let one_second = SyncConfig { lidar_offset_s: 1.0, ..SyncConfig::default() };
    let picks: Vec<Option<u32>> = seq.sync(&one_second).iter().map(|s| s.lidar.map(|l| l.0)).collect();
    assert_eq!(picks, vec![Some(18), Some(18), Some(30)]);
}

#[test]
fn frames_load_lazily_with_every_lidar_line() {
    let seq = open();
    let frames: Vec<_> = seq.frames(&SyncConfig::default()).collect::<Result<_, _>>().unwrap();
    assert_eq!(frames.len(), 3);
    let first = &frames[0];
    assert_eq!(first.radar.dimensions(), (1152, 1152));
    assert_eq!(first.lidar_frame, Some(18));
    assert_eq!(first.lidar_time, Some(t(1574859771, 700975000)));
    // `wc -l velo_lidar/000018.csv` = 20265 lines, each one point, first line included.
    assert_eq!(first.points.len(), 20265);
    // First line of 000018.csv: -0.46426,-0.18852,-0.070422,2,17; last: -0.49158,-0.18919,0.099242,15,31.
    assert_eq!(first.points[0], LidarPoint { x: -0.46426, y: -0.18852, z: -0.070422, intensity: 2.0, ring: 17 });
    assert_eq!(
        *first.points.last().unwrap(),
        LidarPoint { x: -0.49158, y: -0.18919, z: 0.099242, intensity: 15.0, ring: 31 }
    );
    assert_eq!(first.objects.len(), 2);
    assert_eq!(frames[1].points.len(), 21882);
    assert_eq!(frames[2].points.len(), 20392);
}

#[test]
fn exponent_floats_parse() {
    let seq = open();
    let points = read_lidar_csv(&seq.lidar_path(30)).unwrap();
    // Line 12482 of 000030.csv: 0.43591,-7.608e-05,-0.24492,5,1 (0-based index 12481).
    assert_eq!(points[12481], LidarPoint { x: 0.43591, y: -7.608e-05, z: -0.24492, intensity: 5.0, ring: 1 });
    // Line 12484: 0.4503,-7.8593e-05,-0.23943,11,2.
    assert_eq!(points[12483].y, -7.8593e-05);
    // The fast parser and the naive str::parse path agree on every real file.
    for frame in [18, 30, 40] {
        let path = seq.lidar_path(frame);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(radiate_io::parse_lidar_csv(&bytes, &path).unwrap(), parse_lidar_csv_naive(&bytes, &path).unwrap());
    }
}

#[test]
fn radar_images_decode_identically_with_both_decoders() {
    let seq = open();
    for frame in [1, 7, 11] {
        let path = seq.radar_cartesian_path(frame);
        let bytes = std::fs::read(&path).unwrap();
        let image = decode_gray_png(&bytes, &path, Some((1152, 1152))).unwrap();
        // Cross-check against the other decoder, zune-png.
        let mut decoder = zune_png::PngDecoder::new(zune_png::zune_core::bytestream::ZCursor::new(&bytes));
        assert_eq!(&decoder.decode_raw().unwrap(), image.as_raw(), "frame {frame}");
        assert!(image.as_raw().iter().any(|&v| v > 0));
    }
    let polar = seq.read_radar_polar(7).unwrap();
    assert_eq!(polar.dimensions(), (400, 576));
    // Polar frame 11 is listed but not vendored.
    let err = seq.read_radar_polar(11).unwrap_err();
    assert!(matches!(err, Error::NoSuchFrame { frame: 11, .. }), "{err}");
    assert!(err.to_string().contains("no radar polar frame 11"), "{err}");
    // Reading a polar image as Cartesian is a size error naming the file.
    let err = radiate_io::read_radar_cartesian(&seq.radar_polar_path(1)).unwrap_err().to_string();
    assert!(
        err.ends_with(
            "Navtech_Polar/000001.png: radar Cartesian image is 400x576 8-bit grey, expected 1152x1152 8-bit grey"
        ),
        "{err}"
    );
}
