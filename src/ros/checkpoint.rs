//! `conegrid ros --checkpoint`: the live map written to disk every period while the node
//! maps, so that a node killed at any moment (SIGKILL, power loss) loses at most a period
//! and `conegrid ros --resume` (or `map --resume`) continues from what is on disk.
//!
//! A checkpoint is a map's five files ([`crate::mapfile::write_map`]: every file staged,
//! synced, renamed as one set through a journal, the directory synced), whose
//! `PREFIX.state.json` also holds [`MapState::last_scan_stamp`]: the header stamp of the
//! last scan or cloud in it. A resumed node skips what is stamped at or before it.
//!
//! The scan loop never waits for the disk: when a checkpoint is due it copies the map's
//! tiles and its state (a memory copy), hands them to one writer thread, and goes on. At
//! most one checkpoint is being written at a time; while one is, none is taken, so a slow
//! disk makes checkpoints rarer, never the mapping slower. A write that fails (a full
//! disk, a folder made read-only) leaves the last good checkpoint as it was, is told once
//! as a [`CheckpointOutcome::Failed`], and the next period tries again.

use super::RosError;
use crate::map::{Raster, TileMap};
use crate::mapfile::{self, Classify, MapState};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

/// Where and how often the node writes its checkpoint.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointOptions {
    /// The map prefix (`PREFIX.pgm` … `PREFIX.state.json`); its folder must exist.
    pub prefix: PathBuf,
    /// How long after one checkpoint the next is taken (message time with
    /// [`super::RosOptions::use_sim_time`]).
    pub period: Duration,
    /// How the PGM and the preview classify cells.
    pub classify: Classify,
    /// The most cells a checkpoint's raster may hold (a checkpoint of a map larger than
    /// that fails, and says so, rather than allocating without a bound).
    pub max_cells: u64,
}

/// What became of one checkpoint.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CheckpointOutcome {
    /// All five files are on disk.
    Written {
        /// The stamp of the last scan or cloud it holds (ns since the epoch).
        last_scan_stamp: i64,
        /// Scans and clouds inserted, cumulative across resumed runs.
        scans: u64,
    },
    /// Nothing on disk changed; the message names the file or folder and why.
    Failed(String),
}

/// A copy of the map as it was when a checkpoint was due.
struct Snapshot {
    map: TileMap,
    /// The mapper's state; the raster's extent is filled in by the writer.
    state: MapState,
}

/// The writer thread and what the scan loop knows of it.
pub(crate) struct Checkpointer {
    period_ns: i64,
    jobs: Option<mpsc::SyncSender<Snapshot>>,
    outcomes: mpsc::Receiver<CheckpointOutcome>,
    worker: Option<JoinHandle<()>>,
    in_flight: bool,
    /// The clock value (see `RosNode::now_ns`) when the last snapshot was taken.
    last_taken: Option<i64>,
    /// Scans and clouds in the map at the last snapshot: an unchanged map is not written
    /// again.
    taken_with: Option<u64>,
}

impl Checkpointer {
    /// Starts the writer. The prefix and its folder are checked now: a typo is an error
    /// at start, a disk that fills later is not.
    pub(crate) fn start(opts: &CheckpointOptions) -> Result<Checkpointer, RosError> {
        let refuse = |e: crate::Error| RosError::Mapping(e);
        crate::io::output::check_prefix(&opts.prefix).map_err(refuse)?;
        crate::io::output::check_targets(&[&mapfile::paths(&opts.prefix).state]).map_err(refuse)?;
        // One slot: the loop hands over a snapshot only when none is in flight.
        let (jobs, queue) = mpsc::sync_channel::<Snapshot>(1);
        let (told, outcomes) = mpsc::channel();
        let (prefix, classify, max_cells) = (opts.prefix.clone(), opts.classify, opts.max_cells);
        let worker = std::thread::Builder::new()
            .name("conegrid-checkpoint".into())
            .spawn(move || {
                for snapshot in queue {
                    let outcome = write_snapshot(&prefix, snapshot, &classify, max_cells);
                    if told.send(outcome).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| RosError::Dds(format!("starting the checkpoint writer: {e}")))?;
        Ok(Checkpointer {
            period_ns: i64::try_from(opts.period.as_nanos()).unwrap_or(i64::MAX),
            jobs: Some(jobs),
            outcomes,
            worker: Some(worker),
            in_flight: false,
            last_taken: None,
            taken_with: None,
        })
    }

    /// Whether a snapshot should be taken now: none in flight, the map changed (`inserted`
    /// scans and clouds) and the period is up (or time went back, a replay restarted).
    pub(crate) fn due(&self, now: i64, inserted: u64) -> bool {
        !self.in_flight
            && self.taken_with != Some(inserted)
            && self
                .last_taken
                .is_none_or(|t| now < t || now.saturating_sub(t) >= self.period_ns)
    }

    /// Hands a copy of the map and its state (with its `last_scan_stamp`) to the writer.
    pub(crate) fn take(&mut self, map: TileMap, state: MapState, now: i64, inserted: u64) {
        let Some(jobs) = &self.jobs else { return };
        if jobs.try_send(Snapshot { map, state }).is_ok() {
            self.in_flight = true;
        }
        self.last_taken = Some(now);
        self.taken_with = Some(inserted);
    }

    /// What the writer finished since the last call.
    pub(crate) fn outcomes(&mut self) -> Vec<CheckpointOutcome> {
        let done: Vec<_> = self.outcomes.try_iter().collect();
        if !done.is_empty() {
            self.in_flight = false;
        }
        done
    }

    /// Waits for the checkpoint in flight, writes `last` (the map at shutdown) unless the
    /// map is unchanged since the last snapshot, and stops the writer.
    pub(crate) fn finish(
        mut self,
        last: Option<(TileMap, MapState, u64)>,
    ) -> Vec<CheckpointOutcome> {
        let mut done = Vec::new();
        if self.in_flight {
            done.extend(self.outcomes.recv());
            self.in_flight = false;
        }
        if let Some((map, state, inserted)) = last {
            if self.taken_with != Some(inserted) {
                if let Some(jobs) = &self.jobs {
                    if jobs.send(Snapshot { map, state }).is_ok() {
                        done.extend(self.outcomes.recv());
                    }
                }
            }
        }
        self.jobs = None;
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
        done
    }
}

/// Writes one snapshot as a map under `prefix`.
fn write_snapshot(
    prefix: &Path,
    snapshot: Snapshot,
    classify: &Classify,
    max_cells: u64,
) -> CheckpointOutcome {
    let raster: Raster = match snapshot.map.to_raster_within(None, max_cells) {
        Ok(r) => r,
        Err(e) => return CheckpointOutcome::Failed(format!("{}: {e}", prefix.display())),
    };
    let mut state = snapshot.state;
    state.origin_cell = raster.origin_cell;
    state.width = raster.width;
    state.height = raster.height;
    let (last_scan_stamp, scans) = (state.last_scan_stamp.unwrap_or(0), state.scans_inserted);
    match mapfile::write_map(prefix, &raster, &state, classify) {
        Ok(_) => CheckpointOutcome::Written {
            last_scan_stamp,
            scans,
        },
        Err(e) => CheckpointOutcome::Failed(e.to_string()),
    }
}
