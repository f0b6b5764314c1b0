//! Running a sweep: plan (which cells are already done, which models the others need),
//! train each distinct model once, run the cells in parallel, append each row as it
//! finishes.
//!
//! The same pieces serve a local run ([`run_sweep`], on rayon) and a distributed one
//! (Python's Ray backend): [`plan_sweep`], [`ModelSpec::train`], [`run_cell`],
//! [`RowWriter::append`] and [`collect_rows`]. A cell's row depends only on the spec, the
//! cell and its models, never on where or with how many threads it ran.

use std::collections::HashMap;
use std::collections::hash_map::Entry;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use smcd_core::{Error, MaskedMlp, Result};

use super::models::{ModelCache, ModelSpec};
use super::param::Cell;
use super::rows::{CellResult, RowWriter, SweepRow, key_of, read_rows};
use super::spec::SweepSpec;
use crate::protocol::{map_units, no_progress};

/// The files of a sweep in its output folder.
#[derive(Debug, Clone)]
pub struct SweepDir {
    root: PathBuf,
}

impl SweepDir {
    /// The sweep folder `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        SweepDir { root: root.into() }
    }

    /// The folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `sweep.jsonl`: the rows.
    pub fn rows_path(&self) -> PathBuf {
        self.root.join("sweep.jsonl")
    }

    /// `spec.json`: the latest spec run here (for people; resuming needs only the rows).
    pub fn spec_path(&self) -> PathBuf {
        self.root.join("spec.json")
    }

    /// `models/`: the trained models.
    pub fn models(&self) -> ModelCache {
        ModelCache::new(self.root.join("models"))
    }
}

/// A model that pending cells need.
#[derive(Debug, Clone)]
pub struct PlannedModel {
    /// What it is.
    pub spec: ModelSpec,
    /// Whether the sweep folder already holds it.
    pub cached: bool,
}

/// What a sweep has left to do.
#[derive(Debug, Clone)]
pub struct SweepPlan {
    /// Every cell of the spec, in order.
    pub cells: Vec<Cell>,
    /// The row already written for each cell, if any.
    pub done: Vec<Option<SweepRow>>,
    /// Cells without a row (indices into `cells`), ascending.
    pub pending: Vec<usize>,
    /// The distinct models the pending cells need, in order of first use.
    pub models: Vec<PlannedModel>,
    /// For each pending cell (in `pending`'s order), its models as indices into `models`.
    pub cell_models: Vec<Vec<usize>>,
    /// Rows in the file that belong to no cell of this spec (other settings, seeds or
    /// protocols; kept, not used).
    pub other_rows: usize,
    /// Rows that repeat a cell written before them (the first is used).
    pub duplicate_rows: usize,
    /// Whether the file ended in a partial line (a stopped run), cut off before appending.
    pub partial_line: bool,
}

/// Plan `spec` against the rows already in `dir` (none without a folder). With a folder,
/// `spec.json` is written and the rows file prepared for appending.
///
/// # Errors
/// Reading the rows file ([`read_rows`]) or writing `spec.json`.
pub fn plan_sweep(spec: &SweepSpec, dir: Option<&SweepDir>) -> Result<SweepPlan> {
    let cells = spec.cells();
    let (protocol, seed) = (spec.protocol(), spec.seed());
    let mut found: HashMap<String, SweepRow> = HashMap::new();
    let (mut duplicate_rows, mut partial_line, mut file_rows) = (0, false, 0);
    if let Some(dir) = dir {
        std::fs::create_dir_all(dir.root()).map_err(|e| Error::Io {
            path: dir.root().to_path_buf(),
            source: e,
        })?;
        let spec_path = dir.spec_path();
        std::fs::write(&spec_path, spec.to_json() + "\n").map_err(|e| Error::Io {
            path: spec_path,
            source: e,
        })?;
        let file = read_rows(&dir.rows_path())?;
        partial_line = file.partial_line;
        file_rows = file.rows.len();
        for row in file.rows {
            match found.entry(row.result.key()) {
                Entry::Occupied(_) => duplicate_rows += 1,
                Entry::Vacant(v) => {
                    v.insert(row);
                }
            }
        }
    }
    let done: Vec<Option<SweepRow>> = cells
        .iter()
        .map(|c| found.get(&key_of(protocol, c, seed)).cloned())
        .collect();
    let matched = done.iter().flatten().count();
    let pending: Vec<usize> = (0..cells.len()).filter(|&i| done[i].is_none()).collect();
    let cache = dir.map(SweepDir::models);
    let mut models: Vec<PlannedModel> = Vec::new();
    let mut index: HashMap<String, usize> = HashMap::new();
    let cell_models = pending
        .iter()
        .map(|&i| {
            protocol
                .implementation()
                .models(&cells[i], seed)
                .into_iter()
                .map(|m| {
                    *index.entry(m.key()).or_insert_with(|| {
                        let cached = cache.as_ref().is_some_and(|c| c.load(&m).is_some());
                        models.push(PlannedModel { spec: m, cached });
                        models.len() - 1
                    })
                })
                .collect()
        })
        .collect();
    Ok(SweepPlan {
        cells,
        done,
        pending,
        models,
        cell_models,
        other_rows: file_rows - matched - duplicate_rows,
        duplicate_rows,
        partial_line,
    })
}

/// Run cell `index` of `spec` with its `models` (in the order the protocol names them)
/// and time it. A cell that fails (a control run that diverges, say) gives a row with its
/// error and no metrics.
///
/// # Errors
/// Only if `index` is not a cell of `spec` or `models` are not the cell's models: those are
/// the caller's bugs, not the cell's results.
pub fn run_cell(spec: &SweepSpec, index: usize, models: &[Arc<MaskedMlp>]) -> Result<SweepRow> {
    let cells = spec.cells();
    let cell = cells.get(index).ok_or_else(|| Error::InvalidArgument {
        name: "cell",
        reason: format!("the sweep has {} cells, got index {index}", cells.len()),
    })?;
    let protocol = spec.protocol();
    let wanted = protocol.implementation().models(cell, spec.seed()).len();
    if models.len() != wanted {
        return Err(Error::InvalidArgument {
            name: "models",
            reason: format!("cell {index} needs {wanted} models, got {}", models.len()),
        });
    }
    Ok(run_planned_cell(spec, cell, models))
}

fn run_planned_cell(spec: &SweepSpec, cell: &Cell, models: &[Arc<MaskedMlp>]) -> SweepRow {
    let start = Instant::now();
    let outcome = spec
        .protocol()
        .implementation()
        .run_cell(cell, spec.seed(), models);
    let wall_s = start.elapsed().as_secs_f64();
    let (metrics, error) = match outcome {
        Ok(m) if m.values().all(|v| v.is_finite()) => (m, None),
        Ok(m) => (
            Default::default(),
            Some(format!(
                "non-finite metrics: {}",
                m.iter()
                    .filter(|(_, v)| !v.is_finite())
                    .map(|(k, v)| format!("{k} = {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )),
        ),
        Err(e) => (Default::default(), Some(e.to_string())),
    };
    SweepRow {
        result: CellResult {
            protocol: spec.protocol(),
            params: cell.params.clone(),
            seed: spec.seed(),
            metrics,
            error,
        },
        wall_s,
    }
}

/// The rows of `spec`'s cells among `rows`, in the spec's cell order (the first row of a
/// cell wins; cells without a row are left out).
pub fn collect_rows(spec: &SweepSpec, rows: impl IntoIterator<Item = SweepRow>) -> Vec<SweepRow> {
    let mut by_key: HashMap<String, SweepRow> = HashMap::new();
    for row in rows {
        by_key.entry(row.result.key()).or_insert(row);
    }
    spec.cells()
        .iter()
        .filter_map(|c| by_key.remove(&key_of(spec.protocol(), c, spec.seed())))
        .collect()
}

/// Hears how a sweep gets on (from worker threads).
pub trait SweepProgress: Sync {
    /// The plan, before any work.
    fn planned(&self, _plan: &SweepPlan) {}
    /// A model is ready (`done` of the `total` the plan needs, cached ones included).
    fn model_ready(&self, _done: usize, _total: usize) {}
    /// A cell finished (`done` of `total` pending cells) and its row is written.
    fn cell_done(&self, _row: &SweepRow, _done: usize, _total: usize) {}
}

/// Progress that is not reported.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoSweepProgress;

impl SweepProgress for NoSweepProgress {}

/// What a run did.
#[derive(Debug, Clone)]
pub struct SweepOutcome {
    /// One row per cell of the spec, in the spec's order (earlier rows and new ones).
    pub rows: Vec<SweepRow>,
    /// Cells whose rows were already written.
    pub reused: usize,
    /// Cells run now.
    pub ran: usize,
    /// Models trained now.
    pub trained: usize,
    /// The plan's counts of rows of other cells and of duplicates, and whether a partial
    /// line was cut off.
    pub other_rows: usize,
    /// See [`SweepPlan::duplicate_rows`].
    pub duplicate_rows: usize,
    /// See [`SweepPlan::partial_line`].
    pub partial_line: bool,
}

/// Run `spec`: plan it against `dir`'s rows (if a folder is given), train or load the
/// models the pending cells need (each distinct model once, in parallel), then run the
/// pending cells in parallel on the current rayon pool, appending each row to
/// `dir/sweep.jsonl` as soon as its cell finishes. A run stopped at any point and started
/// again skips the cells already written and gives the same rows.
///
/// # Errors
/// Reading or writing the folder's files, or training a model. A failing cell is a row
/// with its error, not an error of the sweep.
pub fn run_sweep(
    spec: &SweepSpec,
    dir: Option<&SweepDir>,
    progress: &dyn SweepProgress,
) -> Result<SweepOutcome> {
    let plan = plan_sweep(spec, dir)?;
    progress.planned(&plan);
    let cache = dir.map(SweepDir::models);
    let n_models = plan.models.len();
    let ready = AtomicUsize::new(0);
    let trained = AtomicUsize::new(0);
    let models: Vec<Arc<MaskedMlp>> = map_units(n_models, &no_progress, |i| {
        let planned = &plan.models[i];
        let loaded = planned
            .cached
            .then(|| cache.as_ref().and_then(|c| c.load(&planned.spec)))
            .flatten();
        let model = match loaded {
            Some(m) => m,
            None => {
                let m = planned.spec.train()?;
                if let Some(c) = &cache {
                    c.save(&planned.spec, &m)?;
                }
                trained.fetch_add(1, Ordering::Relaxed);
                m
            }
        };
        progress.model_ready(ready.fetch_add(1, Ordering::Relaxed) + 1, n_models);
        Ok(Arc::new(model))
    })?;
    let writer = dir.map(|d| RowWriter::open(&d.rows_path())).transpose()?;
    let n_pending = plan.pending.len();
    let finished = AtomicUsize::new(0);
    let new_rows = map_units(n_pending, &no_progress, |p| {
        let cell = &plan.cells[plan.pending[p]];
        let mine: Vec<Arc<MaskedMlp>> = plan.cell_models[p]
            .iter()
            .map(|&m| Arc::clone(&models[m]))
            .collect();
        let row = run_planned_cell(spec, cell, &mine);
        if let Some(w) = &writer {
            w.append(&row)?;
        }
        progress.cell_done(
            &row,
            finished.fetch_add(1, Ordering::Relaxed) + 1,
            n_pending,
        );
        Ok(row)
    })?;
    let reused = plan.done.iter().flatten().count();
    let rows = collect_rows(spec, plan.done.into_iter().flatten().chain(new_rows));
    Ok(SweepOutcome {
        rows,
        reused,
        ran: n_pending,
        trained: trained.into_inner(),
        other_rows: plan.other_rows,
        duplicate_rows: plan.duplicate_rows,
        partial_line: plan.partial_line,
    })
}
