//! The `dem` binary answers `--help` and refuses a launch file that does not exist, naming it.
//! (Its presence also makes `cargo test` build the binary for the launch tests in `tests/`.)

#[test]
fn dem_refuses_a_missing_launch_file() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
        .args(["launch", "/nonexistent/launch.toml"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/launch.toml"));
    let help = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(help.status.success());
    for sub in ["launch", "topic", "node", "servo"] {
        assert!(
            String::from_utf8_lossy(&help.stdout).contains(sub),
            "--help lists `{sub}`"
        );
    }
}

#[test]
fn dem_replay_and_record_delegate_to_the_recorder_binaries() {
    for (sub, needle) in [("replay", "MCAP"), ("record", "--run")] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_dem"))
            .args([sub, "--", "--help"])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        // the recorder binaries live in another package: when they are not built yet the
        // error must say how to get them
        if out.status.success() {
            assert!(text.contains(needle), "`dem {sub} -- --help`: {text}");
        } else {
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains("not found") && err.contains("build"), "{err}");
        }
    }
}
