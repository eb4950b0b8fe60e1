//! The channels of a recording and the typed [`Record`] that travels on each.
//!
//! A recording has a fixed set of topics, all under `/rtdrive/`. [`Topic`] names them and
//! knows each one's schema; [`Record`] is the owned, typed message of one topic (the unit the
//! writer takes and the reader gives back). Keeping the pairing in one table means a message
//! can never be written on a channel whose schema does not describe it.
//!
//! Each record also knows its own times: the *log time* (when the recording process saw it —
//! a receive time for received data, the publish time for data it sent) and the *publish time*
//! (when its producer made it). Both are `CLOCK_MONOTONIC` ns, shared by the two daemons, which
//! is what lets [`crate::merge`] interleave the controller's and the plant's files.

use prost::Message as _;

use crate::schema::*;

macro_rules! topics {
    ($(
        $(#[$meta:meta])*
        $variant:ident($msg:ty) = $topic:literal,
            log: |$l:ident| $log:expr, publish: |$p:ident| $publish:expr;
    )*) => {
        /// A channel of a recording.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum Topic {
            $( $(#[$meta])* $variant, )*
        }

        impl Topic {
            /// Every topic, in declaration order.
            pub const ALL: &'static [Topic] = &[$(Topic::$variant),*];

            /// The MCAP topic name.
            pub fn name(self) -> &'static str {
                match self { $(Topic::$variant => $topic,)* }
            }

            /// The topic of a name, if it is one of ours.
            pub fn from_name(name: &str) -> Option<Topic> {
                match name { $($topic => Some(Topic::$variant),)* _ => None }
            }

            /// The declaration of this topic's message (schema name, fields, imports).
            pub fn spec(self) -> &'static MessageSpec {
                match self { $(Topic::$variant => &<$msg as Described>::SPEC,)* }
            }
        }

        /// One typed message of a recording (the variant says the topic).
        #[derive(Debug, Clone, PartialEq)]
        #[allow(clippy::large_enum_variant)]
        pub enum Record {
            $( $(#[$meta])* $variant($msg), )*
        }

        impl Record {
            /// The topic this record is written on.
            pub fn topic(&self) -> Topic {
                match self { $(Record::$variant(_) => Topic::$variant,)* }
            }

            /// The protobuf encoding of the message.
            pub fn encode(&self) -> Vec<u8> {
                match self { $(Record::$variant(m) => m.encode_to_vec(),)* }
            }

            /// Appends the protobuf encoding of the message to `buf`.
            pub fn encode_into(&self, buf: &mut Vec<u8>) {
                // Encoding into a Vec cannot fail (it grows as needed).
                match self { $(Record::$variant(m) => m.encode(buf).expect("Vec grows"),)* }
            }

            /// Decodes a message of `topic`.
            pub fn decode(topic: Topic, data: &[u8]) -> Result<Record, prost::DecodeError> {
                Ok(match topic { $(Topic::$variant => Record::$variant(<$msg>::decode(data)?),)* })
            }

            /// When the recording process saw it (the MCAP log time), `CLOCK_MONOTONIC` ns.
            pub fn log_time_ns(&self) -> u64 {
                match self { $(Record::$variant($l) => $log,)* }
            }

            /// When its producer made it (the MCAP publish time), `CLOCK_MONOTONIC` ns.
            pub fn publish_time_ns(&self) -> u64 {
                match self { $(Record::$variant($p) => $publish,)* }
            }
        }
    };
}

fn stamp(ts: &Option<Timestamp>) -> u64 {
    ts.as_ref().map(timestamp_ns).unwrap_or(0)
}

topics! {
    /// [`StateReceived`] on `/rtdrive/controller/state`.
    State(StateReceived) = "/rtdrive/controller/state",
        log: |m| m.t_recv_ns, publish: |m| m.t_pub_ns;
    /// [`CommandSent`] on `/rtdrive/controller/command`.
    Command(CommandSent) = "/rtdrive/controller/command",
        log: |m| m.t_publish_ns, publish: |m| m.t_publish_ns;
    /// [`SetpointRecord`] on `/rtdrive/controller/setpoint`.
    Setpoint(SetpointRecord) = "/rtdrive/controller/setpoint",
        log: |m| m.t_recv_ns, publish: |m| m.t_recv_ns;
    /// [`ControllerStatusRecord`] on `/rtdrive/controller/status`.
    ControllerStatus(ControllerStatusRecord) = "/rtdrive/controller/status",
        log: |m| m.t_ns, publish: |m| m.t_ns;
    /// [`Estimates`] on `/rtdrive/controller/estimates`.
    Estimates(Estimates) = "/rtdrive/controller/estimates",
        log: |m| m.t_ns, publish: |m| m.t_ns;
    /// [`ModeSwitch`] on `/rtdrive/controller/mode`.
    ModeSwitch(ModeSwitch) = "/rtdrive/controller/mode",
        log: |m| m.t_ns, publish: |m| m.t_ns;
    /// [`OperatingTransition`] on `/rtdrive/controller/operating`.
    Operating(OperatingTransition) = "/rtdrive/controller/operating",
        log: |m| m.t_ns, publish: |m| m.t_ns;
    /// [`Event`] of the controller on `/rtdrive/controller/events`.
    ControllerEvent(Event) = "/rtdrive/controller/events",
        log: |m| m.t_ns, publish: |m| m.t_ns;
    /// [`PlantStatusRecord`] on `/rtdrive/plant/status`.
    PlantStatus(PlantStatusRecord) = "/rtdrive/plant/status",
        log: |m| m.t_ns, publish: |m| m.t_ns;
    /// [`PlantTick`] on `/rtdrive/plant/tick`.
    PlantTick(PlantTick) = "/rtdrive/plant/tick",
        log: |m| m.t_ns, publish: |m| m.t_ns;
    /// [`Event`] of the plant on `/rtdrive/plant/events`.
    PlantEvent(Event) = "/rtdrive/plant/events",
        log: |m| m.t_ns, publish: |m| m.t_ns;
    /// The robot's pose ([`PoseInFrame`]) on `/rtdrive/pose`.
    Pose(PoseInFrame) = "/rtdrive/pose",
        log: |m| stamp(&m.timestamp), publish: |m| stamp(&m.timestamp);
    /// `world` → `base_link` ([`FrameTransform`]) on `/rtdrive/tf`.
    Transform(FrameTransform) = "/rtdrive/tf",
        log: |m| stamp(&m.timestamp), publish: |m| stamp(&m.timestamp);
    /// The reference trajectory ([`PosesInFrame`]) on `/rtdrive/reference`.
    Reference(PosesInFrame) = "/rtdrive/reference",
        log: |m| stamp(&m.timestamp), publish: |m| stamp(&m.timestamp);
}

impl Topic {
    /// The MCAP schema name: the message's fully qualified protobuf name.
    pub fn schema_name(self) -> &'static str {
        self.spec().full_name
    }

    /// The MCAP schema data: a serialized `FileDescriptorSet`.
    pub fn schema_data(self) -> Vec<u8> {
        self.spec().schema_data()
    }
}
