//! The raw messages of a rosbag2 sqlite3 file in log-time order, for the ROS tests and
//! the latency example that replay the TurtleBot fixture over DDS.

use std::path::Path;

/// `(topic, CDR bytes)` of every message on `topics`, ordered by log time.
pub fn bag_messages(db3: &Path, topics: &[&str]) -> Vec<(String, Vec<u8>)> {
    let db = rusqlite::Connection::open_with_flags(db3, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
        .unwrap_or_else(|e| panic!("{}: {e}", db3.display()));
    let mut q = db
        .prepare(
            "select t.name, m.data from messages m join topics t on t.id = m.topic_id \
             order by m.timestamp, m.id",
        )
        .unwrap();
    let rows = q
        .query_map([], |r| {
            Ok((r.get::<_, String>(0)?, r.get::<_, Vec<u8>>(1)?))
        })
        .unwrap()
        .map(Result::unwrap)
        .filter(|(t, _)| topics.contains(&t.as_str()))
        .collect();
    rows
}
