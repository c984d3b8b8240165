//! Helpers for the integration tests of the DEM laboratory: loading curves and their
//! comparison.

use dem_sim::programme::{BiaxialSpec, Family, PreparationSpec, Sample, prepare};

/// Prepares a specimen of `family` and loads it biaxially to `max_axial_strain`, recording a
/// sample every `record_every` steps.
pub fn loading_curve(
    family: Family,
    n: usize,
    seed: u64,
    max_axial_strain: f64,
    record_every: u64,
) -> anyhow::Result<Vec<Sample>> {
    let spec = PreparationSpec::family(family, n, seed);
    let (mut lab, report) = prepare(&spec, |_, _| {})?;
    eprintln!(
        "{family:?}: prepared, z* = {:.3}, solid fraction {:.4}",
        report.coordination.z_star, report.solid_fraction
    );
    let biaxial = BiaxialSpec {
        max_axial_strain,
        record_every,
        ..BiaxialSpec::default()
    };
    Ok(lab.biaxial(&biaxial, |_| {})?)
}

/// `q/p` at axial strain `eps22`, linearly interpolated along a curve (None outside it).
pub fn q_over_p_at(curve: &[Sample], eps22: f64) -> Option<f64> {
    curve.windows(2).find_map(|w| {
        let (a, b) = (w[0].strain[1], w[1].strain[1]);
        (a <= eps22 && eps22 <= b && b > a).then(|| {
            let t = (eps22 - a) / (b - a);
            w[0].q_over_p + t * (w[1].q_over_p - w[0].q_over_p)
        })
    })
}

/// Path of a node binary of the workspace (built by `cargo test --workspace`, or by
/// `cargo build --release -p dem-bus`), next to the test executable's directory.
pub fn node_binary(name: &str) -> std::path::PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target directory");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: build the nodes first (cargo build --release -p dem-bus)",
        path.display()
    );
    path
}

/// A child process killed (SIGKILL) and reaped when dropped, so a failing test leaves no
/// process behind.
pub struct Child(pub std::process::Child);

impl Child {
    /// Spawns `program args`, stdout piped, stderr inherited.
    pub fn spawn(program: &std::path::Path, args: &[&str]) -> Self {
        let child = std::process::Command::new(program)
            .args(args)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {}: {e}", program.display()));
        Child(child)
    }

    /// Sends SIGKILL and waits.
    pub fn kill(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }

    /// Asks the process to stop (SIGTERM, which the nodes handle by finishing cleanly) and
    /// waits up to `grace`; kills it if it is still there.
    pub fn terminate(&mut self, grace: std::time::Duration) {
        let pid = self.0.id().to_string();
        let _ = std::process::Command::new("kill")
            .args(["-TERM", &pid])
            .status();
        let start = std::time::Instant::now();
        while start.elapsed() < grace {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        self.kill();
    }

    /// Waits for exit (with a deadline) and returns (success, stdout).
    pub fn finish(mut self, deadline: std::time::Duration) -> (bool, String) {
        use std::io::Read;
        let start = std::time::Instant::now();
        loop {
            match self.0.try_wait() {
                Ok(Some(status)) => {
                    let mut out = String::new();
                    if let Some(mut s) = self.0.stdout.take() {
                        let _ = s.read_to_string(&mut out);
                    }
                    return (status.success(), out);
                }
                Ok(None) if start.elapsed() < deadline => {
                    std::thread::sleep(std::time::Duration::from_millis(20))
                }
                _ => {
                    self.kill();
                    panic!("process did not finish within {deadline:?}");
                }
            }
        }
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            self.kill();
        }
    }
}

/// A child process whose stdout and stderr are collected line by line while it runs (killed
/// and reaped when dropped, like [`Child`]).
pub struct Logged {
    /// The process.
    pub child: Child,
    stdout: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    stderr: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    readers: Vec<std::thread::JoinHandle<()>>,
}

impl Logged {
    /// Spawns `program args` with both output streams collected.
    pub fn spawn(program: &std::path::Path, args: &[&str]) -> Self {
        use std::io::BufRead;
        let mut child = std::process::Command::new(program)
            .args(args)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {}: {e}", program.display()));
        let stdout = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let stderr = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let mut readers = Vec::new();
        let out = child.stdout.take().expect("piped stdout");
        let err = child.stderr.take().expect("piped stderr");
        for (stream, sink) in [
            (
                Box::new(out) as Box<dyn std::io::Read + Send>,
                stdout.clone(),
            ),
            (Box::new(err), stderr.clone()),
        ] {
            readers.push(std::thread::spawn(move || {
                for line in std::io::BufReader::new(stream).lines() {
                    let Ok(line) = line else { break };
                    sink.lock().unwrap_or_else(|e| e.into_inner()).push(line);
                }
            }));
        }
        Logged {
            child: Child(child),
            stdout,
            stderr,
            readers,
        }
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.0.id()
    }

    /// The stdout lines so far.
    pub fn stdout(&self) -> Vec<String> {
        self.stdout
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// The stderr lines so far.
    pub fn stderr(&self) -> Vec<String> {
        self.stderr
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Waits up to `timeout` for a line (of stdout or stderr) matching `pred`.
    pub fn wait_line(
        &self,
        pred: impl Fn(&str) -> bool,
        timeout: std::time::Duration,
    ) -> Option<String> {
        let start = std::time::Instant::now();
        loop {
            if let Some(l) = self
                .stdout()
                .into_iter()
                .chain(self.stderr())
                .find(|l| pred(l))
            {
                return Some(l);
            }
            if start.elapsed() >= timeout {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    /// Sends a signal (`INT`, `TERM`, `KILL`...) with kill(1).
    pub fn signal(&self, name: &str) {
        let _ = std::process::Command::new("kill")
            .args([format!("-{name}"), self.pid().to_string()])
            .status();
    }

    /// Waits up to `timeout` for the exit; then the output readers are joined. `None` if it is
    /// still running (it is then killed).
    pub fn wait(&mut self, timeout: std::time::Duration) -> Option<std::process::ExitStatus> {
        let start = std::time::Instant::now();
        loop {
            if let Ok(Some(status)) = self.child.0.try_wait() {
                for r in self.readers.drain(..) {
                    let _ = r.join();
                }
                return Some(status);
            }
            if start.elapsed() >= timeout {
                self.child.kill();
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    /// Everything it printed, for assertion messages.
    pub fn dump(&self) -> String {
        format!(
            "--- stdout\n{}\n--- stderr\n{}",
            self.stdout().join("\n"),
            self.stderr().join("\n")
        )
    }
}

/// Whether process `pid` still exists (and is not a zombie).
pub fn process_exists(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|state| state != "Z"),
        Err(_) => false,
    }
}
