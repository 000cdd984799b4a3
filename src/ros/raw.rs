//! Subscriptions that hand over each sample's CDR bytes as they came: the node decodes
//! what it receives with [`crate::rosmsg`]'s decoders, the bag reader's own.
//!
//! Every input (LaserScan, Range, Odometry, TFMessage, PointCloud2) is received this way
//! and passed to [`crate::rosmsg::ScanAssembler::push_cdr`], exactly as the bag reader
//! passes a bag's message, so live and offline data go through one decoder, one set of
//! length checks, and one accounting of what does not decode (counted in the assembler's
//! skips). A serde struct per input would have meant a second decoder of each layout,
//! whose failures the assembler never sees.
//!
//! ros2-client makes its subscriptions with its own CDR adapter only, so these readers are
//! plain RustDDS readers on the node's participant and topics: they match rmw peers as any
//! reader does, but ros2-client does not list them in the node's `ros_discovery_info`
//! (so `ros2 node info` does not show them; `ros2 topic info` counts them).
//!
//! Each reader also counts the samples it never handed over: every writer numbers its
//! samples 1, 2, 3 …, so a gap between the sequence numbers of two samples taken from one
//! writer is samples lost on the wire, given up by a reliable writer whose keep-last
//! history replaced them, or dropped by this reader's own keep-last history before the
//! node took them. RustDDS reports none of these (it has no sample-lost status).

use super::RosError;
use crate::rosmsg::msgs::MsgKind;
use ros2_client::dds::rustdds::no_key::{
    Decode, DefaultDecoder, DeserializerAdapter, SimpleDataReader,
};
use ros2_client::dds::rustdds::{mio1, QosPolicies, RepresentationIdentifier, GUID};
use ros2_client::dds::{Context, Node};
use ros2_client::qos::QosProfile;
use ros2_client::MessageTypeName;
use std::cell::RefCell;
use std::collections::HashMap;
use std::hash::Hash;
use std::marker::PhantomData;

/// One sample as a bag stores a message: the 4-byte encapsulation header (its
/// representation identifier, then two option bytes, here zero) and the body.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RawCdr(pub Vec<u8>);

/// Every representation RTPS names: the reader hands all of them over, and the decoder
/// refuses the ones ROS 2 does not use (parameter lists, XCDR2) with an error that says
/// so, where RustDDS would only say "unknown representation".
const ENCODINGS: [RepresentationIdentifier; 16] = [
    RepresentationIdentifier::CDR_LE,
    RepresentationIdentifier::CDR_BE,
    RepresentationIdentifier::PL_CDR_LE,
    RepresentationIdentifier::PL_CDR_BE,
    RepresentationIdentifier::CDR2_LE,
    RepresentationIdentifier::CDR2_BE,
    RepresentationIdentifier::PL_CDR2_LE,
    RepresentationIdentifier::PL_CDR2_BE,
    RepresentationIdentifier::D_CDR_LE,
    RepresentationIdentifier::D_CDR_BE,
    RepresentationIdentifier::XCDR2_LE,
    RepresentationIdentifier::XCDR2_BE,
    RepresentationIdentifier::D_CDR2_LE,
    RepresentationIdentifier::D_CDR2_BE,
    RepresentationIdentifier::PL_XCDR2_LE,
    RepresentationIdentifier::PL_XCDR2_BE,
];

/// The RustDDS adapter that keeps a sample's bytes.
pub struct RawCdrAdapter;

/// Copying the bytes cannot fail.
#[derive(Debug)]
pub struct NoError;

impl std::fmt::Display for NoError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("no error")
    }
}

impl std::error::Error for NoError {}

/// The decoder of [`RawCdrAdapter`]: prefixes the body with its encapsulation header.
#[derive(Clone, Copy)]
pub struct RawCdrDecoder(PhantomData<()>);

impl<'de> Decode<'de, RawCdr> for RawCdrDecoder {
    type Error = NoError;

    fn decode_bytes(
        self,
        input_bytes: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> Result<RawCdr, NoError> {
        let mut bytes = Vec::with_capacity(4 + input_bytes.len());
        bytes.extend_from_slice(&encoding.to_bytes());
        // RustDDS keeps the option bytes to itself; plain CDR gives them no meaning.
        bytes.extend_from_slice(&[0, 0]);
        bytes.extend_from_slice(input_bytes);
        Ok(RawCdr(bytes))
    }
}

impl DeserializerAdapter<RawCdr> for RawCdrAdapter {
    type Error = NoError;
    type Decoded = RawCdr;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &ENCODINGS
    }

    fn transform_decoded(decoded: RawCdr) -> RawCdr {
        decoded
    }
}

impl DefaultDecoder<RawCdr> for RawCdrAdapter {
    type Decoder = RawCdrDecoder;
    const DECODER: RawCdrDecoder = RawCdrDecoder(PhantomData);
}

/// A reader of raw samples; register it with a `mio` poll like a [`ros2_client`]
/// subscription.
pub struct RawReader {
    reader: SimpleDataReader<RawCdr, RawCdrAdapter>,
    gaps: RefCell<SequenceGaps<GUID>>,
}

impl RawReader {
    /// Samples that writers sent before the last one taken from each and that this
    /// reader never handed over (see the module documentation).
    pub fn samples_lost(&self) -> u64 {
        self.gaps.borrow().lost
    }
}

impl mio1::event::Source for RawReader {
    fn register(
        &mut self,
        registry: &mio1::Registry,
        token: mio1::Token,
        interests: mio1::Interest,
    ) -> std::io::Result<()> {
        self.reader.register(registry, token, interests)
    }

    fn reregister(
        &mut self,
        registry: &mio1::Registry,
        token: mio1::Token,
        interests: mio1::Interest,
    ) -> std::io::Result<()> {
        self.reader.reregister(registry, token, interests)
    }

    fn deregister(&mut self, registry: &mio1::Registry) -> std::io::Result<()> {
        self.reader.deregister(registry)
    }
}

/// The samples missing between those taken, writer by writer. The first sample taken
/// from a writer starts its count: a late joiner to a volatile writer has lost nothing.
#[derive(Debug)]
struct SequenceGaps<W> {
    last_taken: HashMap<W, i64>,
    lost: u64,
}

impl<W> Default for SequenceGaps<W> {
    fn default() -> Self {
        Self {
            last_taken: HashMap::new(),
            lost: 0,
        }
    }
}

impl<W: Eq + Hash> SequenceGaps<W> {
    fn taken(&mut self, writer: W, sequence_number: i64) {
        match self.last_taken.entry(writer) {
            std::collections::hash_map::Entry::Vacant(v) => {
                v.insert(sequence_number);
            }
            std::collections::hash_map::Entry::Occupied(mut o) => {
                let last = *o.get();
                if sequence_number > last {
                    self.lost += (sequence_number - last - 1) as u64;
                    o.insert(sequence_number);
                }
            }
        }
    }
}

/// A reader of `topic`, of ROS type `kind`, that hands over each sample's bytes
/// ([`take_raw`]); nothing is decoded here.
pub fn subscribe_raw(
    context: &Context,
    node: &mut Node,
    topic: &str,
    kind: MsgKind,
    qos: QosProfile,
) -> Result<RawReader, RosError> {
    subscribe_raw_named(context, node, topic, kind.type_name(), qos)
}

/// [`subscribe_raw`] for a type the assembler does not read (`/clock`'s
/// `rosgraph_msgs/msg/Clock`), named `pkg/msg/Name`.
pub fn subscribe_raw_named(
    context: &Context,
    node: &mut Node,
    topic: &str,
    ros_type: &str,
    qos: QosProfile,
) -> Result<RawReader, RosError> {
    let name = super::node::absolute(topic)?;
    // `pkg/msg/Name`: the DDS type is `pkg::msg::dds_::Name_`.
    let (package, type_name) = ros_type
        .split_once("/msg/")
        .ok_or_else(|| RosError::Dds(format!("{ros_type:?} is not a type named pkg/msg/Name")))?;
    let t = node
        .create_topic(&name, MessageTypeName::new(package, type_name), &qos)
        .map_err(|e| {
            RosError::Dds(format!(
                "topic {topic} ({package}::msg::dds_::{type_name}_): {e:?}"
            ))
        })?;
    let dds = |e: &dyn std::fmt::Debug| RosError::Dds(format!("subscribing to {topic}: {e:?}"));
    // ros2-client's own subscriber has these QoS; its readers' QoS are their own.
    let subscriber = context
        .domain_participant()
        .create_subscriber(&QosPolicies::from(QosProfile::subscription_default()))
        .map_err(|e| dds(&e))?;
    subscriber
        .create_simple_datareader_no_key::<RawCdr, RawCdrAdapter>(&t, Some(QosPolicies::from(qos)))
        .map(|reader| RawReader {
            reader,
            gaps: RefCell::default(),
        })
        .map_err(|e| dds(&e))
}

/// The next sample waiting on `reader`, or `None`; an error is a sample RustDDS could not
/// hand over (none is expected: every encoding is taken).
pub fn take_raw(reader: &RawReader) -> Result<Option<RawCdr>, String> {
    reader.reader.drain_read_notifications();
    match reader.reader.try_take_one() {
        Ok(Some(change)) => {
            reader
                .gaps
                .borrow_mut()
                .taken(change.writer_guid, i64::from(change.sequence_number));
            Ok(Some(change.into_value()))
        }
        Ok(None) => Ok(None),
        Err(e) => Err(format!("{e:?}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bytes come back as a bag holds them: the encapsulation header first, so the bag
    /// reader's decoder sees the byte order the writer used.
    #[test]
    fn samples_keep_their_encapsulation() {
        for (encoding, head) in [
            (RepresentationIdentifier::CDR_LE, [0, 1]),
            (RepresentationIdentifier::CDR_BE, [0, 0]),
            (RepresentationIdentifier::XCDR2_LE, [0, 7]),
        ] {
            let raw = RawCdrAdapter::from_bytes(&[9, 8, 7], encoding).unwrap();
            assert_eq!(raw.0, [head[0], head[1], 0, 0, 9, 8, 7]);
        }
        // What ROS 2 does not write is refused by the decoder, in its words.
        let xcdr2 = RawCdrAdapter::from_bytes(&[0; 64], RepresentationIdentifier::XCDR2_LE);
        let e = crate::rosmsg::cloud_msg::point_cloud2(&xcdr2.unwrap().0).unwrap_err();
        assert!(e.message.contains("XCDR2"), "{e}");
    }

    /// Gaps count per writer, from each writer's first sample on; a sample older than the
    /// last one taken is not a gap.
    #[test]
    fn sequence_gaps_count_what_was_never_taken() {
        let mut gaps = SequenceGaps::default();
        for (writer, sn) in [
            ("a", 40),
            ("a", 41),
            ("b", 7),
            ("a", 45),
            ("b", 8),
            ("a", 44),
        ] {
            gaps.taken(writer, sn);
        }
        assert_eq!(gaps.lost, 3);
        gaps.taken("b", 20);
        assert_eq!(gaps.lost, 14);
    }
}
