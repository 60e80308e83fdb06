//! Small tables of named float columns (learning curves, metrics per horizon) as Parquet, and
//! the one-batch Parquet reading and writing other small tables (LeRobot metadata) share.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, RecordBatch};
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;

use super::trajectory::DataError;

/// Writes `columns` (name, values; all the same length) to `path`.
pub fn write_columns(path: &Path, columns: &[(&str, Vec<f64>)]) -> Result<(), DataError> {
    let arrays = columns
        .iter()
        .map(|(name, v)| (*name, Arc::new(Float64Array::from(v.clone())) as ArrayRef))
        .collect();
    write_table(path, arrays, false)
}

/// Writes one record batch of named columns (all the same length) as a Parquet file.
pub(crate) fn write_table(
    path: &Path,
    columns: Vec<(&str, ArrayRef)>,
    nullable: bool,
) -> Result<(), DataError> {
    write_table_with(path, columns, nullable, Default::default())
}

/// [`write_table`] with key-value metadata on the schema (e.g. the `pandas` key that tells
/// pandas which column is the index).
pub(crate) fn write_table_with(
    path: &Path,
    columns: Vec<(&str, ArrayRef)>,
    nullable: bool,
    metadata: std::collections::HashMap<String, String>,
) -> Result<(), DataError> {
    let fields: Vec<Field> = columns
        .iter()
        .map(|(name, array)| Field::new(*name, array.data_type().clone(), nullable))
        .collect();
    let schema = Arc::new(Schema::new_with_metadata(fields, metadata));
    let arrays = columns.into_iter().map(|(_, a)| a).collect();
    let batch = RecordBatch::try_new(schema.clone(), arrays).map_err(DataError::arrow(path))?;
    let file = File::create(path).map_err(DataError::io(path))?;
    let mut writer = ArrowWriter::try_new(file, schema, None).map_err(DataError::parquet(path))?;
    writer.write(&batch).map_err(DataError::parquet(path))?;
    writer.close().map_err(DataError::parquet(path))?;
    Ok(())
}

/// Every record batch of a Parquet file.
pub(crate) fn read_batches(path: &Path) -> Result<Vec<RecordBatch>, DataError> {
    let file = File::open(path).map_err(DataError::io(path))?;
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(DataError::parquet(path))?
        .build()
        .map_err(DataError::parquet(path))?;
    reader.map(|b| b.map_err(DataError::arrow(path))).collect()
}

/// Reads every numeric column of a small table (as [`write_columns`] writes) as f64.
pub fn read_columns(path: &Path) -> Result<Vec<(String, Vec<f64>)>, DataError> {
    let mut columns: Vec<(String, Vec<f64>)> = Vec::new();
    for batch in read_batches(path)? {
        for (i, field) in batch.schema().fields().iter().enumerate() {
            let Ok(values) = arrow::compute::cast(batch.column(i), &DataType::Float64) else {
                continue;
            };
            let values = values
                .as_any()
                .downcast_ref::<Float64Array>()
                .expect("cast to Float64");
            let target = match columns.iter_mut().find(|(n, _)| n == field.name()) {
                Some((_, v)) => v,
                None => {
                    columns.push((field.name().clone(), Vec::new()));
                    &mut columns.last_mut().expect("just pushed").1
                }
            };
            target.extend(values.iter().map(|v| v.unwrap_or(f64::NAN)));
        }
    }
    Ok(columns)
}
