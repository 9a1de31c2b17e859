//! `--ros2`: the run as a node of the ROS 2 graph, over DDS (RustDDS, through `ros2-client`;
//! no ROS 2 installation needed). It publishes the running trial's messages, the log's own
//! (`/joint_states` stamped with the wall clock, `/softtrack/cycle`, `/softtrack/events`,
//! `/softtrack/loop`, the same CDR bytes), the run's state on `/softtrack/status`, the robot
//! on `/robot_description`; and it receives the references of `topic` trajectories.
//!
//! Nothing here may slow the control loop: a message is copied into a buffer from a pool and
//! handed to the node's thread through a bounded queue, and one that does not fit is dropped
//! (counted), never waited for. The thread publishes, takes what the reference topics
//! brought into their feeds, and watches the graph for a reference topic of another type.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile, Subscription,
    qos::{Durability, History, Reliability, WhenFull},
};
use serde::{Deserialize, Serialize};

use crate::experiment::config::{Ros2Settings, TopicMessage, check_domain_id};
use crate::experiment::control::Reference;
use crate::experiment::trajectory::{Feed, TopicReference};
use crate::records::live::Topic;
use crate::records::messages::{self, Time};

/// How many messages may wait for the node's thread: two seconds of a 100 Hz trial's.
const QUEUE: usize = 1024;

/// How long joining waits for the graph to show a reference topic's publishers, at most:
/// RustDDS had found Fast DDS's publishers 1.2 s after joining, every time measured.
const DISCOVERY_WAIT: Duration = Duration::from_secs(3);

#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    #[error("ROS_DOMAIN_ID={value}: {why}")]
    DomainEnv { value: String, why: String },
    #[error(
        "--ros2: no network interface can multicast, so no other node could find this one \
         (DDS discovery multicasts); bring one up, or on a computer alone: ip link set lo multicast on"
    )]
    NoMulticast,
    #[error("--ros2: cannot join DDS domain {domain} as {node}: {why}")]
    Join { domain: u16, node: String, why: String },
    #[error(
        "{topic} is published as {found} in the ROS 2 graph, but the reference of {joint} reads it as {expected} \
         (message = \"{message}\" in its trajectory)"
    )]
    TypeMismatch { topic: String, found: String, expected: String, joint: String, message: &'static str },
    #[error("the references of {first} and {second} both read {topic}, as different message types")]
    TwoTypes { topic: String, first: String, second: String },
}

/// The domain a node joins: `[ros2] domain_id`, else `ROS_DOMAIN_ID`, else 0.
pub fn domain_id(settings: &Ros2Settings) -> Result<u16, Ros2Error> {
    if let Some(id) = settings.domain_id {
        return Ok(id);
    }
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(value) if value.trim().is_empty() => Ok(0),
        Ok(value) => {
            let id = value.trim().parse::<u32>().map_err(|_| Ros2Error::DomainEnv {
                value: value.clone(),
                why: "must be a DDS domain id, a number from 0 to 232".into(),
            })?;
            check_domain_id(id).map_err(|why| Ros2Error::DomainEnv { value, why })
        }
    }
}

/// Whether any interface is up and can multicast (getifaddrs).
fn can_multicast() -> bool {
    let mut list: *mut libc::ifaddrs = std::ptr::null_mut();
    // SAFETY: getifaddrs fills `list` with a linked list that freeifaddrs releases; it is
    // only read in between.
    unsafe {
        if libc::getifaddrs(&mut list) != 0 {
            // Cannot tell: let DDS try.
            return true;
        }
        let mut found = false;
        let mut at = list;
        while !at.is_null() {
            let flags = (*at).ifa_flags;
            let wanted = (libc::IFF_UP | libc::IFF_MULTICAST) as libc::c_uint;
            found |= flags & wanted == wanted;
            at = (*at).ifa_next;
        }
        libc::freeifaddrs(list);
        found
    }
}

/// What a run's node is, fully named.
#[derive(Clone, Debug)]
pub struct NodeInfo {
    pub domain: u16,
    /// `/namespace/name`.
    pub node: String,
    /// The topics under which the trial's messages go, by [`Topic`].
    pub topics: Names,
}

/// The full names of the topics the node publishes.
#[derive(Clone, Debug)]
pub struct Names {
    pub joint_states: String,
    pub robot_description: String,
    pub cycle: String,
    pub events: String,
    pub loop_timing: String,
    pub status: String,
}

impl Names {
    /// The log's topics, relative to the node as ROS 2 names them: `joint_states` and
    /// `robot_description` under its namespace, the rest private to it (`~/cycle`), so that
    /// with the defaults they are the log's `/softtrack/cycle`.
    fn of(settings: &Ros2Settings) -> Names {
        let ns = settings.namespace.trim_end_matches('/');
        let private = format!("{ns}/{}", settings.node);
        Names {
            joint_states: format!("{ns}/joint_states"),
            robot_description: format!("{ns}/robot_description"),
            cycle: format!("{private}/cycle"),
            events: format!("{private}/events"),
            loop_timing: format!("{private}/loop"),
            status: format!("{private}/status"),
        }
    }
}

/// A run's state, on `/softtrack/status` as a `diagnostic_msgs/msg/DiagnosticStatus`: level
/// 1 (warn) for a trial that aborted, else 0.
#[derive(Clone, Debug)]
pub struct RunState {
    pub state: &'static str,
    pub case: String,
    pub repetition: u32,
    /// 1-based, of `trials`, in plan order.
    pub trial: usize,
    pub trials: usize,
    pub run_dir: String,
    pub level: u8,
    /// How the last trial ended, when one has.
    pub detail: String,
}

/// The running node.
pub struct Ros2Node {
    info: NodeInfo,
    outgoing: SyncSender<Outgoing>,
    /// The pool of message buffers, taken by the trial shown.
    spare: Mutex<Option<Receiver<Vec<u8>>>>,
    showing: AtomicBool,
    dropped: AtomicU64,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
}

enum Outgoing {
    Message(Topic, Vec<u8>),
    Status(RunState),
    /// Everything before it published: leave the graph.
    Close,
}

impl std::fmt::Debug for Ros2Node {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ros2Node").field("info", &self.info).finish_non_exhaustive()
    }
}

/// One reference topic and the joints that read it.
struct Reading {
    topic: String,
    message: TopicMessage,
    /// (joint, element index, feed).
    joints: Vec<(String, usize, Feed)>,
}

/// The reference topics of `references` ((joint, reference) pairs), one reading per topic.
fn readings(references: &[(String, TopicReference)]) -> Result<Vec<Reading>, Ros2Error> {
    let mut out: Vec<Reading> = Vec::new();
    for (joint, r) in references {
        match out.iter_mut().find(|x| x.topic == r.topic) {
            Some(x) if x.message != r.message => {
                return Err(Ros2Error::TwoTypes {
                    topic: r.topic.clone(),
                    first: x.joints[0].0.clone(),
                    second: joint.clone(),
                });
            }
            Some(x) => x.joints.push((joint.clone(), r.index, r.feed.clone())),
            None => out.push(Reading {
                topic: r.topic.clone(),
                message: r.message,
                joints: vec![(joint.clone(), r.index, r.feed.clone())],
            }),
        }
    }
    Ok(out)
}

impl Ros2Node {
    /// Join the graph as `settings` says, publishing `robot_description` (a URDF) and
    /// feeding `references`. Fails at once rather than running unseen: no interface that
    /// can multicast, a bad `ROS_DOMAIN_ID`, a reference topic already in the graph with
    /// another type.
    pub fn join(
        settings: &Ros2Settings,
        robot_description: String,
        references: &[(String, TopicReference)],
    ) -> Result<Arc<Ros2Node>, Ros2Error> {
        let domain = domain_id(settings)?;
        if !can_multicast() {
            return Err(Ros2Error::NoMulticast);
        }
        let readings = readings(references)?;
        let info = NodeInfo {
            domain,
            node: format!("{}/{}", settings.namespace.trim_end_matches('/'), settings.node),
            topics: Names::of(settings),
        };
        let (outgoing, queue) = mpsc::sync_channel(QUEUE);
        let (spare_tx, spare_rx) = mpsc::channel();
        let (ready_tx, ready_rx) = mpsc::sync_channel(1);
        let settings = settings.clone();
        let names = info.topics.clone();
        let thread = std::thread::Builder::new()
            .name("softtrack-ros2".into())
            .spawn(move || {
                let joined = Joined::new(domain, &settings, &names, robot_description, readings);
                match joined {
                    Ok(joined) => {
                        let _ = ready_tx.send(joined.check_types(DISCOVERY_WAIT));
                        joined.serve(queue, spare_tx);
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                    }
                }
            })
            .map_err(|e| Ros2Error::Join { domain, node: info.node.clone(), why: e.to_string() })?;
        // The thread answers once it has joined and looked at the graph (a second at most).
        match ready_rx.recv_timeout(DISCOVERY_WAIT + Duration::from_secs(10)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(Ros2Error::Join {
                    domain,
                    node: info.node.clone(),
                    why: "DDS did not start within 10 s".into(),
                });
            }
        }
        Ok(Arc::new(Ros2Node {
            info,
            outgoing,
            spare: Mutex::new(Some(spare_rx)),
            showing: AtomicBool::new(false),
            dropped: AtomicU64::new(0),
            thread: Mutex::new(Some(thread)),
        }))
    }

    pub fn info(&self) -> &NodeInfo {
        &self.info
    }

    /// Messages the node's queue had no room for.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The trial starting now is published, if no other is: its stream, until it is dropped.
    pub fn show(self: &Arc<Ros2Node>) -> Option<GraphStream> {
        self.showing.compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire).ok()?;
        let spare = self.spare.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take();
        Some(GraphStream { node: Arc::clone(self), spare, origin_ns: None })
    }

    /// Publish the run's state (never waits: a full queue drops it, as any message).
    pub fn status(&self, state: RunState) {
        if self.outgoing.try_send(Outgoing::Status(state)).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Publish what is queued, then leave the graph (the last status reaches subscribers
    /// that are still there; DDS is given up to a second).
    pub fn close(&self) {
        let thread = self.thread.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take();
        if let Some(thread) = thread {
            // Queued after everything sent before: the thread publishes those, then ends.
            let _ = self.outgoing.send(Outgoing::Close);
            let _ = thread.join();
        }
    }
}

impl Drop for Ros2Node {
    fn drop(&mut self) {
        self.close();
    }
}

/// The node's side of the one trial being published.
pub struct GraphStream {
    node: Arc<Ros2Node>,
    spare: Option<Receiver<Vec<u8>>>,
    /// The wall clock at trial time 0, in ns since the epoch, fixed at the first stamp.
    origin_ns: Option<u64>,
}

impl GraphStream {
    /// Send a CDR message of `topic` (its 4-byte encapsulation header included).
    pub fn send(&mut self, topic: Topic, cdr: &[u8]) {
        let mut buf = self.spare.as_ref().and_then(|s| s.try_recv().ok()).unwrap_or_default();
        buf.clear();
        buf.extend_from_slice(cdr);
        match self.node.outgoing.try_send(Outgoing::Message(topic, buf)) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.node.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// The wall-clock stamp of the cycle at trial time `time_s`: the wall clock when the
    /// trial's first message was stamped, plus trial time since, so that stamps are as
    /// evenly spaced as the log's and one is the other plus a constant.
    pub fn stamp(&mut self, time_s: f64) -> Time {
        let at = messages::ns(time_s);
        let origin = *self.origin_ns.get_or_insert_with(|| {
            let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
            (now.as_nanos() as u64).saturating_sub(at)
        });
        let ns = origin + at;
        Time { sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX), nanosec: (ns % 1_000_000_000) as u32 }
    }
}

impl Drop for GraphStream {
    fn drop(&mut self) {
        *self.node.spare.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = self.spare.take();
        self.node.showing.store(false, Ordering::Release);
    }
}

/// A CDR message as the log holds it, published as it is: serde's CDR serializer writes a
/// tuple of bytes as the bytes, and the payload's alignment starts where the log's did,
/// after the encapsulation header (which DDS writes itself).
struct Cdr(Vec<u8>);

impl Serialize for Cdr {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let body = self.0.get(4..).unwrap_or_default();
        let mut t = s.serialize_tuple(body.len())?;
        for b in body {
            t.serialize_element(b)?;
        }
        t.end()
    }
}

/// `std_msgs/msg/String`.
#[derive(Serialize)]
struct StringMessage {
    data: String,
}

/// `std_msgs/msg/Float64`.
#[derive(Deserialize)]
struct Float64 {
    data: f64,
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Deserialize)]
#[allow(dead_code)]
struct RosDuration {
    sec: i32,
    nanosec: u32,
}

/// `trajectory_msgs/msg/JointTrajectoryPoint`.
#[derive(Deserialize)]
#[allow(dead_code)]
struct JointTrajectoryPoint {
    positions: Vec<f64>,
    velocities: Vec<f64>,
    accelerations: Vec<f64>,
    effort: Vec<f64>,
    time_from_start: RosDuration,
}

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Serialize)]
struct KeyValue {
    key: String,
    value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Serialize)]
struct DiagnosticStatus {
    level: u8,
    name: String,
    message: String,
    hardware_id: String,
    values: Vec<KeyValue>,
}

enum ReferenceSubscription {
    Float64(Subscription<Float64>),
    Point(Subscription<JointTrajectoryPoint>),
}

/// The node, joined, on its thread.
struct Joined {
    context: Context,
    _node: Node,
    node_name: String,
    joint_states: Publisher<Cdr>,
    cycle: Publisher<Cdr>,
    events: Publisher<Cdr>,
    loop_timing: Publisher<Cdr>,
    status: Publisher<DiagnosticStatus>,
    _robot_description: Publisher<StringMessage>,
    readings: Vec<(Reading, ReferenceSubscription)>,
}

/// QoS as ROS 2 names them: sensor data (best effort, keep last 5), the default (reliable,
/// keep last 10), and latched (reliable, transient local) for what a late subscriber needs.
fn sensor_data() -> QosProfile {
    QosProfile::subscription_default().history(History::KeepLast { depth: 5 })
}

/// A reliable publisher whose window is full drops the message rather than wait: the
/// thread keeps up with every other subscriber.
fn telemetry() -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::Reliable { when_full: WhenFull::Fail })
        .history(History::KeepLast { depth: 10 })
}

fn latched(depth: usize) -> QosProfile {
    QosProfile::subscription_default()
        .reliability(Reliability::Reliable { when_full: WhenFull::Wait(Duration::from_millis(100)) })
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth })
}

impl Joined {
    fn new(
        domain: u16,
        settings: &Ros2Settings,
        names: &Names,
        robot_description: String,
        readings: Vec<Reading>,
    ) -> Result<Joined, Ros2Error> {
        let node_name = format!("{}/{}", settings.namespace.trim_end_matches('/'), settings.node);
        let fail = |why: String| Ros2Error::Join { domain, node: node_name.clone(), why };
        let context =
            Context::with_options(ContextOptions::new().domain_id(domain)).map_err(|e| fail(e.to_string()))?;
        let mut node = context
            .new_node(
                NodeName::new(&settings.namespace, &settings.node).map_err(|e| fail(format!("{e:?}")))?,
                // No parameter services: nothing would answer them (the node is not spun).
                NodeOptions::new().enable_rosout(false).start_parameter_services(false),
            )
            .map_err(|e| fail(e.to_string()))?;
        let publisher = |name: &str, (package, ty): (&str, &str), qos: QosProfile| {
            let name = Name::parse(name).map_err(|e| fail(format!("{name}: {e:?}")))?;
            let topic =
                node.create_topic(&name, MessageTypeName::new(package, ty), &qos).map_err(|e| fail(e.to_string()))?;
            Ok::<_, Ros2Error>(topic)
        };
        let topics = [
            publisher(&names.joint_states, ("sensor_msgs", "JointState"), sensor_data())?,
            publisher(&names.cycle, ("softtrack_msgs", "Cycle"), telemetry())?,
            publisher(&names.events, ("softtrack_msgs", "Event"), latched(100))?,
            publisher(&names.loop_timing, ("softtrack_msgs", "LoopTiming"), telemetry())?,
            publisher(&names.status, ("diagnostic_msgs", "DiagnosticStatus"), latched(1))?,
            publisher(&names.robot_description, ("std_msgs", "String"), latched(1))?,
        ];
        let mut subscribed = Vec::new();
        for r in readings {
            let name = Name::parse(&r.topic).map_err(|e| fail(format!("{}: {e:?}", r.topic)))?;
            let (package, ty) = r.message.ros_type();
            // Best effort takes from reliable and best-effort publishers alike.
            let qos = QosProfile::subscription_default().history(History::KeepLast { depth: 10 });
            let topic =
                node.create_topic(&name, MessageTypeName::new(package, ty), &qos).map_err(|e| fail(e.to_string()))?;
            let sub = match r.message {
                TopicMessage::Float64 => ReferenceSubscription::Float64(
                    node.create_subscription(&topic, None).map_err(|e| fail(e.to_string()))?,
                ),
                TopicMessage::JointTrajectoryPoint => ReferenceSubscription::Point(
                    node.create_subscription(&topic, None).map_err(|e| fail(e.to_string()))?,
                ),
            };
            subscribed.push((r, sub));
        }
        let make = |node: &mut Node, i: usize| node.create_publisher(&topics[i], None).map_err(|e| fail(e.to_string()));
        let joint_states = make(&mut node, 0)?;
        let cycle = make(&mut node, 1)?;
        let events = make(&mut node, 2)?;
        let loop_timing = make(&mut node, 3)?;
        let status = node.create_publisher(&topics[4], None).map_err(|e| fail(e.to_string()))?;
        let robot = node.create_publisher(&topics[5], None).map_err(|e| fail(e.to_string()))?;
        // Latched: whoever subscribes later gets it.
        let _ = robot.publish(StringMessage { data: robot_description });
        Ok(Joined {
            context,
            _node: node,
            node_name,
            joint_states,
            cycle,
            events,
            loop_timing,
            status,
            _robot_description: robot,
            readings: subscribed,
        })
    }

    /// A reference topic that another node publishes with another type, if any.
    fn mismatch(&self) -> Option<Ros2Error> {
        // Publishers as DDS discovered them: topics named as DDS names them (`rt/…`).
        let writers = self.context.domain_participant().discovered_writers();
        self.readings.iter().find_map(|(r, _)| {
            let (package, ty) = r.message.ros_type();
            let expected = MessageTypeName::new(package, ty).dds_msg_type();
            let dds_name = format!("rt{}", r.topic);
            let other = writers
                .iter()
                .map(|w| &w.publication_topic_data)
                .find(|t| t.topic_name == dds_name && t.type_name != expected)?;
            Some(Ros2Error::TypeMismatch {
                topic: r.topic.clone(),
                found: ros_type_of(&other.type_name),
                expected: format!("{package}/msg/{ty}"),
                joint: r.joints[0].0.clone(),
                message: match r.message {
                    TopicMessage::Float64 => "float64",
                    TopicMessage::JointTrajectoryPoint => "joint_trajectory_point",
                },
            })
        })
    }

    /// Give discovery up to `wait` to show the reference topics' publishers, then refuse
    /// one of another type. (With no reference topics there is nothing to wait for.)
    fn check_types(&self, wait: Duration) -> Result<(), Ros2Error> {
        if self.readings.is_empty() {
            return Ok(());
        }
        let until = Instant::now() + wait;
        loop {
            if let Some(e) = self.mismatch() {
                return Err(e);
            }
            if Instant::now() >= until {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn serve(self, queue: Receiver<Outgoing>, spare: Sender<Vec<u8>>) {
        let mut last_check = Instant::now();
        let mut reported = false;
        let mut malformed: Vec<String> = Vec::new();
        loop {
            match queue.recv_timeout(Duration::from_millis(2)) {
                Ok(Outgoing::Message(topic, buf)) => {
                    let publisher = match topic {
                        Topic::JointStates => Some(&self.joint_states),
                        Topic::Cycle => Some(&self.cycle),
                        Topic::Events => Some(&self.events),
                        Topic::Loop => Some(&self.loop_timing),
                        // Motion capture's poses stay in the log: the lab's own NatNet node
                        // is what publishes them to /tf, and two would fight over frames.
                        Topic::Tf => None,
                    };
                    if let Some(p) = publisher {
                        // A message DDS cannot take now (a reliable window full) is dropped.
                        let _ = p.publish(Cdr(buf.clone()));
                    }
                    let _ = spare.send(buf);
                }
                Ok(Outgoing::Status(state)) => {
                    let _ = self.status.publish(self.diagnostic(&state));
                }
                Ok(Outgoing::Close) => {
                    // Reliable subscribers are given a moment for what was just published.
                    std::thread::sleep(Duration::from_millis(200));
                    return;
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return,
            }
            self.take_references(&mut malformed);
            if !reported && !self.readings.is_empty() && last_check.elapsed() > Duration::from_millis(500) {
                last_check = Instant::now();
                if let Some(e) = self.mismatch() {
                    eprintln!("ros2: {e}; the reference holds still");
                    reported = true;
                }
            }
        }
    }

    /// Put what the reference topics brought into their feeds: every message in order, so
    /// that a feed holds the last.
    fn take_references(&self, malformed: &mut Vec<String>) {
        for (reading, sub) in &self.readings {
            loop {
                let sample = match sub {
                    ReferenceSubscription::Float64(s) => match s.take() {
                        Ok(Some((m, _))) => {
                            Some(vec![Reference { angle: m.data, velocity: 0.0, acceleration: 0.0 }; 1])
                        }
                        _ => None,
                    },
                    ReferenceSubscription::Point(s) => match s.take() {
                        Ok(Some((m, _))) => Some(
                            (0..m.positions.len())
                                .map(|i| Reference {
                                    angle: m.positions[i],
                                    velocity: m.velocities.get(i).copied().unwrap_or(0.0),
                                    acceleration: m.accelerations.get(i).copied().unwrap_or(0.0),
                                })
                                .collect(),
                        ),
                        _ => None,
                    },
                };
                let Some(sample) = sample else { break };
                // (A Float64 reference's index is 0: the file may not give it another.)
                for (joint, index, feed) in &reading.joints {
                    match sample.get(*index) {
                        Some(r) if r.angle.is_finite() && r.velocity.is_finite() && r.acceleration.is_finite() => {
                            feed.put(*r)
                        }
                        _ => {
                            if !malformed.contains(joint) {
                                eprintln!(
                                    "ros2: a message on {} has no finite element {index} for {joint}; such messages are ignored",
                                    reading.topic
                                );
                                malformed.push(joint.clone());
                            }
                        }
                    }
                }
            }
        }
    }

    fn diagnostic(&self, s: &RunState) -> DiagnosticStatus {
        let message = if s.trial == 0 {
            s.state.to_string()
        } else {
            format!("{}: trial {} of {}, case {}, repetition {}", s.state, s.trial, s.trials, s.case, s.repetition)
        };
        let kv = |key: &str, value: String| KeyValue { key: key.into(), value };
        DiagnosticStatus {
            level: s.level,
            name: self.node_name.clone(),
            message: if s.detail.is_empty() { message } else { format!("{message}; {}", s.detail) },
            hardware_id: String::new(),
            values: vec![
                kv("state", s.state.to_string()),
                kv("case", s.case.clone()),
                kv("repetition", s.repetition.to_string()),
                kv("trial", s.trial.to_string()),
                kv("trials", s.trials.to_string()),
                kv("run_dir", s.run_dir.clone()),
            ],
        }
    }
}

/// `pkg::msg::dds_::Type_` as ROS 2 writes it, `pkg/msg/Type`.
fn ros_type_of(dds: &str) -> String {
    dds.replace("::dds_::", "::").trim_end_matches('_').replace("::", "/")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dds_type_names_read_as_ros_writes_them() {
        assert_eq!(ros_type_of("std_msgs::msg::dds_::String_"), "std_msgs/msg/String");
    }

    #[test]
    fn the_topics_are_the_logs_with_the_default_node_and_move_with_its_name() {
        let n = Names::of(&Ros2Settings::default());
        assert_eq!(
            [n.joint_states.as_str(), &n.cycle, &n.events, &n.loop_timing],
            [messages::JOINT_STATES_TOPIC, messages::CYCLE_TOPIC, messages::EVENTS_TOPIC, messages::LOOP_TOPIC]
        );
        let n = Names::of(&Ros2Settings { domain_id: None, node: "arm".into(), namespace: "/lab".into() });
        assert_eq!((n.joint_states.as_str(), n.cycle.as_str()), ("/lab/joint_states", "/lab/arm/cycle"));
    }

    #[test]
    fn a_cdr_message_is_published_byte_for_byte() {
        let state = messages::JointState { name: vec!["abad".into()], ..Default::default() };
        let mut log = Vec::new();
        messages::LogEncoding::Cdr.encode(&state, &mut log);
        let mut again = Vec::new();
        messages::LogEncoding::Cdr.encode(&Cdr(log.clone()), &mut again);
        assert_eq!(again, log);
    }
}
