//! Finding a dataset's files: the first file of a folder named `PREFIX*SUFFIX`, and a
//! folder's subfolders in name order.

use std::path::{Path, PathBuf};

use crate::error::{CliError, Result};

fn entries(dir: &Path) -> Result<impl Iterator<Item = PathBuf>> {
    Ok(std::fs::read_dir(dir)
        .map_err(|source| CliError::Io {
            path: dir.display().to_string(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.path())))
}

/// The first file in `dir` whose name starts with `prefix` and ends with `suffix`.
pub fn find_named(dir: &Path, prefix: &str, suffix: &str) -> Result<Option<PathBuf>> {
    Ok(entries(dir)?.find(|p| {
        p.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with(prefix) && n.ends_with(suffix))
    }))
}

/// The subfolders of `dir`, sorted by name.
pub fn subfolders(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut dirs: Vec<PathBuf> = entries(dir)?.filter(|p| p.is_dir()).collect();
    dirs.sort();
    Ok(dirs)
}
