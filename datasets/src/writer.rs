//! Writing a dataset: data files of a fixed number of episodes, each written atomically and
//! recorded in `progress.json`; the metadata, with `info.json` last, once every episode is in.

use crate::format::{CODEBASE_VERSION, DatasetSpec, ENVIRONMENT_STATE_LEN, EpisodeInfo, Frame, Recording};
use crate::stats::RunningStats;
use crate::{DatasetError, Result};
use arrow_array::{
    ArrayRef, BinaryArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray, StructArray,
};
use arrow_schema::{DataType, Field, Fields, Schema};
use parquet::arrow::ArrowWriter;
use parquet::file::properties::WriterProperties;
use scenarios::{Object, Phase};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// What `progress.json` remembers of an unfinished generation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Progress {
    spec: DatasetSpec,
    episodes: Vec<EpisodeInfo>,
    files: usize,
    stats: BTreeMap<String, RunningStats>,
}

pub(crate) fn data_file(dir: &Path, file_index: usize) -> PathBuf {
    dir.join(format!("data/chunk-000/file-{file_index:03}.parquet"))
}

pub(crate) fn episodes_file(dir: &Path) -> PathBuf {
    dir.join("meta/episodes/chunk-000/file-000.parquet")
}

/// Adds one frame to the running statistics of every feature, in the order `stats.json` is made
/// (and checked) in.
pub(crate) fn add_frame_stats(stats: &mut BTreeMap<String, RunningStats>, spec: &DatasetSpec, frame: &Frame) {
    for (c, image) in frame.images.iter().enumerate() {
        stats
            .entry(DatasetSpec::camera_key(&spec.cameras[c]))
            .or_insert_with(|| RunningStats::new(3))
            .add_pixels(&image.pixels);
    }
    let mut add = |key: &str, values: &[f32]| {
        stats
            .entry(key.to_owned())
            .or_insert_with(|| RunningStats::new(values.len()))
            .add(values.iter().map(|&v| f64::from(v)));
    };
    add("observation.tactile", &frame.tactile);
    add("observation.tactile_sums", &frame.tactile_sums);
    add("observation.state", &frame.state);
    add("observation.environment_state", &frame.environment_state);
    if let Some(a) = frame.action {
        add("action", &a);
    }
}

/// The column pandas names an unnamed DataFrame index.
pub(crate) const TASK_INDEX_COLUMN: &str = "__index_level_0__";

/// Writes `bytes` to `path` atomically ([`scenarios::write_atomically`]).
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    scenarios::write_atomically(path, bytes).map_err(DatasetError::io(path))
}

/// Hugging Face `datasets`' image struct: PNG bytes and an (unused) path.
fn image_fields() -> Fields {
    Fields::from(vec![Field::new("bytes", DataType::Binary, true), Field::new("path", DataType::Utf8, true)])
}

fn image_type() -> DataType {
    DataType::Struct(image_fields())
}

fn float_list(n: usize) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, true)), n as i32)
}

/// The Arrow schema of the data files.
pub(crate) fn data_schema(spec: &DatasetSpec) -> Schema {
    let mut fields: Vec<Field> =
        spec.cameras.iter().map(|c| Field::new(DatasetSpec::camera_key(c), image_type(), false)).collect();
    fields.push(Field::new("observation.tactile", float_list(spec.tactile_len()), false));
    fields.push(Field::new("observation.tactile_sums", float_list(2), false));
    fields.push(Field::new("observation.state", float_list(5), false));
    fields.push(Field::new("observation.environment_state", float_list(ENVIRONMENT_STATE_LEN), false));
    if spec.has_actions() {
        fields.push(Field::new("action", float_list(5), false));
    }
    fields.push(Field::new("phase_index", DataType::Int64, false));
    fields.push(Field::new("timestamp", DataType::Float32, false));
    for name in ["frame_index", "episode_index", "index", "task_index"] {
        fields.push(Field::new(name, DataType::Int64, false));
    }
    Schema::new(fields)
}

fn encode_png(image: &crate::Image) -> Vec<u8> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, image.width as u32, image.height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    // Writing into a Vec cannot fail, and the frame was checked against its header.
    if let Ok(mut writer) = encoder.write_header() {
        let _ = writer.write_image_data(&image.pixels);
    }
    bytes
}

fn to_parquet(schema: Schema, columns: Vec<ArrayRef>, path: &Path) -> Result<Vec<u8>> {
    let schema = Arc::new(schema);
    let batch =
        RecordBatch::try_new(schema.clone(), columns).map_err(|e| DatasetError::invalid(path, e.to_string()))?;
    let mut bytes = Vec::new();
    let props = WriterProperties::builder().set_compression(parquet::basic::Compression::SNAPPY).build();
    let mut writer = ArrowWriter::try_new(&mut bytes, schema, Some(props)).map_err(DatasetError::parquet(path))?;
    writer.write(&batch).map_err(DatasetError::parquet(path))?;
    writer.close().map_err(DatasetError::parquet(path))?;
    Ok(bytes)
}

fn fixed_list(values: Vec<f32>, n: usize, path: &Path) -> Result<ArrayRef> {
    let field = Arc::new(Field::new("item", DataType::Float32, true));
    let list = FixedSizeListArray::try_new(field, n as i32, Arc::new(Float32Array::from(values)), None)
        .map_err(|e| DatasetError::invalid(path, e.to_string()))?;
    Ok(Arc::new(list))
}

/// A dataset being written. Episodes must be pushed in the dataset's order: every object of the
/// spec in turn, `episodes_per_object` each.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    progress: Progress,
    pending: Vec<(Recording, u64)>,
    complete: bool,
}

impl DatasetWriter {
    /// Starts a dataset in `dir`, or resumes the unfinished one there. A finished dataset is
    /// left as it is ([`DatasetWriter::is_complete`]); one made with another spec is refused.
    pub fn open(dir: &Path, spec: DatasetSpec) -> Result<Self> {
        if spec.episodes_per_file == 0 || spec.cameras.is_empty() || spec.objects.is_empty() {
            return Err(DatasetError::SpecMismatch {
                dir: dir.to_owned(),
                message: "episodes_per_file, cameras and objects must not be empty".into(),
            });
        }
        let info = dir.join("meta/info.json");
        if info.exists() {
            let found = crate::Dataset::open(dir)?;
            if found.spec() != &spec {
                return Err(DatasetError::SpecMismatch {
                    dir: dir.to_owned(),
                    message: format!(
                        "it holds another dataset; it differs in\n  {}",
                        scenarios::differing_fields(found.spec(), &spec)
                    ),
                });
            }
            let progress = Progress { spec, episodes: Vec::new(), files: 0, stats: BTreeMap::new() };
            return Ok(Self { dir: dir.to_owned(), progress, pending: Vec::new(), complete: true });
        }
        let progress_path = dir.join("progress.json");
        let progress = match std::fs::read(&progress_path) {
            Ok(bytes) => {
                let progress: Progress = serde_json::from_slice(&bytes)
                    .map_err(|e| DatasetError::Json { path: progress_path.clone(), message: e.to_string() })?;
                if progress.spec != spec {
                    return Err(DatasetError::SpecMismatch {
                        dir: dir.to_owned(),
                        message: format!(
                            "it holds an unfinished other dataset; it differs in\n  {}",
                            scenarios::differing_fields(&progress.spec, &spec)
                        ),
                    });
                }
                progress
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                Progress { spec, episodes: Vec::new(), files: 0, stats: BTreeMap::new() }
            }
            Err(e) => return Err(DatasetError::Io { path: progress_path, source: e }),
        };
        // A data file written after the last progress record is not trusted: it is redone.
        for stray in (progress.files..).map(|i| data_file(dir, i)).take_while(|p| p.exists()) {
            std::fs::remove_file(&stray).map_err(DatasetError::io(&stray))?;
        }
        Ok(Self { dir: dir.to_owned(), progress, pending: Vec::new(), complete: false })
    }

    pub fn is_complete(&self) -> bool {
        self.complete
    }

    /// Episodes already on disk (or buffered), in the dataset's order.
    pub fn episodes_done(&self) -> usize {
        self.progress.episodes.len() + self.pending.len()
    }

    /// The last attempt index recorded for `object`, to continue from after a resume.
    pub fn last_attempt(&self, object: Object) -> Option<u64> {
        let done = self.progress.episodes.iter().map(|e| (e.object, e.attempt));
        let pending = self.pending.iter().map(|(r, a)| (r.object, *a));
        done.chain(pending).filter(|(o, _)| *o == object).map(|(_, a)| a).max()
    }

    pub fn spec(&self) -> &DatasetSpec {
        &self.progress.spec
    }

    /// Adds a successful episode, produced by attempt `attempt` of its object.
    pub fn push(&mut self, recording: Recording, attempt: u64) -> Result<()> {
        let spec = &self.progress.spec;
        let index = self.episodes_done();
        let expected = spec.objects.get(index / spec.episodes_per_object.max(1)).copied();
        if self.complete || expected != Some(recording.object) {
            return Err(DatasetError::Frame(format!(
                "episode {index} should be of {expected:?}, got {}",
                recording.object
            )));
        }
        if recording.frames.is_empty() {
            return Err(DatasetError::Frame("an episode without frames".into()));
        }
        for frame in &recording.frames {
            spec.check_frame(frame)?;
        }
        self.pending.push((recording, attempt));
        if self.pending.len() == spec.episodes_per_file {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes the buffered episodes as the next data file, then records them in `progress.json`.
    fn flush(&mut self) -> Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let spec = self.progress.spec.clone();
        let file_index = self.progress.files;
        let path = data_file(&self.dir, file_index);
        let mut from = self.progress.episodes.last().map_or(0, |e| e.from + e.length);
        let mut columns: Vec<Vec<Vec<u8>>> = vec![Vec::new(); spec.cameras.len()];
        let (mut tactile, mut sums, mut state, mut action) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut environment = Vec::new();
        let (mut phase, mut timestamp, mut frame_index, mut episode_index, mut index, mut task_index) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut stats = self.progress.stats.clone();
        let mut metas = Vec::new();
        for (recording, attempt) in std::mem::take(&mut self.pending) {
            let episode = self.progress.episodes.len() + metas.len();
            let task = spec.task_index(recording.object);
            for (f, frame) in recording.frames.iter().enumerate() {
                add_frame_stats(&mut stats, &spec, frame);
                for (c, image) in frame.images.iter().enumerate() {
                    columns[c].push(encode_png(image));
                }
                tactile.extend_from_slice(&frame.tactile);
                sums.extend_from_slice(&frame.tactile_sums);
                state.extend_from_slice(&frame.state);
                environment.extend_from_slice(&frame.environment_state);
                if let Some(a) = frame.action {
                    action.extend_from_slice(&a);
                }
                phase.push(Phase::ALL.iter().position(|p| *p == frame.phase).unwrap_or(0) as i64);
                timestamp.push(f as f32 / spec.fps as f32);
                frame_index.push(f as i64);
                episode_index.push(episode as i64);
                index.push((from + f) as i64);
                task_index.push(task as i64);
            }
            metas.push(EpisodeInfo {
                index: episode,
                object: recording.object,
                seed: recording.seed,
                attempt,
                length: recording.frames.len(),
                from,
                file_index,
                task_index: task,
                retries: recording.retries,
            });
            from += recording.frames.len();
        }
        let rows = frame_index.len();
        let mut arrays: Vec<ArrayRef> = Vec::new();
        for images in columns {
            let bytes = BinaryArray::from_vec(images.iter().map(Vec::as_slice).collect());
            let paths = StringArray::from(vec![None::<&str>; rows]);
            let image = StructArray::try_new(image_fields(), vec![Arc::new(bytes), Arc::new(paths)], None)
                .map_err(|e| DatasetError::invalid(&path, e.to_string()))?;
            arrays.push(Arc::new(image));
        }
        arrays.push(fixed_list(tactile, spec.tactile_len(), &path)?);
        arrays.push(fixed_list(sums, 2, &path)?);
        arrays.push(fixed_list(state, 5, &path)?);
        arrays.push(fixed_list(environment, ENVIRONMENT_STATE_LEN, &path)?);
        if spec.has_actions() {
            arrays.push(fixed_list(action, 5, &path)?);
        }
        arrays.push(Arc::new(Int64Array::from(phase)));
        arrays.push(Arc::new(Float32Array::from(timestamp)));
        for column in [frame_index, episode_index, index, task_index] {
            arrays.push(Arc::new(Int64Array::from(column)));
        }
        write_atomically(&path, &to_parquet(data_schema(&spec), arrays, &path)?)?;
        self.progress.episodes.extend(metas);
        self.progress.files += 1;
        self.progress.stats = stats;
        let progress_path = self.dir.join("progress.json");
        let json = serde_json::to_vec_pretty(&self.progress)
            .map_err(|e| DatasetError::Json { path: progress_path.clone(), message: e.to_string() })?;
        write_atomically(&progress_path, &json)
    }

    /// Writes the remaining episodes and the metadata, `info.json` last, and drops
    /// `progress.json`. `attempts` per object feed the yield report kept in `info.json`.
    pub fn finish(mut self, attempts: &BTreeMap<Object, u64>) -> Result<()> {
        if self.complete {
            return Ok(());
        }
        self.flush()?;
        let spec = self.progress.spec.clone();
        let episodes = &self.progress.episodes;
        let expected = spec.objects.len() * spec.episodes_per_object;
        if episodes.len() != expected {
            return Err(DatasetError::Frame(format!(
                "{} episodes written, the spec asks for {expected}",
                episodes.len()
            )));
        }
        let dir = self.dir.clone();
        // Tasks.
        let tasks = spec.tasks();
        let tasks_path = dir.join("meta/tasks.parquet");
        // LeRobot reads this table with pandas and looks tasks up by the frame's index: the task
        // strings are the DataFrame's index, which pandas marks in the `pandas` schema metadata.
        let pandas = json!({
            "index_columns": [TASK_INDEX_COLUMN],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
                {"name": null, "field_name": TASK_INDEX_COLUMN, "pandas_type": "unicode", "numpy_type": "object", "metadata": null},
            ],
            "creator": {"library": "jif-bench", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.2.0",
        });
        let schema = Schema::new(vec![
            Field::new("task_index", DataType::Int64, false),
            Field::new(TASK_INDEX_COLUMN, DataType::Utf8, false),
        ])
        .with_metadata(std::collections::HashMap::from([("pandas".to_owned(), pandas.to_string())]));
        let columns: Vec<ArrayRef> = vec![
            Arc::new(Int64Array::from((0..tasks.len() as i64).collect::<Vec<_>>())),
            Arc::new(StringArray::from(tasks.clone())),
        ];
        write_atomically(&tasks_path, &to_parquet(schema, columns, &tasks_path)?)?;
        // Episodes.
        let episodes_path = episodes_file(&dir);
        let ints = |f: &dyn Fn(&EpisodeInfo) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from(episodes.iter().map(f).collect::<Vec<_>>()))
        };
        let mut task_builder = arrow_array::builder::ListBuilder::new(arrow_array::builder::StringBuilder::new());
        for episode in episodes {
            task_builder.values().append_value(&tasks[episode.task_index]);
            task_builder.append(true);
        }
        let schema = Schema::new(vec![
            Field::new("episode_index", DataType::Int64, false),
            Field::new("tasks", DataType::List(Arc::new(Field::new("item", DataType::Utf8, true))), false),
            Field::new("length", DataType::Int64, false),
            Field::new("dataset_from_index", DataType::Int64, false),
            Field::new("dataset_to_index", DataType::Int64, false),
            Field::new("data/chunk_index", DataType::Int64, false),
            Field::new("data/file_index", DataType::Int64, false),
            Field::new("meta/episodes/chunk_index", DataType::Int64, false),
            Field::new("meta/episodes/file_index", DataType::Int64, false),
            Field::new("object", DataType::Utf8, false),
            Field::new("seed", DataType::UInt64, false),
            Field::new("attempt", DataType::Int64, false),
            Field::new("retries", DataType::Int64, false),
        ]);
        let columns: Vec<ArrayRef> = vec![
            ints(&|e| e.index as i64),
            Arc::new(task_builder.finish()),
            ints(&|e| e.length as i64),
            ints(&|e| e.from as i64),
            ints(&|e| (e.from + e.length) as i64),
            ints(&|_| 0),
            ints(&|e| e.file_index as i64),
            ints(&|_| 0),
            ints(&|_| 0),
            Arc::new(StringArray::from(episodes.iter().map(|e| e.object.name()).collect::<Vec<_>>())),
            Arc::new(arrow_array::UInt64Array::from(episodes.iter().map(|e| e.seed).collect::<Vec<_>>())),
            ints(&|e| e.attempt as i64),
            ints(&|e| i64::from(e.retries)),
        ];
        write_atomically(&episodes_path, &to_parquet(schema, columns, &episodes_path)?)?;
        // Statistics.
        let stats: BTreeMap<&String, crate::FeatureStats> =
            self.progress.stats.iter().map(|(k, s)| (k, s.finish())).collect();
        let stats_path = dir.join("meta/stats.json");
        write_atomically(
            &stats_path,
            &serde_json::to_vec_pretty(&stats)
                .map_err(|e| DatasetError::Json { path: stats_path.clone(), message: e.to_string() })?,
        )?;
        // The yield of each object: kept episodes over attempts.
        let yields: BTreeMap<&str, serde_json::Value> = spec
            .objects
            .iter()
            .map(|o| {
                let tried = attempts.get(o).copied().unwrap_or(spec.episodes_per_object as u64).max(1);
                let retried = episodes.iter().filter(|e| e.object == *o && e.retries > 0).count();
                (o.name(), json!({"kept": spec.episodes_per_object, "attempts": tried, "yield": spec.episodes_per_object as f64 / tried as f64, "retried": retried}))
            })
            .collect();
        let total_frames = episodes.last().map_or(0, |e| e.from + e.length);
        let info = json!({
            "codebase_version": CODEBASE_VERSION,
            "robot_type": if spec.has_actions() { "jif_bench_parallel_gripper" } else { "jif_bench_human_hand" },
            "total_episodes": episodes.len(),
            "total_frames": total_frames,
            "total_tasks": tasks.len(),
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": spec.fps,
            "splits": {"train": format!("0:{}", episodes.len())},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03}.parquet",
            "video_path": null,
            "features": spec.features(),
            "jif_bench": {"spec": spec, "yield": yields},
        });
        let info_path = dir.join("meta/info.json");
        write_atomically(
            &info_path,
            &serde_json::to_vec_pretty(&info)
                .map_err(|e| DatasetError::Json { path: info_path.clone(), message: e.to_string() })?,
        )?;
        let progress_path = dir.join("progress.json");
        match std::fs::remove_file(&progress_path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                Err(DatasetError::Io { path: progress_path, source: e })
            }
            _ => Ok(()),
        }
    }
}
