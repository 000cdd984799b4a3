//! Mutation fuzzing of every parser and file reader, on stable Rust.
//!
//! Each target starts from real inputs (the files in `data/`, `worlds/` and
//! `tests/fixtures/`, or files conegrid itself writes), mutates them (bit flips, bytes set
//! to boundary values, truncation, deleted and duplicated ranges and lines, splices from
//! other seeds, numbers in text swapped for extremes, integers in binary overwritten with
//! extremes, inserted noise; one to four at a time) and hands each case to the reader.
//! Every case must:
//!
//! - not panic (the case runs under `catch_unwind`);
//! - not allocate without bound: a counting global allocator refuses any single request
//!   above [`HARD_LIMIT`] (the process then aborts, loudly) and each case's peak of live
//!   bytes on its thread must stay under [`CASE_MEMORY_LIMIT`];
//! - when it fails, fail with an error that names the input (its file name, or for
//!   in-memory messages the field and a byte offset inside the message).
//!
//! `cargo test --all-features --test it fuzz::` is the short pass CI runs ([`DEFAULT_CASES`] cases per
//! target). The long pass, 10⁵ cases per target:
//!
//! ```text
//! CONEGRID_FUZZ_CASES=100000 cargo test --all-features --test it fuzz:: -- --nocapture
//! ```
//!
//! `CONEGRID_FUZZ_SEED=N` starts another sequence of cases; `CONEGRID_FUZZ_CASE=K` runs
//! only case `K` of it (to reproduce a finding). A finding's input is saved under
//! `target/fuzz-findings/`, named by target and case.
//!
//! A new reader gets a target here: a `#[test]` that collects seeds (small real files) and
//! calls [`fuzz`] with a check that writes the case where the reader looks and runs it,
//! returning `Err` only for what is a bug (an error that does not name the input, an
//! impossible value); panics and allocations are caught by the harness.

use conegrid::io::{self, LogFormat, ReadOptions};
use conegrid::sensor::Robot;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

/// Cases per target in the short pass.
const DEFAULT_CASES: u64 = 150;
/// A single allocation above this is refused (the process aborts with the size).
const HARD_LIMIT: usize = 1 << 30;
/// The most live memory one case may reach on its thread. The inputs are at most a few
/// hundred kB; the largest buffers a reader may legitimately take for them are the MCAP
/// reader's record limit (64 MiB) and its 1 MiB read buffer.
const CASE_MEMORY_LIMIT: i64 = 256 << 20;

// ---------------------------------------------------------------------------------------
// Counting allocator

struct Counting;

thread_local! {
    static LIVE: Cell<i64> = const { Cell::new(0) };
    static PEAK: Cell<i64> = const { Cell::new(0) };
    /// The case this thread is running, for the message of a refused allocation.
    static CASE: Cell<u64> = const { Cell::new(u64::MAX) };
}

/// Says which case asked for `size` bytes, without allocating (the process is about to
/// abort with Rust's "memory allocation failed").
fn report_refusal(size: usize) {
    use std::io::Write;
    let case = CASE.try_with(Cell::get).unwrap_or(u64::MAX);
    let mut buf = [0u8; 200];
    let mut cursor = std::io::Cursor::new(&mut buf[..]);
    let _ = writeln!(
        cursor,
        "fuzz: case {case} asked for {size} bytes at once (more than {HARD_LIMIT}); rerun it \
         alone with CONEGRID_FUZZ_CASE={case} to save its input"
    );
    let n = cursor.position() as usize;
    let _ = std::io::stderr().write_all(&buf[..n]);
}

fn note_alloc(size: usize) {
    let _ = LIVE.try_with(|live| {
        let now = live.get() + size as i64;
        live.set(now);
        let _ = PEAK.try_with(|peak| peak.set(peak.get().max(now)));
    });
}

fn note_free(size: usize) {
    let _ = LIVE.try_with(|live| live.set(live.get() - size as i64));
}

// SAFETY: every call is forwarded to `System` unchanged, or refused with a null pointer,
// which the `GlobalAlloc` contract allows.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > HARD_LIMIT {
            report_refusal(layout.size());
            return std::ptr::null_mut();
        }
        note_alloc(layout.size());
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > HARD_LIMIT {
            report_refusal(layout.size());
            return std::ptr::null_mut();
        }
        note_alloc(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note_free(layout.size());
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > HARD_LIMIT {
            report_refusal(new_size);
            return std::ptr::null_mut();
        }
        note_free(layout.size());
        note_alloc(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f` and returns its result with the peak of live bytes it added on this thread.
fn measured<T>(f: impl FnOnce() -> T) -> (T, i64) {
    let start = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(start));
    let out = f();
    (out, PEAK.with(Cell::get) - start)
}

// ---------------------------------------------------------------------------------------
// Mutation

/// splitmix64: small, fast, and the same everywhere, so a case number reproduces a case.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n` > 0).
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }

    fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }
}

/// Numbers a text field may be swapped for: limits of the integer types, float extremes
/// and non-finite spellings.
const TEXT_NUMBERS: &[&str] = &[
    "0",
    "-0",
    "-1",
    "1",
    "0.0",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "127",
    "255",
    "256",
    "65535",
    "2147483647",
    "-2147483648",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "18446744073709551615",
    "18446744073709551616",
    "1000000000",
    "99999999999999999999999999",
    "0.000000001",
];

/// Integers a binary field may be overwritten with.
const BINARY_NUMBERS: &[u64] = &[
    0,
    1,
    2,
    0x7f,
    0x80,
    0xff,
    0x7fff,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_fffe,
    0xffff_ffff,
    0x1000_0000,
    0x7fff_ffff_ffff_ffff,
    0xffff_ffff_ffff_ffff,
];

const BYTES: &[u8] = b"\x00\x01\x7f\x80\xff\n\r\t #-.09eE:[]\"=,";

/// One to four mutations of `seed`; `others` are the target's seeds, for splicing.
fn mutate(rng: &mut Rng, seed: &[u8], others: &[&[u8]]) -> Vec<u8> {
    let mut v = seed.to_vec();
    let max_len = seed.len() * 2 + 4096;
    for _ in 0..1 + rng.below(4) {
        let at = if v.is_empty() { 0 } else { rng.below(v.len()) };
        match rng.below(10) {
            0 if !v.is_empty() => v[at] ^= 1 << rng.below(8),
            1 if !v.is_empty() => v[at] = *rng.pick(BYTES),
            2 => v.truncate(at),
            3 if !v.is_empty() => {
                let end = (at + 1 + rng.below(64)).min(v.len());
                v.drain(at..end);
            }
            4 => duplicate_line_or_range(rng, &mut v, at),
            5 => {
                let other = *rng.pick(others);
                if !other.is_empty() {
                    let from = rng.below(other.len());
                    let end = (from + 1 + rng.below(512)).min(other.len());
                    let cut = (at + rng.below(512)).min(v.len());
                    v.splice(at..cut, other[from..end].iter().copied());
                }
            }
            6 => swap_text_number(rng, &mut v, at),
            7 if !v.is_empty() => {
                let value = *rng.pick(BINARY_NUMBERS);
                let width = *rng.pick(&[1usize, 2, 4, 8]);
                let bytes = if rng.below(2) == 0 {
                    value.to_le_bytes()
                } else {
                    value.to_be_bytes()
                };
                let bytes = if rng.below(2) == 0 {
                    &bytes[..width]
                } else {
                    &bytes[8 - width..]
                };
                for (k, b) in bytes.iter().enumerate() {
                    if let Some(slot) = v.get_mut(at + k) {
                        *slot = *b;
                    }
                }
            }
            _ => {
                let noise: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
                v.splice(at..at, noise);
            }
        }
        v.truncate(max_len);
    }
    v
}

/// Repeats the line around `at` (text), or a range of up to 256 bytes (binary).
fn duplicate_line_or_range(rng: &mut Rng, v: &mut Vec<u8>, at: usize) {
    if v.is_empty() {
        return;
    }
    let (start, end) = if rng.below(2) == 0 {
        let start = v[..at]
            .iter()
            .rposition(|&b| b == b'\n')
            .map_or(0, |p| p + 1);
        let end = v[at..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(v.len(), |p| at + p + 1);
        (start, end)
    } else {
        (at, (at + 1 + rng.below(256)).min(v.len()))
    };
    let copy = v[start..end].to_vec();
    let times = 1 + rng.below(3);
    for _ in 0..times {
        v.splice(end..end, copy.iter().copied());
    }
}

/// Replaces the number nearest after `at` (a run of digits, signs, dots and exponents)
/// with one of [`TEXT_NUMBERS`].
fn swap_text_number(rng: &mut Rng, v: &mut Vec<u8>, at: usize) {
    let Some(start) = v[at..].iter().position(u8::is_ascii_digit).map(|p| at + p) else {
        return;
    };
    let is_num = |b: &u8| b.is_ascii_digit() || matches!(b, b'.' | b'-' | b'+' | b'e' | b'E');
    let start = v[..start]
        .iter()
        .rposition(|b| !is_num(b))
        .map_or(0, |p| p + 1);
    let end = v[start..]
        .iter()
        .position(|b| !is_num(b))
        .map_or(v.len(), |p| start + p);
    let new = rng.pick(TEXT_NUMBERS).as_bytes().to_vec();
    v.splice(start..end, new);
}

// ---------------------------------------------------------------------------------------
// The harness

fn env_u64(name: &str) -> Option<u64> {
    let value = std::env::var(name).ok()?;
    Some(
        value
            .parse()
            .unwrap_or_else(|_| panic!("{name}={value:?} is not a number")),
    )
}

fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(no message)".into())
}

/// Runs `check` on every seed as it is, then on `CONEGRID_FUZZ_CASES` mutated cases, and
/// fails listing the findings: panics, allocations past [`CASE_MEMORY_LIMIT`], and the
/// `Err`s of `check` (a bug it saw, such as an error that does not name the input).
fn fuzz(target: &str, seeds: &[(String, Vec<u8>)], check: impl Fn(&[u8]) -> Result<(), String>) {
    assert!(!seeds.is_empty(), "{target}: no seeds");
    let cases = env_u64("CONEGRID_FUZZ_CASES").unwrap_or(DEFAULT_CASES);
    let base = env_u64("CONEGRID_FUZZ_SEED").unwrap_or(0x636f_6e65_6772_6964);
    let only = env_u64("CONEGRID_FUZZ_CASE");
    let others: Vec<&[u8]> = seeds.iter().map(|(_, b)| b.as_slice()).collect();
    // The target name goes into the sequence, so targets do not share their mutations.
    let salt = target
        .bytes()
        .fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));

    let mut findings: Vec<String> = Vec::new();
    let mut found = 0u64;
    let findings_dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("../fuzz-findings");
    let save = |label: &str, input: &[u8]| {
        let saved = findings_dir.join(format!("{target}-{label}.bin"));
        let _ = std::fs::create_dir_all(&findings_dir);
        let _ = std::fs::write(&saved, input);
        saved
    };
    let mut run = |label: String, input: &[u8]| {
        if only.is_some() {
            // Saved first: the case may abort the process.
            save(&label, input);
        }
        let (outcome, peak) = measured(|| catch_unwind(AssertUnwindSafe(|| check(input))));
        let problem = match outcome {
            Err(payload) => Some(format!("panicked: {}", panic_text(&*payload))),
            Ok(Err(bug)) => Some(bug),
            Ok(Ok(())) if peak > CASE_MEMORY_LIMIT => Some(format!(
                "allocated {peak} bytes live for a {}-byte input",
                input.len()
            )),
            Ok(Ok(())) => None,
        };
        if let Some(problem) = problem {
            found += 1;
            let saved = save(&label, input);
            if findings.len() < 10 {
                findings.push(format!("{label}: {problem} (input: {})", saved.display()));
            }
        }
    };
    if only.is_none() {
        for (name, bytes) in seeds {
            run(format!("seed-{name}"), bytes);
        }
    }
    let range = match only {
        Some(k) => k..k + 1,
        None => 0..cases,
    };
    let ran = range.end - range.start;
    for case in range {
        let mut rng = Rng(base ^ salt ^ case.wrapping_mul(0x2545_f491_4f6c_dd1d));
        let seed = rng.below(seeds.len());
        let input = mutate(&mut rng, &seeds[seed].1, &others);
        CASE.with(|c| c.set(case));
        run(format!("case-{case}"), &input);
        CASE.with(|c| c.set(u64::MAX));
    }
    println!(
        "fuzz {target}: {} seeds and {ran} cases (sequence {base}), {found} findings",
        seeds.len()
    );
    assert!(
        findings.is_empty(),
        "fuzz {target}: {found} findings, the first:\n  {}",
        findings.join("\n  ")
    );
}

/// Fails unless `error` names `file` (by its file name, which every message carries).
fn names(file: &Path, error: &dyn std::fmt::Display) -> Result<(), String> {
    let text = error.to_string();
    let name = file.file_name().unwrap().to_string_lossy();
    if text.contains(&*name) {
        Ok(())
    } else {
        Err(format!("the error does not name {name}: {text}"))
    }
}

/// Fails unless `error` names one of `files` by its whole path.
fn names_any(files: &[&Path], error: &dyn std::fmt::Display) -> Result<(), String> {
    let text = error.to_string();
    if files.iter().any(|f| text.contains(&*f.to_string_lossy())) {
        Ok(())
    } else {
        Err(format!("the error names none of {files:?}: {text}"))
    }
}

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// A target's seeds: a name for each (to label findings) and its bytes.
type Seeds = Vec<(String, Vec<u8>)>;

fn seed_file(path: &str) -> (String, Vec<u8>) {
    let name = Path::new(path)
        .file_name()
        .unwrap()
        .to_string_lossy()
        .into_owned();
    (name, std::fs::read(repo(path)).unwrap())
}

/// The files directly in `dir` whose names end with `suffix` and not with `but_not`.
fn seed_files(dir: &str, suffix: &str, but_not: &str) -> Seeds {
    let mut names: Vec<String> = std::fs::read_dir(repo(dir))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(suffix) && (but_not.is_empty() || !n.ends_with(but_not)))
        .collect();
    names.sort();
    names
        .iter()
        .map(|n| seed_file(&format!("{dir}/{n}")))
        .collect()
}

// ---------------------------------------------------------------------------------------
// Text logs

/// The Intel log's header and `lines` lines from where its scans start (line 175; ODOM
/// and NEFF lines come between its FLASER lines), uncompressed.
fn intel_head(lines: usize) -> Vec<u8> {
    use std::io::Read;
    let gz = std::fs::read(repo("data/intel-corrected.log.gz")).unwrap();
    let mut text = Vec::new();
    flate2::read::GzDecoder::new(&gz[..])
        .take(1 << 20)
        .read_to_end(&mut text)
        .unwrap();
    let all: Vec<&[u8]> = text.split_inclusive(|&b| b == b'\n').collect();
    let mut out: Vec<u8> = all[..4].concat();
    out.extend(all[170..170 + lines].concat());
    out
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(bytes).unwrap();
    gz.finish().unwrap()
}

/// Parses `input` as a log named `name`; an error must name it.
fn check_log(name: &Path, input: &[u8], sensors: &[String]) -> Result<(), String> {
    for skip_bad_lines in [false, true] {
        let mut opts = ReadOptions::default();
        opts.skip_bad_lines = skip_bad_lines;
        match io::parse_log(name, input, sensors, &opts) {
            Ok(log) => {
                if log.scans.len() != log.origins.len() {
                    return Err(format!(
                        "{} scans but {} line numbers",
                        log.scans.len(),
                        log.origins.len()
                    ));
                }
            }
            Err(e) => names(name, &e)?,
        }
    }
    Ok(())
}

#[test]
fn fuzz_carmen() {
    let head = intel_head(40);
    let seeds = vec![
        ("intel-head.log".to_string(), head.clone()),
        ("intel-head.log.gz".to_string(), gzip(&intel_head(12))),
    ];
    fuzz("carmen", &seeds, |input| {
        check_log(Path::new("logs/intel.log"), input, &[])
    });
}

/// The raw-odometry formats, read as their own format and as whatever the content looks
/// like, seeded from the slices in `data/`.
fn fuzz_raw_odometry(target: &str, file: &str, format: LogFormat, lines: usize) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data")
        .join(file);
    let text = std::fs::read_to_string(&path).unwrap();
    let head: String = text.lines().take(lines).map(|l| format!("{l}\n")).collect();
    let seeds = vec![(file.to_string(), head.into_bytes())];
    let sensors = Robot::preset(format.robot_preset().unwrap_or("lidar"))
        .unwrap()
        .sensors
        .iter()
        .map(|s| s.name.clone())
        .collect::<Vec<_>>();
    let name = Path::new("logs").join(file);
    fuzz(target, &seeds, |input| {
        check_log(&name, input, &sensors)?;
        let mut opts = ReadOptions::default();
        opts.format = Some(format);
        match io::parse_log(&name, input, &sensors, &opts) {
            Ok(_) => Ok(()),
            Err(e) => names(&name, &e),
        }
    });
}

#[test]
fn fuzz_mines_dat() {
    fuzz_raw_odometry(
        "mines-dat",
        "mines-exp2-lines41-80.dat",
        LogFormat::Mines,
        6,
    );
}

#[test]
fn fuzz_wean_lines() {
    fuzz_raw_odometry(
        "wean-lines",
        "wean-robotdata1-head.log",
        LogFormat::Wean,
        12,
    );
}

#[test]
fn fuzz_bigwheel_csv() {
    fuzz_raw_odometry(
        "bigwheel-csv",
        "bigwheel-garden-10-04-20-head.txt",
        LogFormat::BigWheel,
        40,
    );
}

/// PCD files, every encoding (the shipped hall scan's header on a few points, as ascii,
/// binary and binary_compressed seeds): errors name the file.
#[test]
fn fuzz_pcd() {
    let dir = tempfile::tempdir().unwrap();
    let real = std::fs::read(repo("data/balm-hilti-os0-3scans/full000.pcd")).unwrap();
    let header_end = real
        .windows(12)
        .position(|w| w == b"DATA binary\n")
        .map(|i| i + 12)
        .unwrap();
    // The first 50 points of the real scan, as a small binary seed.
    let mut binary = b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 50\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 50\nDATA binary\n".to_vec();
    binary.extend_from_slice(&real[header_end..header_end + 50 * 16]);
    let ascii = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 8\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n1 2 3\n4 5 nan\n-1e3 0 7\n".to_vec();
    // binary_compressed with one LZF literal run: 3 points of x y z, column-wise.
    let mut raw = Vec::new();
    for v in [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0] {
        raw.extend_from_slice(&v.to_le_bytes());
    }
    let mut compressed = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA binary_compressed\n".to_vec();
    compressed.extend_from_slice(&(raw.len() as u32 + 2).to_le_bytes());
    compressed.extend_from_slice(&(raw.len() as u32).to_le_bytes());
    compressed.push(31);
    compressed.extend_from_slice(&raw[..32]);
    compressed.push(3);
    compressed.extend_from_slice(&raw[32..]);
    let seeds = vec![
        ("binary.pcd".to_string(), binary),
        ("ascii.pcd".to_string(), ascii),
        ("compressed.pcd".to_string(), compressed),
    ];
    let file = dir.path().join("case.pcd");
    fuzz("pcd", &seeds, |input| {
        std::fs::write(&file, input).unwrap();
        match conegrid::io::pcd::read_pcd(&file) {
            Ok(_) => Ok(()),
            Err(e) => names(&file, &e),
        }
    });
}

#[test]
fn fuzz_line_format() {
    // The format's documented example, and Intel scans written as lines.
    let mut text = String::from(
        "# t x y theta sensor ranges\n\
         S 0.00 1.20 0.50 0.000 sonar 2.31 1.08 nan 0.95 -\n\
         S 0.10 1.25 0.50 0.010 1 0.42\n\
         \n\
         S 0.20 1.30 0.50 0.020 ir inf\r\n",
    );
    let intel = io::parse_log(
        Path::new("intel"),
        &intel_head(60),
        &[],
        &ReadOptions::default(),
    )
    .unwrap();
    for (i, scan) in intel.scans.iter().take(4).enumerate() {
        text += &format!(
            "S {} {} {} {} sonar",
            i, scan.pose.x, scan.pose.y, scan.pose.theta
        );
        for r in scan.ranges.iter().take(40) {
            match r {
                Some(r) => text += &format!(" {r}"),
                None => text += " -",
            }
        }
        text += "\n";
    }
    let seeds = vec![("lines.txt".to_string(), text.into_bytes())];
    let sensors = vec!["sonar".to_string(), "ir".to_string()];
    fuzz("line-format", &seeds, |input| {
        check_log(Path::new("logs/run.lines"), input, &sensors)
    });
}

// ---------------------------------------------------------------------------------------
// Robot descriptions, worlds and paths

/// A scratch directory per target, removed at the end of the test.
fn scratch() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

#[test]
fn fuzz_robot_toml() {
    let seeds = seed_files("worlds/sensors", ".toml", "");
    let dir = scratch();
    let file = dir.path().join("robot.toml");
    fuzz("robot-toml", &seeds, |input| {
        std::fs::write(&file, input).unwrap();
        match Robot::from_toml_file(&file) {
            Ok(robot) => {
                // A robot that loads must also give its tables: the sizes in it are bounded.
                let mut config = conegrid::MapperConfig::new(robot);
                config.backend = conegrid::BackendChoice::Cpu;
                if let Err(e) = conegrid::Mapper::new(config) {
                    if !matches!(e, conegrid::Error::Config(_)) {
                        return Err(format!("a loaded robot fails to map: {e}"));
                    }
                }
                Ok(())
            }
            Err(e) => names(&file, &e),
        }
    });
}

#[cfg(feature = "sim")]
#[test]
fn fuzz_world_toml() {
    use conegrid::sim::geom::Vec2;
    use conegrid::sim::World;
    let seeds = seed_files("worlds", ".toml", ".path.toml");
    let dir = scratch();
    let file = dir.path().join("world.toml");
    fuzz("world-toml", &seeds, |input| {
        std::fs::write(&file, input).unwrap();
        match World::load(&file) {
            Ok(world) => {
                let _ = world.extent();
                let start = world.start().unwrap_or(Vec2::new(0.0, 0.0));
                let _ = world.cast_ray(start, Vec2::new(1.0, 0.0), 30.0);
                let _ = world.clearance(start);
                Ok(())
            }
            Err(e) => names(&file, &e),
        }
    });
}

#[cfg(feature = "sim")]
#[test]
fn fuzz_path_files() {
    use conegrid::sim::PathSpec;
    let mut seeds = seed_files("worlds", ".path.toml", "");
    seeds.push((
        "square.txt".into(),
        b"# x y\n0 0\n2 0\n2 2\n0 2\n0 0\n".to_vec(),
    ));
    let dir = scratch();
    let toml = dir.path().join("run.path.toml");
    let text = dir.path().join("run.path.txt");
    fuzz("path-files", &seeds, |input| {
        // Every case as both forms: the TOML reader and the point-list reader.
        for file in [&toml, &text] {
            std::fs::write(file, input).unwrap();
            match PathSpec::from_spec(file.to_str().unwrap()) {
                Ok(spec) => {
                    let _ = spec.validate();
                }
                Err(e) => names(file, &e)?,
            }
        }
        Ok(())
    });
}

// ---------------------------------------------------------------------------------------
// Maps: map_server YAML + PGM, and the `.npy` + `state.json` that `--resume` reads

/// A small grid with every class, written by conegrid (P5), and its P2 form.
fn map_server_seeds(dir: &Path) -> (Seeds, Seeds) {
    use conegrid::cell::CellClass;
    use conegrid::io::map_server::{write_trinary, ClassGrid};
    let mut grid = ClassGrid::new(0.05, (-1.0, 0.5), 12, 7, CellClass::Free);
    for i in 0..12 {
        grid.set(i, 0, CellClass::Occupied);
        grid.set(i, 6 - i % 3, CellClass::Unknown);
    }
    let (pgm, yaml) = write_trinary(&dir.join("seed"), &grid).unwrap();
    let yaml_text = std::fs::read_to_string(&yaml)
        .unwrap()
        .replace("seed.pgm", "map.pgm");
    let p5 = std::fs::read(&pgm).unwrap();
    let header = b"P5\n12 7\n255\n".len();
    let mut p2 = String::from("P2\n# the same pixels as text\n12 7\n255\n");
    for row in p5[header..].chunks(12) {
        let row: Vec<String> = row.iter().map(|v| v.to_string()).collect();
        p2 += &row.join(" ");
        p2.push('\n');
    }
    let yamls = vec![
        ("trinary.yaml".to_string(), yaml_text.clone().into_bytes()),
        (
            "raw.yaml".to_string(),
            yaml_text.replace("trinary", "raw").into_bytes(),
        ),
        (
            "scale-negate.yaml".to_string(),
            yaml_text
                .replace("trinary", "scale")
                .replace("negate: 0", "negate: 1")
                .into_bytes(),
        ),
    ];
    let images = vec![
        ("p5.pgm".to_string(), p5),
        ("p2.pgm".to_string(), p2.into_bytes()),
    ];
    (yamls, images)
}

#[test]
fn fuzz_map_yaml_and_pgm() {
    use conegrid::io::map_server::read_map;
    let dir = scratch();
    let (yamls, images) = map_server_seeds(dir.path());
    let yaml = dir.path().join("map.yaml");
    let pgm = dir.path().join("map.pgm");
    // The YAML mutated over a good image, and the image under a good YAML.
    let check = |yaml_bytes: &[u8], image: &[u8]| -> Result<(), String> {
        std::fs::write(&yaml, yaml_bytes).unwrap();
        std::fs::write(&pgm, image).unwrap();
        match read_map(&yaml) {
            Ok(grid) if grid.cells.len() != grid.width * grid.height => Err(format!(
                "{} cells for {} x {}",
                grid.cells.len(),
                grid.width,
                grid.height
            )),
            Ok(_) => Ok(()),
            Err(e) => names_any(&[&yaml, &pgm], &e),
        }
    };
    fuzz("map-yaml", &yamls, |input| check(input, &images[0].1));
    fuzz("map-pgm", &images, |input| check(&yamls[0].1, input));
}

/// The `.npy` and `state.json` of a small map made by the CPU mapper from Intel scans.
fn resume_seed(prefix: &Path) -> conegrid::MapperConfig {
    use conegrid::mapfile::{write_map, Classify};
    let mut config = conegrid::MapperConfig::new(Robot::preset("lidar").unwrap());
    config.backend = conegrid::BackendChoice::Cpu;
    config.resolution = 0.5;
    let mut mapper = conegrid::Mapper::new(config.clone()).unwrap();
    let log = io::parse_log(
        Path::new("intel"),
        &intel_head(60),
        &[],
        &ReadOptions::default(),
    )
    .unwrap();
    mapper.insert(&log.scans).unwrap();
    let raster = mapper.map().unwrap().to_raster();
    let state = mapper.state(&raster);
    write_map(prefix, &raster, &state, &Classify::default()).unwrap();
    config
}

/// Reads the map at `prefix` and resumes a mapper on it; errors must name one of its
/// two files (a changed state may make the `.npy` the one that no longer fits).
fn check_resume(prefix: &Path, config: &conegrid::MapperConfig) -> Result<(), String> {
    let files = conegrid::mapfile::paths(prefix);
    let named = |e: &conegrid::Error| names_any(&[&files.npy, &files.state], e);
    use conegrid::fixed::UNKNOWN;
    match conegrid::mapfile::read_map(prefix) {
        Ok((raster, state)) => {
            let m = state.model;
            if let Some(c) = raster
                .cells
                .iter()
                .find(|&&c| c != UNKNOWN && !(m.clamp_min..=m.clamp_max).contains(&c))
            {
                return Err(format!("read a cell {c} outside the clamps {m:?}"));
            }
            match conegrid::Mapper::resume(config.clone(), &raster, &state, prefix) {
                Ok(_) => Ok(()),
                Err(e @ conegrid::Error::Resume { .. }) => named(&e),
                Err(e) => Err(format!("resuming failed with a non-resume error: {e}")),
            }
        }
        Err(e) => named(&e),
    }
}

#[test]
fn fuzz_npy() {
    let dir = scratch();
    let prefix = dir.path().join("m");
    let config = resume_seed(&prefix);
    let npy = dir.path().join("m.npy");
    let seeds = vec![("m.npy".to_string(), std::fs::read(&npy).unwrap())];
    fuzz("npy", &seeds, |input| {
        std::fs::write(&npy, input).unwrap();
        check_resume(&prefix, &config)
    });
}

#[test]
fn fuzz_state_json() {
    let dir = scratch();
    let prefix = dir.path().join("m");
    let config = resume_seed(&prefix);
    let state = dir.path().join("m.state.json");
    let seeds = vec![("m.state.json".to_string(), std::fs::read(&state).unwrap())];
    fuzz("state-json", &seeds, |input| {
        std::fs::write(&state, input).unwrap();
        check_resume(&prefix, &config)
    });
}

/// A checkpoint of `conegrid ros --checkpoint` (a map whose state holds
/// `last_scan_stamp`), as `ros --resume` reads it: a mutated state must load or be refused
/// naming one of the map's files, and when it loads its stamp is the one written or one
/// the mutation made (any i64 is a stamp), never a panic or a huge allocation.
#[test]
fn fuzz_checkpoint_state() {
    use conegrid::mapfile::{read_map, write_map, Classify};
    let dir = scratch();
    let prefix = dir.path().join("m");
    let config = resume_seed(&prefix);
    let (raster, mut state) = read_map(&prefix).unwrap();
    state.last_scan_stamp = Some(1_700_000_000_123_456_789);
    write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
    let file = dir.path().join("m.state.json");
    let text = std::fs::read(&file).unwrap();
    assert!(String::from_utf8_lossy(&text).contains("\"last_scan_stamp\": 1700000000123456789"));
    let seeds = vec![("m.state.json".to_string(), text)];
    fuzz("checkpoint-state", &seeds, |input| {
        std::fs::write(&file, input).unwrap();
        check_resume(&prefix, &config)
    });
}

/// The commit journal a killed writer leaves (`.PREFIX.pgm.commit`), which
/// `finish_interrupted_write` replays on resume: whatever it says, it errs or renames
/// only the map's own staged temporaries, and a file outside the map's folder that a
/// mutated journal names is never moved.
#[test]
fn fuzz_commit_journal() {
    use conegrid::mapfile::{finish_interrupted_write, paths};
    let dir = scratch();
    let maps = dir.path().join("maps");
    std::fs::create_dir(&maps).unwrap();
    let prefix = maps.join("m");
    let files = paths(&prefix);
    let outside = dir.path().join("precious");
    let journal = maps.join(".m.pgm.commit");
    let staged = |target: &Path| {
        let name = target.file_name().unwrap().to_string_lossy().into_owned();
        maps.join(format!(".{name}.abcdef.tmp"))
    };
    let renames: Vec<(PathBuf, PathBuf)> = [&files.pgm, &files.yaml, &files.npy]
        .into_iter()
        .map(|t| (staged(t), t.clone()))
        .chain([(outside.clone(), files.state.clone())])
        .collect();
    let good = serde_json::json!({ "format": "conegrid-commit", "renames": &renames[..3] });
    let planted = serde_json::json!({ "format": "conegrid-commit", "renames": &renames });
    let seeds = vec![
        (
            "good.commit".to_string(),
            serde_json::to_vec(&good).unwrap(),
        ),
        (
            "planted.commit".to_string(),
            serde_json::to_vec(&planted).unwrap(),
        ),
    ];
    fuzz("commit-journal", &seeds, |input| {
        std::fs::write(&outside, b"keep").unwrap();
        for (tmp, _) in &renames[..3] {
            std::fs::write(tmp, b"staged").unwrap();
        }
        std::fs::write(&journal, input).unwrap();
        let outcome = finish_interrupted_write(&prefix);
        if std::fs::read(&outside).ok().as_deref() != Some(&b"keep"[..]) {
            return Err(format!(
                "a file outside the map's folder was moved ({outcome:?})"
            ));
        }
        for entry in std::fs::read_dir(&maps).unwrap().flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let ours = name.starts_with("m.") || name.starts_with(".m.");
            if !ours {
                return Err(format!("{name} appeared in the map's folder ({outcome:?})"));
            }
        }
        if let Err(e) = &outcome {
            if !e.to_string().contains(".m.pgm.commit") && !e.to_string().contains("maps") {
                return Err(format!(
                    "the error names neither the journal nor a file: {e}"
                ));
            }
        }
        for f in std::fs::read_dir(&maps).unwrap().flatten() {
            let _ = std::fs::remove_file(f.path());
        }
        Ok(())
    });
}

// ---------------------------------------------------------------------------------------
// ROS 2 bags: metadata, sqlite3 and MCAP storage, CDR messages

#[cfg(feature = "bag")]
mod bags {
    use super::*;
    use conegrid::io::bag::{self, BagOptions};

    /// Messages kept in the seed bags: enough for every topic of the ranges fixture to
    /// carry several, few enough for a case to take milliseconds.
    const MESSAGES: usize = 80;

    fn fixture(path: &str) -> PathBuf {
        repo("tests/fixtures/rosbag2").join(path)
    }

    /// Not the default topics, which would also read /sonar_orphan (no tf path, an
    /// error before any scan is placed).
    fn options() -> BagOptions {
        let mut o = BagOptions::default();
        o.range_topics = vec!["/sonar".into(), "/ir_left".into(), "/ir_right".into()];
        o
    }

    /// The first [`MESSAGES`] messages of the ranges fixture, written by the `mcap`
    /// crate (every CRC computed, several chunks) with `compression`.
    fn small_mcap(compression: Option<mcap::Compression>) -> Vec<u8> {
        let src = std::fs::read(fixture("ranges_mcap/ranges_mcap.mcap")).unwrap();
        let mut out = std::io::Cursor::new(Vec::new());
        let mut w = mcap::WriteOptions::new()
            .compression(compression)
            .chunk_size(Some(2048))
            .create(&mut out)
            .unwrap();
        for m in mcap::MessageStream::new(&src).unwrap().take(MESSAGES) {
            w.write(&m.unwrap()).unwrap();
        }
        w.finish().unwrap();
        drop(w);
        out.into_inner()
    }

    /// The ranges sqlite3 fixture cut to its first [`MESSAGES`] messages.
    fn small_db3(dir: &Path) -> Vec<u8> {
        let db = dir.join("seed.db3");
        std::fs::copy(fixture("ranges_sqlite3/ranges_sqlite3.db3"), &db).unwrap();
        let conn = rusqlite::Connection::open(&db).unwrap();
        conn.execute(
            "DELETE FROM messages WHERE id NOT IN (SELECT id FROM messages ORDER BY timestamp, id LIMIT ?1)",
            [MESSAGES as i64],
        )
        .unwrap();
        conn.execute_batch("VACUUM").unwrap();
        drop(conn);
        std::fs::read(&db).unwrap()
    }

    /// Reads the bag at `path` as `conegrid map` and `conegrid bag info` do; errors must
    /// name something under `named` (the bag file or directory).
    fn check_bag(path: &Path, named: &Path) -> Result<(), String> {
        let name = |e: &conegrid::Error| names_any(&[named], e);
        match bag::read_bag(path, &options()) {
            Ok(data) => {
                if data
                    .scans
                    .iter()
                    .any(|s| s.sensor >= data.robot.sensors.len())
                {
                    return Err("a scan names a sensor the robot does not have".into());
                }
            }
            Err(e) => name(&e)?,
        }
        match bag::info(path) {
            Ok(_) => Ok(()),
            Err(e) => name(&e),
        }
    }

    #[test]
    fn fuzz_rosbag2_metadata() {
        let dir = scratch();
        let bag_dir = dir.path().join("bag");
        std::fs::create_dir(&bag_dir).unwrap();
        std::fs::write(bag_dir.join("ranges_mcap.mcap"), small_mcap(None)).unwrap();
        let yaml = bag_dir.join("metadata.yaml");
        let seeds = vec![
            seed_file("tests/fixtures/rosbag2/ranges_mcap/metadata.yaml"),
            seed_file("tests/fixtures/rosbag2/turtlebot60_sqlite3/metadata.yaml"),
        ];
        fuzz("rosbag2-metadata", &seeds, |input| {
            std::fs::write(&yaml, input).unwrap();
            check_bag(&bag_dir, &bag_dir)
        });
    }

    #[test]
    fn fuzz_sqlite3_storage() {
        let dir = scratch();
        let seeds = vec![("ranges.db3".to_string(), small_db3(dir.path()))];
        let file = dir.path().join("bag.db3");
        fuzz("sqlite3-storage", &seeds, |input| {
            std::fs::write(&file, input).unwrap();
            check_bag(&file, &file)
        });
    }

    #[test]
    fn fuzz_mcap_storage() {
        let dir = scratch();
        let seeds = vec![
            ("plain.mcap".to_string(), small_mcap(None)),
            (
                "zstd.mcap".to_string(),
                small_mcap(Some(mcap::Compression::Zstd)),
            ),
            (
                "lz4.mcap".to_string(),
                small_mcap(Some(mcap::Compression::Lz4)),
            ),
        ];
        let file = dir.path().join("bag.mcap");
        fuzz("mcap-storage", &seeds, |input| {
            std::fs::write(&file, input).unwrap();
            check_bag(&file, &file)
        });
    }

    /// A CDR error must point inside the message and say what did not fit.
    fn check_cdr_error(input: &[u8], e: &bag::CdrError) -> Result<(), String> {
        if e.offset > input.len() || e.message.is_empty() {
            return Err(format!(
                "error at byte {} of a {}-byte message: {:?}",
                e.offset,
                input.len(),
                e.message
            ));
        }
        Ok(())
    }

    #[test]
    fn fuzz_cdr_messages() {
        use conegrid::rosmsg::msgs;
        let seeds = seed_files("tests/fixtures/cdr", ".cdr", "");
        fuzz("cdr-messages", &seeds, |input| {
            // Every case through every decoder: a message of one type is garbage to another.
            // The bag reader and the live node (`conegrid ros`) decode with these alone.
            let results = [
                msgs::laser_scan(input).map(|_| ()),
                msgs::range(input).map(|_| ()),
                msgs::odometry(input).map(|_| ()),
                msgs::tf_message(input).map(|_| ()),
                // `conegrid ros` hands a PointCloud2's wire bytes to this decoder, then
                // reads the points out of whatever layout the message claims.
                bag::cloud_msg::point_cloud2(input).map(|c| drop(c.points())),
            ];
            for r in results {
                if let Err(e) = r {
                    check_cdr_error(input, &e)?;
                }
            }
            Ok(())
        });
    }

    /// PointCloud2 messages that decode are read for their points: a layout that does not
    /// add up is an error that names a field or says what is wrong, never a panic or an
    /// allocation the message's own bytes do not back.
    #[test]
    fn fuzz_point_cloud2_layouts() {
        let seeds: Vec<(String, Vec<u8>)> = ["point_cloud2.cdr", "point_cloud2_be.cdr"]
            .iter()
            .map(|f| seed_file(&format!("tests/fixtures/cdr/{f}")))
            .collect();
        fuzz("point-cloud2", &seeds, |input| {
            let Ok(cloud) = bag::cloud_msg::point_cloud2(input) else {
                return Ok(());
            };
            match cloud.points() {
                Ok(points) if points.len() > input.len() => Err(format!(
                    "{} points from a {}-byte message",
                    points.len(),
                    input.len()
                )),
                Err(e) if e.message.is_empty() => Err("an empty layout error".into()),
                _ => Ok(()),
            }
        });
    }
}
