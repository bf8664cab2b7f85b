//! Reading a dataset, validated on open: `info.json` against the spec, every data file's schema
//! against the features, row counts against the episode metadata, statistics finite.

use crate::format::{CODEBASE_VERSION, DatasetSpec, EpisodeInfo, Frame, Image};
use crate::stats::FeatureStats;
use crate::writer::{data_file, data_schema, episodes_file};
use crate::{DatasetError, Result};
use arrow_array::{
    Array, BinaryArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray, StructArray,
    UInt64Array,
};
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use scenarios::{Object, Phase};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// An opened, validated dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    dir: PathBuf,
    spec: DatasetSpec,
    info: serde_json::Value,
    episodes: Vec<EpisodeInfo>,
    stats: BTreeMap<String, FeatureStats>,
}

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let bytes = std::fs::read(path).map_err(DatasetError::io(path))?;
    serde_json::from_slice(&bytes).map_err(|e| DatasetError::Json { path: path.to_owned(), message: e.to_string() })
}

pub(crate) fn read_batches(
    path: &Path,
    columns: Option<&[&str]>,
) -> Result<(arrow_schema::SchemaRef, Vec<RecordBatch>)> {
    let file = std::fs::File::open(path).map_err(DatasetError::io(path))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(DatasetError::parquet(path))?;
    let schema = builder.schema().clone();
    let builder = match columns {
        Some(names) => {
            let mask = ProjectionMask::columns(builder.parquet_schema(), names.iter().copied());
            builder.with_projection(mask)
        }
        None => builder,
    };
    let reader = builder.build().map_err(DatasetError::parquet(path))?;
    let batches = reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| DatasetError::Parquet { path: path.to_owned(), message: e.to_string() })?;
    Ok((schema, batches))
}

pub(crate) fn column<'a, T: 'static>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a T> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| DatasetError::invalid(path, format!("column `{name}` is missing or of the wrong type")))
}

fn ints(batches: &[RecordBatch], name: &str, path: &Path) -> Result<Vec<i64>> {
    let mut out = Vec::new();
    for batch in batches {
        out.extend(column::<Int64Array>(batch, name, path)?.values().iter().copied());
    }
    Ok(out)
}

impl Dataset {
    /// Opens and validates the dataset in `dir`.
    pub fn open(dir: &Path) -> Result<Self> {
        let info_path = dir.join("meta/info.json");
        if !info_path.exists() {
            return Err(if dir.join("progress.json").exists() {
                DatasetError::Incomplete { dir: dir.to_owned() }
            } else {
                DatasetError::NotADataset { dir: dir.to_owned() }
            });
        }
        let info = read_json(&info_path)?;
        if info["codebase_version"] != CODEBASE_VERSION {
            return Err(DatasetError::invalid(
                &info_path,
                format!("codebase_version {} is not {CODEBASE_VERSION}", info["codebase_version"]),
            ));
        }
        let spec: DatasetSpec = serde_json::from_value(info["jif_bench"]["spec"].clone())
            .map_err(|e| DatasetError::invalid(&info_path, format!("no readable jif_bench.spec: {e}")))?;
        if info["features"] != spec.features() {
            return Err(DatasetError::invalid(&info_path, "its features do not match its spec"));
        }

        let episodes_path = episodes_file(dir);
        let (_, batches) = read_batches(&episodes_path, None)?;
        let mut episodes = Vec::new();
        for batch in &batches {
            let objects = column::<StringArray>(batch, "object", &episodes_path)?;
            let seeds = column::<UInt64Array>(batch, "seed", &episodes_path)?;
            let get = |name| column::<Int64Array>(batch, name, &episodes_path);
            let (index, length, from, to, file, attempt) = (
                get("episode_index")?,
                get("length")?,
                get("dataset_from_index")?,
                get("dataset_to_index")?,
                get("data/file_index")?,
                get("attempt")?,
            );
            // Datasets written before retried grasps were counted have no such column.
            let retries = batch.column_by_name("retries").map(|_| get("retries")).transpose()?;
            for row in 0..batch.num_rows() {
                let object: Object =
                    objects.value(row).parse().map_err(|e| DatasetError::invalid(&episodes_path, format!("{e}")))?;
                if to.value(row) - from.value(row) != length.value(row) {
                    return Err(DatasetError::invalid(
                        &episodes_path,
                        format!("episode {} has inconsistent bounds", index.value(row)),
                    ));
                }
                let task_index = spec.task_index(object);
                episodes.push(EpisodeInfo {
                    index: index.value(row) as usize,
                    object,
                    seed: seeds.value(row),
                    attempt: attempt.value(row) as u64,
                    length: length.value(row) as usize,
                    from: from.value(row) as usize,
                    file_index: file.value(row) as usize,
                    task_index,
                    retries: retries.map_or(0, |r| r.value(row).clamp(0, i64::from(u32::MAX)) as u32),
                });
            }
        }
        let total = info["total_episodes"].as_u64().unwrap_or(u64::MAX) as usize;
        if episodes.len() != total || episodes.len() != spec.objects.len() * spec.episodes_per_object {
            return Err(DatasetError::invalid(
                &episodes_path,
                format!("{} episodes, info.json says {total}", episodes.len()),
            ));
        }
        let mut next = 0;
        for (i, e) in episodes.iter().enumerate() {
            if e.index != i || e.from != next {
                return Err(DatasetError::invalid(&episodes_path, format!("episode {i} is out of order")));
            }
            next += e.length;
        }
        if info["total_frames"].as_u64() != Some(next as u64) {
            return Err(DatasetError::invalid(
                &info_path,
                format!("total_frames {} but the episodes hold {next}", info["total_frames"]),
            ));
        }

        // Every data file: the schema of the features, and exactly its episodes' rows.
        let expected_schema = data_schema(&spec);
        let files = episodes.iter().map(|e| e.file_index).max().map_or(0, |m| m + 1);
        for file_index in 0..files {
            let path = data_file(dir, file_index);
            let (schema, batches) = read_batches(&path, Some(&["episode_index", "index"]))?;
            let names: Vec<(&str, &arrow_schema::DataType)> =
                schema.fields().iter().map(|f| (f.name().as_str(), f.data_type())).collect();
            let expected: Vec<(&str, &arrow_schema::DataType)> =
                expected_schema.fields().iter().map(|f| (f.name().as_str(), f.data_type())).collect();
            if names != expected {
                return Err(DatasetError::invalid(&path, "its columns do not match the features in info.json"));
            }
            let mine: Vec<&EpisodeInfo> = episodes.iter().filter(|e| e.file_index == file_index).collect();
            let expected_rows: usize = mine.iter().map(|e| e.length).sum();
            let global = ints(&batches, "index", &path)?;
            if global.len() != expected_rows {
                return Err(DatasetError::invalid(
                    &path,
                    format!("{} rows, the episode metadata says {expected_rows}", global.len()),
                ));
            }
            let first = mine.first().map_or(0, |e| e.from) as i64;
            if global.iter().enumerate().any(|(i, &g)| g != first + i as i64) {
                return Err(DatasetError::invalid(&path, "frame indices are not contiguous"));
            }
        }

        let stats_path = dir.join("meta/stats.json");
        let stats: BTreeMap<String, FeatureStats> = serde_json::from_value(read_json(&stats_path)?)
            .map_err(|e| DatasetError::invalid(&stats_path, e.to_string()))?;
        if let Some((name, _)) = stats.iter().find(|(_, s)| !s.is_finite()) {
            return Err(DatasetError::invalid(&stats_path, format!("statistics of `{name}` are not finite")));
        }
        let dataset = Self { dir: dir.to_owned(), spec, info, episodes, stats };
        dataset.verify_tasks()?;
        Ok(dataset)
    }

    /// The dataset's folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn spec(&self) -> &DatasetSpec {
        &self.spec
    }

    pub fn episodes(&self) -> &[EpisodeInfo] {
        &self.episodes
    }

    pub fn stats(&self) -> &BTreeMap<String, FeatureStats> {
        &self.stats
    }

    pub fn total_frames(&self) -> usize {
        self.episodes.last().map_or(0, |e| e.from + e.length)
    }

    /// The yield report of the generation, per object: kept, attempts, yield.
    pub fn yields(&self) -> &serde_json::Value {
        &self.info["jif_bench"]["yield"]
    }

    /// Total bytes of the dataset's files.
    pub fn size_bytes(&self) -> u64 {
        fn walk(dir: &Path) -> u64 {
            std::fs::read_dir(dir)
                .into_iter()
                .flatten()
                .flatten()
                .map(|e| {
                    let p = e.path();
                    if p.is_dir() { walk(&p) } else { e.metadata().map_or(0, |m| m.len()) }
                })
                .sum()
        }
        walk(&self.dir)
    }

    /// The decoded frames of episode `index`.
    pub fn read_episode(&self, index: usize) -> Result<Vec<Frame>> {
        let episode =
            self.episodes.get(index).ok_or_else(|| DatasetError::invalid(&self.dir, format!("no episode {index}")))?;
        let path = data_file(&self.dir, episode.file_index);
        let (_, batches) = read_batches(&path, None)?;
        let spec = &self.spec;
        let mut frames = Vec::with_capacity(episode.length);
        for batch in &batches {
            let episode_index = column::<Int64Array>(batch, "episode_index", &path)?;
            let floats = |name: &str| -> Result<(&FixedSizeListArray, &Float32Array)> {
                let list = column::<FixedSizeListArray>(batch, name, &path)?;
                let values = list
                    .values()
                    .as_any()
                    .downcast_ref::<Float32Array>()
                    .ok_or_else(|| DatasetError::invalid(&path, format!("`{name}` is not float32")))?;
                Ok((list, values))
            };
            let (tactile, sums, state) =
                (floats("observation.tactile")?, floats("observation.tactile_sums")?, floats("observation.state")?);
            let environment = floats("observation.environment_state")?;
            let action = if spec.has_actions() { Some(floats("action")?) } else { None };
            let phase = column::<Int64Array>(batch, "phase_index", &path)?;
            let frame_index = column::<Int64Array>(batch, "frame_index", &path)?;
            let cameras: Vec<&BinaryArray> = spec
                .cameras
                .iter()
                .map(|c| {
                    let s = column::<StructArray>(batch, &DatasetSpec::camera_key(c), &path)?;
                    s.column_by_name("bytes")
                        .and_then(|b| b.as_any().downcast_ref::<BinaryArray>())
                        .ok_or_else(|| DatasetError::invalid(&path, "image without bytes"))
                })
                .collect::<Result<_>>()?;
            let row_values = |(list, values): (&FixedSizeListArray, &Float32Array), row: usize| -> Vec<f32> {
                let n = list.value_length() as usize;
                values.values()[row * n..(row + 1) * n].to_vec()
            };
            for row in (0..batch.num_rows()).filter(|&r| episode_index.value(r) as usize == index) {
                let images = cameras.iter().map(|c| decode_png(c.value(row), &path)).collect::<Result<Vec<_>>>()?;
                let fixed = |v: Vec<f32>| -> Result<[f32; 5]> {
                    v.try_into().map_err(|_| DatasetError::invalid(&path, "a 5-vector of another length"))
                };
                let sums = row_values(sums, row);
                frames.push(Frame {
                    images,
                    tactile: row_values(tactile, row),
                    tactile_sums: [sums[0], sums[1]],
                    state: fixed(row_values(state, row))?,
                    environment_state: row_values(environment, row)
                        .try_into()
                        .map_err(|_| DatasetError::invalid(&path, "an environment state of another length"))?,
                    action: action.map(|a| fixed(row_values(a, row))).transpose()?,
                    phase: *Phase::ALL
                        .get(phase.value(row) as usize)
                        .ok_or_else(|| DatasetError::invalid(&path, "phase index out of range"))?,
                });
                if frame_index.value(row) as usize != frames.len() - 1 {
                    return Err(DatasetError::invalid(&path, format!("episode {index}'s frames are out of order")));
                }
            }
        }
        if frames.len() != episode.length {
            return Err(DatasetError::invalid(
                &path,
                format!("episode {index} has {} rows, expected {}", frames.len(), episode.length),
            ));
        }
        Ok(frames)
    }
}

fn decode_png(bytes: &[u8], path: &Path) -> Result<Image> {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().map_err(|e| DatasetError::invalid(path, format!("bad PNG frame: {e}")))?;
    let mut pixels = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let info =
        reader.next_frame(&mut pixels).map_err(|e| DatasetError::invalid(path, format!("bad PNG frame: {e}")))?;
    pixels.truncate(info.buffer_size());
    Ok(Image { width: info.width as usize, height: info.height as usize, pixels })
}
