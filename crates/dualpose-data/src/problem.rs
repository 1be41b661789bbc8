//! What can be wrong with a frame or a file of a dataset: the kinds `dualpose check-data`
//! reports, which a cache's manifest also records for the frames it left out. Below both the
//! check and the cache, which share it.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// What is wrong with a frame or a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProblemKind {
    /// A list names a frame none of whose files exist.
    MissingEntry,
    /// A frame lacks one of its files.
    MissingFile,
    /// A file that cannot be read or decoded (not the format, a bad checksum, wrong sample type).
    Unreadable,
    /// A file that ends early.
    Truncated,
    /// A frame's images differ in size (or differ from its detections' masks).
    SizeMismatch,
    /// A meta file, annotation or detection file that reads but does not parse.
    MalformedMeta,
    /// An annotation names a model whose file is missing or unreadable.
    MissingModel,
}

impl ProblemKind {
    /// Every kind, in report order.
    pub const ALL: [ProblemKind; 7] = [
        Self::MissingEntry,
        Self::MissingFile,
        Self::Unreadable,
        Self::Truncated,
        Self::SizeMismatch,
        Self::MalformedMeta,
        Self::MissingModel,
    ];

    /// The kind as the reports and the manifest write it (`missing_entry`).
    pub fn name(self) -> &'static str {
        match self {
            Self::MissingEntry => "missing_entry",
            Self::MissingFile => "missing_file",
            Self::Unreadable => "unreadable",
            Self::Truncated => "truncated",
            Self::SizeMismatch => "size_mismatch",
            Self::MalformedMeta => "malformed_meta",
            Self::MissingModel => "missing_model",
        }
    }
}

impl std::fmt::Display for ProblemKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One problem: its kind, the frame (as its list names it) and the file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Problem {
    /// What is wrong.
    pub kind: ProblemKind,
    /// The list entry of the frame (empty for a problem of the split itself).
    pub frame: String,
    /// The file.
    pub path: PathBuf,
    /// What was found.
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.message)
    }
}
