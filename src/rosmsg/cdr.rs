//! A small reader for OMG CDR (XCDR1, "plain CDR"), the serialization of ROS 2 messages in
//! rosbag2 bags.
//!
//! Written here rather than taken from the `cdr` crate for three reasons: rosbag2 data is
//! read from files that may be truncated or corrupt, so every length is checked against the
//! bytes actually left *before* anything is allocated (serde-based decoders only see a
//! length hint); errors must name the field that did not fit, so a user sees "`ranges`
//! needs 2880 bytes, 12 left" rather than "unexpected EOF"; and ROS 2 needs only a handful
//! of primitive reads, which are easier to audit than a general serde format.
//!
//! The wire rules implemented (OMG DDS-XTypes 1.3, §7.4.1 / CDR of CORBA 3.0 §15.3):
//!
//! - Every message starts with a 4-byte encapsulation header: `0x00 0x00` (CDR big-endian)
//!   or `0x00 0x01` (CDR little-endian), then two option bytes that are ignored. XCDR2 and
//!   parameter-list encodings are refused: ROS 2 (Foxy to Jazzy) writes plain XCDR1, and
//!   XCDR2 adds headers that a plain reader would misread as data.
//! - A primitive of size `n` (1, 2, 4 or 8 bytes) is aligned to a multiple of `n`, counted
//!   from the first byte *after* the encapsulation header.
//! - A string is a `u32` length that counts the terminating NUL, then the bytes and the NUL.
//! - A sequence is a `u32` element count, then the elements; fixed arrays have no count.

use std::fmt;

/// Why a message could not be decoded. `offset` counts from the first byte of the message
/// (the encapsulation header included), so it matches a hex dump of the blob.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CdrError {
    /// Byte offset of the problem from the start of the message.
    pub offset: usize,
    /// What did not fit, naming the field.
    pub message: String,
}

impl fmt::Display for CdrError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "at byte {}: {}", self.offset, self.message)
    }
}

/// Size of the encapsulation header before the CDR body.
const HEADER_LEN: usize = 4;

/// A cursor over one CDR-encoded message.
pub struct CdrReader<'a> {
    /// The body, after the encapsulation header: alignment is relative to its start.
    body: &'a [u8],
    pos: usize,
    little_endian: bool,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header and positions the cursor at the start of the body.
    pub fn new(bytes: &'a [u8]) -> Result<Self, CdrError> {
        if bytes.len() < HEADER_LEN {
            return Err(CdrError {
                offset: 0,
                message: format!(
                    "the message is {} bytes long, shorter than the 4-byte CDR encapsulation header",
                    bytes.len()
                ),
            });
        }
        let little_endian =
            match (bytes[0], bytes[1]) {
                (0, 0) => false,
                (0, 1) => true,
                (0, 2) | (0, 3) => return Err(CdrError {
                    offset: 0,
                    message:
                        "parameter-list CDR (PL_CDR) is not supported; ROS 2 messages are plain CDR"
                            .into(),
                }),
                (0, 6..=11) => {
                    return Err(CdrError {
                        offset: 0,
                        message:
                            "XCDR2 encoding is not supported; ROS 2 messages are XCDR1 (plain CDR)"
                                .into(),
                    })
                }
                (a, b) => {
                    return Err(CdrError {
                        offset: 0,
                        message: format!(
                    "unknown CDR encapsulation 0x{a:02x}{b:02x}; is this a CDR-serialized message?"
                ),
                    })
                }
            };
        Ok(CdrReader {
            body: &bytes[HEADER_LEN..],
            pos: 0,
            little_endian,
        })
    }

    fn error(&self, message: String) -> CdrError {
        CdrError {
            offset: HEADER_LEN + self.pos,
            message,
        }
    }

    /// Bytes left after the cursor.
    pub fn remaining(&self) -> usize {
        self.body.len() - self.pos
    }

    /// Moves the cursor to the next multiple of `n` (a power of two).
    fn align(&mut self, n: usize, field: &str) -> Result<(), CdrError> {
        let padded = self.pos.next_multiple_of(n);
        if padded > self.body.len() {
            return Err(self.error(format!(
                "the message ends before `{field}` ({} bytes left)",
                self.remaining()
            )));
        }
        self.pos = padded;
        Ok(())
    }

    /// The next `n` bytes, unaligned.
    fn take(&mut self, n: usize, field: &str) -> Result<&'a [u8], CdrError> {
        if n > self.remaining() {
            return Err(self.error(format!(
                "the message ends inside `{field}`: it needs {n} bytes, {} are left",
                self.remaining()
            )));
        }
        let out = &self.body[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    /// The next `N` bytes after aligning to `N`, in host order.
    fn primitive<const N: usize>(&mut self, field: &str) -> Result<[u8; N], CdrError> {
        self.align(N, field)?;
        let mut raw: [u8; N] = self.take(N, field)?.try_into().expect("took N bytes");
        // CDR data is in the sender's byte order, as the header says.
        if self.little_endian != cfg!(target_endian = "little") {
            raw.reverse();
        }
        Ok(raw)
    }

    pub fn u8(&mut self, field: &str) -> Result<u8, CdrError> {
        Ok(self.take(1, field)?[0])
    }

    pub fn u32(&mut self, field: &str) -> Result<u32, CdrError> {
        self.primitive::<4>(field).map(u32::from_ne_bytes)
    }

    pub fn i32(&mut self, field: &str) -> Result<i32, CdrError> {
        self.primitive::<4>(field).map(i32::from_ne_bytes)
    }

    pub fn f32(&mut self, field: &str) -> Result<f32, CdrError> {
        self.primitive::<4>(field).map(f32::from_ne_bytes)
    }

    pub fn f64(&mut self, field: &str) -> Result<f64, CdrError> {
        self.primitive::<8>(field).map(f64::from_ne_bytes)
    }

    /// A string. Invalid UTF-8 is replaced rather than refused: frame ids are only compared
    /// and printed, and a stray byte should not make a bag unreadable.
    pub fn string(&mut self, field: &str) -> Result<String, CdrError> {
        let len = self.u32(field)? as usize;
        // The length includes the NUL; some writers send 0 for an empty string.
        let bytes = self.take(len, field)?;
        let text = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        Ok(String::from_utf8_lossy(text).into_owned())
    }

    /// A sequence count, checked against the bytes left: each element needs at least
    /// `min_element_size` bytes, so a corrupt count fails here instead of allocating.
    pub fn sequence_len(
        &mut self,
        field: &str,
        min_element_size: usize,
    ) -> Result<usize, CdrError> {
        let count = self.u32(field)? as usize;
        let needed = count.saturating_mul(min_element_size.max(1));
        if needed > self.remaining() {
            return Err(self.error(format!(
                "`{field}` claims {count} elements ({needed} bytes or more) but only {} bytes are left",
                self.remaining()
            )));
        }
        Ok(count)
    }

    /// A `float32[]` sequence.
    pub fn f32_sequence(&mut self, field: &str) -> Result<Vec<f32>, CdrError> {
        let count = self.sequence_len(field, 4)?;
        if count == 0 {
            return Ok(Vec::new());
        }
        // The count was checked, so this allocation is bounded by the message size.
        self.align(4, field)?;
        let raw = self.take(count * 4, field)?;
        let swap = self.little_endian != cfg!(target_endian = "little");
        Ok(raw
            .chunks_exact(4)
            .map(|c| {
                let mut b: [u8; 4] = c.try_into().expect("chunks of 4");
                if swap {
                    b.reverse();
                }
                f32::from_ne_bytes(b)
            })
            .collect())
    }

    /// A `uint8[]` sequence (a PointCloud2's `data`), borrowed from the message: its count
    /// is checked against the bytes left like every other.
    pub fn u8_sequence(&mut self, field: &str) -> Result<&'a [u8], CdrError> {
        let count = self.sequence_len(field, 1)?;
        self.take(count, field)
    }

    /// Skips `count` doubles (a fixed `float64[N]` array such as a covariance).
    pub fn skip_f64s(&mut self, count: usize, field: &str) -> Result<(), CdrError> {
        if count > 0 {
            self.align(8, field)?;
            self.take(count * 8, field)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_is_relative_to_the_body() {
        // u8, then a u32 at body offset 4 (file offset 8), then an f64 at body offset 8.
        let mut b = vec![0, 1, 0, 0, 7, 0xaa, 0xaa, 0xaa];
        b.extend_from_slice(&5u32.to_le_bytes());
        b.extend_from_slice(&1.5f64.to_le_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.u32("b").unwrap(), 5);
        assert_eq!(r.f64("c").unwrap(), 1.5);
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn big_endian_and_strings() {
        let mut b = vec![0, 0, 0, 0];
        b.extend_from_slice(&4u32.to_be_bytes());
        b.extend_from_slice(b"odo\0");
        b.extend_from_slice(&(-2i32).to_be_bytes());
        b.extend_from_slice(&2u32.to_be_bytes());
        b.extend_from_slice(&1.0f32.to_be_bytes());
        b.extend_from_slice(&f32::INFINITY.to_be_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.string("s").unwrap(), "odo");
        assert_eq!(r.i32("i").unwrap(), -2);
        assert_eq!(r.f32_sequence("v").unwrap(), vec![1.0, f32::INFINITY]);
    }

    #[test]
    fn corrupt_lengths_are_errors_not_allocations() {
        let mut b = vec![0, 1, 0, 0];
        b.extend_from_slice(&u32::MAX.to_le_bytes());
        let e = CdrReader::new(&b)
            .unwrap()
            .f32_sequence("ranges")
            .unwrap_err();
        assert!(e.message.contains("ranges"), "{e}");
        let e = CdrReader::new(&b).unwrap().string("frame_id").unwrap_err();
        assert!(e.message.contains("frame_id"), "{e}");
        assert!(CdrReader::new(&[0, 1]).is_err());
        assert!(CdrReader::new(&[0, 7, 0, 0]).is_err());
        assert!(CdrReader::new(&[9, 9, 0, 0]).is_err());
        let e = CdrReader::new(&[0, 1, 0, 0, 1])
            .unwrap()
            .f64("x")
            .unwrap_err();
        assert_eq!(e.offset, 4, "{e}");
    }
}
