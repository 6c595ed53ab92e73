//! The versioned dataset file: the format, its parsing and validation are
//! the engine's ([`engine::dataset`], re-exported here); reading a file is
//! here, at the edge: a regular file of bounded size (a FIFO or `/dev/zero`
//! is refused, not read).

use std::io::Read;
use std::path::Path;

pub use engine::dataset::*;

/// Reads, parses and validates a dataset file.
///
/// # Errors
/// [`DatasetError::Io`] when the file cannot be read or is not a regular file
/// of at most [`MAX_FILE_BYTES`], else as [`Dataset::from_json`].
pub fn load(path: &Path) -> Result<Dataset, DatasetError> {
    let text = read_text(path)?;
    Dataset::from_json(&text)
}

/// Reads, parses and validates a dataset file of version 1 or 2.
///
/// # Errors
/// As [`load`] for the file, else as [`AnyDataset::from_json`].
pub fn load_any(path: &Path) -> Result<AnyDataset, DatasetError> {
    let text = read_text(path)?;
    AnyDataset::from_json(&text)
}

/// Largest dataset file read, bytes (a 1,000-landmark file is about 0.5 MB).
pub const MAX_FILE_BYTES: u64 = 16 * 1024 * 1024;

/// Reads `path` as text: a regular file of at most [`MAX_FILE_BYTES`].
///
/// # Errors
/// [`DatasetError::Io`] naming the file.
pub fn read_text(path: &Path) -> Result<String, DatasetError> {
    let io = |source: std::io::Error| DatasetError::Io {
        path: path.display().to_string(),
        source,
    };
    // `metadata` does not open the file, so a FIFO without a writer cannot
    // block us here.
    let meta = std::fs::metadata(path).map_err(io)?;
    if !meta.is_file() {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a regular file (a dataset is a JSON file)",
        )));
    }
    if meta.len() > MAX_FILE_BYTES {
        return Err(io(too_large(meta.len())));
    }
    let mut text = String::new();
    std::fs::File::open(path)
        .map_err(io)?
        .take(MAX_FILE_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(io)?;
    if text.len() as u64 > MAX_FILE_BYTES {
        return Err(io(too_large(text.len() as u64)));
    }
    Ok(text)
}

fn too_large(bytes: u64) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::InvalidData,
        format!("{bytes} bytes is larger than a dataset can be ({MAX_FILE_BYTES} bytes at most)"),
    )
}
