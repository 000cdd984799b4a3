//! `conegrid map --match --poses-out` and `conegrid score-poses` end to end, on a slice
//! of the committed Intel log.

#![cfg(feature = "cli")]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn conegrid(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_conegrid"))
        .args(args)
        .env("CONEGRID_BACKEND", "cpu")
        .output()
        .expect("run conegrid")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The first `n` FLASER lines of data/intel-corrected.log.gz, written into `dir`.
fn intel_slice(dir: &Path, n: usize) -> PathBuf {
    use std::io::Read;
    let gz =
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("data/intel-corrected.log.gz"))
            .unwrap();
    let mut s = String::new();
    flate2::read::GzDecoder::new(&gz[..])
        .read_to_string(&mut s)
        .unwrap();
    let lines: Vec<&str> = s
        .lines()
        .filter(|l| l.starts_with("FLASER"))
        .take(n)
        .collect();
    let path = dir.join("slice.log");
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    path
}

/// The data rows of a TUM file: `[t, x, y, z, qx, qy, qz, qw]`.
fn tum_rows(path: &Path) -> Vec<Vec<f64>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split(' ').map(|v| v.parse().unwrap()).collect())
        .collect()
}

#[test]
fn map_match_writes_poses_that_score_poses_reads() {
    let dir = tempfile::tempdir().unwrap();
    let log = intel_slice(dir.path(), 40);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (out, tum) = (dir.path().join("m"), dir.path().join("m.tum"));
    let o = conegrid(&[
        "map",
        &s(&log),
        "--out",
        &s(&out),
        "-q",
        "--match",
        "--poses-out",
        &s(&tum),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let said = text(&o.stdout);
    assert!(
        said.contains("Matched ") && said.contains("of 40 scans"),
        "{said}"
    );
    let matched = tum_rows(&tum);
    assert_eq!(matched.len(), 40);
    // Without --match the poses are the log's.
    let plain = dir.path().join("plain.tum");
    let o = conegrid(&[
        "map",
        &s(&log),
        "--out",
        &s(&out),
        "-q",
        "--poses-out",
        &s(&plain),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let logged = tum_rows(&plain);
    let first = std::fs::read_to_string(&log).unwrap();
    let f: Vec<&str> = first.lines().next().unwrap().split(' ').collect();
    assert_eq!(
        logged[0][0],
        f[f.len() - 3].parse::<f64>().unwrap(),
        "t = the timestamp"
    );
    assert!((logged[0][1] - f[182].parse::<f64>().unwrap()).abs() < 1e-6);

    // Relations that are the log's own motions: the log's poses score zero.
    let mut rel = String::new();
    for (a, b) in [(0, 1), (0, 39), (10, 30)] {
        let (p, q) = (&logged[a], &logged[b]);
        let yaw = |r: &Vec<f64>| 2.0 * r[6].atan2(r[7]);
        let (c, s) = (yaw(p).cos(), yaw(p).sin());
        let (dx, dy) = (q[1] - p[1], q[2] - p[2]);
        rel += &format!(
            "{:.6} {:.6} {:.6} {:.6} 0 0 0 {:.6}\n",
            p[0],
            q[0],
            c * dx + s * dy,
            -s * dx + c * dy,
            yaw(q) - yaw(p)
        );
    }
    let rel_path = dir.path().join("r.relations");
    std::fs::write(&rel_path, &rel).unwrap();
    let o = conegrid(&["score-poses", &s(&rel_path), &s(&plain), "--json"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["relations"], 3);
    assert!(v["translation_m"]["max"].as_f64().unwrap() < 1e-5, "{v}");
    let o = conegrid(&["score-poses", &s(&rel_path), &s(&tum)]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stdout).starts_with("3 relations: translation "));

    // A bad line is named, file and line.
    std::fs::write(&rel_path, format!("{rel}1 2 3\n")).unwrap();
    let o = conegrid(&["score-poses", &s(&rel_path), &s(&plain)]);
    assert!(!o.status.success());
    let err = text(&o.stderr);
    assert!(
        err.contains("r.relations:4:") && err.contains("expected 8 fields"),
        "{err}"
    );
}

#[test]
fn every_scan_that_falls_back_is_counted_and_explained() {
    let dir = tempfile::tempdir().unwrap();
    let log = intel_slice(dir.path(), 20);
    // Scan 5 sees nothing: every reading a no-return.
    let text_log = std::fs::read_to_string(&log).unwrap();
    let mut lines: Vec<String> = text_log.lines().map(str::to_string).collect();
    let mut f: Vec<String> = lines[5].split(' ').map(str::to_string).collect();
    let n: usize = f[1].parse().unwrap();
    for r in &mut f[2..2 + n] {
        *r = "81.91".into();
    }
    lines[5] = f.join(" ");
    std::fs::write(&log, lines.join("\n") + "\n").unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let out = dir.path().join("m");
    let o = conegrid(&[
        "map",
        &s(&log),
        "--out",
        &s(&out),
        "-q",
        "--match",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let fell_back = v["matching"]["fell_back"].as_u64().unwrap();
    let listed = v["fallbacks"].as_array().unwrap();
    assert_eq!(listed.len() as u64, fell_back, "{v}");
    let reason_of = |scan: u64| {
        listed
            .iter()
            .find(|f| f["scan"] == scan)
            .map(|f| f["reason"].as_str().unwrap().to_string())
    };
    assert_eq!(reason_of(0).as_deref(), Some("empty_map"), "{v}");
    assert_eq!(reason_of(5).as_deref(), Some("no_points"), "{v}");
    for f in listed {
        assert!(f["min_score"].as_f64().unwrap() > 0.0, "{f}");
        assert!(f["window_m"].as_f64().unwrap() > 0.0, "{f}");
    }
    // The paragraph says so too.
    let o = conegrid(&["map", &s(&log), "--out", &s(&out), "-q", "--match"]);
    let said = text(&o.stdout);
    assert!(
        said.contains("with no points to match") && said.contains("scan 5"),
        "{said}"
    );
}
