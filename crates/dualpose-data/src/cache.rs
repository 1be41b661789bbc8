//! The training cache: fixed-size instance records in sharded binary files, read record by record
//! with positioned reads, with a manifest that marks a complete cache.
//!
//! Records are read with `pread`, not through a memory map: a process's resident memory then
//! stays the size of the records in flight however large the cache (the kernel's page cache holds
//! the rest, outside it), and a shard truncated under a running job is an error, not a `SIGBUS`.
//!
//! Shard file: a 64-byte header (`DPCACHE1`, format version, grid, points, record size, record
//! count, record form, all little-endian) followed by the records. A record is 16 bytes of
//! integers (class id, instance id, has-targets flag, a reserved byte, image index u32, pixel
//! count u32, reserved u32), 16 f32 (centroid 3, translation 3, size 3, quaternion 4, padding 3),
//! then the distance map `[n_lon, n_colat]`, the colour map `[n_lon, n_colat, 3]` and the points
//! `[N, 3]`: all f32 in the [`RecordForm::Exact`] form (the default), or distances and points in
//! IEEE half precision and colours as the 8-bit values they were normalised from in the
//! [`RecordForm::Compact`] form (a third of the size; colours exact, distances and points to a
//! relative 2^-11).
//!
//! Shards and the manifest are written to temporary names and renamed; the manifest is renamed
//! last, so a cache without a manifest (an interrupted prepare) is never mistaken for a complete
//! one.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::{DataError, read_text, write_atomically};

mod record;

use record::u32_at;
pub use record::*;

const MAGIC: &[u8; 8] = b"DPCACHE1";
const FORMAT_VERSION: u32 = 1;
const HEADER_BYTES: usize = 64;

/// Counts of instances left out and why.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Skipped {
    /// Images without all five per-frame files.
    pub incomplete_images: usize,
    /// Images dropped because an instance box is wider than 600 or taller than 440 pixels (the
    /// official `x2 - x1 > 600` with an exclusive `x2`).
    pub oversized_images: usize,
    /// Images left with no instance.
    pub empty_images: usize,
    /// Instances with fewer pixels than the minimum.
    pub too_few_points: usize,
    /// Instances whose coordinate-map alignment failed.
    pub no_alignment: usize,
    /// Instances whose model file (extents) is missing.
    pub missing_model: usize,
    /// Instances in meta but absent from the mask.
    pub not_in_mask: usize,
    /// Instances excluded by rule (class 0, the improper CAMERA mug).
    pub excluded: usize,
    /// Symmetric instances whose canonicalisation about y is undefined (the x-z block of the
    /// rotation a reflection; the official code divides by zero there and trains on a NaN
    /// target).
    #[serde(default)]
    pub degenerate_symmetry: usize,
}

impl Skipped {
    /// Adds another count.
    pub fn add(&mut self, other: &Skipped) {
        self.incomplete_images += other.incomplete_images;
        self.oversized_images += other.oversized_images;
        self.empty_images += other.empty_images;
        self.too_few_points += other.too_few_points;
        self.no_alignment += other.no_alignment;
        self.missing_model += other.missing_model;
        self.not_in_mask += other.not_in_mask;
        self.excluded += other.excluded;
        self.degenerate_symmetry += other.degenerate_symmetry;
    }
}

/// One shard of the manifest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardInfo {
    /// File name inside the cache folder.
    pub file: String,
    /// Records in it.
    pub records: usize,
    /// XXH3-64 of the whole shard file ([`dualpose_io::checksum`]), checked when the shard is
    /// first read.
    #[serde(default)]
    pub checksum: String,
}

/// The manifest of a complete cache (`manifest.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Cache format version.
    pub format: u32,
    /// Hash of the settings and inputs that produced the cache.
    pub config_hash: String,
    /// Grid size.
    pub grid: usize,
    /// Points per record.
    pub n_points: usize,
    /// Bytes per record.
    pub record_bytes: usize,
    /// How records store their values (`exact` for caches made before the compact form).
    #[serde(default)]
    pub record_form: RecordForm,
    /// The shards in order.
    pub shards: Vec<ShardInfo>,
    /// Source image prefixes (records refer to them by index).
    pub images: Vec<String>,
    /// Records per class id (index = class id).
    pub classes: Vec<usize>,
    /// What was left out.
    pub skipped: Skipped,
    /// Notes on the inputs that did not stop preparation (for example a CAMERA model whose
    /// `bbox.txt` diagonal is not 1).
    #[serde(default)]
    pub warnings: Vec<String>,
    /// Frames left out because files are missing (the official rule for an incomplete image,
    /// under either `data.on_error`), the missing files of each.
    #[serde(default)]
    pub incomplete: Vec<crate::problem::Problem>,
    /// Frames left out because they could not be read (`data.on_error = "skip"`), one problem
    /// each, in frame order.
    #[serde(default)]
    pub unreadable: Vec<crate::problem::Problem>,
    /// Free-form description of the source.
    pub source: serde_json::Value,
}

impl Manifest {
    /// Total records.
    pub fn len(&self) -> usize {
        self.shards.iter().map(|s| s.records).sum()
    }

    /// Whether the cache holds no record.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The manifest's path in a cache folder.
pub fn manifest_path(dir: &Path) -> PathBuf {
    dir.join("manifest.json")
}

/// Reads a cache's manifest; `None` when the folder has none (missing or interrupted cache).
pub fn read_manifest(dir: &Path) -> Result<Option<Manifest>, DataError> {
    let path = manifest_path(dir);
    if !path.is_file() {
        return Ok(None);
    }
    let text = read_text(&path)?;
    let manifest: Manifest = serde_json::from_str(&text)
        .map_err(|e| DataError::format(&path, format!("not a cache manifest: {e}")))?;
    if manifest.format != FORMAT_VERSION {
        return Err(DataError::format(
            &path,
            format!(
                "cache format {} (this build reads {FORMAT_VERSION})",
                manifest.format
            ),
        ));
    }
    Ok(Some(manifest))
}

/// Writes records into shards of at most `shard_records` records.
pub struct CacheWriter {
    dir: PathBuf,
    layout: RecordLayout,
    shard_records: usize,
    shards: Vec<ShardInfo>,
    current: Option<(BufWriter<File>, PathBuf, usize)>,
    buffer: Vec<u8>,
    classes: Vec<usize>,
}

impl CacheWriter {
    /// Starts a cache in `dir`: removes any manifest first (the folder then reads as
    /// incomplete until [`CacheWriter::finish`]), and old shard files.
    pub fn create(
        dir: &Path,
        grid: usize,
        n_points: usize,
        shard_records: usize,
    ) -> Result<Self, DataError> {
        std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
        let manifest = manifest_path(dir);
        if manifest.exists() {
            std::fs::remove_file(&manifest).map_err(|e| DataError::io(&manifest, e))?;
        }
        let entries = std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with("shard-") && (name.ends_with(".bin") || name.contains(".bin.tmp")) {
                let path = entry.path();
                std::fs::remove_file(&path).map_err(|e| DataError::io(&path, e))?;
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            layout: RecordLayout::exact(grid, n_points),
            shard_records: shard_records.max(1),
            shards: Vec::new(),
            current: None,
            buffer: Vec::with_capacity(record_bytes(grid, n_points)),
            classes: Vec::new(),
        })
    }

    /// Writes records in `form` (the exact form unless asked).
    pub fn with_form(mut self, form: RecordForm) -> Self {
        self.layout.form = form;
        self.buffer = Vec::with_capacity(self.layout.bytes());
        self
    }

    fn header(&self, count: usize) -> [u8; HEADER_BYTES] {
        let l = &self.layout;
        let mut h = [0u8; HEADER_BYTES];
        h[..8].copy_from_slice(MAGIC);
        h[8..12].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
        h[12..16].copy_from_slice(&(l.grid as u32).to_le_bytes());
        h[16..20].copy_from_slice(&(l.n_points as u32).to_le_bytes());
        h[20..24].copy_from_slice(&(l.bytes() as u32).to_le_bytes());
        h[24..32].copy_from_slice(&(count as u64).to_le_bytes());
        h[32..36].copy_from_slice(&l.form.code().to_le_bytes());
        h
    }

    /// Appends a record.
    pub fn push(&mut self, record: &Record) -> Result<(), DataError> {
        let (grid, n_points) = (self.layout.grid, self.layout.n_points);
        if record.observed.dis.len() != grid * grid
            || record.observed.rgb.len() != 3 * grid * grid
            || record.observed.points.len() != n_points
        {
            return Err(DataError::format(
                &self.dir,
                format!(
                    "a record with a {}-cell map and {} points does not fit a {}x{} / {}-point cache",
                    record.observed.dis.len(),
                    record.observed.points.len(),
                    grid,
                    grid,
                    n_points
                ),
            ));
        }
        if self.current.is_none() {
            let name = format!("shard-{:05}.bin", self.shards.len());
            let temporary = self.dir.join(format!("{name}.tmp"));
            let file = File::create(&temporary).map_err(|e| DataError::io(&temporary, e))?;
            let mut writer = BufWriter::with_capacity(1 << 20, file);
            // The count is patched when the shard closes.
            writer
                .write_all(&self.header(0))
                .map_err(|e| DataError::io(&temporary, e))?;
            self.current = Some((writer, temporary, 0));
        }
        self.buffer.clear();
        self.layout.encode(record, &mut self.buffer);
        if let Some((writer, path, count)) = &mut self.current {
            writer
                .write_all(&self.buffer)
                .map_err(|e| DataError::io(path, e))?;
            *count += 1;
        }
        let class = usize::from(record.class_id);
        if self.classes.len() <= class {
            self.classes.resize(class + 1, 0);
        }
        self.classes[class] += 1;
        if self
            .current
            .as_ref()
            .is_some_and(|c| c.2 >= self.shard_records)
        {
            self.close_shard()?;
        }
        Ok(())
    }

    fn close_shard(&mut self) -> Result<(), DataError> {
        use std::io::{Seek, SeekFrom};
        let Some((writer, temporary, count)) = self.current.take() else {
            return Ok(());
        };
        let mut file = writer
            .into_inner()
            .map_err(|e| DataError::io(&temporary, e.into_error()))?;
        let header = self.header(count);
        file.seek(SeekFrom::Start(0))
            .and_then(|_| file.write_all(&header))
            .and_then(|_| file.sync_all())
            .map_err(|e| DataError::io(&temporary, e))?;
        let name = format!("shard-{:05}.bin", self.shards.len());
        let path = self.dir.join(&name);
        std::fs::rename(&temporary, &path).map_err(|e| DataError::io(&path, e))?;
        let checksum = dualpose_io::file_checksum(&path).map_err(|e| DataError::io(&path, e))?;
        self.shards.push(ShardInfo {
            file: name,
            records: count,
            checksum,
        });
        Ok(())
    }

    /// Closes the last shard and writes the manifest (the `shards`, `classes`, `grid`,
    /// `n_points` and `record_bytes` fields of `manifest` are filled in here).
    pub fn finish(mut self, mut manifest: Manifest) -> Result<Manifest, DataError> {
        self.close_shard()?;
        manifest.format = FORMAT_VERSION;
        manifest.grid = self.layout.grid;
        manifest.n_points = self.layout.n_points;
        manifest.record_bytes = self.layout.bytes();
        manifest.record_form = self.layout.form;
        manifest.shards = std::mem::take(&mut self.shards);
        manifest.classes = std::mem::take(&mut self.classes);
        let path = manifest_path(&self.dir);
        let text = serde_json::to_string_pretty(&manifest)
            .map_err(|e| DataError::format(&path, e.to_string()))?;
        write_atomically(&path, text.as_bytes())?;
        Ok(manifest)
    }
}

/// A complete cache, open for reading. Each shard's checksum is verified, by streaming the open file,
/// the first time one of its records is read (so that opening a large cache stays fast), or all
/// at once by [`Cache::verify`].
pub struct Cache {
    dir: PathBuf,
    manifest: Manifest,
    files: Vec<File>,
    /// Per shard: the outcome of its checksum verification, once done.
    verified: Vec<OnceLock<Result<(), String>>>,
    /// Cumulative record counts: shard `k` holds records `starts[k]..starts[k + 1]`.
    starts: Vec<usize>,
}

impl std::fmt::Debug for Cache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Cache")
            .field("records", &self.len())
            .field("shards", &self.files.len())
            .finish()
    }
}

impl Cache {
    /// Opens the cache in `dir`, checking every shard's header and size against the manifest.
    pub fn open(dir: &Path) -> Result<Self, DataError> {
        let manifest = read_manifest(dir)?.ok_or_else(|| {
            DataError::format(
                &manifest_path(dir),
                "no manifest: the cache is missing or its preparation was interrupted (run `dualpose prepare` again)",
            )
        })?;
        let layout = RecordLayout {
            form: manifest.record_form,
            grid: manifest.grid,
            n_points: manifest.n_points,
        };
        let expected_record = layout.bytes();
        if manifest.record_bytes != expected_record {
            return Err(DataError::format(
                &manifest_path(dir),
                format!(
                    "record_bytes {} does not match the grid and points ({expected_record})",
                    manifest.record_bytes
                ),
            ));
        }
        let mut files = Vec::with_capacity(manifest.shards.len());
        let mut starts = vec![0];
        for shard in &manifest.shards {
            let path = dir.join(&shard.file);
            if shard.checksum.is_empty() {
                return Err(DataError::format(
                    &manifest_path(dir),
                    format!(
                        "{} has no checksum (a cache made by an older dualpose); run `dualpose prepare` again",
                        shard.file
                    ),
                ));
            }
            let file = File::open(&path).map_err(|e| DataError::io(&path, e))?;
            check_shard_header(&file, &path, shard, &manifest)?;
            starts.push(starts[starts.len() - 1] + shard.records);
            files.push(file);
        }
        let verified = (0..files.len()).map(|_| OnceLock::new()).collect();
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            files,
            verified,
            starts,
        })
    }

    /// Checks shard `k` against its checksum (once; later calls return the first outcome).
    fn verify_shard(&self, k: usize) -> Result<(), DataError> {
        let shard = &self.manifest.shards[k];
        let outcome = self.verified[k].get_or_init(|| {
            // Through the handle the records are read from; only this moves its cursor, once.
            let actual = match dualpose_io::reader_checksum(&self.files[k]) {
                Ok(actual) => actual,
                Err(e) => return Err(format!("cannot be read to verify it: {e}")),
            };
            if actual == shard.checksum {
                Ok(())
            } else {
                Err(format!(
                    "checksum {actual} differs from the manifest's {}: the shard is corrupted; run `dualpose prepare` again",
                    shard.checksum
                ))
            }
        });
        outcome
            .clone()
            .map_err(|message| DataError::format(&self.dir.join(&shard.file), message))
    }

    /// Checks every shard against its checksum; the error names the first corrupted shard.
    pub fn verify(&self) -> Result<(), DataError> {
        (0..self.files.len()).try_for_each(|k| self.verify_shard(k))
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Number of records.
    pub fn len(&self) -> usize {
        self.starts[self.starts.len() - 1]
    }

    /// Whether there is no record.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Reads the first `buffer.len()` bytes of record `index` into `buffer` (its shard verified
    /// first); past the end, an error naming the index.
    fn read_record(&self, index: usize, buffer: &mut [u8]) -> Result<(), DataError> {
        if index >= self.len() {
            return Err(DataError::format(
                &self.dir,
                format!("record {index} is past the end ({} records)", self.len()),
            ));
        }
        let shard = self.starts.partition_point(|&s| s <= index) - 1;
        self.verify_shard(shard)?;
        let offset = HEADER_BYTES + (index - self.starts[shard]) * self.manifest.record_bytes;
        read_exact_at(&self.files[shard], buffer, offset as u64)
            .map_err(|e| DataError::io(&self.dir.join(&self.manifest.shards[shard].file), e))
    }

    /// The raw bytes of record `index` (its shard verified first); past the end, an error
    /// naming the index.
    pub fn bytes(&self, index: usize) -> Result<Vec<u8>, DataError> {
        let mut buffer = vec![0; self.manifest.record_bytes];
        self.read_record(index, &mut buffer)?;
        Ok(buffer)
    }

    /// The size and form of the records.
    pub fn layout(&self) -> RecordLayout {
        RecordLayout {
            form: self.manifest.record_form,
            grid: self.manifest.grid,
            n_points: self.manifest.n_points,
        }
    }

    /// Every record in order, each read as [`Cache::get`] reads it.
    pub fn records(&self) -> impl Iterator<Item = Result<Record, DataError>> + '_ {
        (0..self.len()).map(|index| self.get(index))
    }

    /// Record `index`.
    pub fn get(&self, index: usize) -> Result<Record, DataError> {
        let layout = self.layout();
        self.bytes(index).map(|b| layout.decode(&b))
    }

    /// The class id of record `index` (without decoding the rest).
    pub fn class_of(&self, index: usize) -> Result<u8, DataError> {
        let mut class = [0u8];
        self.read_record(index, &mut class)?;
        Ok(class[0])
    }
}

/// Checks a shard's size and header against its manifest entry.
fn check_shard_header(
    file: &File,
    path: &Path,
    shard: &ShardInfo,
    manifest: &Manifest,
) -> Result<(), DataError> {
    let size = HEADER_BYTES + shard.records * manifest.record_bytes;
    let actual = file.metadata().map_err(|e| DataError::io(path, e))?.len();
    let mut header = [0u8; HEADER_BYTES];
    let read = actual >= HEADER_BYTES as u64 && read_exact_at(file, &mut header, 0).is_ok();
    if actual != size as u64 || !read || &header[..8] != MAGIC {
        return Err(DataError::format(
            path,
            format!(
                "{actual} bytes, expected a {size}-byte shard with {} records",
                shard.records
            ),
        ));
    }
    let header_count = u64::from_le_bytes(header[24..32].try_into().unwrap_or([0; 8]));
    if header_count != shard.records as u64
        || u32_at(&header, 12) as usize != manifest.grid
        || u32_at(&header, 16) as usize != manifest.n_points
        || u32_at(&header, 32) != manifest.record_form.code()
    {
        return Err(DataError::format(
            path,
            "shard header disagrees with the manifest",
        ));
    }
    Ok(())
}

/// Fills `buffer` from `file` at `offset` without moving a shared cursor, so that loader
/// threads read one file at once.
#[cfg(unix)]
fn read_exact_at(file: &File, buffer: &mut [u8], offset: u64) -> std::io::Result<()> {
    std::os::unix::fs::FileExt::read_exact_at(file, buffer, offset)
}

/// Fills `buffer` from `file` at `offset` without moving a shared cursor, so that loader
/// threads read one file at once.
#[cfg(windows)]
fn read_exact_at(file: &File, mut buffer: &mut [u8], mut offset: u64) -> std::io::Result<()> {
    while !buffer.is_empty() {
        match std::os::windows::fs::FileExt::seek_read(file, buffer, offset)? {
            0 => return Err(std::io::ErrorKind::UnexpectedEof.into()),
            n => {
                buffer = &mut buffer[n..];
                offset += n as u64;
            }
        }
    }
    Ok(())
}

/// A 64-bit FNV-1a hash, as hex, of a byte string (the cache's settings fingerprint).
pub fn fingerprint(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}
