//! The live view (`conegrid map --foxglove`, `--mcap-out`) against independent clients:
//! Foxglove's own WebSocket client (`@foxglove/ws-protocol`, run by Node.js,
//! tests/foxglove/check_live_map.js) subscribes on loopback and decodes the map with the
//! schema the server advertised, and the MCAP recording is read back by the Python `mcap`
//! package with its protobuf and ROS 2 decoders (tests/foxglove/check_mcap.py). Both
//! compare what they decoded with the offline map of the same log, bit for bit.
//!
//! The peers are stock packages: where Node.js, the npm packages (`npm ci` in
//! tests/foxglove) or the Python packages are missing, a test says `skipped: ...`, unless
//! `CONEGRID_REQUIRE_PEERS=1` (set by `.ci/run`), which makes that a failure.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

const LOG: &str = "data/intel-corrected.log.gz";

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Whether a missing peer skips (the default) or fails (`CONEGRID_REQUIRE_PEERS=1`).
fn skip_or_fail(test: &str, why: &str) {
    if std::env::var("CONEGRID_REQUIRE_PEERS").as_deref() == Ok("1") {
        panic!("{test}: CONEGRID_REQUIRE_PEERS=1 but {why}");
    }
    println!("skipped: {test}: {why}");
}

/// The interpreter the Python peers run in: `CONEGRID_PYTHON`, else `python3`.
fn python() -> String {
    std::env::var("CONEGRID_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

/// `conegrid map LOG --out PREFIX --quiet` with `extra` flags; the child, stderr piped.
fn spawn_map(prefix: &Path, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_conegrid"))
        .current_dir(root())
        .args(["map", LOG, "--backend", "cpu", "--quiet", "--out"])
        .arg(prefix)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the conegrid binary runs")
}

/// The offline map of the log, without any view: the `.npy` both peers compare with.
fn offline_npy(dir: &Path) -> PathBuf {
    let prefix = dir.join("offline");
    let out = spawn_map(&prefix, &[]).wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    prefix.with_extension("npy")
}

#[test]
fn foxglove_client_decodes_the_live_map_equal_to_the_offline_one() {
    let test = "foxglove_client_decodes_the_live_map_equal_to_the_offline_one";
    let client_dir = root().join("tests/foxglove");
    if Command::new("node").arg("--version").output().is_err() {
        return skip_or_fail(test, "node is not installed");
    }
    if !client_dir
        .join("node_modules/@foxglove/ws-protocol")
        .is_dir()
    {
        return skip_or_fail(test, "run `npm ci` in tests/foxglove first");
    }
    let dir = tempfile::tempdir().unwrap();
    let expected = offline_npy(dir.path());
    // Port 0: the server takes a free port and says which; it lingers after mapping so
    // that the client sees the finished map.
    let mut map = spawn_map(
        &dir.path().join("live"),
        &["--foxglove", "127.0.0.1:0", "--foxglove-linger", "120"],
    );
    let mut stderr = BufReader::new(map.stderr.take().unwrap());
    let mut line = String::new();
    let url = loop {
        line.clear();
        if stderr.read_line(&mut line).unwrap() == 0 {
            let _ = map.kill();
            panic!("conegrid map ended without saying where it serves");
        }
        if let Some(at) = line.find("ws://") {
            break line[at..].trim().to_string();
        }
    };
    let client = Command::new("node")
        .current_dir(&client_dir)
        .args(["check_live_map.js", &url])
        .arg(&expected)
        .arg("100")
        .output()
        .unwrap();
    let _ = map.kill();
    let _ = map.wait();
    assert!(
        client.status.success(),
        "the Foxglove client: {}{}",
        String::from_utf8_lossy(&client.stdout),
        String::from_utf8_lossy(&client.stderr)
    );
    let said = String::from_utf8_lossy(&client.stdout);
    assert!(said.contains("equal the offline map"), "{said}");
}

/// Whether the Python that reads recordings back (tests/foxglove/check_mcap.py) has its
/// packages; if not, says why `test` skips (a failure with `CONEGRID_REQUIRE_PEERS=1`).
pub(crate) fn mcap_reader_or_skip(test: &str) -> bool {
    let probe = Command::new(python())
        .args(["-c", "import mcap, mcap_protobuf, mcap_ros2, numpy"])
        .output();
    if probe.is_ok_and(|o| o.status.success()) {
        return true;
    }
    skip_or_fail(
        test,
        "the Python packages mcap, mcap-protobuf-support, mcap-ros2-support and numpy are missing",
    );
    false
}

#[test]
fn mcap_recording_read_back_by_the_mcap_package_equals_the_offline_map() {
    let test = "mcap_recording_read_back_by_the_mcap_package_equals_the_offline_map";
    if !mcap_reader_or_skip(test) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let expected = offline_npy(dir.path());
    let recording = dir.path().join("run.mcap");
    let costmap = dir.path().join("costs");
    let out = spawn_map(
        &dir.path().join("recorded"),
        &[
            "--mcap-out",
            recording.to_str().unwrap(),
            "--costmap-out",
            costmap.to_str().unwrap(),
        ],
    )
    .wait_with_output()
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The recording is renamed into place whole: no temporary is left beside it.
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // The view changes nothing in the map files.
    assert_eq!(
        std::fs::read(dir.path().join("recorded.npy")).unwrap(),
        std::fs::read(&expected).unwrap()
    );
    // The costmap `--costmap-out` writes is the one the view showed.
    let check = Command::new(python())
        .arg(root().join("tests/foxglove/check_mcap.py"))
        .arg(&recording)
        .arg(&expected)
        .arg("/map/grid,/map,/pose,/trajectory,/scan,/progress,/costmap")
        .arg(dir.path().join("costs.costmap.npy"))
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "check_mcap.py: {}{}",
        String::from_utf8_lossy(&check.stdout),
        String::from_utf8_lossy(&check.stderr)
    );
}

/// Reads `recording` back with tests/foxglove/check_mcap.py: its last map must equal
/// `npy`, and `topics` (comma-separated; default: those of `map` on scans) have messages;
/// `costmap` is the script's fourth argument (a `.costmap.npy`, or `live`).
pub(crate) fn assert_recording_ends_with(
    recording: &Path,
    npy: &Path,
    topics: Option<&str>,
    costmap: Option<&str>,
) {
    let check = Command::new(python())
        .arg(root().join("tests/foxglove/check_mcap.py"))
        .arg(recording)
        .arg(npy)
        .arg(topics.unwrap_or("/map/grid,/map,/pose,/trajectory,/scan,/progress"))
        .args(costmap)
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "check_mcap.py: {}{}",
        String::from_utf8_lossy(&check.stdout),
        String::from_utf8_lossy(&check.stderr)
    );
}

#[test]
fn a_recording_into_a_missing_directory_fails_before_mapping() {
    let dir = tempfile::tempdir().unwrap();
    let out = spawn_map(
        &dir.path().join("map"),
        &[
            "--mcap-out",
            dir.path().join("no/such/dir/run.mcap").to_str().unwrap(),
        ],
    )
    .wait_with_output()
    .unwrap();
    assert!(!out.status.success());
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(text.contains("no/such/dir"), "{text}");
    assert!(
        !dir.path().join("map.npy").exists(),
        "nothing is mapped or written"
    );
}

#[test]
fn a_bad_foxglove_address_names_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    for bad in ["localhost", "127.0.0.1:99999", ":8765"] {
        let out = spawn_map(&dir.path().join("map"), &["--foxglove", bad])
            .wait_with_output()
            .unwrap();
        assert!(!out.status.success(), "{bad}");
        let text = String::from_utf8_lossy(&out.stderr);
        assert!(
            text.contains("--foxglove must be HOST:PORT"),
            "{bad}: {text}"
        );
    }
}
