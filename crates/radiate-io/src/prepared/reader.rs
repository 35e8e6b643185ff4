//! Reading a prepared set: memory-mapped sequences, frames as borrowed planes, frame selection
//! by split, weather and objects.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use memmap2::Mmap;

use super::grid::Grid;
use super::index::record_checksum;
use super::index::{DatasetInfo, FrameMeta, SequenceIndex};
use super::writer::bin_header;
use super::{
    BIN_HEADER_LEN, DATASET_FORMAT, FORMAT_VERSION, PreparedError, Result, SEQUENCE_FORMAT, SEQUENCES_DIR, io_err,
};

/// One prepared sequence: its index and its memory-mapped frames.
#[derive(Debug)]
pub struct PreparedSequence {
    dir: PathBuf,
    index: SequenceIndex,
    /// `frames.bin`: the header, then the records.
    map: Mmap,
    /// Records whose checksum matched since the sequence was opened.
    verified: Vec<AtomicBool>,
}

impl PreparedSequence {
    /// Opens `dir` (a `sequences/<name>` folder): reads `index.json`, checks format, version and
    /// every field a reader relies on ([`SequenceIndex::validate`]), checks the `frames.bin`
    /// header and size against the index, and maps it. Records are checked against their
    /// checksums by [`PreparedSequence::verify_record`].
    pub fn open(dir: &Path) -> Result<PreparedSequence> {
        let index_path = dir.join("index.json");
        let index: SequenceIndex = read_json(&index_path)?;
        if index.format != SEQUENCE_FORMAT || index.version != FORMAT_VERSION {
            return Err(PreparedError::Version {
                path: index_path,
                found: index.format,
                version: index.version,
                expected: SEQUENCE_FORMAT,
            });
        }
        index.validate().map_err(|reason| PreparedError::Inconsistent { path: index_path.clone(), reason })?;
        let bin_path = dir.join("frames.bin");
        let inconsistent = |reason: String| PreparedError::Inconsistent { path: bin_path.clone(), reason };
        let file = File::open(&bin_path).map_err(io_err(&bin_path))?;
        let len = file.metadata().map_err(io_err(&bin_path))?.len();
        let expected = index
            .n_frames
            .checked_mul(index.record_bytes)
            .and_then(|b| b.checked_add(BIN_HEADER_LEN as u64))
            .ok_or_else(|| {
                inconsistent(format!("{} frames of {} bytes overflow", index.n_frames, index.record_bytes))
            })?;
        if len != expected {
            return Err(inconsistent(format!(
                "{len} bytes, expected a {BIN_HEADER_LEN}-byte header and {} frames x {} bytes = {expected}",
                index.n_frames, index.record_bytes
            )));
        }
        // SAFETY: the file is opened read-only; a prepared sequence is never modified in place
        // (it is replaced by renaming a new folder), so the mapping stays valid.
        let map = unsafe { Mmap::map(&file) }.map_err(io_err(&bin_path))?;
        if map[..BIN_HEADER_LEN] != bin_header(index.record_bytes, index.n_frames) {
            return Err(inconsistent(format!(
                "header {:02x?} is not a radfuse prepared frames file of version {FORMAT_VERSION} with {} records of {} \
                 bytes",
                &map[..BIN_HEADER_LEN],
                index.n_frames,
                index.record_bytes
            )));
        }
        let verified = (0..index.n_frames).map(|_| AtomicBool::new(false)).collect();
        Ok(PreparedSequence { dir: dir.to_path_buf(), index, map, verified })
    }

    /// Checks record `i` against the checksum its index holds; an error names the file and
    /// the frame. A record that matched once is not hashed again while this sequence is open:
    /// the mapping is read-only and a prepared sequence is replaced, never written in place.
    /// A training run reads each record many times, and hashing the whole 5.3 MB record
    /// (of which a crop reads a ninth) was half of the loader's time (docs/BENCHMARKS.md,
    /// session 27).
    pub fn verify_record(&self, i: usize) -> Result<()> {
        if self.verified.get(i).is_some_and(|v| v.load(Ordering::Relaxed)) {
            return Ok(());
        }
        let got = record_checksum(self.record(i));
        let want = &self.index.checksums[i];
        if &got != want {
            return Err(PreparedError::Inconsistent {
                path: self.dir.join("frames.bin"),
                reason: format!(
                    "record {i} (radar frame {}) has checksum {got}, its index.json says {want}: the file was \
                     changed or damaged; prepare the sequence again",
                    self.index.frames[i].radar_frame
                ),
            });
        }
        if let Some(v) = self.verified.get(i) {
            v.store(true, Ordering::Relaxed);
        }
        Ok(())
    }

    /// Checks every record ([`PreparedSequence::verify_record`]).
    pub fn verify(&self) -> Result<()> {
        (0..self.len()).try_for_each(|i| self.verify_record(i))
    }

    /// The sequence folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The sequence's index.json.
    pub fn index(&self) -> &SequenceIndex {
        &self.index
    }

    /// Sequence name.
    pub fn name(&self) -> &str {
        &self.index.sequence
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.index.frames.len()
    }

    /// Whether the sequence has no frame.
    pub fn is_empty(&self) -> bool {
        self.index.frames.is_empty()
    }

    /// The grid of every frame.
    pub fn grid(&self) -> &Grid {
        &self.index.grid
    }

    /// Metadata of frame `i` (panics when `i >= len()`).
    pub fn meta(&self, i: usize) -> &FrameMeta {
        &self.index.frames[i]
    }

    /// Record `i`: `(4, H, W)` u8, radar then occupancy, height, intensity (zero-copy).
    pub fn record(&self, i: usize) -> &[u8] {
        assert!(i < self.len(), "frame {i} of a {}-frame sequence {}", self.len(), self.name());
        let n = self.index.record_bytes as usize;
        let start = BIN_HEADER_LEN + i * n;
        &self.map[start..start + n]
    }

    /// Radar plane of frame `i`, `(H, W)` u8 (zero-copy).
    pub fn radar(&self, i: usize) -> &[u8] {
        &self.record(i)[..self.index.grid.plane_len()]
    }

    /// BEV planes of frame `i`, `(3, H, W)` u8: occupancy, height, intensity (zero-copy).
    pub fn bev(&self, i: usize) -> &[u8] {
        &self.record(i)[self.index.grid.plane_len()..]
    }
}

/// Which frames to take from a dataset. Empty lists mean "any".
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct FrameFilter {
    /// Accepted meta.json `set` values, e.g. `["train_good_weather", "train_good_and_bad_weather"]`.
    pub splits: Vec<String>,
    /// Accepted meta.json `type` values, e.g. `["fog", "snow"]`.
    pub weathers: Vec<String>,
    /// Drop frames with no object.
    pub require_objects: bool,
}

impl FrameFilter {
    /// Every frame.
    pub fn all() -> Self {
        Self::default()
    }

    /// Frames of the given splits.
    pub fn splits(splits: &[&str]) -> Self {
        Self { splits: splits.iter().map(|s| s.to_string()).collect(), ..Self::default() }
    }

    /// The paper's "good and bad weather" training set: both RADIATE train splits.
    pub fn train_good_and_bad() -> Self {
        Self::splits(&["train_good_weather", "train_good_and_bad_weather"])
    }

    /// The frames of a split name: `good_weather` (RADIATE's train_good_weather),
    /// `good_and_bad_weather` (both train sets, the paper's second setting), or any meta.json
    /// `set` value.
    pub fn split(name: &str, require_objects: bool) -> Self {
        let base = match name {
            "good_weather" => Self::splits(&["train_good_weather"]),
            "good_and_bad_weather" => Self::train_good_and_bad(),
            other => Self::splits(&[other]),
        };
        Self { require_objects, ..base }
    }

    /// RADIATE's test split.
    pub fn test() -> Self {
        Self::splits(&["test"])
    }

    /// Whether `meta` passes.
    pub fn accepts(&self, meta: &FrameMeta) -> bool {
        (self.splits.is_empty() || self.splits.contains(&meta.split))
            && (self.weathers.is_empty() || self.weathers.contains(&meta.weather))
            && (!self.require_objects || !meta.objects.is_empty())
    }
}

/// A frame of a [`PreparedDataset`]: its metadata and zero-copy planes.
#[derive(Clone, Copy, Debug)]
pub struct FrameView<'a> {
    /// Position in the dataset's flat frame list.
    pub index: usize,
    /// Metadata and boxes.
    pub meta: &'a FrameMeta,
    /// Radar plane, `(H, W)` u8.
    pub radar: &'a [u8],
    /// BEV planes, `(3, H, W)` u8.
    pub bev: &'a [u8],
}

/// A whole prepared dataset: every sequence mapped, frames in one flat list (sequences by name,
/// frames in record order).
#[derive(Debug)]
pub struct PreparedDataset {
    dir: PathBuf,
    info: DatasetInfo,
    sequences: Vec<PreparedSequence>,
    /// (sequence position, frame in sequence) per flat index.
    flat: Vec<(usize, usize)>,
}

impl PreparedDataset {
    /// Opens `dir`: reads `dataset.json`, opens every listed sequence and checks that they share
    /// its grid, classes and version.
    pub fn open(dir: &Path) -> Result<PreparedDataset> {
        let info_path = dir.join("dataset.json");
        let info = read_dataset_info(dir)?;
        let mut sequences = Vec::with_capacity(info.sequences.len());
        let mut flat = Vec::new();
        for entry in &info.sequences {
            if entry.name.is_empty() || entry.name.starts_with('.') || entry.name.contains(['/', '\\']) {
                return Err(PreparedError::Inconsistent {
                    path: info_path,
                    reason: format!("sequence name {:?} is not a folder name", entry.name),
                });
            }
            let seq = PreparedSequence::open(&dir.join(SEQUENCES_DIR).join(&entry.name))?;
            let path = seq.dir().join("index.json");
            if seq.grid() != &info.grid || seq.index().classes != info.classes || seq.len() as u64 != entry.n_frames {
                return Err(PreparedError::Inconsistent {
                    path,
                    reason: format!(
                        "grid, classes or frame count ({}) differ from dataset.json ({})",
                        seq.len(),
                        entry.n_frames
                    ),
                });
            }
            flat.extend((0..seq.len()).map(|i| (sequences.len(), i)));
            sequences.push(seq);
        }
        Ok(PreparedDataset { dir: dir.to_path_buf(), info, sequences, flat })
    }

    /// The dataset folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// dataset.json.
    pub fn info(&self) -> &DatasetInfo {
        &self.info
    }

    /// The grid of every frame.
    pub fn grid(&self) -> &Grid {
        &self.info.grid
    }

    /// Class names by id.
    pub fn classes(&self) -> &[String] {
        &self.info.classes
    }

    /// The sequences, by name.
    pub fn sequences(&self) -> &[PreparedSequence] {
        &self.sequences
    }

    /// Total number of frames.
    pub fn len(&self) -> usize {
        self.flat.len()
    }

    /// Whether the dataset has no frame.
    pub fn is_empty(&self) -> bool {
        self.flat.is_empty()
    }

    /// Frame `i` of the flat list (panics when `i >= len()`).
    pub fn frame(&self, i: usize) -> FrameView<'_> {
        let (s, f) = self.flat[i];
        let seq = &self.sequences[s];
        FrameView { index: i, meta: seq.meta(f), radar: seq.radar(f), bev: seq.bev(f) }
    }

    /// Checks frame `i`'s record against its checksum ([`PreparedSequence::verify_record`]).
    pub fn verify_frame(&self, i: usize) -> Result<()> {
        let (s, f) = self.flat[i];
        self.sequences[s].verify_record(f)
    }

    /// Checks every record of every sequence.
    pub fn verify(&self) -> Result<()> {
        self.sequences.iter().try_for_each(PreparedSequence::verify)
    }

    /// Flat indices of the frames `filter` accepts, in order.
    pub fn select(&self, filter: &FrameFilter) -> Vec<usize> {
        (0..self.len()).filter(|&i| filter.accepts(self.frame(i).meta)).collect()
    }

    /// Flat indices of the frames of split `name` ([`FrameFilter::split`]); an error, listing
    /// the sets the dataset has, when there are none.
    pub fn split_frames(&self, name: &str, require_objects: bool) -> Result<Vec<usize>> {
        let filter = FrameFilter::split(name, require_objects);
        let frames = self.select(&filter);
        if frames.is_empty() {
            let mut have: Vec<String> = self.info().sequences.iter().map(|s| s.split.clone()).collect();
            have.sort_unstable();
            have.dedup();
            return Err(PreparedError::EmptySplit {
                path: self.dir().to_path_buf(),
                split: name.to_string(),
                sets: filter.splits,
                have,
                require_objects,
            });
        }
        Ok(frames)
    }

    /// Every frame, in order.
    pub fn frames(&self) -> impl Iterator<Item = FrameView<'_>> + '_ {
        (0..self.len()).map(|i| self.frame(i))
    }
}

/// Reads `dir/dataset.json` (format and version checked), without opening the sequences.
pub fn read_dataset_info(dir: &Path) -> Result<DatasetInfo> {
    let info_path = dir.join("dataset.json");
    let info: DatasetInfo = read_json(&info_path)?;
    if info.format != DATASET_FORMAT || info.version != FORMAT_VERSION {
        return Err(PreparedError::Version {
            path: info_path,
            found: info.format,
            version: info.version,
            expected: DATASET_FORMAT,
        });
    }
    Ok(info)
}

pub(super) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|source| PreparedError::Json { path: path.to_path_buf(), source })
}

/// Counts of frames by split, for summaries.
pub fn frames_by_split(dataset: &PreparedDataset) -> BTreeMap<String, usize> {
    let mut counts = BTreeMap::new();
    for f in dataset.frames() {
        *counts.entry(f.meta.split.clone()).or_insert(0) += 1;
    }
    counts
}
