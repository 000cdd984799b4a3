//! Message time for `conegrid ros --use-sim-time`: `/clock`
//! (`rosgraph_msgs/msg/Clock`, what `ros2 bag play --clock` and simulators publish) read
//! from its CDR bytes, and the node's clock that follows it.
//!
//! With sim time the node's timers (the whole-grid period, the checkpoint period, the
//! correction resend) run on the last `/clock` value, as ROS nodes with `use_sim_time` do,
//! so a bag replayed at ten times its rate publishes ten times as often in wall time and
//! at the same moments of the recording. A `/clock` that goes back by more than the time
//! jump threshold is a replay restarted from its start: it is counted and told, and every
//! timer counts from the new time (the assembler clears its dynamic tf on the scans' own
//! stamps, as tf2 does); the map is kept and mapping goes on.

/// `rosgraph_msgs/msg/Clock`, as `super::raw::subscribe_raw_named` takes it.
pub const CLOCK_TYPE: &str = "rosgraph_msgs/msg/Clock";

/// The time a `/clock` sample holds (ns since the epoch), from its CDR bytes: the
/// encapsulation header, then `builtin_interfaces/Time` (`int32 sec`, `uint32 nanosec`).
/// `None` for bytes that are not one (too short, another representation, nanoseconds of
/// a second or more).
pub fn decode_clock(cdr: &[u8]) -> Option<i64> {
    let little = match cdr.get(..2)? {
        [0, 1] => true,
        [0, 0] => false,
        _ => return None,
    };
    let word = |at: usize| -> Option<[u8; 4]> { cdr.get(at..at + 4)?.try_into().ok() };
    let (sec, nanosec) = match little {
        true => (i32::from_le_bytes(word(4)?), u32::from_le_bytes(word(8)?)),
        false => (i32::from_be_bytes(word(4)?), u32::from_be_bytes(word(8)?)),
    };
    if nanosec >= 1_000_000_000 {
        return None;
    }
    Some(i64::from(sec) * 1_000_000_000 + i64::from(nanosec))
}

/// The last `/clock` time and the jumps back seen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct SimClock {
    /// The last time received, ns.
    pub now: Option<i64>,
}

/// What one `/clock` sample did to the clock.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Tick {
    /// Time went on (or back by less than the threshold, which is jitter).
    On,
    /// Time went back by more than the threshold: a restarted replay.
    JumpedBack {
        /// The time before, ns.
        from: i64,
    },
}

impl SimClock {
    /// Takes a new `/clock` time; `jump_ns` is the threshold of a jump back.
    pub(crate) fn observe(&mut self, time: i64, jump_ns: i64) -> Tick {
        let before = self.now.replace(time);
        match before {
            Some(from) if (from as i128 - time as i128) > jump_ns as i128 => {
                Tick::JumpedBack { from }
            }
            _ => Tick::On,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clock_samples_decode_in_both_byte_orders_and_bad_ones_do_not() {
        let le = [0, 1, 0, 0, 5, 0, 0, 0, 7, 0, 0, 0];
        assert_eq!(decode_clock(&le), Some(5_000_000_007));
        let be = [0, 0, 0, 0, 0, 0, 0, 5, 0, 0, 0, 7];
        assert_eq!(decode_clock(&be), Some(5_000_000_007));
        assert_eq!(decode_clock(&le[..11]), None);
        assert_eq!(decode_clock(&[0, 3, 0, 0, 5, 0, 0, 0, 7, 0, 0, 0]), None);
        let too_many_ns = [0, 1, 0, 0, 5, 0, 0, 0, 0, 0xca, 0x9a, 0x3b];
        assert_eq!(decode_clock(&too_many_ns), None);
    }

    #[test]
    fn a_restarted_replay_is_a_jump_back_and_jitter_is_not() {
        let mut c = SimClock::default();
        let s = 1_000_000_000;
        assert_eq!(c.observe(100 * s, s), Tick::On);
        assert_eq!(c.observe(100 * s - s / 2, s), Tick::On);
        assert_eq!(c.observe(160 * s, s), Tick::On);
        assert_eq!(c.observe(100 * s, s), Tick::JumpedBack { from: 160 * s });
        assert_eq!(c.now, Some(100 * s));
    }
}
