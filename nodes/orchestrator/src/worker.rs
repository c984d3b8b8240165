//! A sim worker: a `dem-sim --serve` process and its `dem-servo` process, in lock step over
//! iceoryx2 under their own run id, driven through the job service `/dem/<run>/jobs`.
//!
//! The worker watches both processes while a job runs: a dead simulator is reported as
//! [`JobError::WorkerDied`] (the orchestrator re-queues the job and restarts the worker); a dead
//! servo alone is restarted in place (the simulator pauses meanwhile and continues from the
//! echoed servo state, so the job's result does not change).
//!
//! In composition mode ([`Worker::with_composed_servo`]) there is no servo process: the
//! simulator runs the servo law itself (`dem-sim --compose-servo`), bit-identically, and is
//! restarted between job chains when a chain needs other servo settings.
//!
//! What stands behind a worker's job service is its [`Transport`]: on shared memory, the
//! simulator itself; over DDS, a `dem-bridge link` process that serves the same job service
//! locally and carries each job (the same JSON spec) to a remote `dem-bridge worker` beside the
//! remote simulator and servo. The job protocol and this code do not see the difference: a link
//! that loses its remote worker (no heartbeat within the deadline) exits, which reads here as a
//! dead simulator. Nothing of DDS is linked into the orchestrator.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use dem_bus::jobs::Job;
use dem_msgs::{JobResult, JobStatus};
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;

use dem_bus::ports::Svc;

/// How a worker's servo is built (`dem-servo --law --modulus --relax-time --max-rate`).
#[derive(Debug, Clone, PartialEq)]
pub struct ServoArgs {
    /// Registry name of the law.
    pub law: String,
    /// Modulus of the gains, force/length.
    pub modulus: f64,
    /// Closed-loop time constant, time.
    pub relax_time: f64,
    /// Rate cap of stress-controlled components, 1/time.
    pub max_rate: f64,
}

/// Why a job did not give a result.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// The simulator process died (or was killed) while the job ran.
    #[error("worker {worker}: simulator died during the job ({status})")]
    WorkerDied {
        /// Worker index.
        worker: usize,
        /// Exit status.
        status: String,
    },
    /// The job ran and failed, or was refused.
    #[error("worker {worker}: job `{job}` {status}: {detail}")]
    Failed {
        /// Worker index.
        worker: usize,
        /// The sim job's name.
        job: String,
        /// Status name.
        status: String,
        /// The simulator's detail.
        detail: String,
    },
    /// The orchestrator is stopping: the job was abandoned (it runs again on resume).
    #[error("worker {worker}: job abandoned, the orchestrator is stopping")]
    Interrupted {
        /// Worker index.
        worker: usize,
    },
    /// Transport or process management trouble.
    #[error("worker {worker}: {source:#}")]
    Other {
        /// Worker index.
        worker: usize,
        /// The error.
        source: anyhow::Error,
    },
}

/// The answer to one sim job.
#[derive(Debug, Clone)]
pub struct Answer {
    /// Status (ok or not converged; failures are [`JobError::Failed`]).
    pub status: JobStatus,
    /// The JSON detail.
    pub detail: serde_json::Value,
}

type JobClient = Client<Svc, dem_msgs::JobRequest, (), JobResult, ()>;

/// How a worker's job service is reached.
#[derive(Debug, Clone, PartialEq)]
pub enum Transport {
    /// A local `dem-sim --serve` and `dem-servo` over shared memory.
    SharedMemory,
    /// A remote worker over DDS, through a local `dem-bridge link` (its exit is the worker's
    /// death: a lost heartbeat, or the remote simulator died during a job).
    Dds(crate::campaign::RemoteWorker),
}

/// Exit code of a `dem-bridge link` that could not reach its remote worker at start.
pub const LINK_UNREACHABLE: i32 = 3;
/// Exit code of a `dem-bridge link` whose remote worker was lost during a job.
pub const LINK_LOST: i32 = 4;

/// One worker.
pub struct Worker {
    /// Index in the pool.
    pub index: usize,
    /// Run id of its lock step.
    pub run: String,
    bin_dir: PathBuf,
    log_dir: PathBuf,
    sim: Option<Child>,
    servo: Option<Child>,
    servo_args: Option<ServoArgs>,
    recorder: Option<Child>,
    record: Option<PathBuf>,
    node: Node<Svc>,
    /// The job service, opened once (its live counts say whether a server is up).
    jobs: dem_bus::jobs::JobService,
    client: JobClient,
    /// Wake-ups from the job server after each answer (`dem_bus::jobs::JOBS_ANSWERED`).
    answered: Listener<Svc>,
    next_id: u64,
    /// Restarts of the simulator so far.
    pub restarts: u32,
    /// Threads of the simulator's engine (`RAYON_NUM_THREADS`; results do not depend on it).
    threads: usize,
    transport: Transport,
    /// Composition mode: the servo law runs inside the simulator's process
    /// (`dem-sim --compose-servo`, built from `servo_args`); no `dem-servo` process.
    composed: bool,
    /// Snapshots every this many control periods (`dem-sim --snapshot-every`; 0: none).
    snapshot_every: u64,
}

/// Starts a node (its own process group, output appended to `log`).
pub(crate) fn spawn_node(bin: &Path, args: &[String], log: &Path) -> Result<Child> {
    spawn(bin, args, log)
}

/// Stops a node started by [`spawn_node`] (SIGTERM, then SIGKILL after 5 s).
pub(crate) fn stop_node(child: &mut Option<Child>) {
    stop(child)
}

fn spawn(bin: &Path, args: &[String], log: &Path) -> Result<Child> {
    spawn_with(bin, args, log, &[])
}

fn spawn_with(bin: &Path, args: &[String], log: &Path, env: &[(&str, String)]) -> Result<Child> {
    let out = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("opening log {}", log.display()))?;
    let err = out.try_clone().context("cloning a log handle")?;
    use std::os::unix::process::CommandExt;
    let mut cmd = Command::new(bin);
    cmd.args(args)
        // a process group of its own: a Ctrl-C at the terminal reaches the orchestrator only,
        // which stops its workers itself (and records their jobs as interrupted, not failed)
        .process_group(0)
        .env("IOX2_LOG_LEVEL", "error")
        .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err);
    // for `--exit-with-parent`: the child stops at once if this process is gone before it
    // looks
    dem_bus::parent::name_this_process_as_parent(&mut cmd)
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))
}

fn stop(child: &mut Option<Child>) {
    if let Some(mut c) = child.take() {
        // SIGTERM first: the nodes finish cleanly (the recorder writes its summary)
        let _ = Command::new("kill")
            .args(["-TERM", &c.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = c.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = c.kill();
        let _ = c.wait();
    }
}

impl Worker {
    /// Sets up worker `index` of campaign `campaign`. Its simulator (and its recorder, if
    /// `record` names an MCAP file, and its servo) start with the first job.
    pub fn start(
        campaign: &str,
        index: usize,
        bin_dir: &Path,
        log_dir: &Path,
        record: Option<PathBuf>,
        threads: usize,
    ) -> Result<Worker> {
        Self::start_with(
            campaign,
            index,
            bin_dir,
            log_dir,
            record,
            threads,
            Transport::SharedMemory,
        )
    }

    /// [`Worker::start`] with a transport: over DDS, the worker's `dem-bridge link` starts
    /// with the first job (or [`Worker::connect`]).
    pub fn start_with(
        campaign: &str,
        index: usize,
        bin_dir: &Path,
        log_dir: &Path,
        record: Option<PathBuf>,
        threads: usize,
        transport: Transport,
    ) -> Result<Worker> {
        if let Transport::Dds(_) = &transport {
            let bridge = bin_dir.join("dem-bridge");
            if !bridge.exists() {
                anyhow::bail!(
                    "remote workers need {} (cargo build --release -p dem-bridge)",
                    bridge.display()
                );
            }
        }
        let run = format!("{campaign}_w{index}");
        std::fs::create_dir_all(log_dir)
            .with_context(|| format!("creating {}", log_dir.display()))?;
        let node = dem_bus::ports::node(&format!("orchestrator_{run}"))?;
        let jobs = dem_bus::jobs::service(&node, &run)?;
        let client = jobs
            .client_builder()
            .create()
            .context("creating the job client")?;
        // made before the first job: no answer's wake-up can come before it
        let answered = dem_bus::jobs::answered(&node, &run)?
            .listener_builder()
            .create()
            .context("creating the job answer listener")?;
        let w = Worker {
            index,
            run,
            bin_dir: bin_dir.to_path_buf(),
            log_dir: log_dir.to_path_buf(),
            sim: None,
            servo: None,
            servo_args: None,
            recorder: None,
            record,
            node,
            jobs,
            client,
            answered,
            next_id: 1,
            restarts: 0,
            threads: threads.max(1),
            transport,
            composed: false,
            snapshot_every: 0,
        };
        // the simulator starts with the first job (with that job's thread count): a simulator
        // stopped while it creates its services would leave them half made. The recorder
        // starts just before it (see [`Worker::ensure_recorder`]).
        Ok(w)
    }

    /// Composition mode for a local worker: its simulator runs the servo law in its own
    /// process (bit-identical results, no lock-step round trip, no servo process to restart).
    /// A remote worker keeps its own arrangement. Call before the first job.
    pub fn with_composed_servo(mut self, on: bool) -> Self {
        self.composed = on && !self.is_remote();
        self
    }

    /// Periodic snapshots: the simulator publishes the particles and the contact network every
    /// `every` control periods (0: none), and the recorder records them. Call before the
    /// first job.
    pub fn with_snapshots(mut self, every: u64) -> Self {
        self.snapshot_every = every;
        self
    }

    /// Starts the worker's recorder, if it records and it is not running: its subscriptions
    /// exist before the simulator's first boundary (or, for a remote worker, before its link
    /// publishes the remote simulator's topics here).
    fn ensure_recorder(&mut self) -> Result<()> {
        let Some(path) = self.record.clone() else {
            return Ok(());
        };
        if self.recorder.is_some() {
            return Ok(());
        }
        let mut topics = "cell_state,events,job_progress".to_string();
        if self.snapshot_every > 0 {
            topics.push_str(",particles,contacts");
        }
        let args = vec![
            "--run".to_string(),
            self.run.clone(),
            "--out".into(),
            path.display().to_string(),
            "--topics".into(),
            topics,
            "--node-name".into(),
            format!("recorder_{}", self.run),
            "--exit-with-parent".into(),
        ];
        let log = self.log_dir.join(format!("{}.recorder.log", self.run));
        self.recorder = Some(spawn(&self.bin_dir.join("dem-recorder"), &args, &log)?);
        Ok(())
    }

    /// Whether the servo law runs inside the simulator's process.
    pub fn is_composed(&self) -> bool {
        self.composed
    }

    /// Whether the worker is reached over DDS.
    pub fn is_remote(&self) -> bool {
        matches!(self.transport, Transport::Dds(_))
    }

    /// Starts the `dem-bridge link` of a remote worker with the servo `s` (which it sends with
    /// every job).
    fn start_link(&mut self, s: &ServoArgs) -> Result<()> {
        self.ensure_recorder()?;
        let Transport::Dds(remote) = &self.transport else {
            anyhow::bail!("worker {} is not remote", self.index);
        };
        let args = vec![
            "link".to_string(),
            "--worker".into(),
            remote.name.clone(),
            "--run".into(),
            self.run.clone(),
            "--domain".into(),
            remote.domain_id.to_string(),
            "--deadline-s".into(),
            format!("{}", remote.deadline_s),
            "--connect-s".into(),
            format!("{}", remote.connect_s),
            "--servo".into(),
            serde_json::json!({
                "law": s.law,
                "modulus": s.modulus,
                "relax_time": s.relax_time,
                "max_rate": s.max_rate,
            })
            .to_string(),
            "--exit-with-parent".into(),
        ];
        let mut args = args;
        if self.record.is_some() {
            // the remote simulator's topics come to this run's topics, for the recorder
            args.push("--telemetry".into());
        }
        let log = self.log_dir.join(format!("{}.link.log", self.run));
        self.sim = Some(spawn(&self.bin_dir.join("dem-bridge"), &args, &log)?);
        self.servo_args = Some(s.clone());
        Ok(())
    }

    /// Makes sure a remote worker's link runs with servo `s` (restarting it if its servo
    /// differs or it exited).
    fn ensure_link(&mut self, s: &ServoArgs) -> Result<()> {
        let alive = match self.sim.as_mut() {
            Some(c) => matches!(c.try_wait(), Ok(None)),
            None => false,
        };
        if alive && self.servo_args.as_ref() == Some(s) {
            return Ok(());
        }
        stop(&mut self.sim);
        self.node.try_cleanup_dead_nodes();
        self.start_link(s)
    }

    /// Starts the worker's job server if needed and waits until it answers: `Ok(true)` once it
    /// serves, `Ok(false)` if it exited first (a remote worker that cannot be reached) or
    /// `timeout` passed.
    pub fn connect(&mut self, servo: &ServoArgs, timeout: Duration) -> Result<bool> {
        if self.is_remote() {
            self.ensure_link(servo)?;
        } else if self.sim.is_none() {
            if self.composed {
                self.servo_args = Some(servo.clone());
            }
            self.start_sim()?;
        }
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if self.check_sim().is_err() {
                stop(&mut self.sim);
                return Ok(false);
            }
            if self.client_servers() > 0 {
                return Ok(true);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(false)
    }

    fn start_sim(&mut self) -> Result<()> {
        // the ports of dead nodes (an earlier simulator or session killed outright) would
        // count as a job server that is up: remove them before the new one starts
        self.node.try_cleanup_dead_nodes();
        if let Some(s) = self.servo_args.clone().filter(|_| self.is_remote()) {
            return self.start_link(&s);
        }
        self.ensure_recorder()?;
        let mut args = vec![
            "--serve".to_string(),
            "--exit-with-parent".into(),
            // a simulator waiting for a servo that never comes (its supervisor died with it)
            // gives up after 5 s; a servo the worker restarts attaches within a second
            "--max-pause-s".into(),
            "5".into(),
            "--run".into(),
            self.run.clone(),
            "--node-name".into(),
            format!("sim_{}", self.run),
        ];
        if self.snapshot_every > 0 {
            args.extend([
                "--snapshot-every".to_string(),
                self.snapshot_every.to_string(),
            ]);
        }
        if self.composed {
            let s = self.servo_args.as_ref().with_context(|| {
                format!(
                    "worker {}: a composed simulator starts with its servo settings",
                    self.index
                )
            })?;
            args.extend([
                "--compose-servo".to_string(),
                "--servo-law".into(),
                s.law.clone(),
                "--servo-modulus".into(),
                format!("{:e}", s.modulus),
                "--servo-relax-time".into(),
                format!("{:e}", s.relax_time),
                "--servo-max-rate".into(),
                format!("{:e}", s.max_rate),
            ]);
        }
        let log = self.log_dir.join(format!("{}.sim.log", self.run));
        let env = [("RAYON_NUM_THREADS", self.threads.to_string())];
        self.sim = Some(spawn_with(
            &self.bin_dir.join("dem-sim"),
            &args,
            &log,
            &env,
        )?);
        Ok(())
    }

    fn start_servo(&mut self, s: &ServoArgs) -> Result<()> {
        let args = vec![
            "--run".to_string(),
            self.run.clone(),
            "--law".into(),
            s.law.clone(),
            "--modulus".into(),
            format!("{:e}", s.modulus),
            "--relax-time".into(),
            format!("{:e}", s.relax_time),
            "--max-rate".into(),
            format!("{:e}", s.max_rate),
            "--node-name".into(),
            format!("servo_{}", self.run),
            "--exit-with-parent".into(),
        ];
        let log = self.log_dir.join(format!("{}.servo.log", self.run));
        self.servo = Some(spawn(&self.bin_dir.join("dem-servo"), &args, &log)?);
        self.servo_args = Some(s.clone());
        Ok(())
    }

    /// Makes sure a servo built with `s` answers the simulator (restarting it if its settings
    /// differ or it died). Float arguments are printed exactly (`{:e}` round-trips).
    pub fn ensure_servo(&mut self, s: &ServoArgs) -> Result<()> {
        if self.composed {
            // the law is inside the simulator; its settings are those it was started with
            return Ok(());
        }
        let alive = match self.servo.as_mut() {
            Some(c) => matches!(c.try_wait(), Ok(None)),
            None => false,
        };
        if alive && self.servo_args.as_ref() == Some(s) {
            return Ok(());
        }
        stop(&mut self.servo);
        self.start_servo(s)
    }

    /// The simulator's process id (tests kill it).
    pub fn sim_pid(&self) -> Option<u32> {
        self.sim.as_ref().map(Child::id)
    }

    /// Makes the simulator's engine run `threads` threads (restarting an idle simulator whose
    /// count differs; jobs start from checkpoints, so nothing is lost, and results do not
    /// depend on the thread count).
    pub fn ensure_threads(&mut self, threads: usize) -> Result<()> {
        let threads = threads.max(1);
        if self.is_remote() {
            // the remote worker's cores are its own: its link starts with the job's servo
            return Ok(());
        }
        if self.sim.is_none() {
            self.threads = threads;
            return self.start_sim();
        }
        if threads == self.threads {
            return Ok(());
        }
        self.threads = threads;
        self.restart_idle()
    }

    /// Makes the simulator ready for a chain of jobs that needs `threads` engine threads and
    /// the servo `servo`: [`Worker::ensure_threads`], and for a composed worker a restart of
    /// the idle simulator when its servo settings differ (a chain starts by loading a
    /// checkpoint or preparing a specimen, so nothing is lost).
    pub fn ensure_sim(&mut self, threads: usize, servo: &ServoArgs) -> Result<()> {
        if self.composed && self.servo_args.as_ref() != Some(servo) {
            self.servo_args = Some(servo.clone());
            self.threads = threads.max(1);
            if self.sim.is_none() {
                return self.start_sim();
            }
            return self.restart_idle();
        }
        self.ensure_threads(threads)
    }

    /// Stops the idle simulator (and servo) and starts the simulator again.
    fn restart_idle(&mut self) -> Result<()> {
        stop(&mut self.sim);
        stop(&mut self.servo);
        self.node.try_cleanup_dead_nodes();
        self.start_sim()
    }

    /// Kills and restarts the simulator and the servo (after a death).
    pub fn restart(&mut self) -> Result<()> {
        stop(&mut self.sim);
        stop(&mut self.servo);
        self.restarts += 1;
        self.node.try_cleanup_dead_nodes();
        if self.is_remote() {
            // the link starts again with the next job or [`Worker::connect`]
            return Ok(());
        }
        self.start_sim()
    }

    /// Sends one job and waits for its answer, watching the processes; `servo` is the servo
    /// the job needs.
    pub fn run(&mut self, job: &Job, servo: &ServoArgs) -> Result<Answer, JobError> {
        self.run_until(job, servo, &std::sync::atomic::AtomicBool::new(false))
    }

    /// [`Worker::run`], abandoning the job with [`JobError::Interrupted`] once `stop` is set.
    pub fn run_until(
        &mut self,
        job: &Job,
        servo: &ServoArgs,
        stop: &std::sync::atomic::AtomicBool,
    ) -> Result<Answer, JobError> {
        let worker = self.index;
        let other = |source: anyhow::Error| JobError::Other { worker, source };
        if self.is_remote() {
            self.ensure_link(servo).map_err(other)?;
        } else if self.composed && self.servo_args.as_ref() != Some(servo) {
            // the composed law is part of the simulator: a new one means a new simulator,
            // which only a job that starts a lab afresh may ask for
            if !matches!(job, Job::LoadCheckpoint { .. } | Job::Prepare { .. }) {
                return Err(other(anyhow::anyhow!(
                    "composed servo settings changed before a `{:?}` job: they may change \
                     only at a load_checkpoint or prepare job",
                    job.kind()
                )));
            }
            self.servo_args = Some(servo.clone());
            if self.sim.is_some() {
                self.restart_idle().map_err(other)?;
            } else {
                self.start_sim().map_err(other)?;
            }
        } else if self.sim.is_none() {
            self.start_sim().map_err(other)?;
        }
        let id = self.next_id;
        self.next_id += 1;
        let request = job.request(id).map_err(other)?;
        let name = format!("{:?}", job.kind());
        // the server may still be starting: resend until it is there
        let started = Instant::now();
        let pending = loop {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return Err(JobError::Interrupted { worker });
            }
            self.check_sim()?;
            let servers = self.client_servers();
            if servers > 0 {
                // the simulator has made its lock-step services before its job server: the
                // servo starts only now, so the two never race to create them (a remote
                // worker's servo is remote)
                if !self.is_remote() && !self.composed {
                    self.ensure_servo(servo).map_err(other)?;
                }
                break self
                    .client
                    .send_copy(request)
                    .map_err(|e| other(anyhow::anyhow!("sending job {id}: {e:?}")))?;
            }
            let wait = match &self.transport {
                Transport::SharedMemory => Duration::from_secs(60),
                // the link exits (a death) when the worker does not answer in time
                Transport::Dds(r) => Duration::from_secs_f64(r.connect_s + 60.0),
            };
            if started.elapsed() > wait {
                return Err(other(anyhow::anyhow!(
                    "no job server on /dem/{}/jobs after 60 s",
                    self.run
                )));
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut last_check = Instant::now();
        loop {
            match pending.receive() {
                Ok(Some(r)) => {
                    let result = *r.payload();
                    return self.answer(&name, &result);
                }
                Ok(None) => {}
                Err(e) => return Err(other(anyhow::anyhow!("receiving job {id}: {e:?}"))),
            }
            if last_check.elapsed() >= dem_bus::jobs::ANSWER_CHECK {
                last_check = Instant::now();
                if stop.load(std::sync::atomic::Ordering::Relaxed) {
                    return Err(JobError::Interrupted { worker });
                }
                self.check_sim()?;
                // a servo that died alone is replaced; the simulator waits for it
                if let Some(c) = self.servo.as_mut()
                    && !matches!(c.try_wait(), Ok(None))
                {
                    self.servo = None;
                    self.ensure_servo(servo).map_err(other)?;
                }
            }
            self.wait_answered(dem_bus::jobs::ANSWER_CHECK.saturating_sub(last_check.elapsed()));
        }
    }

    /// Blocks until the job server notifies an answer (or an earlier one's wake-up is still
    /// pending), at most `timeout`. A signal ends the wait early; if the listener fails, this
    /// falls back to a 2 ms sleep (the caller polls).
    fn wait_answered(&self, timeout: Duration) {
        use iceoryx2::port::listener::ListenerWaitError;
        // a timeout that ran down to nothing must not reach iceoryx2's timed_wait, where it
        // means "no timeout": the job could then be waited for forever
        match dem_bus::ports::wait_at_most(&self.answered, timeout) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
            Err(_) => std::thread::sleep(Duration::from_millis(2).min(timeout)),
        }
    }

    /// Job servers attached to the worker's job service. Dead nodes' ports are removed where
    /// a simulator or link is (re)started ([`Worker::start_sim`], [`Worker::restart`],
    /// [`Worker::ensure_link`]), not here: listing every node of the machine on each job
    /// cost more CPU than the rest of the worker's thread.
    fn client_servers(&self) -> usize {
        self.jobs.dynamic_config().number_of_servers()
    }

    fn check_sim(&mut self) -> Result<(), JobError> {
        let worker = self.index;
        match self.sim.as_mut().map(Child::try_wait) {
            Some(Ok(None)) => Ok(()),
            Some(Ok(Some(status))) => Err(JobError::WorkerDied {
                worker,
                status: status.to_string(),
            }),
            Some(Err(e)) => Err(JobError::WorkerDied {
                worker,
                status: e.to_string(),
            }),
            None => Err(JobError::WorkerDied {
                worker,
                status: "not running".into(),
            }),
        }
    }

    fn answer(&self, job: &str, r: &JobResult) -> Result<Answer, JobError> {
        let worker = self.index;
        let status = JobStatus::try_from(r.status).map_err(|e| JobError::Other {
            worker,
            source: anyhow::anyhow!("job result: {e}"),
        })?;
        let text = r.detail().unwrap_or("<detail not UTF-8>").to_string();
        match status {
            JobStatus::Ok | JobStatus::NotConverged => {
                let detail = serde_json::from_str(&text).unwrap_or(serde_json::Value::String(text));
                Ok(Answer { status, detail })
            }
            other => Err(JobError::Failed {
                worker,
                job: job.to_string(),
                status: format!("{other:?}"),
                detail: text,
            }),
        }
    }

    /// Stops the worker's processes at once (SIGTERM: the simulator stops at its next control
    /// boundary), without waiting for a job in progress.
    pub fn abandon(mut self) {
        stop(&mut self.sim);
        stop(&mut self.servo);
        stop(&mut self.recorder);
    }

    /// Stops the worker's processes (shutdown job first, then signals).
    pub fn shutdown(mut self) {
        // (a simulator that died is not asked: its server may still be counted)
        if self.sim.is_some()
            && self.check_sim().is_ok()
            && self.client_servers() > 0
            && let Ok(req) = Job::Shutdown.request(u64::MAX)
            && let Ok(p) = self.client.send_copy(req)
        {
            let t = Instant::now();
            while t.elapsed() < Duration::from_secs(2) {
                if let Ok(Some(_)) = p.receive() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        stop(&mut self.sim);
        stop(&mut self.servo);
        stop(&mut self.recorder);
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        stop(&mut self.sim);
        stop(&mut self.servo);
        stop(&mut self.recorder);
    }
}
