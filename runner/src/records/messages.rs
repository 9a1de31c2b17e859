//! The messages of a trial log, one definition for every encoding and every reader.
//!
//! A log follows the MCAP ROS 2 profile by default: `cdr` messages (XCDR1 little-endian,
//! after the 4-byte encapsulation header) with `ros2msg` schemas. The measured angles are a
//! stock `sensor_msgs/msg/JointState`; the rest are the `softtrack_msgs` types whose `.msg`
//! files are the ament package in `ros2/softtrack_msgs`, included here, so the package a lab
//! builds and the schemas in the logs are the same text. With `log_encoding = "json"` the
//! same messages are JSON objects, with a JSON Schema made from the same definitions.
//!
//! Each message is a serde type: CDR and JSON are two serde formats of one struct, so the
//! writer (`record`), the reader (`logs`) and the live view cannot disagree on a field.

use serde::{Deserialize, Serialize};

pub use crate::experiment::config::{LogCompression, LogEncoding};

/// An f64 that JSON writes as `null` when it is not finite (JSON has no NaN) and reads back
/// as NaN; CDR carries every f64 bit for bit.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Real(pub f64);

impl Serialize for Real {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_f64(self.0)
    }
}

impl<'de> Deserialize<'de> for Real {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        if d.is_human_readable() {
            Ok(Real(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN)))
        } else {
            f64::deserialize(d).map(Real)
        }
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Trial time in seconds, rounded to the ns as the log time is.
    pub fn of(time_s: f64) -> Time {
        let ns = ns(time_s);
        Time { sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX), nanosec: (ns % 1_000_000_000) as u32 }
    }
}

/// A log time: trial time in ns.
pub fn ns(time_s: f64) -> u64 {
    (time_s * 1e9).round().max(0.0) as u64
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `sensor_msgs/msg/JointState` on `/joint_states`: the driven joints' measured angles.
/// There is no measured velocity or effort, so those are empty, as the type allows.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<Real>,
    pub velocity: Vec<Real>,
    pub effort: Vec<Real>,
}

/// `softtrack_msgs/msg/Cycle` on `/softtrack/cycle`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Cycle {
    pub time_s: Real,
    pub truth_known: bool,
    pub joints: Vec<JointCycle>,
}

/// `softtrack_msgs/msg/JointCycle`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointCycle {
    pub reference_rad: Real,
    pub reference_velocity_rad_per_s: Real,
    pub reference_acceleration_rad_per_s2: Real,
    pub command_percent: Real,
    pub command_unsaturated_percent: Real,
    pub feedforward_percent: Real,
    pub true_rad: Real,
    pub true_velocity_rad_per_s: Real,
}

/// `softtrack_msgs/msg/Event` on `/softtrack/events`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub time_s: Real,
    pub kind: String,
    pub message: String,
}

/// `softtrack_msgs/msg/LoopTiming` on `/softtrack/loop`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopTiming {
    pub period_s: Real,
    pub compute_s: Real,
    pub missed: u32,
    pub overrun: bool,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: Real,
    pub y: Real,
    pub z: Real,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: Real,
    pub y: Real,
    pub z: Real,
    pub w: Real,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`: one body (`child_frame_id`) in the world frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage` on `/tf`: the tracked bodies' poses at a cycle, so that
/// Foxglove's 3D panel and RViz show them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// The frame the bodies' poses on `/tf` are in: motion capture's world, turned z up.
pub const WORLD_FRAME: &str = "world";

/// A message type as a log names and describes it.
pub struct MessageType {
    /// The ROS 2 name, `pkg/msg/Type`, which is also the MCAP schema name.
    pub name: &'static str,
    /// Its `.msg` definition.
    pub definition: &'static str,
    /// The types its fields use, in the order the concatenated definition lists them.
    pub dependencies: &'static [&'static MessageType],
}

const TIME: MessageType =
    MessageType { name: "builtin_interfaces/msg/Time", definition: "int32 sec\nuint32 nanosec\n", dependencies: &[] };
const HEADER: MessageType = MessageType {
    name: "std_msgs/msg/Header",
    definition: "builtin_interfaces/Time stamp\nstring frame_id\n",
    dependencies: &[&TIME],
};
pub const JOINT_STATE: MessageType = MessageType {
    name: "sensor_msgs/msg/JointState",
    definition: "std_msgs/Header header\n\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
    dependencies: &[&HEADER, &TIME],
};
const JOINT_CYCLE: MessageType = MessageType {
    name: "softtrack_msgs/msg/JointCycle",
    definition: include_str!("../../../ros2/softtrack_msgs/msg/JointCycle.msg"),
    dependencies: &[],
};
pub const CYCLE: MessageType = MessageType {
    name: "softtrack_msgs/msg/Cycle",
    definition: include_str!("../../../ros2/softtrack_msgs/msg/Cycle.msg"),
    dependencies: &[&JOINT_CYCLE],
};
pub const EVENT: MessageType = MessageType {
    name: "softtrack_msgs/msg/Event",
    definition: include_str!("../../../ros2/softtrack_msgs/msg/Event.msg"),
    dependencies: &[],
};
pub const LOOP_TIMING: MessageType = MessageType {
    name: "softtrack_msgs/msg/LoopTiming",
    definition: include_str!("../../../ros2/softtrack_msgs/msg/LoopTiming.msg"),
    dependencies: &[],
};

const VECTOR3: MessageType = MessageType {
    name: "geometry_msgs/msg/Vector3",
    definition: "float64 x\nfloat64 y\nfloat64 z\n",
    dependencies: &[],
};
const QUATERNION: MessageType = MessageType {
    name: "geometry_msgs/msg/Quaternion",
    definition: "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    dependencies: &[],
};
const TRANSFORM: MessageType = MessageType {
    name: "geometry_msgs/msg/Transform",
    definition: "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
    dependencies: &[&VECTOR3, &QUATERNION],
};
const TRANSFORM_STAMPED: MessageType = MessageType {
    name: "geometry_msgs/msg/TransformStamped",
    definition: "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
    dependencies: &[&HEADER, &TIME, &TRANSFORM, &VECTOR3, &QUATERNION],
};
pub const TF_MESSAGE: MessageType = MessageType {
    name: "tf2_msgs/msg/TFMessage",
    definition: "geometry_msgs/TransformStamped[] transforms\n",
    dependencies: &[&TRANSFORM_STAMPED, &HEADER, &TIME, &TRANSFORM, &VECTOR3, &QUATERNION],
};

/// The topics of a log, and the type each carries.
pub const JOINT_STATES_TOPIC: &str = "/joint_states";
pub const CYCLE_TOPIC: &str = "/softtrack/cycle";
pub const EVENTS_TOPIC: &str = "/softtrack/events";
pub const LOOP_TOPIC: &str = "/softtrack/loop";
pub const TF_TOPIC: &str = "/tf";

/// The QoS rosbag2 records for a reliable, volatile publisher, as the `offered_qos_profiles`
/// channel metadata it reads back for `ros2 bag play`. Durations are "infinite".
pub const OFFERED_QOS_PROFILES: &str = "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false";

impl LogEncoding {
    /// The MCAP channel message encoding.
    pub fn message_encoding(self) -> &'static str {
        match self {
            LogEncoding::Cdr => "cdr",
            LogEncoding::Json => "json",
        }
    }

    /// The MCAP schema encoding.
    pub fn schema_encoding(self) -> &'static str {
        match self {
            LogEncoding::Cdr => "ros2msg",
            LogEncoding::Json => "jsonschema",
        }
    }

    /// The MCAP header profile.
    pub fn profile(self) -> &'static str {
        match self {
            LogEncoding::Cdr => "ros2",
            LogEncoding::Json => "",
        }
    }

    /// The schema data of `ty` in this encoding.
    pub fn schema(self, ty: &MessageType) -> String {
        match self {
            LogEncoding::Cdr => ty.concatenated(),
            LogEncoding::Json => json_schema(ty).to_string(),
        }
    }

    /// Append `message` in this encoding to `buf`.
    pub fn encode<T: Serialize>(self, message: &T, buf: &mut Vec<u8>) {
        let written = match self {
            LogEncoding::Cdr => {
                buf.extend_from_slice(&CDR_LE);
                // Alignment counts from the end of the encapsulation header: the serializer
                // counts from where it starts writing.
                cdr_encoding::to_writer::<_, byteorder::LittleEndian, _>(&mut *buf, message).map_err(|e| e.to_string())
            }
            LogEncoding::Json => serde_json::to_writer(&mut *buf, message).map_err(|e| e.to_string()),
        };
        // Our message types have no map, no unsized sequence and no I/O to fail on.
        written.expect("a log message always encodes");
    }

    /// Read one message of this encoding.
    pub fn decode<'de, T: Deserialize<'de>>(self, bytes: &'de [u8]) -> Result<T, String> {
        match self {
            LogEncoding::Cdr => {
                let Some(body) = bytes.strip_prefix(&CDR_LE[..2]) else {
                    return Err(format!(
                        "not little-endian CDR: the encapsulation header is {:02x?}, not 00 01",
                        &bytes[..bytes.len().min(2)]
                    ));
                };
                // Two option bytes follow the representation id.
                let body = body.get(2..).ok_or("cut off in its encapsulation header")?;
                let (message, used) =
                    cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body).map_err(|e| e.to_string())?;
                // A writer may pad the end to a multiple of 4; anything more is not this type.
                if body.len() - used > 3 {
                    return Err(format!("{} bytes left over after the message", body.len() - used));
                }
                Ok(message)
            }
            LogEncoding::Json => serde_json::from_slice(bytes).map_err(|e| e.to_string()),
        }
    }

    /// The encoding whose MCAP message encoding is `name`.
    pub fn of_message_encoding(name: &str) -> Option<LogEncoding> {
        [LogEncoding::Cdr, LogEncoding::Json].into_iter().find(|e| e.message_encoding() == name)
    }
}

/// Representation id CDR_LE (XCDR1 little-endian), then two option bytes.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

impl MessageType {
    /// The definition as ROS 2 stores it in a bag: this type's own text, then each
    /// dependency after a line of 80 `=` and `MSG: pkg/Type`.
    pub fn concatenated(&self) -> String {
        let mut text = self.definition.to_string();
        for dep in self.dependencies {
            text.push_str(&"=".repeat(80));
            text.push_str("\nMSG: ");
            text.push_str(&dep.name.replace("/msg/", "/"));
            text.push('\n');
            text.push_str(dep.definition);
        }
        text
    }

    /// The fields of the definition, as (type, name), comments and blank lines left out.
    fn fields(&self) -> impl Iterator<Item = (&'static str, &'static str)> {
        self.definition.lines().filter_map(|line| {
            let line = line.split('#').next().unwrap_or("").trim();
            let mut words = line.split_whitespace();
            Some((words.next()?, words.next()?))
        })
    }
}

/// The JSON Schema of `ty`, made from its `.msg` definition: what Foxglove shows for a JSON
/// log's fields. A float64 may be null (a non-finite value).
fn json_schema(ty: &MessageType) -> serde_json::Value {
    use serde_json::json;
    fn of_type(ty: &MessageType, field_type: &str) -> serde_json::Value {
        if let Some(element) = field_type.strip_suffix("[]") {
            return json!({ "type": "array", "items": of_type(ty, element) });
        }
        match field_type {
            "float64" | "float32" => json!({ "type": ["number", "null"] }),
            "bool" => json!({ "type": "boolean" }),
            "string" => json!({ "type": "string" }),
            t if t.starts_with("int") || t.starts_with("uint") => json!({ "type": "integer" }),
            nested => {
                let dep = ty
                    .dependencies
                    .iter()
                    .find(|d| d.name.replace("/msg/", "/") == nested)
                    .unwrap_or_else(|| panic!("{}: field type {nested} is not among its dependencies", ty.name));
                object(ty, dep)
            }
        }
    }
    fn object(root: &MessageType, ty: &MessageType) -> serde_json::Value {
        let properties: serde_json::Map<String, serde_json::Value> =
            ty.fields().map(|(t, name)| (name.to_string(), of_type(root, t))).collect();
        let required: Vec<&str> = ty.fields().map(|(_, name)| name).collect();
        json!({ "type": "object", "properties": properties, "required": required, "additionalProperties": false })
    }
    let mut schema = object(ty, ty);
    schema["title"] = json!(ty.name);
    schema
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_state() -> JointState {
        JointState {
            header: Header { stamp: Time::of(1.25), frame_id: String::new() },
            name: vec!["abad".into(), "fe".into()],
            position: vec![Real(0.2), Real(f64::NAN)],
            velocity: vec![],
            effort: vec![],
        }
    }

    /// The bytes a ROS 2 node would publish for this JointState, laid out by hand from the
    /// XCDR1 rules: each primitive aligned to its size, counted from after the header.
    #[test]
    fn joint_state_has_the_xcdr1_layout() {
        let mut buf = Vec::new();
        LogEncoding::Cdr.encode(&sample_state(), &mut buf);
        let mut want = vec![0, 1, 0, 0];
        want.extend(1i32.to_le_bytes()); // stamp.sec
        want.extend(250_000_000u32.to_le_bytes()); // stamp.nanosec
        want.extend(1u32.to_le_bytes()); // frame_id: length with its NUL
        want.push(0);
        want.extend([0; 3]); // to 4
        want.extend(2u32.to_le_bytes()); // name[]
        want.extend(5u32.to_le_bytes());
        want.extend(b"abad\0");
        want.extend([0; 3]);
        want.extend(3u32.to_le_bytes());
        want.extend(b"fe\0");
        want.push(0); // to 4
        want.extend(2u32.to_le_bytes()); // position[]
        want.extend([0; 4]); // its f64s align to 8
        want.extend(0.2f64.to_le_bytes());
        want.extend(f64::NAN.to_le_bytes());
        want.extend(0u32.to_le_bytes()); // velocity[]
        want.extend(0u32.to_le_bytes()); // effort[]
        assert_eq!(buf, want);
    }

    #[test]
    fn every_message_round_trips_in_both_encodings_bit_for_bit() {
        let cycle = Cycle {
            time_s: Real(0.1 + 0.2),
            truth_known: true,
            joints: vec![
                JointCycle { reference_rad: Real(0.6981), command_percent: Real(-0.0), ..Default::default() },
                JointCycle {
                    true_rad: Real(f64::MIN_POSITIVE),
                    true_velocity_rad_per_s: Real(1e-300),
                    ..Default::default()
                },
            ],
        };
        let event = Event { time_s: Real(30.0), kind: "stop".into(), message: "completed \"ü\"".into() };
        let timing = LoopTiming { period_s: Real(0.01), compute_s: Real(1e-6), missed: 3, overrun: true };
        let tf = TfMessage {
            transforms: vec![TransformStamped {
                header: Header { stamp: Time::of(0.25), frame_id: WORLD_FRAME.into() },
                child_frame_id: "upper_arm".into(),
                transform: Transform {
                    translation: Vector3 { x: Real(0.1), y: Real(-0.0), z: Real(1.07) },
                    rotation: Quaternion { x: Real(0.0), y: Real(0.6), z: Real(0.0), w: Real(0.8) },
                },
            }],
        };
        for encoding in [LogEncoding::Cdr, LogEncoding::Json] {
            let mut buf = Vec::new();
            encoding.encode(&cycle, &mut buf);
            assert_eq!(encoding.decode::<Cycle>(&buf).unwrap(), cycle);
            buf.clear();
            encoding.encode(&event, &mut buf);
            assert_eq!(encoding.decode::<Event>(&buf).unwrap(), event);
            buf.clear();
            encoding.encode(&timing, &mut buf);
            assert_eq!(encoding.decode::<LoopTiming>(&buf).unwrap(), timing);
            buf.clear();
            encoding.encode(&sample_state(), &mut buf);
            let back: JointState = encoding.decode(&buf).unwrap();
            assert_eq!(back.position[0].0.to_bits(), 0.2f64.to_bits());
            assert!(back.position[1].0.is_nan(), "{encoding:?}");
            buf.clear();
            encoding.encode(&tf, &mut buf);
            assert_eq!(encoding.decode::<TfMessage>(&buf).unwrap(), tf);
        }
    }

    #[test]
    fn definitions_name_only_known_types_and_match_the_serde_fields() {
        // The field names of each definition are those the struct serializes (compared
        // sorted, as serde_json's map keeps them); the order is what the CDR layout test
        // above and the rosbags test of the suite check.
        fn keys<T: Serialize>(value: &T) -> Vec<String> {
            let text = serde_json::to_string(value).unwrap();
            let map: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text).unwrap();
            map.keys().cloned().collect()
        }
        let sorted = |ty: &MessageType| {
            let mut names: Vec<String> = ty.fields().map(|(_, n)| n.to_string()).collect();
            names.sort();
            names
        };
        assert_eq!(keys(&Cycle::default()), sorted(&CYCLE));
        assert_eq!(keys(&JointCycle::default()), sorted(&JOINT_CYCLE));
        assert_eq!(keys(&Event::default()), sorted(&EVENT));
        assert_eq!(keys(&LoopTiming::default()), sorted(&LOOP_TIMING));
        assert_eq!(keys(&sample_state()), sorted(&JOINT_STATE));
        assert_eq!(keys(&TfMessage::default()), sorted(&TF_MESSAGE));
        assert_eq!(keys(&TransformStamped::default()), sorted(&TRANSFORM_STAMPED));
        assert_eq!(keys(&Transform::default()), sorted(&TRANSFORM));
        assert_eq!(keys(&Quaternion::default()), sorted(&QUATERNION));
        assert_eq!(keys(&Vector3::default()), sorted(&VECTOR3));
        for ty in [&CYCLE, &EVENT, &LOOP_TIMING, &JOINT_STATE, &TF_MESSAGE] {
            let _ = json_schema(ty); // panics on a type it cannot resolve
        }
    }

    #[test]
    fn concatenated_definitions_have_the_ros2_separators() {
        let text = JOINT_STATE.concatenated();
        let separator = format!("{}\nMSG: std_msgs/Header\n", "=".repeat(80));
        assert!(text.starts_with("std_msgs/Header header\n"));
        assert!(text.contains(&separator), "{text}");
        assert!(text.ends_with("MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"), "{text}");
    }

    #[test]
    fn damaged_cdr_is_an_error_not_a_panic() {
        let mut buf = Vec::new();
        LogEncoding::Cdr.encode(&sample_state(), &mut buf);
        for cut in 0..buf.len() {
            assert!(LogEncoding::Cdr.decode::<JointState>(&buf[..cut]).is_err(), "cut at {cut}");
        }
        let mut big_endian = buf.clone();
        big_endian[1] = 0;
        assert!(LogEncoding::Cdr.decode::<JointState>(&big_endian).unwrap_err().contains("little-endian"));
        let mut huge = buf;
        huge[20..24].copy_from_slice(&u32::MAX.to_le_bytes()); // name[] length
        let r = LogEncoding::Cdr.decode::<JointState>(&huge);
        assert!(r.is_err(), "{r:?}");
    }
}
