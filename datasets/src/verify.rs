//! The full content check of a dataset (`harness demos --check`): every image decoded and the
//! statistics recomputed from the frames and compared with `meta/stats.json`; and the task table
//! against the spec, which `Dataset::open` checks too.

use crate::stats::RunningStats;
use crate::writer::{add_frame_stats, data_file};
use crate::{Dataset, DatasetError, Result};
use arrow_array::{Array, StringArray};
use std::collections::BTreeMap;

/// Relative tolerance of the statistics check: the frames are summed in the order the writer
/// summed them, so only a changed file differs by more than rounding.
const TOLERANCE: f64 = 1e-9;

impl Dataset {
    /// Decodes every frame of every episode and recomputes the statistics, naming the first file
    /// and row (or statistic) that is wrong. `on_episode` is called after each episode.
    pub fn verify_content(&self, mut on_episode: impl FnMut(usize)) -> Result<()> {
        let spec = self.spec();
        let mut stats: BTreeMap<String, RunningStats> = BTreeMap::new();
        for episode in self.episodes() {
            let path = data_file(self.dir(), episode.file_index);
            let frames = self.read_episode(episode.index).map_err(|e| {
                DatasetError::invalid(
                    &path,
                    format!(
                        "episode {} (rows {}..{}): {e}",
                        episode.index,
                        episode.from,
                        episode.from + episode.length
                    ),
                )
            })?;
            for frame in &frames {
                add_frame_stats(&mut stats, spec, frame);
            }
            on_episode(episode.index);
        }
        let stats_path = self.dir().join("meta/stats.json");
        let recomputed: BTreeMap<String, crate::FeatureStats> =
            stats.iter().map(|(k, s)| (k.clone(), s.finish())).collect();
        let stored = self.stats();
        let keys = |m: &BTreeMap<String, crate::FeatureStats>| m.keys().cloned().collect::<Vec<_>>();
        if keys(stored) != keys(&recomputed) {
            return Err(DatasetError::invalid(
                &stats_path,
                format!("it has statistics of {:?}, the frames have features {:?}", keys(stored), keys(&recomputed)),
            ));
        }
        for (name, fresh) in &recomputed {
            let old = &stored[name];
            let fields: [(&str, &[f64], &[f64]); 4] = [
                ("min", &old.min, &fresh.min),
                ("max", &old.max, &fresh.max),
                ("mean", &old.mean, &fresh.mean),
                ("std", &old.std, &fresh.std),
            ];
            for (field, a, b) in fields {
                if a.len() != b.len() {
                    return Err(DatasetError::invalid(
                        &stats_path,
                        format!("`{name}` {field} has {} values, the frames give {}", a.len(), b.len()),
                    ));
                }
                if let Some(i) =
                    (0..a.len()).find(|&i| (a[i] - b[i]).abs() > TOLERANCE * a[i].abs().max(b[i].abs()).max(1.0))
                {
                    return Err(DatasetError::invalid(
                        &stats_path,
                        format!("`{name}` {field}[{i}] is {}, the frames give {}", a[i], b[i]),
                    ));
                }
            }
            if old.count != fresh.count {
                return Err(DatasetError::invalid(
                    &stats_path,
                    format!("`{name}` count is {:?}, the frames give {:?}", old.count, fresh.count),
                ));
            }
        }
        Ok(())
    }

    /// `meta/tasks.parquet` holds the spec's task strings in order.
    pub(crate) fn verify_tasks(&self) -> Result<()> {
        let path = self.dir().join("meta/tasks.parquet");
        let (_, batches) = crate::reader::read_batches(&path, None)?;
        let mut tasks = Vec::new();
        for batch in &batches {
            let column = crate::reader::column::<StringArray>(batch, crate::writer::TASK_INDEX_COLUMN, &path)?;
            tasks.extend((0..column.len()).map(|row| column.value(row).to_owned()));
        }
        let expected = self.spec().tasks();
        if tasks != expected {
            return Err(DatasetError::invalid(&path, format!("tasks {tasks:?}, the spec's are {expected:?}")));
        }
        Ok(())
    }
}
