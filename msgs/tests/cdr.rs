//! CDR codec and ros2msg schemas: round trips, the byte layout read back by independent
//! decoders, and payloads that must be refused without a panic.

mod common;

use std::collections::HashMap;
use std::fmt::Debug;

use common::*;
use dem_msgs::*;
use proptest::prelude::*;
use serde_json::{Value, json};

fn round_trip<T: RosMessage + PartialEq + Debug>(m: &T) {
    let bytes = m.to_cdr();
    assert_eq!(bytes[..4], ENCAPSULATION_CDR_LE, "{}", T::TYPE_NAME);
    let back = T::from_cdr(&bytes).unwrap_or_else(|e| panic!("{}: {e}", T::TYPE_NAME));
    assert_eq!(&back, m, "{}", T::TYPE_NAME);
    // The encoding is canonical: the decoded value encodes to the same bytes.
    assert_eq!(back.to_cdr(), bytes, "{}", T::TYPE_NAME);
}

#[test]
fn every_type_round_trips_with_fixed_values() {
    round_trip(&header());
    round_trip(&cell_state());
    round_trip(&servo_command());
    round_trip(&servo_input());
    let mut m = servo_input();
    m.clear_handover();
    round_trip(&m);
    round_trip(&particle(3));
    round_trip(&contact(1));
    round_trip(&snapshot_header());
    round_trip(&particle_snapshot());
    round_trip(&contact_snapshot());
    round_trip(&job_request());
    round_trip(&job_progress());
    round_trip(&job_result());
    round_trip(&node_state());
    round_trip(&event());
    round_trip(&lifecycle_command());
    round_trip(&setpoint_command());
}

#[test]
fn strings_at_their_limits_round_trip() {
    let mut c = servo_command();
    c.set_law(&"é".repeat(16)).unwrap();
    round_trip(&c);
    let mut m = servo_input();
    m.set_handover_law(&"λ".repeat(16)).unwrap();
    round_trip(&m);
    m.set_handover_law(&"p".repeat(32)).unwrap();
    round_trip(&m);
    let mut e = event();
    e.set_text(&"x".repeat(256)).unwrap();
    round_trip(&e);
    let spec = format!("\"{}\"", "a".repeat(4094));
    round_trip(&JobRequest::new(1, JobKind::Shutdown, &spec).unwrap());
    round_trip(&JobRequest::new(1, JobKind::Shutdown, "").unwrap());
    let mut n = node_state();
    n.set_node_name(&"n".repeat(64)).unwrap();
    round_trip(&n);
    let mut l = lifecycle_command();
    l.set_node_name(&"é".repeat(32)).unwrap();
    round_trip(&l);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn header_round_trips(m in arb_header()) { round_trip(&m); }
    #[test]
    fn cell_state_round_trips(m in arb_cell_state()) { round_trip(&m); }
    #[test]
    fn servo_command_round_trips(m in arb_servo_command()) { round_trip(&m); }
    #[test]
    fn servo_input_round_trips(m in arb_servo_input()) { round_trip(&m); }
    #[test]
    fn particle_record_round_trips(m in arb_particle()) { round_trip(&m); }
    #[test]
    fn contact_record_round_trips(m in arb_contact()) { round_trip(&m); }
    #[test]
    fn snapshot_header_round_trips(m in arb_snapshot_header()) { round_trip(&m); }
    #[test]
    fn particle_snapshot_round_trips(m in arb_particle_snapshot()) { round_trip(&m); }
    #[test]
    fn contact_snapshot_round_trips(m in arb_contact_snapshot()) { round_trip(&m); }
    #[test]
    fn job_request_round_trips(m in arb_job_request()) { round_trip(&m); }
    #[test]
    fn job_progress_round_trips(m in arb_job_progress()) { round_trip(&m); }
    #[test]
    fn job_result_round_trips(m in arb_job_result()) { round_trip(&m); }
    #[test]
    fn node_state_round_trips(m in arb_node_state()) { round_trip(&m); }
    #[test]
    fn event_round_trips(m in arb_event()) { round_trip(&m); }
    #[test]
    fn lifecycle_command_round_trips(m in arb_lifecycle_command()) { round_trip(&m); }

    /// Floats keep their bits, including -0.0 and subnormals.
    #[test]
    fn floats_keep_their_bits(m in arb_cell_state()) {
        let back = CellState::from_cdr(&m.to_cdr()).unwrap();
        prop_assert_eq!(back.header.time.to_bits(), m.header.time.to_bits());
        for (a, b) in back.stress.iter().zip(&m.stress) {
            prop_assert_eq!(a.to_bits(), b.to_bits());
        }
    }
}

// ---- an independent little-endian reader of CellState ----

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}
fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}
fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}

#[test]
fn cell_state_bytes_are_xcdr1_of_the_msg() {
    let m = cell_state();
    let bytes = m.to_cdr();
    assert_eq!(bytes[..4], [0x00, 0x01, 0x00, 0x00]);
    let b = &bytes[4..];
    // 3 x 8 (header) + 4 + 3 + 3 + 3 + 4 + 7 float64 + 2 uint32, no padding needed.
    assert_eq!(b.len(), 224);
    assert_eq!(u64_at(b, 0), m.header.stamp_ns);
    assert_eq!(u64_at(b, 8), m.header.step);
    assert_eq!(f64_at(b, 16), m.header.time);
    for k in 0..4 {
        assert_eq!(f64_at(b, 24 + 8 * k), m.cell_matrix[k]);
    }
    for k in 0..3 {
        assert_eq!(f64_at(b, 56 + 8 * k), m.stress[k]);
        assert_eq!(f64_at(b, 80 + 8 * k), m.strain[k]);
        assert_eq!(f64_at(b, 104 + 8 * k), m.log_strain[k]);
    }
    for k in 0..4 {
        assert_eq!(f64_at(b, 128 + 8 * k), m.velocity_gradient[k]);
    }
    assert_eq!(f64_at(b, 160), m.max_unbalanced_force);
    assert_eq!(f64_at(b, 168), m.max_unbalanced_torque);
    assert_eq!(f64_at(b, 176), m.kinetic_energy);
    assert_eq!(f64_at(b, 184), m.elastic_energy);
    assert_eq!(f64_at(b, 192), m.coordination);
    assert_eq!(f64_at(b, 200), m.coordination_non_rattlers);
    assert_eq!(f64_at(b, 208), m.solid_fraction);
    assert_eq!(u32_at(b, 216), m.particles);
    assert_eq!(u32_at(b, 220), m.contacts);
}

#[test]
fn servo_command_string_and_alignment_padding() {
    let mut m = servo_command();
    m.set_law("pi").unwrap();
    let bytes = m.to_cdr();
    let b = &bytes[4..];
    assert_eq!(u64_at(b, 24), m.sequence);
    // string: uint32 length including the NUL, the bytes, the NUL
    assert_eq!(u32_at(b, 32), 3);
    assert_eq!(&b[36..39], b"pi\0");
    // uint8[3] modes right after, then padding to 8 for the float64[3]
    assert_eq!(&b[39..42], &m.modes);
    assert_eq!(&b[42..48], &[0; 6]);
    assert_eq!(f64_at(b, 48), m.targets[0]);
    assert_eq!(f64_at(b, 72), m.strain_rate[0]);
    assert_eq!(f64_at(b, 96), m.velocity_gradient[0]);
    for k in 0..3 {
        assert_eq!(f64_at(b, 128 + 8 * k), m.law_state[k]);
    }
    assert_eq!(b.len(), 152);
}

#[test]
fn lifecycle_command_bytes_are_xcdr1_of_the_msg() {
    let m = lifecycle_command();
    let bytes = m.to_cdr();
    let b = &bytes[4..];
    assert_eq!(u64_at(b, 8), m.header.step);
    // string node_name: uint32 length including the NUL, the bytes, the NUL
    assert_eq!(u32_at(b, 24), 8);
    assert_eq!(&b[28..36], b"servo_a\0");
    assert_eq!(b[36], 1, "transition");
    // padding to 8 for the uint64 at_step
    assert_eq!(&b[37..40], &[0; 3]);
    assert_eq!(u64_at(b, 40), m.at_step);
    assert_eq!(u64_at(b, 48), m.sequence);
    assert_eq!(b.len(), 56);
}

#[test]
fn servo_input_bytes_are_xcdr1_of_the_msg() {
    let m = servo_input();
    let bytes = m.to_cdr();
    let b = &bytes[4..];
    assert_eq!(u64_at(b, 8), m.header.step);
    assert_eq!(f64_at(b, 16), m.header.time);
    assert_eq!(f64_at(b, 24), m.period);
    for k in 0..3 {
        assert_eq!(f64_at(b, 32 + 8 * k), m.stress[k]);
        assert_eq!(f64_at(b, 56 + 8 * k), m.targets[k]);
        assert_eq!(f64_at(b, 80 + 8 * k), m.handover_state[k]);
    }
    assert_eq!(u64_at(b, 104), m.sequence);
    // uint8[3] modes, bool handover_valid, then the string (uint32 length aligned to 4)
    assert_eq!(&b[112..115], &m.modes);
    assert_eq!(b[115], 1);
    let law = b"parrinello_rahman\0";
    assert_eq!(u32_at(b, 116) as usize, law.len());
    assert_eq!(&b[120..120 + law.len()], law);
    assert_eq!(b.len(), 120 + law.len());
}

#[test]
fn snapshot_sequence_has_a_count() {
    let s = particle_snapshot();
    let bytes = s.to_cdr();
    let b = &bytes[4..];
    // header (24) + cell_matrix (32), then uint32 count, then records aligned to 8
    assert_eq!(u32_at(b, 56), 3);
    assert_eq!(f64_at(b, 64), s.particles[0].x);
    assert_eq!(b.len(), 64 + 3 * 80);
}

// ---- a schema-driven decoder, as Foxglove / rosbags decode an MCAP channel ----

#[derive(Debug)]
struct FieldDef {
    name: String,
    base: String,
    /// None: scalar; Some(None): sequence; Some(Some(n)): fixed array.
    array: Option<Option<usize>>,
}

fn parse_msg(text: &str) -> Vec<FieldDef> {
    let mut out = Vec::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap().trim();
        if line.is_empty() {
            continue;
        }
        let mut parts = line.split_whitespace();
        let ty = parts.next().unwrap();
        let name = parts.next().unwrap();
        if name.contains('=') || parts.next().is_some_and(|p| p.starts_with('=')) {
            continue; // constant
        }
        assert!(
            name.chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'),
            "field name {name}"
        );
        let (base, array) = match ty.find('[') {
            None => (ty.to_string(), None),
            Some(at) => {
                let inner = &ty[at + 1..ty.len() - 1];
                let n = if inner.is_empty() {
                    None
                } else {
                    Some(inner.parse().unwrap())
                };
                (ty[..at].to_string(), Some(n))
            }
        };
        out.push(FieldDef {
            name: name.to_string(),
            base,
            array,
        });
    }
    out
}

/// Splits a ros2msg schema into the root definition and the named dependencies.
fn parse_schema(schema: &str) -> (Vec<FieldDef>, HashMap<String, Vec<FieldDef>>) {
    let sep = format!("\n{}\n", "=".repeat(80));
    let mut parts = schema.split(sep.as_str());
    let root = parse_msg(parts.next().unwrap());
    let mut deps = HashMap::new();
    for part in parts {
        let (first, rest) = part.split_once('\n').unwrap();
        let name = first.strip_prefix("MSG: ").unwrap();
        deps.insert(name.to_string(), parse_msg(rest));
    }
    (root, deps)
}

/// `dem_msgs/Header` as written in a field -> `dem_msgs/msg/Header` as in `MSG:` lines.
fn full_name(base: &str) -> String {
    let (pkg, ty) = base.split_once('/').unwrap();
    format!("{pkg}/msg/{ty}")
}

struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    fn take(&mut self, n: usize, align: usize) -> &[u8] {
        self.pos = self.pos.div_ceil(align) * align;
        let s = &self.b[self.pos..self.pos + n];
        self.pos += n;
        s
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take(4, 4).try_into().unwrap())
    }
    fn primitive(&mut self, base: &str) -> Value {
        match base {
            "uint8" => json!(self.take(1, 1)[0]),
            "bool" => match self.take(1, 1)[0] {
                0 => json!(false),
                1 => json!(true),
                x => panic!("bool {x}"),
            },
            "uint32" => json!(self.u32()),
            "int32" => json!(i32::from_le_bytes(self.take(4, 4).try_into().unwrap())),
            "uint64" => json!(u64::from_le_bytes(self.take(8, 8).try_into().unwrap())),
            "float64" => json!(f64::from_le_bytes(self.take(8, 8).try_into().unwrap())),
            "string" => {
                let n = self.u32() as usize;
                let s = self.take(n, 1);
                assert_eq!(s.last(), Some(&0), "NUL terminator");
                json!(std::str::from_utf8(&s[..n - 1]).unwrap())
            }
            other => panic!("unexpected primitive {other}"),
        }
    }
    fn value(&mut self, base: &str, deps: &HashMap<String, Vec<FieldDef>>) -> Value {
        if base.contains('/') {
            let fields = deps
                .get(&full_name(base))
                .unwrap_or_else(|| panic!("schema lacks MSG: {}", full_name(base)));
            self.structure(fields, deps)
        } else {
            self.primitive(base)
        }
    }
    fn structure(&mut self, fields: &[FieldDef], deps: &HashMap<String, Vec<FieldDef>>) -> Value {
        let mut obj = serde_json::Map::new();
        for f in fields {
            let v = match f.array {
                None => self.value(&f.base, deps),
                Some(n) => {
                    let n = n.unwrap_or_else(|| self.u32() as usize);
                    Value::Array((0..n).map(|_| self.value(&f.base, deps)).collect())
                }
            };
            obj.insert(f.name.clone(), v);
        }
        Value::Object(obj)
    }
}

/// Decodes `m`'s CDR with a decoder driven only by its `schema_text()` and compares with the
/// fields of the wire twin.
fn schema_decode<T: RosMessage, W: serde::Serialize + for<'a> From<&'a T>>(m: &T) {
    let (root, deps) = parse_schema(&T::schema_text());
    let bytes = m.to_cdr();
    let mut r = Reader {
        b: &bytes[4..],
        pos: 0,
    };
    let decoded = r.structure(&root, &deps);
    assert_eq!(
        r.pos,
        bytes.len() - 4,
        "{}: every byte is read",
        T::TYPE_NAME
    );
    let expected = serde_json::to_value(W::from(m)).unwrap();
    assert_eq!(decoded, expected, "{}", T::TYPE_NAME);
}

#[test]
fn schema_driven_decoder_reads_every_type() {
    schema_decode::<_, wire::Header>(&header());
    schema_decode::<_, wire::CellState>(&cell_state());
    schema_decode::<_, wire::ServoCommand>(&servo_command());
    schema_decode::<_, wire::ServoInput>(&servo_input());
    schema_decode::<_, wire::ParticleRecord>(&particle(2));
    schema_decode::<_, wire::ContactRecord>(&contact(1));
    schema_decode::<_, wire::SnapshotHeader>(&snapshot_header());
    schema_decode::<_, wire::ParticleSnapshot>(&particle_snapshot());
    schema_decode::<_, wire::ContactSnapshot>(&contact_snapshot());
    schema_decode::<_, wire::JobRequest>(&job_request());
    schema_decode::<_, wire::JobProgress>(&job_progress());
    schema_decode::<_, wire::JobResult>(&job_result());
    schema_decode::<_, wire::NodeState>(&node_state());
    schema_decode::<_, wire::Event>(&event());
    schema_decode::<_, wire::LifecycleCommand>(&lifecycle_command());
    schema_decode::<_, wire::SetpointCommand>(&setpoint_command());
}

/// The serde twins decode with plain `cdr_encoding::from_bytes` exactly like `from_cdr`, so a
/// DDS bridge can use them as ros2-client message types.
#[test]
fn wire_twins_decode_with_from_bytes() {
    let m = particle_snapshot();
    let bytes = m.to_cdr();
    let (w, consumed) =
        cdr_encoding::from_bytes::<wire::ParticleSnapshot, byteorder::LittleEndian>(&bytes[4..])
            .unwrap();
    assert_eq!(consumed, bytes.len() - 4);
    assert_eq!(w, wire::ParticleSnapshot::from(&m));
    assert_eq!(ParticleSnapshot::try_from(w).unwrap(), m);
    let e = event();
    let bytes = e.to_cdr();
    let (w, _) =
        cdr_encoding::from_bytes::<wire::Event, byteorder::LittleEndian>(&bytes[4..]).unwrap();
    assert_eq!(Event::try_from(w).unwrap(), e);
}

#[test]
fn big_endian_payloads_decode() {
    let m = servo_command();
    let mut bytes = vec![0x00, 0x00, 0x00, 0x00];
    bytes.extend(
        cdr_encoding::to_vec::<_, byteorder::BigEndian>(&wire::ServoCommand::from(&m)).unwrap(),
    );
    assert_eq!(ServoCommand::from_cdr(&bytes).unwrap(), m);
    let m = servo_input();
    let mut bytes = vec![0x00, 0x00, 0x00, 0x00];
    bytes.extend(
        cdr_encoding::to_vec::<_, byteorder::BigEndian>(&wire::ServoInput::from(&m)).unwrap(),
    );
    assert_eq!(ServoInput::from_cdr(&bytes).unwrap(), m);
}

// ---- schemas ----

fn check_schema<T: RosMessage>() {
    let schema = T::schema_text();
    assert!(
        schema.starts_with(T::definition().trim_end()),
        "{}",
        T::TYPE_NAME
    );
    let (root, deps) = parse_schema(&schema);
    // every nested type, transitively, has its own MSG section with its definition
    let mut todo: Vec<&FieldDef> = root.iter().collect();
    let mut seen = 0;
    while let Some(f) = todo.pop() {
        if f.base.contains('/') {
            let name = full_name(&f.base);
            assert!(
                name.starts_with("dem_msgs/msg/"),
                "{}: {name}",
                T::TYPE_NAME
            );
            let fields = deps
                .get(&name)
                .unwrap_or_else(|| panic!("{}: schema lacks MSG: {name}", T::TYPE_NAME));
            let section = format!("MSG: {name}\n{}", definition_of(&name).unwrap().trim_end());
            assert!(schema.contains(&section), "{}: {name}", T::TYPE_NAME);
            todo.extend(fields.iter());
            seen += 1;
        }
    }
    assert_eq!(
        deps.len(),
        T::DEPENDENCIES.len(),
        "{}: no extra sections",
        T::TYPE_NAME
    );
    if T::DEPENDENCIES.is_empty() {
        assert_eq!(seen, 0);
        assert!(!schema.contains("MSG: "));
    }
}

#[test]
fn schema_text_contains_every_nested_definition() {
    check_schema::<Header>();
    check_schema::<CellState>();
    check_schema::<ServoCommand>();
    check_schema::<ServoInput>();
    check_schema::<ParticleRecord>();
    check_schema::<ContactRecord>();
    check_schema::<SnapshotHeader>();
    check_schema::<ParticleSnapshot>();
    check_schema::<ContactSnapshot>();
    check_schema::<JobRequest>();
    check_schema::<JobProgress>();
    check_schema::<JobResult>();
    check_schema::<NodeState>();
    check_schema::<Event>();
    check_schema::<LifecycleCommand>();
    check_schema::<SetpointCommand>();

    let s = ParticleSnapshot::schema_text();
    let sep = "=".repeat(80);
    assert!(s.contains(&format!("\n{sep}\nMSG: dem_msgs/msg/Header\n")));
    assert!(s.contains(&format!("\n{sep}\nMSG: dem_msgs/msg/ParticleRecord\n")));
    assert!(s.contains("dem_msgs/ParticleRecord[] particles"));
}

#[test]
fn type_names_and_definitions_agree() {
    assert_eq!(CellState::TYPE_NAME, "dem_msgs/msg/CellState");
    assert_eq!(DEFINITIONS.len(), 16);
    assert_eq!(ServoInput::TYPE_NAME, "dem_msgs/msg/ServoInput");
    assert_eq!(
        ServoInput::definition(),
        definition_of("dem_msgs/ServoInput").unwrap()
    );
    for (name, text) in DEFINITIONS {
        assert_eq!(definition_of(name), Some(*text));
        let short = name.replace("/msg/", "/");
        assert_eq!(definition_of(&short), Some(*text));
        assert!(!parse_msg(text).is_empty(), "{name}");
    }
    assert_eq!(definition_of("std_msgs/msg/Header"), None);
    assert_eq!(
        CellState::definition(),
        definition_of(CellState::TYPE_NAME).unwrap()
    );
}

// ---- bad payloads ----

#[test]
fn bad_encapsulation_is_refused() {
    let good = cell_state().to_cdr();
    let e = CellState::from_cdr(&good[..3]).unwrap_err();
    assert!(
        matches!(
            e,
            MsgError::Payload {
                type_name: "CellState",
                ..
            }
        ),
        "{e}"
    );
    for header in [
        [0x00, 0x07, 0, 0],
        [0x00, 0x03, 0, 0],
        [0x01, 0x01, 0, 0],
        [0, 1, 1, 0],
    ] {
        let mut b = good.clone();
        b[..4].copy_from_slice(&header);
        let e = CellState::from_cdr(&b).unwrap_err();
        assert!(e.to_string().contains("encapsulation"), "{header:?}: {e}");
    }
}

#[test]
fn truncated_payloads_name_the_field() {
    let good = cell_state().to_cdr();
    let e = CellState::from_cdr(&good[..4 + 20]).unwrap_err();
    assert_eq!(e.type_name(), Some("CellState"));
    assert_eq!(e.field_path(), Some("header.time"), "{e}");
    let e = CellState::from_cdr(&good[..good.len() - 2]).unwrap_err();
    assert_eq!(e.field_path(), Some("contacts"), "{e}");
    let snap = particle_snapshot().to_cdr();
    let e = ParticleSnapshot::from_cdr(&snap[..snap.len() - 1]).unwrap_err();
    assert_eq!(e.field_path(), Some("particles[2].torque"), "{e}");
    assert!(
        e.to_string()
            .starts_with("ParticleSnapshot.particles[2].torque: CDR"),
        "{e}"
    );
    // every strict prefix fails, with an error
    for n in 0..good.len() {
        assert!(CellState::from_cdr(&good[..n]).is_err(), "prefix {n}");
    }
}

#[test]
fn trailing_bytes_beyond_padding_are_refused() {
    let mut b = node_state().to_cdr();
    b.extend([0, 0, 0]);
    assert!(NodeState::from_cdr(&b).is_ok(), "up to 3 bytes of padding");
    b.push(0);
    let e = NodeState::from_cdr(&b).unwrap_err();
    assert!(e.to_string().contains("4 bytes left"), "{e}");
}

#[test]
fn impossible_sequence_length_is_refused_without_allocating() {
    let mut b = particle_snapshot().to_cdr();
    b[4 + 56..4 + 60].copy_from_slice(&u32::MAX.to_le_bytes());
    let e = ParticleSnapshot::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("particles"), "{e}");
    assert!(e.to_string().contains("cannot fit"), "{e}");
}

#[test]
fn decoded_values_are_validated() {
    let mut w = wire::CellState::from(&cell_state());
    w.solid_fraction = 1.5;
    let mut b = ENCAPSULATION_CDR_LE.to_vec();
    b.extend(cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&w).unwrap());
    let e = CellState::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("solid_fraction"), "{e}");
    assert!(e.to_string().contains("0..=1"), "{e}");

    let mut w = wire::ServoCommand::from(&servo_command());
    w.law = "x".repeat(33);
    let mut b = ENCAPSULATION_CDR_LE.to_vec();
    b.extend(cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&w).unwrap());
    let e = ServoCommand::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("law"), "{e}");
    assert!(e.to_string().contains("limit is 32 bytes"), "{e}");

    let mut w = wire::ServoCommand::from(&servo_command());
    w.law_state[1] = f64::NAN;
    let mut b = ENCAPSULATION_CDR_LE.to_vec();
    b.extend(cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&w).unwrap());
    let e = ServoCommand::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("law_state[1]"), "{e}");

    let mut w = wire::ServoInput::from(&servo_input());
    w.period = 0.0;
    let mut b = ENCAPSULATION_CDR_LE.to_vec();
    b.extend(cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&w).unwrap());
    let e = ServoInput::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("period"), "{e}");
    assert!(e.to_string().starts_with("ServoInput.period:"), "{e}");
    let mut w = wire::ServoInput::from(&servo_input());
    w.handover_law = "x".repeat(33);
    let mut b = ENCAPSULATION_CDR_LE.to_vec();
    b.extend(cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&w).unwrap());
    let e = ServoInput::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("handover_law"), "{e}");
    // a bool handover_valid that is neither 0 nor 1
    let mut b = servo_input().to_cdr();
    b[4 + 115] = 2;
    let e = ServoInput::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("handover_valid"), "{e}");

    let mut w = wire::ContactSnapshot::from(&contact_snapshot());
    w.contacts[2].normal_force = -1.0;
    let mut b = ENCAPSULATION_CDR_LE.to_vec();
    b.extend(cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&w).unwrap());
    let e = ContactSnapshot::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("contacts[2].normal_force"), "{e}");

    // a bool that is neither 0 nor 1
    let mut b = contact(0).to_cdr();
    let last = b.len() - 1;
    b[last] = 2;
    let e = ContactRecord::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("sliding"), "{e}");

    // invalid UTF-8 in a CDR string
    let mut b = event().to_cdr();
    let last = b.len() - 2;
    b[last] = 0xff;
    let e = Event::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("text"), "{e}");

    let mut w = wire::LifecycleCommand::from(&lifecycle_command());
    w.transition = 9;
    let mut b = ENCAPSULATION_CDR_LE.to_vec();
    b.extend(cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&w).unwrap());
    let e = LifecycleCommand::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("transition"), "{e}");
    let mut w = wire::LifecycleCommand::from(&lifecycle_command());
    w.node_name = "x".repeat(65);
    let mut b = ENCAPSULATION_CDR_LE.to_vec();
    b.extend(cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&w).unwrap());
    let e = LifecycleCommand::from_cdr(&b).unwrap_err();
    assert_eq!(e.field_path(), Some("node_name"), "{e}");
    assert!(e.to_string().contains("limit is 64 bytes"), "{e}");
}

fn no_panic_on(bytes: &[u8]) {
    let _ = Header::from_cdr(bytes);
    let _ = CellState::from_cdr(bytes);
    let _ = ServoCommand::from_cdr(bytes);
    let _ = ServoInput::from_cdr(bytes);
    let _ = ParticleRecord::from_cdr(bytes);
    let _ = ContactRecord::from_cdr(bytes);
    let _ = SnapshotHeader::from_cdr(bytes);
    let _ = ParticleSnapshot::from_cdr(bytes);
    let _ = ContactSnapshot::from_cdr(bytes);
    let _ = JobRequest::from_cdr(bytes);
    let _ = JobProgress::from_cdr(bytes);
    let _ = JobResult::from_cdr(bytes);
    let _ = NodeState::from_cdr(bytes);
    let _ = Event::from_cdr(bytes);
    let _ = LifecycleCommand::from_cdr(bytes);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Arbitrary bytes after a valid header never panic any decoder.
    #[test]
    fn arbitrary_payloads_never_panic(body in prop::collection::vec(any::<u8>(), 0..700), le in any::<bool>()) {
        let mut b = vec![0, u8::from(le), 0, 0];
        b.extend(body);
        no_panic_on(&b);
        no_panic_on(&b[4..]);
    }

    /// Corrupting bytes of valid payloads never panics either.
    #[test]
    fn corrupted_payloads_never_panic(pick in 0usize..6, flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6)) {
        let mut b = match pick {
            0 => cell_state().to_cdr(),
            1 => servo_command().to_cdr(),
            2 => particle_snapshot().to_cdr(),
            3 => contact_snapshot().to_cdr(),
            4 => servo_input().to_cdr(),
            _ => job_request().to_cdr(),
        };
        for (at, v) in flips {
            let i = at.index(b.len());
            b[i] = v;
        }
        no_panic_on(&b);
    }
}
