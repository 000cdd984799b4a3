//! The F1 table of `docs/simulation-3d.md`: each 3-D world of `worlds/` driven along its
//! path with a simulated 3-D lidar, mapped in-process on the CPU path with a plain height
//! band (`CloudModel::plain`) and with the ground estimate (`CloudModel::default()`), and
//! scored against the band's truth over what the lidar could see.
//!
//! ```sh
//! cargo run --release --example lidar3d_scores -- [--lidar os0-64] [--resolution 0.1] \
//!     [--noise gauss=0.01,dropout=0.01] [--seed 1] [--height 0.5] [--worlds hall3d,office3d]
//! ```
//!
//! Prints a Markdown table; every number is deterministic for the arguments.

use conegrid::cloud::{CloudModel, HeightBand};
use conegrid::sim::lidar3d::{map_clouds, simulate_clouds, Lidar3d, Mount3d};
use conegrid::sim::score::score_grids;
use conegrid::sim::truth3d::{observe_band, rasterize_band};
use conegrid::sim::{NoiseSpec, PathSpec, World3d};
use std::path::Path;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut lidar_name = "os0-64".to_string();
    let mut resolution = 0.1;
    let mut noise = "gauss=0.01,dropout=0.01".to_string();
    let mut seed = 1u64;
    let mut height = 0.5;
    let mut worlds = "hall3d,office3d".to_string();
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let mut value = || args.next().ok_or(format!("{flag} needs a value"));
        match flag.as_str() {
            "--lidar" => lidar_name = value()?,
            "--resolution" => resolution = value()?.parse()?,
            "--noise" => noise = value()?,
            "--seed" => seed = value()?.parse()?,
            "--height" => height = value()?.parse()?,
            "--worlds" => worlds = value()?,
            other => return Err(format!("unknown argument {other:?}").into()),
        }
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("worlds");
    let band = HeightBand { min: 0.2, max: 2.0 };
    let lidar = Lidar3d::from_spec(&lidar_name)?.with_noise(&NoiseSpec::parse(&noise)?)?;
    let mount = Mount3d::at_height(height);
    println!(
        "lidar {lidar_name} {height} m up, noise {noise}, seed {seed}, {resolution} m cells, band {}..{} m, tolerance 1 cell\n",
        band.min, band.max
    );
    println!(
        "| world | clouds | points | model | F1 | precision | recall | free accuracy | coverage |"
    );
    println!("| --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: |");
    for name in worlds.split(',') {
        let started = Instant::now();
        let world = World3d::load(&dir.join(format!("{name}.toml")))?;
        let path = PathSpec::from_spec(&dir.join(format!("{name}.path.toml")).to_string_lossy())?;
        let log = simulate_clouds(&world, &lidar, &mount, &path, seed)?;
        let simulated = started.elapsed().as_secs_f64();
        let truth = rasterize_band(&world, band, resolution)?;
        let poses: Vec<_> = log.clouds.iter().map(|c| c.pose).collect();
        let seen = observe_band(&world, &lidar, &poses, band, &truth);
        let observed = started.elapsed().as_secs_f64() - simulated;
        for (label, model) in [
            ("plain band", CloudModel::plain(band)),
            ("ground estimate", CloudModel::default()),
        ] {
            let map = map_clouds(&log.clouds, model, resolution)?;
            let s = score_grids(&map, &truth, Some(&seen), 1)?;
            println!(
                "| {name} | {} | {} | {label} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
                log.clouds.len(),
                log.stats.points,
                s.f1,
                s.precision,
                s.recall,
                s.free_accuracy,
                s.coverage
            );
        }
        eprintln!(
            "{name}: simulated in {simulated:.1} s, seen area in {observed:.1} s, {:.1} s in all",
            started.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
