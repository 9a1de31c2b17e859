//! What `--live` and `--ros2` cost the control loop (`cargo bench --bench live`): one cycle of
//! a two-joint trial logged (joint state and cycle message, encoded and written to an MCAP),
//! without a live view, with one nobody watches, with a client that reads everything, and
//! with a client that subscribed and then stopped reading (its queue stays full, so every
//! message is a dropped one); then without a ROS 2 node, with one no node subscribes to, and
//! with a slow subscriber (another DDS participant, reliable on /softtrack/cycle, taking one
//! message each 50 ms, so that the publisher's window stays full).

use std::net::TcpStream;

use criterion::{Criterion, criterion_group, criterion_main};
use softtrack::records::live::{LiveView, Topic};
use softtrack::records::messages::{LogCompression, LogEncoding};
use softtrack::records::record::TrialWriter;
use softtrack::trial::session::{JointCycle, Observer};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

/// A Foxglove WebSocket client subscribed to every channel the server advertises.
fn subscribed_client(view: &LiveView) -> WebSocket<TcpStream> {
    let mut request = format!("ws://{}", view.addr()).into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let stream = TcpStream::connect(view.addr()).unwrap();
    let (mut ws, _) = tungstenite::client(request, stream).unwrap();
    let mut channels = Vec::new();
    while channels.len() < 4 {
        if let Message::Text(text) = ws.read().unwrap() {
            let op: serde_json::Value = serde_json::from_str(&text).unwrap();
            if op["op"] == "advertise" {
                channels.extend(op["channels"].as_array().unwrap().iter().map(|c| c["id"].as_u64().unwrap()));
            }
        }
    }
    let subscriptions: Vec<_> =
        channels.iter().enumerate().map(|(i, id)| serde_json::json!({"id": i, "channelId": id})).collect();
    let subscribe = serde_json::json!({"op": "subscribe", "subscriptions": subscriptions});
    ws.send(Message::text(subscribe.to_string())).unwrap();
    ws
}

/// A two-joint trial's log into /dev/null, in the plant's default format (CDR, LZ4 chunks).
fn null_writer() -> TrialWriter {
    TrialWriter::create(
        "/dev/null".as_ref(),
        &["abad", "fe"],
        0.01,
        (LogEncoding::Cdr, LogCompression::Lz4),
        Default::default(),
    )
    .unwrap()
}

/// One cycle of a two-joint trial logged to /dev/null (the cost of encoding and writing, not
/// of the disk), the writer first given its view or node by `attach`.
fn per_cycle(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    attach: impl Fn(&mut TrialWriter),
) {
    let joints = [JointCycle { measured: 0.3, ..Default::default() }; 2];
    group.bench_function(name, |b| {
        let mut writer = null_writer();
        attach(&mut writer);
        let mut step = 0u64;
        b.iter(|| {
            step += 1;
            writer.cycle(step as f64 * 0.01, &joints);
        });
        drop(writer.finish());
    });
}

fn cycles(c: &mut Criterion) {
    let mut group = c.benchmark_group("live_per_cycle");
    let mut bench = |name: &str, view: Option<&std::sync::Arc<LiveView>>| {
        per_cycle(&mut group, name, |writer| {
            if let Some(stream) = view.and_then(|v| v.show()) {
                writer.show(stream);
            }
        });
    };
    bench("without_live", None);
    let view = LiveView::serve("127.0.0.1:0".parse().unwrap()).unwrap();
    bench("live_no_client", Some(&view));

    let reading = subscribed_client(&view);
    wait_for_subscription(&view);
    let reader = std::thread::spawn(move || {
        let mut ws = reading;
        let mut n = 0u64;
        while ws.read().is_ok() {
            n += 1;
        }
        n
    });
    bench("live_client_reading", Some(&view));
    drop(view);
    let received = reader.join().unwrap();
    eprintln!("live_client_reading: the client received {received} messages");

    let view = LiveView::serve("127.0.0.1:0".parse().unwrap()).unwrap();
    let stalled = subscribed_client(&view);
    wait_for_subscription(&view);
    bench("live_client_stalled", Some(&view));
    drop(stalled);
    group.finish();
}

/// Until the server has the client's subscription (it arrives asynchronously).
fn wait_for_subscription(view: &std::sync::Arc<LiveView>) {
    let stream = view.show().unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while !stream.wanted(Topic::JointStates) {
        assert!(std::time::Instant::now() < deadline, "the client's subscription never arrived");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}

fn ros2_cycles(c: &mut Criterion) {
    use softtrack::records::ros2::Ros2Node;
    let joints = [JointCycle { measured: 0.3, ..Default::default() }; 2];
    let mut group = c.benchmark_group("ros2_per_cycle");
    let mut bench = |name: &str, node: Option<&std::sync::Arc<Ros2Node>>| {
        per_cycle(&mut group, name, |writer| {
            if let Some(stream) = node.and_then(|n| n.show()) {
                writer.publish(stream);
            }
        });
    };
    bench("without_ros2", None);
    // A domain of its own, away from any other ROS 2 on the machine.
    let settings = softtrack::experiment::config::Ros2Settings { domain_id: Some(77), ..Default::default() };
    let node = Ros2Node::join(&settings, "<robot name=\"bench\"/>".into(), &[]).unwrap();
    bench("ros2_no_subscriber", Some(&node));

    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (matched_tx, matched_rx) = std::sync::mpsc::channel();
    let slow = {
        let stop = std::sync::Arc::clone(&stop);
        std::thread::spawn(move || {
            use ros2_client::{Context, ContextOptions, MessageTypeName, Name, NodeName, NodeOptions, QosProfile};
            let context = Context::with_options(ContextOptions::new().domain_id(77)).unwrap();
            let mut node =
                context.new_node(NodeName::new("/", "slow").unwrap(), NodeOptions::new().enable_rosout(false)).unwrap();
            let reliable = QosProfile::subscription_default()
                .reliability(ros2_client::qos::Reliability::Reliable { when_full: ros2_client::qos::WhenFull::Fail })
                .history(ros2_client::qos::History::KeepLast { depth: 10 });
            let topic = node
                .create_topic(
                    &Name::parse("/softtrack/cycle").unwrap(),
                    MessageTypeName::new("softtrack_msgs", "Cycle"),
                    &reliable,
                )
                .unwrap();
            let sub = node.create_subscription::<softtrack::records::messages::Cycle>(&topic, None).unwrap();
            let mut taken = 0u64;
            let mut told = false;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                if let Ok(Some(_)) = sub.take() {
                    taken += 1;
                    if !told {
                        told = true;
                        let _ = matched_tx.send(());
                    }
                }
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
            taken
        })
    };
    // Until the subscriber has had a message: discovery is done both ways.
    let warm = std::time::Instant::now();
    let mut writer = null_writer();
    writer.publish(node.show().unwrap());
    let mut step = 0u64;
    while matched_rx.try_recv().is_err() {
        assert!(warm.elapsed() < std::time::Duration::from_secs(20), "the slow subscriber never matched");
        step += 1;
        writer.cycle(step as f64 * 0.01, &joints);
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    drop(writer.finish());
    bench("ros2_slow_subscriber", Some(&node));
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let taken = slow.join().unwrap();
    eprintln!(
        "ros2_slow_subscriber: it took {taken} cycle messages; {} messages did not fit the node's queue",
        node.dropped()
    );
    group.finish();
}

criterion_group!(benches, cycles, ros2_cycles);
criterion_main!(benches);
