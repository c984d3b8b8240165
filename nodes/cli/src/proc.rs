//! Child processes of the launcher and of `dem servo swap`: spawned in their own process
//! group (so a terminal's Ctrl-C reaches only `dem`, which then stops them in order), killed
//! by the kernel if `dem` itself dies, with stdout and stderr streamed line by line under a
//! `[name] ` prefix.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::thread::JoinHandle;

use anyhow::{Context, Result};

/// A running child with the threads that copy its output.
pub struct Running {
    /// The process.
    pub child: Child,
    /// Its pid (also its process group id).
    pub pid: i32,
    /// The output copiers (they end when the child's pipes close).
    pub pumps: Vec<JoinHandle<()>>,
}

/// Where a child's output goes.
pub enum Output<'a> {
    /// Line by line to our stdout/stderr, each line prefixed `[prefix] `.
    Prefixed(&'a str),
    /// Appended to a file (both streams).
    File(&'a Path),
}

/// Spawns `program args` with extra `env`, in a new process group, with SIGTERM sent to it if
/// the spawning thread dies (`PR_SET_PDEATHSIG`): no orphan survives a killed `dem`. With
/// `detach` it gets a session of its own instead and outlives `dem`.
pub fn spawn(
    program: &Path,
    args: &[String],
    env: &[(String, String)],
    output: Output<'_>,
    detach: bool,
) -> Result<Running> {
    let mut cmd = Command::new(program);
    cmd.args(args)
        .envs(env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
        .stdin(Stdio::null());
    if !detach {
        cmd.process_group(0);
    }
    match &output {
        Output::Prefixed(_) => {
            cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
        }
        Output::File(path) => {
            let file = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path)
                .with_context(|| format!("opening log file {}", path.display()))?;
            let err = file
                .try_clone()
                .with_context(|| format!("opening log file {}", path.display()))?;
            cmd.stdout(file).stderr(err);
        }
    }
    // SAFETY: the closure runs in the forked child before exec and only calls setsid(2),
    // prctl(2) and getppid(2), all async-signal-safe; it touches no memory of the parent.
    unsafe {
        cmd.pre_exec(move || {
            if detach {
                if libc::setsid() < 0 {
                    return Err(std::io::Error::last_os_error());
                }
                return Ok(());
            }
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // the parent may have died between fork and prctl
            if libc::getppid() == 1 {
                return Err(std::io::Error::other("the parent died before exec"));
            }
            Ok(())
        });
    }
    let mut child = cmd
        .spawn()
        .with_context(|| format!("spawning {}", program.display()))?;
    let pid = i32::try_from(child.id()).context("pid does not fit an i32")?;
    let mut pumps = Vec::new();
    if let Output::Prefixed(prefix) = output {
        if let Some(out) = child.stdout.take() {
            pumps.push(pump(out, prefix.to_string(), false));
        }
        if let Some(err) = child.stderr.take() {
            pumps.push(pump(err, prefix.to_string(), true));
        }
    }
    Ok(Running { child, pid, pumps })
}

/// Copies `from` line by line to our stdout (or stderr) with the prefix `[prefix] `. Invalid
/// UTF-8 is replaced; a last line without a newline is still printed.
fn pump(from: impl Read + Send + 'static, prefix: String, to_stderr: bool) -> JoinHandle<()> {
    std::thread::spawn(move || {
        let mut reader = BufReader::new(from);
        let mut buf = Vec::new();
        loop {
            buf.clear();
            match reader.read_until(b'\n', &mut buf) {
                Ok(0) | Err(_) => break,
                Ok(_) => {
                    let text = String::from_utf8_lossy(&buf);
                    let line = text.trim_end_matches(['\n', '\r']);
                    // a closed stdout/stderr of our own is not worth dying for
                    if to_stderr {
                        let _ = writeln!(std::io::stderr().lock(), "[{prefix}] {line}");
                    } else {
                        let _ = writeln!(std::io::stdout().lock(), "[{prefix}] {line}");
                    }
                }
            }
        }
    })
}

/// Sends `signal` to the process group `pgid` (the child and anything it started).
pub fn signal_group(pgid: i32, signal: i32) {
    // SAFETY: kill(2) has no memory-safety preconditions; a vanished group gives ESRCH.
    unsafe {
        libc::kill(-pgid, signal);
    }
}

/// Name of a signal number.
pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGHUP => "SIGHUP",
        libc::SIGINT => "SIGINT",
        libc::SIGQUIT => "SIGQUIT",
        libc::SIGILL => "SIGILL",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGKILL => "SIGKILL",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGALRM => "SIGALRM",
        libc::SIGTERM => "SIGTERM",
        _ => "signal",
    }
}

/// `exit status 3` or `killed by signal 9 (SIGKILL)`.
pub fn describe(status: &ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(s)) => format!("killed by signal {s} ({})", signal_name(s)),
        _ => format!("{status}"),
    }
}

/// Where a program named in a launch file or on the command line is: a name without `/` is a
/// workspace binary next to the `dem` executable (else a program on `PATH`); a path is taken
/// relative to `base`.
pub fn resolve_exec(exec: &str, base: &Path) -> Result<PathBuf, String> {
    if exec.is_empty() {
        return Err("is empty".to_string());
    }
    if exec.contains('/') {
        let p = base.join(exec);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(format!("{} does not exist", p.display()))
        };
    }
    let here = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf));
    if let Some(dir) = &here {
        let p = dir.join(exec);
        if p.is_file() {
            return Ok(p);
        }
    }
    if let Some(path) = std::env::var_os("PATH") {
        for dir in std::env::split_paths(&path) {
            let p = dir.join(exec);
            if p.is_file() {
                return Ok(p);
            }
        }
    }
    Err(format!(
        "not found next to dem ({}) nor on PATH; build it (cargo build --release -p dem-bus) \
         or give a path",
        here.map_or_else(|| "?".to_string(), |d| d.display().to_string())
    ))
}
