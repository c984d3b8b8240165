//! Writer -> reader round trips for every type, and the rosbag2 conventions of the file.

mod common;

use std::collections::BTreeMap;
use std::io::Cursor;

use common::*;
use dem_msgs::*;
use dem_recorder::*;

const N: u64 = 25;

fn topic_of(name: &str) -> String {
    dem_msgs::topic("roundtrip", name).expect("topic")
}

/// Writes N messages of every fixed-size type (interleaved) plus particle snapshots.
fn write_all(options: &WriterOptions) -> Vec<u8> {
    let mut w =
        McapWriter::new(Cursor::new(Vec::new()), "memory", "rt.mcap", options).expect("writer");
    for k in 0..N {
        w.write_stamped(&topic_of("cell_state"), &cell_state(k), 0)
            .expect("write");
        w.write_stamped(&topic_of("servo_input"), &servo_input(k), 0)
            .expect("write");
        w.write_stamped(&topic_of("servo_command"), &servo_command(k), 0)
            .expect("write");
        w.write_stamped(&topic_of("events"), &event(k), 0)
            .expect("write");
        w.write_stamped(&topic_of("sim_0/node_state"), &node_state(k), 0)
            .expect("write");
        // a job request carries no stamp: the receive time is the log time
        w.write_stamped(
            &topic_of("job_request"),
            &job_request(k),
            T0 + 1_000_000 * k + 3,
        )
        .expect("write");
        w.write_stamped(&topic_of("job_progress"), &job_progress(k), 0)
            .expect("write");
        w.write_stamped(&topic_of("job_result"), &job_result(k), 0)
            .expect("write");
        w.write_stamped(&topic_of("servo_lifecycle"), &lifecycle_command(k), 0)
            .expect("write");
        let t = T0 + 1_000_000 * k + 5;
        w.write(&topic_of("particles"), &particle_snapshot(k), t, t)
            .expect("write");
    }
    let (stats, out) = w.finish_into_inner().expect("finish");
    assert_eq!(stats.messages(), 10 * N);
    out.into_inner()
}

fn check_topic<T: FixedMessage>(rec: &Recording, name: &str, make: fn(u64) -> T) {
    let got: Vec<&T> = rec.typed::<T>(name).collect();
    assert_eq!(got.len() as u64, N, "{name}");
    for (k, m) in got.iter().enumerate() {
        let want = make(k as u64);
        assert_eq!(**m, want, "{name} #{k}");
        assert_eq!(bytes_of(*m), bytes_of(&want), "{name} #{k}: payload bytes");
    }
    let full = topic_of(name);
    let info = &rec.topics[&full];
    assert_eq!(info.type_name, T::TYPE_NAME);
    assert_eq!(info.messages, N);
    // sequence numbers count per channel from 0, log time = stamp
    let msgs: Vec<&RecordedMessage> = rec.messages.iter().filter(|m| *m.topic == full).collect();
    for (k, m) in msgs.iter().enumerate() {
        assert_eq!(m.sequence, k as u32, "{name}");
        assert_eq!(m.log_time, m.publish_time, "{name}");
        let stamp = m.message.get::<T>().map(|v| v.stamp_ns()).unwrap_or(0);
        if stamp != 0 {
            assert_eq!(m.log_time, stamp, "{name}: log time is the message stamp");
        }
    }
}

fn check_all(rec: &Recording) {
    check_topic(rec, "cell_state", cell_state);
    check_topic(rec, "servo_input", servo_input);
    check_topic(rec, "servo_command", servo_command);
    check_topic(rec, "events", event);
    check_topic(rec, "sim_0/node_state", node_state);
    check_topic(rec, "job_request", job_request);
    check_topic(rec, "job_progress", job_progress);
    check_topic(rec, "job_result", job_result);
    check_topic(rec, "servo_lifecycle", lifecycle_command);
    let snaps: Vec<&ParticleSnapshot> = rec
        .messages
        .iter()
        .filter_map(|m| match &m.message {
            AnyMessage::ParticleSnapshot(s) => Some(s),
            _ => None,
        })
        .collect();
    assert_eq!(snaps.len() as u64, N);
    assert_eq!(*snaps[3], particle_snapshot(3));
    // log-time order
    assert!(
        rec.messages
            .windows(2)
            .all(|w| w[0].log_time <= w[1].log_time)
    );
    let jr = rec
        .messages
        .iter()
        .find(|m| m.topic.ends_with("/job_request"))
        .expect("a job request");
    assert_eq!(
        jr.log_time,
        T0 + 3,
        "unstamped message: log time = receive time"
    );
}

#[test]
fn every_fixed_type_round_trips_through_summary_and_linear_reads() {
    let bytes = write_all(&WriterOptions::default());
    let reader = McapReader::from_bytes("memory.mcap", bytes);
    let rec = reader.read().expect("read");
    assert_eq!(rec.source, Source::Summary);
    assert!(rec.is_complete());
    assert_eq!(rec.message_count() as u64, 10 * N);
    check_all(&rec);
    let lin = reader.read_linear().expect("linear read");
    assert_eq!(lin.source, Source::Linear);
    assert!(lin.is_complete(), "{:?}", lin.truncation);
    check_all(&lin);
    assert_eq!(lin.messages, rec.messages);
}

#[test]
fn every_compression_and_tiny_chunks_round_trip() {
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        for chunk_size in [64, 4096, 1 << 20] {
            let options = WriterOptions {
                chunk_size,
                compression,
                ..WriterOptions::default()
            };
            let bytes = write_all(&options);
            let rec = McapReader::from_bytes("memory.mcap", bytes)
                .read()
                .expect("read");
            check_all(&rec);
            if chunk_size == 64 {
                assert!(rec.chunks as u64 >= 10 * N, "one message per chunk");
            }
        }
    }
}

#[test]
fn file_follows_rosbag2_conventions() {
    let bytes = write_all(&WriterOptions::default());
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("a summary section");
    // header profile
    let mut records = mcap::read::LinearReader::new(&bytes).expect("linear reader");
    match records.next() {
        Some(Ok(mcap::records::Record::Header(h))) => assert_eq!(h.profile, "ros2"),
        other => panic!("first record: {other:?}"),
    }
    // one schema per type, ros2msg, the schema text of dem_msgs
    let mut schema_names: Vec<&str> = summary.schemas.values().map(|s| s.name.as_str()).collect();
    schema_names.sort_unstable();
    let mut want = vec![
        CellState::TYPE_NAME,
        ServoInput::TYPE_NAME,
        ServoCommand::TYPE_NAME,
        Event::TYPE_NAME,
        NodeState::TYPE_NAME,
        JobRequest::TYPE_NAME,
        JobProgress::TYPE_NAME,
        JobResult::TYPE_NAME,
        LifecycleCommand::TYPE_NAME,
        ParticleSnapshot::TYPE_NAME,
    ];
    want.sort_unstable();
    assert_eq!(schema_names, want);
    for s in summary.schemas.values() {
        assert_eq!(s.encoding, "ros2msg");
        if s.name == CellState::TYPE_NAME {
            assert_eq!(&*s.data, CellState::schema_text().as_bytes());
        }
    }
    // one channel per topic, cdr, QoS metadata
    let qos = rosbag2::offered_qos_profiles_yaml(&rosbag2::QosProfile::default());
    assert!(
        qos.starts_with(
            "- history: keep_last\n  depth: 10\n  reliability: reliable\n  durability: volatile\n"
        ),
        "{qos}"
    );
    assert_eq!(summary.channels.len(), 10);
    for c in summary.channels.values() {
        assert!(c.topic.starts_with("/dem/roundtrip/"), "{}", c.topic);
        assert_eq!(c.message_encoding, "cdr");
        assert_eq!(c.metadata.get("offered_qos_profiles"), Some(&qos));
    }
    let stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(stats.message_count, 10 * N);
    assert_eq!(stats.channel_count, 10);
    // the rosbag2 metadata record: version 9 with the counts
    let meta: Vec<_> = summary
        .metadata_indexes
        .iter()
        .filter(|m| m.name == "rosbag2")
        .collect();
    assert_eq!(meta.len(), 2, "one at the start, one with the counts");
    let last = mcap::read::metadata(&bytes, meta[1]).expect("metadata record");
    let yaml = &last.metadata["serialized_metadata"];
    assert!(
        yaml.starts_with("version: 9\nstorage_identifier: mcap\n"),
        "{yaml}"
    );
    assert!(
        yaml.contains(&format!("message_count: {}", 10 * N)),
        "{yaml}"
    );
    assert!(
        yaml.contains("name: \"/dem/roundtrip/cell_state\""),
        "{yaml}"
    );
}

#[test]
fn topic_declared_twice_with_different_types_is_refused() {
    let mut w = McapWriter::new(
        Cursor::new(Vec::new()),
        "memory",
        "x.mcap",
        &WriterOptions::default(),
    )
    .expect("writer");
    w.add_topic::<CellState>("/dem/r/cell_state")
        .expect("first");
    assert_eq!(
        w.add_topic::<CellState>("/dem/r/cell_state")
            .expect("again"),
        w.add_topic::<CellState>("/dem/r/cell_state")
            .expect("again")
    );
    let e = w.add_topic::<Event>("/dem/r/cell_state").unwrap_err();
    let text = format!("{e:#}");
    assert!(
        text.contains("/dem/r/cell_state") && text.contains("CellState"),
        "{text}"
    );
    let e = w
        .write_cdr("/dem/r/undeclared", &[0, 1, 0, 0], 1, 1)
        .unwrap_err();
    assert!(format!("{e:#}").contains("/dem/r/undeclared"));
}

#[test]
fn topic_kinds_follow_the_last_segment() {
    assert_eq!(Kind::for_topic("cell_state"), Some(Kind::CellState));
    assert_eq!(Kind::for_topic("sim_0/node_state"), Some(Kind::NodeState));
    assert_eq!(Kind::for_topic("particles"), None);
    for &k in Kind::ALL {
        assert_eq!(Kind::for_topic(k.topic()), Some(k));
        assert_eq!(Kind::from_type_name(k.type_name()), Some(k));
    }
    assert!(topic_matches("/dem/r/sim_0/cell_state", "cell_state"));
    assert!(topic_matches("/dem/r/cell_state", "/dem/r/cell_state"));
    assert!(!topic_matches("/dem/r/xcell_state", "cell_state"));
}

#[test]
fn bag_metadata_describes_the_folder() {
    let dir = scratch("bagmeta");
    let path = dir.join("run_0.mcap");
    let mut w = McapWriter::create(&path, &WriterOptions::default()).expect("create");
    for k in 0..N {
        w.write_stamped(&topic_of("cell_state"), &cell_state(k), 0)
            .expect("write");
        if k % 5 == 0 {
            w.write_stamped(&topic_of("events"), &event(k), 0)
                .expect("write");
        }
    }
    w.finish().expect("finish");
    let meta = write_bag_metadata(&dir).expect("metadata");
    let text = std::fs::read_to_string(&meta).expect("read metadata");
    let want_counts: BTreeMap<&str, u64> = [
        ("/dem/roundtrip/cell_state", N),
        ("/dem/roundtrip/events", N / 5),
    ]
    .into();
    assert!(
        text.starts_with(
            "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n"
        ),
        "{text}"
    );
    for (topic, n) in want_counts {
        let at = text.find(&format!("name: \"{topic}\"")).expect(topic);
        let rest = &text[at..];
        let count_at = rest.find("message_count: ").expect("count");
        let count: String = rest[count_at + 15..]
            .chars()
            .take_while(|c| c.is_ascii_digit())
            .collect();
        assert_eq!(count, n.to_string(), "{topic}");
    }
    assert!(
        text.contains("relative_file_paths:\n    - \"run_0.mcap\"\n"),
        "{text}"
    );
    assert!(
        text.contains(&format!(
            "  duration:\n    nanoseconds: {}\n",
            (N - 1) * 1_000_000
        )),
        "{text}"
    );
    assert!(
        text.contains(&format!(
            "  starting_time:\n    nanoseconds_since_epoch: {T0}\n"
        )),
        "{text}"
    );
    assert!(text.contains("          - history: keep_last\n            depth: 10\n            reliability: reliable\n"), "{text}");
}
