//! `conegrid costmap MAP.yaml --out PREFIX` and `map --costmap-out PREFIX`: a nav2
//! inflation costmap and the exact distance field of a map ([`conegrid::costmap`]).

use anyhow::{bail, Context, Result};
use clap::Args;
use conegrid::cell::{CellClass, Classify};
use conegrid::costmap::{self, CostmapFiles, InflationParams};
use conegrid::map::Raster;
use conegrid::sensor::Robot;
use std::path::{Path, PathBuf};

/// The inflation layer's parameters, as nav2 names them.
#[derive(Args, Debug, Clone)]
pub struct InflationArgs {
    /// The robot's radius in metres, its inscribed radius [default: from the robot
    /// description's footprint (a polygon's nearest edge), else nav2's 0.1].
    #[arg(long, value_name = "METRES")]
    pub robot_radius: Option<f64>,
    /// How far from obstacles costs are inflated, metres (nav2's `inflation_radius`).
    #[arg(long, value_name = "METRES", default_value_t = 0.55)]
    pub inflation_radius: f64,
    /// nav2's `cost_scaling_factor`: how fast the cost falls off past the inscribed radius.
    #[arg(long, value_name = "FACTOR", default_value_t = 10.0)]
    pub cost_scaling_factor: f64,
    /// Unknown cells cost 0 instead of 255 (nav2's `track_unknown_space: false`).
    #[arg(long)]
    pub untracked_unknown: bool,
    /// Unknown cells are obstacles to inflate around (nav2's `inflate_around_unknown`).
    #[arg(long)]
    pub inflate_around_unknown: bool,
    /// Distances in PREFIX.distance.npy reach this far (metres; farther cells read
    /// infinity) [default: unbounded].
    #[arg(long, value_name = "METRES")]
    pub max_distance: Option<f64>,
}

impl InflationArgs {
    /// The parameters, the inscribed radius taken from `robot` when not given.
    pub fn to_params(&self, robot: Option<&Robot>) -> Result<InflationParams> {
        let inscribed_radius = match (self.robot_radius, robot.and_then(|r| r.footprint.as_ref())) {
            (Some(r), _) => r,
            (None, Some(f)) => costmap::inscribed_radius(f),
            (None, None) => InflationParams::default().inscribed_radius,
        };
        let params = InflationParams {
            inscribed_radius,
            inflation_radius: self.inflation_radius,
            cost_scaling_factor: self.cost_scaling_factor,
            track_unknown_space: !self.untracked_unknown,
            inflate_around_unknown: self.inflate_around_unknown,
        };
        params.validate().context("costmap")?;
        Ok(params)
    }
}

#[derive(Args, Debug)]
pub struct CostmapArgs {
    /// A map_server map (its YAML file): conegrid's own or another mapper's.
    #[arg(value_name = "MAP.yaml")]
    pub map: PathBuf,
    /// Output prefix: writes PREFIX.costmap.pgm, .costmap.yaml, .costmap.npy and
    /// PREFIX.distance.npy.
    #[arg(long, value_name = "PREFIX")]
    pub out: PathBuf,
    /// A robot preset or description .toml whose footprint gives the inscribed radius.
    #[arg(long, value_name = "PRESET|FILE.toml")]
    pub sensor: Option<String>,
    #[command(flatten)]
    pub inflation: InflationArgs,
}

pub fn run(args: &CostmapArgs) -> Result<()> {
    let robot = match &args.sensor {
        Some(spec) => Some(Robot::from_spec(spec).with_context(|| format!("--sensor {spec}"))?),
        None => None,
    };
    let params = args.inflation.to_params(robot.as_ref())?;
    let grid = conegrid::io::map_server::read_map(&args.map)?;
    // The class grid's row 0 is the bottom; the costmap's, like an image's, the top.
    let classes: Vec<CellClass> = (0..grid.height)
        .rev()
        .flat_map(|j| (0..grid.width).map(move |i| (i, j)))
        .map(|(i, j)| grid.get(i, j))
        .collect();
    let (files, _) = write(
        &args.out,
        &classes,
        grid.width,
        grid.height,
        grid.resolution,
        grid.origin,
        &params,
        args.inflation.max_distance,
    )?;
    println!("wrote {}", describe(&files));
    Ok(())
}

/// `map --costmap-out`: the costmap of the raster just written as the map.
pub fn write_for_map(
    prefix: &Path,
    inflation: &InflationArgs,
    robot: &Robot,
    raster: &Raster,
    classify: &Classify,
    resolution: f64,
) -> Result<(CostmapFiles, costmap::Costmap)> {
    let params = inflation.to_params(Some(robot))?;
    let classes: Vec<CellClass> = raster.cells.iter().map(|&v| classify.class(v)).collect();
    let origin = (
        f64::from(raster.origin_cell.0) * resolution,
        f64::from(raster.origin_cell.1) * resolution,
    );
    write(
        prefix,
        &classes,
        raster.width,
        raster.height,
        resolution,
        origin,
        &params,
        inflation.max_distance,
    )
}

#[allow(clippy::too_many_arguments)]
fn write(
    prefix: &Path,
    classes: &[CellClass],
    width: usize,
    height: usize,
    resolution: f64,
    origin: (f64, f64),
    params: &InflationParams,
    max_distance: Option<f64>,
) -> Result<(CostmapFiles, costmap::Costmap)> {
    if width == 0 || height == 0 {
        bail!("{}: the map is empty, so is its costmap", prefix.display());
    }
    let map = costmap::costmap_of_classes(
        classes,
        width,
        height,
        resolution,
        origin,
        params,
        max_distance,
    )?;
    let files = costmap::write_costmap(prefix, &map)?;
    Ok((files, map))
}

/// The files, for the summary line.
pub fn describe(files: &CostmapFiles) -> String {
    format!(
        "{}, {}, {} and {}",
        files.pgm.display(),
        files.yaml.display(),
        files.npy.display(),
        files.distance.display()
    )
}
