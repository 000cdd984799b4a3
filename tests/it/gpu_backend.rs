//! GPU behaviour through the public API: adapter listing, `auto`'s refusal of software
//! adapters, errors instead of panics. Every test that needs an adapter first asks
//! [`gpu_support::gpu_or_skip`]. The engine's own tests (pool, write-back, faults, the
//! WGSL helpers on the device) are unit tests in `src/gpu/tests.rs`.

#![cfg(feature = "gpu")]

use crate::support::gpu as gpu_support;

use gpu_support::gpu_or_skip;

#[test]
fn auto_uses_only_hardware_adapters() {
    if !gpu_or_skip("auto_uses_only_hardware_adapters") {
        return;
    }
    let wanted = std::env::var("WGPU_ADAPTER_NAME")
        .unwrap_or_default()
        .to_lowercase();
    let adapters: Vec<_> = conegrid::gpu::list_adapters()
        .into_iter()
        .filter(|a| a.name.to_lowercase().contains(&wanted))
        .collect();
    let mut config = conegrid::MapperConfig::new(conegrid::sensor::Robot::preset("lidar").unwrap());
    config.backend = conegrid::BackendChoice::Auto;
    let m = conegrid::Mapper::new(config).unwrap();
    let note = m.backend_note().to_string();
    println!("auto: {note}");
    if adapters.iter().any(|a| a.hardware) {
        assert!(note.starts_with("gpu"), "{note}");
    } else {
        assert!(note.starts_with("cpu"), "{note}");
        assert!(note.contains("software"), "the note says why: {note}");
    }
}

#[test]
fn adapters_are_listed_with_their_limits() {
    if !gpu_or_skip("adapters_are_listed_with_their_limits") {
        return;
    }
    let list = conegrid::gpu::list_adapters();
    assert!(!list.is_empty());
    for a in &list {
        let text = a.to_string();
        println!("{text}");
        assert!(text.contains(&a.name));
        assert!(text.contains("max storage buffer binding"));
        assert!(a.max_compute_workgroups_per_dimension >= 65535);
    }
}

#[test]
fn an_unknown_adapter_name_is_an_error_naming_the_adapters() {
    // No GPU needed: with or without adapters this must be an error, not a panic.
    let mut config = conegrid::MapperConfig::new(conegrid::sensor::Robot::preset("lidar").unwrap());
    config.backend = conegrid::BackendChoice::Gpu;
    config.adapter.name = Some("no-such-adapter-3f9a".into());
    match conegrid::Mapper::new(config) {
        Ok(_) => panic!("an adapter called no-such-adapter-3f9a exists?"),
        Err(e) => {
            let msg = e.to_string();
            println!("{msg}");
            assert!(
                matches!(
                    e,
                    conegrid::Error::Gpu(conegrid::GpuError::NoAdapter { .. })
                ),
                "{msg}"
            );
            assert!(
                msg.contains("no-such-adapter-3f9a") || msg.contains("no GPU adapter"),
                "{msg}"
            );
        }
    }
}

/// The GPU records one dispatch per batch whatever the batch's scan count.
#[test]
fn binned_dispatches_per_batch_do_not_grow_with_the_scans() {
    if !gpu_or_skip("binned_dispatches_per_batch_do_not_grow_with_the_scans") {
        return;
    }
    let scans: Vec<conegrid::scan::Scan> = (0..24)
        .map(|i| {
            let t = i as f64;
            conegrid::scan::Scan {
                pose: conegrid::scan::Pose2::new(0.4 * t, 0.1 * t, 0.3 * t),
                sensor: 0,
                layout: None,
                line_max_range: None,
                time: None,
                ranges: (0..181).map(|b| Some(1.0 + (b % 11) as f32)).collect(),
            }
        })
        .collect();
    for batch in [1usize, 6, 24] {
        let mut config =
            conegrid::MapperConfig::new(conegrid::sensor::Robot::preset("lidar").unwrap());
        config.backend = conegrid::BackendChoice::Gpu;
        config.batch_scans = batch;
        let mut m = conegrid::Mapper::new(config).unwrap();
        m.insert(&scans).unwrap();
        let c = m.take_gpu_counts().expect("the GPU engine counts");
        println!("batches of {batch}: {c:?}");
        assert_eq!(c.batches, (scans.len() / batch) as u64, "{batch}");
        assert_eq!(c.dispatches, c.batches, "{batch}");
        assert_eq!(c.submissions, c.batches, "{batch}: write-through");
    }
}

/// `conegrid bench --json` reports the GPU's time per stage: every
/// stage present and non-negative, the host stages (which do not overlap) summing to at
/// most the pass they were taken from, the kernels (timed by the GPU, where it can) within
/// it too; the CPU path reports none.
#[test]
#[cfg(feature = "bench")]
fn bench_reports_gpu_stages_that_fit_the_pass() {
    if !gpu_or_skip("bench_reports_gpu_stages_that_fit_the_pass") {
        return;
    }
    let scans: Vec<conegrid::scan::Scan> = (0..12)
        .map(|i| conegrid::scan::Scan {
            pose: conegrid::scan::Pose2::new(0.3 * i as f64, 0.0, 0.2 * i as f64),
            sensor: 0,
            layout: None,
            line_max_range: None,
            time: None,
            ranges: (0..181).map(|b| Some(1.0 + (b % 7) as f32)).collect(),
        })
        .collect();
    let robot = conegrid::sensor::Robot::preset("lidar").unwrap();
    let mut config = conegrid::MapperConfig::new(robot.clone());
    config.backend = conegrid::BackendChoice::Gpu;
    config.batch_scans = 4;
    let run = conegrid::bench::time_mapping(&config, &scans, 2).unwrap();
    let json = serde_json::to_value(&run).unwrap();
    println!("{}", json["gpu_stages"]);
    let st = run.gpu_stages.expect("the GPU reports its stages");
    let pass = *run.pass_seconds.last().unwrap();
    let host = [st.plan, st.record, st.gpu_wait, st.readback];
    assert!(host.iter().all(|&s| s >= 0.0), "{st:?}");
    assert!(st.record > 0.0 && st.gpu_wait > 0.0, "{st:?}");
    assert!(host.iter().sum::<f64>() <= pass, "{st:?} in {pass} s");
    if let Some(k) = st.kernel {
        assert!((0.0..=pass).contains(&k), "{st:?} in {pass} s");
    }
    for field in ["plan", "record", "gpu_wait", "readback", "kernel"] {
        assert!(json["gpu_stages"].get(field).is_some(), "{field}: {json}");
    }
    assert_eq!(run.gpu_batches, Some(3));
    let mut config = conegrid::MapperConfig::new(robot);
    config.backend = conegrid::BackendChoice::Cpu;
    let run = conegrid::bench::time_mapping(&config, &scans, 1).unwrap();
    assert!(run.gpu_stages.is_none());
}
