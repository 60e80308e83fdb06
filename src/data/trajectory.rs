//! The canonical trajectory table, written with arrow-rs + parquet and documented in
//! `schemas/trajectory.md`. Column names follow LeRobot where they mean the same thing.
//!
//! One row per observation. Rows 0..T-1 of an episode are transitions: the observation, the
//! action taken in it, and what followed (`next.reward`, `next.done`, `next.success`). Row T is
//! the terminal row (`is_terminal`): the last observation, with a zero action. LeRobot drops
//! that frame; we keep it because the reward model must see the frames where success happened.

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Int64Array,
    RecordBatch, StringArray, UInt8Array, UInt64Array,
};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Key of the dataset description in the Arrow schema metadata.
pub const META_KEY: &str = "flywheel.trajectory";
/// Rows per row group: ~2k frames (6 MB of raw 32x32 frames) keeps a streaming reader's
/// memory small and still compresses well.
pub const ROW_GROUP_ROWS: usize = 2048;

pub mod col {
    pub const EPISODE_INDEX: &str = "episode_index";
    pub const FRAME_INDEX: &str = "frame_index";
    pub const INDEX: &str = "index";
    pub const TIMESTAMP: &str = "timestamp";
    pub const TASK: &str = "task";
    pub const TASK_INDEX: &str = "task_index";
    pub const IMAGE: &str = "observation.image";
    pub const STATE: &str = "observation.state";
    pub const ACTION: &str = "action";
    pub const REWARD: &str = "next.reward";
    pub const DONE: &str = "next.done";
    pub const SUCCESS: &str = "next.success";
    pub const TERMINAL: &str = "is_terminal";
    pub const POLICY: &str = "policy";
    pub const EPISODE_SEED: &str = "episode_seed";
}

/// How frames are stored in `observation.image`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ImageEncoding {
    /// `FixedSizeList<UInt8>[H*W*3]`, row-major RGB: no decode cost, zero-copy into tensors.
    Raw,
    /// `Binary` PNG bytes: smaller on disk, costs an encode and a decode.
    Png,
}

/// The table's file name inside a dataset directory.
pub const TRAJECTORIES: &str = "trajectories.parquet";

/// What a dataset holds; stored as JSON in the schema metadata under [`META_KEY`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    pub version: u32,
    pub image_height: u32,
    pub image_width: u32,
    pub image_encoding: ImageEncoding,
    pub fps: f32,
    pub state_names: Vec<String>,
    pub action_names: Vec<String>,
    #[serde(default)]
    pub action_low: Vec<f32>,
    #[serde(default)]
    pub action_high: Vec<f32>,
    /// Task names by `task_index`.
    pub tasks: Vec<String>,
}

impl DatasetMeta {
    pub fn image_len(&self) -> usize {
        (self.image_height * self.image_width * 3) as usize
    }
}

/// One row.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Packed RGB.
    pub image: Vec<u8>,
    pub state: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: f32,
    pub done: bool,
    pub success: bool,
    pub terminal: bool,
}

impl Frame {
    /// The first field that holds NaN or infinity where a number is needed: `action` or
    /// `reward`. (`state` may hold NaN: imagined frames have no state.)
    pub fn non_finite(&self) -> Option<&'static str> {
        if self.action.iter().any(|v| !v.is_finite()) {
            Some("action")
        } else if !self.reward.is_finite() {
            Some("reward")
        } else {
            None
        }
    }
}

/// An episode: consecutive rows with one `episode_index`.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    pub index: i64,
    pub task: String,
    pub policy: String,
    pub seed: u64,
    pub fps: f32,
    /// Whether any transition reached success.
    pub success: bool,
    pub frames: Vec<Frame>,
}

impl Episode {
    /// Transitions only (without the terminal row).
    pub fn transitions(&self) -> impl Iterator<Item = &Frame> {
        self.frames.iter().filter(|f| !f.terminal)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("{}: {source}", path.display())]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow::error::ArrowError,
    },
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
}

impl DataError {
    /// For `map_err`: an I/O error at `path`.
    pub fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
        move |source| DataError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// For `map_err`: a Parquet error in `path`.
    pub fn parquet(path: &Path) -> impl FnOnce(parquet::errors::ParquetError) -> DataError + '_ {
        move |source| DataError::Parquet {
            path: path.to_path_buf(),
            source,
        }
    }

    /// For `map_err`: an Arrow error in `path`.
    pub fn arrow(path: &Path) -> impl FnOnce(arrow::error::ArrowError) -> DataError + '_ {
        move |source| DataError::Arrow {
            path: path.to_path_buf(),
            source,
        }
    }
}

fn invalid(path: &Path, message: impl Into<String>) -> DataError {
    DataError::Invalid {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn list_field(item: DataType) -> Arc<Field> {
    Arc::new(Field::new("item", item, false))
}

/// The Arrow schema of a dataset.
pub fn schema(meta: &DatasetMeta) -> SchemaRef {
    let fixed = |item: DataType, n: usize| DataType::FixedSizeList(list_field(item), n as i32);
    let image = match meta.image_encoding {
        ImageEncoding::Raw => fixed(DataType::UInt8, meta.image_len()),
        ImageEncoding::Png => DataType::Binary,
    };
    let fields = vec![
        Field::new(col::EPISODE_INDEX, DataType::Int64, false),
        Field::new(col::FRAME_INDEX, DataType::Int64, false),
        Field::new(col::INDEX, DataType::Int64, false),
        Field::new(col::TIMESTAMP, DataType::Float32, false),
        Field::new(col::TASK, DataType::Utf8, false),
        Field::new(col::TASK_INDEX, DataType::Int64, false),
        Field::new(col::IMAGE, image, false),
        Field::new(
            col::STATE,
            fixed(DataType::Float32, meta.state_names.len()),
            false,
        ),
        Field::new(
            col::ACTION,
            fixed(DataType::Float32, meta.action_names.len()),
            false,
        ),
        Field::new(col::REWARD, DataType::Float32, false),
        Field::new(col::DONE, DataType::Boolean, false),
        Field::new(col::SUCCESS, DataType::Boolean, false),
        Field::new(col::TERMINAL, DataType::Boolean, false),
        Field::new(col::POLICY, DataType::Utf8, false),
        Field::new(col::EPISODE_SEED, DataType::UInt64, false),
    ];
    let metadata = HashMap::from([(
        META_KEY.to_owned(),
        serde_json::to_string(meta).unwrap_or_default(),
    )]);
    Arc::new(Schema::new_with_metadata(fields, metadata))
}

/// The parquet file of a dataset given as a file or a dataset directory.
pub fn table_path(path: &Path) -> std::path::PathBuf {
    if path.is_dir() {
        path.join(TRAJECTORIES)
    } else {
        path.to_path_buf()
    }
}

/// Why a frame could not be written or read as PNG.
#[derive(Debug, thiserror::Error)]
pub enum PngError {
    #[error(transparent)]
    Encode(#[from] png::EncodingError),
    #[error(transparent)]
    Decode(#[from] png::DecodingError),
    #[error("unsupported PNG colour type {0:?}")]
    Colour(png::ColorType),
}

pub fn encode_png(image: &[u8], width: u32, height: u32) -> Result<Vec<u8>, PngError> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(image)?;
    writer.finish()?;
    Ok(out)
}

pub fn decode_png(bytes: &[u8]) -> Result<(Vec<u8>, u32, u32), PngError> {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info()?;
    let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let info = reader.next_frame(&mut buf)?;
    buf.truncate(info.buffer_size());
    let rgb = match info.color_type {
        png::ColorType::Rgb => buf,
        png::ColorType::Rgba => buf
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        png::ColorType::Grayscale => buf.iter().flat_map(|&g| [g, g, g]).collect(),
        other => return Err(PngError::Colour(other)),
    };
    Ok((rgb, info.width, info.height))
}

/// Streams episodes into a Parquet file, batching rows into row groups. The file is written
/// to `<path>.partial` and renamed into place by [`TrajectoryWriter::finish`].
pub struct TrajectoryWriter {
    path: PathBuf,
    partial: PathBuf,
    meta: DatasetMeta,
    schema: SchemaRef,
    writer: ArrowWriter<File>,
    pending: Vec<Episode>,
    pending_rows: usize,
    next_index: i64,
    rows: u64,
}

impl TrajectoryWriter {
    pub fn create(path: &Path, meta: DatasetMeta) -> Result<TrajectoryWriter, DataError> {
        let partial = path.with_extension("parquet.partial");
        let file = File::create(&partial).map_err(|source| DataError::Io {
            path: partial.clone(),
            source,
        })?;
        let schema = schema(&meta);
        // Frames are incompressible by dictionaries and their per-byte statistics are useless;
        // both cost more than the rest of the write together.
        let image_leaf = match meta.image_encoding {
            ImageEncoding::Raw => {
                ColumnPath::from(vec![col::IMAGE.to_owned(), "list".into(), "item".into()])
            }
            ImageEncoding::Png => ColumnPath::from(col::IMAGE),
        };
        let props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).unwrap_or_default()))
            .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
            .set_column_dictionary_enabled(image_leaf.clone(), false)
            .set_column_statistics_enabled(image_leaf, EnabledStatistics::None)
            .build();
        let writer =
            ArrowWriter::try_new(file, Arc::clone(&schema), Some(props)).map_err(|source| {
                DataError::Parquet {
                    path: partial.clone(),
                    source,
                }
            })?;
        Ok(TrajectoryWriter {
            path: path.to_path_buf(),
            partial,
            meta,
            schema,
            writer,
            pending: Vec::new(),
            pending_rows: 0,
            next_index: 0,
            rows: 0,
        })
    }

    pub fn write(&mut self, episode: Episode) -> Result<(), DataError> {
        self.validate(&episode)?;
        self.pending_rows += episode.frames.len();
        self.pending.push(episode);
        if self.pending_rows >= ROW_GROUP_ROWS {
            self.flush()?;
        }
        Ok(())
    }

    fn validate(&self, e: &Episode) -> Result<(), DataError> {
        let m = &self.meta;
        for (i, f) in e.frames.iter().enumerate() {
            let bad = |what: &str, got: usize, want: usize| {
                invalid(
                    &self.path,
                    format!(
                        "episode {} frame {i}: {what} has {got} values, the dataset {want}",
                        e.index
                    ),
                )
            };
            if f.image.len() != m.image_len() {
                return Err(bad("image", f.image.len(), m.image_len()));
            }
            if f.state.len() != m.state_names.len() {
                return Err(bad("state", f.state.len(), m.state_names.len()));
            }
            if f.action.len() != m.action_names.len() {
                return Err(bad("action", f.action.len(), m.action_names.len()));
            }
            if let Some(field) = f.non_finite() {
                return Err(invalid(
                    &self.path,
                    format!(
                        "episode {} frame {i}: `{field}` holds a non-finite value",
                        e.index
                    ),
                ));
            }
        }
        if !m.tasks.contains(&e.task) {
            return Err(invalid(
                &self.path,
                format!(
                    "episode {}: task `{}` is not in the dataset's tasks",
                    e.index, e.task
                ),
            ));
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), DataError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let episodes = std::mem::take(&mut self.pending);
        self.pending_rows = 0;
        let batch = self.batch(&episodes)?;
        self.rows += batch.num_rows() as u64;
        self.writer
            .write(&batch)
            .map_err(|source| DataError::Parquet {
                path: self.partial.clone(),
                source,
            })
    }

    fn batch(&mut self, episodes: &[Episode]) -> Result<RecordBatch, DataError> {
        let m = &self.meta;
        let rows: usize = episodes.iter().map(|e| e.frames.len()).sum();
        let mut episode_index = Vec::with_capacity(rows);
        let mut frame_index = Vec::with_capacity(rows);
        let mut index = Vec::with_capacity(rows);
        let mut timestamp = Vec::with_capacity(rows);
        let mut task = Vec::with_capacity(rows);
        let mut task_index = Vec::with_capacity(rows);
        let mut images_raw: Vec<u8> = Vec::new();
        let mut images_png: Vec<Vec<u8>> = Vec::new();
        let mut state = Vec::with_capacity(rows * m.state_names.len());
        let mut action = Vec::with_capacity(rows * m.action_names.len());
        let (mut reward, mut done, mut success, mut terminal) = (vec![], vec![], vec![], vec![]);
        let (mut policy, mut seed) = (vec![], vec![]);
        for e in episodes {
            let t_index = m.tasks.iter().position(|t| *t == e.task).unwrap_or(0) as i64;
            for (i, f) in e.frames.iter().enumerate() {
                episode_index.push(e.index);
                frame_index.push(i as i64);
                index.push(self.next_index);
                self.next_index += 1;
                timestamp.push(i as f32 / e.fps.max(1e-6));
                task.push(e.task.as_str());
                task_index.push(t_index);
                match m.image_encoding {
                    ImageEncoding::Raw => images_raw.extend_from_slice(&f.image),
                    ImageEncoding::Png => images_png.push(
                        encode_png(&f.image, m.image_width, m.image_height)
                            .map_err(|e| invalid(&self.path, e.to_string()))?,
                    ),
                }
                state.extend_from_slice(&f.state);
                action.extend_from_slice(&f.action);
                reward.push(f.reward);
                done.push(f.done);
                success.push(f.success);
                terminal.push(f.terminal);
                policy.push(e.policy.as_str());
                seed.push(e.seed);
            }
        }
        // With the length given, zero-width lists (a dataset without state) work too.
        let rows = terminal.len();
        let fixed = |item: DataType, n: usize, values: ArrayRef| -> Result<ArrayRef, DataError> {
            FixedSizeListArray::try_new_with_length(list_field(item), n as i32, values, None, rows)
                .map(|a| Arc::new(a) as ArrayRef)
                .map_err(|source| DataError::Arrow {
                    path: self.path.clone(),
                    source,
                })
        };
        let image: ArrayRef = match m.image_encoding {
            ImageEncoding::Raw => fixed(
                DataType::UInt8,
                m.image_len(),
                Arc::new(UInt8Array::from(images_raw)),
            )?,
            ImageEncoding::Png => Arc::new(BinaryArray::from_iter_values(images_png.iter())),
        };
        let columns: Vec<ArrayRef> = vec![
            Arc::new(Int64Array::from(episode_index)),
            Arc::new(Int64Array::from(frame_index)),
            Arc::new(Int64Array::from(index)),
            Arc::new(Float32Array::from(timestamp)),
            Arc::new(StringArray::from(task)),
            Arc::new(Int64Array::from(task_index)),
            image,
            fixed(
                DataType::Float32,
                m.state_names.len(),
                Arc::new(Float32Array::from(state)),
            )?,
            fixed(
                DataType::Float32,
                m.action_names.len(),
                Arc::new(Float32Array::from(action)),
            )?,
            Arc::new(Float32Array::from(reward)),
            Arc::new(BooleanArray::from(done)),
            Arc::new(BooleanArray::from(success)),
            Arc::new(BooleanArray::from(terminal)),
            Arc::new(StringArray::from(policy)),
            Arc::new(UInt64Array::from(seed)),
        ];
        RecordBatch::try_new(Arc::clone(&self.schema), columns).map_err(|source| DataError::Arrow {
            path: self.path.clone(),
            source,
        })
    }

    /// Writes what is buffered, closes the file and moves it into place. Returns the row count.
    pub fn finish(mut self) -> Result<u64, DataError> {
        self.flush()?;
        self.writer.close().map_err(|source| DataError::Parquet {
            path: self.partial.clone(),
            source,
        })?;
        std::fs::rename(&self.partial, &self.path).map_err(|source| DataError::Io {
            path: self.path.clone(),
            source,
        })?;
        Ok(self.rows)
    }
}

/// Streams episodes out of a trajectory file, one record batch at a time.
pub struct TrajectoryReader {
    path: PathBuf,
    meta: DatasetMeta,
    batches: ParquetRecordBatchReader,
    /// Rows of an episode that may continue in the next batch.
    carry: Option<Episode>,
    /// Episodes completed by the last batch, not yet handed out.
    ready: std::collections::VecDeque<Episode>,
    done: bool,
    /// Rows read before the current batch (for errors that name a row).
    rows_before: usize,
    /// Episode indices already completed: an index that comes back is an error.
    seen: std::collections::HashSet<i64>,
}

impl TrajectoryReader {
    pub fn open(path: &Path) -> Result<TrajectoryReader, DataError> {
        let file = File::open(path).map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|source| {
            DataError::Parquet {
                path: path.to_path_buf(),
                source,
            }
        })?;
        let meta_json = builder
            .schema()
            .metadata()
            .get(META_KEY)
            .cloned()
            .ok_or_else(|| {
                invalid(
                    path,
                    format!("not a flywheel trajectory table (no `{META_KEY}` schema metadata)"),
                )
            })?;
        let meta: DatasetMeta = serde_json::from_str(&meta_json)
            .map_err(|e| invalid(path, format!("bad `{META_KEY}` metadata: {e}")))?;
        let batches =
            builder
                .with_batch_size(1024)
                .build()
                .map_err(|source| DataError::Parquet {
                    path: path.to_path_buf(),
                    source,
                })?;
        Ok(TrajectoryReader {
            path: path.to_path_buf(),
            meta,
            batches,
            carry: None,
            ready: Default::default(),
            done: false,
            rows_before: 0,
            seen: Default::default(),
        })
    }

    pub fn meta(&self) -> &DatasetMeta {
        &self.meta
    }

    /// The behaviour policy of every episode, in file order, read from the `episode_index`
    /// and `policy` columns alone (no frame is decoded).
    pub fn episode_policies(path: &Path) -> Result<Vec<String>, DataError> {
        let file = File::open(path).map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let parquet = |source| DataError::Parquet {
            path: path.to_path_buf(),
            source,
        };
        let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(parquet)?;
        if !builder.schema().metadata().contains_key(META_KEY) {
            return Err(invalid(
                path,
                format!("not a flywheel trajectory table (no `{META_KEY}` schema metadata)"),
            ));
        }
        let columns: Vec<usize> = [col::EPISODE_INDEX, col::POLICY]
            .iter()
            .map(|name| {
                builder
                    .schema()
                    .index_of(name)
                    .map_err(|_| invalid(path, format!("column `{name}` is missing")))
            })
            .collect::<Result<_, _>>()?;
        let mask = parquet::arrow::ProjectionMask::roots(builder.parquet_schema(), columns);
        let reader = builder.with_projection(mask).build().map_err(parquet)?;
        let mut out: Vec<String> = Vec::new();
        let mut last: Option<i64> = None;
        for batch in reader {
            let batch = batch.map_err(|source| DataError::Arrow {
                path: path.to_path_buf(),
                source,
            })?;
            let typed = |name: &str| {
                invalid(
                    path,
                    format!("column `{name}` is missing or has the wrong type"),
                )
            };
            let index = batch
                .column_by_name(col::EPISODE_INDEX)
                .and_then(|c| c.as_any().downcast_ref::<Int64Array>())
                .ok_or_else(|| typed(col::EPISODE_INDEX))?;
            let policy = batch
                .column_by_name(col::POLICY)
                .and_then(|c| c.as_any().downcast_ref::<StringArray>())
                .ok_or_else(|| typed(col::POLICY))?;
            for row in 0..batch.num_rows() {
                if last != Some(index.value(row)) {
                    last = Some(index.value(row));
                    out.push(policy.value(row).to_owned());
                }
            }
        }
        Ok(out)
    }

    /// Every episode, in file order.
    pub fn read_all(path: &Path) -> Result<(DatasetMeta, Vec<Episode>), DataError> {
        let reader = TrajectoryReader::open(path)?;
        let meta = reader.meta.clone();
        let episodes = reader.collect::<Result<Vec<_>, _>>()?;
        Ok((meta, episodes))
    }

    fn column<'a, T: 'static>(
        &self,
        batch: &'a RecordBatch,
        name: &str,
    ) -> Result<&'a T, DataError> {
        batch
            .column_by_name(name)
            .and_then(|c| c.as_any().downcast_ref::<T>())
            .ok_or_else(|| {
                invalid(
                    &self.path,
                    format!("column `{name}` is missing or has the wrong type"),
                )
            })
    }

    fn fixed_f32(&self, batch: &RecordBatch, name: &str) -> Result<(Vec<f32>, usize), DataError> {
        let list: &FixedSizeListArray = self.column(batch, name)?;
        let values = list
            .values()
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or_else(|| {
                invalid(
                    &self.path,
                    format!("column `{name}` does not hold float32 values"),
                )
            })?;
        Ok((values.values().to_vec(), list.value_length() as usize))
    }

    /// Appends a batch's rows to episodes; returns the episodes completed by it.
    fn absorb(&mut self, batch: &RecordBatch) -> Result<Vec<Episode>, DataError> {
        let ep: &Int64Array = self.column(batch, col::EPISODE_INDEX)?;
        let frame_index: &Int64Array = self.column(batch, col::FRAME_INDEX)?;
        let task: &StringArray = self.column(batch, col::TASK)?;
        let policy: &StringArray = self.column(batch, col::POLICY)?;
        let seed: &UInt64Array = self.column(batch, col::EPISODE_SEED)?;
        let reward: &Float32Array = self.column(batch, col::REWARD)?;
        let done: &BooleanArray = self.column(batch, col::DONE)?;
        let success: &BooleanArray = self.column(batch, col::SUCCESS)?;
        let terminal: &BooleanArray = self.column(batch, col::TERMINAL)?;
        let (state, sd) = self.fixed_f32(batch, col::STATE)?;
        let (action, ad) = self.fixed_f32(batch, col::ACTION)?;
        let image_col = batch
            .column_by_name(col::IMAGE)
            .ok_or_else(|| invalid(&self.path, format!("column `{}` is missing", col::IMAGE)))?;
        let images = ImageColumn {
            raw: image_col
                .as_any()
                .downcast_ref::<FixedSizeListArray>()
                .and_then(|l| l.values().as_any().downcast_ref::<UInt8Array>()),
            png: image_col.as_any().downcast_ref::<BinaryArray>(),
            meta: &self.meta,
        };
        let mut finished = Vec::new();
        for row in 0..batch.num_rows() {
            let index = ep.value(row);
            if self.carry.as_ref().is_some_and(|e| e.index != index)
                && let Some(e) = self.carry.take()
            {
                self.seen.insert(e.index);
                finished.push(e);
            }
            let file_row = self.rows_before + row;
            if self.seen.contains(&index) {
                return Err(invalid(
                    &self.path,
                    format!(
                        "row {file_row}: episode {index} continues after another episode; \
                         an episode's rows must be contiguous"
                    ),
                ));
            }
            let episode = self.carry.get_or_insert_with(|| Episode {
                index,
                task: task.value(row).to_owned(),
                policy: policy.value(row).to_owned(),
                seed: seed.value(row),
                fps: self.meta.fps,
                success: false,
                frames: Vec::new(),
            });
            let image = images
                .frame(row, index, episode.frames.len())
                .map_err(|m| invalid(&self.path, m))?;
            let expected = episode.frames.len();
            if frame_index.value(row) != expected as i64 {
                return Err(invalid(
                    &self.path,
                    format!(
                        "row {file_row}: episode {index} has `{}` {} where {expected} comes next \
                         (rows must be in time order)",
                        col::FRAME_INDEX,
                        frame_index.value(row)
                    ),
                ));
            }
            let frame = Frame {
                image,
                state: state[row * sd..(row + 1) * sd].to_vec(),
                action: action[row * ad..(row + 1) * ad].to_vec(),
                reward: reward.value(row),
                done: done.value(row),
                success: success.value(row),
                terminal: terminal.value(row),
            };
            if let Some(field) = frame.non_finite() {
                return Err(invalid(
                    &self.path,
                    format!(
                        "row {file_row}: episode {index} frame {expected}: `{field}` holds a \
                         non-finite value"
                    ),
                ));
            }
            episode.success |= frame.success && !frame.terminal;
            episode.frames.push(frame);
        }
        self.rows_before += batch.num_rows();
        Ok(finished)
    }
}

/// A trajectory table's image column, raw or PNG.
struct ImageColumn<'a> {
    raw: Option<&'a UInt8Array>,
    png: Option<&'a BinaryArray>,
    meta: &'a DatasetMeta,
}

impl ImageColumn<'_> {
    /// Row `row`'s frame (frame `frame` of episode `index`, for the message) as packed RGB.
    fn frame(&self, row: usize, index: i64, frame: usize) -> Result<Vec<u8>, String> {
        let n = self.meta.image_len();
        match (self.raw, self.png) {
            (Some(values), _) => Ok(values.values()[row * n..(row + 1) * n].to_vec()),
            (None, Some(bin)) => {
                let (rgb, _, _) = decode_png(bin.value(row))
                    .map_err(|m| format!("episode {index}: frame {frame}: bad PNG: {m}"))?;
                if rgb.len() != n {
                    return Err(format!(
                        "episode {index}: a PNG frame is not {}x{}",
                        self.meta.image_width, self.meta.image_height
                    ));
                }
                Ok(rgb)
            }
            _ => Err(format!("column `{}` is neither raw nor PNG", col::IMAGE)),
        }
    }
}

impl Iterator for TrajectoryReader {
    type Item = Result<Episode, DataError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(e) = self.ready.pop_front() {
                return Some(Ok(e));
            }
            if self.done {
                return self.carry.take().map(Ok);
            }
            match self.batches.next() {
                None => self.done = true,
                Some(Err(source)) => {
                    self.done = true;
                    return Some(Err(DataError::Arrow {
                        path: self.path.clone(),
                        source,
                    }));
                }
                Some(Ok(batch)) => match self.absorb(&batch) {
                    Ok(finished) => self.ready.extend(finished),
                    Err(e) => {
                        self.done = true;
                        return Some(Err(e));
                    }
                },
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::episode_from_steps;
    use crate::data::dataset::tests::{one_pixel_meta, step};

    fn episode(index: i64, actions: &[f32]) -> Episode {
        episode_from_steps(
            index,
            "t",
            "p",
            10.0,
            actions.iter().map(|&a| step(a, false)).collect(),
        )
    }

    fn table(dir: &Path, episodes: &[Episode]) -> PathBuf {
        let meta = one_pixel_meta(episodes);
        let path = dir.join("t.parquet");
        let mut writer = TrajectoryWriter::create(&path, meta).unwrap();
        for e in episodes {
            writer.write(e.clone()).unwrap();
        }
        writer.finish().unwrap();
        path
    }

    /// Rewrites a table with its rows in the order `rows` (same schema and metadata).
    fn reorder(path: &Path, rows: &[u32]) {
        let builder = ParquetRecordBatchReaderBuilder::try_new(File::open(path).unwrap()).unwrap();
        let schema = builder.schema().clone();
        let batches: Vec<RecordBatch> = builder.build().unwrap().map(Result::unwrap).collect();
        let all = arrow::compute::concat_batches(&schema, &batches).unwrap();
        let indices = arrow::array::UInt32Array::from(rows.to_vec());
        let columns = all
            .columns()
            .iter()
            .map(|c| arrow::compute::take(c, &indices, None).unwrap())
            .collect();
        let out = RecordBatch::try_new(schema.clone(), columns).unwrap();
        let mut writer = ArrowWriter::try_new(File::create(path).unwrap(), schema, None).unwrap();
        writer.write(&out).unwrap();
        writer.close().unwrap();
    }

    fn read_error(path: &Path) -> String {
        match TrajectoryReader::read_all(path) {
            Ok(_) => panic!("{} was read", path.display()),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn rows_out_of_time_order_are_refused_with_their_row() {
        let dir = tempfile::tempdir().unwrap();
        let path = table(dir.path(), &[episode(0, &[0.1, 0.2, 0.3])]);
        assert_eq!(
            TrajectoryReader::read_all(&path).unwrap().1[0].frames.len(),
            3
        );
        reorder(&path, &[2, 1, 0]);
        let e = read_error(&path);
        assert!(e.contains("row 0") && e.contains("time order"), "{e}");
    }

    #[test]
    fn an_episode_split_by_another_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = table(
            dir.path(),
            &[episode(0, &[0.1, 0.2]), episode(1, &[0.3, 0.4])],
        );
        reorder(&path, &[0, 2, 3, 1]);
        let e = read_error(&path);
        assert!(e.contains("row 3") && e.contains("contiguous"), "{e}");
    }

    #[test]
    fn episode_policies_come_from_two_columns() {
        let dir = tempfile::tempdir().unwrap();
        let mut b = episode(1, &[0.3, 0.4]);
        b.policy = "other".into();
        let path = table(dir.path(), &[episode(0, &[0.1, 0.2]), b]);
        assert_eq!(
            TrajectoryReader::episode_policies(&path).unwrap(),
            vec!["p".to_owned(), "other".to_owned()]
        );
    }

    #[test]
    fn non_finite_actions_are_never_written() {
        let dir = tempfile::tempdir().unwrap();
        let meta = one_pixel_meta(&[episode(0, &[0.0, 0.0])]);
        let mut writer = TrajectoryWriter::create(&dir.path().join("t.parquet"), meta).unwrap();
        let e = writer
            .write(episode(0, &[0.0, f32::NAN, 0.0]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("frame 1") && e.contains("`action`"), "{e}");
    }
}
