//! Typed access to the columns of an Arrow record batch (feather and parquet readers), with
//! errors that name the file and the column.

use std::path::Path;

use arrow_array::{Array, RecordBatch};

use crate::error::{CliError, Result};

/// The column `name` of `batch` as the array type `T`.
pub(crate) fn column<'a, T: 'static>(
    batch: &'a RecordBatch,
    name: &str,
    path: &Path,
) -> Result<&'a T> {
    batch
        .column_by_name(name)
        .ok_or_else(|| CliError::BadFile {
            path: path.display().to_string(),
            reason: format!("no column '{name}'"),
        })?
        .as_any()
        .downcast_ref::<T>()
        .ok_or_else(|| CliError::BadFile {
            path: path.display().to_string(),
            reason: format!(
                "column '{name}' has type {:?}",
                batch.column_by_name(name).map(|c| c.data_type().clone())
            ),
        })
}
