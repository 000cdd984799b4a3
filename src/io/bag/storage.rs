//! Finding a bag's files and streaming their raw messages: rosbag2's two storage plugins.
//!
//! - **sqlite3** (`.db3`): tables `topics(id, name, type, serialization_format, ...)` and
//!   `messages(id, topic_id, timestamp, data)`. Read with the bundled SQLite through
//!   `rusqlite`, opened read-only and `immutable` (bags often sit in read-only places, and
//!   a bag in WAL mode would otherwise need to create `-shm` files next to it). Messages
//!   come in `timestamp` order, as `ros2 bag play` sends them.
//! - **MCAP** (`.mcap`): streamed in file order with the `mcap` crate (chunks compressed
//!   with zstd or lz4 included). Topics and types come from the channel and schema records.
//!   Every CRC the file carries is checked: a chunk's before any of its messages is handed
//!   on, the data section's at its end, the summary section's before its counts are used.
//!   A failed chunk CRC names the chunk and its byte offset. Records come raw from the
//!   crate's sans-io reader and the lengths inside schema and channel records are checked
//!   against the record before the crate parses them, so no length field sizes a buffer
//!   the file cannot fill. A CRC of zero means "not
//!   computed" in MCAP (rosbags writes none), and such a chunk can only fail by not decoding.
//!
//! A bag is a directory holding `metadata.yaml` (which names the storage and the files, in
//! order), a directory of `.db3`/`.mcap` files whose recording never wrote its metadata,
//! or a single `.db3`/`.mcap` file. The storage is always confirmed by the file's own magic
//! bytes, so a mislabelled or garbage file is reported as such rather than as an SQL error.
//!
//! Everything here speaks raw bytes; decoding is [`super::msgs`]'s job.

use crate::error::{Error, Result};
use serde::Deserialize;
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The storage plugin of a bag.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Storage {
    /// rosbag2's default storage before Iron: an SQLite database (`.db3`).
    Sqlite3,
    /// MCAP (`.mcap`), the default from Iron on.
    Mcap,
}

impl fmt::Display for Storage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Storage::Sqlite3 => "sqlite3",
            Storage::Mcap => "mcap",
        })
    }
}

const SQLITE_MAGIC: &[u8] = b"SQLite format 3\0";
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// A topic as the storage declares it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Topic {
    pub name: String,
    /// The ROS 2 type name, e.g. `sensor_msgs/msg/LaserScan` (empty for an MCAP channel
    /// without a schema).
    pub msg_type: String,
    /// `cdr` for everything ROS 2 records.
    pub serialization_format: String,
}

/// Message counts and log-time span of one topic.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TopicCount {
    pub count: u64,
    /// Bag (receive) time of the first and last message, ns since the epoch.
    pub span: Option<(i64, i64)>,
}

impl TopicCount {
    fn add(&mut self, n: u64, first: i64, last: i64) {
        self.count += n;
        self.span = Some(match self.span {
            None => (first, last),
            Some((a, b)) => (a.min(first), b.max(last)),
        });
    }
}

/// One message handed to a reader callback.
pub struct RawMessage<'a> {
    pub topic: &'a Topic,
    /// 0-based position of the message among its topic's messages, in reading order.
    pub index: u64,
    /// Bag time in ns since the epoch (when the recorder received it).
    pub log_time: i64,
    pub data: &'a [u8],
    /// The storage file it is in.
    pub file: &'a Path,
}

/// A bag found on disk: where its files are and what they hold.
#[derive(Clone, Debug)]
pub struct BagFiles {
    pub storage: Storage,
    /// The storage files, in order.
    pub files: Vec<PathBuf>,
    /// `version` of `metadata.yaml`, when there is one.
    pub metadata_version: Option<u32>,
}

// metadata.yaml, the fields read. Unknown fields (QoS profiles, durations, custom data,
// later versions' additions) are ignored by serde.
#[derive(Deserialize)]
struct MetadataFile {
    rosbag2_bagfile_information: Metadata,
}

#[derive(Deserialize)]
struct Metadata {
    version: u32,
    storage_identifier: String,
    #[serde(default)]
    relative_file_paths: Vec<String>,
    #[serde(default)]
    compression_format: String,
    #[serde(default)]
    compression_mode: String,
}

fn input(path: &Path, message: impl Into<String>) -> Error {
    Error::Input {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Whether `path` looks like a rosbag2 bag: a directory with `metadata.yaml` or with
/// `.db3`/`.mcap` files in it, or a `.db3`/`.mcap` file. Only names are looked at.
pub fn is_bag(path: &Path) -> bool {
    if path.is_dir() {
        return path.join("metadata.yaml").is_file() || !storage_files_in(path).is_empty();
    }
    storage_of_name(path).is_some()
}

fn storage_of_name(path: &Path) -> Option<Storage> {
    match path.extension()?.to_str()? {
        "db3" => Some(Storage::Sqlite3),
        "mcap" => Some(Storage::Mcap),
        _ => None,
    }
}

/// The `.db3` and `.mcap` files directly in `dir`, in split order (`bag_2` before
/// `bag_10`: by the number after the last `_`, then by name).
fn storage_files_in(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && storage_of_name(p).is_some())
        .collect();
    let key = |p: &PathBuf| {
        let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        let n = stem
            .rsplit_once('_')
            .and_then(|(_, n)| n.parse::<u64>().ok())
            .unwrap_or(0);
        (n, p.clone())
    };
    files.sort_by_key(key);
    files
}

/// The storage a file's first bytes say it is.
fn sniff(file: &Path) -> Result<Option<Storage>> {
    let mut head = [0u8; 16];
    let mut f = std::fs::File::open(file).map_err(|e| Error::io(file, e))?;
    let mut n = 0;
    while n < head.len() {
        match f.read(&mut head[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(Error::io(file, e)),
        }
    }
    let head = &head[..n];
    Ok(if head.starts_with(SQLITE_MAGIC) {
        Some(Storage::Sqlite3)
    } else if head.starts_with(MCAP_MAGIC) {
        Some(Storage::Mcap)
    } else {
        None
    })
}

/// Checks that `file` holds what its bag says, so the message names the real problem.
fn check_magic(file: &Path, expected: Storage) -> Result<()> {
    match sniff(file)? {
        Some(s) if s == expected => Ok(()),
        Some(other) => Err(input(
            file,
            format!("expected a {expected} bag file, but this is an {other} file"),
        )),
        None => Err(input(
            file,
            match expected {
                Storage::Sqlite3 => {
                    "not a rosbag2 sqlite3 file: file is not a database (no SQLite header)"
                }
                Storage::Mcap => "not an MCAP file (no MCAP magic at the start)",
            },
        )),
    }
}

impl BagFiles {
    /// Finds the bag at `path` (see the module documentation).
    pub fn open(path: &Path) -> Result<BagFiles> {
        let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        let bag = if meta.is_dir() {
            let yaml = path.join("metadata.yaml");
            match std::fs::metadata(&yaml) {
                Ok(m) if m.is_file() => Self::from_metadata(path, &yaml)?,
                // Something by that name that is not a file is a broken bag, not a bag
                // without metadata.
                Ok(_) => {
                    return Err(input(
                        &yaml,
                        "is not a file (a rosbag2 bag's metadata.yaml must be one)",
                    ))
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Self::from_directory(path)?,
                Err(e) => return Err(Error::io(&yaml, e)),
            }
        } else {
            let storage = match (storage_of_name(path), sniff(path)?) {
                (_, Some(s)) => s,
                // Named like a bag file but without its magic: check_magic says why.
                (Some(s), None) => {
                    check_magic(path, s)?;
                    s
                }
                (None, None) => {
                    return Err(input(
                        path,
                        "not a rosbag2 bag: neither an SQLite (.db3) nor an MCAP (.mcap) file",
                    ))
                }
            };
            BagFiles {
                storage,
                files: vec![path.to_path_buf()],
                metadata_version: None,
            }
        };
        for f in &bag.files {
            check_magic(f, bag.storage)?;
        }
        Ok(bag)
    }

    fn from_metadata(dir: &Path, yaml: &Path) -> Result<BagFiles> {
        let text = std::fs::read_to_string(yaml).map_err(|e| Error::io(yaml, e))?;
        let file: MetadataFile = serde_norway::from_str(&text)
            .map_err(|e| input(yaml, format!("not a rosbag2 metadata file: {e}")))?;
        let m = file.rosbag2_bagfile_information;
        let storage = match m.storage_identifier.as_str() {
            "sqlite3" => Storage::Sqlite3,
            "mcap" => Storage::Mcap,
            other => {
                return Err(input(
                    yaml,
                    format!(
                        "storage {other:?} is not supported; conegrid reads sqlite3 and mcap bags"
                    ),
                ))
            }
        };
        let mode = m.compression_mode.to_ascii_uppercase();
        if !(mode.is_empty() || mode == "NONE") {
            return Err(input(
                yaml,
                format!(
                    "the bag is compressed ({} compression per {}); decompress it first, e.g. with \
                     `ros2 bag decompress` or `rosbags-convert`",
                    m.compression_format,
                    mode.to_lowercase()
                ),
            ));
        }
        let mut files = Vec::new();
        for rel in &m.relative_file_paths {
            let here = dir.join(rel);
            // rosbag2 before Foxy wrote paths relative to the bag's parent directory.
            let legacy = dir.parent().map(|p| p.join(rel));
            let found = if here.is_file() {
                here
            } else {
                match legacy {
                    Some(l) if l.is_file() => l,
                    _ => {
                        return Err(input(
                            yaml,
                            format!("lists the file {rel:?}, which is not in {}", dir.display()),
                        ))
                    }
                }
            };
            files.push(found);
        }
        if files.is_empty() {
            files = storage_files_in(dir);
        }
        if files.is_empty() {
            return Err(input(dir, "the bag has no storage files"));
        }
        Ok(BagFiles {
            storage,
            files,
            metadata_version: Some(m.version),
        })
    }

    fn from_directory(dir: &Path) -> Result<BagFiles> {
        let files = storage_files_in(dir);
        let Some(first) = files.first() else {
            return Err(input(
                dir,
                "is a directory without metadata.yaml or .db3/.mcap files: not a rosbag2 bag",
            ));
        };
        let storage = storage_of_name(first).expect("storage files have a storage extension");
        if files.iter().any(|f| storage_of_name(f) != Some(storage)) {
            return Err(input(
                dir,
                "holds both .db3 and .mcap files and no metadata.yaml saying which form the bag",
            ));
        }
        Ok(BagFiles {
            storage,
            files,
            metadata_version: None,
        })
    }

    /// The topics of the bag, each with its message count, in the order first declared.
    /// For MCAP files without a summary section this reads the whole bag once.
    pub fn topics(&self) -> Result<Vec<(Topic, TopicCount)>> {
        let mut all = TopicTable::default();
        for file in &self.files {
            match self.storage {
                Storage::Sqlite3 => sqlite::topics(file, &mut all)?,
                Storage::Mcap => mcap_file::topics(file, &mut all)?,
            }
        }
        Ok(all.into_vec())
    }

    /// Streams the messages of the topics `wanted` accepts to `on_message`, file by file
    /// (sqlite3: in timestamp order; MCAP: in file order). Errors from the callback stop
    /// the reading and are returned as they are.
    pub fn read(
        &self,
        wanted: &dyn Fn(&Topic) -> bool,
        on_message: &mut dyn FnMut(RawMessage<'_>) -> Result<()>,
    ) -> Result<()> {
        let mut indices: HashMap<String, u64> = HashMap::new();
        for file in &self.files {
            match self.storage {
                Storage::Sqlite3 => sqlite::read(file, wanted, &mut indices, on_message)?,
                Storage::Mcap => mcap_file::read(file, wanted, &mut indices, on_message)?,
            }
        }
        Ok(())
    }
}

/// Topics merged across the files of a split bag, by name.
#[derive(Default)]
struct TopicTable {
    order: Vec<String>,
    topics: BTreeMap<String, (Topic, TopicCount)>,
}

impl TopicTable {
    fn declare(&mut self, topic: Topic) -> &mut TopicCount {
        if !self.topics.contains_key(&topic.name) {
            self.order.push(topic.name.clone());
        }
        &mut self
            .topics
            .entry(topic.name.clone())
            .or_insert_with(|| (topic, TopicCount::default()))
            .1
    }

    fn into_vec(mut self) -> Vec<(Topic, TopicCount)> {
        self.order
            .iter()
            .filter_map(|n| self.topics.remove(n))
            .collect()
    }
}

/// The next 0-based index of a message on `topic`.
fn next_index(indices: &mut HashMap<String, u64>, topic: &str) -> u64 {
    let i = indices.entry(topic.to_string()).or_insert(0);
    let out = *i;
    *i += 1;
    out
}

mod sqlite {
    use super::*;
    use rusqlite::{Connection, OpenFlags};

    fn sql_error(file: &Path, doing: &str, e: rusqlite::Error) -> Error {
        input(file, format!("sqlite3 error while {doing}: {e}"))
    }

    /// `path` as an SQLite URI, every byte outside the unreserved set percent-encoded.
    fn uri(path: &Path, immutable: bool) -> String {
        let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
        let mut out = String::from("file:");
        for &b in abs.as_os_str().as_encoded_bytes() {
            if b.is_ascii_alphanumeric() || b"-._~/".contains(&b) {
                out.push(b as char);
            } else {
                out.push_str(&format!("%{b:02X}"));
            }
        }
        if immutable {
            out.push_str("?immutable=1");
        }
        out
    }

    /// Checks the database header against the file size: SQLite itself may read a
    /// truncated file without complaint until it reaches a missing page.
    fn check_header(file: &Path) -> Result<bool> {
        let bytes_len = std::fs::metadata(file)
            .map_err(|e| Error::io(file, e))?
            .len();
        let mut head = [0u8; 100];
        let mut f = std::fs::File::open(file).map_err(|e| Error::io(file, e))?;
        if f.read_exact(&mut head).is_err() {
            return Err(input(
                file,
                format!("truncated sqlite3 file: {bytes_len} bytes, shorter than an SQLite header"),
            ));
        }
        let be32 = |at: usize| u32::from_be_bytes(head[at..at + 4].try_into().expect("4 bytes"));
        let page_size = match u16::from_be_bytes([head[16], head[17]]) {
            1 => 65536u64,
            n => n as u64,
        };
        let pages = be32(28) as u64;
        // The page count in the header is valid when the change counter matches the
        // "version valid for" number (SQLite file format, §1.3.7).
        if be32(24) == be32(92) && pages > 0 && page_size * pages > bytes_len {
            return Err(input(
                file,
                format!(
                    "truncated sqlite3 file: the header says {} bytes ({pages} pages of {page_size}), the file has {bytes_len}",
                    page_size * pages
                ),
            ));
        }
        // Bytes 18 and 19 are 2 in WAL mode.
        Ok(head[18] == 2)
    }

    /// SQLite's longest path (`SQLITE_MAX_PATHNAME` of its unix VFS, bytes). It resolves
    /// symbolic links before checking, so a short link to a long path does not help.
    const MAX_PATH_BYTES: usize = 512;

    fn open(file: &Path) -> Result<Connection> {
        let wal_mode = check_header(file)?;
        let abs = std::path::absolute(file).unwrap_or_else(|_| file.to_path_buf());
        let len = abs.as_os_str().len();
        if len >= MAX_PATH_BYTES {
            return Err(input(
                file,
                format!(
                    "the path is {len} bytes long, and SQLite opens no file whose absolute path has {MAX_PATH_BYTES} bytes or more (it resolves symbolic links, so a link does not help): move or copy the bag to a shorter path"
                ),
            ));
        }
        let mut wal = file.as_os_str().to_owned();
        wal.push("-wal");
        let pending_wal =
            wal_mode && std::fs::metadata(PathBuf::from(wal)).is_ok_and(|m| m.len() > 0);
        let flags = OpenFlags::SQLITE_OPEN_READ_ONLY
            | OpenFlags::SQLITE_OPEN_URI
            | OpenFlags::SQLITE_OPEN_NO_MUTEX;
        // `immutable` skips locking and the WAL, which is right for a finished bag; a bag
        // with a non-empty write-ahead log (a recording that did not close) must be opened
        // normally so its last messages are seen.
        let conn = Connection::open_with_flags(uri(file, !pending_wal), flags)
            .map_err(|e| sql_error(file, "opening the bag", e))?;
        // Opening is lazy; reading the schema is what finds a corrupt file.
        let tables: Vec<String> = conn
            .prepare("SELECT name FROM sqlite_master WHERE type = 'table'")
            .and_then(|mut s| s.query_map([], |r| r.get(0))?.collect())
            .map_err(|e| sql_error(file, "reading the schema", e))?;
        for t in ["topics", "messages"] {
            if !tables.iter().any(|n| n == t) {
                return Err(input(
                    file,
                    format!("not a rosbag2 sqlite3 bag: there is no `{t}` table"),
                ));
            }
        }
        Ok(conn)
    }

    fn declared(conn: &Connection, file: &Path) -> Result<Vec<(i64, Topic)>> {
        let mut stmt = conn
            .prepare("SELECT id, name, type, serialization_format FROM topics ORDER BY id")
            .map_err(|e| sql_error(file, "reading the topics", e))?;
        let rows = stmt
            .query_map([], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    Topic {
                        name: r.get(1)?,
                        msg_type: r.get(2)?,
                        serialization_format: r.get(3)?,
                    },
                ))
            })
            .and_then(|rows| rows.collect::<rusqlite::Result<Vec<_>>>())
            .map_err(|e| sql_error(file, "reading the topics", e))?;
        Ok(rows)
    }

    pub(super) fn topics(file: &Path, table: &mut TopicTable) -> Result<()> {
        let conn = open(file)?;
        let declared = declared(&conn, file)?;
        let mut counts: HashMap<i64, (u64, i64, i64)> = HashMap::new();
        let mut stmt = conn
            .prepare(
                "SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages GROUP BY topic_id",
            )
            .map_err(|e| sql_error(file, "counting messages", e))?;
        let rows = stmt
            .query_map([], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get(2)?,
                    r.get(3)?,
                ))
            })
            .and_then(|rows| rows.collect::<rusqlite::Result<Vec<(i64, i64, i64, i64)>>>())
            .map_err(|e| sql_error(file, "counting messages", e))?;
        for (id, n, first, last) in rows {
            counts.insert(id, (n.max(0) as u64, first, last));
        }
        for (id, topic) in declared {
            let entry = table.declare(topic);
            if let Some(&(n, first, last)) = counts.get(&id) {
                entry.add(n, first, last);
            }
        }
        Ok(())
    }

    pub(super) fn read(
        file: &Path,
        wanted: &dyn Fn(&Topic) -> bool,
        indices: &mut HashMap<String, u64>,
        on_message: &mut dyn FnMut(RawMessage<'_>) -> Result<()>,
    ) -> Result<()> {
        let conn = open(file)?;
        let topics: HashMap<i64, Topic> = declared(&conn, file)?
            .into_iter()
            .filter(|(_, t)| wanted(t))
            .collect();
        if topics.is_empty() {
            return Ok(());
        }
        let mut ids: Vec<i64> = topics.keys().copied().collect();
        ids.sort_unstable();
        let list = ids
            .iter()
            .map(|i| i.to_string())
            .collect::<Vec<_>>()
            .join(",");
        // `id` breaks timestamp ties in recording order.
        let sql = format!(
            "SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({list}) ORDER BY timestamp, id"
        );
        let mut stmt = conn
            .prepare(&sql)
            .map_err(|e| sql_error(file, "reading messages", e))?;
        let mut rows = stmt
            .query([])
            .map_err(|e| sql_error(file, "reading messages", e))?;
        loop {
            let row = match rows.next() {
                Ok(Some(row)) => row,
                Ok(None) => break,
                Err(e) => return Err(sql_error(file, "reading messages", e)),
            };
            let fields = (|| -> rusqlite::Result<(i64, i64, &[u8])> {
                Ok((row.get(0)?, row.get(1)?, row.get_ref(2)?.as_blob()?))
            })();
            let (topic_id, log_time, data) =
                fields.map_err(|e| sql_error(file, "reading a message row", e))?;
            let topic = &topics[&topic_id];
            let index = next_index(indices, &topic.name);
            on_message(RawMessage {
                topic,
                index,
                log_time,
                data,
                file,
            })?;
        }
        Ok(())
    }
}

mod mcap_file {
    use super::*;
    use mcap::sans_io::LinearReaderOptions;
    use std::io::{BufReader, Seek, SeekFrom};

    fn mcap_error(file: &Path, messages: u64, e: mcap::McapError) -> Error {
        let what = match e {
            mcap::McapError::UnexpectedEof => {
                "truncated MCAP file: it ends in the middle of a record".to_string()
            }
            mcap::McapError::BadChunkCrc { saved, calculated } => match locate_bad_chunk(file) {
                Some((index, offset)) => format!(
                    "corrupt MCAP file: chunk {index} (the record at byte offset {offset}) fails its CRC check: it says {saved:#010x}, its records give {calculated:#010x}"
                ),
                None => format!(
                    "corrupt MCAP file: a chunk fails its CRC check: it says {saved:#010x}, its records give {calculated:#010x}"
                ),
            },
            mcap::McapError::BadDataCrc { saved, calculated } => format!(
                "corrupt MCAP file: the data section fails its CRC check: the data end record says {saved:#010x}, the data gives {calculated:#010x}"
            ),
            mcap::McapError::BadSummaryCrc { saved, calculated } => format!(
                "corrupt MCAP file: the summary section fails its CRC check: the footer says {saved:#010x}, the section gives {calculated:#010x}"
            ),
            other => format!("corrupt MCAP file: {other}"),
        };
        input(file, format!("{what} (after {messages} messages)"))
    }

    /// The 0-based index and byte offset of the first chunk whose CRC fails, found by
    /// walking the top-level records and checking each chunk alone. The streaming reader
    /// reports a bad CRC without saying where; this second look costs a read of the
    /// chunks, and only on a file already known corrupt.
    fn locate_bad_chunk(file: &Path) -> Option<(u64, u64)> {
        let f = std::fs::File::open(file).ok()?;
        // A chunk cannot be longer than the file: a corrupt length must not size a buffer.
        let file_len = f.metadata().ok()?.len();
        let mut f = BufReader::new(f);
        let mut offset = MCAP_MAGIC.len() as u64;
        f.seek(SeekFrom::Start(offset)).ok()?;
        let mut index = 0;
        loop {
            let mut head = [0u8; 9];
            f.read_exact(&mut head).ok()?;
            let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
            match head[0] {
                mcap::records::op::CHUNK => {
                    if len > file_len {
                        return None;
                    }
                    let mut record = head.to_vec();
                    record.resize(9 + len as usize, 0);
                    f.read_exact(&mut record[9..]).ok()?;
                    if chunk_crc_fails(&record, record_limit(file)) {
                        return Some((index, offset));
                    }
                    index += 1;
                }
                mcap::records::op::DATA_END | mcap::records::op::FOOTER => return None,
                _ => f.seek_relative(i64::try_from(len).ok()?).ok()?,
            }
            offset = offset.checked_add(9)?.checked_add(len)?;
        }
    }

    /// Whether one chunk record (opcode, length and body) fails its CRC. It is read by the
    /// crate's raw-record reader, which checks the CRC before it yields anything and parses
    /// no record inside (a corrupt string length there could ask for gigabytes).
    fn chunk_crc_fails(record: &[u8], limit: usize) -> bool {
        use mcap::sans_io::{LinearReadEvent, LinearReader};
        let options = LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit);
        let mut reader = LinearReader::new_with_options(options);
        let mut rest = record;
        // Bounded: every request is met with bytes until the record is used up, then with
        // the end of input. The CRC is checked before the chunk's first record comes out,
        // so a record, an error or the end all end the walk.
        for _ in 0..record.len() + 64 {
            match reader.next_event() {
                Some(Err(mcap::McapError::BadChunkCrc { .. })) => return true,
                None | Some(Err(_)) | Some(Ok(LinearReadEvent::Record { .. })) => return false,
                Some(Ok(LinearReadEvent::ReadRequest(need))) => {
                    let n = need.min(rest.len());
                    reader.insert(n).copy_from_slice(&rest[..n]);
                    reader.notify_read(n);
                    rest = &rest[n..];
                }
            }
        }
        false
    }

    /// The largest record the reader will buffer: corrupt lengths fail instead of making
    /// it allocate gigabytes. Generous, since a chunk may hold many megabytes of scans.
    fn record_limit(file: &Path) -> usize {
        let len = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
        (len.saturating_mul(64)).clamp(64 << 20, 4 << 30) as usize
    }

    fn options(file: &Path) -> LinearReaderOptions {
        LinearReaderOptions::default()
            .with_record_length_limit(record_limit(file))
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
    }

    /// What [`stream`] hands each message to: its topic, log time and bytes.
    type OnMessage<'a> = dyn FnMut(&Topic, u64, &[u8]) -> Result<()> + 'a;

    /// Streams the messages of one MCAP file in file order, each with its channel's topic
    /// and its log time. Records come raw from the crate's sans-io reader (which checks
    /// magic, lengths, chunk compression and every CRC); schema and channel records are
    /// checked here before the crate parses them, because its parser sizes a string by
    /// the length field it reads, before it looks at how many bytes the record holds.
    fn stream(file: &Path, on_message: &mut OnMessage<'_>) -> Result<()> {
        use mcap::records::{op, Record};
        use mcap::sans_io::{LinearReadEvent, LinearReader};
        let f = std::fs::File::open(file).map_err(|e| Error::io(file, e))?;
        let mut source = BufReader::with_capacity(1 << 20, f);
        let mut reader = LinearReader::new_with_options(options(file));
        let mut schemas: HashMap<u16, String> = HashMap::new();
        let mut channels: HashMap<u16, Topic> = HashMap::new();
        // Messages read so far, for the position in error messages.
        let mut n = 0u64;
        while let Some(event) = reader.next_event() {
            match event.map_err(|e| mcap_error(file, n, e))? {
                LinearReadEvent::ReadRequest(need) => {
                    let read = loop {
                        match source.read(reader.insert(need)) {
                            Ok(k) => break k,
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                            Err(e) => return Err(Error::io(file, e)),
                        }
                    };
                    reader.notify_read(read);
                }
                LinearReadEvent::Record { opcode, data } => {
                    let corrupt = |what: String| {
                        input(
                            file,
                            format!("corrupt MCAP file: {what} (after {n} messages)"),
                        )
                    };
                    if matches!(opcode, op::SCHEMA | op::CHANNEL) {
                        check_lengths(opcode, data).map_err(corrupt)?;
                    }
                    if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
                        continue;
                    }
                    let record =
                        mcap::parse_record(opcode, data).map_err(|e| mcap_error(file, n, e))?;
                    match record {
                        // The summary repeats schemas and channels: the first one counts.
                        Record::Schema { header, .. } => {
                            schemas.entry(header.id).or_insert(header.name);
                        }
                        Record::Channel(c) => {
                            let msg_type = match c.schema_id {
                                0 => String::new(),
                                id => schemas.get(&id).cloned().ok_or_else(|| {
                                    corrupt(format!(
                                        "channel {} ({}) names schema {id}, which no schema record before it declares",
                                        c.id, c.topic
                                    ))
                                })?,
                            };
                            channels.entry(c.id).or_insert(Topic {
                                name: c.topic,
                                msg_type,
                                serialization_format: c.message_encoding,
                            });
                        }
                        Record::Message { header, data } => {
                            let topic = channels.get(&header.channel_id).ok_or_else(|| {
                                corrupt(format!(
                                    "a message on channel {}, which no channel record before it declares",
                                    header.channel_id
                                ))
                            })?;
                            on_message(topic, header.log_time, &data)?;
                            n += 1;
                        }
                        _ => {}
                    }
                }
            }
        }
        Ok(())
    }

    /// Checks that every length inside a schema or channel record fits in the record.
    /// Layouts (MCAP spec): schema = id u16, name string, encoding string, data (u32 length
    /// and bytes); channel = id u16, schema id u16, topic string, encoding string, metadata
    /// (u32 byte length, then key and value strings). A string is a u32 length and bytes.
    fn check_lengths(opcode: u8, data: &[u8]) -> std::result::Result<(), String> {
        let what = if opcode == mcap::records::op::SCHEMA {
            "schema"
        } else {
            "channel"
        };
        let mut at = if opcode == mcap::records::op::SCHEMA {
            2
        } else {
            4
        };
        let field = |at: &mut usize, name: &str| -> std::result::Result<usize, String> {
            let len = data
                .get(*at..*at + 4)
                .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize)
                .ok_or_else(|| format!("a {what} record ends before its {name}"))?;
            let start = *at + 4;
            if len > data.len() - start {
                return Err(format!(
                    "a {what} record's {name} is {len} bytes long, but the record has {} bytes left",
                    data.len() - start
                ));
            }
            *at = start + len;
            Ok(start)
        };
        if opcode == mcap::records::op::SCHEMA {
            field(&mut at, "name")?;
            field(&mut at, "encoding")?;
            field(&mut at, "data")?;
        } else {
            field(&mut at, "topic")?;
            field(&mut at, "message encoding")?;
            let start = field(&mut at, "metadata")?;
            let end = at;
            let mut inner = start;
            while inner < end {
                field(&mut inner, "metadata key")?;
                field(&mut inner, "metadata value")?;
                if inner > end {
                    return Err(format!("a {what} record's metadata overruns its length"));
                }
            }
        }
        Ok(())
    }

    /// Channels and statistics from the summary section, when the file has one with both.
    fn summary(file: &Path) -> Result<Option<Vec<(Topic, TopicCount)>>> {
        use mcap::records::Record;
        let mut f = std::fs::File::open(file).map_err(|e| Error::io(file, e))?;
        let len = f.metadata().map_err(|e| Error::io(file, e))?.len();
        // Footer record (opcode, length, summary_start, summary_offset_start, crc) + magic.
        const TAIL: u64 = 1 + 8 + 8 + 8 + 4 + 8;
        if len < MCAP_MAGIC.len() as u64 + TAIL {
            return Ok(None);
        }
        let mut tail = [0u8; TAIL as usize];
        f.seek(SeekFrom::End(-(TAIL as i64)))
            .and_then(|_| f.read_exact(&mut tail))
            .map_err(|e| Error::io(file, e))?;
        if &tail[TAIL as usize - 8..] != MCAP_MAGIC || tail[0] != mcap::records::op::FOOTER {
            return Ok(None); // truncated or unfinished: the stream reader will say so
        }
        let summary_start = u64::from_le_bytes(tail[9..17].try_into().expect("8 bytes"));
        let footer_at = len - TAIL;
        if summary_start == 0 || summary_start > footer_at {
            return Ok(None);
        }
        let mut section = vec![0u8; (footer_at - summary_start) as usize];
        f.seek(SeekFrom::Start(summary_start))
            .and_then(|_| f.read_exact(&mut section))
            .map_err(|e| Error::io(file, e))?;
        // The summary CRC covers the section and the footer up to the CRC itself.
        let saved = u32::from_le_bytes(tail[25..29].try_into().expect("4 bytes"));
        if saved != 0 {
            let mut hasher = crc32fast::Hasher::new();
            hasher.update(&section);
            hasher.update(&tail[..25]);
            let calculated = hasher.finalize();
            if calculated != saved {
                return Err(input(
                    file,
                    format!(
                        "corrupt MCAP file: the summary section (at byte offset {summary_start}) fails its CRC check: the footer says {saved:#010x}, the section gives {calculated:#010x}"
                    ),
                ));
            }
        }
        let mut schemas: HashMap<u16, String> = HashMap::new();
        let mut channels: Vec<(u16, String, u16, String)> = Vec::new();
        let mut stats: Option<BTreeMap<u16, u64>> = None;
        let mut span = None;
        let mut rest = &section[..];
        while rest.len() >= 9 {
            let op = rest[0];
            let n = u64::from_le_bytes(rest[1..9].try_into().expect("8 bytes"));
            let end = usize::try_from(n).ok().and_then(|n| n.checked_add(9));
            let Some(body) = end.and_then(|end| rest.get(9..end)) else {
                return Ok(None);
            };
            match mcap::parse_record(op, body) {
                Ok(Record::Schema { header, .. }) => {
                    schemas.insert(header.id, header.name);
                }
                Ok(Record::Channel(c)) => {
                    channels.push((c.id, c.topic, c.schema_id, c.message_encoding))
                }
                Ok(Record::Statistics(s)) => {
                    span = Some((s.message_start_time as i64, s.message_end_time as i64));
                    stats = Some(s.channel_message_counts);
                }
                Ok(_) => {}
                Err(_) => return Ok(None),
            }
            rest = &rest[9 + body.len()..];
        }
        let Some(stats) = stats else {
            return Ok(None);
        };
        Ok(Some(
            channels
                .into_iter()
                .map(|(id, name, schema, encoding)| {
                    let count = stats.get(&id).copied().unwrap_or(0);
                    (
                        Topic {
                            name,
                            msg_type: schemas.get(&schema).cloned().unwrap_or_default(),
                            serialization_format: encoding,
                        },
                        TopicCount {
                            count,
                            // Per-channel spans are not in the summary; the file's is.
                            span: if count > 0 { span } else { None },
                        },
                    )
                })
                .collect(),
        ))
    }

    pub(super) fn topics(file: &Path, table: &mut TopicTable) -> Result<()> {
        if let Some(list) = summary(file)? {
            for (topic, count) in list {
                let entry = table.declare(topic);
                if let Some((a, b)) = count.span {
                    entry.add(count.count, a, b);
                }
            }
            return Ok(());
        }
        stream(file, &mut |topic, log_time, _| {
            let t = log_time as i64;
            table.declare(topic.clone()).add(1, t, t);
            Ok(())
        })
    }

    pub(super) fn read(
        file: &Path,
        wanted: &dyn Fn(&Topic) -> bool,
        indices: &mut HashMap<String, u64>,
        on_message: &mut dyn FnMut(RawMessage<'_>) -> Result<()>,
    ) -> Result<()> {
        // (topic, type) -> whether it is wanted, decided once for each.
        let mut decided: HashMap<(String, String), bool> = HashMap::new();
        stream(file, &mut |topic, log_time, data| {
            let keep = *decided
                .entry((topic.name.clone(), topic.msg_type.clone()))
                .or_insert_with(|| wanted(topic));
            if !keep {
                return Ok(());
            }
            let index = next_index(indices, &topic.name);
            on_message(RawMessage {
                topic,
                index,
                log_time: i64::try_from(log_time).unwrap_or(i64::MAX),
                data,
                file,
            })
        })?;
        Ok(())
    }
}
