//! A killed recorder: files cut at any offset, writers dropped without `finish`, and corrupt
//! files. Every complete chunk is recovered; errors name the file and the offset, never panic.

mod common;

use std::io::Cursor;

use common::*;
use dem_msgs::*;
use dem_recorder::*;

const TOPIC: &str = "/dem/trunc/cell_state";

/// A finished file of `n` cell states in chunks of about 4 kB, and the chunk boundaries:
/// (start offset, end offset, messages in the chunk).
fn chunked_file(n: u64) -> (Vec<u8>, Vec<(u64, u64, u64)>) {
    let options = WriterOptions {
        chunk_size: 4096,
        ..WriterOptions::default()
    };
    let mut w =
        McapWriter::new(Cursor::new(Vec::new()), "memory", "t.mcap", &options).expect("writer");
    for k in 0..n {
        w.write_stamped(TOPIC, &cell_state(k), 0).expect("write");
    }
    let (_, out) = w.finish_into_inner().expect("finish");
    let bytes = out.into_inner();
    let summary = mcap::Summary::read(&bytes).expect("summary").expect("some");
    let mut chunks: Vec<(u64, u64, u64)> = summary
        .chunk_indexes
        .iter()
        .map(|c| {
            let msgs = summary.stream_chunk(&bytes, c).expect("chunk").count() as u64;
            (
                c.chunk_start_offset,
                c.chunk_start_offset + c.chunk_length,
                msgs,
            )
        })
        .collect();
    chunks.sort_unstable();
    (bytes, chunks)
}

/// Messages of the chunks that lie entirely before `cut`.
fn expected_at(chunks: &[(u64, u64, u64)], cut: u64) -> (usize, u64) {
    let done: Vec<_> = chunks.iter().filter(|c| c.1 <= cut).collect();
    (done.len(), done.iter().map(|c| c.2).sum())
}

fn check_prefix(rec: &Recording, count: u64) {
    let got: Vec<&CellState> = rec.typed::<CellState>("cell_state").collect();
    assert_eq!(got.len() as u64, count);
    for (k, m) in got.iter().enumerate() {
        assert_eq!(bytes_of(*m), bytes_of(&cell_state(k as u64)), "message {k}");
    }
}

#[test]
fn a_cut_file_yields_every_message_of_every_complete_chunk() {
    let n = 600;
    let (bytes, chunks) = chunked_file(n);
    assert!(chunks.len() >= 20, "{} chunks", chunks.len());
    assert_eq!(chunks.iter().map(|c| c.2).sum::<u64>(), n);
    let data_end = chunks.last().expect("a chunk").1;
    // cuts: around every chunk boundary, inside chunks, in the header, in the summary
    let mut cuts: Vec<u64> = vec![8, 9, 12, 30, 60, 100];
    for &(start, end, _) in &chunks {
        cuts.extend([
            start,
            start + 1,
            start + 9,
            (start + end) / 2,
            end - 1,
            end,
            end + 1,
            end + 20,
        ]);
    }
    let len = bytes.len() as u64;
    cuts.extend([data_end + 40, len - 30, len - 9, len - 1]);
    cuts.retain(|&c| c <= len);
    cuts.sort_unstable();
    cuts.dedup();
    let mut last_reported = 0;
    for cut in cuts {
        let name = format!("cut-at-{cut}.mcap");
        let reader = McapReader::from_bytes(&name, bytes[..cut as usize].to_vec());
        let rec = reader
            .read()
            .unwrap_or_else(|e| panic!("cut at {cut}: {e:#}"));
        let (n_chunks, n_msgs) = expected_at(&chunks, cut);
        assert_eq!(rec.chunks, n_chunks, "cut at {cut}: complete chunks");
        check_prefix(&rec, n_msgs);
        assert_eq!(rec.source, Source::Linear, "cut at {cut}");
        assert!(rec.summary_problem.is_some(), "cut at {cut}");
        if cut <= data_end {
            let t = rec
                .truncation
                .as_ref()
                .unwrap_or_else(|| panic!("cut at {cut}: a truncation"));
            assert!(
                t.offset <= cut && t.offset + t.lost_bytes == cut,
                "cut at {cut}: {t:?}"
            );
            assert!(t.reason.contains(&t.offset.to_string()), "{t:?}");
        }
        assert!(n_msgs >= last_reported, "monotone");
        last_reported = n_msgs;
    }
    // the whole file: through the summary
    let rec = McapReader::from_bytes("whole.mcap", bytes)
        .read()
        .expect("read");
    assert_eq!(rec.source, Source::Summary);
    check_prefix(&rec, n);
}

#[test]
fn a_writer_dropped_without_finish_leaves_its_flushed_chunks() {
    let dir = scratch("forget");
    let path = dir.join("killed.mcap");
    let options = WriterOptions {
        chunk_size: 1 << 20,
        ..WriterOptions::default()
    };
    let mut w = McapWriter::create(&path, &options).expect("create");
    let n = 500;
    let flushed_at = 430;
    for k in 0..n {
        if k % 100 == 0 || k == flushed_at {
            w.flush().expect("flush"); // what the recorder does every --flush-ms
        }
        w.write_stamped(TOPIC, &cell_state(k), 0).expect("write");
    }
    // a kill: no finish, no Drop (which would finish the file), buffers lost
    std::mem::forget(w);
    let rec = McapReader::open(&path).expect("open").read().expect("read");
    check_prefix(&rec, flushed_at);
    assert_eq!(rec.chunks, 5, "one chunk per flush interval");
    let t = rec.truncation.as_ref().expect("truncated");
    assert_eq!(t.lost_bytes, 0, "{t:?}");
    assert!(rec.summary_problem.is_some());
}

#[test]
fn a_writer_dropped_mid_chunk_without_any_flush_leaves_a_readable_prefix() {
    let dir = scratch("forget2");
    let path = dir.join("killed.mcap");
    let options = WriterOptions {
        chunk_size: 2048,
        ..WriterOptions::default()
    };
    let mut w = McapWriter::create(&path, &options).expect("create");
    let n = 1000;
    for k in 0..n {
        w.write_stamped(TOPIC, &cell_state(k), 0).expect("write");
    }
    std::mem::forget(w);
    let rec = McapReader::open(&path).expect("open").read().expect("read");
    let got = rec.typed::<CellState>("cell_state").count() as u64;
    // chunks close by size; only the buffered tail is lost
    assert!(got > n / 2 && got < n, "recovered {got} of {n}");
    check_prefix(&rec, got);
    assert!(rec.chunks > 10);
    assert!(!rec.is_complete());
}

#[test]
fn a_recorder_killed_mid_write_of_a_chunk_is_read_up_to_that_chunk() {
    // the bytes of a chunk record only partly on disk, as when the process dies inside write()
    let (bytes, chunks) = chunked_file(200);
    let (start, end, _) = chunks[5];
    let cut = start + (end - start) / 3;
    let rec = McapReader::from_bytes("partial.mcap", bytes[..cut as usize].to_vec())
        .read()
        .expect("read");
    assert_eq!(rec.chunks, 5);
    let t = rec.truncation.as_ref().expect("truncated");
    assert_eq!(t.offset, start, "the partial chunk is where reading stops");
    assert!(t.reason.contains("chunk record at offset"), "{}", t.reason);
}

#[test]
fn corrupt_files_give_errors_naming_file_and_offset() {
    // not MCAP at all
    for (name, data) in [
        ("empty.mcap", Vec::new()),
        ("short.mcap", b"\x89MC".to_vec()),
        ("text.mcap", b"this is not an mcap file at all".to_vec()),
    ] {
        let e = McapReader::from_bytes(name, data).read().unwrap_err();
        let text = format!("{e:#}");
        assert!(text.contains(name), "{text}");
    }
    let e = McapReader::open(std::path::Path::new("/nonexistent/x.mcap")).err();
    assert!(format!("{:#}", e.expect("error")).contains("/nonexistent/x.mcap"));

    // a flipped byte inside a chunk: the CRC fails, in both readers
    let (bytes, chunks) = chunked_file(200);
    let (start, end, _) = chunks[3];
    let mut bad = bytes.clone();
    let at = ((start + end) / 2) as usize;
    bad[at] ^= 0x5a;
    let reader = McapReader::from_bytes("flipped.mcap", bad);
    for e in [
        reader.read().unwrap_err(),
        reader.read_linear().unwrap_err(),
    ] {
        let text = format!("{e:#}");
        assert!(text.contains("flipped.mcap"), "{text}");
        assert!(text.contains(&format!("offset {start}")), "{text}");
    }
}

#[test]
fn an_invalid_payload_names_topic_sequence_and_offset() {
    let mut w = McapWriter::new(
        Cursor::new(Vec::new()),
        "memory",
        "bad.mcap",
        &WriterOptions::default(),
    )
    .expect("writer");
    for k in 0..3 {
        w.write_stamped(TOPIC, &cell_state(k), 0).expect("write");
    }
    let mut bad = cell_state(3);
    bad.solid_fraction = 1.5; // refused by validate(); to_cdr encodes it as it is
    w.write(TOPIC, &bad, T0 + 9, T0 + 9).expect("write");
    let (_, out) = w.finish_into_inner().expect("finish");
    let reader = McapReader::from_bytes("bad-payload.mcap", out.into_inner());
    for e in [
        reader.read().unwrap_err(),
        reader.read_linear().unwrap_err(),
    ] {
        let text = format!("{e:#}");
        for want in [
            "bad-payload.mcap",
            TOPIC,
            "message 3",
            "solid_fraction",
            "offset",
        ] {
            assert!(text.contains(want), "`{want}` missing in: {text}");
        }
    }
}

#[test]
fn every_single_byte_corruption_is_an_error_or_a_recovery_never_a_panic() {
    let options = WriterOptions {
        chunk_size: 512,
        ..WriterOptions::default()
    };
    let mut w =
        McapWriter::new(Cursor::new(Vec::new()), "memory", "f.mcap", &options).expect("writer");
    for k in 0..12 {
        w.write_stamped(TOPIC, &cell_state(k), 0).expect("write");
        w.write_stamped("/dem/trunc/events", &event(k), 0)
            .expect("write");
    }
    let (_, out) = w.finish_into_inner().expect("finish");
    let bytes = out.into_inner();
    let mut errors = 0;
    for at in 0..bytes.len() {
        for flip in [0x01u8, 0x80, 0xff] {
            let mut bad = bytes.clone();
            bad[at] ^= flip;
            match McapReader::from_bytes("fuzz.mcap", bad).read() {
                Ok(rec) => {
                    // whatever was recovered is genuine
                    for m in &rec.messages {
                        if let Some(c) = m.message.get::<CellState>() {
                            assert!(c.validate().is_ok());
                        }
                    }
                }
                Err(e) => {
                    errors += 1;
                    assert!(format!("{e:#}").contains("fuzz.mcap"), "byte {at}: {e:#}");
                }
            }
        }
    }
    assert!(errors > 0);
}
