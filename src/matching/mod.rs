//! Scan-to-map matching and loop closure.
//!
//! [`Localizer`] is a correlative matcher (branch and bound over lookup levels kept
//! current with the map) built on the integer scoring contract of [`crate::scoring`],
//! which both backends implement bit for bit; [`close_loops`] adds loop constraints and
//! optimizes the pose graph. [`crate::io::trajectory`] writes and reads the poses it used
//! (TUM text) and scores them against ground-truth relations (Kümmerle et al. 2009).

mod graph;
mod localizer;
mod lookup;
mod surface;

pub use crate::scan::between;
pub use crate::scoring::{
    best_candidate, check_scoring_inputs, Candidate, DiscretizedScans, LookupGrid,
    LOOKUP_GRID_SLOTS,
};
pub use graph::{close_loops, LoopClosureConfig, LoopStats};
pub use localizer::{
    Fallback, FallbackReason, Localizer, MatchStats, MatcherConfig, MAX_KEPT_FALLBACKS,
};
