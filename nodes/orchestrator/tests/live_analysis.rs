//! Live and replayed analysis of a campaign, in separate processes: the orchestrator with
//! `--live-analysis` and `run.record = true` (a 200-disk A4 specimen, one point at
//! sigma22/sigma11 = 1.2, 4 directions x 2 levels and a control probe, two workers), then
//! * `summary.json` of the live analysis (`dem-analysis --live`, started by the
//!   orchestrator), of `dem-analysis --mcap mcap/<name>.mcap` and of `dem-analysis --run DIR`
//!   are byte-identical, and the `RunInput` assembled from the log equals the one read from
//!   the directory;
//! * a log without the result topics is refused naming `campaign_results`; a log with the
//!   documents but without the networks gives partial results naming the missing topic.
//!
//! Needs the node binaries next to the test's target directory: `cargo build --release -p
//! dem-bus -p dem-recorder -p dem-analysis`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use dem_tests::{Child, node_binary};
use serde_json::Value;

fn campaign(dir: &Path, name: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let text = format!(
        r#"
name = "{name}"
family = "A4"
output = "out_{name}"

[specimen]
particles = 200
seed = 3

[investigation]
stress_ratios = [1.2]

[probes]
directions = 4
levels = [1, 2]

[run]
workers = 2
oversubscribe = true
record = true
"#
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn analysis(args: &[&str]) -> (i32, String) {
    let out = Command::new(node_binary("dem-analysis"))
        .args(args)
        .env("IOX2_LOG_LEVEL", "error")
        .output()
        .expect("running dem-analysis");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr),
    )
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn live_replay_and_directory_analyses_are_identical() {
    let t0 = Instant::now();
    let dir = std::env::temp_dir().join(format!("dem_live_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let name = format!("lv{}", std::process::id());
    let path = campaign(&dir, &name);
    let out = dir.join(format!("out_{name}"));
    for node in ["dem-sim", "dem-servo", "dem-recorder", "dem-analysis"] {
        node_binary(node);
    }
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_dem-orchestrator"));
    let (ok, stdout) = Child::spawn(
        &exe,
        &[path.to_str().unwrap(), "--quiet", "--live-analysis"],
    )
    .finish(Duration::from_secs(300));
    assert!(ok, "orchestrator failed: {stdout}");
    let t_campaign = t0.elapsed().as_secs_f64();
    let last: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(last["complete"], true, "{last}");

    // (a) live, written by the analysis the orchestrator started
    let live = read(&out.join("analysis_live/summary.json"));
    let live_log = read(&out.join(format!("logs/{name}.analysis_live.log")));
    assert!(
        live.contains("\"campaign_complete\": true"),
        "{live}\n{live_log}"
    );
    // (b) from the campaign's log
    let mcap = out.join(format!("mcap/{name}.mcap"));
    let t1 = Instant::now();
    let (code, text) = analysis(&[
        "--mcap",
        mcap.to_str().unwrap(),
        "--out",
        out.join("analysis_mcap").to_str().unwrap(),
    ]);
    let t_mcap = t1.elapsed().as_secs_f64();
    assert_eq!(code, 0, "{text}");
    let replayed = read(&out.join("analysis_mcap/summary.json"));
    // (c) from the run directory
    let (code, text) = analysis(&[
        "--run",
        out.to_str().unwrap(),
        "--out",
        out.join("analysis_run").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{text}");
    let from_dir = read(&out.join("analysis_run/summary.json"));
    assert_eq!(live, from_dir, "live and --run summaries differ");
    assert_eq!(replayed, from_dir, "--mcap and --run summaries differ");
    // the orchestrator's own analysis at the end, too
    assert_eq!(read(&out.join("analysis/summary.json")), from_dir);
    for f in ["probes_analysis.csv", "report.md"] {
        let d = read(&out.join("analysis_run").join(f));
        assert_eq!(read(&out.join("analysis_live").join(f)), d, "{f} (live)");
        assert_eq!(read(&out.join("analysis_mcap").join(f)), d, "{f} (mcap)");
    }
    let v: Value = serde_json::from_str(&from_dir).unwrap();
    assert!(v["points"][0]["elastic"].is_object(), "{from_dir}");

    // the inputs themselves (Debug: NaN-safe, every field)
    let want = dem_analysis::RunInput::from_dir(&out).unwrap();
    let got = dem_analysis::sources::assemble_mcap(&mcap, None)
        .unwrap()
        .input()
        .unwrap();
    assert_eq!(format!("{got:?}"), format!("{want:?}"));
    assert_eq!(want.probes.len(), 9);
    assert!(want.loading_curve.is_some());

    // bad input 1: a worker's log has no result topics
    let worker_log = out.join(format!("mcap/{name}_w0.mcap"));
    let bad = out.join("analysis_bad");
    let (code, text) = analysis(&[
        "--mcap",
        worker_log.to_str().unwrap(),
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("campaign_results"), "{text}");
    assert!(read(&bad.join("summary.json")).contains("campaign_results"));

    // bad input 2: the documents without the networks
    let rec = dem_recorder::McapReader::open(&mcap)
        .unwrap()
        .read()
        .unwrap();
    let docs_only = out.join("docs_only.mcap");
    let mut w =
        dem_recorder::McapWriter::create(&docs_only, &dem_recorder::WriterOptions::default())
            .unwrap();
    let results_topic = format!("/dem/{name}/campaign_results");
    for m in &rec.messages {
        if *m.topic == *results_topic {
            let r: &dem_msgs::JobResult = m.message.get().unwrap();
            w.write(&m.topic, r, m.log_time, m.publish_time).unwrap();
        }
    }
    w.finish().unwrap();
    let partial = out.join("analysis_partial");
    let (code, text) = analysis(&[
        "--mcap",
        docs_only.to_str().unwrap(),
        "--out",
        partial.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{text}");
    let s = read(&partial.join("summary.json"));
    let missing = format!("/dem/{name}/points/particles");
    assert!(s.contains(&missing), "{s}");
    assert!(text.contains(&missing), "{text}");
    let v: Value = serde_json::from_str(&s).unwrap();
    assert_eq!(v["points"].as_array().unwrap().len(), 1);
    eprintln!(
        "live analysis test: campaign {t_campaign:.1} s, --mcap {t_mcap:.2} s, total {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
