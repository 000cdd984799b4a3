"""The Python module against the command line: the same log gives the same cells, bit
for bit, on the CPU and on the GPU (lavapipe in CI), and bad arguments raise exceptions
that name them."""

import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import conegrid

ROOT = pathlib.Path(__file__).resolve().parents[2]
LOG = ROOT / "data" / "intel-corrected.log.gz"
BAG = ROOT / "tests/fixtures/rosbag2/turtlebot60_sqlite3"


def cli():
    """The `conegrid` binary scripts/test built (CONEGRID_BIN overrides)."""
    target = os.environ.get("CARGO_TARGET_DIR", str(ROOT / "target"))
    path = pathlib.Path(os.environ.get("CONEGRID_BIN", f"{target}/debug/conegrid"))
    assert path.is_file(), f"{path} is missing: build it with cargo build --features cli"
    return str(path)


def cli_map(source, prefix, *flags):
    subprocess.run([cli(), "map", str(source), "--out", str(prefix), "--quiet", *flags],
                   check=True, stdout=subprocess.DEVNULL)
    return np.load(f"{prefix}.npy")


def mapper_on(backend, **options):
    """A mapper on `backend`; the GPU leg skips without an adapter, unless CI requires
    one (CONEGRID_REQUIRE_GPU=1)."""
    try:
        return conegrid.Mapper(backend=backend, **options)
    except RuntimeError as e:
        if backend == "gpu" and os.environ.get("CONEGRID_REQUIRE_GPU") != "1":
            pytest.skip(f"skipped: no GPU adapter ({e})")
        raise


@pytest.mark.parametrize("backend", ["cpu", "gpu"])
def test_log_map_equals_the_cli_npy_bit_for_bit(tmp_path, backend):
    expected = cli_map(LOG, tmp_path / "cli", "--backend", backend)
    mapper = mapper_on(backend)
    mapper.insert_log(LOG)
    cells = mapper.log_odds()
    assert cells.dtype == np.int32 and cells.flags.c_contiguous
    assert cells.shape == expected.shape
    assert np.array_equal(cells, expected)
    # save() writes the very files `map --out` does.
    written = mapper.save(tmp_path / "py")
    for suffix in [".pgm", ".yaml", ".png", ".npy", ".state.json"]:
        ours = (tmp_path / f"py{suffix}").read_bytes()
        theirs = (tmp_path / f"cli{suffix}").read_bytes()
        if suffix == ".yaml":  # names its own image file
            ours = ours.replace(b"py.pgm", b"cli.pgm")
        assert ours == theirs, suffix
    assert pathlib.Path(written["npy"]) == tmp_path / "py.npy"


def test_scans_one_at_a_time_give_the_batched_map():
    batched = conegrid.Mapper(backend="cpu")
    batched.insert_log(LOG)
    streamed = conegrid.Mapper(backend="cpu")
    scans = conegrid.read_log(LOG)
    for scan in scans:
        streamed.insert_scan(**scan)
    assert np.array_equal(streamed.log_odds(), batched.log_odds())
    assert streamed.stats() == batched.stats()
    assert streamed.poses().shape == (len(scans), 3)


@pytest.mark.parametrize("backend", ["cpu", "gpu"])
def test_bag_map_equals_the_cli(tmp_path, backend):
    expected = cli_map(BAG, tmp_path / "cli", "--backend", backend)
    bag = conegrid.read_bag(BAG)
    mapper = mapper_on(backend, sensor=bag)
    mapper.insert_log(bag)
    assert np.array_equal(mapper.log_odds(), expected)
    # The bag path directly, and its scans from numpy, give the same cells.
    again = conegrid.Mapper(sensor=bag, backend="cpu")
    for scan in bag.scans():
        again.insert_scan(**scan)
    assert np.array_equal(again.log_odds(), expected)


def test_views_agree_with_the_log_odds():
    mapper = conegrid.Mapper(backend="cpu")
    mapper.insert_log(LOG)
    cells, p, occ = mapper.log_odds(), mapper.probability(), mapper.occupancy()
    unknown = cells == conegrid.UNKNOWN
    assert p.dtype == np.float32 and occ.dtype == np.int8
    assert np.isnan(p[unknown]).all() and not np.isnan(p[~unknown]).any()
    assert (occ[unknown] == -1).all() and ((occ[~unknown] >= 0) & (occ[~unknown] <= 100)).all()
    # cell_at and read_region read the same cells as the raster.
    cx, cy = mapper.origin_cell
    height, width = cells.shape
    region = mapper.read_region(cx, cy, width, height)
    assert np.array_equal(region, cells)
    x0, y0 = mapper.origin
    row, column = np.argwhere(~unknown)[0]
    x = x0 + (column + 0.5) * mapper.resolution
    y = y0 + (height - 1 - row + 0.5) * mapper.resolution
    assert mapper.cell_at(x, y) == cells[row, column]
    assert mapper.cell_at(1e4, 1e4) is None
    tiles = mapper.take_changed_tiles()
    assert len(tiles) > 0 and mapper.take_changed_tiles() == []


def test_matching_reports_its_poses():
    mapper = conegrid.Mapper(backend="cpu", matching=True)
    scans = conegrid.read_log(LOG)[:40]
    for scan in scans:
        mapper.insert_scan(**scan)
    poses = mapper.poses()
    assert poses.shape == (40, 3) and np.isfinite(poses).all()


def test_clouds_go_in_from_numpy():
    mapper = conegrid.Mapper(backend="cpu")
    angles = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    # A sensor 0.5 m up in a round room of radius 5 m: wall points at three heights,
    # floor points for the ground estimate.
    wall = [np.stack([5 * np.cos(angles), 5 * np.sin(angles), np.full_like(angles, z)], axis=1)
            for z in (0.0, 0.5, 1.0)]
    radii = np.repeat(np.linspace(1, 4, 30), len(angles))
    around = np.tile(angles, 30)
    floor = np.stack([radii * np.cos(around), radii * np.sin(around),
                      np.full_like(radii, -0.5)], axis=1)
    points = np.concatenate(wall + [floor]).astype(np.float32)
    pose = np.eye(4)
    pose[2, 3] = 0.5
    mapper.insert_cloud(points, pose)
    assert mapper.stats()["scans"] == 1
    assert mapper.cell_at(5.0, 0.0) > 0 > mapper.cell_at(2.0, 0.0)


RANGES = np.full(180, 2.0, dtype=np.float32)


@pytest.mark.parametrize("call, kind, words", [
    (lambda m: m.insert_scan(RANGES.astype(np.float64), (0, 0, 0)), TypeError,
     ["ranges", "float32", "float64"]),
    (lambda m: m.insert_scan(RANGES.reshape(2, 90), (0, 0, 0)), TypeError, ["ranges", "1-D"]),
    (lambda m: m.insert_scan([2.0] * 180, (0, 0, 0)), TypeError, ["ranges", "list"]),
    (lambda m: m.insert_scan(RANGES, (0, float("nan"), 0)), ValueError, ["pose", "finite"]),
    (lambda m: m.insert_scan(RANGES, (0, 0)), ValueError, ["pose", "three"]),
    (lambda m: m.insert_scan(RANGES, (0, 0, 0), angle_min=0.0), ValueError, ["angle_increment"]),
    (lambda m: m.insert_scan(RANGES, (0, 0, 0), time=float("inf")), ValueError, ["time"]),
    (lambda m: m.insert_scan(RANGES, (0, 0, 0), sensor=3), ValueError, ["sensor 3"]),
    (lambda m: m.insert_cloud(np.zeros((4, 2), np.float32), np.eye(4)), ValueError,
     ["points", "N×3"]),
    (lambda m: m.insert_cloud(np.zeros((4, 3), np.float32), np.eye(3)), ValueError, ["pose"]),
    (lambda m: m.insert_cloud(np.zeros((4, 3), np.float32), 2 * np.eye(4)), ValueError,
     ["pose"]),
    (lambda m: m.insert_log("/nonexistent/x.log"), OSError, ["/nonexistent/x.log"]),
    (lambda m: m.insert_log(BAG), ValueError, ["sensors", "read_bag"]),
    (lambda m: m.save("/nonexistent/dir/map"), Exception, ["/nonexistent/dir"]),
])
def test_bad_arguments_raise_clear_exceptions(call, kind, words):
    mapper = conegrid.Mapper(backend="cpu")
    with pytest.raises(kind) as raised:
        call(mapper)
    for w in words:
        assert w in str(raised.value), (w, str(raised.value))


@pytest.mark.parametrize("options, words", [
    ({"backend": "tpu"}, ["backend", "tpu"]),
    ({"resolution": -1.0}, ["resolution"]),
    ({"resolution": float("nan")}, ["resolution"]),
    ({"sensor": "nosuchpreset"}, ["nosuchpreset"]),
    ({"p_hit": 1.5}, ["1.5"]),
    ({"fusion": "avg"}, ["fusion", "avg"]),
    ({"window": (-1.0, 5.0)}, ["window"]),
    ({"batch": 0}, ["batch"]),
    ({"occupied_threshold": 1.0}, ["occupied_threshold"]),
])
def test_bad_settings_raise_value_errors(options, words):
    with pytest.raises(ValueError) as raised:
        conegrid.Mapper(**options)
    for w in words:
        assert w in str(raised.value), (w, str(raised.value))


def test_unknown_keyword_is_a_type_error():
    with pytest.raises(TypeError, match="resolutoin"):
        conegrid.Mapper(resolutoin=0.1)


def test_empty_map_cannot_be_saved(tmp_path):
    with pytest.raises(ValueError, match="empty"):
        conegrid.Mapper(backend="cpu").save(tmp_path / "empty")


def test_the_docs_example_runs_and_is_the_one_shown():
    example = ROOT / "python/examples/map_log.py"
    docs = (ROOT / "docs/python.md").read_text()
    assert example.read_text().strip() in docs
    out = subprocess.run([sys.executable, str(example), str(LOG)], check=True,
                         capture_output=True, text=True, cwd=ROOT).stdout
    assert "910 scans" in out
