//! `--foxglove [HOST:PORT]` and `--mcap-out FILE.mcap`: the flags of a live view, and
//! starting and finishing one around a mapping run. The view itself (channels, throttle,
//! recording) is the library's `conegrid::view`.

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use conegrid::view::{LiveView, ViewOptions, DEFAULT_ADDRESS};
use conegrid::Mapper;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Scans (or clouds) inserted between two looks of the live view, when there is one:
/// few enough that the view moves, enough that batching still pays.
pub const LIVE_CHUNK: usize = 64;

#[derive(Args, Debug, Clone, Default)]
pub struct ViewArgs {
    /// Serve a live view to the Foxglove app (WebSocket, docs/foxglove.md) on HOST:PORT
    /// [default when given alone: 127.0.0.1:8765]: the map, the pose and trajectory, the
    /// current scan or cloud, and progress, throttled to a few percent of the run.
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = DEFAULT_ADDRESS)]
    pub foxglove: Option<String>,
    /// Record the live view's channels to this MCAP file, for replay in Foxglove (written
    /// whole at the end, by rename).
    #[arg(long, value_name = "FILE.mcap")]
    pub mcap_out: Option<PathBuf>,
    /// With --foxglove: keep serving the finished map this many seconds after mapping,
    /// for a viewer that connects late.
    #[arg(
        long,
        value_name = "SECONDS",
        default_value_t = 0.0,
        requires = "foxglove"
    )]
    pub foxglove_linger: f64,
}

impl ViewArgs {
    /// The view's options, or `None` when neither flag is given.
    pub fn to_options(&self) -> Result<Option<ViewOptions>> {
        if self.foxglove.is_none() && self.mcap_out.is_none() {
            return Ok(None);
        }
        if !(self.foxglove_linger.is_finite() && self.foxglove_linger >= 0.0) {
            bail!(
                "--foxglove-linger must be a number of seconds, got {}",
                self.foxglove_linger
            );
        }
        let mut options = ViewOptions::default();
        options.mcap = self.mcap_out.clone();
        options.server = self.foxglove.as_deref().map(parse_address).transpose()?;
        Ok(Some(options))
    }

    /// Starts the view these flags ask for, saying on stderr where it serves.
    pub fn start(&self, resolution: f64) -> Result<Option<LiveView>> {
        let Some(options) = self.to_options()? else {
            return Ok(None);
        };
        let view = LiveView::start(&options, resolution).context("--foxglove / --mcap-out")?;
        if let (Some((host, _)), Some(port)) = (&options.server, view.port()) {
            eprintln!("foxglove: serving the live view on ws://{host}:{port}");
        }
        Ok(Some(view))
    }

    /// Lingers (when asked), publishes the final map and closes the recording.
    pub fn finish(&self, view: Option<LiveView>, mapper: &mut Mapper, total: usize) -> Result<()> {
        let Some(mut view) = view else {
            return Ok(());
        };
        if self.foxglove_linger > 0.0 {
            let until = Instant::now() + Duration::from_secs_f64(self.foxglove_linger);
            view.linger(mapper, Duration::from_millis(500), || {
                Instant::now() < until
            })?;
        }
        for note in view.take_notes() {
            eprintln!("warning: {note}");
        }
        if let Some(path) = view.finish(mapper, total, total)? {
            eprintln!("foxglove: recorded the live view to {}", path.display());
        }
        Ok(())
    }
}

/// `HOST:PORT` (an IPv6 host in brackets: `[::1]:8765`).
fn parse_address(spec: &str) -> Result<(String, u16)> {
    let bad = || anyhow!("--foxglove must be HOST:PORT (e.g. {DEFAULT_ADDRESS}), got {spec:?}");
    let (host, port) = spec.rsplit_once(':').ok_or_else(bad)?;
    let port: u16 = port.parse().map_err(|_| bad())?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(bad());
    }
    Ok((host.to_string(), port))
}
